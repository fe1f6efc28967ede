"""Figures like the paper's Fig. 2 and Fig. 3, and the Monte-Carlo box plots (matplotlib, Agg)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from nsmooth_envs.evaluation import Rollout
from nsmooth_envs.files import atomic_write_bytes

__all__ = ["paper_figures", "montecarlo_figure", "legend_labels"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _style(name: str, k: int) -> dict[str, Any]:
    """BLF variants solid, QLF dashed, baselines thin grey-ish dotted."""
    if name.startswith("BLF"):
        return {"ls": "-", "lw": 1.3, "color": ("tab:blue", "tab:green", "tab:purple")[k % 3]}
    if name.startswith("QLF"):
        return {"ls": "--", "lw": 1.0, "color": ("tab:orange", "tab:red", "tab:brown", "tab:pink")[k % 4]}
    return {"ls": ":", "lw": 1.0, "color": ("0.35", "0.6", "tab:olive", "tab:cyan")[k % 4]}


def _styles(names: list[str]) -> dict[str, dict[str, Any]]:
    counters: dict[str, int] = {}
    out = {}
    for name in names:
        group = name[:3] if name[:3] in ("BLF", "QLF") else "other"
        out[name] = _style(name, counters.get(group, 0))
        counters[group] = counters.get(group, 0) + 1
    return out


def _finish(plt, fig, legend_from, title: str, path: Path, bottom: float) -> Path:
    """Shared legend below the panels, title, save, close."""
    handles, labels = legend_from.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(6, len(labels)), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=12)
    fig.tight_layout(rect=(0, bottom, 1, 0.97))
    return _save(plt, fig, path)


def _save(plt, fig, path: Path) -> Path:
    """Save as PNG atomically (a reader never sees half a figure), close."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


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


def paper_figures(out: Path, env_id: str, results: dict[str, Rollout],
                  only: list[str] | None = None) -> list[Path]:
    """``tracking.png`` (error per joint with the funnel shaded, full run and steady-state zoom)
    and ``torque.png`` (commanded torque per joint), for the policies in ``only`` (default all)
    that recorded at least one step. A policy whose episode ended early or failed is drawn up to
    its end, which a ✕ marks, and its legend entry says when and why."""
    plt = _plt()
    names = [n for n, r in results.items() if r.traces and len(r.traces["t"]) and (only is None or n in only)]
    if not names:
        return []
    styles = _styles(names)
    labels = legend_labels(results, names)
    ref = results[max(names, key=lambda n: len(results[n].traces["t"]))].traces  # the funnel's span
    fig, axes = plt.subplots(2, 2, figsize=(13, 7.5), sharex="col",
                             gridspec_kw={"width_ratios": [1, 1.6]})
    zoom_from = 2.0
    for j in range(2):
        panels = ((0.0, "whole run"), (zoom_from, f"steady state, t > {zoom_from:g} s"))
        for col, (t0, title) in enumerate(panels):
            _tracking_panel(axes[j, col], ref, results, names, styles, labels, j, t0, zoom=col == 1)
            axes[j, col].set_title(f"joint {j + 1}: tracking error, {title}", fontsize=10)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    title = f"{env_id}: tracking error inside the prescribed funnel (paper scenario)"
    bottom = 0.04 + 0.03 * ((len(names) + 6) // 6)  # room for the legend's rows
    paths = [_finish(plt, fig, axes[0, 0], title, out / "tracking.png", bottom=bottom)]

    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    for j in range(2):
        ax = axes[j]
        for name in names:
            tr = results[name].traces
            ax.plot(tr["t"], tr["u"][:, 0, j], label=labels[name], **styles[name])
            _mark_end(ax, tr, tr["u"][:, 0, j], labels[name] != name, styles[name])
        ax.set_ylabel(f"u{j + 1} (N·m)")
        ax.set_title(f"joint {j + 1}: commanded torque", fontsize=10)
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("t (s)")
    paths.append(_finish(plt, fig, axes[0], f"{env_id}: control torque (paper scenario)",
                         out / "torque.png", bottom=bottom + 0.01))
    return paths


def _mark_end(ax, tr: dict[str, np.ndarray], y: np.ndarray, early: bool, style: dict[str, Any]) -> None:
    """A ✕ where a trace that ended early (or failed) stops."""
    if early and len(y):
        ax.plot([tr["t"][-1]], [y[-1]], marker="X", ms=8, ls="none", color=style["color"])


def _tracking_panel(ax, ref: dict[str, np.ndarray], results: dict[str, Rollout], names: list[str],
                    styles: dict[str, dict[str, Any]], labels: dict[str, str], j: int, t0: float,
                    zoom: bool) -> None:
    """One joint's error from ``t0`` on, inside the funnel of ``ref`` (the longest trace)."""
    t = ref["t"]
    sel = t >= t0
    upper, lower = ref["upper"][sel, 0, j], ref["lower"][sel, 0, j]
    ax.fill_between(t[sel], lower, upper, color="0.88", label="funnel (longest run's branch)")
    ax.plot(t[sel], upper, color="0.4", lw=0.8)
    ax.plot(t[sel], lower, color="0.4", lw=0.8)
    for name in names:
        tr = results[name].traces
        s = tr["t"] >= t0
        ax.plot(tr["t"][s], tr["e"][s, 0, j], label=labels[name], **styles[name])
        if s.any():
            _mark_end(ax, tr, tr["e"][:, 0, j], labels[name] != name, styles[name])
    if zoom and sel.any():
        span = 1.6 * max(np.abs(upper).max(), np.abs(lower).max())
        ax.set_ylim(-span, span)
    elif zoom:
        ax.text(0.5, 0.5, f"no run reached t = {t0:g} s", transform=ax.transAxes, ha="center", va="center")
    ax.set_ylabel(f"e{j + 1} (rad)")
    ax.grid(alpha=0.3)


def montecarlo_figure(out: Path, env_id: str, results: dict[str, Rollout], meta: dict[str, Any]) -> Path:
    """``montecarlo.png``: steady-state RMS error per joint (box plots) and violating episodes."""
    plt = _plt()
    names = list(results)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.8), gridspec_kw={"width_ratios": [1, 1, 0.8]})
    for j in range(2):
        data = [np.asarray(results[n].metrics["rms_e_ss"])[:, j] for n in names]
        data = [d[np.isfinite(d)] for d in data]
        axes[j].boxplot(data, tick_labels=names, showfliers=True)
        axes[j].set_yscale("log")
        axes[j].set_ylabel(f"RMS e{j + 1} after {meta['transient']} s (rad)")
        axes[j].tick_params(axis="x", rotation=45, labelsize=8)
        axes[j].grid(alpha=0.3, axis="y")
    rate = [100.0 * np.mean(np.asarray(results[n].metrics["violation_steps"]) > 0) for n in names]
    axes[2].bar(range(len(names)), rate, color="tab:red")
    axes[2].set_xticks(range(len(names)), names, rotation=45, fontsize=8, ha="right")
    axes[2].set_ylabel("episodes leaving the funnel (%)")
    axes[2].set_ylim(0, 100)
    axes[2].grid(alpha=0.3, axis="y")
    fig.suptitle(f"{env_id}: {meta['episodes']} episodes, plant parameters ±{100 * meta['randomize']:.0f} %",
                 fontsize=12)
    fig.tight_layout()
    return _save(plt, fig, out / "montecarlo.png")
