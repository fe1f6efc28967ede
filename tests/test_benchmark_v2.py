"""Benchmark v2: columns that isolate one cause and are distributions, the contenders' tuning
scenario apart from every column, the torque metrics and the chattering flag, untold latency,
and the like-for-like cells of a subset contender's episodes (docs/benchmark/index.md)."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs
from nsmooth.agents.benchmark.cells import CHATTER_SATURATED, summarise
from nsmooth.agents.benchmark.report import format_cell
from nsmooth.agents.benchmark.run import Subset, run_scenario, told
from nsmooth.controllers import NominalPlant
from nsmooth_envs.evaluation import episode_metrics, rollout
from nsmooth_envs.scenarios import BENCHMARK_SEED_START, SIGNS, TUNING, TUNING_SEEDS_END, Scenario, get_suite

SHORT = {"episode_seconds": 0.5}


def test_every_column_is_a_distribution_but_the_exact_paper_episode():
    full = {s.name: s for s in get_suite("full")}
    assert full["paper"].episodes == 1
    assert all(s.episodes >= 20 for name, s in full.items() if name != "paper")
    assert full["combo"].episodes >= 100
    combo = full["combo"].env_kwargs
    assert combo["action_delay"] == 1 and combo["param_spread"] == 0.3 and combo["encoder_resolution"] > 0
    assert combo["reference"] == "smooth_random"
    # the arm's robust column split by cause: the initial error alone, the plant alone, both
    assert "param_spread" not in full["initial-error"].env_kwargs and full["initial-error"].initial_error > 0
    assert full["spread20"].initial_error == 0 and full["spread20"].env_kwargs["param_spread"] == 0.2
    assert full["robust"].initial_error == full["initial-error"].initial_error
    assert full["latency1-unknown"].untold == ("action_delay",) and not full["latency1"].untold


def test_the_tuning_scenario_shares_no_seed_with_any_column():
    assert max(TUNING.episode_seeds) < TUNING_SEEDS_END
    for suite in ("full", "quick"):
        seeds = {s for scenario in get_suite(suite) for s in scenario.episode_seeds}
        assert min(seeds) >= BENCHMARK_SEED_START
        assert not seeds & set(TUNING.episode_seeds)


@pytest.mark.parametrize("plant", list(nsmooth_envs.ENV_IDS.values()))
def test_random_initial_errors_are_sign_balanced_and_inside(plant):
    scenario = next(s for s in get_suite("full") if s.name == "initial-error")
    venv = gym.make_vec(
        nsmooth_envs.env_id_of(plant), scenario.episodes, vectorization_mode="vector_entry_point"
    )
    _, info = venv.reset(seed=list(scenario.episode_seeds), options=scenario.options(plant))
    e0 = info["tracking_error"]
    signs = np.sign(e0)
    for k, expected in enumerate(SIGNS):  # every quadrant gets every fourth episode
        np.testing.assert_array_equal(signs[k :: len(SIGNS)], np.broadcast_to(expected, signs[k::4].shape))
    assert np.all(info["xi"] < scenario.initial_error + 1e-12) and not info["violation"].any()


def test_untold_names_a_kwarg_the_scenario_sets():
    with pytest.raises(ValueError, match="untold"):
        Scenario("x", "bad", 1, seed_base=10, untold=("action_delay",))  # no delay to hide
    with pytest.raises(ValueError, match="untold"):
        Scenario("x", "bad", 1, seed_base=10, env_kwargs={"dt": 2e-3}, untold=("dt",))


def test_an_untold_delay_is_in_the_plant_and_not_in_what_the_contender_sees():
    scenario = next(s for s in get_suite("quick") if s.name == "latency1-unknown")
    venv = gym.make_vec("BLFPendulum-v0", 2, vectorization_mode="vector_entry_point", **scenario.env_kwargs)
    assert venv.unwrapped.action_delay == 1
    seen = NominalPlant.from_env(told(venv, scenario))
    assert (
        seen.action_delay == 0 and seen.dt == venv.unwrapped.dt and seen.obs_names == venv.unwrapped.obs_names
    )
    told_scenario = dataclasses.replace(scenario, untold=())
    assert NominalPlant.from_env(told(venv, told_scenario)).action_delay == 1


def test_saturated_steps_are_counted_at_the_bound_only():
    u = np.array([[40.0, 0.0], [0.0, -40.0], [39.99, 0.0], [0.0, 0.0]])
    m = episode_metrics(
        {"e": np.zeros((4, 2)), "xi": np.zeros((4, 2)), "violation": np.zeros((4, 2), bool), "u": u},
        dt=0.1,
        u_max=40.0,
    )
    assert m["saturated_fraction"] == 0.5
    unknown = episode_metrics(
        {"e": np.zeros((4, 2)), "xi": np.zeros((4, 2)), "violation": np.zeros((4, 2), bool), "u": u}, dt=0.1
    )
    assert math.isnan(unknown["saturated_fraction"])


def _bang_bang(u_max: float):
    """A relay on the tracking error (q − yd) per joint: the torque always at ±u_max."""
    names = gym.make("BLFPendulum-v0").unwrapped.obs_names
    q = [names.index("q_0"), names.index("q_1")]
    yd = [names.index("yd_0"), names.index("yd_1")]
    return lambda obs: -u_max * np.sign(np.atleast_2d(obs)[:, q] - np.atleast_2d(obs)[:, yd] + 1e-12)


def test_a_bang_bang_loop_is_flagged_and_a_smooth_one_is_not():
    from nsmooth import controllers

    venv = gym.make_vec("BLFPendulum-v0", 2, vectorization_mode="vector_entry_point", **SHORT)
    u_max = float(venv.single_action_space.high[0])
    relay = summarise(rollout(_bang_bang(u_max), venv, seed=[1, 2], transient=0.2), u_max=u_max)
    assert relay["saturated"] > 0.99 and relay["chattering"] is True
    smooth = summarise(
        rollout(controllers.make("BLF-CESN-WO", venv), venv, seed=[1, 2], transient=0.2), u_max=u_max
    )
    assert smooth["saturated"] < CHATTER_SATURATED and smooth["chattering"] is False
    assert relay["tv_rate"] > 10 * smooth["tv_rate"]
    assert "⚠ chattering" in format_cell({**relay, "status": "run"})
    assert "chattering" not in format_cell({**smooth, "status": "run"})


def test_like_for_like_cells_are_the_other_contenders_on_the_subset_episodes():
    scenario = Scenario(
        "s", "three short episodes", 3, seed_base=60_000, env_kwargs=SHORT, transient=0.2, initial_error=0.6
    )
    subsets = {"PD": Subset(("s",), 1, "a test subset")}
    cells = run_scenario("BLFScorbot-v0", scenario, ["PD", "PID"], subsets=subsets)
    assert cells["PD"]["episodes"] == 1 and "like_for_like" not in cells["PD"]
    pid_on_one = cells["PID"]["like_for_like"]["PD"]
    alone = run_scenario("BLFScorbot-v0", dataclasses.replace(scenario, episodes=1), ["PID"], subsets={})[
        "PID"
    ]
    assert pid_on_one["episodes"] == 1
    for key in ("violating", "failed", "rms_ss", "max_xi", "saturated", "tv_rate"):
        assert pid_on_one[key] == alone[key], key  # the first episode, as if run alone (bitwise)
    assert cells["PID"]["episodes"] == 3


def test_a_fielded_contender_also_runs_behind_the_estimator():
    from nsmooth import controllers
    from nsmooth.agents.common.contenders import contender_names, controller_factory

    assert "LQR+KF" in contender_names() and "FUNNEL-CT-KF" in contender_names()
    assert contender_names(["PID-DZ+KF"]) == ["PID-DZ+KF"]
    with pytest.raises(ValueError, match="unknown contender"):
        contender_names(["zero+KF"])
    venv = gym.make_vec("BLFScorbot-v0", 2, vectorization_mode="vector_entry_point")
    assert isinstance(controller_factory("PID-DZ+KF")(venv), controllers.Estimated)
    assert not isinstance(controller_factory("PID-DZ")(venv), controllers.Estimated)


@pytest.mark.parametrize("plant", list(nsmooth_envs.ENV_IDS.values()))
def test_the_tuned_paper_row_runs_the_searched_gains(plant):
    import json
    from pathlib import Path

    from nsmooth import controllers

    tuning = json.loads((Path(__file__).parents[1] / "results" / "tuning" / plant / "blf.json").read_text())
    assert tuning["scenario"]["name"] == TUNING.name  # searched on the tuning scenario, nothing else
    (result,) = tuning["results"]
    assert result["controller"] == "BLF-CESN-WO" and len(result["trials"]) >= 40
    ctrl = controllers.make("BLF-CESN-WO-TUNED", gym.make(nsmooth_envs.env_id_of(plant)))
    for name, value in result["best"]["gains"].items():
        np.testing.assert_allclose(getattr(ctrl.config.gains, name), value, rtol=1e-12)
    paper = controllers.make("BLF-CESN-WO", gym.make(nsmooth_envs.env_id_of(plant)))
    assert paper.config.gains != ctrl.config.gains and paper.config.lyapunov == ctrl.config.lyapunov
