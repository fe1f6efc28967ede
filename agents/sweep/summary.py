"""``OUT/summary.png`` of a sweep: the violation rate and the steady-state RMS error against each
swept axis, from ``sweep.csv`` (:mod:`nsmooth.agents.sweep.run`)."""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from nsmooth.agents.common.output import save_png
from nsmooth.agents.sweep.run import AXES, TASK_FAILED, read_table
from nsmooth_envs.evaluation import rms_over_joints, violating

__all__ = ["summary_figure", "group_stats"]


def group_stats(group: list[dict[str, str]]) -> tuple[float, float, int]:
    """``(% of episodes leaving the funnel (a failed episode leaves it), the mean over episodes of the
    steady-state RMS error over both joints, task-failed episodes)``
    of a group of table rows; a task-failed row counts in neither mean (all failed: NaN, NaN)."""
    ran = [r for r in group if r["termination_reason"] != TASK_FAILED]
    if not ran:
        return math.nan, math.nan, len(group)
    episodes = {
        "violation_steps": np.array([float(r["violation_steps"]) for r in ran]),
        "failed": np.array([r["failed"] == "True" for r in ran]),
    }
    rate = 100 * float(np.mean(violating(episodes)))
    joints = np.array([[float(r["rms_e_ss_1"]), float(r["rms_e_ss_2"])] for r in ran])
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # no steady state anywhere: a gap
        rms = float(np.nanmean(rms_over_joints(joints)))
    return rate, rms, len(group) - len(ran)


def summary_figure(table: str | Path, out: str | Path) -> Path:
    """``summary.png``: violation rate and steady-state RMS (joint mean) against each swept axis;
    a point with task-failed episodes has a red ✕ on the top edge, labelled with their number."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_table(table)
    axes = [a for a in AXES if len({r[a] for r in rows}) > 1] or ["variant"]
    fig, grid = plt.subplots(2, len(axes), figsize=(4.2 * len(axes), 7), squeeze=False)
    variants = sorted({r["variant"] for r in rows})
    for col, axis in enumerate(axes):
        values = sorted({r[axis] for r in rows}, key=lambda v: (_num(v), v))
        x = np.arange(len(values))
        # one line per variant (an axis other than the variant would otherwise mix them)
        lines = (
            [(None, rows)]
            if axis == "variant"
            else [(v, [r for r in rows if r["variant"] == v]) for v in variants]
        )
        for label, subset in lines:
            stats = [
                group_stats(g) if g else (math.nan, math.nan, 0)
                for g in ([r for r in subset if r[axis] == v] for v in values)
            ]
            grid[0, col].plot(x, [s[0] for s in stats], marker="o", label=label)
            grid[1, col].plot(x, [s[1] for s in stats], marker="o", label=label)
            for k, (_, _, failed) in enumerate(stats):
                if failed:
                    grid[0, col].plot([x[k]], [100], marker="X", color="tab:red", ms=9, clip_on=False)
                    grid[0, col].annotate(
                        f"{failed} failed",
                        (x[k], 100),
                        textcoords="offset points",
                        xytext=(0, 7),
                        ha="center",
                        fontsize=7,
                        color="r",
                    )
        _label_summary_axes(grid[:, col], axis, x, values)
    n_failed = sum(r["termination_reason"] == TASK_FAILED for r in rows)
    title = f"sweep: {len(rows)} episodes" + (f", {n_failed} in failed tasks (red ✕)" if n_failed else "")
    fig.suptitle(title, fontsize=12, color="tab:red" if n_failed else "black")
    fig.tight_layout()
    return save_png(fig, Path(out) / "summary.png", dpi=110)


def _label_summary_axes(column: Any, axis: str, x: np.ndarray, values: list[str]) -> None:
    column[0].set_ylabel("episodes leaving the funnel (%)")
    column[0].set_ylim(-3, 103)
    column[1].set_ylabel("mean RMS error after transient (rad)")
    column[1].set_yscale("log")
    for ax in column:
        ax.set_xticks(x, values, rotation=30, fontsize=8)
        ax.set_xlabel(axis)
        ax.grid(alpha=0.3)
    if axis != "variant":
        column[0].legend(fontsize=8)


def _num(v: str) -> float:
    try:
        return float(v)
    except ValueError:
        return math.inf
