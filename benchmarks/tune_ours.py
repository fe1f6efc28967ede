"""Tune FUNNEL-CT-KF's free parameters on tuning data only (docs/controllers.md#funnel-ct-kf).

    python benchmarks/tune_ours.py [--plant pendulum,scorbot] [--trials 30] [--episodes 48]
                                   [--out results/tuning]

What is tuned on: seeds below ``nsmooth_envs.scenarios.TUNING_SEEDS_END`` and, of those, only
``0 … 899`` (900–999 are held out for the development evaluation; no benchmark seed ≥ 10 000 is
touched). Two sets per plant, each a batched ``gymnasium.make_vec(..., vectorization_mode=
"vector_entry_point")`` run of 10 s episodes, evaluated by :func:`combo_eval.evaluate` (violation
read from ``info``: the true error on or outside a bound):

* ``combo``: the combination of issue 24 (``action_delay=1``, 14-bit encoder, ``param_spread=0.3``,
  ``reference="smooth_random"``, paper q0), seeds ``0 … E−1``;
* ``nominal``: the nominal plant, paper reference, the initial error of every joint uniform in
  ±95 % of the funnel (``Scenario.initial_error = 0.95`` through
  :func:`nsmooth_envs.scenarios.initial_q0`), seeds ``500 … 500+E/2−1``.

Objective (minimised): ``violating episodes (both sets) + mean max ξ + 10 · max(0, share of steps
at the torque bound − 0.05)``: no ξ margin buys a violating episode, and a torque that rides the
bound is penalised before the acceptance's 10 % limit.

Space: ω ∈ [20, 200] rad/s (log; ``ω h ≤ 0.2`` at 1 kHz, the rule of
:data:`nsmooth.controllers.classical.BANDWIDTH_PER_SAMPLE`), ζ ∈ [0.6, 1.5], the estimator's σw ∈
[1e2, 1e5] rad/s³/√Hz (log), the aim's rate λ ∈ [0.5, 20] /s (log). Optuna's TPE (seed 0), the
first trial the hand-set start. Writes ``results/tuning/<plant>/FUNNEL-CT-KF.json`` (strict JSON,
atomically): the command, every trial, the best parameters, which are the defaults
``FUNNEL_CT_GAINS`` in :mod:`nsmooth.controllers.funnel_ct`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from nsmooth import controllers
from nsmooth_envs.files import write_json
from nsmooth_envs.scenarios import TUNING_SEEDS_END, Scenario, initial_q0

sys.path.insert(0, str(Path(__file__).resolve().parent))
from combo_eval import COMBO, evaluate  # noqa: E402

NAME = "FUNNEL-CT-KF"
START = {"omega": 60.0, "zeta": 1.0, "disturbance_std": 3e3, "centre_rate": 5.0}
HELD_OUT = 900
"""Seeds from here to ``TUNING_SEEDS_END`` are the development evaluation's, never tuned on."""


def nominal_options(plant: str, seeds: list[int]) -> dict[str, Any]:
    """Reset options with a random initial error within 95 % of the funnel per seed."""
    scenario = Scenario("tune", "tuning", len(seeds), seeds=tuple(seeds), initial_error=0.95)
    return {"q0": initial_q0(scenario, plant)}


def score(plant: str, params: dict[str, float], episodes: int) -> dict[str, Any]:
    """The objective of the module docstring for one parameter set."""
    combo_seeds = list(range(episodes))
    nominal_seeds = list(range(500, 500 + episodes // 2))
    assert max(combo_seeds + nominal_seeds) < HELD_OUT <= TUNING_SEEDS_END

    def factory(env: Any) -> Any:
        return controllers.make(NAME, env, **params)

    combo = evaluate(factory, plant, combo_seeds, **COMBO)
    nominal = evaluate(factory, plant, nominal_seeds, options=nominal_options(plant, nominal_seeds))
    violating = combo["k"] + nominal["k"] + 2 * (combo["fails"] + nominal["fails"])
    mean_xi = float(np.mean(np.concatenate([combo["max_xi"], nominal["max_xi"]])))
    bound = max(combo["bound_share"], nominal["bound_share"])
    value = violating + min(mean_xi, 5.0) + 10 * max(0.0, bound - 0.05)
    return {
        "params": params,
        "score": value,
        "violating_combo": combo["k"],
        "violating_nominal": nominal["k"],
        "failed": combo["fails"] + nominal["fails"],
        "mean_max_xi": mean_xi,
        "bound_share": bound,
    }


def select(records: list[dict[str, Any]]) -> dict[str, Any]:
    """The chosen trial: among those within 0.01 of the best score with no violating or failed
    episode, the one with the lowest ω (the most margin to the sampling and the latency: the
    score's ξ term is flat once no episode violates, its max is the initial error's at t = 0);
    the best score if none is clean."""
    best = min(records, key=lambda r: r["score"])
    clean = [
        r
        for r in records
        if r["score"] <= best["score"] + 0.01
        and r["violating_combo"] + r["violating_nominal"] + r["failed"] == 0
    ]
    return min(clean, key=lambda r: r["params"]["omega"]) if clean else best


def reselect(path: Path) -> dict[str, Any]:
    """Re-apply :func:`select` to a result file's trials (a search stopped early keeps its file)."""
    import json

    result = json.loads(path.read_text())
    result["best"] = select(result["trials"])
    write_json(path, result)
    return result


def tune(plant: str, trials: int, episodes: int, path: Path) -> dict[str, Any]:
    """Optuna TPE over the module docstring's space; every trial recorded, the file rewritten
    after each (a killed search keeps what it found)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=0))
    study.enqueue_trial(START)
    records: list[dict[str, Any]] = []

    def objective(trial: Any) -> float:
        params = {
            "omega": trial.suggest_float("omega", 20.0, 200.0, log=True),
            "zeta": trial.suggest_float("zeta", 0.6, 1.5),
            "disturbance_std": trial.suggest_float("disturbance_std", 1e2, 1e5, log=True),
            "centre_rate": trial.suggest_float("centre_rate", 0.5, 20.0, log=True),
        }
        t0 = time.perf_counter()
        record = score(plant, params, episodes)
        record["seconds"] = time.perf_counter() - t0
        records.append(record)
        print(
            f"{plant} trial {len(records):3d}: score {record['score']:.3f} combo {record['violating_combo']} "
            f"nominal {record['violating_nominal']} xi {record['mean_max_xi']:.3f} "
            f"bound {100 * record['bound_share']:.1f} % {params}",
            flush=True,
        )
        write_json(path, result())
        return record["score"]

    def result() -> dict[str, Any]:
        best = select(records)
        return {
            "controller": NAME,
            "plant": plant,
            "command": " ".join(sys.argv),
            "sampler": "optuna TPE seed 0",
            "tuning_seeds": {
                "combo": [0, episodes],
                "nominal_initial_error_0.95": [500, 500 + episodes // 2],
            },
            "held_out_seeds": [HELD_OUT, TUNING_SEEDS_END],
            "objective": __doc__.split("Objective")[1].split("Space")[0].strip(),
            "trials": records,
            "best": best,
            "complete": len(records) == trials,
        }

    study.optimize(objective, n_trials=trials)
    return result()


def main(argv: list[str] | None = None) -> int:
    """CLI of the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default="pendulum,scorbot")
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=48)
    ap.add_argument("--out", default="results/tuning")
    ap.add_argument("--reselect", action="store_true", help="re-apply the selection rule to existing files")
    args = ap.parse_args(argv)
    for plant in args.plant.split(","):
        path = Path(args.out) / plant / f"{NAME}.json"
        if args.reselect:
            print(f"{plant}: {reselect(path)['best']['params']}")
            continue
        result = tune(plant, args.trials, args.episodes, path)
        print(f"{plant}: best {result['best']['params']} score {result['best']['score']:.3f} -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
