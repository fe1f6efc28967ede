"""Where ``nsmooth benchmark`` writes (docs/benchmark/index.md#regenerating-the-shipped-leaderboards):
a new numbered run folder under ``runs/benchmark/`` by default, which leaves a checkout's tracked
files (the shipped leaderboards) as they are; ``--resume`` resumes the newest run folder; the
shipped leaderboards change only with ``--out results/benchmark``."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from nsmooth.agents.benchmark import command as benchmark_command
from nsmooth.agents.cli import main
from nsmooth.agents.common.output import newest_run_dir

ROOT = Path(__file__).parents[1]
QUICK = ["benchmark", "--suite", "quick", "--plant", "pendulum", "--scenarios", "paper"]


def _git(cwd: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
        cwd=cwd,
        check=True,
        capture_output=True,
        text=True,
        timeout=60,
    ).stdout


@pytest.fixture
def checkout(tmp_path, monkeypatch) -> Path:
    """A git checkout holding the repository's ``.gitignore`` and shipped leaderboards
    (``results/benchmark/``), committed; the current folder."""
    if shutil.which("git") is None:
        pytest.skip("no git")
    repo = tmp_path / "repo"
    shutil.copytree(ROOT / "results" / "benchmark", repo / "results" / "benchmark")
    shutil.copy(ROOT / ".gitignore", repo / ".gitignore")
    _git(repo, "init", "-q")
    _git(repo, "add", "-A")
    _git(repo, "commit", "-q", "-m", "shipped")
    monkeypatch.chdir(repo)
    return repo


def _shipped(repo: Path) -> dict[str, bytes]:
    return {str(p.relative_to(repo)): p.read_bytes() for p in (repo / "results").rglob("*") if p.is_file()}


def _rows(folder: Path) -> list[str]:
    return json.loads((folder / "pendulum" / "leaderboard.json").read_text())["contenders"]


def test_a_default_run_leaves_the_checkout_as_it_was_and_resume_takes_its_folder(checkout, capsys):
    shipped = _shipped(checkout)
    assert main([*QUICK, "--contenders", "PD"]) == 0
    assert _git(checkout, "status", "--porcelain") == ""
    assert _shipped(checkout) == shipped
    runs = checkout / "runs" / "benchmark"
    assert (runs / "latest").resolve() == (runs / "run-0001").resolve() and _rows(runs / "run-0001") == ["PD"]
    assert "runs/benchmark/latest points at it" in capsys.readouterr().out
    assert main([*QUICK, "--contenders", "PD,zero", "--resume"]) == 0  # the newest run folder, added to
    assert _rows(runs / "run-0001") == ["PD", "zero"] and not (runs / "run-0002").exists()
    assert main([*QUICK, "--contenders", "zero"]) == 0  # a new run: a folder of its own
    assert (
        _rows(runs / "run-0002") == ["zero"] and (runs / "latest").resolve() == (runs / "run-0002").resolve()
    )
    assert _git(checkout, "status", "--porcelain") == "" and _shipped(checkout) == shipped
    assert main([*QUICK, "--contenders", "zero", "--out", "results/benchmark"]) == 0  # on request only
    changed = _git(checkout, "status", "--porcelain")
    assert " M results/benchmark/pendulum/leaderboard.json" in changed and "scorbot" not in changed


def test_resume_without_a_run_folder_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main([*QUICK, "--contenders", "PD", "--resume"]) == 2
    assert "--resume: no run under runs/benchmark to resume" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_a_run_refused_after_its_folder_was_made_removes_it(tmp_path, monkeypatch, capsys):
    def refuse(self):
        raise ConnectionError("the cluster says no")

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(benchmark_command.Backend, "__enter__", refuse)
    assert main([*QUICK, "--contenders", "PD"]) == 2
    assert "the cluster says no" in capsys.readouterr().err
    assert list((tmp_path / "runs" / "benchmark").iterdir()) == []


def test_the_newest_run_folder_is_the_highest_numbered(tmp_path):
    assert newest_run_dir(tmp_path / "none") is None
    for name in ("run-0001", "run-0003", "run-x"):
        (tmp_path / name).mkdir()
    (tmp_path / "run-0009").write_text("a file, not a run")
    assert newest_run_dir(tmp_path) == tmp_path / "run-0003"
