"""``montecarlo.png``: what ``nsmooth compare --randomize SPREAD --episodes N`` found.

Three panels stacked over the same categories (the policies, grouped by family as in
:func:`nsmooth.agents.compare.figures.families`, labels rotated and anchored to their ticks): the steady-state
RMS error of each joint as box plots (log scale; failed episodes are left out of the box and
counted above it), and the share of episodes that left the funnel, a failed episode counted as
leaving: solid for those that left and ran on, hatched for those that failed, the Wilson 95 %
interval of the total, and a labelled stub where no episode left.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from nsmooth.agents.common.output import plt_agg, save_png
from nsmooth.agents.compare.figures import families
from nsmooth_envs.evaluation import Rollout, violating

__all__ = ["montecarlo_figure", "episode_shares", "share_panel"]

_FAMILY_COLORS = {"paper variants": "#c6dbef", "baselines": "#fdd0a2", "RL agents": "#d9d9d9"}
_STUB = 0.8  # height of the 0 % stub, percentage points


def episode_shares(result: Rollout) -> dict[str, float]:
    """Episodes of one policy: ``n``, ``failed``, ``left`` (left the funnel and did not fail),
    ``leaving`` (either; a failed episode counts as leaving) and its Wilson 95 % interval, %."""
    from nsmooth.agents.common.stats import wilson_interval

    m = result.metrics
    failed = np.asarray(m["failed"], dtype=bool).reshape(-1)
    left = violating(m).reshape(-1) & ~failed
    n, leaving = failed.size, int(failed.sum() + left.sum())
    lo, hi = wilson_interval(leaving, n) if n else (np.nan, np.nan)
    return {
        "n": n,
        "failed": int(failed.sum()),
        "left": int(left.sum()),
        "leaving": leaving,
        "ci_low": 100 * lo,
        "ci_high": 100 * hi,
    }


def _categories(ax, names: list[str], groups: list[tuple[str, list[str]]], label: bool) -> None:
    """Family bands behind the categories (``label``: the family's name above its band)."""
    start = 0
    for family, members in groups:
        end = start + len(members)
        ax.axvspan(
            start - 0.5, end - 0.5, color=_FAMILY_COLORS.get(family, "0.9"), alpha=0.35, lw=0, zorder=0
        )
        if label:
            ax.text(
                (start + end - 1) / 2,
                1.02,
                family,
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="bottom",
                fontsize=9,
                style="italic",
            )
        start = end
    ax.set_xlim(-0.5, len(names) - 0.5)
    ax.grid(alpha=0.3, axis="y")


def _rms_panel(ax, results: dict[str, Rollout], names: list[str], j: int, transient: float) -> None:
    """Box plots of joint ``j``'s steady-state RMS error; above each box, what it leaves out."""
    for k, name in enumerate(names):
        rms = np.asarray(results[name].metrics["rms_e_ss"], dtype=np.float64)[:, j]
        failed = np.asarray(results[name].metrics["failed"], dtype=bool).reshape(-1)
        data = rms[np.isfinite(rms) & ~failed]
        if data.size:
            ax.boxplot(
                [data],
                positions=[k],
                widths=0.6,
                showfliers=True,
                patch_artist=True,
                boxprops={"facecolor": "white"},
                medianprops={"color": "tab:red"},
                flierprops={"marker": ".", "ms": 3, "alpha": 0.5},
            )
        left_out = rms.size - data.size
        if left_out:
            why = "no steady state" if not failed.any() else f"{int(failed.sum())} failed"
            ax.text(
                k,
                0.97,
                f"{why}\n(not in the box)" if data.size else f"{why}:\nno box",
                ha="center",
                va="top",
                fontsize=7,
                color="darkred",
                transform=ax.get_xaxis_transform(),
            )
    ax.set_yscale("log")
    ax.set_ylabel(f"RMS e{j + 1} after {transient:g} s (rad)")


def share_panel(ax, shares: list[dict[str, float]]) -> None:
    """The share of episodes leaving the funnel: left (solid) + failed (hatched), a stub at 0 %."""
    x = np.arange(len(shares))
    n = np.array([s["n"] for s in shares], float)
    left = 100 * np.array([s["left"] for s in shares]) / np.maximum(n, 1)
    failed = 100 * np.array([s["failed"] for s in shares]) / np.maximum(n, 1)
    ax.bar(x, left, width=0.6, color="tab:red", label="left the funnel", zorder=2)
    ax.bar(
        x,
        failed,
        width=0.6,
        bottom=left,
        color="white",
        edgecolor="darkred",
        hatch="////",
        lw=0.8,
        label="failed (counted as leaving)",
        zorder=2,
    )
    none = (left + failed) == 0
    ax.bar(
        x[none], np.full(int(none.sum()), _STUB), width=0.6, color="0.35", label="none left (0 %)", zorder=2
    )
    low = np.array([s["ci_low"] for s in shares])
    high = np.array([s["ci_high"] for s in shares])
    total = left + failed
    spread = np.maximum([total - low, high - total], 0.0)  # ≥ 0 where the interval meets 0 or 100 %
    ax.errorbar(
        x,
        total,
        yerr=spread,
        fmt="none",
        ecolor="k",
        elinewidth=0.9,
        capsize=3,
        zorder=3,
        label="Wilson 95 % interval",
    )
    for k, s in enumerate(shares):
        text = f"{total[k]:.0f} %" if total[k] >= 1 or total[k] == 0 else f"{total[k]:.1f} %"
        text += f"\n{s['leaving']}/{s['n']}"
        ax.text(k, max(high[k], total[k], _STUB) + 2, text, ha="center", va="bottom", fontsize=7)
    ax.set_ylim(0, 118)
    ax.set_yticks(range(0, 101, 25))
    ax.set_ylabel("episodes leaving the funnel (%)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)


def montecarlo_figure(out: Path, env_id: str, results: dict[str, Rollout], meta: dict[str, Any]) -> Path:
    """``out/montecarlo.png`` (the module docstring); ``meta``: ``episodes``, ``randomize``,
    ``transient``."""
    plt = plt_agg()
    groups = families(list(results))
    names = [n for _, members in groups for n in members]
    width = max(11.0, 0.55 * len(names) + 4.0)
    fig, axes = plt.subplots(
        3,
        1,
        figsize=(width, 11),
        sharex=True,
        layout="constrained",
        gridspec_kw={"height_ratios": [1, 1, 1.1]},
    )
    for j in range(2):
        _rms_panel(axes[j], results, names, j, float(meta["transient"]))
    share_panel(axes[2], [episode_shares(results[n]) for n in names])
    for k, ax in enumerate(axes):
        _categories(ax, names, groups, label=k == 0)
    axes[2].set_xticks(range(len(names)), names)  # the policies as categories; the end of each
    for tick in axes[2].get_xticklabels():  # rotated label under its box
        tick.set(rotation=35, horizontalalignment="right", rotation_mode="anchor", fontsize=9)
    fig.suptitle(
        f"{env_id}: {meta['episodes']} episodes per policy, plant parameters "
        f"±{100 * meta['randomize']:.0f} %",
        fontsize=13,
    )
    return save_png(fig, out / "montecarlo.png")
