# PPO on the nsmooth envs at 100 Hz (each action held 10 control periods of 1 ms), in rl-zoo3's
# hyperparameter format (see ppo.yml for how agents.config and rl-zoo3 read it).
#   python -m rl_zoo3.train --algo ppo --env BLFPendulum-v0 --gym-packages nsmooth_envs agents \
#       -conf agents/hyperparams/ppo_repeat10.yml
# gamma 0.99: a 1 s horizon at 100 Hz; n_steps 512: 5 s of simulated time per env per update.
BLFPendulum-v0: &ppo-defaults
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  n_envs: 8
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"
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
  <<: *ppo-defaults
