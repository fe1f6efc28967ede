"""Tune the fielded classical controllers (PID-DZ, CT-FF, LQR) on the benchmark's tuning scenario.

    python benchmarks/tune_classical.py [--plant pendulum,scorbot] [--trials 40] [--grid]
                                        [--controllers PID-DZ,CT-FF,LQR] [--out results/tuning]

What is tuned on: only :data:`nsmooth_envs.scenarios.TUNING` (docs/benchmark/index.md#tuning):
the nominal plant, the paper's reference, an initial error within 80 % of the funnel (signs
balanced), 16 episodes on seeds 0–15, below ``TUNING_SEEDS_END``; no column of the benchmark
shares an episode with it, so no contender is scored on its tuning data. Each trial runs the 16
episodes batched through :func:`nsmooth_envs.evaluation.rollout` in a
``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")`` env, as the benchmark runs a
column, and is scored with the benchmark's own cell (:func:`nsmooth.agents.benchmark.cells.summarise`).

Objective (minimised): violating episodes first, a chattering cell (the benchmark's flag: torque
at its bound more than 10 % of the steps, or its total variation above 20 u_max per second)
counting as if every episode violated, then the steady-state RMS error with an effort term::

    J = rms_ss / 1 mrad + saturated / 0.10 + tv_rate / (20 u_max)
    score = violating + (episodes if chattering else 0) + J / (1 + J)

(``J / (1 + J) < 1``: no RMS or effort gain buys a violating episode; the effort terms are 1 at
the chattering thresholds, so a loop that nears them pays as for 1 mrad of RMS). A failed episode
is violating and its RMS infinite.

Search spaces (gains per joint from a few physical numbers, each joint's nominal inertia ``J_i``
the diagonal of ``M(0)``; the closed-loop bandwidth ω is kept at or below ~1/30 of the sampling
rate, 200 rad/s at 1 kHz, the usual rule for a sampled loop, so the search cannot buy nominal RMS
with a loop on the edge of stability):

* ``PID-DZ``: ``kp = J ω²``, ``kd = 2 ζ ω J``, ``ki = kp / Ti``; ω ∈ [10, 200] rad/s (log),
  ζ ∈ [0.5, 2], Ti ∈ [0.01, 2] s (log).
* ``CT-FF``: ``kp = ω²``, ``kd = 2 ζ ω`` (acceleration gains); ω ∈ [10, 200] rad/s (log),
  ζ ∈ [0.5, 2].
* ``LQR``: Bryson tolerances ``angle_tol`` ∈ [0.005°, 2°] (log), ``rate_tol`` ∈ [0.05, 50] °/s
  (log), both joints alike; ``torque_tol`` fixed at 10 % of the torque bound (only the ratios
  of the weights matter).

The search: optuna's TPE sampler (seed 0) when optuna is installed, with the first trial at the
hand-set starting point; else (or with ``--grid``) a fixed grid over the same space. The result
is written to ``results/tuning/<plant>/classical.json`` and ``classical.md`` (atomically, with
:mod:`nsmooth_envs.files`): the command, the sampler, every trial and the best gains, which are
the defaults in :mod:`nsmooth.controllers.classical` and :mod:`nsmooth.controllers.lqr`
(``tests/test_classical.py``
checks that they match).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nsmooth_envs
from nsmooth import controllers
from nsmooth.agents.benchmark.cells import CHATTER_SATURATED, CHATTER_TV_RATE, summarise
from nsmooth_envs import env_id_of
from nsmooth_envs.evaluation import rollout
from nsmooth_envs.files import atomic_write_text, write_json
from nsmooth_envs.plants import get_plant
from nsmooth_envs.scenarios import TUNING, TUNING_SEEDS_END

assert max(TUNING.episode_seeds) < TUNING_SEEDS_END
RMS_SCALE = 1e-3
"""rad: the RMS at which the objective's second term is one half."""

# name: {parameter: (low, high, log scale)}
SPACES: dict[str, dict[str, tuple[float, float, bool]]] = {
    "PID-DZ": {"omega": (10.0, 200.0, True), "zeta": (0.5, 2.0, False), "Ti": (0.01, 2.0, True)},
    "CT-FF": {"omega": (10.0, 200.0, True), "zeta": (0.5, 2.0, False)},
    "LQR": {"angle_tol_deg": (0.005, 2.0, True), "rate_tol_deg": (0.05, 50.0, True)},
    "FUNNEL-CT-KF": {
        "omega": (10.0, 200.0, True),
        "zeta": (0.5, 2.0, False),
        "disturbance_std": (100.0, 1e5, True),
        "centre_rate": (0.5, 50.0, True),
    },
    "BLF-CESN-WO": {
        "c1": (1.0, 50.0, True),
        "c2": (2.0, 100.0, True),
        "gamma1": (1e-3, 1.0, True),
        "gamma2": (0.1, 10.0, True),
        "kappa1": (0.01, 1.0, True),
        "gamma_rho1": (0.1, 10.0, True),
    },
}
START = {
    "PID-DZ": {"omega": 80.0, "zeta": 1.0, "Ti": 0.1},
    "CT-FF": {"omega": 80.0, "zeta": 1.0},
    "LQR": {"angle_tol_deg": 0.5, "rate_tol_deg": 5.0},
    "FUNNEL-CT-KF": {"omega": 60.0, "zeta": 1.0, "disturbance_std": 3e3, "centre_rate": 5.0},
    "BLF-CESN-WO": {"c1": 5.0, "c2": 10.0, "gamma1": 0.01, "gamma2": 1.0, "kappa1": 0.1, "gamma_rho1": 1.0},
}
"""The hand-set first trial (the LQR's: the Bryson weights of the outside check, 0.5° / 5 °/s)."""
GRID_LEVELS = {"PID-DZ": 4, "CT-FF": 7, "LQR": 7, "FUNNEL-CT-KF": 3, "BLF-CESN-WO": 2}
"""Levels per parameter of the fallback grid (64, 49 and 49 points)."""


EDGE = 0.02
"""A best point within this share of a search box's bound (in its own scale) is reported as at
the bound: the search wanted more (for ``omega``, the bandwidth cap)."""


def at_bounds(name: str, x: dict[str, float]) -> list[str]:
    """The parameters of ``x`` at (within :data:`EDGE` of) a bound of ``name``'s search box."""
    hits = []
    for key, (lo, hi, log) in SPACES[name].items():
        f = (lambda v: math.log(v)) if log else (lambda v: v)
        where = (f(x[key]) - f(lo)) / (f(hi) - f(lo))
        if where <= EDGE or where >= 1 - EDGE:
            hits.append(
                f"{key} at its {'lower' if where <= EDGE else 'upper'} bound {lo if where <= EDGE else hi:g}"
            )
    return hits


def gains_of(name: str, x: dict[str, float], plant: str) -> dict[str, Any]:
    """The controller's gains (per joint, plain floats) from a point of its search space."""
    spec = get_plant(plant)
    inertia = np.asarray(spec.nominal_inertia(spec.params_cls()))
    if name == "PID-DZ":
        kp = inertia * x["omega"] ** 2
        kd = 2 * x["zeta"] * x["omega"] * inertia
        return {"kp": _round(kp), "ki": _round(kp / x["Ti"]), "kd": _round(kd)}
    if name == "CT-FF":
        return {"kp": _round(x["omega"] ** 2), "kd": _round(2 * x["zeta"] * x["omega"])}
    if name == "FUNNEL-CT-KF":
        return {k: _round(v) for k, v in x.items()}
    if (
        name == "BLF-CESN-WO"
    ):  # both joints alike; kappa2 and gamma_rho2 follow step 1's (the paper's A10 pairs)
        gains = {k: _round([v, v]) for k, v in x.items()}
        gains["kappa2"], gains["gamma_rho2"] = gains["kappa1"], gains["gamma_rho1"]
        return gains
    torque_tol = 0.1 * spec.params_cls().torque_limit
    return {
        "angle_tol": _round(math.radians(x["angle_tol_deg"])),
        "rate_tol": _round(math.radians(x["rate_tol_deg"])),
        "torque_tol": _round(torque_tol),
    }


def _round(value: Any) -> Any:
    """Four significant digits (the defaults in code are written out from these)."""
    arr = np.asarray(value, float)
    out = [float(f"{v:.4g}") for v in arr.reshape(-1)]
    return out if arr.ndim else out[0]


def evaluate(name: str, plant: str, gains: dict[str, Any]) -> dict[str, Any]:
    """The tuning scenario's episodes, the benchmark's cell and the score (module docstring)."""
    scenario = TUNING
    venv = gym.make_vec(
        env_id_of(plant), scenario.episodes, vectorization_mode="vector_entry_point", **scenario.env_kwargs
    )
    u_max = float(np.max(venv.single_action_space.high))
    try:
        result = rollout(
            controllers.make(name, venv, **gains),
            venv,
            seed=list(scenario.episode_seeds),
            options=scenario.options(plant),
            transient=scenario.transient,
        )
    finally:
        venv.close()
    cell = summarise(result, u_max=u_max)
    rms = cell["rms_ss"]
    effort = cell["saturated"] / CHATTER_SATURATED + cell["tv_rate"] / (CHATTER_TV_RATE * u_max)
    j = rms / RMS_SCALE + effort if math.isfinite(rms) and math.isfinite(effort) else math.inf
    score = (
        cell["violating"]
        + (cell["episodes"] if cell["chattering"] else 0)
        + (1.0 if math.isinf(j) else j / (1 + j))
    )
    return {
        "score": float(score),
        "violating": cell["violating"],
        "episodes": cell["episodes"],
        "rms_ss": rms,
        "max_xi": cell["max_xi"],
        "saturated": cell["saturated"],
        "tv_rate": cell["tv_rate"],
        "chattering": cell["chattering"],
        "failed": int(cell["failed"]),
        "error": cell["error"],
    }


def search_optuna(name: str, trials: int, objective: Callable[[dict[str, float]], float]) -> str:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=0))
    study.enqueue_trial(START[name])
    space = SPACES[name]
    study.optimize(
        lambda t: objective({k: t.suggest_float(k, lo, hi, log=log) for k, (lo, hi, log) in space.items()}),
        n_trials=trials,
    )
    return f"optuna {optuna.__version__} TPESampler(seed=0), {trials} trials, first at {START[name]}"


def search_grid(name: str, objective: Callable[[dict[str, float]], float]) -> str:
    space, levels = SPACES[name], GRID_LEVELS[name]
    axes = [
        np.geomspace(lo, hi, levels) if log else np.linspace(lo, hi, levels) for lo, hi, log in space.values()
    ]
    for point in itertools.product(*axes):
        objective(dict(zip(space, (float(v) for v in point), strict=True)))
    return f"grid, {levels} levels per parameter ({levels ** len(space)} points)"


def tune(name: str, plant: str, trials: int, grid: bool) -> dict[str, Any]:
    """Search ``name``'s space on ``plant``; every trial and the best."""
    log: list[dict[str, Any]] = []

    def objective(x: dict[str, float]) -> float:
        gains = gains_of(name, x, plant)
        outcome = evaluate(name, plant, gains)
        log.append({"x": {k: float(f"{v:.4g}") for k, v in x.items()}, "gains": gains, **outcome})
        print(
            f"  {name} {plant} #{len(log)}: {log[-1]['x']} -> violating {outcome['violating']}/"
            f"{outcome['episodes']}, rms_ss {outcome['rms_ss'] * 1e3:.3f} mrad, "
            f"sat {outcome['saturated']:.3f}, TV {outcome['tv_rate']:.3g}/s"
            f", chattering {outcome['chattering']}",
            flush=True,
        )
        return outcome["score"]

    start = time.perf_counter()
    try:
        method = search_grid(name, objective) if grid else search_optuna(name, trials, objective)
    except ImportError:
        method = search_grid(name, objective) + " (optuna not installed)"
    best = min(log, key=lambda r: r["score"])
    return {
        "controller": name,
        "method": method,
        "space": {k: list(v) for k, v in SPACES[name].items()},
        "best": best,
        "at_bounds": at_bounds(name, best["x"]),
        "trials": log,
        "seconds": round(time.perf_counter() - start, 1),
    }


def markdown(plant: str, command: str, results: list[dict[str, Any]]) -> str:
    lines = [
        f"# Tuning {', '.join(r['controller'] for r in results)} on {plant}",
        "",
        f"Command: `{command}`",
        "",
        f"Scenario: `{TUNING.name}` ({TUNING.description}); objective: violating episodes, a chattering "
        "cell as all violating, then RMS and effort (benchmarks/tune_classical.py).",
        "",
        "| controller | search | trials | best point | at a bound | gains | violating | max ξ "
        "| RMS ss (mrad) | sat | TV (N·m/s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        b = r["best"]
        lines.append(
            f"| {r['controller']} | {r['method']} | {len(r['trials'])} | {b['x']} | "
            f"{'; '.join(r['at_bounds']) or 'no'} | {b['gains']} | {b['violating']}/{b['episodes']} | "
            f"{b['max_xi']:.3f} | {b['rms_ss'] * 1e3:.3f} | {b['saturated']:.3f} | {b['tv_rate']:.3g} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--plant", default="pendulum,scorbot")
    parser.add_argument("--controllers", default="PID-DZ,CT-FF,LQR")
    parser.add_argument("--trials", type=int, default=40, help="optuna trials per controller")
    parser.add_argument("--grid", action="store_true", help="the fixed grid even if optuna is installed")
    parser.add_argument("--out", default="results/tuning")
    parser.add_argument(
        "--stem", default="classical", help="the result files' name: OUT/<plant>/STEM.json, .md"
    )
    args = parser.parse_args(argv)
    command = "python benchmarks/tune_classical.py " + " ".join(argv if argv is not None else sys.argv[1:])
    for plant in args.plant.split(","):
        nsmooth_envs.plant_of(env_id_of(plant))  # an unknown plant fails before any work
        results = [tune(name, plant, args.trials, args.grid) for name in args.controllers.split(",")]
        folder = Path(args.out) / plant
        folder.mkdir(parents=True, exist_ok=True)
        write_json(
            folder / f"{args.stem}.json",
            {
                "plant": plant,
                "command": command.strip(),
                "scenario": TUNING.to_dict(),
                "objective": "violating + (episodes if chattering) + J / (1 + J), "
                "J = rms_ss / 1 mrad + saturated / 0.10 + tv_rate / (20 u_max)",
                "results": results,
            },
        )
        atomic_write_text(folder / f"{args.stem}.md", markdown(plant, command.strip(), results))
        for r in results:
            print(f"{plant} {r['controller']}: best {r['best']['gains']} ({r['seconds']} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
