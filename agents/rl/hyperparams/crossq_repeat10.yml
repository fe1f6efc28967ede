# CrossQ (sb3-contrib) on the nsmooth envs at 100 Hz (each action held 10 control periods of 1 ms), in
# rl-zoo3's hyperparameter format (see ppo.yml for how nsmooth.agents.rl.config and rl-zoo3 read it).
#   python -m rl_zoo3.train --algo crossq --env BLFPendulum-v0 --gym-packages nsmooth_envs agents \
#       -conf agents/rl/hyperparams/crossq_repeat10.yml
# CrossQ drops SAC's target networks and normalises the critics' inputs with batch renormalisation
# (sb3-contrib's defaults: Adam betas (0.5, 0.999), policy_delay 3). Settings: SAC's search's best
# (sac_repeat10.yml) without tau (CrossQ has no target network), at the same update-to-data ratio
# and 256-unit layers for actor and critics (CrossQ's default 1024-unit critics cost 16 times the
# updates' compute the recipe has); the trial `python benchmarks/tune_rl.py --algo CrossQ
# --trials 1` scores them against the SAC search (results/tuning/pendulum/rl-CrossQ@100Hz.md).
BLFPendulum-v0: &crossq-defaults
  policy: 'MlpPolicy'
  n_timesteps: !!float 3e5
  n_envs: 1
  learning_rate: !!float 1.4221199739697214e-3
  buffer_size: 300000
  batch_size: 128
  learning_starts: 1000
  gamma: 0.995
  train_freq: 8
  gradient_steps: 1
  ent_coef: 'auto_0.01'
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
  <<: *crossq-defaults
