"""``nsmooth sweep``: the same table on every backend, resume, retries, bad input."""

from __future__ import annotations

import shutil
import tempfile

import pytest

from agents import sweep as sweep_module
from agents.cli import main
from agents.sweep import SweepSpec, read_table, run_sweep

SMALL = SweepSpec(variants=("BLF-CESN-WO", "QLF-CESN-WO"), spreads=(0.0, 0.2), seeds=3,
                  episode_seconds=0.25, chunk_episodes=2)  # fmt: skip


@pytest.fixture
def ray_local(monkeypatch):
    """Ray with its own short temp dir (its socket paths must stay under 107 bytes)."""
    ray = pytest.importorskip("ray")
    tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    monkeypatch.setenv("RAY_TMPDIR", tmp)
    yield ray
    if ray.is_initialized():
        ray.shutdown()
    shutil.rmtree(tmp, ignore_errors=True)


def test_serial_joblib_and_ray_give_the_same_table(tmp_path, ray_local):
    pytest.importorskip("joblib")
    tables = {}
    for backend in ("serial", "joblib", "ray"):
        path = run_sweep(SMALL, tmp_path / backend, backend=backend, jobs=2)
        tables[backend] = read_table(path)
    assert len(tables["serial"]) == 2 * 2 * 3
    assert tables["serial"] == tables["joblib"] == tables["ray"]
    assert not ray_local.is_initialized()  # the local cluster was shut down
    rows = tables["serial"]
    assert {r["variant"] for r in rows} == {"BLF-CESN-WO", "QLF-CESN-WO"}
    assert sorted({int(r["seed"]) for r in rows}) == [0, 1, 2]
    # different seeds of a randomized plant are different episodes; spread 0 ones are equal
    rand = [r["rms_e_1"] for r in rows if r["spread"] == "0.2" and r["variant"] == "BLF-CESN-WO"]
    assert len(set(rand)) == 3


def test_resume_recomputes_nothing_already_written(tmp_path, monkeypatch):
    table = run_sweep(SMALL, tmp_path / "s")
    lines = table.read_text().splitlines()
    table.write_text("\n".join(lines[:-3]) + "\n")  # an interrupted sweep: the last chunks lost
    kept_chunks = {int(r["chunk"]) for r in read_table(table)}
    calls = []
    original = sweep_module.run_chunk
    def counted(spec, chunk):
        calls.append(chunk[0])
        return original(spec, chunk)

    monkeypatch.setattr(sweep_module, "run_chunk", counted)
    run_sweep(SMALL, tmp_path / "s", resume=True)
    assert calls and not set(calls) & kept_chunks
    assert len(read_table(table)) >= 12
    with pytest.raises(FileExistsError):
        run_sweep(SMALL, tmp_path / "s")


def test_a_failing_chunk_is_retried_once_then_recorded(tmp_path, monkeypatch):
    attempts = {}
    original = sweep_module.run_chunk

    def flaky(spec, chunk):
        attempts[chunk[0]] = attempts.get(chunk[0], 0) + 1
        if chunk[0] == 1 or (chunk[0] == 2 and attempts[2] == 1):
            raise RuntimeError(f"worker lost on chunk {chunk[0]}")
        return original(spec, chunk)

    monkeypatch.setattr(sweep_module, "run_chunk", flaky)
    rows = read_table(run_sweep(SMALL, tmp_path / "f"))
    assert attempts[1] == 2 and attempts[2] == 2
    failed = [r for r in rows if r["chunk"] == "1"]
    assert failed and all("worker lost on chunk 1" in r["error"] for r in failed)
    assert all(r["error"] == "" for r in rows if r["chunk"] == "2")  # the retry succeeded
    assert len(rows) == 12


@pytest.mark.parametrize("argv, message", [
    (["--variants", "BLF-MAGIC"], "unknown variant 'BLF-MAGIC'"),
    (["--references", "zigzag"], "unknown reference 'zigzag'"),
    (["--spreads", "1.5"], "bad spread value 1.5"),
])  # fmt: skip
def test_unknown_axis_values_stop_before_any_work(tmp_path, argv, message, capsys):
    assert main(["sweep", *argv, "--out", str(tmp_path / "x")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_unreachable_ray_cluster_is_a_clear_error(tmp_path):
    pytest.importorskip("ray")
    with pytest.raises(ConnectionError, match="127.0.0.1:9"):
        run_sweep(SMALL, tmp_path / "r", backend="ray", address="127.0.0.1:9")
