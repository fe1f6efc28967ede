"""The env's share of PPO's wall time on BLFPendulum-v0 (issue: ≤ 10 %).

    python benchmarks/ppo_env_share.py [--timesteps 40000]

Trains PPO with the recipe's settings (agents.train: 8 envs, action repeat 10, VecNormalize) and
times, with ``time.perf_counter``, everything the env side does:

* every ``step`` and ``reset`` of each training env *as SB3's vec env calls it*, i.e. the whole
  stack ``agents.train.make_train_env`` builds (``RescaleAction`` → ``ActionRepeat`` →
  ``TrackingEnv``: wrappers, physics, funnel and reward);
* every ``TrackingEnv`` step and reset outside those (the final paper-scenario evaluation).

Prints that time as a share of the ``train`` wall time. The rest is SB3 (rollout collection,
``Monitor``, ``VecNormalize``, PPO updates) and torch.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import gymnasium as gym

import agents.train as train_module
import nsmooth_envs.env as env_module
from agents.train import TrainConfig, train


class _Timer:
    def __init__(self) -> None:
        self.seconds, self.agent_steps, self.plant_steps, self.depth = 0.0, 0, 0, 0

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
    args = parser.parse_args()
    timer = _Timer()

    class TimedEnv(gym.Wrapper):
        def step(self, action):
            timer.agent_steps += 1
            return timer.timed(self.env.step, action)

        def reset(self, **kwargs):
            return timer.timed(self.env.reset, **kwargs)

    original_make = train_module.make_train_env
    train_module.make_train_env = lambda config, lam=0.0: TimedEnv(original_make(config, lam))
    cls = env_module.TrackingEnv
    original_held, original_reset = cls.step_held, cls.reset

    def held(self, action, repeat):
        timer.plant_steps += repeat
        return timer.timed(original_held, self, action, repeat)

    cls.step_held = held
    cls.reset = lambda self, **kwargs: timer.timed(original_reset, self, **kwargs)
    with tempfile.TemporaryDirectory() as out:
        config = TrainConfig(algo="PPO", timesteps=args.timesteps, out=out, eval_every=0,
                             checkpoint_every=0, tensorboard=False)  # fmt: skip
        start = time.perf_counter()
        train(config)
        wall = time.perf_counter() - start
    print(f"PPO {timer.agent_steps} agent steps (about {timer.plant_steps} plant steps) in {wall:.1f} s; "
          f"the env side {timer.seconds:.2f} s = {100 * timer.seconds / wall:.1f} % of the wall time "
          f"(target <= 10 %)")  # fmt: skip


if __name__ == "__main__":
    main()
