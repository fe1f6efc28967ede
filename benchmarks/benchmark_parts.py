"""The full benchmark in resumable parts: one ``nsmooth benchmark`` run per (plant, scenario,
group of contenders or the trained RL agents), each into its own folder, skipped when its
leaderboard is already there; then ``merge`` assembles the parts into one leaderboard per plant
(``results/benchmark/<plant>/``). A group may also come as one whole-suite run (``<plant>-all-<group>/``).

    python benchmarks/benchmark_parts.py run --plant scorbot --group fixed   # resumable: rerun it
    python benchmarks/benchmark_parts.py merge --plant scorbot               # once every part is in

For a machine where one whole run does not fit in the time it has (the full suite is about an
hour of CPU per plant; a session that ends kills a run, and ``nsmooth benchmark`` writes a plant's
leaderboard at the end): a killed part loses only itself. The parts are rows of one table: the
same suite, scenarios, episodes and seeds (``read_leaderboard`` refuses a part of other ones).
Groups: ``fixed`` (the contenders whose gains this round's tuning does not change), ``tuned``
(those it does: PID-DZ, CT-FF, LQR and the same behind the estimator), ``ours`` (FUNNEL-CT-KF,
BLF-CESN-WO+KF), ``rl`` (the RL recipe's trained agents in ``results/rl``, one row per group).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from nsmooth.agents.benchmark.plant import read_leaderboard
from nsmooth.agents.benchmark.report import write_leaderboard
from nsmooth.agents.benchmark.run import BenchmarkResult, select_scenarios
from nsmooth.agents.common.contenders import benchmark_names
from nsmooth_envs import env_id_of
from nsmooth_envs.files import FolderLock

GROUPS = {
    "tuned": ["PID-DZ", "CT-FF", "LQR", "PID-DZ+KF", "CT-FF+KF", "LQR+KF"],
    "ours": ["FUNNEL-CT-KF", "BLF-CESN-WO+KF"],
}
GROUPS["fixed"] = [n for n in benchmark_names() if not any(n in g for g in GROUPS.values())]
PARTS = Path("results/benchmark-parts")
AGENTS = "results/rl"
ALL_GROUPS = (*GROUPS, "rl")


def part_dir(plant: str, scenario: str, group: str) -> Path:
    return PARTS / f"{plant}-{scenario}-{group}"


def finished(out: Path, plant: str) -> bool:
    """Whether a part's leaderboard is there with every row run (an agents' part writes its
    leaderboard after each group: one a kill stopped lists the groups still ``pending``)."""
    path = out / plant / "leaderboard.json"
    if not path.is_file():
        return False
    try:
        return not json.loads(path.read_text()).get("pending")
    except (OSError, ValueError):
        return False


def run(plant: str, group: str) -> int:
    for scenario in select_scenarios("full", plant):
        out = part_dir(plant, scenario.name, group)
        if finished(out, plant):
            print(f"{out}: done", flush=True)
            continue
        cmd = [
            sys.executable,
            "-m",
            "nsmooth.agents",
            "benchmark",
            "--suite",
            "full",
            "--plant",
            plant,
            "--scenarios",
            scenario.name,
            "--out",
            str(out),
        ]
        if (out / plant / "leaderboard.json").is_file():
            cmd.append("--resume")  # a part a kill stopped: its finished rows are kept
        if group == "rl":
            cmd += ["--contenders", "none", "--agents", AGENTS]
        else:
            cmd += ["--contenders", ",".join(GROUPS[group])]
        print(" ".join(cmd), flush=True)
        if subprocess.run(cmd).returncode:
            return 1
    return 0


def merge(plant: str, out: Path, without: tuple[str, ...] = ()) -> None:
    """One leaderboard of every part of ``plant``; the ``rl`` group may be missing as a whole (its
    rows are then left out, and a note says so), any other missing part is an error; the groups
    ``without`` are left out (their rows then come later: merge again)."""
    scenarios = select_scenarios("full", plant)
    result = BenchmarkResult(plant, env_id_of(plant), "full", scenarios, [], {})
    whole = {
        g: read_leaderboard(part_dir(plant, "all", g) / plant, plant, scenarios, "full") for g in ALL_GROUPS
    }
    groups = [g for g in ALL_GROUPS if g not in without]
    started = any((part_dir(plant, s.name, "rl") / plant).is_dir() for s in scenarios)
    if "rl" in groups and whole["rl"] is None and not started:
        groups.remove("rl")
        print(f"{plant}: no part of the rl group yet: the leaderboard has no agents' rows")
    for scenario in scenarios:
        for group in groups:
            part = whole[group] or read_leaderboard(
                part_dir(plant, scenario.name, group) / plant, plant, [scenario], "full"
            )
            if part is None or part.pending:
                what = "missing" if part is None else f"unfinished ({', '.join(part.pending)} pending)"
                raise SystemExit(f"{what} part {part_dir(plant, scenario.name, group)}")
            for c in part.contenders:
                result.cells.setdefault(c, {})[scenario.name] = part.cells[c][scenario.name]
            result.subsets.update(part.subsets)
            result.agents.update(part.agents)
            result.skipped += [s for s in part.skipped if s not in result.skipped]
            result.scenario_seconds[scenario.name] = result.scenario_seconds.get(
                scenario.name, 0.0
            ) + part.scenario_seconds.get(scenario.name, 0.0)
            result.wall_s += part.wall_s / (len(scenarios) if whole[group] else 1)
    order = {n: i for i, n in enumerate(benchmark_names())}
    agents = [c for c in result.cells if c in result.agents]
    controllers = [c for c in result.cells if c not in result.agents]
    result.contenders = sorted(controllers, key=lambda c: order.get(c, len(order))) + agents
    command = (
        f"python benchmarks/benchmark_parts.py run --plant {plant} --group GROUP (each group), then merge"
    )
    with FolderLock(out / plant):
        print(write_leaderboard(out / plant, result, command))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("run", "merge"))
    parser.add_argument("--plant", required=True)
    parser.add_argument("--group", choices=ALL_GROUPS, default="fixed")
    parser.add_argument("--out", default="results/benchmark", help="merge: where the leaderboards go")
    parser.add_argument("--without", default="", help="merge: comma-separated groups to leave out")
    args = parser.parse_args(argv)
    if args.action == "run":
        return run(args.plant, args.group)
    merge(args.plant, Path(args.out), tuple(g for g in args.without.split(",") if g))
    return 0


if __name__ == "__main__":
    sys.exit(main())
