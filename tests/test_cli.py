"""``nsmooth compare`` / ``nsmooth evaluate``: outputs, bad input, determinism (short runs)."""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import UNUSABLE_OUTS, unusable_out

import nsmooth_envs
from nsmooth import controllers
from nsmooth.agents.cli import main
from nsmooth.agents.compare.run import compare_plant, format_table

ROOT = Path(__file__).parents[1]
NO_AGENTS = ["--agents", "none"]  # not the trained agents of results/rl (the default): these rows only
SHORT = [
    *NO_AGENTS,
    "--plant",
    "pendulum",
    "--variants",
    "BLF-CESN-WO,PID",
    "--dt",
    "0.002",
    "--episode-seconds",
    "1",
]
"""A short run: PID leaves the funnel at 0.83 s, BLF-CESN-WO never."""
FAST = [*SHORT, "--no-figures"]
PNG = b"\x89PNG\r\n\x1a\n"


def test_compare_writes_tables_metrics_and_legible_figures(tmp_path, capsys):
    argv = ["compare", *SHORT[:-1], "2.5", "--out", str(tmp_path / "r")]  # past t = 2 s: a steady state
    assert main(argv) == 0
    out = tmp_path / "r" / "pendulum"
    assert sorted(p.name for p in out.iterdir()) == [
        "headline.png",
        "metrics.json",
        "table.csv",
        "table.md",
        "torque.png",
        "tracking.png",
    ]
    for name in ("tracking.png", "torque.png", "headline.png"):
        assert (out / name).read_bytes()[:8] == PNG, name
    metrics = json.loads((out / "metrics.json").read_text())
    rows = {r["policy"]: r for r in metrics["rows"]}
    assert list(rows) == ["BLF-CESN-WO", "PID"]
    assert rows["BLF-CESN-WO"]["violation_steps"] == 0 and rows["PID"]["violation_steps"] > 0
    assert metrics["episodes"]["PID"]["steps"] == [1250] and metrics["episode_seconds"] == 2.5
    table = (out / "table.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in table] == ["policy", "BLF-CESN-WO", "PID"]
    captured = capsys.readouterr()
    printed = captured.out
    assert "BLF-CESN-WO" in printed and "violation_fraction" in printed
    # stderr is not a terminal here (a log, CI, nohup): a line per row as it ends, not silence
    lines = [line for line in captured.err.splitlines() if line.startswith("BLFPendulum-v0 ")]
    assert [line.split(":")[0] for line in lines] == ["BLFPendulum-v0 BLF-CESN-WO", "BLFPendulum-v0 PID"]
    assert all(line.endswith(" s") and ": 1250/1250 in " in line for line in lines), lines


def test_without_out_each_run_gets_a_numbered_folder_and_latest_points_at_the_last(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    assert main(["compare", *FAST]) == 0
    assert main(["compare", *FAST]) == 0
    root = tmp_path / "results" / "compare"
    assert sorted(p.name for p in root.iterdir()) == ["latest", "run-0001", "run-0002"]
    first, second = (root / run / "pendulum" / "table.csv" for run in ("run-0001", "run-0002"))
    assert first.read_text() == second.read_text()  # the same seed, the same table
    assert (root / "latest").is_symlink() and os.readlink(root / "latest") == "run-0002"
    note = "(results in results/compare/run-0002; results/compare/latest points at it)"
    assert note in capsys.readouterr().out


def test_latest_is_a_file_naming_the_run_where_symlinks_cannot_be_made(tmp_path, monkeypatch):
    from nsmooth.agents.common.output import new_run_dir, point_latest

    def no_symlinks(*args, **kwargs):
        raise OSError("symlinks not supported here")

    run = new_run_dir(tmp_path)
    monkeypatch.setattr(os, "symlink", no_symlinks)
    assert point_latest(tmp_path, run) == tmp_path / "LATEST"
    assert (tmp_path / "LATEST").read_text() == "run-0001\n"
    assert new_run_dir(tmp_path).name == "run-0002" and not (tmp_path / "latest").exists()


def test_out_is_written_exactly_and_an_earlier_run_there_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["compare", *FAST, "--out", str(out)]) == 0
    table = (out / "pendulum" / "table.csv").read_text()
    (out / "pendulum" / "table.csv").write_text("edited")
    assert main(["compare", *FAST, "--out", str(out)]) == 2
    assert f"--out {out} holds an earlier run ({out / 'pendulum'}): --overwrite" in capsys.readouterr().err
    assert (out / "pendulum" / "table.csv").read_text() == "edited"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]  # no r-2, nothing beside it
    assert main(["compare", *FAST, "--out", str(out), "--overwrite"]) == 0
    assert (out / "pendulum" / "table.csv").read_text() == table


def _planned_jobs(monkeypatch, argv):
    """The plant jobs ``nsmooth compare argv`` would run (nothing runs)."""
    import nsmooth.agents.compare.jobs

    planned = []
    jobs = nsmooth.agents.compare.jobs
    monkeypatch.setattr(jobs, "run_plants", lambda jobs, backend: planned.extend(jobs) or [])
    assert main(["compare", *argv]) == 0
    return planned


def test_compare_takes_every_available_controller_but_the_excluded_ones(tmp_path, monkeypatch):
    from nsmooth.agents.common.contenders import EXCLUDED

    names = [*controllers.VARIANTS, "PID", "NEW-BASELINE", "CT-PD", "NMPC", "PD", "zero"]
    monkeypatch.setattr(controllers, "available", lambda: names)
    jobs = _planned_jobs(monkeypatch, [*NO_AGENTS, "--out", str(tmp_path / "r")])
    assert [job.env_id for job in jobs] == list(nsmooth_envs.ENV_IDS)
    assert list(jobs[0].controllers) == [*controllers.VARIANTS, "PID", "NEW-BASELINE", "CT-PD"]
    assert set(EXCLUDED) == {"NMPC", "PD", "zero"}
    explicit = _planned_jobs(monkeypatch, [*NO_AGENTS, "--variants", "PD,NMPC", "--out", str(tmp_path / "s")])
    assert list(explicit[0].controllers) == ["PD", "NMPC"]  # --variants still takes them


def test_a_controller_whose_optional_dependency_is_missing_is_left_out_with_a_note(capsys):
    def needs_extra(env):
        raise ImportError("the LQR controller needs python-control: pip install -e '.[control]'")

    policies = {"LQR": needs_extra, "PID": lambda env: controllers.make("PID", env)}
    rows, results = compare_plant("BLFPendulum-v0", policies, dt=0.005, episode_seconds=0.1, progress=False)
    assert [r["policy"] for r in rows] == ["PID"] and list(results) == ["PID"]
    assert "(LQR not compared: the LQR controller needs python-control" in capsys.readouterr().err


def test_compare_says_once_that_agents_need_the_rl_extra_and_logs_each_plants_start(
    tmp_path, monkeypatch, capsys
):
    """Without the rl extra an actor-only agent (what is shipped) is compared, by its compiled
    actor; an agent that needs torch (a whole-policy folder) is left out with one note (each
    plant's run printed it, so a two-plant run said it twice); each plant's start is a line of its
    own before its rows."""
    import shutil

    import nsmooth.agents.compare.agent_folders as agent_folders

    monkeypatch.setattr(agent_folders, "rl_installed", lambda: False)
    shipped = ROOT / "agents" / "rl" / "shipped" / "pendulum" / "PPO@1000Hz" / "s1"
    agents = tmp_path / "agents"
    shutil.copytree(shipped, agents / "PPO@1000Hz" / "s1")
    whole = agents / "Whole@1000Hz" / "s0"
    shutil.copytree(shipped, whole)
    meta = json.loads((whole / "agent.json").read_text())
    (whole / "agent.json").write_text(json.dumps({**meta, "format": "nsmooth-agent/1"}))
    argv = ["compare", "--plant", "all", "--jobs", "1", "--variants", "PID", "--agents", str(agents)]
    argv += ["--dt", "0.005", "--episode-seconds", "0.1", "--no-figures", "--out", str(tmp_path / "r")]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert err.count("need the rl extra") == 1 and "Whole@1000Hz s0" in err, err
    rows = {"BLFPendulum-v0": 2, "BLFScorbot-v0": 1}  # PID and the actor-only agent; PID
    for env_id in nsmooth_envs.ENV_IDS:
        assert f"{env_id}: {rows[env_id]} rows\n" in err, err
        assert err.index(f"{env_id}: {rows[env_id]} rows") < err.index(f"{env_id} PID:"), err
    table = (tmp_path / "r" / "pendulum" / "metrics.json").read_text()
    assert "PPO@1000Hz s1" in table and "Whole" not in table


def test_variants_limit_only_the_controllers_rows_and_agents_only_the_agents_rows(tmp_path):
    import importlib.util

    if importlib.util.find_spec("stable_baselines3") is None:
        pytest.skip("trained agents are read only with the rl extra")
    agent = ROOT / "agents" / "rl" / "shipped" / "pendulum" / "PPO@1000Hz" / "s1"
    short = ["--plant", "pendulum", "--dt", "0.002", "--episode-seconds", "0.1", "--no-figures"]
    cases = {
        ("PID", str(agent)): ["PID", "PPO@1000Hz s1"],
        ("none", str(agent)): ["PPO@1000Hz s1"],
        ("PID", "none"): ["PID"],
    }
    for k, ((variants, agents), expected) in enumerate(cases.items()):
        out = tmp_path / f"r{k}"
        assert main(["compare", *short, "--variants", variants, "--agents", agents, "--out", str(out)]) == 0
        rows = json.loads((out / "pendulum" / "metrics.json").read_text())["rows"]
        assert [r["policy"] for r in rows] == expected, (variants, agents)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--agents", "/no/such/agents"], "--agents /no/such/agents: no such folder"),
        (["--variants", "none", "--agents", "none"], "nothing to compare"),
        (["--jobs", "0"], "--jobs must be >= 1, got 0"),
    ],
)
def test_compare_refuses_bad_row_selections_before_any_work(tmp_path, monkeypatch, capsys, argv, message):
    import nsmooth.agents.compare.jobs

    jobs = nsmooth.agents.compare.jobs
    monkeypatch.setattr(jobs, "run_plants", lambda *a, **k: pytest.fail("work started"))
    assert main(["compare", *argv, "--out", str(tmp_path / "r")]) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "r").exists()


def test_both_plants_in_parallel_processes_give_the_serial_tables(tmp_path):
    argv = [
        "compare",
        *NO_AGENTS,
        "--variants",
        "PID",
        "--dt",
        "0.005",
        "--episode-seconds",
        "0.5",
        "--no-figures",
    ]
    assert main([*argv, "--jobs", "1", "--out", str(tmp_path / "serial")]) == 0
    assert main([*argv, "--jobs", "2", "--out", str(tmp_path / "parallel")]) == 0  # processes: the default
    assert main([*argv, "--backend", "processes", "--jobs", "2", "--out", str(tmp_path / "named")]) == 0
    for plant in tuple(nsmooth_envs.ENV_IDS.values()):
        for name in ("table.csv", "table.md", "metrics.json"):
            serial = (tmp_path / "serial" / plant / name).read_bytes()
            for run in ("parallel", "named"):
                assert (tmp_path / run / plant / name).read_bytes() == serial, (run, plant, name)


@pytest.mark.parametrize("terminal", [True, False])
def test_compare_on_a_parallel_backend_compiles_the_env_and_the_controllers_in_two_tasks_first(
    tmp_path, monkeypatch, terminal
):
    """What :func:`run_plants` asks of a parallel backend: the env kernels and the controllers'
    laws compiled at once in a first round, their compiled loops in a second, then every plant,
    the first one's progress bar kept on a terminal (two bars would overwrite each other), every
    plant's lines kept in a log."""
    import sys

    from nsmooth.agents.common.backends import Backend
    from nsmooth.agents.common.warmup import warm_task
    from nsmooth.agents.compare.jobs import PlantJob, run_plant, run_plants

    rounds = []

    class Recording(Backend):
        def imap(self, fn, items, catch=True):
            rounds.append((fn, list(items)))
            return Backend("serial").imap(fn, items, catch)

    options = {"dt": 0.005, "episode_seconds": 0.1, "transient": 0.0}
    jobs = [
        PlantJob(env_id, ("PID",), "none", str(tmp_path / env_id), options, {"scenario": "s", "command": "c"})
        for env_id in nsmooth_envs.ENV_IDS
    ]
    monkeypatch.setattr(sys.stderr, "isatty", lambda: terminal)
    outcomes = run_plants(jobs, Recording("processes", jobs=2))
    assert [o.env_id for o in outcomes] == list(nsmooth_envs.ENV_IDS)
    (warm, tasks), (warm_2, loops), (run, plants) = rounds
    pendulum, scorbot = (job.env_id for job in jobs)
    assert warm is warm_2 is warm_task
    assert tasks == [("env", pendulum, ("PID",)), ("laws", scorbot, ("PID",))]
    assert loops == [("loops-0", pendulum, ("PID",)), ("loops-1", scorbot, ("PID",))]
    assert run is run_plant and [p.env_id for p in plants] == list(nsmooth_envs.ENV_IDS)
    assert plants[0].progress is None and plants[1].progress is (False if terminal else None)
    rounds.clear()
    assert len(run_plants(jobs, Recording("processes", jobs=1))) == 2 and rounds == []  # one job: here


def test_the_warm_up_compiles_each_kind_of_agent_loop_on_one_agent_of_it():
    """The agents' compiled loops (plain, over the LQR, over the DSC) are compiled once each in
    the warm-up, on one shipped agent of each kind and its own plant."""
    import json

    from nsmooth.agents.common.warmup import agent_kinds

    folders = sorted((ROOT / "agents" / "rl" / "shipped").glob("*/*/s*"))
    kinds = agent_kinds([*folders, ROOT / "no-such-agent"])
    residuals = {
        env_id: sorted(
            str(json.loads((Path(f) / "agent.json").read_text())["config"]["residual"]) for f in fs
        )
        for env_id, fs in kinds.items()
    }
    assert residuals == {"BLFPendulum-v0": ["BLF-CESN-WO", "LQR", "None"], "BLFScorbot-v0": ["None"]}


def test_compare_refuses_a_bad_backend_before_any_work(tmp_path, capsys):
    argv = ["compare", *FAST, "--out", str(tmp_path / "r")]
    assert main([*argv, "--backend", "serial", "--address", "127.0.0.1:1"]) == 2
    assert "--address is for --backend ray only" in capsys.readouterr().err
    if importlib.util.find_spec("ray") is not None:  # nothing answers there: refused in no time
        assert main([*argv, "--backend", "ray", "--address", "127.0.0.1:9"]) == 2
        assert "cannot reach the Ray cluster at '127.0.0.1:9'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_sweep_counts_episodes_with_episodes_and_seeds_is_a_deprecated_alias(tmp_path, monkeypatch, capsys):
    import nsmooth.agents.sweep.run

    seen = []

    def fake_run_sweep(spec, *args, **kwargs):
        seen.append(spec.seeds)
        raise ValueError("stop here")  # the sweep itself is tests/test_sweep.py's

    monkeypatch.setattr(nsmooth.agents.sweep.run, "run_sweep", fake_run_sweep)
    for argv in (["--episodes", "3"], ["--seeds", "3"], []):
        assert main(["sweep", *argv, "--out", str(tmp_path / "s")]) == 2
    assert seen == [3, 3, 10]
    err = capsys.readouterr().err
    assert err.count("--seeds N is deprecated (it counts episodes): use --episodes N") == 1
    assert main(["sweep", "--episodes", "3", "--seeds", "3", "--out", str(tmp_path / "s")]) == 2
    assert "give --episodes only" in capsys.readouterr().err and len(seen) == 3


@pytest.mark.parametrize("command", ["compare", "evaluate", "sweep", "benchmark"])
def test_every_option_says_what_it_is_and_its_default(command):
    from nsmooth.agents.cli import HelpFormatter, build_parser

    parser = build_parser().subcommands[command]
    assert parser.description and parser.formatter_class is HelpFormatter
    formatter = HelpFormatter(prog="nsmooth")
    for action in parser._actions:
        if action.dest == "help":
            continue
        text = formatter._get_help_string(action) or ""
        assert len(action.help or "") > 10, action.dest
        assert "default" in text or action.required or not action.option_strings, (action.dest, text)


@pytest.mark.parametrize(
    "argv, listed",
    [
        (["compare", "--variants", "BLF-MAGIC"], "BLF-CESN-WO"),
        (["compare", "--plant", "mars"], "pendulum"),
        (["evaluate", "BLF-CESN-WO", "--env", "Nope-v0"], "BLFPendulum-v0"),
        (["evaluate", "BLF-MAGIC", "--env", "BLFPendulum-v0"], "QLF-CMAC-WO"),
    ],
)
def test_unknown_names_exit_2_and_list_what_exists(argv, listed, capsys):
    assert main(argv) == 2
    assert listed in capsys.readouterr().err


def test_a_policy_that_raises_is_a_failed_row_and_the_table_still_comes(capsys):
    class Raises:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            raise RuntimeError("broken policy")

    policies = {
        "broken": lambda env: Raises(),
        "unbuildable": lambda env: 1 / 0,
        "PID": lambda env: controllers.make("PID", env),
    }
    rows, _ = compare_plant("BLFPendulum-v0", policies, dt=0.005, progress=False)
    by_name = {r["policy"]: r for r in rows}
    assert "broken policy" in by_name["broken"]["error"] and by_name["broken"]["failed"] == 1
    assert "ZeroDivisionError" in by_name["unbuildable"]["error"]
    assert by_name["PID"]["error"] == "" and by_name["PID"]["episodes"] == 1
    assert "broken policy" in format_table(rows)


def test_montecarlo_runs_batched_and_draws_box_plots(tmp_path):
    argv = [
        "compare",
        *NO_AGENTS,
        "--plant",
        "pendulum",
        "--variants",
        "BLF-CESN-WO",
        "--dt",
        "0.002",
        "--episode-seconds",
        "1",
        "--randomize",
        "0.2",
        "--episodes",
        "6",
        "--out",
        str(tmp_path / "r"),
    ]
    assert main(argv) == 0
    metrics = json.loads((tmp_path / "r" / "pendulum" / "metrics.json").read_text())
    per_episode = metrics["episodes"]["BLF-CESN-WO"]
    assert len(per_episode["rms_e"]) == 6 and len({tuple(r) for r in per_episode["rms_e"]}) == 6
    assert (tmp_path / "r" / "pendulum" / "montecarlo.png").read_bytes()[:8] == PNG


def test_evaluate_a_saved_controller(tmp_path, capsys):
    env = gym.make("BLFScorbot-v0")
    path = controllers.make("BLF-CESN-WDF", env).save(tmp_path / "wdf")
    assert main(["evaluate", str(path), "--env", "BLFScorbot-v0", "--episode-seconds", "1"]) == 0
    header, row = capsys.readouterr().out.splitlines()
    assert row.split()[:3] == ["wdf", "1000", "1"]  # policy, rate_hz, episodes
    assert np.load(path)["meta"].size == 1


def test_seed_summaries_give_each_group_its_iqm_and_no_best_seed():
    from nsmooth.agents.compare.run import _empty_metrics, _row, figure_names, seed_summaries
    from nsmooth_envs.evaluation import Rollout

    def episode(vf_ss, rms, steps=10_000, failed=False, exit_s=float("nan")):
        m = _empty_metrics(1)
        both = {k: np.full((1, 2), rms) for k in ("rms_e", "rms_e_ss", "max_abs_e_ss")}
        m.update(
            **both,
            max_xi=np.full((1, 2), 2.0 if vf_ss else 0.9),
            peak_u=np.full((1, 2), 100.0),
            tv_u=np.full((1, 2), 50.0),
            violation_steps=np.array([round(vf_ss * steps)]),
            violation_fraction=np.array([vf_ss]),
            violation_fraction_ss=np.array([vf_ss]),
            first_exit_s=np.array([exit_s]),
            failed=np.array([failed]),
            steps=np.array([steps]),
        )
        return Rollout(m)

    nan = float("nan")
    seeds = {  # s1 fell after 0.36 s: few violating steps, a low share over the steps it lived
        "PPO@1000Hz s0": episode(0.5, 0.2, exit_s=1.0),
        "PPO@1000Hz s1": episode(0.3, nan, steps=360, failed=True, exit_s=0.1),
        "PPO@1000Hz s2": episode(0.1, 0.3, exit_s=2.0),
        "PPO@1000Hz s3": episode(0.2, 0.1, exit_s=3.0),
        "PPO@1000Hz s4": episode(0.0, 0.05),
    }
    rows = [_row(name, result, 1000.0) for name, result in seeds.items()]
    rows.append(_row("PPO@1000Hz s5", Rollout(_empty_metrics(1), errors={0: "could not load"}), 1000.0))
    rows.append(_row("BLF-CESN-WO", episode(0.0, 0.01), 1000.0))
    (group,) = seed_summaries(rows)
    assert group["policy"] == "PPO@1000Hz IQM (6 seeds)" and group["rate_hz"] == 1000.0
    # the fallen and the unbuilt seed count as the worst share (1.0): 0, .1, .2, .5, 1, 1 -> trimmed
    # to .1, .2, .5, 1 (trim_mean cuts int(0.25 * 6) = 1 from each end)
    assert group["violation_fraction_ss"] == pytest.approx((0.1 + 0.2 + 0.5 + 1.0) / 4)
    assert group["rms_e_ss"] == pytest.approx([(0.1 + 0.2 + 0.3 + np.inf) / 4] * 2)  # inf: failed seeds
    assert group["episodes"] == 6 and group["failed"] == 2
    assert group["violating_episodes"] == 5  # s4 never left; the two failed seeds count as violating
    assert group["first_exit_s"] == pytest.approx((0.0 + 1.0 + 2.0 + 3.0) / 4)  # failed seeds exit at 0
    assert group["peak_u"] == pytest.approx([100.0, 100.0])  # efforts of the working seeds only
    assert not any("best" in r["policy"] for r in seed_summaries(rows))
    results = {r["policy"]: None for r in rows}
    # the median seed by (failed, share, RMS): s4 (0), s2 (.1), s3 (.2), s0 (.5), s1, s5 (failed):
    # of six, the worse of the middle two, s0
    assert figure_names(rows, results) == ["PPO@1000Hz s0", "BLF-CESN-WO"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["compare", "--dt", "0"], "--dt must be a positive number of seconds, got 0.0"),
        (["compare", "--dt", "-1"], "--dt must be a positive number of seconds, got -1.0"),
        (["compare", "--dt", "nan"], "--dt must be a positive number of seconds, got nan"),
        (["compare", "--episode-seconds", "0"], "--episode-seconds must be a positive number of seconds"),
        (["compare", "--variants", ",,"], "--variants ',,' names no variant"),
        (["compare", "--seed", "-1"], "--seed must be >= 0"),
        (["compare", "--randomize", "nan"], "--randomize must be in [0, 1), got nan"),
        (["compare", "--transient", "-1"], "--transient must be >= 0 s"),
        (["evaluate", "PID", "--env", "BLFPendulum-v0", "--episodes", "0"], "--episodes must be >= 1, got 0"),
        (["evaluate", "PID", "--env", "BLFPendulum-v0", "--seed", "-1"], "--seed must be >= 0"),
        (["evaluate", "PID", "--env", "BLFPendulum-v0", "--dt", "0"], "--dt must be a positive number"),
        (["evaluate", ",,", "--env", "BLFPendulum-v0"], "names no variant"),
    ],
)
def test_bad_options_exit_2_with_a_clear_message_before_any_work(
    tmp_path, monkeypatch, capsys, argv, message
):
    import nsmooth.agents.compare.command
    import nsmooth.agents.compare.jobs

    for module in (nsmooth.agents.compare.command, nsmooth.agents.compare.jobs):
        monkeypatch.setattr(module, "compare_plant", lambda *a, **k: pytest.fail("work started"))
    out = ["--out", str(tmp_path / "r")] if argv[0] == "compare" else []
    assert main([*argv, *out]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def _hold_lock(folder):
    """Another process holding ``folder``'s lock (as a running compare or sweep does)."""
    import subprocess
    import sys

    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from nsmooth_envs.files import FolderLock; "
            f"lock = FolderLock({str(folder)!r}).acquire(); print('locked', flush=True); "
            "sys.stdin.read()",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline() == "locked\n"
    return holder


def test_a_second_compare_on_the_same_out_is_refused(tmp_path, capsys):
    out = tmp_path / "r"
    holder = _hold_lock(out)
    try:
        assert main(["compare", *FAST, "--out", str(out)]) == 2
        assert f"{out} is being written by another nsmooth run (pid {holder.pid})" in capsys.readouterr().err
        assert not (out / "pendulum").exists()
    finally:
        holder.communicate("")
    assert main(["compare", *FAST, "--out", str(out)]) == 0  # the first run is over: free again
    assert (out / "pendulum" / "table.csv").exists()


@pytest.mark.parametrize("where", UNUSABLE_OUTS)
def test_an_unusable_out_is_refused_before_any_work(tmp_path, monkeypatch, capsys, where):
    import nsmooth.agents.compare.jobs

    out, message = unusable_out(tmp_path, where)
    jobs = nsmooth.agents.compare.jobs
    monkeypatch.setattr(jobs, "compare_plant", lambda *a, **k: pytest.fail("work started"))
    assert main(["compare", *FAST, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err


def test_overwrite_removes_what_an_earlier_run_left_and_keeps_other_files(tmp_path):
    plant = tmp_path / "r" / "pendulum"
    plant.mkdir(parents=True)
    for name in ("tracking.png", "torque.png", "montecarlo.png", "table.md", "notes.txt"):
        (plant / name).write_text("an earlier run's")
    assert main(["compare", *FAST, "--out", str(tmp_path / "r"), "--overwrite"]) == 0
    assert sorted(p.name for p in plant.iterdir()) == ["metrics.json", "notes.txt", "table.csv", "table.md"]
    assert (plant / "notes.txt").read_text() == "an earlier run's"
    assert (plant / "table.md").read_text().startswith("# BLFPendulum-v0: paper scenario")


def test_a_policy_whose_episode_ends_early_is_drawn_as_failed(tmp_path):
    from nsmooth.agents.compare import figures

    # alone (no run reaches the steady-state zoom), and first of two (the longer run sets the funnel)
    for variants, seconds in (("zero", "1"), ("zero,PID", "2.5")):
        out = tmp_path / variants.replace(",", "-")
        argv = [
            "compare",
            *NO_AGENTS,
            "--plant",
            "pendulum",
            "--variants",
            variants,
            "--episode-seconds",
            seconds,
            "--out",
            str(out),
        ]
        assert main(argv) == 0
        for name in ("tracking.png", "torque.png"):
            assert (out / "pendulum" / name).read_bytes()[:8] == PNG
    rows, results = compare_plant(
        "BLFPendulum-v0",
        {"zero": lambda env: controllers.make("zero", env), "PID": lambda env: controllers.make("PID", env)},
        episode_seconds=1,
        progress=False,
    )
    assert rows[0]["failed"] == 1 and results["zero"].metrics["steps"][0] == 433
    labels = figures.legend_labels(results, ["zero", "PID"])
    assert labels == {"zero": "zero (failed at 0.43 s: joint_limit)", "PID": "PID"}


def test_an_agent_folder_whose_agent_json_names_no_env_is_skipped_with_a_note(tmp_path, capsys):
    """Broken entries are skipped with a note; the compare goes on (loading a good agent is
    tests/test_agents.py's; here it would cost seconds of torch start-up)."""
    import importlib.util

    if importlib.util.find_spec("stable_baselines3") is None:  # (found, not imported: 2 s saved)
        pytest.skip("trained agents are read only with the rl extra")
    (tmp_path / "rl" / "PPO-s0").mkdir(parents=True)
    (tmp_path / "rl" / "PPO-s0" / "agent.json").write_text("{}")
    (tmp_path / "rl" / "SAC-s0").mkdir()
    (tmp_path / "rl" / "SAC-s0" / "agent.json").write_text("{not json")
    argv = ["compare", *FAST, "--agents", str(tmp_path / "rl"), "--out", str(tmp_path / "r")]  # the last wins
    assert main(argv) == 0
    err = capsys.readouterr().err
    for run in ("PPO-s0", "SAC-s0"):
        assert f"skipping the agent in {tmp_path / 'rl' / run}: its agent.json names no env id" in err
    rows = json.loads((tmp_path / "r" / "pendulum" / "metrics.json").read_text())["rows"]
    assert [r["policy"] for r in rows] == ["BLF-CESN-WO", "PID"]


def test_agent_rows_are_labelled_by_group_and_seed_and_never_twice_in_one_table(tmp_path):
    import shutil

    from nsmooth.agents.compare.agent_folders import agent_folders

    shipped = ROOT / "agents" / "rl" / "shipped"
    pend, arm = shipped / "pendulum" / "PPO@1000Hz" / "s0", shipped / "scorbot" / "PPO@1000Hz" / "s0"
    # the same group and seed on both plants: one row in each plant's table, not a clash
    assert [label for _, label in agent_folders(f"{pend},{arm}")] == ["PPO@1000Hz s0"] * 2
    for k in ("a", "b"):  # two copies of one pendulum agent: the second would replace the first
        shutil.copytree(pend, tmp_path / k / "PPO@1000Hz" / "s0")
    with pytest.raises(ValueError, match="both be labelled PPO@1000Hz s0"):
        agent_folders(f"{tmp_path / 'a' / 'PPO@1000Hz' / 's0'},{tmp_path / 'b' / 'PPO@1000Hz' / 's0'}")
    assert [label for _, label in agent_folders(str(tmp_path / "a"))] == ["PPO@1000Hz s0"]
