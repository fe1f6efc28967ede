"""The ``processes`` backend (the standard library's spawned processes): the results of a serial
run, errors caught per item, workers that exit once their driver is killed, and ``nsmooth
benchmark`` on it (the serial leaderboards)."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from nsmooth.agents.cli import main
from nsmooth.agents.common.backends import BACKENDS, Backend, map_backend

WORKER_EXIT_SECONDS = 10.0
"""How soon every worker of a killed driver must be gone."""


def test_the_processes_backend_gives_the_serial_results_and_catches_errors_per_item():
    assert "processes" in BACKENDS
    items = [4.0, -1.0, 9.0, "x", 16.0]
    serial = sorted(Backend("serial").imap(math.sqrt, items))
    processes = sorted(Backend("processes", jobs=2).imap(math.sqrt, items))
    assert processes == serial
    by_index = {index: (result, error) for index, result, error in processes}
    assert by_index[0] == (2.0, None) and by_index[2] == (3.0, None) and by_index[4] == (4.0, None)
    assert by_index[1] == (None, "ValueError: math domain error")
    assert by_index[3][0] is None and by_index[3][1].startswith("TypeError: ")
    assert sorted(map_backend(abs, [-1, 2, -3], "processes", jobs=2)) == [1, 2, 3]
    with pytest.raises(ValueError, match="math domain error"):  # catch=False: the task's error
        list(map_backend(math.sqrt, [4.0, -1.0], "processes", jobs=2))
    assert list(Backend("processes").imap(abs, [])) == []


def test_a_processes_worker_that_dies_fails_its_task_not_the_iteration():
    outcomes = list(Backend("processes", jobs=1).imap(os._exit, [1]))  # the worker exits at once
    assert len(outcomes) == 1
    index, result, error = outcomes[0]
    assert (index, result) == (0, None) and error.startswith("BrokenProcessPool")


def _pid(_item: object) -> int:
    return os.getpid()


def test_inside_with_the_processes_backend_keeps_its_workers_and_replaces_a_broken_pool():
    with Backend("processes", jobs=2) as backend:
        first = {pid for _, pid, _ in backend.imap(_pid, range(4))}
        assert 1 <= len(first) <= 2 and os.getpid() not in first
        assert {pid for _, pid, _ in backend.imap(_pid, range(4))} <= first  # the same workers
        ((index, result, error),) = backend.imap(os._exit, [1])
        assert (index, result) == (0, None) and error.startswith("BrokenProcessPool")
        after = {pid for _, pid, _ in backend.imap(_pid, range(2))}
        assert after and not after & first  # a new pool, and it works
    outside = Backend("processes", jobs=1)  # outside `with`: a pool per call
    assert {p for _, p, _ in outside.imap(_pid, [0])}.isdisjoint({p for _, p, _ in outside.imap(_pid, [0])})


_TASKS = '''
import os
import time
from pathlib import Path


def record_and_sleep(folder, item):
    """A long task that first writes its worker's pid to ``folder``."""
    (Path(folder) / f"{os.getpid()}.pid").write_text(str(item))
    time.sleep(300)
'''

_DRIVER = """
import functools
import sys

from nsmooth.agents.common.backends import Backend
from wtb_tasks import record_and_sleep

with Backend(sys.argv[1], jobs=2) as backend:
    for outcome in backend.imap(functools.partial(record_and_sleep, sys.argv[2]), [0, 1]):
        print(outcome, flush=True)
"""


def _descendants(pid: int) -> set[int]:
    """Every live process under ``pid`` (workers, resource trackers), from ``/proc``."""
    parents: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def _command(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    """Running (a zombie no one reaped has exited)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads /proc")
@pytest.mark.parametrize("backend", ["processes", "joblib", pytest.param("ray", marks=pytest.mark.ray)])
def test_the_workers_of_a_driver_killed_with_sigkill_exit_within_10_s(tmp_path, backend, request):
    """Every process below the driver, its workers and what else it started (a resource tracker;
    with ``ray``, the local instance's gcs_server, raylet, agents and the reaper), is gone within
    :data:`WORKER_EXIT_SECONDS` of the driver's SIGKILL."""
    if backend in ("joblib", "ray"):
        pytest.importorskip(backend)
    if backend == "ray":
        request.getfixturevalue("ray_local")  # its own short RAY_TMPDIR, no RAY_ADDRESS: a local one
    (tmp_path / "wtb_tasks.py").write_text(textwrap.dedent(_TASKS))
    pids = tmp_path / "pids"
    pids.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    driver = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(_DRIVER), backend, str(pids)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + (120.0 if backend == "ray" else 30.0)
        while len(list(pids.glob("*.pid"))) < 2:  # both workers run their task
            assert driver.poll() is None and time.monotonic() < deadline, "the workers did not start"
            time.sleep(0.1)
        workers = {int(p.stem) for p in pids.glob("*.pid")}
        under = _descendants(driver.pid)
        assert workers <= under  # the workers are the driver's (also a resource tracker, ...)
        if backend == "ray":  # the local instance's own processes are the driver's too
            commands = " ".join(_command(pid) for pid in under)
            assert all(name in commands for name in ("gcs_server", "raylet", "DashboardAgent")), commands
    finally:
        os.kill(driver.pid, signal.SIGKILL)
        driver.wait()
    killed = time.monotonic()
    while any(_alive(pid) for pid in under) and time.monotonic() - killed < WORKER_EXIT_SECONDS + 5:
        time.sleep(0.1)
    left = sorted(pid for pid in under if _alive(pid))
    elapsed = time.monotonic() - killed
    if not left:
        print(f"{backend}: every process of the killed driver gone {elapsed:.1f} s after SIGKILL")
    for pid in left:  # leave nothing behind, whatever the outcome
        os.kill(pid, signal.SIGKILL)
    assert not left, f"still running {elapsed:.0f} s after the driver's SIGKILL: {left}"
    assert elapsed < WORKER_EXIT_SECONDS


_TIMINGS = {"wall_s", "scenario_seconds", "median_solve_ms", "median_solve_cpu_ms", "command", "commands"}
"""What a leaderboard.json holds that differs between two runs of the same work: the times, and
the command line (its ``--out``)."""


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in _TIMINGS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def test_benchmark_on_the_processes_backend_writes_the_serial_leaderboards(tmp_path, capsys):
    argv = ["benchmark", "--suite", "quick", "--plant", "all", "--contenders", "zero", "--scenarios", "paper"]
    for backend in ("processes", "serial"):
        assert main([*argv, "--backend", backend, "--out", str(tmp_path / backend)]) == 0
    for plant in ("pendulum", "scorbot"):
        serial, processes = (tmp_path / run / plant for run in ("serial", "processes"))
        csv = (serial / "leaderboard.csv").read_bytes()
        assert (processes / "leaderboard.csv").read_bytes() == csv and b"zero" in csv, plant
        tables = [json.loads((d / "leaderboard.json").read_text()) for d in (serial, processes)]
        assert tables[0]["cells"].keys() == {"zero"}
        assert _without_timings(tables[1]) == _without_timings(tables[0]), plant
        assert tables[1]["command"] == tables[0]["command"].replace("serial", "processes")  # no --backend
    capsys.readouterr()
    bad = ["--backend", "serial", "--address", "127.0.0.1:1", "--out", str(tmp_path / "bad")]
    assert main([*argv, *bad]) == 2
    assert "--address is for --backend ray only" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()  # refused before any work
    if importlib.util.find_spec("ray") is not None:  # nothing answers there: refused in no time
        bad = ["--backend", "ray", "--address", "127.0.0.1:9", "--out", str(tmp_path / "bad")]
        assert main([*argv, *bad]) == 2
        assert "cannot reach the Ray cluster at '127.0.0.1:9'" in capsys.readouterr().err
        assert not (tmp_path / "bad").exists()


def test_sweep_and_train_take_the_processes_backend():
    from nsmooth.agents.cli import build_parser

    parser = build_parser()
    train = ["train", "sac", "--env", "BLFPendulum-v0", "--seeds", "0-1"]
    for argv in (["sweep"], train, ["benchmark"]):
        assert parser.parse_args([*argv, "--backend", "processes"]).backend == "processes", argv[0]
