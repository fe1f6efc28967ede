"""The env's share of PPO's wall time on BLFPendulum-v0 (issue: ≤ 10 %).

    python benchmarks/ppo_env_share.py [--timesteps 40000]

Trains PPO with the recipe's settings (agents.train: 8 envs, action repeat 10, VecNormalize) and
times every call of the innermost ``TrackingEnv.step`` and ``reset`` (the physics, funnel and
reward) with ``time.perf_counter``; prints that time as a share of the ``learn`` wall time. The
rest is SB3 (rollout collection, PPO updates), torch, the wrappers and the periodic evaluation.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import nsmooth_envs.env as env_module
from agents.train import TrainConfig, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=40_000)
    args = parser.parse_args()
    spent = {"env": 0.0, "calls": 0}
    cls = env_module.TrackingEnv
    original_step, original_reset = cls.step, cls.reset

    def timed_step(self, action):
        t0 = time.perf_counter()
        out = original_step(self, action)
        spent["env"] += time.perf_counter() - t0
        spent["calls"] += 1
        return out

    def timed_reset(self, **kwargs):
        t0 = time.perf_counter()
        out = original_reset(self, **kwargs)
        spent["env"] += time.perf_counter() - t0
        return out

    cls.step, cls.reset = timed_step, timed_reset
    with tempfile.TemporaryDirectory() as out:
        config = TrainConfig(algo="PPO", timesteps=args.timesteps, out=out, eval_every=0,
                             checkpoint_every=0, tensorboard=False)  # fmt: skip
        start = time.perf_counter()
        train(config)
        wall = time.perf_counter() - start
    print(f"PPO {args.timesteps} agent steps ({spent['calls']} env steps) in {wall:.1f} s; the env "
          f"{spent['env']:.1f} s = {100 * spent['env'] / wall:.1f} % of the wall time (target <= 10 %)")


if __name__ == "__main__":
    main()
