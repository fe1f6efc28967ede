"""A user's controller on the benchmark (docs/your-controller.md): ``--contenders module:factory``
and ``sb3:PATH`` refused before any work when they do not resolve, built where the plant runs
(also in a worker process), their failures failed cells; the Python API; and the page's example
module run as a row. The user's modules are written to the test's folder (outside the package);
the suite is one scenario of one 1-second episode."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

import nsmooth_envs.scenarios as scenarios_module
from nsmooth.agents.benchmark import benchmark
from nsmooth.agents.cli import main
from nsmooth.agents.common.contenders import parse_contenders
from nsmooth_envs.scenarios import SUITES, Scenario

ROOT = Path(__file__).parents[1]
PAGE = ROOT / "docs" / "your-controller.md"
TINY = Scenario(
    "paper1s",
    "the paper's scenario for 1 s",
    1,
    seed_base=50_000,
    env_kwargs={"episode_seconds": 1.0},
    transient=0.5,
)
RUN = ["benchmark", "--suite", "tiny", "--plant", "pendulum"]

USER_MODULE = """
import numpy as np
from nsmooth_envs import obs_index


class MyPD:
    def __init__(self, env):
        self.cols = [obs_index(env, f) for f in ("e_0", "e_1", "e_dot_0", "e_dot_1")]

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        o = np.atleast_2d(obs)[:, self.cols]
        return -400.0 * o[:, :2] - 40.0 * o[:, 2:], state


def make(env):
    return MyPD(env)


def named(env):
    return MyPD(env)


named.NAME = "my PD (test)"


def broken(env):
    raise RuntimeError("cannot build")


class Raises(MyPD):
    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        raise ArithmeticError("predict blew up")


def raising(env):
    return Raises(env)


NOT_CALLABLE = 3


def clash(env):
    return MyPD(env)


clash.NAME = "PD"
"""


@pytest.fixture
def user_dir(tmp_path, monkeypatch):
    """``tmp_path`` as the current folder, holding ``usermod.py`` and ``badmod.py`` (which raises
    when imported), with the tiny suite registered; ``sys.path`` and ``sys.modules`` restored."""
    (tmp_path / "usermod.py").write_text(USER_MODULE)
    (tmp_path / "badmod.py").write_text("raise RuntimeError('at import')\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.setattr(scenarios_module, "SUITES", {**SUITES, "tiny": (TINY,)})
    yield tmp_path
    for name in ("usermod", "badmod", "my_controller"):
        sys.modules.pop(name, None)


def _board(out: Path) -> dict:
    return json.loads((out / "pendulum" / "leaderboard.json").read_text())


def test_labels_are_the_factory_name_else_the_spec(user_dir):
    chosen = parse_contenders(["PD", "usermod:make", "usermod:named"])
    assert [c.label for c in chosen] == ["PD", "usermod:make", "my PD (test)"]
    assert [c.spec for c in chosen] == ["PD", "usermod:make", "usermod:named"]
    assert [c.builtin for c in chosen] == [True, False, False]


@pytest.mark.parametrize(
    "spec, message",
    [
        ("nomod_xyz:make", "contender 'nomod_xyz:make': cannot import nomod_xyz (ModuleNotFoundError"),
        ("badmod:make", "contender 'badmod:make': cannot import badmod (RuntimeError: at import)"),
        ("usermod:nothere", "contender 'usermod:nothere': module usermod has no attribute nothere"),
        ("usermod:NOT_CALLABLE", "NOT_CALLABLE is a int, not a callable factory(env)"),
        ("usermod:clash", "NAME of usermod:clash 'PD' is the name of the package's controller"),
        ("usermod:make,usermod:make", "distinct labels"),
        ("usermod", "unknown contender 'usermod': not a controller name, MODULE:FACTORY or sb3:PATH"),
        ("usermod:a-b", "contender 'usermod:a-b': not a controller name, MODULE:FACTORY"),
        ("sb3:missing.zip", "contender 'sb3:missing.zip': no model file missing.zip"),
    ],
)
def test_a_spec_that_does_not_resolve_is_refused_before_any_work(user_dir, capsys, spec, message):
    assert main([*RUN, "--contenders", f"PD,{spec}"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err  # one line
    assert not (user_dir / "runs").exists()


def test_user_rows_run_beside_the_controllers_and_fail_as_cells(user_dir):
    specs = "PD,usermod:named,usermod:broken,usermod:raising"
    assert main([*RUN, "--contenders", specs, "--out", "out"]) == 0
    board = _board(user_dir / "out")
    assert board["contenders"] == ["PD", "my PD (test)", "usermod:broken", "usermod:raising"]
    cells = {row: board["cells"][row]["paper1s"] for row in board["contenders"]}
    assert cells["my PD (test)"]["failed"] == 0 and cells["my PD (test)"]["error"] == ""
    assert cells["my PD (test)"]["max_xi"] == pytest.approx(cells["PD"]["max_xi"])  # the same law as PD
    assert (
        cells["usermod:broken"]["failed"] == 1
        and "RuntimeError: cannot build" in cells["usermod:broken"]["error"]
    )
    assert cells["usermod:raising"]["failed"] == 1 and "predict blew up" in cells["usermod:raising"]["error"]
    md = (user_dir / "out" / "pendulum" / "leaderboard.md").read_text()
    assert "| my PD (test) |" in md and "| usermod:broken |" in md
    assert "--contenders PD,usermod:named" in board["command"]


def test_a_worker_process_builds_the_user_row_from_its_spec(user_dir):
    specs = "usermod:named,usermod:broken"
    for backend in ("processes", "serial"):
        assert main([*RUN, "--contenders", specs, "--backend", backend, "--out", backend]) == 0
    csv = [(user_dir / b / "pendulum" / "leaderboard.csv").read_bytes() for b in ("processes", "serial")]
    assert csv[0] == csv[1] and b"my PD (test)" in csv[0]
    assert _board(user_dir / "processes")["cells"]["usermod:broken"]["paper1s"]["failed"] == 1


def _pd(env):
    from nsmooth.controllers import make

    return make("PD", env)


def test_the_python_api_scores_a_factory_and_writes_only_when_asked(user_dir):
    def make_policy(env):
        return _pd(env)

    result = benchmark(make_policy, plant="pendulum", suite=[TINY], baselines=["zero"])
    label = f"{__name__}:make_policy"
    assert result.contenders == [label, "zero"] and set(result.cells[label]) == {"paper1s"}
    assert result.cells[label]["paper1s"]["failed"] == 0 and result.cells["zero"]["paper1s"]["failed"] == 1
    assert sorted(p.name for p in user_dir.iterdir()) == ["badmod.py", "usermod.py"]  # nothing written
    boom = benchmark(lambda env: 1 / 0, plant="BLFPendulum-v0", suite="tiny", name="boom", out="board")
    assert "ZeroDivisionError" in boom.cells["boom"]["paper1s"]["error"]
    assert _board(user_dir / "board")["contenders"] == ["boom"]
    assert benchmark("usermod:named", suite="tiny").contenders == ["my PD (test)"]


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda: benchmark(42), TypeError, "policy_factory must be a factory(env)"),
        (lambda: benchmark(_pd, plant="moon"), ValueError, "unknown plant 'moon'"),
        (lambda: benchmark(_pd, name="a|b"), ValueError, "holds a '|'"),
        (lambda: benchmark(_pd, name="zero"), ValueError, "is the name of the package's controller"),
        (lambda: benchmark("PD", baselines=["PD"]), ValueError, "distinct labels"),
        (lambda: benchmark(_pd, scenarios=["nope"]), ValueError, "unknown scenario(s) nope"),
    ],
)
def test_the_python_api_refuses_bad_input_and_writes_nothing(user_dir, call, error, message):
    with pytest.raises(error, match=re.escape(message)):
        call()
    assert not (user_dir / "runs").exists()


def _page_example() -> str:
    blocks = re.findall(r'^```python title="my_controller.py"\n(.*?)^```', PAGE.read_text(), re.M | re.S)
    assert len(blocks) == 1
    return blocks[0]


def test_the_pages_example_module_is_a_row_of_the_benchmark(user_dir, capsys):
    code = _page_example()
    assert len(code.splitlines()) <= 20
    (user_dir / "my_controller.py").write_text(code)
    page = PAGE.read_text()
    assert "--contenders my_controller:GravityPD" in page and "`PD+gravity (mine)`" in page
    assert main([*RUN, "--contenders", "my_controller:GravityPD"]) == 0  # the default run folder
    board = json.loads((user_dir / "runs/benchmark/latest/pendulum/leaderboard.json").read_text())
    assert board["contenders"] == ["PD+gravity (mine)"]
    cell = board["cells"]["PD+gravity (mine)"]["paper1s"]
    assert cell["status"] == "run" and cell["failed"] == 0 and cell["error"] == "" and cell["rms_ss"] < 0.1
    capsys.readouterr()
    assert main([*RUN, "--contenders", "my_controler:GravityPD"]) == 2  # the page's misspelt name
    shown = re.search(r"^```text\n(.*?)\n```", page, re.M | re.S).group(1)
    assert capsys.readouterr().err.strip() == shown


def _sb3_zip(folder: Path, algo: str) -> Path:
    import gymnasium as gym
    import stable_baselines3 as sb3

    env = gym.make("BLFPendulum-v0")
    small = {"policy_kwargs": {"net_arch": [8]}, "device": "cpu", "seed": 0}
    extra = {"n_steps": 64, "batch_size": 64} if algo == "PPO" else {"buffer_size": 100}
    model = getattr(sb3, algo)("MlpPolicy", env, **small, **extra)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{algo.lower()}.zip"
    model.save(path)
    return path


def test_a_stable_baselines3_model_is_a_row(user_dir, capsys):
    pytest.importorskip("stable_baselines3")
    from nsmooth.agents.common.contenders import sb3_algorithm

    ppo, sac = _sb3_zip(user_dir / "ppo", "PPO"), _sb3_zip(user_dir / "sac", "SAC")
    assert sb3_algorithm(ppo).__name__ == "PPO" and sb3_algorithm(sac).__name__ == "SAC"
    specs = f"sb3:{ppo},sb3:sac"  # a zip, and a folder holding one
    assert main([*RUN, "--contenders", specs, "--out", "out"]) == 0
    board = _board(user_dir / "out")
    assert board["contenders"] == [f"sb3:{ppo}", "sb3:sac"]
    for row in board["contenders"]:  # loaded and predicted: no error (an untrained policy may fall)
        cell = board["cells"][row]["paper1s"]
        assert cell["status"] == "run" and cell["episodes"] == 1 and cell["error"] == "", row
    (user_dir / "two").mkdir()
    for name in ("a.zip", "b.zip"):
        (user_dir / "two" / name).write_bytes(ppo.read_bytes())
    (user_dir / "notes.zip").write_text("not a zip")
    for spec, message in [
        ("sb3:two", "two must hold one model .zip to load (found: a.zip, b.zip)"),
        ("sb3:notes.zip", "notes.zip: not a stable-baselines3 model zip"),
        ("sb3:gone.zip", "no model file gone.zip"),
    ]:
        assert main([*RUN, "--contenders", spec, "--out", "refused"]) == 2
        assert message in capsys.readouterr().err
    assert not (user_dir / "refused").exists()
