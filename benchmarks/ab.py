"""A/B of a benchmark script between another checkout (A, e.g. the commit before a change) and this
one (B), run alternately so that a change of load hits both sides:

    python benchmarks/ab.py /path/to/checkout-A env_throughput.py --trials 3 -- --seconds 0.5

Each trial runs ``benchmarks/SCRIPT`` of A, then of B, each in its own process with its own tree
first on ``sys.path`` (``--same-script``: this checkout's script on both sides, for a line A's
script does not print). Every ``ratio X`` a script prints (a ratio to a baseline measured in the
same process, see the scripts) is collected per output line; the summary prints, per line, the
median of A's and of B's ratios over the trials and B/A (1.00: unchanged; 0.95: B 5 % slower).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

_RATIO = re.compile(r"ratio\s+([0-9.]+)")
_LABEL = re.compile(r"^\s*(.*?)\s+[0-9,]")


def stage(tree: Path, where: Path) -> Path:
    """A folder that imports ``tree``'s packages under their installed names (``nsmooth_envs``,
    ``nsmooth.controllers``, ``nsmooth.agents``; docs/design.md#import-names), as links; also under
    the top-level names ``controllers`` and ``agents`` that a tree from before that change imports."""
    where.mkdir(parents=True, exist_ok=True)
    (where / "nsmooth").mkdir(exist_ok=True)
    for link, target in (
        ("nsmooth_envs", "nsmooth_envs"),
        ("nsmooth/controllers", "controllers"),
        ("nsmooth/agents", "agents"),
        ("controllers", "controllers"),  # a tree from before the import names changed
        ("agents", "agents"),
    ):
        if not (where / link).is_symlink():
            (where / link).symlink_to(tree / target, target_is_directory=True)
    return where


def run(tree: Path, script: Path, args: list[str], staged: Path) -> dict[str, float]:
    """The ``ratio`` of every line of ``script``'s output run on ``tree``'s packages, by the line's
    label."""
    env = {**os.environ, "PYTHONPATH": f"{staged}{os.pathsep}{script.parent}"}
    out = subprocess.run(
        [sys.executable, str(script), *args], cwd=tree, env=env, check=True, capture_output=True, text=True
    ).stdout
    ratios = {}
    for line in out.splitlines():
        found = _RATIO.search(line)
        if found:
            label = _LABEL.match(line)
            ratios[label.group(1) if label else line[:30]] = float(found.group(1))
    return ratios


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, help="checkout A (this checkout is B)")
    parser.add_argument("script", help="a script in benchmarks/, e.g. env_throughput.py")
    parser.add_argument("--trials", type=int, default=3, help="alternations of A and B")
    parser.add_argument("--same-script", action="store_true", help="run this checkout's script on both sides")
    argv = sys.argv[1:]
    cut = argv.index("--") if "--" in argv else len(argv)
    args, rest = parser.parse_args(argv[:cut]), argv[cut + 1 :]  # after --: the script's arguments
    here = Path(__file__).resolve().parents[1]
    runs: dict[str, list[dict[str, float]]] = {"A": [], "B": []}
    trees = {"A": args.base.resolve(), "B": here}
    with tempfile.TemporaryDirectory(prefix="nsmooth-ab-") as tmp:
        staged = {side: stage(tree, Path(tmp) / side) for side, tree in trees.items()}
        for trial in range(args.trials):
            for side, tree in trees.items():
                source = here if args.same_script else tree
                script = source / "benchmarks" / args.script
                runs[side].append(run(tree, script, rest, staged[side]))
                print(f"trial {trial + 1} {side}: {runs[side][-1]}", flush=True)
    for label in runs["B"][0]:
        a = float(np.median([r[label] for r in runs["A"] if label in r]))
        b = float(np.median([r[label] for r in runs["B"]]))
        print(f"{label:40s} A {a:6.3f} | B {b:6.3f} | B/A {b / a:5.3f}")


if __name__ == "__main__":
    main()
