"""Monte-Carlo robustness through one vector env vs. the same episodes one by one.

    python benchmarks/montecarlo.py [--episodes 1000] [--one-by-one 40] [--spread 0.2] [--out DIR]

Runs BLF-CESN-WO on ``--episodes`` randomized pendulums (``param_spread``) as ``nsmooth compare
--randomize`` does (one ``make_vec`` of that size, one batched controller), then the first
``--one-by-one`` of the same episodes one at a time in a single env (same seeds, so the same
plants), checks that their metrics agree, and prints the wall time of each and the ratio
(one-by-one time per episode × episodes ÷ batched time). ``--out DIR``: also the batched run's
``DIR/montecarlo.png``, as ``nsmooth compare --randomize`` draws it.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import nsmooth_envs  # noqa: F401  (registers the ids)
from nsmooth import controllers
from nsmooth_envs.evaluation import rollout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--one-by-one", type=int, default=40)
    parser.add_argument("--spread", type=float, default=0.2)
    parser.add_argument("--name", default="BLF-CESN-WO")
    parser.add_argument("--out", default=None, help="write the batched run's montecarlo.png here")
    args = parser.parse_args()

    start = time.perf_counter()
    venv = gym.make_vec("BLFPendulum-v0", args.episodes, param_spread=args.spread)
    batch = rollout(controllers.make(args.name, venv), venv, seed=0)
    batched = time.perf_counter() - start

    start = time.perf_counter()
    for k in range(args.one_by_one):
        env = gym.make("BLFPendulum-v0", param_spread=args.spread)
        single = rollout(controllers.make(args.name, env), env, seed=k)
        assert np.array_equal(single.metrics["rms_e"][0], batch.metrics["rms_e"][k]), k
    per_episode = (time.perf_counter() - start) / args.one_by_one

    if args.out:
        from pathlib import Path

        from nsmooth.agents.compare.montecarlo import montecarlo_figure

        meta = {"episodes": args.episodes, "randomize": args.spread, "transient": 2.0}
        Path(args.out).mkdir(parents=True, exist_ok=True)
        print(montecarlo_figure(Path(args.out), "BLFPendulum-v0", {args.name: batch}, meta))
    violating = int(np.sum(batch.metrics["violation_steps"] > 0))
    print(
        f"{args.episodes} episodes of {args.name}, pendulum, ±{100 * args.spread:.0f} % plants: "
        f"batched {batched:.1f} s ({violating} leave the funnel); one by one {per_episode:.2f} s "
        f"per episode (measured on {args.one_by_one}, identical metrics) → "
        f"{per_episode * args.episodes:.0f} s; ratio {per_episode * args.episodes / batched:.1f}×"
    )


if __name__ == "__main__":
    main()
