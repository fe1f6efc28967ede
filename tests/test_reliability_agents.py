"""Options of the command line refused before anything is written (issue: an input error names the
input and changes nothing)."""

import pytest

pytest.importorskip("stable_baselines3")

from nsmooth.agents.cli import main  # noqa: E402


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--reference", "bogus"], "unknown reference 'bogus'"),
        (["--param-spread", "1.5"], "param_spread"),
        (["--shield", "0.9"], "give --residual too"),
        (["--residual", "LQR", "--shield", "1.5"], "shield_xi"),
    ],
)
def test_train_refuses_a_bad_option_before_writing_anything(tmp_path, capsys, extra, message):
    out = tmp_path / "run"
    code = main(["train", "PPO", "--env", "BLFPendulum-v0", "--timesteps", "64", "--out", str(out), *extra])
    assert code == 2 and message in capsys.readouterr().err
    assert not out.exists()  # no config.json, no checkpoints/: a corrected rerun is not refused


def test_sweep_refuses_a_value_listed_twice(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", "--variants", "PD,PD", "--episodes", "1", "--out", str(out)]) == 2
    assert "variant lists a value twice" in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (lambda data: data["contenders"].append("PD"), "the row of 'PD' lacks cells"),
        (lambda data: data["contenders"].append("zero"), "contenders must be distinct names"),
        (lambda data: data["cells"]["zero"]["paper"].update(rms_ss="big"), "rms_ss is not a number ('big')"),
    ],
)
def test_benchmark_resume_refuses_a_malformed_leaderboard_and_changes_nothing(
    tmp_path, capsys, corrupt, message
):
    import json

    run = [
        "benchmark",
        "--suite",
        "quick",
        "--plant",
        "pendulum",
        "--scenarios",
        "paper",
        "--out",
        str(tmp_path),
    ]
    assert main([*run, "--contenders", "zero"]) == 0
    path = tmp_path / "pendulum" / "leaderboard.json"
    data = json.loads(path.read_text())
    corrupt(data)
    path.write_text(json.dumps(data))
    before = {p.name: p.read_bytes() for p in path.parent.iterdir()}
    capsys.readouterr()
    assert main([*run, "--contenders", "PD", "--resume"]) == 2
    assert message in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in path.parent.iterdir()} == before


def _agent_copy(tmp_path, env_id=None, break_weights=False):
    import json
    import shutil
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "agents" / "rl" / "shipped" / "pendulum" / "PPO@1000Hz" / "s1"
    folder = tmp_path / "agent"
    shutil.copytree(src, folder)
    if env_id is not None:
        meta = json.loads((folder / "agent.json").read_text())
        meta["config"]["env_id"] = env_id
        (folder / "agent.json").write_text(json.dumps(meta))
    if break_weights:
        (folder / "policy.pth").write_bytes(b"not the weights")
    return folder


SHORT = ["--plant", "pendulum", "--episode-seconds", "0.1", "--no-figures"]


def test_compare_refuses_an_agent_of_an_env_it_does_not_register(tmp_path, capsys):
    agent = _agent_copy(tmp_path, env_id="Bogus-v0")
    out = tmp_path / "r"
    assert main(["compare", *SHORT, "--variants", "none", "--agents", str(agent), "--out", str(out)]) == 2
    assert "Bogus-v0" in capsys.readouterr().err and not out.exists()


def test_compare_fails_when_every_agent_row_failed(tmp_path, capsys):
    agent = _agent_copy(tmp_path, break_weights=True)
    out = tmp_path / "r"
    assert main(["compare", *SHORT, "--variants", "PID", "--agents", str(agent), "--out", str(out)]) == 1
    assert "every agent row failed" in capsys.readouterr().err
    assert (out / "pendulum" / "table.md").exists()  # the rows are written all the same
