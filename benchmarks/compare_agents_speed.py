"""How much faster ``nsmooth compare`` runs the shipped agents' rows: the seeds of each group stacked
in one rollout with the lean deterministic forward (now), against one rollout per seed through
SB3's ``_predict`` (before), in the same process, alternating rounds; the rows must be equal.

    python benchmarks/compare_agents_speed.py [--plant pendulum] [--seconds 2] [--rounds 3]

Prints each round's wall times and the ratio before / now (median and range over rounds).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import nsmooth_envs
from nsmooth.agents.compare.agent_folders import agent_factories
from nsmooth.agents.compare.run import _Run, _run_one, compare_plant, env_kwargs
from nsmooth.agents.rl import trained
from nsmooth.agents.rl.config import AGENTS_ROOT


def _before(env_id: str, factories: dict, seconds: float) -> list[dict]:
    """One rollout per seed, SB3's ``_predict`` (the lean mode switched off)."""
    mode_of = trained._EvalForward.__dict__["_mode_of"]  # the staticmethod itself
    trained._EvalForward._mode_of = staticmethod(lambda policy: None)
    try:
        kwargs = env_kwargs(0.0, None, seconds)
        options = {"transient": 2.0, "record": True}
        rows = []
        for name, factory in factories.items():
            ((row, _),) = _run_one(_Run(env_id, 1, 0, kwargs, options, False), name, factory).values()
            rows.append(row)
        return rows
    finally:
        trained._EvalForward._mode_of = mode_of


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plant", default="pendulum")
    parser.add_argument("--seconds", type=float, default=2.0, help="episode length, s")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    env_id = nsmooth_envs.env_id_of(args.plant)
    factories = agent_factories(str(AGENTS_ROOT / args.plant), env_id)
    print(f"{env_id}: {len(factories)} shipped agents, {args.seconds:g} s episodes")
    ratios = []
    for r in range(args.rounds):
        start = time.perf_counter()
        old = _before(env_id, factories, args.seconds)
        t_old = time.perf_counter() - start
        start = time.perf_counter()
        new, _ = compare_plant(env_id, factories, episode_seconds=args.seconds, progress=False)
        t_new = time.perf_counter() - start
        new = [row for row in new if "IQM" not in row["policy"]]
        same = json.dumps(old, sort_keys=True) == json.dumps(new, sort_keys=True)
        ratios.append(t_old / t_new)
        print(f"round {r}: before {t_old:.1f} s, now {t_new:.1f} s, ratio {ratios[-1]:.2f}, equal: {same}")
    lo, mid, hi = min(ratios), statistics.median(ratios), max(ratios)
    print(f"ratio before / now: median {mid:.2f} [{lo:.2f}, {hi:.2f}]")


if __name__ == "__main__":
    main()
