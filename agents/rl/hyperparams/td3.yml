# TD3 on the nsmooth envs at the plant's rate (1 kHz), in rl-zoo3's hyperparameter format (see
# ppo.yml for how nsmooth.agents.rl.config and rl-zoo3 read it). Not in the recipe (off-policy agents train at
# 100 Hz there: 300 k agent steps at 1 kHz are only 30 episodes); update-to-data ratio 0.125.
BLFPendulum-v0: &td3-defaults
  policy: 'MlpPolicy'
  n_timesteps: !!float 3e5
  n_envs: 1
  learning_rate: !!float 1e-3
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.995
  tau: 0.005
  train_freq: 8
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[128, 128])"
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  env_kwargs:
    reward_type: 'shaped'
  env_wrapper:
    - gymnasium.wrappers.RescaleAction:
        min_action: -1.0
        max_action: 1.0

BLFScorbot-v0:
  <<: *td3-defaults
