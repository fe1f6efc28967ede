"""``nsmooth sweep`` killed with SIGKILL at random moments, then ``--resume``: the same table?

    python benchmarks/sweep_kill_resume.py [--trials 20] [--kills 1] [--seed 0]

Runs a small serial sweep (24 one-episode chunks) once uninterrupted, then ``--trials`` times:
starts it in a fresh folder, kills it ``--kills`` times at a random moment (a quarter of the
kills during start-up, the others after it has (re)written ``sweep.csv``: half uniformly over the
time its rows take, half log-uniformly from 1 ms, so that the short window right after the file
appears is hit too; each restart is a ``--resume``), resumes
it to the end and compares ``sweep.csv`` byte for byte with the uninterrupted one. Prints, per
trial, where each kill landed (rows on disk, whether the file ended inside a row) and whether the
tables are identical; exits 1 if any trial differs. ``tests/test_sweep.py`` runs one trial of
five kills.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SPEC_ARGS = [
    "--variants",
    "BLF-CESN-WO",
    "--spreads",
    "0,0.1,0.2,0.3",
    "--episodes",
    "6",
    "--chunk-episodes",
    "1",
    "--episode-seconds",
    "0.4",
]
CHUNKS = 24  # 4 spreads x 6 seeds, one episode each


def sweep_cmd(out: Path, resume: bool = False, args: list[str] = SPEC_ARGS) -> list[str]:
    """The ``nsmooth sweep`` command line of the trials."""
    return [sys.executable, "-m", "agents", "sweep", *args, "--out", str(out), *(["--resume"] * resume)]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


def _inode(path: Path) -> int | None:
    try:
        return path.stat().st_ino
    except FileNotFoundError:
        return None


def _rows(table: Path) -> int:
    try:
        return max(table.read_bytes().count(b"\r\n") - 1, 0)
    except FileNotFoundError:
        return 0


def timed_run(out: Path) -> tuple[float, float]:
    """An uninterrupted sweep into ``out``: (s until it starts writing ``sweep.csv``, s until
    its last row is written)."""
    start = time.perf_counter()
    proc = subprocess.Popen(sweep_cmd(out), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    table, t_table, t_rows = out / "sweep.csv", None, None
    while proc.poll() is None:
        if t_table is None and table.exists():
            t_table = time.perf_counter() - start
        if t_rows is None and _rows(table) == CHUNKS:
            t_rows = time.perf_counter() - start
        time.sleep(0.002)
    if proc.returncode != 0:
        raise RuntimeError(f"the uninterrupted sweep failed: {proc.stderr.read().decode()}")
    total = time.perf_counter() - start
    return (t_table or total), (t_rows or total)


def _kill_once(out: Path, rng: random.Random, startup: float, writing: float) -> dict[str, Any]:
    """Start a ``--resume`` run, SIGKILL it at a random moment; what the kill left on disk."""
    table = out / "sweep.csv"
    before = _inode(table)
    proc = subprocess.Popen(
        sweep_cmd(out, resume=True), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    start = time.perf_counter()
    in_startup = rng.random() < 0.25
    if in_startup:
        delay = rng.uniform(0, startup)
    else:  # wait until it has (re)written the table, then a random part of the work left
        while proc.poll() is None and _inode(table) == before and time.perf_counter() - start < 120:
            time.sleep(0.002)
        left = writing * max(1 - _rows(table) / CHUNKS, 0.05)
        # half uniform over the rows' time, half log-uniform from 1 ms (the short windows too)
        uniform = rng.random() < 0.5
        delay = rng.uniform(0, left) if uniform else math.exp(rng.uniform(math.log(0.001), math.log(left)))
    time.sleep(max(delay - (time.perf_counter() - start if in_startup else 0), 0))
    alive = proc.poll() is None
    proc.kill()
    proc.wait()
    data = table.read_bytes() if table.exists() else b""
    return {
        "phase": "start-up" if in_startup else "writing",
        "killed": alive,
        "rows": _rows(table),
        "cut_line": bool(data) and not data.endswith(b"\r\n"),
    }


def kill_resume_trial(
    out: Path,
    kills: int = 1,
    seed: int = 0,
    timing: tuple[float, float] | None = None,
    max_attempts: int = 40,
) -> dict[str, Any]:
    """Kill the sweep into ``out`` until ``kills`` kills hit a live process, then resume it to
    the end. Returns ``{"kills": n, "events": [...], "returncode": final run's}``."""
    startup, rows_done = timing or (1.0, 3.0)
    rng = random.Random(seed)
    events = []
    while sum(e["killed"] for e in events) < kills and len(events) < max_attempts:
        events.append(_kill_once(out, rng, startup, rows_done - startup))
    final = subprocess.run(sweep_cmd(out, resume=True), env=_env(), capture_output=True, timeout=300)
    if final.returncode != 0:
        raise RuntimeError(f"the final --resume failed: {final.stderr.decode()}")
    return {"kills": sum(e["killed"] for e in events), "events": events, "returncode": final.returncode}


def main() -> int:
    """Run the trials and print what each kill hit."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--kills", type=int, default=1, help="kills per trial")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dir", default=None, help="work folder (default: a temp dir)")
    args = parser.parse_args()
    import tempfile

    root = Path(args.dir or tempfile.mkdtemp(prefix="nsmooth-kill-"))
    timing = timed_run(root / "reference")
    reference = (root / "reference" / "sweep.csv").read_bytes()
    print(f"uninterrupted: rows start after {timing[0]:.2f} s, all written after {timing[1]:.2f} s")
    bad = 0
    for trial in range(args.trials):
        out = root / f"trial-{trial}"
        try:
            result = kill_resume_trial(out, args.kills, args.seed * 1000 + trial, timing)
        except RuntimeError as exc:  # the resume itself failed
            bad += 1
            print(f"trial {trial:2d}: FAILED: {str(exc).strip().splitlines()[-1]}")
            continue
        same = (out / "sweep.csv").read_bytes() == reference
        bad += not same
        hits = ", ".join(
            f"{e['phase']}: {e['rows']} rows{' + cut line' if e['cut_line'] else ''}"
            for e in result["events"]
            if e["killed"]
        )
        verdict = "identical" if same else "DIFFERENT"
        print(f"trial {trial:2d}: {result['kills']} kill(s) ({hits}) -> {verdict}")
    print(f"{args.trials - bad} of {args.trials} trials identical to the uninterrupted table")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
