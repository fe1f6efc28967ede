"""How much faster ``nsmooth compare`` runs the shipped agents' rows now: each group's seeds as one
compiled closed loop (the compiled actor, :mod:`nsmooth.agents.rl.loop`), against one rollout per
seed stepping through ``predict`` with torch's forward pass (the lean deterministic mode of
``_EvalForward``, what loaded agents ran before), in the same process, alternating rounds. The
two forward passes agree to float32 rounding, not bitwise: the script prints the largest relative
difference of the rows' steady RMS and whether every row's failures and violations agree.

    python benchmarks/compare_agents_speed.py [--plant pendulum] [--seconds 4] [--rounds 3]

Prints each round's wall times and the ratio before / now (median and range over rounds).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import nsmooth_envs
from nsmooth.agents.compare.agent_folders import agent_factories
from nsmooth.agents.compare.run import _Run, _run_one, compare_plant, env_kwargs
from nsmooth.agents.rl.agent_file import load_policy, read_agent
from nsmooth.agents.rl.config import AGENTS_ROOT
from nsmooth.agents.rl.trained import _EvalForward, load_agent


def _torch_agent(folder):
    """The agent in ``folder`` acting through torch (no compiled actor, so no compiled loop)."""

    def make(env):
        agent = load_agent(folder, env)
        agent.actor = None
        agent._forward = _EvalForward(load_policy(folder, read_agent(folder)[1])).predict
        return agent

    return make


def _before(env_id: str, factories: dict, seconds: float) -> list[dict]:
    """One rollout per seed, torch's forward pass through ``predict``."""
    kwargs = env_kwargs(0.0, None, seconds)
    options = {"transient": 2.0, "record": True}
    rows = []
    for name, factory in factories.items():
        run = _Run(env_id, 1, 0, kwargs, options, False)
        ((row, _),) = _run_one(run, name, _torch_agent(factory.folder)).values()
        rows.append(row)
    return rows


def _agree(old: list[dict], new: list[dict]) -> tuple[float, bool]:
    """The largest relative difference of the steady RMS, and whether failures and violations agree."""
    worst, same = 0.0, True
    for a, b in zip(old, new, strict=True):
        same &= a["failed"] == b["failed"] and a["violating_episodes"] == b["violating_episodes"]
        for x, y in zip(a["rms_e_ss"], b["rms_e_ss"], strict=True):
            if math.isfinite(x) and math.isfinite(y) and x:
                worst = max(worst, abs(x - y) / abs(x))
    return worst, same


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plant", default="pendulum")
    parser.add_argument(
        "--seconds", type=float, default=4.0, help="episode length, s (past the 2 s transient)"
    )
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
        worst, same = _agree(old, new)
        ratios.append(t_old / t_new)
        print(
            f"round {r}: before {t_old:.1f} s, now {t_new:.1f} s, ratio {ratios[-1]:.2f}; "
            f"RMS within {worst:.2g} relative, failures and violations agree: {same}"
        )
    lo, mid, hi = min(ratios), statistics.median(ratios), max(ratios)
    print(f"ratio before / now: median {mid:.2f} [{lo:.2f}, {hi:.2f}]")


if __name__ == "__main__":
    main()
