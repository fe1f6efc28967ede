# PPO on the nsmooth envs at 100 Hz (each action held 10 control periods of 1 ms), in rl-zoo3's
# hyperparameter format (see ppo.yml for how nsmooth.agents.rl.config and rl-zoo3 read it).
#   python -m rl_zoo3.train --algo ppo --env BLFPendulum-v0 --gym-packages nsmooth_envs agents \
#       -conf agents/rl/hyperparams/ppo_repeat10.yml
# The settings are the best trial of the documented search `python benchmarks/tune_rl.py --algo
# PPO --trials 24 --timesteps 200000` (results/tuning/pendulum/rl-PPO@100Hz.md: optuna TPE on the
# training scenario, 200 k agent steps a trial; tests/test_recipe.py checks they match). The
# hand-set start (rl-zoo3's defaults, gamma 0.99, n_steps 512, batch 256, clip 0.2) was its first
# trial and scored among the worst. gamma 0.95: a 0.2 s horizon at 100 Hz; n_steps 256: 2.56 s of
# simulated time per env per update. The Scorbot entry reuses the pendulum's search.
BLFPendulum-v0: &ppo-defaults
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  n_envs: 8
  n_steps: 256
  batch_size: 64
  n_epochs: 10
  learning_rate: !!float 0.000335818429316752
  gamma: 0.95
  gae_lambda: 0.95
  clip_range: 0.3
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"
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
  <<: *ppo-defaults
