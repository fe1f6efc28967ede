"""What a leaderboard cell is: one contender's episodes of one scenario reduced to the numbers
a control engineer reads (:func:`summarise`; docs/benchmark/index.md#cells).

* ``violating`` / ``share`` — episodes with at least one step outside the funnel, and their
  share, with the Wilson 95 % score interval ``share_ci``; a **failed** episode counts as
  violating (:func:`nsmooth_envs.evaluation.violating`);
* ``failed`` — episodes that fell, blew up (non-finite state, joint limit), whose controller
  faulted or raised, or whose controller could not even be built;
* ``rms_ss`` — the median over episodes of the steady-state RMS error over both joints,
  ``sqrt((rms_ss_1² + rms_ss_2²) / 2)``, rad; a failed episode counts as ``inf`` (so a cell where
  half the episodes failed reads ``inf``, never as good); NaN only where no episode has a steady
  state (episodes no longer than the transient);
* ``max_xi`` — the largest ξ over episodes and joints; a failed episode counts as at least 1
  (``inf`` if it has no finite ξ);
* ``peak_u`` — the largest |commanded torque| over episodes and joints, N·m;
* ``saturated`` — the share of all the cell's steps (episodes pooled) at which some joint's
  commanded torque sits at the bound ±u_max;
* ``tv_rate`` — the median over episodes of the torque's total variation per second, the larger
  of the two joints', N·m/s (a smooth loop: a few u_max per second; a relay: thousands);
* ``rms_u`` — the median over episodes of the RMS torque over both joints, N·m;
* ``chattering`` — ``saturated`` above :data:`CHATTER_SATURATED` or ``tv_rate`` above
  :data:`CHATTER_TV_RATE` × u_max: a loop no real drive should run, flagged even when it keeps
  every episode inside the funnel (``None`` where nothing ran).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from nsmooth.agents.common.stats import wilson_interval
from nsmooth_envs.evaluation import Rollout, rms_over_joints, violating
from nsmooth_envs.scenarios import Scenario

__all__ = [
    "episode_values",
    "summarise",
    "failed_rollout",
    "not_run_cell",
    "first_episodes",
    "EPISODE_METRICS",
    "CHATTER_SATURATED",
    "CHATTER_TV_RATE",
]

EPISODE_METRICS = (
    "failed",
    "violation_steps",
    "rms_e_ss",
    "max_xi",
    "peak_u",
    "rms_u",
    "tv_u",
    "saturated_fraction",
    "steps",
    "seconds",
)
"""The per-episode metrics (:data:`nsmooth_envs.evaluation.METRICS`) a cell reduces."""
CHATTER_SATURATED = 0.10
"""A cell chatters when more than this share of its steps has a torque at the bound ..."""
CHATTER_TV_RATE = 20.0
"""... or when its torque's total variation exceeds this many u_max per second (the torque
sweeping its whole range ``−u_max … u_max`` ten times a second)."""


def episode_values(metrics: dict[str, np.ndarray], has_steady: bool = True) -> dict[str, np.ndarray]:
    """Per episode, what the cells reduce: ``failed``, ``violating`` (a failed episode is
    violating), ``rms_ss`` over both joints (``inf`` if failed, NaN without a steady state),
    ``max_xi`` over both joints (at least 1 if failed, ``inf`` if failed with no finite ξ),
    ``peak_u`` (NaN if nothing was measured), ``rms_u`` over both joints, ``tv_rate`` (the larger
    joint's total variation per second) and ``saturated_steps`` (NaN where not measured)."""
    failed = np.asarray(metrics["failed"], dtype=bool)
    n = len(failed)
    rms = np.where(failed, math.inf if has_steady else math.nan, rms_over_joints(metrics["rms_e_ss"]))
    xi = _nanmax_rows(metrics["max_xi"])
    xi = np.where(failed, np.where(np.isfinite(xi), np.maximum(xi, 1.0), math.inf), xi)
    nan = np.full(n, np.nan)
    seconds = np.asarray(metrics.get("seconds", nan), dtype=np.float64)
    steps = np.asarray(metrics.get("steps", nan), dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        tv_rate = np.where(
            seconds > 0, _nanmax_rows(metrics.get("tv_u", np.full((n, 2), np.nan))) / seconds, np.nan
        )
        saturated = np.asarray(metrics.get("saturated_fraction", nan), dtype=np.float64) * steps
    return {
        "failed": failed,
        "violating": violating(metrics),
        "rms_ss": rms,
        "max_xi": xi,
        "peak_u": _nanmax_rows(metrics["peak_u"]),
        "rms_u": rms_over_joints(metrics.get("rms_u", np.full((n, 2), np.nan))),
        "tv_rate": tv_rate,
        "saturated_steps": saturated,
        "steps": steps,
    }


def _nanmax_rows(values: Any) -> np.ndarray:
    """Row-wise max ignoring NaN (NaN where a row is all NaN), without numpy's warning."""
    arr = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    out = np.full(arr.shape[0], np.nan)
    some = ~np.all(np.isnan(arr), axis=1)
    out[some] = np.nanmax(arr[some], axis=1)
    return out


def _finite_max(values: np.ndarray) -> float:
    """Max ignoring NaN; NaN if nothing is left."""
    values = values[~np.isnan(values)]
    return float(values.max()) if values.size else math.nan


def _median(values: np.ndarray) -> float:
    """Median ignoring NaN; NaN if nothing is left."""
    values = values[~np.isnan(values)]
    return float(np.median(values)) if values.size else math.nan


def summarise(result: Rollout, has_steady: bool = True, u_max: float | None = None) -> dict[str, Any]:
    """One leaderboard cell from a rollout of a scenario's episodes (the module docstring's
    definitions; ``u_max``: the torque bound, for the chattering flag's total-variation test)."""
    v = episode_values(result.metrics, has_steady)
    n, k = len(v["failed"]), int(v["violating"].sum())
    lo, hi = wilson_interval(k, n)
    measured = ~np.isnan(v["saturated_steps"])
    steps = float(np.sum(v["steps"][measured])) if measured.any() else 0.0
    saturated = float(np.sum(v["saturated_steps"][measured])) / steps if steps > 0 else math.nan
    tv_rate = _median(v["tv_rate"])
    chattering = None
    if not (math.isnan(saturated) and math.isnan(tv_rate)):
        tv_bound = math.inf if u_max is None else CHATTER_TV_RATE * u_max
        chattering = bool(saturated > CHATTER_SATURATED or tv_rate > tv_bound)
    return {
        "episodes": n,
        "violating": k,
        "share": k / n if n else math.nan,
        "share_ci": [lo, hi],
        "failed": int(v["failed"].sum()),
        "rms_ss": _median(v["rms_ss"]),
        "max_xi": _finite_max(v["max_xi"]),
        "peak_u": _finite_max(v["peak_u"]),
        "saturated": saturated,
        "tv_rate": tv_rate,
        "rms_u": _median(v["rms_u"]),
        "chattering": chattering,
        "error": "; ".join(sorted(set(result.errors.values()))),
    }


def failed_rollout(n: int, message: str) -> Rollout:
    """A rollout of ``n`` episodes that all failed before a step, with ``message`` as each one's
    error: a contender (or an agent's seed) that could not be built, loaded or run."""
    nan, nan2 = np.full(n, np.nan), np.full((n, 2), np.nan)
    metrics = {
        "failed": np.ones(n, dtype=bool),
        "violation_steps": np.zeros(n, dtype=np.int64),
        "rms_e_ss": nan2,
        "max_xi": nan2,
        "peak_u": nan2,
        "rms_u": nan2,
        "tv_u": nan2,
        "saturated_fraction": nan,
        "steps": np.zeros(n, dtype=np.int64),
        "seconds": np.zeros(n),
    }
    return Rollout(metrics, errors=dict.fromkeys(range(n), message))


def first_episodes(result: Rollout, k: int) -> Rollout:
    """The rollout's first ``k`` episodes (the scenario's first seeds: a subset's episodes)."""
    metrics = {key: np.asarray(value)[:k] for key, value in result.metrics.items()}
    return Rollout(metrics, errors={i: e for i, e in result.errors.items() if i < k})


def not_run_cell(scenario: Scenario, reason: str) -> dict[str, Any]:
    """The cell of a contender that did not run ``scenario``: no metric, and why."""
    nan = math.nan
    return {
        "status": "not run",
        "reason": reason,
        "episodes": 0,
        "episodes_of": scenario.episodes,
        "violating": None,
        "share": nan,
        "share_ci": [nan, nan],
        "failed": None,
        "rms_ss": nan,
        "max_xi": nan,
        "peak_u": nan,
        "saturated": nan,
        "tv_rate": nan,
        "rms_u": nan,
        "chattering": None,
        "median_solve_ms": nan,
        "median_solve_cpu_ms": nan,
        "error": "",
        "wall_s": 0.0,
    }
