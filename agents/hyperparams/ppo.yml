# PPO on the nsmooth envs, in rl-zoo3's hyperparameter format (one entry per env id;
# https://github.com/DLR-RM/rl-baselines3-zoo/tree/master/hyperparams). Read with yaml.safe_load
# by agents.config; `policy_kwargs` is parsed without eval (literals and nn.<Activation> only).
# n_timesteps is the default budget (TrainConfig.timesteps when not given), in agent steps.
BLFPendulum-v0: &ppo-defaults
  policy: 'MlpPolicy'
  n_timesteps: !!float 2e5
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

BLFScorbot-v0:
  <<: *ppo-defaults
