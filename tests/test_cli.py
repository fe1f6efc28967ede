"""``nsmooth compare`` / ``nsmooth evaluate``: outputs, bad input, determinism (short runs)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import controllers
from agents.cli import main
from agents.compare import compare_plant, format_table

SHORT = ["--plant", "pendulum", "--variants", "BLF-CESN-WO,PID", "--dt", "0.002"]


def test_compare_writes_tables_metrics_and_legible_figures(tmp_path, capsys):
    assert main(["compare", *SHORT, "--out", str(tmp_path / "r")]) == 0
    out = tmp_path / "r" / "pendulum"
    for name in ("table.md", "table.csv", "metrics.json", "tracking.png", "torque.png"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "tracking.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    metrics = json.loads((out / "metrics.json").read_text())
    rows = {r["policy"]: r for r in metrics["rows"]}
    assert rows["BLF-CESN-WO"]["violation_steps"] == 0 and rows["PID"]["violation_steps"] > 0
    printed = capsys.readouterr().out
    assert "BLF-CESN-WO" in printed and "violation_fraction" in printed


def test_same_seed_same_table_and_existing_output_is_never_overwritten(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["compare", *SHORT, "--out", str(out)]) == 0
    assert main(["compare", *SHORT, "--out", str(out)]) == 0
    first, second = out / "pendulum" / "table.csv", tmp_path / "r-2" / "pendulum" / "table.csv"
    assert second.exists() and first.read_text() == second.read_text()
    assert "writing to" in capsys.readouterr().out
    assert main(["compare", *SHORT, "--out", str(out), "--overwrite"]) == 0
    assert not (tmp_path / "r-3").exists()


@pytest.mark.parametrize("argv, listed", [
    (["compare", "--variants", "BLF-MAGIC"], "BLF-CESN-WO"),
    (["compare", "--plant", "mars"], "pendulum"),
    (["evaluate", "BLF-CESN-WO", "--env", "Nope-v0"], "BLFPendulum-v0"),
    (["evaluate", "BLF-MAGIC", "--env", "BLFPendulum-v0"], "QLF-CMAC-WO"),
])  # fmt: skip
def test_unknown_names_exit_2_and_list_what_exists(argv, listed, capsys):
    assert main(argv) == 2
    assert listed in capsys.readouterr().err


def test_a_policy_that_raises_is_a_failed_row_and_the_table_still_comes(capsys):
    class Raises:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            raise RuntimeError("broken policy")

    policies = {"broken": lambda env: Raises(), "unbuildable": lambda env: 1 / 0,
                "PID": lambda env: controllers.make("PID", env)}  # fmt: skip
    rows, _ = compare_plant("BLFPendulum-v0", policies, dt=0.005, progress=False)
    by_name = {r["policy"]: r for r in rows}
    assert "broken policy" in by_name["broken"]["error"] and by_name["broken"]["failed"] == 1
    assert "ZeroDivisionError" in by_name["unbuildable"]["error"]
    assert by_name["PID"]["error"] == "" and by_name["PID"]["episodes"] == 1
    assert "broken policy" in format_table(rows)


def test_montecarlo_runs_batched_and_draws_box_plots(tmp_path):
    argv = ["compare", "--plant", "pendulum", "--variants", "BLF-CESN-WO", "--dt", "0.002",
            "--randomize", "0.2", "--episodes", "6", "--out", str(tmp_path / "r")]  # fmt: skip
    assert main(argv) == 0
    metrics = json.loads((tmp_path / "r" / "pendulum" / "metrics.json").read_text())
    per_episode = metrics["episodes"]["BLF-CESN-WO"]
    assert len(per_episode["rms_e"]) == 6 and len({tuple(r) for r in per_episode["rms_e"]}) == 6
    assert (tmp_path / "r" / "pendulum" / "montecarlo.png").stat().st_size > 0


def test_evaluate_a_saved_controller(tmp_path, capsys):
    env = gym.make("BLFScorbot-v0")
    path = controllers.make("BLF-CESN-WDF", env).save(tmp_path / "wdf")
    assert main(["evaluate", str(path), "--env", "BLFScorbot-v0"]) == 0
    assert "wdf" in capsys.readouterr().out
    assert np.load(path)["meta"].size == 1


def test_seed_summaries_average_the_seeds_and_name_the_best():
    from agents.compare import TABLE_COLUMNS, seed_summaries

    def row(name, frac_ss, rms):
        r = {c: 0.0 for c in TABLE_COLUMNS}
        r.update(policy=name, error="", violation_fraction_ss=frac_ss, rms_e_ss=[rms, rms],
                 max_xi=[1.0, 1.0], rms_e=[rms, 0.0], max_abs_e_ss=[0.0, 0.0], peak_u=[1.0, 1.0],
                 tv_u=[1.0, 1.0])  # fmt: skip
        return r

    rows = [row("PPO-s0", 0.5, 0.2), row("PPO-s1", float("nan"), float("nan")), row("PPO-s2", 0.1, 0.3),
            row("BLF-CESN-WO", 0.0, 0.01)]  # fmt: skip
    mean, best = seed_summaries(rows)
    assert mean["policy"] == "PPO mean (3 seeds)" and mean["violation_fraction_ss"] == pytest.approx(0.3)
    assert mean["rms_e"] == pytest.approx([0.25, 0.0])  # NaN seeds are left out of the mean
    assert best["policy"] == "PPO best (PPO-s2)"
