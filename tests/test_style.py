"""One linter and one formatter, the same for everyone: ``ruff check`` finds nothing and
``ruff format`` changes nothing (pyproject.toml's ``[tool.ruff]``), in CI as on a developer's
machine."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ruff(*args: str) -> subprocess.CompletedProcess:
    beside = Path(sys.executable).with_name("ruff")  # this environment's ruff (the dev extra's) first
    ruff = str(beside) if beside.exists() else shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff is not installed (the dev extra has it)")
    return subprocess.run([ruff, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_the_linter_finds_nothing():
    done = _ruff("check", ".", "--output-format", "concise")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-1000:]


def test_the_formatter_changes_nothing():
    """``ruff format`` (pyproject.toml's ``[tool.ruff.format]``) leaves every file as committed."""
    done = _ruff("format", "--check", ".")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-1000:]
