"""``nsmooth.agents.rl.rllib_example``: its env's funnel metrics at the agent's step and its RLlib callback
(here, without Ray), and its training against an existing Ray cluster of two nodes (skipped
without ``ray[rllib]``: the extra pins ``gymnasium==1.2.2`` and lives in its own venv)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs
from nsmooth.agents.rl import rllib_example
from nsmooth.agents.rl.wrappers import ActionRepeat, FunnelStatistics, steady_inside_fraction
from nsmooth_envs.wrappers import FUNNEL_STATISTICS


def _pd(obs):  # a PD on the error that leaves the funnel now and then
    return -300.0 * obs[[5, 16]] - 30.0 * obs[[6, 17]]


def _episode(env, policy, seed=1):
    """Run one episode; every step's info."""
    obs, _ = env.reset(seed=seed)
    infos, done = [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        infos.append(info)
        done = terminated or truncated
    return infos


def test_funnel_statistics_without_a_repeat_are_record_funnel_statistics():
    def make():
        return gym.make("BLFPendulum-v0", episode_seconds=3.0)

    ours = _episode(FunnelStatistics(ActionRepeat(make(), 1)), _pd)[-1]["episode"]
    theirs = _episode(nsmooth_envs.RecordFunnelStatistics(make()), _pd)[-1]["episode"]
    for key in FUNNEL_STATISTICS:
        assert ours[key] == theirs[key] or (math.isnan(ours[key]) and math.isnan(theirs[key]))
    assert 0.0 < ours["funnel_violation_fraction_ss"] < 1.0  # a case that tells the metrics apart
    assert ours["funnel_inside_fraction_ss"] == pytest.approx(1.0 - ours["funnel_violation_fraction_ss"])


def test_funnel_statistics_under_a_repeat_count_held_steps_after_the_transient():
    """At k = 10 a step is 10 ms: 300 steps in 3 s, the steady state from step 201 on (t > 2 s)."""
    env = FunnelStatistics(ActionRepeat(gym.make("BLFPendulum-v0", episode_seconds=3.0), 10))
    assert (env.step_seconds, env.episode_steps) == (pytest.approx(0.01), 300)
    infos = _episode(env, _pd)
    assert len(infos) == 300
    violated = [bool(np.any(info["violation"])) for info in infos[200:]]
    stats = infos[-1]["episode"]
    assert stats["funnel_violation_fraction_ss"] == pytest.approx(np.mean(violated))
    assert stats["funnel_inside_fraction_ss"] == pytest.approx(1.0 - np.mean(violated))
    assert not stats["funnel_failed"] and all("episode" not in info for info in infos[:-1])


def test_a_fall_counts_the_steps_it_did_not_live_outside_the_funnel():
    env = FunnelStatistics(ActionRepeat(gym.make("BLFPendulum-v0"), 10), transient=0.1)
    infos = _episode(env, lambda obs: np.zeros(2))  # no torque: the pendulum falls
    stats, lived = infos[-1]["episode"], len(infos)
    assert stats["funnel_failed"] and lived < 100
    inside_lived = 1.0 - stats["funnel_violation_fraction_ss"]
    assert stats["funnel_inside_fraction_ss"] == pytest.approx(inside_lived * (lived - 10) / (1000 - 10))
    metrics = {"steps": np.array([lived]), "violation_fraction_ss": np.array([1.0 - inside_lived])}
    assert steady_inside_fraction(metrics, 1000, 0.01, 0.1) == stats["funnel_inside_fraction_ss"]


class _Logger:
    def __init__(self) -> None:
        self.logged: list[tuple] = []

    def log_value(self, key, value, **options):
        self.logged.append((key, value, options))


@pytest.mark.parametrize("fell", [False, True])
def test_the_callback_logs_the_funnel_metrics_over_rllibs_window(fell):
    """``on_episode_end`` (no Ray needed): each metric under ("funnel", name), over
    ``metrics_num_episodes_for_smoothing`` / env runners episodes; no RMS of a fall."""
    stats = {"funnel_inside_fraction_ss": 0.25, "funnel_rms_e_ss": 0.04, "funnel_failed": float(fell)}
    episode = SimpleNamespace(get_infos=lambda index: {"episode": stats, "xi": np.zeros(2)})
    config = SimpleNamespace(metrics_num_episodes_for_smoothing=100, num_env_runners=3)
    runner = SimpleNamespace(config=config)
    logger = _Logger()
    rllib_example.on_episode_end(episode=episode, env_runner=runner, metrics_logger=logger, env_index=0)
    expected = [
        (("funnel", "inside_fraction_ss"), 0.25, {"window": 34}),
        (("funnel", "rms_e_ss"), 0.04, {"window": 34}),
        (("funnel", "fell"), float(fell), {"window": 34}),
    ]
    assert logger.logged == [entry for entry in expected if not (fell and entry[0][1] == "rms_e_ss")]
    other = SimpleNamespace(get_infos=lambda index: {"episode": {"r": 1.0}})  # not an env of make_env
    rllib_example.on_episode_end(episode=other, env_runner=runner, metrics_logger=logger, env_index=0)
    assert len(logger.logged) == 3 - fell


def test_the_training_env_is_the_sb3_agents_stack_at_100_hz():
    env = rllib_example.TrainEnv({"env_kwargs": {"reward_type": "shaped"}, "num_envs": 1})
    assert env.unwrapped.spec.id == "BLFPendulum-v0" and env.unwrapped._core.reward_type == "shaped"
    assert (env.action_space.low.tolist(), env.action_space.high.tolist()) == ([-1.0, -1.0], [1.0, 1.0])
    stats = env.env.env  # RescaleAction -> FunnelStatistics -> ActionRepeat
    assert isinstance(stats, FunnelStatistics) and stats.env.k == 10 and stats.transient == 2.0


@pytest.fixture
def rllib():
    """RLlib, or the test is skipped (the rllib extra: its own venv)."""
    return pytest.importorskip("ray.rllib", reason="the rllib extra is not installed")


TINY = [
    "--iterations",
    "2",
    "--env-runners",
    "2",
    "--envs-per-runner",
    "1",
    "--batch",
    "200",
    "--minibatch",
    "100",
    "--epochs",
    "1",
    "--action-repeat",
    "1",
    "--episode-seconds",
    "0.05",
    "--transient",
    "0.02",
]
"""Two iterations of 200 steps from 50 ms episodes at the plant rate: the pendulum does not fall
in 50 ms, so every episode reports every funnel metric."""


@pytest.mark.ray
def test_the_example_trains_on_a_two_node_cluster_and_reports_the_funnel(
    rllib, ray_cluster, ray_local, monkeypatch, capsys
):
    """``--address`` joins the cluster (no ``num_cpus``): one env runner on each node of one CPU,
    the funnel metrics finite in the result and printed per iteration, Ray shut down after."""
    second = ray_cluster.add_node(num_cpus=1)
    ray_cluster.wait_for_nodes()
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")  # --address wins over the environment
    result = rllib_example.main(["--address", ray_cluster.address, *TINY])
    assert result["env_runner_nodes"] == sorted({ray_cluster.head_node.node_id, second.node_id})
    assert [row["iteration"] for row in result["history"]] == [1, 2]
    assert result["history"][-1]["env_steps"] >= 400
    funnel = result["funnel"]
    assert set(funnel) == set(rllib_example.FUNNEL_METRICS)
    assert all(math.isfinite(value) for value in funnel.values())
    assert 0.0 <= funnel["inside_fraction_ss"] <= 1.0 and funnel["rms_e_ss"] > 0.0 and funnel["fell"] == 0.0
    assert result["env_runners"]["funnel"]["inside_fraction_ss"] == funnel["inside_fraction_ss"]
    out = capsys.readouterr().out
    assert f"on the Ray cluster at {ray_cluster.address}" in out
    assert out.count("inside after 0.02 s") == 2
    assert not ray_local.is_initialized()


@pytest.mark.ray
def test_a_node_without_the_project_gets_it_shipped_and_runs_an_env_runner(
    rllib, ray_cluster, ray_local, tmp_path, monkeypatch, capsys
):
    """The second node's Python cannot import the project: the example ships the driver's
    packages (the sweep backend's ``runtime_env``) and an env runner there makes and steps the env
    (its kernels compiled there once: numba's cache does not travel)."""
    import os
    import signal

    from conftest import node_without_the_project, wait_for_nodes

    node = node_without_the_project(ray_cluster.address, tmp_path)
    try:
        wait_for_nodes(ray_local, ray_cluster.address, 2)
        monkeypatch.chdir(tmp_path)  # Ray puts the driver's folder on its workers' path: not the checkout
        result = rllib_example.main(["--address", ray_cluster.address, *TINY, "--iterations", "1"])
    finally:
        os.killpg(node.pid, signal.SIGTERM)
        node.wait(60)
    assert len(result["env_runner_nodes"]) == 2  # the head's and the node's
    assert all(math.isfinite(value) for value in result["funnel"].values())
    assert "(the project shipped to its workers)" in capsys.readouterr().out
