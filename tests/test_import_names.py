"""The import names (docs/design.md#import-names): the folders controllers/ and agents/ install as
nsmooth.controllers and nsmooth.agents, so another installed top-level ``agents`` (the OpenAI Agents
SDK's) or ``controllers`` is never hidden, not even from the repository's root folder."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str, cwd: Path, pythonpath: Path | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=120
    )


def test_another_installed_agents_package_is_the_one_imported_even_from_the_repository_root(tmp_path):
    """``agents/`` has no ``__init__.py``: a namespace portion, which any regular package named
    ``agents`` on the path takes precedence over (Python puts the current folder first)."""
    site = tmp_path / "site"
    (site / "agents").mkdir(parents=True)
    (site / "agents" / "__init__.py").write_text("WHO = 'another distribution'\n")
    code = (
        "import agents, nsmooth_envs\n"
        "from nsmooth import controllers\n"
        "from nsmooth.agents import cli\n"
        "print(agents.WHO, cli.main.__module__, controllers.__name__)"
    )
    for cwd in (ROOT, tmp_path):
        done = _run(code, cwd, site)
        assert done.returncode == 0, done.stderr[-2000:]
        assert done.stdout.split() == ["another", "distribution", "nsmooth.agents.cli", "nsmooth.controllers"]


def test_the_controllers_folder_refuses_its_folder_name():
    """From the repository's root ``import controllers`` would load the folder a second time under
    another name (and share numba's cache files with the installed name): refused, saying what to
    import instead."""
    done = _run("import controllers", ROOT)
    assert done.returncode != 0 and "from nsmooth import controllers" in done.stderr
