"""Re-run a few leaderboard cells with a loop of its own and compare them with the leaderboard.

    python benchmarks/check_cells.py results/benchmark/scorbot/leaderboard.json LQR:combo PID-DZ:initial-error

The loop uses neither the benchmark's code (``nsmooth.agents.benchmark``) nor the package's rollout
and metrics (``nsmooth_envs.evaluation``): it reads the scenario (env kwargs, seeds, initial
states) from the leaderboard's JSON, rebuilds the initial errors from the rule the benchmark
documents (docs/benchmark/index.md#scenarios: magnitudes from ``default_rng([0xE0, seed])``,
signs cycling over the four quadrants), steps a ``gymnasium.make_vec`` env with the controller
from ``nsmooth.controllers.make``, and counts by its own test: an episode violates where the
tracking error reaches a funnel bound (``e >= upper`` or ``e <= lower``) or the episode ends
early; a step saturates where a joint's commanded torque is at ±u_max. An untold delay
(``untold``) is hidden by building the controller from the nominal plant with no delay.
Prints, per cell, the leaderboard's violating count and saturated share beside its own.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import gymnasium as gym
import numpy as np

import nsmooth_envs  # noqa: F401  (registers the env ids)
from nsmooth import controllers

SIGNS = ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0))


def initial_q0(scenario: dict, env) -> np.ndarray | None:
    """The episodes' initial angles, by the documented rule (None: the paper's q0)."""
    frac = scenario["initial_error"]
    if not frac:
        return None
    inner = env.unwrapped
    psi0 = np.asarray(inner.funnel.psi0, dtype=float)
    obs, _ = env.reset(seed=scenario["seeds"])  # yd(0) from the observation of a plain reset
    names = inner.obs_names
    yd0 = obs[:, [names.index("yd_0"), names.index("yd_1")]]
    e0 = np.array(
        [
            np.abs(np.random.default_rng([0xE0, s]).uniform(-frac, frac, 2)) * SIGNS[k % 4]
            for k, s in enumerate(scenario["seeds"])
        ]
    )
    return yd0 + e0 * psi0


def run_cell(env_id: str, scenario: dict, name: str) -> tuple[int, float, int]:
    """(violating episodes, saturated share of steps, failed episodes) of ``name`` by this loop."""
    kwargs = {k: (tuple(v) if isinstance(v, list) else v) for k, v in scenario["env_kwargs"].items()}
    n = len(scenario["seeds"])
    env = gym.make_vec(env_id, n, vectorization_mode="vector_entry_point", **kwargs)
    options = {"q0": q0} if (q0 := initial_q0(scenario, env)) is not None else None
    plant = controllers.NominalPlant.from_env(env)
    if "action_delay" in scenario.get("untold", []):
        plant = dataclasses.replace(plant, action_delay=0)
    base, kf = (name[:-3], True) if name.endswith("+KF") else (name, False)
    extra = {"estimator": "kalman"} if kf else {}
    if base in controllers.VARIANTS:
        extra["safe_mode"] = True
    ctrl = controllers.make(base, plant, **extra)
    obs, _ = env.reset(seed=scenario["seeds"], options=options)
    u_max = float(env.single_action_space.high[0])
    state, start = None, np.ones(n, bool)
    alive, violated, failed = np.ones(n, bool), np.zeros(n, bool), np.zeros(n, bool)
    steps = saturated = 0
    while alive.any():
        action, state = ctrl.predict(obs, state, start)
        start[:] = False
        obs, _, terminated, truncated, info = env.step(action)
        e, lo, hi, u = (
            info["tracking_error"],
            info["funnel_lower"],
            info["funnel_upper"],
            info["commanded_torque"],
        )
        violated |= alive & np.any((e >= hi) | (e <= lo), axis=1)
        steps += int(alive.sum())
        saturated += int(np.sum(alive & np.any(np.abs(u) >= u_max * (1 - 1e-12), axis=1)))
        reasons = info.get("termination_reason", np.full(n, ""))
        fell = alive & terminated & np.isin(reasons, ("nonfinite_state", "joint_limit"))
        failed |= fell
        alive &= ~(terminated | truncated)
    env.close()
    return int((violated | failed).sum()), saturated / steps, int(failed.sum())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("leaderboard", help="a leaderboard.json")
    parser.add_argument("cells", nargs="+", help="CONTENDER:SCENARIO")
    args = parser.parse_args(argv)
    board = json.load(open(args.leaderboard, encoding="utf-8"))
    scenarios = {s["name"]: s for s in board["scenarios"]}
    worst = 0
    for spec in args.cells:
        name, _, scenario = spec.rpartition(":")
        cell = board["cells"][name][scenario]
        mine = run_cell(board["env_id"], scenarios[scenario], name)
        same = (
            mine[0] == cell["violating"]
            and abs(mine[1] - cell["saturated"]) < 1e-12
            and mine[2] == cell["failed"]
        )
        worst |= not same
        print(
            f"{name} on {scenario}: leaderboard {cell['violating']}/{cell['episodes']} violating, "
            f"sat {cell['saturated']:.4f}, {cell['failed']} failed | this loop {mine[0]}, sat {mine[1]:.4f}, "
            f"{mine[2]} failed | {'same' if same else 'DIFFERENT'}",
            flush=True,
        )
    return int(worst)


if __name__ == "__main__":
    sys.exit(main())
