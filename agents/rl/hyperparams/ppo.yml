# PPO on the nsmooth envs at the plant's rate (1 kHz: action repeat 1, the controllers' rate), in
# rl-zoo3's hyperparameter format, one entry per env id. Read with yaml.safe_load by nsmooth.agents.rl.config
# (policy_kwargs parsed without eval: literals and nn.<Activation> only) and, unchanged, by rl-zoo3:
#   python -m rl_zoo3.train --algo ppo --env BLFPendulum-v0 --gym-packages nsmooth_envs agents \
#       -conf agents/rl/hyperparams/ppo.yml
# env_wrapper / normalize / env_kwargs say for rl-zoo3 what nsmooth.agents.rl.train builds (checked there).
# n_timesteps: the budget in agent steps (the recipe's cap; benchmarks/train_baselines.py).
# Settings: rl-zoo3's PPO defaults for continuous control (n_envs 8, GAE 0.95, clip 0.2) with
# gamma 0.995 (a 0.2 s horizon at 1 kHz) and n_steps 1024 (1 s of simulated time per env per update).
BLFPendulum-v0: &ppo-defaults
  policy: 'MlpPolicy'
  n_timesteps: !!float 2e6
  n_envs: 8
  n_steps: 1024
  batch_size: 512
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  env_kwargs:
    reward_type: 'shaped'
  env_wrapper:
    - gymnasium.wrappers.RescaleAction:
        min_action: -1.0
        max_action: 1.0

BLFScorbot-v0:
  <<: *ppo-defaults
