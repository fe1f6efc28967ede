"""The built wheel carries the package data, and the installed package finds it outside the repo."""

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    # built from a copy of the tracked files: setuptools writes build/ and *.egg-info beside the sources
    src, out = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("wheel")
    tracked = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for name in filter(None, tracked.decode().split("\0")):
        if (ROOT / name).is_file() and not name.startswith(("results/", "tests/")):
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(out),
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if done.returncode != 0:
        pytest.fail(f"pip wheel failed:\n{done.stderr[-3000:]}")
    (path,) = out.glob("nsmooth_envs-*.whl")
    return path


def test_wheel_holds_the_hyperparameter_files_and_type_markers(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())

    def installed(p: Path) -> str:  # controllers/ and agents/ install as nsmooth/controllers, nsmooth/agents
        rel = p.relative_to(ROOT).as_posix()
        return rel if rel.startswith("nsmooth_envs/") else f"nsmooth/{rel}"

    rl = ROOT / "agents" / "rl"
    shipped = {installed(p) for p in (rl / "hyperparams").glob("*.yml")}
    assert len(shipped) >= 6 and shipped <= names
    agents = {installed(p) for p in (rl / "shipped").rglob("*") if p.is_file()}
    assert agents and agents <= names  # the recipe's shipped agents (benchmarks/train_baselines.py --ship)
    assert {"nsmooth_envs/py.typed", "nsmooth/controllers/py.typed", "nsmooth/agents/py.typed"} <= names
    sources = {
        installed(p)
        for top in ("nsmooth_envs", "controllers", "agents")
        for p in (ROOT / top).rglob("*.py")
        if "__pycache__" not in p.parts
    }
    assert sources <= names, sorted(sources - names)[:5]  # pyproject's package list misses no folder
    assert not [n for n in names if n.split("/")[0] in ("agents", "controllers")]  # no top-level collision
    assert not [n for n in names if n.startswith(("tests/", "results/", "benchmarks/"))]
    # the shipped agents are actors only (nsmooth-agent/2): no whole policy, critics and all
    assert not [n for n in names if n.endswith(".pth")]
    assert wheel.stat().st_size <= 10_000_000, f"{wheel.stat().st_size / 1e6:.2f} MB"
    metadata = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(metadata).decode()
    assert "License" in text and "Requires-Python: >=3.10" in text


def test_installed_wheel_finds_its_data_outside_the_repo(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
        timeout=600,
    )
    probe = (
        "import json, nsmooth.agents.cli as agents, nsmooth.agents.rl.config as c\n"
        "import nsmooth.agents.compare.agent_folders as k\n"
        "steps = c.TrainConfig('SAC', action_repeat=10).timesteps\n"
        "print(json.dumps({'file': agents.__file__, 'steps': steps,"
        " 'agents': [[str(f), label] for f, label in k.agent_folders(None)],"
        " 'files': sorted(p.name for p in c.HYPERPARAMS_DIR.glob('*.yml'))}))"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)},
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    found = json.loads(done.stdout.strip().splitlines()[-1])
    assert Path(found["file"]).is_relative_to(target)  # the installed copy, not the repo's
    assert found["steps"] == 300_000 and "ppo_repeat10.yml" in found["files"]
    # nsmooth compare's default agents: the installed copies, labelled as the recipe's groups
    in_repo = sorted((ROOT / "agents" / "rl" / "shipped").glob("*/*/s*/agent.json"))
    assert len(found["agents"]) == len(in_repo) > 0
    assert all(Path(folder).is_relative_to(target) for folder, _ in found["agents"])
    assert {label for _, label in found["agents"]} == {f"{m.parts[-3]} {m.parts[-2]}" for m in in_repo}
