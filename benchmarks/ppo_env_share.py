"""The env's share of PPO's wall time on BLFPendulum-v0 (issue: ≤ 10 %).

    python benchmarks/ppo_env_share.py [--timesteps 40000] [--action-repeat 1|10]

Trains PPO with the recipe's settings (nsmooth.agents.rl.train: the YAML file of the rate, 8 envs,
VecNormalize; action repeat 1: 1 kHz, 10: 100 Hz) and times, with ``time.perf_counter``,
everything the env side does:

* every ``step_wait`` and ``reset`` of the training vec env
  (:class:`nsmooth.agents.rl.vec_env.TrackingVecEnv`: action rescaling, the physics, funnel and reward of
  all envs and the whole repeat, infos, episode records, same-step resets);
* with ``--wrappers``, instead, every ``step`` and ``reset`` of each training env as SB3's
  ``DummyVecEnv`` calls it, i.e. the whole stack ``nsmooth.agents.rl.train.make_train_env`` builds
  (``RescaleAction`` → ``ActionRepeat`` → ``TrackingEnv``), under ``Monitor``;
* every ``TrackingEnv`` step and reset outside those (the final paper-scenario evaluation).

Prints that time as a share of the ``train`` wall time, after loading (or compiling, once per
machine) the kernels outside it. The rest is SB3 (rollout collection,
``VecNormalize``, PPO updates) and torch.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import gymnasium as gym
import numpy as np

import nsmooth.agents.rl.train as train_module
import nsmooth_envs.env as env_module
from nsmooth.agents.rl.train import TrainConfig, train
from nsmooth.agents.rl.vec_env import TrackingVecEnv


class _Timer:
    def __init__(self) -> None:
        self.seconds, self.agent_steps, self.depth = 0.0, 0, 0

    def timed(self, fn, *args, **kwargs):
        if self.depth:  # already inside a timed call
            return fn(*args, **kwargs)
        self.depth += 1
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0
            self.depth -= 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=40_000)
    parser.add_argument("--action-repeat", type=int, default=1, help="1: 1 kHz agents, 10: 100 Hz")
    parser.add_argument(
        "--wrappers", action="store_true", help="train through make_vec_env and the wrapper stack instead"
    )
    args = parser.parse_args()
    warm = TrackingVecEnv("BLFPendulum-v0", 2, args.action_repeat)  # load (or compile) the kernels untimed
    warm.reset()
    warm.step(np.zeros((2, 2)))
    timer = _Timer()

    class TimedEnv(gym.Wrapper):
        def step(self, action):
            timer.agent_steps += 1
            return timer.timed(self.env.step, action)

        def reset(self, **kwargs):
            return timer.timed(self.env.reset, **kwargs)

    original_make = train_module.make_train_env
    train_module.make_train_env = lambda config, lam=0.0: TimedEnv(original_make(config, lam))
    if args.wrappers:
        from stable_baselines3.common.env_util import make_vec_env

        train_module.make_vec_train_env = lambda config, n: make_vec_env(
            lambda: train_module.make_train_env(config), n_envs=n, seed=config.seed
        )
    else:
        step_wait, reset = TrackingVecEnv.step_wait, TrackingVecEnv.reset

        def timed_step_wait(self):
            timer.agent_steps += self.num_envs
            return timer.timed(step_wait, self)

        TrackingVecEnv.step_wait = timed_step_wait
        TrackingVecEnv.reset = lambda self: timer.timed(reset, self)
    cls = env_module.TrackingEnv
    original_held, original_step, original_reset = cls.step_held, cls.step, cls.reset

    cls.step_held = lambda self, action, repeat: timer.timed(original_held, self, action, repeat)
    cls.step = lambda self, action: timer.timed(original_step, self, action)
    cls.reset = lambda self, **kwargs: timer.timed(original_reset, self, **kwargs)
    with tempfile.TemporaryDirectory() as out:
        config = TrainConfig(
            algo="PPO",
            timesteps=args.timesteps,
            out=out,
            eval_every=0,
            checkpoint_every=0,
            tensorboard=False,
            action_repeat=args.action_repeat,
        )
        start = time.perf_counter()
        train(config)
        wall = time.perf_counter() - start
    print(
        f"PPO at action repeat {args.action_repeat}: {timer.agent_steps} agent steps in {wall:.1f} s; "
        f"the env side {timer.seconds:.2f} s = {100 * timer.seconds / wall:.1f} % of the wall time "
        f"(target <= 10 %)"
    )


if __name__ == "__main__":
    main()
