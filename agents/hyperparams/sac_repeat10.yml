# SAC on the nsmooth envs at 100 Hz (each action held 10 control periods of 1 ms), in rl-zoo3's
# hyperparameter format (see ppo.yml for how agents.config and rl-zoo3 read it).
#   python -m rl_zoo3.train --algo sac --env BLFPendulum-v0 --gym-packages nsmooth_envs agents \
#       -conf agents/hyperparams/sac_repeat10.yml
# 300 k agent steps = 300 episodes of 10 s. Update-to-data ratio 0.125 (train_freq 8, one gradient
# step each) and 128-unit layers: UTD 0.25 with 256 units ran at 143 agent steps/s here (35 min a run),
# several times what the recipe's 3 h on two cores leave for 20 off-policy runs.
BLFPendulum-v0: &sac-defaults
  policy: 'MlpPolicy'
  n_timesteps: !!float 3e5
  n_envs: 1
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.99
  tau: 0.005
  train_freq: 8
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[128, 128])"
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  env_kwargs:
    reward_type: 'shaped'
  env_wrapper:
    - agents.wrappers.ActionRepeat:
        k: 10
    - gymnasium.wrappers.RescaleAction:
        min_action: -1.0
        max_action: 1.0

BLFScorbot-v0:
  <<: *sac-defaults
