# TD3 on the nsmooth envs, in rl-zoo3's hyperparameter format (one entry per env id;
# https://github.com/DLR-RM/rl-baselines3-zoo/tree/master/hyperparams). Read with yaml.safe_load
# by agents.config; `policy_kwargs` is parsed without eval (literals and nn.<Activation> only).
# n_timesteps is the default budget (TrainConfig.timesteps when not given), in agent steps;
# noise_type / noise_std: Gaussian exploration noise in the [-1, 1] action units.
BLFPendulum-v0: &td3-defaults
  policy: 'MlpPolicy'
  n_timesteps: !!float 2e5
  n_envs: 1
  learning_rate: !!float 1e-3
  buffer_size: 200000
  batch_size: 256
  learning_starts: 2000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[128, 128])"

BLFScorbot-v0:
  <<: *td3-defaults
