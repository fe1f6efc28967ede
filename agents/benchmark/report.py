"""The benchmark's leaderboard: ``leaderboard.md``, ``leaderboard.csv``, ``leaderboard.json`` and
``heatmap.png`` for one plant (rows: contenders; columns: scenarios).

Every cell holds the violating-episode share with its Wilson 95 % interval, the failures, the
median steady-state RMS error, the max ξ and the peak |torque| (definitions:
:mod:`nsmooth.agents.benchmark.run`); a contender that records its solve times adds the median; a cell a
contender did not run (outside its subset, :data:`nsmooth.agents.benchmark.run.SUBSETS`) reads "not run",
never a number, and the leaderboard lists each subset and why.

The trained RL agents' rows (``--agents``, :mod:`nsmooth.agents.benchmark.agent_rows`) follow the
controllers', labelled ``GROUP (RL, n seeds)``; their cells pool the seeds' episodes and add the
range of the seeds' own shares, and the leaderboard lists every seed's counts, the unfinished
runs skipped and the seeds counted as failed.

Each file is written atomically (:mod:`nsmooth_envs.files`), ``leaderboard.json`` last: a kill at
any moment leaves every file whole, and once the JSON holds a row every file holds it. The JSON
is what ``--resume`` reads back (:func:`nsmooth.agents.benchmark.plant.read_leaderboard`).
"""

from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from nsmooth.agents.benchmark.cells import CHATTER_SATURATED, CHATTER_TV_RATE
from nsmooth.agents.benchmark.run import BenchmarkResult
from nsmooth.agents.common.contenders import how_tuned
from nsmooth.agents.common.output import png_bytes
from nsmooth_envs.files import atomic_write_bytes, atomic_write_text, ensure_writable_dir, write_json

__all__ = [
    "write_leaderboard",
    "csv_header",
    "format_cell",
    "LEADERBOARD_FILES",
    "CELL_FIELDS",
    "AGENT_DEFINITIONS",
]

LEADERBOARD_FILES = ("leaderboard.md", "leaderboard.csv", "leaderboard.json", "heatmap.png")
"""The files :func:`write_leaderboard` writes into a plant's folder."""

CELL_FIELDS = (
    "status",
    "episodes",
    "violating",
    "share",
    "share_lo",
    "share_hi",
    "failed",
    "rms_ss",
    "max_xi",
    "peak_u",
    "saturated",
    "tv_rate",
    "rms_u",
    "chattering",
    "median_solve_ms",
    "median_solve_cpu_ms",
)
"""The CSV's columns per scenario, ``<scenario>:<field>``."""

_DEFINITIONS = (
    "Each cell: **violating episodes / episodes** (an episode violates if one step leaves the funnel; "
    "a failed episode counts as violating) with the Wilson 95 % interval of the share; **failed** "
    "episodes (fell, blew up, controller faulted or raised); **RMS** = median over episodes of the "
    "steady-state RMS error (after the scenario's transient) over both joints, rad (a failed episode "
    "counts as ∞); **ξ** = "
    "max ξ over episodes and joints (≥ 1: outside the funnel; a failed episode counts ≥ 1); "
    "**sat** = share of steps with a torque at its bound ±u_max; **TV** = median over episodes of the "
    "torque's total variation per second (the larger joint's), N·m/s; **⚠ chattering**: sat above "
    f"{CHATTER_SATURATED:.0%} or TV above {CHATTER_TV_RATE:g} u_max per second, a bang-bang loop no drive "
    "should run, flagged even when no episode leaves the funnel; the JSON and CSV also hold the peak "
    "and RMS torque; **solve** = median wall time of one solve (CPU time in "
    "brackets; controllers that solve an optimisation online); *not run*: the contender runs a subset "
    "of the suite (see *Subsets* and *Like for like*), not a failure and not a zero."
)
AGENT_DEFINITIONS = (
    "Rows **GROUP (RL, n seeds)**: trained RL agents (the RL recipe's runs, `nsmooth benchmark --agents`): "
    "every finished seed of the group, no best seed; each cell pools the episodes of all the seeds "
    "(n × the scenario's episodes) for every metric; *seeds* = the range of the seeds' own violating "
    "shares (and their interquartile mean, IQM); a seed that cannot be loaded or run counts as failed "
    "episodes (see *RL agents*)."
)
"""The leaderboard's note on the agents' rows (written when it has some)."""


def _number(x: float, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if math.isinf(x):
        return "∞"
    if x == 0 or 1e-2 <= abs(x) < 1e4:
        return f"{x:.{digits}g}"
    return f"{x:.1e}"


def format_cell(cell: dict[str, Any], separator: str = "<br>") -> str:
    """A cell as text: ``k/n [lo, hi]`` (``of N`` if capped), then RMS, ξ, u, the median solve
    time if recorded, then ``N failed`` if any; *not run* for a cell not run."""
    cell = {k: (math.nan if v is None else v) for k, v in cell.items()}  # null in the JSON: no number
    if cell.get("status") == "not run":
        return "*not run*"
    lo, hi = cell["share_ci"]
    of = f" of {cell['episodes_of']}" if "episodes_of" in cell else ""
    parts = [
        f"**{cell['violating']}/{cell['episodes']}**{of} [{lo:.2f}, {hi:.2f}]",
        f"RMS {_number(cell['rms_ss'])} · ξ {_number(cell['max_xi'])}",
    ]
    saturated, tv = cell.get("saturated", math.nan), cell.get("tv_rate", math.nan)
    if not (math.isnan(saturated) and math.isnan(tv)):
        sat = "–" if math.isnan(saturated) else f"{saturated:.0%}"
        parts.append(
            f"sat {sat} · TV {_number(tv, 2)}" + (" **⚠ chattering**" if cell.get("chattering") else "")
        )
    solve, cpu = cell.get("median_solve_ms", math.nan), cell.get("median_solve_cpu_ms", math.nan)
    if not math.isnan(solve):
        parts.append(f"solve {_number(solve)} ms" + ("" if math.isnan(cpu) else f" (CPU {_number(cpu)})"))
    seeds = cell.get("seeds") or []
    if len(seeds) > 1:
        shares = [s["share"] for s in seeds]
        iqm = cell.get("share_iqm")
        if min(shares) == max(shares):
            parts.append(f"seeds all {min(shares):.2f}")
        else:
            parts.append(
                f"seeds {min(shares):.2f}–{max(shares):.2f}" + ("" if iqm is None else f" (IQM {iqm:.2f})")
            )
    if cell["failed"]:
        parts.append(f"**{cell['failed']} failed**")
    return separator.join(parts)


_MARKDOWN_SPECIAL = re.compile(r"([\\`*_\[\]<>])")


def md_label(label: str) -> str:
    """A row's label as Markdown text (a user's ``module:factory`` or ``sb3:PATH`` may hold
    characters Markdown reads as markup)."""
    return _MARKDOWN_SPECIAL.sub(r"\\\1", label)


def controller_rows(result: BenchmarkResult) -> list[str]:
    return [c for c in result.contenders if c not in result.agents]


def _agents_section(result: BenchmarkResult) -> list[str]:
    """The leaderboard's *RL agents* section: each group's seeds and their own counts per
    scenario, the seeds counted as failed, the unfinished runs skipped, the rows not run yet."""
    if not (result.agents or result.skipped or result.pending):
        return []
    names = [s.name for s in result.scenarios]
    lines = ["", "## RL agents", ""]
    roots = sorted({info["root"] for info in result.agents.values()})
    if roots:
        lines += [
            f"Trained agents found under {', '.join(f'`{r}`' for r in roots)} (the RL recipe's "
            "`<plant>/<group>/s<seed>/`). Each seed's own violating episodes / episodes per scenario "
            "(its failed episodes in brackets):",
            "",
            "| row | seed | " + " | ".join(names) + " |",
            "|---|---|" + "---|" * len(names),
        ]
        for label in result.agents:
            cells = result.cells[label]
            seeds = [s["seed"] for s in result.agents[label]["seeds"]]
            for k, seed in enumerate(seeds):
                row = []
                for n in names:
                    own = cells[n]["seeds"][k] if cells[n].get("seeds") else None
                    row.append(
                        "–"
                        if own is None
                        else f"{own['violating']}/{own['episodes']}"
                        + (f" ({own['failed']})" if own["failed"] else "")
                    )
                lines.append(f"| {label if k == 0 else ''} | s{seed} | " + " | ".join(row) + " |")
    broken = [(label, s) for label, info in result.agents.items() for s in info["seeds"] if s["problem"]]
    if broken:
        lines += ["", "Seeds counted as failed on every episode (they cannot run):", ""]
        lines += [f"- {label} s{s['seed']}: {s['problem']}" for label, s in broken]
    if result.skipped:
        lines += ["", "Skipped, unfinished (not in any row):", ""]
        lines += [f"- {s['group']} s{s['seed']} (`{s['folder']}`): {s['why']}" for s in result.skipped]
    if result.pending:
        lines += [
            "",
            "**Not run yet** (this leaderboard was written while the agents ran; "
            "`nsmooth benchmark ... --resume` runs them): " + ", ".join(result.pending),
        ]
    return lines


def _subsets(result: BenchmarkResult) -> list[str]:
    """The leaderboard's *Subsets* section: which contenders ran which scenarios, how many
    episodes, why, and their median solve time per scenario run (none: empty)."""
    if not result.subsets:
        return []
    lines = [
        "",
        "## Subsets",
        "",
        "| contender | scenarios run | episodes at most | median solve (wall), ms | why |",
        "|---|---|---|---|---|",
    ]
    for name, subset in result.subsets.items():
        ran = [n for n, cell in result.cells[name].items() if cell.get("status") != "not run"]
        solve = ", ".join(
            f"{n} {_number(result.cells[name][n].get('median_solve_ms', math.nan))}" for n in ran
        )
        lines.append(
            f"| {name} | {', '.join(ran) or '(none)'} | {subset.max_episodes} | {solve or '–'} "
            f"| {subset.why} |"
        )
    not_run = [
        (c, n, cell["reason"])
        for c in result.contenders
        for n, cell in result.cells[c].items()
        if cell.get("status") == "not run" and c not in result.subsets
    ]
    lines += [f"- {c} not run on {n}: {why}" for c, n, why in not_run]
    return lines


def _like_for_like(result: BenchmarkResult) -> list[str]:
    """The *Like for like* section: on each subset contender's episodes (its scenarios' first
    seeds), every contender's violating episodes, so that a subset's count is read against the
    others' on the same episodes (none: empty)."""
    lines: list[str] = []
    for name, subset in result.subsets.items():
        ran = [n for n, cell in result.cells[name].items() if cell.get("status") != "not run"]
        rows = [c for c in result.contenders if c != name and c not in result.agents]
        if not ran or not any(
            result.cells[c][n].get("like_for_like", {}).get(name) for c in rows for n in ran
        ):
            continue
        lines += [
            "",
            f"## Like for like: on {name}'s episodes",
            "",
            f"Each contender's violating episodes on the first {subset.max_episodes} episodes of each "
            f"scenario {name} runs (the same seeds, plants and initial errors):",
            "",
            "| contender | " + " | ".join(ran) + " |",
            "|---|" + "---|" * len(ran),
        ]
        for c in [name, *rows]:
            texts = []
            for n in ran:
                cell = (
                    result.cells[c][n] if c == name else result.cells[c][n].get("like_for_like", {}).get(name)
                )
                texts.append(
                    "–"
                    if not cell
                    else f"{cell['violating']}/{cell['episodes']}"
                    + (f" ({cell['failed']} failed)" if cell["failed"] else "")
                )
            lines.append(f"| {md_label(c)} | " + " | ".join(texts) + " |")
    return lines


def _tuning(result: BenchmarkResult) -> list[str]:
    """The *How each row was tuned* section: how each controller row's gains were set, and on
    what, the rows that share a note together (docs/benchmark/index.md#tuning)."""
    groups: dict[str, list[str]] = {}
    for c in controller_rows(result):
        groups.setdefault(how_tuned(c) or "not one of the package's: its own", []).append(md_label(c))
    if not groups:
        return []
    return ["", "## How each row was tuned", ""] + [
        f"- **{', '.join(rows)}**: {note}" for note, rows in groups.items()
    ]


def csv_header(scenarios: list[str]) -> list[str]:
    """``contender`` then ``<scenario>:<field>`` for every scenario and :data:`CELL_FIELDS`."""
    return ["contender"] + [f"{s}:{f}" for s in scenarios for f in CELL_FIELDS]


def _markdown(result: BenchmarkResult, command: str) -> str:
    names = [s.name for s in result.scenarios]
    lines = (
        [f"# Benchmark — {result.env_id} ({result.plant}), suite `{result.suite}`", "", _DEFINITIONS, ""]
        + ([AGENT_DEFINITIONS, ""] if result.agents else [])
        + ["| contender | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    )
    for c in result.contenders:
        lines.append(
            f"| {md_label(c)} | " + " | ".join(format_cell(result.cells[c][n]) for n in names) + " |"
        )
    lines += [
        "",
        "## Scenarios",
        "",
        "| scenario | episodes | seeds | steady after | s | description | shows |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in result.scenarios:
        seeds = s.episode_seeds
        span = f"{seeds[0]}–{seeds[-1]}" if len(seeds) > 1 else f"{seeds[0]}"
        seconds = result.scenario_seconds.get(s.name, math.nan)
        lines.append(
            f"| {s.name} | {s.episodes} | {span} | {s.transient:g} s | {seconds:.1f} | {s.description} "
            f"| {s.shows or '–'} |"
        )
    lines += _subsets(result)
    lines += _like_for_like(result)
    lines += _tuning(result)
    lines += _agents_section(result)
    errors = [
        (c, n, result.cells[c][n]["error"])
        for c in result.contenders
        for n in names
        if result.cells[c][n]["error"]
    ]
    if errors:
        lines += ["", "## Errors", ""] + [f"- {c} on {n}: {e}" for c, n, e in errors]
    commands = _commands(result, command)
    lines += [
        "",
        f"Produced by `{commands[0]}`"
        + "".join(f", then `{c}`" for c in commands[1:])
        + f" in {result.wall_s:.0f} s (column *s*: wall time of each scenario, every contender).",
    ]
    return "\n".join(lines) + "\n"


def _csv(result: BenchmarkResult) -> str:
    names = [s.name for s in result.scenarios]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(csv_header(names))
    for c in result.contenders:
        row: list[Any] = [c]
        for n in names:
            cell = result.cells[c][n]
            flat = {
                "status": "run",
                "median_solve_ms": math.nan,
                "median_solve_cpu_ms": math.nan,
                "saturated": math.nan,
                "tv_rate": math.nan,
                "rms_u": math.nan,
                "chattering": None,
                **cell,
                "share_lo": cell["share_ci"][0],
                "share_hi": cell["share_ci"][1],
            }
            row += [flat[f] for f in CELL_FIELDS]
        writer.writerow(row)
    return buf.getvalue()


def _commands(result: BenchmarkResult, command: str) -> list[str]:
    """The runs that made the leaderboard, oldest first (a repeated ``--resume`` once)."""
    out: list[str] = []
    for c in [*result.commands, command or "nsmooth benchmark"]:
        if not out or out[-1] != c:
            out.append(c)
    return out


def _json(result: BenchmarkResult, command: str) -> dict[str, Any]:
    definitions = _DEFINITIONS + (" " + AGENT_DEFINITIONS if result.agents else "")
    return {
        "plant": result.plant,
        "env_id": result.env_id,
        "suite": result.suite,
        "command": command,
        "commands": _commands(result, command),
        "wall_s": result.wall_s,
        "scenario_seconds": result.scenario_seconds,
        "definitions": definitions,
        "contenders": result.contenders,
        "agents": result.agents,
        "skipped": result.skipped,
        "pending": result.pending,
        "scenarios": [s.to_dict() for s in result.scenarios],
        "cells": result.cells,
        "subsets": {
            name: {"scenarios": list(s.scenarios), "max_episodes": s.max_episodes, "why": s.why}
            for name, s in result.subsets.items()
        },
    }


def _heatmap(result: BenchmarkResult) -> bytes:
    """Contenders × scenarios, colour = violating share, each cell annotated with the share
    (and ``N failed``); PNG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names, rows = [s.name for s in result.scenarios], result.contenders
    share = np.array([[result.cells[c][n]["share"] for n in names] for c in rows], dtype=np.float64)
    labels = max(len(r) for r in rows) if rows else 0  # room for the row labels (the agents' are long)
    width = max(2.0, 1.2 + 0.07 * labels) + 1.05 * len(names)
    fig, ax = plt.subplots(figsize=(width, 1.3 + 0.45 * len(rows)), dpi=110)
    image = ax.imshow(share, cmap="RdYlGn_r", vmin=0.0, vmax=1.0, aspect="auto")
    for i, c in enumerate(rows):
        for j, n in enumerate(names):
            cell = result.cells[c][n]
            if cell.get("status") == "not run":
                ax.text(j, i, "not run", ha="center", va="center", fontsize=7, color="0.35", style="italic")
                continue
            text = f"{cell['share']:.2f}" if cell["episodes"] > 1 else f"{cell['violating']}/1"
            if "episodes_of" in cell:  # a capped contender: its count, not the column's
                text = f"{cell['violating']}/{cell['episodes']} of {cell['episodes_of']}"
            shares = [s["share"] for s in cell.get("seeds") or []]
            if len(shares) > 1 and max(shares) > min(shares):  # an agents' row: the seeds' spread
                text += f"\n({min(shares):.2f}–{max(shares):.2f})"
            if cell["failed"]:
                text += f"\n{cell['failed']} failed"
            if cell.get("chattering"):
                text += "\n⚠ chatter"
                ax.add_patch(_hatch(j, i))
            dark = not math.isnan(share[i, j]) and (share[i, j] < 0.2 or share[i, j] > 0.8)
            ax.text(
                j,
                i,
                text,
                ha="center",
                va="center",
                fontsize=7.5,
                color="white" if dark else "black",
                fontweight="bold" if cell["failed"] else None,
            )
    if result.agents and len(rows) > len(result.agents):  # the controllers above, the agents below
        ax.axhline(len(controller_rows(result)) - 0.5, color="black", linewidth=1.5)
    episodes = {s.name: s.episodes for s in result.scenarios}
    ax.set_xticks(range(len(names)), [f"{n}\n({episodes[n]} ep)" for n in names], fontsize=8)
    ax.set_yticks(range(len(rows)), rows, fontsize=8)
    ax.tick_params(top=True, labeltop=True, bottom=False, labelbottom=False)
    plt.setp(ax.get_xticklabels(), rotation=30, ha="left", rotation_mode="anchor")
    bar = fig.colorbar(image, ax=ax, fraction=0.03, pad=0.02)
    bar.set_label("share of episodes leaving the funnel", fontsize=8)
    title = f"{result.env_id} ({result.plant}), suite '{result.suite}': violating-episode share"
    title += "\nhatched, ⚠ chatter: torque at its bound or sweeping its range (a bang-bang loop)"
    if result.agents:
        title += "\nRL rows: seeds' episodes pooled (min–max over seeds)"
    ax.set_title(title, fontsize=10, pad=12)
    fig.tight_layout()
    return png_bytes(fig)


def _hatch(j: int, i: int) -> Any:
    """The hatched frame of a chattering cell of the heatmap."""
    from matplotlib.patches import Rectangle

    return Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="///", edgecolor="0.25", linewidth=0)


def write_leaderboard(
    out: str | Path, result: BenchmarkResult, command: str = "", figure: bool = True
) -> list[Path]:
    """Write :data:`LEADERBOARD_FILES` into ``out`` (created), each atomically, the JSON last;
    return the paths (in :data:`LEADERBOARD_FILES`' order). Call it holding ``FolderLock(out)``."""
    out = ensure_writable_dir(out)
    paths = [out / name for name in LEADERBOARD_FILES]
    figure = figure and bool(result.contenders)  # no row (nothing ran yet): no figure
    atomic_write_text(paths[0], _markdown(result, command))
    atomic_write_text(paths[1], _csv(result))
    if figure:
        atomic_write_bytes(paths[3], _heatmap(result))
    else:
        paths[3].unlink(missing_ok=True)  # an earlier run's: stale
    write_json(paths[2], _json(result, command))
    return paths if figure else paths[:3]
