"""The benchmark: scenario data, the Wilson interval, failures never reading as good, the
leaderboard files, and the CLI's checks (a tiny suite of short episodes: fast)."""

import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs
from nsmooth.agents.benchmark import run as benchmark
from nsmooth.agents.benchmark.plant import benchmark_plant
from nsmooth.agents.benchmark.report import CELL_FIELDS, LEADERBOARD_FILES, csv_header
from nsmooth.agents.benchmark.run import run_scenario, summarise
from nsmooth.agents.cli import main
from nsmooth.agents.common.stats import wilson_interval
from nsmooth_envs.evaluation import Rollout
from nsmooth_envs.files import FolderBusyError, FolderLock
from nsmooth_envs.scenarios import BENCHMARK_SEED_START, SUITES, TUNING_SEEDS_END, Scenario, get_suite

CONTENDERS = ["BLF-CESN-WO", "PD"]


def _tiny_suite() -> list[Scenario]:
    """Two scenarios of two 0.4 s episodes (steady state after 0.2 s)."""
    short = {"episode_seconds": 0.4}
    return [
        Scenario("nominal", "paper scenario, short", 2, seed_base=50_000, env_kwargs=short, transient=0.2),
        Scenario(
            "spread",
            "±20 %, e(0) drawn",
            2,
            seed_base=51_000,
            transient=0.2,
            initial_error=0.5,
            env_kwargs={**short, "param_spread": 0.2},
        ),
    ]


@pytest.mark.parametrize(
    "k, n, expected",
    [
        (0, 10, (0.0, 0.2775)),
        (5, 10, (0.2366, 0.7634)),
        (10, 10, (0.7225, 1.0)),
        (1, 1, (0.2065, 1.0)),
        (3, 200, (0.0051, 0.0432)),
    ],
)
def test_wilson_interval_known_values(k, n, expected):
    assert wilson_interval(k, n) == pytest.approx(expected, abs=5e-5)


def test_wilson_interval_edges():
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def _metrics(failed, violation_steps, rms, xi):
    n = len(failed)
    return {
        "failed": np.array(failed),
        "violation_steps": np.array(violation_steps),
        "rms_e_ss": np.array(rms, dtype=float).reshape(n, 2),
        "max_xi": np.array(xi, dtype=float).reshape(n, 2),
        "peak_u": np.ones((n, 2)),
    }


def test_a_failed_episode_is_failed_and_violating_and_never_good():
    # episode 1 failed at once (a controller that raised: nothing measured), episode 2 failed
    # after looking fine (tiny error, xi 0.1); episode 0 is a good episode
    m = _metrics(
        [False, True, True],
        [0, 0, 0],
        [[1e-3] * 2, [np.nan] * 2, [1e-6] * 2],
        [[0.5] * 2, [np.nan] * 2, [0.1] * 2],
    )
    cell = summarise(Rollout(m, errors={1: "RuntimeError: boom"}))
    assert cell["failed"] == 2 and cell["violating"] == 2 and cell["share"] == pytest.approx(2 / 3)
    assert cell["rms_ss"] == math.inf  # median of (1e-3, inf, inf): never better than the good one
    assert cell["max_xi"] == math.inf and "boom" in cell["error"]
    one = summarise(
        Rollout(
            _metrics(
                [False, False, True],
                [0, 0, 0],
                [[1e-3] * 2, [2e-3] * 2, [1e-9] * 2],
                [[0.5] * 2, [0.6] * 2, [0.1] * 2],
            )
        )
    )
    assert one["rms_ss"] == pytest.approx(2e-3) and one["max_xi"] == 1.0 and one["violating"] == 1


def test_a_controller_that_raises_fails_its_episodes(monkeypatch):
    class Raising:
        def __init__(self, env):
            self.calls = 0

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.calls += 1
            if self.calls > 50:
                raise RuntimeError("boom")
            return np.zeros((len(obs), 2)), state

    real = benchmark.controller_factory
    monkeypatch.setattr(benchmark, "controller_factory", lambda name: Raising if name == "PD" else real(name))
    cells = run_scenario("BLFPendulum-v0", _tiny_suite()[0], CONTENDERS)
    assert cells["PD"]["failed"] == 2 and cells["PD"]["violating"] == 2 and "boom" in cells["PD"]["error"]
    assert cells["PD"]["rms_ss"] == math.inf and cells["PD"]["max_xi"] >= 1
    assert cells["BLF-CESN-WO"]["failed"] == 0 and cells["BLF-CESN-WO"]["violating"] == 0


def test_leaderboard_files_have_the_rows_and_columns(tmp_path):
    out = tmp_path / "pendulum"
    result, written = benchmark_plant("pendulum", out, _tiny_suite(), CONTENDERS, suite="tiny")
    assert [p.name for p in written] == list(LEADERBOARD_FILES)
    names = ["nominal", "spread"]
    rows = list(csv.reader((out / "leaderboard.csv").open()))
    assert rows[0] == csv_header(names) == ["contender"] + [f"{s}:{f}" for s in names for f in CELL_FIELDS]
    assert [r[0] for r in rows[1:]] == CONTENDERS
    data = json.loads((out / "leaderboard.json").read_text())
    assert data["contenders"] == CONTENDERS and [s["name"] for s in data["scenarios"]] == names
    assert set(data["cells"]) == set(CONTENDERS)
    assert all(set(data["cells"][c]) == set(names) for c in CONTENDERS)
    assert data["scenarios"][1]["seeds"] == [51_000, 51_001]
    md = (out / "leaderboard.md").read_text()
    assert "| contender | nominal | spread |" in md and all(f"| {c} |" in md for c in CONTENDERS)
    assert (out / "heatmap.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cell = result.cells["BLF-CESN-WO"]["nominal"]
    assert cell["episodes"] == 2 and cell["failed"] == 0 and not math.isnan(cell["rms_ss"])


def test_full_suite_seeds_are_held_out_and_disjoint():
    full = get_suite("full")
    seeds = [s for scenario in full for s in scenario.episode_seeds]
    assert len(seeds) == len(set(seeds))
    assert min(seeds) >= BENCHMARK_SEED_START > TUNING_SEEDS_END
    names = {s.name for s in full}
    assert {
        "paper",
        "initial-error",
        "spread20",
        "robust",
        "spread30",
        "multisine",
        "smooth_random",
        "long",
        "encoder14",
        "noise3e-4",
        "noise1e-3",
        "latency1",
        "latency1-unknown",
        "latency2",
        "dt2ms",
        "dt5ms",
        "combo",
    } <= names
    assert {s.name for s in SUITES["quick"]} <= names
    robust = next(s for s in full if s.name == "robust")
    assert robust.episodes == 200 and robust.env_kwargs["param_spread"] == 0.2


@pytest.mark.parametrize("plant", list(nsmooth_envs.ENV_IDS.values()))
def test_robust_initial_errors_are_inside_the_funnel(plant):
    robust = next(s for s in get_suite("full") if s.name == "robust")
    venv = gym.make_vec(
        nsmooth_envs.env_id_of(plant),
        robust.episodes,
        vectorization_mode="vector_entry_point",
        **robust.env_kwargs,
    )
    _, info = venv.reset(seed=list(robust.episode_seeds), options=robust.options(plant))
    psi0 = np.asarray(venv.unwrapped.funnel.psi0)
    e0 = info["tracking_error"]
    assert np.all(info["xi"] < robust.initial_error + 1e-12) and not info["violation"].any()
    assert np.all(np.abs(e0) <= robust.initial_error * psi0 + 1e-12)
    assert np.abs(e0).max(axis=0) == pytest.approx(robust.initial_error * psi0, rel=0.05)  # spread out
    assert (e0 < 0).any() and (e0 > 0).any()
    np.testing.assert_array_equal(robust.options(plant)["q0"], robust.options(plant)["q0"])  # reproducible


def test_scenarios_are_checked_at_construction():
    with pytest.raises(ValueError, match="unknown env kwarg"):
        Scenario("x", "bad", 1, seed_base=10, env_kwargs={"obs_nosie": 0.1})
    with pytest.raises(ValueError, match="reset option"):
        Scenario("x", "bad", 1, seed_base=10, reset_options={"q00": (0, 0)})
    with pytest.raises(ValueError, match="seeds"):
        Scenario("x", "bad", 2, seeds=(3, 3))
    with pytest.raises(ValueError, match="available: full, quick"):
        get_suite("fulll")


def test_cli_unknown_contender_exits_2(tmp_path, capsys):
    out = str(tmp_path)
    assert main(["benchmark", "--suite", "quick", "--contenders", "PD,NoSuchCtrl", "--out", out]) == 2
    err = capsys.readouterr().err
    assert "NoSuchCtrl" in err and "BLF-CESN-WO" in err  # says what exists
    assert main(["benchmark", "--suite", "quick", "--scenarios", "paper,nope", "--out", str(tmp_path)]) == 2
    assert main(["benchmark", "--suite", "nope", "--out", str(tmp_path)]) == 2
    assert main(["benchmark", "--plant", "moon", "--out", str(tmp_path)]) == 2
    assert not any(tmp_path.rglob("leaderboard.*"))


def test_a_second_writer_is_refused(tmp_path, capsys):
    with FolderLock(tmp_path / "pendulum"):
        assert main(["benchmark", "--suite", "quick", "--plant", "pendulum", "--out", str(tmp_path)]) == 2
        assert "being written" in capsys.readouterr().err
        with pytest.raises(FolderBusyError):
            benchmark_plant("pendulum", tmp_path / "pendulum", _tiny_suite(), CONTENDERS)
    assert not any(tmp_path.rglob("leaderboard.*"))
    assert nsmooth_envs.plant_of("BLFPendulum-v0") == "pendulum"


def test_both_plants_in_parallel_processes_give_the_serial_leaderboards(tmp_path):
    from nsmooth.agents.cli import main

    argv = ["benchmark", "--suite", "quick", "--contenders", "PID-DZ,zero", "--scenarios", "paper,robust"]
    assert main([*argv, "--jobs", "1", "--out", str(tmp_path / "serial")]) == 0
    assert main([*argv, "--jobs", "2", "--out", str(tmp_path / "parallel")]) == 0
    for plant in tuple(nsmooth_envs.ENV_IDS.values()):
        serial, parallel = (tmp_path / run / plant / "leaderboard.csv" for run in ("serial", "parallel"))
        assert parallel.read_bytes() == serial.read_bytes(), plant  # every cell; timings are not in the CSV
    assert main([*argv, "--jobs", "0", "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()  # refused before any work
