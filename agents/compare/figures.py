"""The comparison's figures (matplotlib, Agg): the paper's Fig. 2 and Fig. 3 as small multiples,
the headline figure, and the Monte-Carlo plots.

* ``tracking.png`` (Fig. 2): one row of panels per family of policies (the paper's variants,
  the baselines, the RL agents), per joint the whole run and a steady-state zoom, the funnel
  shaded. Within a panel every line has its own colour *and* line style; a ✕ marks where an
  episode ended early (its legend entry says when and why). Each panel is scaled to the funnel
  (the zoom to its steady band), not to the curves: a curve beyond the scale is clipped and the
  panel names it.
* ``torque.png`` (Fig. 3): the commanded torque per family and joint, scaled to what follows the
  first steps without saturating; the torque bound is drawn (or named when beyond the scale), a
  ▲ / ▼ on the frame marks a first step beyond the scale (with its value) and ticks on the
  frame the saturated steps.
* ``headline.png``: the BLF controllers against the strongest baselines only (the two strongest
  classical ones and the strongest RL agent, by :func:`strongest`; the README's figure).
* ``montecarlo.png``: :mod:`nsmooth.agents.compare.montecarlo`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nsmooth import controllers
from nsmooth.agents.common.output import plt_agg, save_png
from nsmooth.agents.compare.styles import (
    REFERENCE,
    REFERENCE_STYLE,
    drawn_curves,
    ended,
    families,
    legend_labels,
    line_styles,
    mark_end,
    note,
    off_scale,
    strongest,
    zoom_window,
)
from nsmooth_envs.evaluation import Rollout

__all__ = [
    "paper_figures",
    "tracking_figure",
    "torque_figure",
    "headline_figure",
    "legend_labels",
    "families",
    "line_styles",
    "strongest",
    "zoom_window",
    "torque_limits",
    "REFERENCE",
    "FIRST_STEPS_S",
]

FIRST_STEPS_S = 0.05
"""The torque figure's y-scale leaves out this start of the run (a step's worth of gain times the
initial error), s."""


def _tracking_panel(
    ax,
    ref: dict[str, np.ndarray],
    results: dict[str, Rollout],
    names: list[str],
    draw: dict[str, Any],
    j: int,
    t0: float,
    zoom: bool,
) -> None:
    """Joint ``j``'s error from ``t0`` on inside the funnel of ``ref`` (the longest trace),
    scaled to the funnel: the whole run to its initial span, the zoom to its band from ``t0``."""
    t = ref["t"]
    sel = t >= t0
    if not sel.any():
        ax.text(0.5, 0.5, f"no run reached t = {t0:.2g} s", transform=ax.transAxes, ha="center", va="center")
        return
    upper, lower = ref["upper"][sel, 0, j], ref["lower"][sel, 0, j]
    ax.fill_between(t[sel], lower, upper, color="0.86", lw=0, label="funnel", zorder=0)
    for bound in (upper, lower):
        ax.plot(t[sel], bound, color="0.35", lw=0.8, zorder=2)
    hi, lo = (upper.max(), lower.min()) if zoom else (upper[0], lower[0])
    pad = (0.35 if zoom else 0.25) * (hi - lo)
    lo, hi = lo - pad, hi + pad
    curves = []
    for name in drawn_curves(results, names, draw["reference"]):
        tr = results[name].traces
        s = tr["t"] >= t0
        style = REFERENCE_STYLE if name not in names else draw["styles"][name]
        label = f"{name} (for reference)" if name not in names else draw["labels"][name]
        ax.plot(tr["t"][s], tr["e"][s, 0, j], label=label, **style)
        if name in names:
            curves.append((name, tr["e"][s, 0, j]))
            if name in draw["ended"] and s.any():
                mark_end(ax, tr["t"][-1], tr["e"][-1, 0, j], lo, hi, style)
    ax.set_ylim(lo, hi)
    off_scale(ax, curves, lo, hi, "beyond the scale")
    ax.set_ylabel(f"e{j + 1} (rad)")
    ax.grid(alpha=0.3)


def _row_legend(source: Any, target: Any) -> None:
    """The legend of ``source``'s lines, beside ``target`` (the last panel of a family's row)."""
    handles, texts = source.get_legend_handles_labels()
    target.legend(handles, texts, loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=8, frameon=False)


def _finish_rows(plt: Any, fig: Any, axes: Any, title: str, path: Path) -> Path:
    """Time axis labels on the bottom row, the title, and the PNG written."""
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(title, fontsize=13)
    return save_png(fig, path)


def tracking_figure(
    path: Path,
    title: str,
    results: dict[str, Rollout],
    groups: list[tuple[str, list[str]]],
    labels: dict[str, str],
    transient: float,
    reference: str | None = REFERENCE,
) -> Path:
    """Fig. 2 as small multiples: a row per ``(family, names)`` of ``groups``; per joint the
    whole run and the steady-state zoom (from :func:`zoom_window`); the legend right of the row.

    :param labels: legend entries (:func:`legend_labels`)
    :param reference: drawn faintly in rows it is not part of (None: nowhere)
    """
    plt = plt_agg()
    every = [n for _, names in groups for n in names]
    ref = results[max(every, key=lambda n: len(results[n].traces["t"]))].traces  # the funnel's span
    t_zoom = zoom_window(ref, transient)
    fig, axes = plt.subplots(
        len(groups),
        4,
        figsize=(20, 3.4 * len(groups) + 1.0),
        squeeze=False,
        sharex="col",
        gridspec_kw={"width_ratios": [1, 1.3, 1, 1.3]},
        layout="constrained",
    )
    for row, (family, names) in enumerate(groups):
        draw = {
            "styles": line_styles(names),
            "labels": labels,
            "reference": reference,
            "ended": ended(results, every),
        }
        for j in range(2):
            for col, (t0, zoom) in enumerate(((0.0, False), (t_zoom, True))):
                ax = axes[row, 2 * j + col]
                _tracking_panel(ax, ref, results, names, draw, j, t0, zoom)
                what = f"steady state, t ≥ {t_zoom:.2g} s" if zoom else "whole run"
                ax.set_title(f"{family}: joint {j + 1}, {what}", fontsize=10)
        _row_legend(axes[row, 0], axes[row, 3])
    return _finish_rows(plt, fig, axes, title, path)


def _saturation_ticks(ax, t: np.ndarray, u: np.ndarray, u_max: float, style: dict[str, Any]) -> bool:
    """Ticks on the panel's top (bottom) edge at the steps saturated at +u_max (−u_max)."""
    marked = False
    for sign, edge in ((1, 1.0), (-1, 0.0)):
        sat = sign * u >= u_max * (1 - 1e-9)
        if sat.any():
            ax.plot(
                t[sat],
                np.full(int(sat.sum()), edge),
                ls="none",
                marker="|",
                ms=7,
                mew=1.0,
                color=style["color"],
                transform=ax.get_xaxis_transform(),
                clip_on=False,
                zorder=7,
            )
            marked = True
    return marked


def torque_limits(t: np.ndarray, curves: list[np.ndarray], u_max: float) -> tuple[float, float]:
    """The y-scale: the range of every curve after the first steps, saturated steps left out."""
    late = t >= min(FIRST_STEPS_S, t[-1] / 2)
    values = np.concatenate([u[late[: len(u)]] for u in curves] or [np.zeros(0)])
    values = values[np.isfinite(values) & (np.abs(values) < u_max * (1 - 1e-9))]
    if not values.size:
        return -1.1 * u_max, 1.1 * u_max
    lo, hi = min(values.min(), 0.0), max(values.max(), 0.0)
    pad = 0.12 * max(hi - lo, 1e-3 * u_max)
    return lo - pad, hi + pad


def _first_steps_beyond(ax, marks: list[tuple[float, float, dict[str, Any]]], lo: float, hi: float) -> None:
    """A ▲ (▼) on the top (bottom) frame per curve whose first steps pass the scale, at the time
    of its extreme, with that extreme's value beside it (stacked where several share a side)."""
    stacked = {True: 0, False: 0}
    for t, u, style in marks:
        top = u > hi
        ax.plot(
            [t],
            [1.0 if top else 0.0],
            marker="^" if top else "v",
            ms=7,
            ls="none",
            color=style["color"],
            mec="k",
            mew=0.5,
            transform=ax.get_xaxis_transform(),
            clip_on=False,
            zorder=7,
        )
        offset = 4 + 9 * stacked[top]
        stacked[top] += 1
        ax.annotate(
            f"{u:.0f} N·m",
            (t, 1.0 if top else 0.0),
            xycoords=ax.get_xaxis_transform(),
            xytext=(7, -offset if top else offset),
            textcoords="offset points",
            fontsize=7,
            color=style["color"],
            va="top" if top else "bottom",
            zorder=7,
        )


def _torque_panel(ax, results: dict[str, Rollout], names: list[str], draw: dict[str, Any], j: int) -> None:
    """Joint ``j``'s commanded torque, scaled by :func:`torque_limits` (so only the first steps
    and saturated steps can lie beyond the scale: the panel marks them)."""
    u_max = draw["u_max"]
    t_all = results[max(names, key=lambda n: len(results[n].traces["t"]))].traces["t"]
    first = min(FIRST_STEPS_S, t_all[-1] / 2)
    lo, hi = torque_limits(t_all, [results[n].traces["u"][:, 0, j] for n in names], u_max)
    saturated, marks = False, []
    for name in names:
        tr, style = results[name].traces, draw["styles"][name]
        t, u = tr["t"], tr["u"][:, 0, j]
        ax.plot(t, u, label=draw["labels"][name], **style)
        saturated |= _saturation_ticks(ax, t, u, u_max, style)
        early = (t < first) & np.isfinite(u) & ((u > hi) | (u < lo)) & (np.abs(u) < u_max * (1 - 1e-9))
        if early.any():
            k = np.flatnonzero(early)[np.argmax(np.abs(u[early]))]
            marks.append((float(t[k]), float(u[k]), style))
        if name in draw["ended"] and len(u):
            mark_end(ax, t[-1], u[-1], lo, hi, style)
    ax.set_ylim(lo, hi)
    _first_steps_beyond(ax, marks, lo, hi)
    beyond = [b for b in (u_max, -u_max) if not lo <= b <= hi]
    for bound in (u_max, -u_max):
        if lo <= bound <= hi:
            ax.axhline(bound, color="tab:red", lw=1.0, ls=(0, (4, 2)), zorder=1)
    notes = []
    if marks:
        notes.append(f"▲▼ on the frame: the first {1000 * first:.0f} ms beyond the scale (not scaling it)")
    if saturated:
        notes.append(f"ticks on the frame: steps saturated at ±{u_max:g} N·m")
    if beyond:
        bound = f"±{u_max:g}" if len(beyond) == 2 else f"{beyond[0]:+g}".replace("-", "−")
        notes.append(f"the bound {bound} N·m (red dashes) beyond the scale")
    if notes:
        note(ax, "; ".join(notes), right=True)
    ax.set_ylabel(f"u{j + 1} (N·m)")
    ax.grid(alpha=0.3)


def torque_figure(
    path: Path,
    title: str,
    results: dict[str, Rollout],
    groups: list[tuple[str, list[str]]],
    labels: dict[str, str],
    u_max: float,
) -> Path:
    """Fig. 3 as small multiples: the commanded torque, a row per family, a column per joint;
    the bound ``±u_max`` (N·m) drawn where it is on the scale."""
    plt = plt_agg()
    fig, axes = plt.subplots(
        len(groups),
        2,
        figsize=(16, 3.2 * len(groups) + 1.0),
        squeeze=False,
        sharex=True,
        layout="constrained",
    )
    for row, (family, names) in enumerate(groups):
        draw = {
            "styles": line_styles(names),
            "labels": labels,
            "u_max": float(u_max),
            "ended": ended(results, [n for _, members in groups for n in members]),
        }
        for j in range(2):
            _torque_panel(axes[row, j], results, names, draw, j)
            axes[row, j].set_title(f"{family}: joint {j + 1}, commanded torque", fontsize=10)
        _row_legend(axes[row, 0], axes[row, 1])
    return _finish_rows(plt, fig, axes, title, path)


def headline_figure(
    path: Path,
    title: str,
    results: dict[str, Rollout],
    names: list[str],
    labels: dict[str, str],
    transient: float,
) -> Path:
    """One family of lines ``names`` (the BLF variants and the strongest baselines), per joint
    the whole run and the steady-state zoom, in two rows."""
    plt = plt_agg()
    ref = results[max(names, key=lambda n: len(results[n].traces["t"]))].traces
    t_zoom = zoom_window(ref, transient)
    fig, axes = plt.subplots(
        2,
        2,
        figsize=(15, 7.5),
        sharex="col",
        squeeze=False,
        gridspec_kw={"width_ratios": [1, 1.4]},
        layout="constrained",
    )
    draw = {"styles": line_styles(names), "labels": labels, "reference": None, "ended": ended(results, names)}
    for j in range(2):
        for col, (t0, zoom) in enumerate(((0.0, False), (t_zoom, True))):
            _tracking_panel(axes[j, col], ref, results, names, draw, j, t0, zoom)
            what = f"steady state, t ≥ {t_zoom:.2g} s" if zoom else "whole run"
            axes[j, col].set_title(f"joint {j + 1}, {what}", fontsize=10)
    handles, texts = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, texts, loc="outside lower center", ncol=min(len(texts), 7), fontsize=9, frameon=False)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(title, fontsize=13)
    return save_png(fig, path)


def paper_figures(
    out: Path,
    env_id: str,
    results: dict[str, Rollout],
    only: list[str] | None = None,
    rows: Sequence[dict[str, Any]] = (),
    meta: dict[str, Any] | None = None,
) -> list[Path]:
    """``tracking.png``, ``torque.png`` and ``headline.png`` for the policies in ``only``
    (default all) that recorded at least one step.

    :param rows: the table's rows (to pick the strongest baselines for the headline figure)
    :param meta: ``transient`` (s) and ``torque_limit`` (N·m) of the run
    """
    meta = meta or {}
    names = [n for n, r in results.items() if r.traces and len(r.traces["t"]) and (only is None or n in only)]
    if not names:
        return []
    groups = families(names)
    labels = legend_labels(results, names)
    transient = float(meta.get("transient", 2.0))
    u_max = float(meta.get("torque_limit") or max(np.nanmax(np.abs(results[n].traces["u"])) for n in names))
    scene = meta.get("scenario", "paper scenario")
    paths = [
        tracking_figure(
            out / "tracking.png",
            f"{env_id}: tracking error inside the prescribed funnel ({scene})",
            results,
            groups,
            labels,
            transient,
        ),
        torque_figure(
            out / "torque.png",
            f"{env_id}: commanded torque ({scene}; saturation at ±{u_max:g} N·m)",
            results,
            groups,
            labels,
            u_max,
        ),
    ]
    blf = [n for n in names if n.startswith("BLF")]
    others = [n for n in names if n not in controllers.VARIANTS]
    if blf and others and rows:
        known = set(controllers.available())
        classical = strongest(rows, [n for n in others if n in known], 2)
        learned = strongest(rows, [n for n in others if n not in known], 1)
        tagged = {
            **labels,
            **{n: f"{labels[n]} (baseline)" for n in classical},
            **{n: f"{labels[n]} (RL agent)" for n in learned},
        }
        title = (
            f"{env_id}: the BLF controllers against the strongest baselines ({scene})\n"
            "strongest: the fewest steady-state violations, then the lowest steady-state RMS error"
        )
        paths.append(
            headline_figure(
                out / "headline.png", title, results, blf + classical + learned, tagged, transient
            )
        )
    return paths
