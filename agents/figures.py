"""Figures like the paper's Fig. 2 and Fig. 3, and the Monte-Carlo box plots (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from nsmooth_envs.evaluation import Rollout

__all__ = ["paper_figures", "montecarlo_figure"]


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
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def paper_figures(out: Path, env_id: str, results: dict[str, Rollout],
                  only: list[str] | None = None) -> list[Path]:  # fmt: skip
    """``tracking.png`` (error per joint with the funnel shaded, full run and steady-state zoom)
    and ``torque.png`` (commanded torque per joint), for the policies in ``only`` (default all)."""
    plt = _plt()
    names = [n for n, r in results.items() if r.traces and (only is None or n in only)]
    styles = _styles(names)
    ref = results[names[0]].traces
    t = ref["t"]
    paths = []

    fig, axes = plt.subplots(2, 2, figsize=(13, 7.5), sharex="col",
                             gridspec_kw={"width_ratios": [1, 1.6]})  # fmt: skip
    zoom_from = 2.0
    for j in range(2):
        panels = ((0.0, "whole run"), (zoom_from, f"steady state, t > {zoom_from:g} s"))
        for col, (t0, title) in enumerate(panels):
            ax = axes[j, col]
            sel = t >= t0
            upper, lower = ref["upper"][sel, 0, j], ref["lower"][sel, 0, j]
            ax.fill_between(t[sel], lower, upper, color="0.88", label="funnel (first policy's branch)")
            ax.plot(t[sel], upper, color="0.4", lw=0.8)
            ax.plot(t[sel], lower, color="0.4", lw=0.8)
            for name in names:
                tr = results[name].traces
                steps = len(tr["t"])
                s = sel[:steps]
                ax.plot(tr["t"][s], tr["e"][s, 0, j], label=name, **styles[name])
            if col == 1:
                span = 1.6 * max(np.abs(upper).max(), np.abs(lower).max())
                ax.set_ylim(-span, span)
            ax.set_title(f"joint {j + 1}: tracking error, {title}", fontsize=10)
            ax.set_ylabel(f"e{j + 1} (rad)")
            ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    title = f"{env_id}: tracking error inside the prescribed funnel (paper scenario)"
    bottom = 0.04 + 0.03 * ((len(names) + 6) // 6)  # room for the legend's rows
    paths.append(_finish(plt, fig, axes[0, 1], title, out / "tracking.png", bottom=bottom))

    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    for j in range(2):
        ax = axes[j]
        for name in names:
            tr = results[name].traces
            ax.plot(tr["t"], tr["u"][:, 0, j], label=name, **styles[name])
        ax.set_ylabel(f"u{j + 1} (N·m)")
        ax.set_title(f"joint {j + 1}: commanded torque", fontsize=10)
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("t (s)")
    paths.append(_finish(plt, fig, axes[0], f"{env_id}: control torque (paper scenario)",
                         out / "torque.png", bottom=bottom + 0.01))  # fmt: skip
    return paths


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
                 fontsize=12)  # fmt: skip
    fig.tight_layout()
    path = out / "montecarlo.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
