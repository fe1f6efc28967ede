"""The RL recipe's report, the way the field reports: over seeds, with intervals.

:func:`summarise` reads the recipe's finished runs (``out/<plant>/<group>/s<seed>/agent.json``,
:mod:`nsmooth.agents.rl.recipe`) and writes into ``out``:

* ``summary.json``: per plant and group (algorithm, rate, residual base, shield), every seed's
  metrics, the interquartile mean (IQM) of each metric with its 95 % bootstrap interval over the
  seeds (rliable's ``get_interval_estimates``; one task per plant, so the stratified bootstrap is
  a bootstrap over runs), the budget in agent steps, the wall time, and whether the learning curve
  had flattened (the last 20 % of the budget gained under 2 points of the inside share);
* ``summary.md``: the same as tables, one per plant;
* ``curves-<plant>.png``: learning curves, one colour per group, every seed a thin line, the
  IQM over seeds thick with its bootstrap band;
* ``profiles-<plant>.png``: performance profiles (rliable): the share of runs whose inside share
  exceeds τ, with bands.

The two metrics, from the paper-scenario evaluation at the end of training (:func:`nsmooth.agents.rl.train.
evaluate_agent`): ``inside``, the share of the steps after 2 s spent inside the funnel, a fallen
episode's missing steps counted outside; ``rms_ss``, the steady-state RMS tracking error over both
joints (mrad; ``inf`` for a fallen episode, so a fall never reads better than a working agent). No
"best seed": every seed is a row of ``summary.json``.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nsmooth.agents.common.output import save_png
from nsmooth.agents.common.stats import BOOTSTRAP_REPS, iqm_interval, seeded_global_generator
from nsmooth_envs.evaluation import rms_over_joints
from nsmooth_envs.files import atomic_write_text, json_float, write_json

__all__ = ["METRICS", "CONTROLLERS", "read_runs", "summarise", "flattened", "controller_rows", "group_styles"]

METRICS = ("inside", "rms_ss")
CONTROLLERS = ("BLF-CESN-WO", "BLF-CESN-WDF", "PID-DZ", "CT-FF", "LQR")
"""The controllers the report runs at the agents' rates, on the same paper scenario."""
RATES = (1, 10)
CURVE_REPS = 1000
"""... and of each learning-curve point's band."""


def _seed_record(folder: Path, meta: dict[str, Any]) -> dict[str, Any]:
    final = meta.get("final", {})
    failed = bool(final.get("failed", False))
    rms = float(rms_over_joints([json_float(final.get("rms_e_ss_1")), json_float(final.get("rms_e_ss_2"))]))
    inside = final.get("inside_fraction_ss")
    if inside is None:  # an agent trained before inside_fraction_ss: fallen = 0 inside
        vf = json_float(final.get("violation_fraction_ss"))
        inside = 0.0 if failed or vf != vf else 1.0 - vf
    return {
        "seed": meta["config"]["seed"],
        "folder": folder.as_posix(),
        "inside": float(inside),
        "rms_ss": math.inf if failed else 1e3 * rms,
        "fell": failed,
        "fell_at_s": final.get("fell_at_s", final.get("seconds") if failed else None),
        "steps": int(meta.get("steps_done", 0)),
        "budget": int(meta["config"]["timesteps"]),
        "wall_s": json_float(meta.get("train_seconds")),
    }


def read_runs(out: str | Path) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """``{plant: {group: [seed record, ...]}}`` of the finished runs under ``out`` (a run is
    finished when its ``agent.json`` records its whole budget)."""
    found: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for meta_path in sorted(Path(out).glob("*/*/s*/agent.json")):
        meta = json.loads(meta_path.read_text())
        if int(meta.get("steps_done", 0)) < int(meta["config"]["timesteps"]):
            continue
        plant, group = meta_path.parts[-4], meta_path.parts[-3]
        found.setdefault(plant, {}).setdefault(group, []).append(_seed_record(meta_path.parent, meta))
    return found


def _curves(seeds: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """The evaluation steps common to every seed and the inside share at each, ``(seeds, steps)``."""
    rows = []
    for s in seeds:
        data = np.atleast_1d(np.genfromtxt(Path(s["folder"]) / "curve.csv", delimiter=",", names=True))
        rows.append(
            dict(
                zip(data["timesteps"].astype(int).tolist(), data["inside_fraction_ss"].tolist(), strict=True)
            )
        )
    steps = sorted(set.intersection(*(set(r) for r in rows))) if rows else []
    return np.array(steps), np.array([[r[k] for k in steps] for r in rows])


def flattened(steps: np.ndarray, inside: np.ndarray, budget: int) -> bool | None:
    """Whether the IQM curve gained under 2 points over the last 20 % of the budget (``None``:
    no evaluation that early)."""
    if steps.size < 2:
        return None
    from nsmooth.agents.common.stats import iqm as iqm_of

    iqm = np.array([iqm_of(inside[:, k]) for k in range(steps.size)])
    early = steps <= 0.8 * budget
    if not early.any():
        return None
    return bool(100 * (iqm[-1] - iqm[early][-1]) < 2.0)


def _group_summary(group: str, seeds: list[dict[str, Any]]) -> dict[str, Any]:
    steps, inside = _curves(seeds)
    summary: dict[str, Any] = {
        "seeds": sorted(seeds, key=lambda s: s["seed"]),
        "runs": len(seeds),
        "budget_steps": seeds[0]["budget"],
        "wall_s": [s["wall_s"] for s in seeds],
        "fell": sum(s["fell"] for s in seeds),
        "curve_flattened": flattened(steps, inside, seeds[0]["budget"]),
    }
    for metric in METRICS:
        summary[metric] = iqm_interval(np.array([s[metric] for s in seeds]))
    return summary


def controller_rows(plant: str, names: tuple[str, ...] = CONTROLLERS) -> dict[str, dict[str, Any]]:
    """Each controller at each agent rate (:class:`nsmooth.controllers.rate.HeldPolicy`) on the paper
    scenario, measured as the agents are (:func:`nsmooth.agents.rl.train.evaluate_agent`): ``{"LQR@100Hz":
    {"inside": ..., "rms_ss": ..., "fell": ...}}``. Deterministic: one episode each."""
    import gymnasium as gym

    from nsmooth import controllers
    from nsmooth.agents.rl.recipe import ENV_IDS
    from nsmooth.agents.rl.train import evaluate_agent
    from nsmooth.controllers.rate import HeldPolicy

    rows = {}
    for name in names:
        for k in RATES:
            env_id = ENV_IDS[plant]
            policy = HeldPolicy(lambda p, name=name: controllers.make(name, p), gym.make(env_id), k)
            m = evaluate_agent(policy, env_id)
            rms = float(rms_over_joints([m["rms_e_ss_1"], m["rms_e_ss_2"]]))
            rows[policy.name] = {
                "inside": m["inside_fraction_ss"],
                "fell": m["failed"],
                "rms_ss": math.inf if m["failed"] else 1e3 * rms,
            }
    return rows


def _number(x: float, scale: float = 1.0, digits: int = 1) -> str:
    return "fell" if x == math.inf else ("—" if x != x else f"{scale * x:.{digits}f}")


def _markdown(summary: dict[str, Any]) -> str:
    lines = [
        "# RL baselines (the recipe: `python benchmarks/train_baselines.py`)",
        "",
        "IQM over seeds [95 % bootstrap interval], paper scenario evaluated at the plant rate after "
        "training. *inside*: share of the steps after 2 s inside the funnel (a fallen episode's "
        "missing steps count outside); *RMS*: steady-state RMS error over both joints, mrad.",
        "",
    ]
    for plant, groups in summary["plants"].items():
        lines += [
            f"## {plant}",
            "",
            "| agent | seeds | fell | inside after 2 s (%) | RMS after 2 s (mrad) | "
            "budget (agent steps) | wall per run (min) | curve flat |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for group, g in groups.items():
            inside, rms = g["inside"], g["rms_ss"]
            wall = np.nanmean(g["wall_s"]) / 60
            lines.append(
                f"| {group} | {g['runs']} | {g['fell']} | {_number(inside['iqm'], 100)} "
                f"[{_number(inside['lo'], 100)}, {_number(inside['hi'], 100)}] | "
                f"{_number(rms['iqm'], 1, 2)} "
                f"[{_number(rms['lo'], 1, 2)}, {_number(rms['hi'], 1, 2)}] | "
                f"{g['budget_steps']:,} | {wall:.1f} | {g['curve_flattened']} |"
            )
        lines.append("")
        rows = summary.get("controllers", {}).get(plant)
        if rows:
            lines += [
                f"Controllers on the same scenario at the agents' rates ({plant}; deterministic, one "
                "episode each):",
                "",
                "| controller | inside after 2 s (%) | RMS after 2 s (mrad) |",
                "|---|---|---|",
            ]
            lines += [
                f"| {name} | {_number(r['inside'], 100)} | {_number(r['rms_ss'], 1, 2)} |"
                for name, r in rows.items()
            ]
            lines.append("")
    return "\n".join(lines)


def group_styles(groups: Sequence[str]) -> dict[str, tuple[Any, str]]:
    """Each group's ``(colour, linestyle)`` in the figures: a colour of its own for up to 20
    groups (tab10's, then tab20's light shades), dashed for residual groups (``+`` in the name)."""
    import matplotlib.pyplot as plt

    tab20 = plt.get_cmap("tab20")
    order = [*range(0, 20, 2), *range(1, 20, 2)]  # tab20's dark shades are tab10's colours
    return {g: (tab20(order[k % 20]), "--" if "+" in g else "-") for k, g in enumerate(groups)}


def _legend_title(groups: Sequence[str]) -> str | None:
    """What the dashes mean, when a residual group draws any (:func:`group_styles`)."""
    return "dashed: residual RL" if any(ls == "--" for _, ls in group_styles(list(groups)).values()) else None


def _figures(out: Path, plant: str, groups: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    from nsmooth.agents.common.stats import iqm as iqm_of

    styles = group_styles(list(groups))
    fig, ax = plt.subplots(figsize=(12, 5))
    for group, g in groups.items():
        steps, inside = _curves(g["seeds"])
        if steps.size == 0:
            continue
        c, ls = styles[group]
        for row in inside:
            ax.plot(steps, 100 * row, color=c, lw=0.6, alpha=0.35, ls=ls)
        iqm = np.array([iqm_of(inside[:, i]) for i in range(steps.size)])
        band = np.array(
            [
                [iqm_interval(inside[:, i], seed=i, reps=CURVE_REPS)[b] for b in ("lo", "hi")]
                for i in range(steps.size)
            ]
        )
        ax.fill_between(steps, 100 * band[:, 0], 100 * band[:, 1], color=c, alpha=0.15, lw=0)
        ax.plot(steps, 100 * iqm, color=c, lw=2, ls=ls, label=f"{group} (IQM of {inside.shape[0]} seeds)")
    ax.set_xlabel("agent steps (millions)")
    ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x / 1e6:g}"))
    ax.set_ylabel("steps inside the funnel after 2 s (%)\n(paper scenario; fallen: rest counted outside)")
    ax.set_ylim(-2, 102)
    ax.axhline(95, color="0.4", ls=":", lw=1, label="target: 95 % inside")
    ax.grid(alpha=0.3)
    ax.legend(
        fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        title=_legend_title(groups),
        title_fontsize=7,
    )
    ax.set_title(f"{plant}: learning curves (thin: seeds; band: 95 % bootstrap interval of the IQM)")
    fig.tight_layout()
    _save(fig, out / f"curves-{plant}.png")
    _profiles(out, plant, groups)


def _profiles(out: Path, plant: str, groups: dict[str, Any]) -> None:
    import matplotlib.pyplot as plt
    from rliable import library as rly
    from rliable import plot_utils

    scores = {g: np.array([[s["inside"]] for s in v["seeds"]]) for g, v in groups.items()}
    taus = np.linspace(0.0, 1.0, 101)
    with seeded_global_generator(0), warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        profiles, cis = rly.create_performance_profile(scores, taus, reps=CURVE_REPS)
    from matplotlib.lines import Line2D

    styles = group_styles(list(scores))
    colors = {g: c for g, (c, _) in styles.items()}
    fig, ax = plt.subplots(figsize=(11, 4.5))
    plot_utils.plot_performance_profiles(
        profiles,
        taus,
        performance_profile_cis=cis,
        ax=ax,
        colors=colors,
        linestyles={g: ls for g, (_, ls) in styles.items()},
        xlabel=r"share of the steps after 2 s inside the funnel $\tau$",
        ylabel=r"fraction of runs with share $> \tau$",
    )
    # one entry per group, its line's colour (a legend of the axes' artists would pair the names
    # with the interval bands and the lines in drawing order)
    handles = [Line2D([], [], color=colors[g], ls=styles[g][1], lw=2) for g in scores]
    ax.legend(
        handles,
        list(scores),
        fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        title=_legend_title(scores),
        title_fontsize=7,
    )
    ax.set_title(f"{plant}: performance profiles over seeds (rliable)")
    fig.tight_layout()
    _save(fig, out / f"profiles-{plant}.png")


def _save(fig: Any, path: Path) -> None:
    save_png(fig, path, dpi=110)


def summarise(
    out: str | Path = "results/rl", figures: bool = True, with_controllers: bool = True
) -> dict[str, Any]:
    """Write ``summary.json``, ``summary.md`` and the figures for the finished runs under ``out``
    (with the controllers at the agents' rates: :func:`controller_rows`)."""
    out = Path(out)
    plants = {
        plant: {group: _group_summary(group, seeds) for group, seeds in sorted(groups.items())}
        for plant, groups in read_runs(out).items()
    }
    summary = {
        "metrics": {
            "inside": "share of the steps after 2 s inside the funnel (fallen: rest outside)",
            "rms_ss": "steady-state RMS error over both joints, mrad (inf: fell)",
        },
        "interval": f"95 % percentile bootstrap over seeds, {BOOTSTRAP_REPS} resamples (rliable)",
        "plants": plants,
        "controllers": {plant: controller_rows(plant) for plant in plants} if with_controllers else {},
    }
    write_json(out / "summary.json", summary)
    atomic_write_text(out / "summary.md", _markdown(summary) + "\n")
    if figures:
        for plant, groups in plants.items():
            _figures(out, plant, groups)
    return summary
