"""The residual agents against their own base, with and without the descent guard, on every column
of the full suite (docs/rl.md#guard).

    python benchmarks/residual_guard.py run [--plant pendulum] [--groups G1,G2] [--minutes 60]
    python benchmarks/residual_guard.py report     # results/rl/guard/<plant>.md
    python benchmarks/residual_guard.py plot       # docs/img/rl-guard-<plant>.png

For each residual group of the RL recipe (``results/rl/<plant>/<group>/s<seed>``) and each
scenario of the full suite, three cells made as the benchmark makes them
(:func:`nsmooth.agents.benchmark.agent_rows.group_cell`, :func:`nsmooth.agents.benchmark.run.run_scenario`):

* ``base``: the group's own base controller alone, with the gains the agents were trained over
  (:func:`nsmooth.agents.rl.config.residual_base`: the LQR's pinned Bryson tolerances, not the
  benchmark's retuned LQR row; a paper variant in safe mode);
* ``residual``: the group's seeds as trained (the benchmark's RL row);
* ``guarded``: the same seeds with the descent guard.

Results land one (group, scenario) at a time in ``results/rl/guard/<plant>.json`` (resumable:
a cell there is not run again); ``report`` writes ``results/rl/guard/<plant>.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import nsmooth_envs
from nsmooth import controllers
from nsmooth.agents.benchmark.agent_rows import find_agent_groups, group_cell
from nsmooth.agents.benchmark.run import run_scenario
from nsmooth.agents.rl.config import residual_base
from nsmooth_envs.files import write_json
from nsmooth_envs.scenarios import get_suite

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "rl" / "guard"
KEEP = ("episodes", "violating", "share", "share_lo", "share_hi", "failed", "rms_ss", "max_xi", "chattering")


def _base_name(group: str) -> str:
    """``PPO+LQR+shield@1000Hz`` → ``LQR``."""
    return group.split("@")[0].split("+")[1]


def _keep(cell: dict) -> dict:
    return {k: cell.get(k) for k in KEEP}


def run(plant: str, groups: list[str] | None, minutes: float) -> None:
    env_id = nsmooth_envs.env_id_of(plant)
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{plant}.json"
    done = json.loads(path.read_text()) if path.is_file() else {}
    found = [g for g in find_agent_groups(ROOT / "results" / "rl", plant).groups if "+" in g.group]
    if groups is not None:  # in the order given
        by_name = {g.group: g for g in found}
        found = [by_name[g] for g in groups if g in by_name]
    deadline = time.time() + 60 * minutes
    for group in found:
        base = _base_name(group.group)
        safe = {"safe_mode": True} if base in controllers.VARIANTS else {}  # as TrainedAgent builds it
        for scenario in get_suite("full"):
            key = f"{group.group}|{scenario.name}"
            if key in done:
                continue
            if time.time() > deadline:
                print("deadline: stopping (resume with the same command)", flush=True)
                return
            t0 = time.perf_counter()
            label = f"{base} (residual base)"
            factories = {label: lambda env, base=base, safe=safe: residual_base(base, env, **safe)}
            base_cell = run_scenario(env_id, scenario, [label], factories=factories)[label]
            plain = group_cell(env_id, group, scenario)
            guarded = group_cell(env_id, group, scenario, guard=True)
            done[key] = {"base": _keep(base_cell), "residual": _keep(plain), "guarded": _keep(guarded)}
            write_json(path, done)
            counts = ", ".join(f"{k} {c['violating']}/{c['episodes']}" for k, c in done[key].items())
            print(f"{group.group} {scenario.name}: {counts} ({time.perf_counter() - t0:.0f} s)", flush=True)


def _fmt(cell: dict) -> str:
    rms = cell.get("rms_ss")
    rms_s = "–" if rms is None or rms != rms else f"{rms * 1e3:.3g}"
    flag = " ⚠" if cell.get("chattering") else ""
    return f"{cell['violating']}/{cell['episodes']} · {rms_s}{flag}"


def report(plant: str) -> Path:
    data = json.loads((OUT / f"{plant}.json").read_text())
    groups = sorted({k.split("|")[0] for k in data})
    order = [s.name for s in get_suite("full")]
    lines = [
        f"The residual agents against their own base on the {plant}: "
        "`python benchmarks/residual_guard.py run` (then `report`). Per column: violating episodes / "
        "episodes · steady RMS of the worse joint, mrad (⚠: chattering). *base*: the group's base "
        "controller alone with the gains it was trained over; *residual*: the agents as trained; "
        "*guarded*: with the descent guard (docs/rl.md#guard); the seeds' episodes pooled (3 seeds: three "
        "times the base's episodes, the same ones). Bold: worse than its base (a larger share of "
        "violating episodes).",
        "",
    ]
    for group in groups:
        rows, count = [], {"residual": 0, "guarded": 0}
        for name in order:
            cells = data.get(f"{group}|{name}")
            if cells is None:
                continue
            base_share = cells["base"]["violating"] / cells["base"]["episodes"]
            worse = {k: cells[k]["violating"] / cells[k]["episodes"] > base_share for k in count}
            for k in count:
                count[k] += worse[k]
            row = [
                _fmt(cells["base"]),
                *(f"**{_fmt(cells[k])}**" if worse[k] else _fmt(cells[k]) for k in count),
            ]
            rows.append(f"| `{name}` | " + " | ".join(row) + " |")
        lines += [
            f"**{group}**: worse than its base on {count['residual']} of {len(rows)} columns as trained, "
            f"on {count['guarded']} with the guard.",
            "",
            "| column | base | residual | guarded |",
            "|---|---|---|---|",
            *rows,
            "",
        ]
    out = OUT / f"{plant}.md"
    out.write_text("\n".join(lines))
    return out


def plot(plant: str) -> Path:
    """``docs/img/rl-guard-<plant>.png``: per group and column, the violating share of the base,
    the residual and the guarded residual, with their Wilson intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from nsmooth.agents.common.stats import wilson_interval

    data = json.loads((OUT / f"{plant}.json").read_text())
    groups = [g for g in dict.fromkeys(k.split("|")[0] for k in data)]
    order = [s.name for s in get_suite("full") if any(f"{g}|{s.name}" in data for g in groups)]
    fig, axes = plt.subplots(
        len(groups), 1, figsize=(10, 1.9 * len(groups) + 0.6), sharex=True, squeeze=False
    )
    styles = {
        "base": ("k", "s", "own base alone"),
        "residual": ("tab:red", "o", "residual as trained"),
        "guarded": ("tab:blue", "^", "residual with the guard"),
    }
    x = np.arange(len(order))
    for ax, group in zip(axes[:, 0], groups, strict=True):
        for i, (kind, (color, marker, label)) in enumerate(styles.items()):
            xs, ys, lo, hi = [], [], [], []
            for j, name in enumerate(order):
                cell = data.get(f"{group}|{name}", {}).get(kind)
                if cell is None:
                    continue
                k, n = cell["violating"], cell["episodes"]
                a, b = wilson_interval(k, n)
                xs.append(j + (i - 1) * 0.22)
                ys.append(k / n)
                lo.append(max(k / n - a, 0.0))
                hi.append(max(b - k / n, 0.0))
            ax.errorbar(xs, ys, yerr=[lo, hi], fmt=marker, color=color, ms=4, lw=1, capsize=2, label=label)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("violating\nshare", fontsize=8)
        ax.set_title(group, fontsize=9, loc="left")
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, ncol=3, loc="upper center", bbox_to_anchor=(0.5, 0.965))
    axes[-1, 0].set_xticks(x, order, rotation=45, ha="right", fontsize=8)
    fig.suptitle(f"{plant}: residual agents against their own base (95 % Wilson intervals)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    out = ROOT / "docs" / "img" / f"rl-guard-{plant}.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run")
    r.add_argument("--plant", default="pendulum")
    r.add_argument("--groups", default=None, help="comma-separated groups (default: every residual group)")
    r.add_argument("--minutes", type=float, default=60.0, help="no cell starts after this")
    for name in ("report", "plot"):
        sub.add_parser(name).add_argument("--plant", default="pendulum")
    args = parser.parse_args()
    if args.command == "run":
        run(args.plant, args.groups.split(",") if args.groups else None, args.minutes)
    elif args.command == "report":
        print(f"wrote {report(args.plant)}")
    else:
        print(f"wrote {plot(args.plant)}")


if __name__ == "__main__":
    main()
