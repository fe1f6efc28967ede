"""The comparison figures' shared look: the families of policies a figure groups into rows, each
line's colour and style, the legend labels (with when and why an episode ended early), and the
small notes a panel carries about what lies beyond its scale (:mod:`nsmooth.agents.compare.figures`)."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from typing import Any

import numpy as np

from nsmooth import controllers
from nsmooth_envs.evaluation import Rollout

__all__ = [
    "families",
    "line_styles",
    "legend_labels",
    "strongest",
    "zoom_window",
    "note",
    "off_scale",
    "mark_end",
    "drawn_curves",
    "ended",
    "REFERENCE",
    "REFERENCE_STYLE",
    "COLORS",
    "LINESTYLES",
]

COLORS = (
    "tab:blue",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
    "tab:gray",
)
LINESTYLES = (
    "-",
    "--",
    "-.",
    ":",
    (0, (6, 1.5, 1, 1.5, 1, 1.5)),
    (0, (9, 2.5)),
    (0, (1, 1.2)),
    (0, (4, 1.5, 1, 1.5)),
)
REFERENCE = "BLF-CESN-WO"
"""Drawn faintly in the baselines' and agents' panels, for comparison."""
REFERENCE_STYLE = {"color": "0.55", "lw": 3.2, "alpha": 0.4, "ls": "-", "zorder": 1}


def families(names: Sequence[str]) -> list[tuple[str, list[str]]]:
    """The policies by family, in this order and without empty ones: the paper's variants
    (:data:`controllers.VARIANTS`, BLF first), the baselines (every other name
    :func:`nsmooth.controllers.available` lists), the RL agents (the rest: trained agents' folders)."""
    paper = [n for n in names if n in controllers.VARIANTS]
    paper.sort(key=lambda n: not n.startswith("BLF"))  # stable: the table's order within each
    known = set(controllers.available())
    baselines = [n for n in names if n in known and n not in controllers.VARIANTS]
    agents = [n for n in names if n not in known]
    groups = (("paper variants", paper), ("baselines", baselines), ("RL agents", agents))
    return [(title, members) for title, members in groups if members]


def line_styles(names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """A colour and a line style per name, both distinct for up to eight names (the paper's
    BLF variants drawn a little heavier)."""
    return {
        n: {
            "color": COLORS[k % len(COLORS)],
            "ls": LINESTYLES[k % len(LINESTYLES)],
            "lw": 1.6 if n.startswith("BLF") else 1.2,
        }
        for k, n in enumerate(names)
    }


def _ended_early(result: Rollout, longest: int) -> str | None:
    """Why a single-episode policy's trace stops before ``longest`` steps (or failed): None if
    it ran to the end."""
    m = result.metrics
    steps = int(np.asarray(m["steps"]).reshape(-1)[0])
    failed = bool(np.asarray(m["failed"]).reshape(-1)[0])
    if not failed and steps >= longest:
        return None
    reason = str(np.asarray(m["termination_reason"]).reshape(-1)[0]) or ("failed" if failed else "ended")
    return f"{'failed' if failed else 'ended'} at {steps * result.dt:.2f} s: {reason}"


def legend_labels(results: dict[str, Rollout], names: list[str]) -> dict[str, str]:
    """Each policy's legend entry: its name, and for one whose episode ended early or failed
    when and why (``"zero (failed at 0.43 s: joint_limit)"``)."""
    longest = max((len(results[n].traces.get("t", ())) for n in names), default=0)
    out = {}
    for name in names:
        why = _ended_early(results[name], longest)
        out[name] = name if why is None else f"{name} ({why[:60]})"
    return out


def ended(results: dict[str, Rollout], names: Sequence[str]) -> set[str]:
    """The policies whose episode ended early or failed (a ✕ marks where)."""
    longest = max((len(results[n].traces.get("t", ())) for n in names), default=0)
    return {n for n in names if _ended_early(results[n], longest) is not None}


def zoom_window(ref: dict[str, np.ndarray], transient: float) -> float:
    """Where the steady-state zoom starts, s: once both joints' funnels are within twice their
    final width, and not before ``transient``."""
    width = ref["upper"][:, 0, :] - ref["lower"][:, 0, :]
    near = np.all(width <= 2.0 * width[-1], axis=1)
    return max(float(transient), float(ref["t"][np.argmax(near)]))


def strongest(rows: Sequence[dict[str, Any]], names: Sequence[str], k: int) -> list[str]:
    """The ``k`` strongest of ``names`` by their table rows: not failed, then the fewest
    steady-state violations, then the lowest steady-state RMS error."""
    by_name = {r["policy"]: r for r in rows}

    def key(name: str) -> tuple[float, float, float]:
        r = by_name[name]
        frac, rms = r["violation_fraction_ss"], float(np.sum(r["rms_e_ss"]))
        return (float(r["failed"]), 1.0 if np.isnan(frac) else frac, np.inf if np.isnan(rms) else rms)

    return sorted((n for n in names if n in by_name), key=key)[:k]


def note(ax, text: str, right: bool = False) -> None:
    """A small boxed note in the panel's lower left (right) corner: what it clips, what lies
    beyond its scale."""
    ax.text(
        0.99 if right else 0.01,
        0.03,
        textwrap.fill(text, 70),
        transform=ax.transAxes,
        fontsize=7,
        va="bottom",
        ha="right" if right else "left",
        zorder=6,
        bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": "0.7", "alpha": 0.85},
    )


def off_scale(ax, curves: list[tuple[str, np.ndarray]], lo: float, hi: float, what: str) -> None:
    """Name the curves that leave ``[lo, hi]`` (matplotlib clips them at the frame)."""
    span = hi - lo
    names = [
        n
        for n, y in curves
        if y.size and (np.nanmax(y) > hi + 0.01 * span or np.nanmin(y) < lo - 0.01 * span)
    ]
    if names:
        note(ax, f"{what} ({len(names)} of {len(curves)}, clipped): {', '.join(names)}")


def mark_end(ax, t: float, y: float, lo: float, hi: float, style: dict[str, Any]) -> None:
    """A ✕ where a trace that ended early stops, kept on the frame if beyond the scale."""
    ax.plot(
        [t],
        [min(max(y, lo), hi)],
        marker="X",
        ms=9,
        ls="none",
        color=style["color"],
        mec="k",
        mew=0.6,
        clip_on=False,
        zorder=7,
    )


def drawn_curves(results: dict[str, Rollout], names: list[str], reference: str | None) -> list[str]:
    """The names a panel draws: the faint reference first (if it is not one of them)."""
    return ([reference] if reference and reference not in names and reference in results else []) + names
