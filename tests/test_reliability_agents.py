"""Options of the command line refused before anything is written (issue: an input error names the
input and changes nothing); a training run killed before its first checkpoint."""

import json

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
        (folder / "actor.npz").write_bytes(b"not the weights")  # the shipped agents are actors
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


# --- train: a run killed before its first checkpoint ----------------------------------------------

KILLED = [
    "train",
    "PPO",
    "--env",
    "BLFPendulum-v0",
    "--timesteps",
    "16384",  # two PPO rollouts (8 envs x 1024 steps) and updates: the kill comes seconds early
    "--eval-every",
    "16384",  # evaluations at the first step and at the end
    "--checkpoint-every",
    "1000000",  # none but the last
]


def _learned(folder):
    """What a run learned and recorded: its policy's tensors and its curve without the wall times."""
    import torch

    policy = torch.load(folder / "policy.pth", weights_only=True)
    rows = [r.split(",") for r in (folder / "curve.csv").read_text().splitlines()[1:]]
    return {k: v.numpy().tobytes() for k, v in policy.items()}, [r[:1] + r[2:] for r in rows]


def _kill_before_the_first_checkpoint(out):
    """``nsmooth train`` in a subprocess, SIGKILLed once it is training (the first evaluation's
    row is in curve.csv), long before its only checkpoint at the end."""
    import subprocess
    import sys
    import time

    from nsmooth.agents.rl.checkpoints import latest_checkpoint

    child = subprocess.Popen(
        [sys.executable, "-m", "nsmooth.agents", *KILLED, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    curve, deadline = out / "curve.csv", time.monotonic() + 300
    try:
        while not (curve.exists() and len(curve.read_text().splitlines()) > 1):
            assert child.poll() is None and time.monotonic() < deadline, "the run ended or never started"
            time.sleep(0.02)
    finally:
        child.kill()
        child.wait()
    assert latest_checkpoint(out) is None and (out / "config.json").is_file()


def test_a_run_killed_before_its_first_checkpoint_resumes_from_step_0_as_the_uninterrupted_run(
    tmp_path, capsys
):
    """It said "train without --resume", which then refused the folder ("holds a run"): only
    --overwrite worked. Now --resume (or a plain rerun) of this same run starts it again, saying
    so; another run's settings are still refused, naming what differs."""
    from nsmooth.agents.rl.checkpoints import check_out, unstarted_run
    from nsmooth.agents.rl.config import TrainConfig

    killed = tmp_path / "killed"
    _kill_before_the_first_checkpoint(killed)
    config = TrainConfig.from_dict(json.loads((killed / "config.json").read_text()))
    assert unstarted_run(config) and check_out(config) is None  # a plain rerun is accepted too
    other = [*KILLED, "--seed", "1", "--out", str(killed)]
    assert main(other) == 2 and "holds a run" in capsys.readouterr().err
    assert main([*other, "--resume"]) == 2 and "differing: seed" in capsys.readouterr().err
    (killed / "agent.json").write_text("{}")  # a finished run's file, and no checkpoint: a run
    with pytest.raises(FileExistsError, match="holds a run"):
        check_out(config)
    (killed / "agent.json").unlink()

    assert main([*KILLED, "--out", str(killed), "--resume"]) == 0
    assert "starts again from step 0" in capsys.readouterr().err
    assert main([*KILLED, "--out", str(tmp_path / "whole")]) == 0
    assert _learned(killed) == _learned(tmp_path / "whole")


# --- every JSON file the command line writes is strict JSON ----------------------------------------


def _refuse_constant(name):
    raise ValueError(f"{name} is not strict JSON")


def test_every_json_file_compare_sweep_and_train_write_is_strict_json(tmp_path):
    """No ``NaN`` / ``Infinity`` literal (what a strict parser refuses) in any ``*.json`` of tiny
    runs whose metrics are not all finite: episodes too short for a steady state, a plant that
    falls (``zero``), an untrained agent."""
    short = ["--episode-seconds", "0.5"]
    compare = ["compare", "--plant", "pendulum", "--variants", "zero,PID", "--agents", "none", *short]
    assert main([*compare, "--no-figures", "--out", str(tmp_path / "compare")]) == 0
    sweep = ["sweep", "--variants", "zero", "--episodes", "2", *short]
    assert main([*sweep, "--out", str(tmp_path / "sweep")]) == 0
    assert main([*KILLED[:5], "1", "--eval-every", "0", "--out", str(tmp_path / "train")]) == 0
    files = sorted(tmp_path.rglob("*.json"))  # metrics, spec, config, agent, run, resume_state
    assert {p.relative_to(tmp_path).parts[0] for p in files} == {"compare", "sweep", "train"}
    assert len(files) >= 6
    for path in files:
        json.loads(path.read_text(), parse_constant=_refuse_constant)


def test_train_table_says_an_agent_fell_and_when_not_nan():
    """``nsmooth train``'s table: a seed that fell reads ``fell at 1.36 s`` and ``–`` for the numbers
    it has none of (it printed ``nan`` with no fell column); a seed that did not reads ``no``."""
    from nsmooth.agents.rl.command import _summary_lines

    fell = {"failed": True, "fell_at_s": 1.357, "violation_fraction": 0.2, "violation_fraction_ss": None}
    fell.update(rms_e_ss_1=None, rms_e_ss_2=None)
    held = {"failed": False, "fell_at_s": None, "violation_fraction": 0.0, "violation_fraction_ss": 0.0}
    held.update(rms_e_ss_1=1e-3, rms_e_ss_2=float("nan"))
    summaries = [
        {"config": {"seed": 1, "out": "b"}, "final": fell, "train_seconds": 5.0},
        {"config": {"seed": 0, "out": "a"}, "final": held, "train_seconds": 4.0},
    ]
    head, rule, first, second = _summary_lines(summaries)
    assert "| fell |" in head and rule.count("|") == head.count("|")
    assert first.split(" | ")[:3] == ["| 0", "a", "no"] and "nan" not in first and "0.001 –" in first
    assert second.split(" | ")[:3] == ["| 1", "b", "fell at 1.36 s"] and "nan" not in second.lower()


def test_every_option_of_every_command_has_a_plain_help_text():
    """The CLI's help is read on a terminal: every option says what it does, in plain text (no
    reStructuredText roles or double backticks, which ``nsmooth --help`` printed raw)."""
    import argparse
    import re

    from nsmooth.agents.cli import build_parser

    parser = build_parser()
    markup = re.compile(r"``|:(func|class|mod|data|meth|attr):`")
    assert not markup.search(parser.description or "")
    missing, marked = [], []
    for name, command in parser.subcommands.items():
        for action in command._actions:
            if isinstance(action, argparse._HelpAction) or not action.option_strings:
                continue
            if not action.help or action.help == argparse.SUPPRESS:
                missing.append(f"{name} {action.option_strings[0]}")
            elif markup.search(action.help):
                marked.append(f"{name} {action.option_strings[0]}")
        assert not markup.search(command.description or ""), name
    assert not missing, missing
    assert not marked, marked
