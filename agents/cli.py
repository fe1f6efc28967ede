"""``nsmooth``: the command line.

``nsmooth compare`` runs each available policy on each plant's paper scenario through the
batched env and prints the funnel statistics. Until the paper's controllers land it compares
the open-loop plant (zero torque) with a PD baseline.
"""

from __future__ import annotations

import argparse
import sys
import time

import gymnasium as gym
import numpy as np

import controllers
import nsmooth_envs

POLICIES = {"zero": controllers.ZeroTorque, "PD": controllers.PD}


def run_paper_scenario(env_id: str, policy_name: str, seed: int = 0) -> dict:
    """One paper-scenario episode; funnel statistics from ``info`` at every step."""
    env = gym.make_vec(env_id, 1)
    policy = POLICIES[policy_name](env)
    obs, info = env.reset(seed=seed)
    dt = env.unwrapped.dt
    errors, violations, xis = [], [], []
    reason = ""
    for _ in range(env.unwrapped.episode_steps):
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        errors.append(info["tracking_error"][0])
        violations.append(info["violation"][0])
        xis.append(info["xi"][0])
        if terminated[0] or truncated[0]:
            reason = str(info.get("termination_reason", [""])[0]) if terminated[0] else ""
            break
    e, v = np.array(errors), np.array(violations)
    t = dt * np.arange(1, len(e) + 1)
    late = t > 2.0
    first = np.flatnonzero(v.any(axis=1))
    return {
        "env": env_id, "policy": policy_name, "seconds": round(float(t[-1]), 3),
        "violation_steps": int(v.any(axis=1).sum()),
        "violation_fraction": round(float(v.any(axis=1).mean()), 4),
        "first_exit_s": round(float(t[first[0]]), 3) if first.size else float("nan"),
        "max_xi": np.max(np.array(xis), axis=0).round(3).tolist(),
        "rms_e": np.sqrt(np.mean(e**2, axis=0)).round(4).tolist(),
        "rms_e_after_2s": (np.sqrt(np.mean(e[late] ** 2, axis=0)).round(4).tolist()
                           if late.any() else [float("nan")] * 2),  # fmt: skip
        "terminated": reason,
    }


def _compare(args: argparse.Namespace) -> int:
    ids = [i for i, plant in nsmooth_envs.ENV_IDS.items() if args.plant in ("all", plant)]
    rows = []
    start = time.perf_counter()
    for env_id in ids:
        for name in POLICIES:
            rows.append(run_paper_scenario(env_id, name, args.seed))
    cols = ("env", "policy", "seconds", "violation_steps", "violation_fraction", "first_exit_s",
            "max_xi", "rms_e", "rms_e_after_2s", "terminated")  # fmt: skip
    cells = [[str(r[c]) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[k]) for row in cells)) for k, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)))
    for row in cells:
        print("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)))
    print(f"(paper scenarios, seed {args.seed}, {time.perf_counter() - start:.1f} s; the paper's "
          "BLF/QLF controllers join this table with the controllers issue)")  # fmt: skip
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nsmooth", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    compare = sub.add_parser("compare", help="policies on the paper scenarios, funnel statistics")
    compare.add_argument("--plant", choices=["all", *nsmooth_envs.ENV_IDS.values()], default="all")
    compare.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.command == "compare":
        return _compare(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
