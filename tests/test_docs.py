"""The documentation site builds in strict mode, and what strict mode is meant to catch it does
catch: a broken link, a missing docstring (mkdocs.yml, docs/hooks.py)."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def _hooks():
    """``docs/hooks.py`` as a module (it is not part of a package)."""
    spec = importlib.util.spec_from_file_location("nsmooth_docs_hooks", ROOT / "docs" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _build(root: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=600,
    )


def _copy_of_the_repo(dest: Path) -> Path:
    """What the site is built from (pages, packages, results, the notebook), without caches."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in (
        "docs",
        "nsmooth_envs",
        "controllers",
        "agents",
        "examples",
        "results/benchmark",
        "results/compare",
    ):
        shutil.copytree(ROOT / name, dest / name, ignore=ignore)
    shutil.copytree(
        ROOT / "results" / "tuning",
        dest / "results" / "tuning",
        ignore=shutil.ignore_patterns("trials", "*.lock"),
    )
    report = dest / "results" / "rl"
    report.mkdir(parents=True)
    for path in (ROOT / "results" / "rl").glob("*.*"):  # the RL report, not the runs and checkpoints
        shutil.copy(path, report / path.name)
    shutil.copy(ROOT / "mkdocs.yml", dest / "mkdocs.yml")
    return dest


def test_every_public_function_class_and_method_has_a_docstring():
    # the same check the strict build runs (docs/hooks.py), here also where mkdocs is absent
    assert _hooks().undocumented() == []


def test_the_docstring_check_names_a_method_without_one(tmp_path):
    root = _copy_of_the_repo(tmp_path)
    path = root / "nsmooth_envs" / "funnel.py"
    docstring = '        """``(2, 4)`` rows ``[psi0, psi_ss, M, a]`` per output, as the kernels take it."""\n'
    assert docstring in path.read_text()
    path.write_text(path.read_text().replace(docstring, "", 1))
    assert _hooks().undocumented(root) == ["nsmooth_envs.funnel.FunnelParams.as_array"]


def test_site_builds_strict_with_generated_pages(tmp_path):
    pytest.importorskip("mkdocs")
    result = _build(ROOT, tmp_path / "site")
    assert result.returncode == 0, result.stderr[-5000:]
    site = tmp_path / "site"
    cli = (site / "cli" / "index.html").read_text()
    for option in ("nsmooth compare", "nsmooth benchmark", "--episode-seconds", "--suite", "--resume"):
        assert option in cli
    card = (site / "envs" / "BLFScorbot-v0" / "index.html").read_text()
    for field in ("upper_dot_1", "termination_reason", "autoreset_mode", "Box(-40, 40, (2,), float64)"):
        assert field in card
    board = (site / "benchmark" / "pendulum" / "index.html").read_text()
    assert "BLF-CESN-WO" in board and "Wilson" in board  # the leaderboard's own text, included
    assert (site / "benchmark" / "pendulum-heatmap.png").stat().st_size > 0
    assert "nsmooth.controllers.variants.make" in (site / "api" / "controllers" / "index.html").read_text()


def test_strict_build_fails_on_a_broken_link_and_a_missing_docstring(tmp_path):
    pytest.importorskip("mkdocs")
    root = _copy_of_the_repo(tmp_path / "repo")
    page = root / "docs" / "controllers.md"
    page.write_text(page.read_text() + "\nSee [the missing page](no-such-page.md).\n")
    module = root / "controllers" / "variants.py"
    text = module.read_text()
    start = text.index('    """', text.index("def available("))  # its docstring, whatever it says
    end = text.index('"""', start + 7) + 4
    module.write_text(text[:start] + text[end:])
    result = _build(root, tmp_path / "site")
    assert result.returncode != 0
    assert "no-such-page.md" in result.stderr
    assert "no docstring: controllers.variants.available" in result.stderr
