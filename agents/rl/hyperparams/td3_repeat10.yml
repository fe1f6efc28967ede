# TD3 on the nsmooth envs at 100 Hz (each action held 10 control periods of 1 ms), in rl-zoo3's
# hyperparameter format (see ppo.yml for how nsmooth.agents.rl.config and rl-zoo3 read it).
#   python -m rl_zoo3.train --algo td3 --env BLFPendulum-v0 --gym-packages nsmooth_envs agents \
#       -conf agents/rl/hyperparams/td3_repeat10.yml
# 300 k agent steps = 300 episodes of 10 s. The settings are the best trial of the documented search
# `python benchmarks/tune_rl.py --algo TD3` (results/tuning/pendulum/rl-TD3@100Hz.md: optuna TPE on
# the training scenario, 60 k agent steps a trial; tests/test_recipe.py checks they match), with
# the update-to-data ratio capped at 0.25 by the recipe's compute (20 off-policy runs on two cores).
# The Scorbot entry reuses the pendulum's search (no search of its own yet).
BLFPendulum-v0: &td3-defaults
  policy: 'MlpPolicy'
  n_timesteps: !!float 3e5
  n_envs: 1
  learning_rate: !!float 1.0957936709000931e-3
  buffer_size: 300000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.995
  tau: 0.02
  train_freq: 8
  gradient_steps: 1
  policy_delay: 2
  target_policy_noise: 0.1
  noise_type: 'normal'
  noise_std: 0.05
  policy_kwargs: "dict(net_arch=[256, 256])"
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  env_kwargs:
    reward_type: 'shaped'
  env_wrapper:
    - nsmooth.agents.rl.wrappers.ActionRepeat:
        k: 10
    - gymnasium.wrappers.RescaleAction:
        min_action: -1.0
        max_action: 1.0

BLFScorbot-v0:
  <<: *td3-defaults
