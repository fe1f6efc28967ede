# TQC (sb3-contrib) on the nsmooth envs at 100 Hz (each action held 10 control periods of 1 ms), in
# rl-zoo3's hyperparameter format (see ppo.yml for how nsmooth.agents.rl.config and rl-zoo3 read it).
#   python -m rl_zoo3.train --algo tqc --env BLFPendulum-v0 --gym-packages nsmooth_envs agents \
#       -conf agents/rl/hyperparams/tqc_repeat10.yml
# TQC is SAC with distributional critics (25 quantiles, 2 critics, the top 2 quantiles per critic
# dropped: sb3-contrib's defaults). Its settings are SAC's (sac_repeat10.yml, the best trial of the
# SAC search) at the same update-to-data ratio: the trial `python benchmarks/tune_rl.py --algo TQC
# --trials 1` scores them against the SAC search (results/tuning/pendulum/rl-TQC@100Hz.md).
BLFPendulum-v0: &tqc-defaults
  policy: 'MlpPolicy'
  n_timesteps: !!float 3e5
  n_envs: 1
  learning_rate: !!float 1.4221199739697214e-3
  buffer_size: 300000
  batch_size: 128
  learning_starts: 1000
  gamma: 0.995
  tau: 0.005
  train_freq: 8
  gradient_steps: 1
  ent_coef: 'auto_0.01'
  top_quantiles_to_drop_per_net: 2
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
  <<: *tqc-defaults
