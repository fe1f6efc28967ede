"""The quickstart notebook runs from top to bottom, shows its figure and writes nothing."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
NOTEBOOK = ROOT / "examples" / "quickstart.ipynb"


def _repo_status() -> str | None:
    """``git status`` of the checkout (untracked files included), or None outside a git checkout."""
    try:
        return subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=all"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
            timeout=60,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None


def test_quickstart_notebook_runs_and_writes_nothing(tmp_path, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    import nbformat

    temp = tmp_path.parent / f"{tmp_path.name}-tmp"  # the kernel's temporary folder, watched
    temp.mkdir()
    monkeypatch.setenv("TMPDIR", str(temp))
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    before = _repo_status()
    start = time.perf_counter()
    # per-cell timeout for a cold numba cache (the kernels compile once per machine); warm, the
    # whole notebook takes about 20 s on two shared cores
    nbclient.NotebookClient(
        notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    seconds = time.perf_counter() - start
    outputs = [out for cell in notebook.cells if cell.cell_type == "code" for out in cell.outputs]
    assert not [out for out in outputs if out.output_type == "error"]
    assert any("image/png" in out.get("data", {}) for out in outputs), "the funnel figure is missing"
    text = "".join(out.get("text", "") for out in outputs if out.output_type == "stream")
    assert "BLF-CESN-WO  steps outside the funnel:     0 of 10000" in text
    assert "PPO after 2048 steps" in text
    assert list(tmp_path.iterdir()) == []  # its working directory: nothing written
    assert [p.name for p in temp.iterdir() if p.name.startswith("SB3-")] == []  # nor SB3's logger folder
    assert _repo_status() == before
    print(f"notebook: {seconds:.1f} s")
