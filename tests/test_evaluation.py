"""Episode metrics on hand-made traces with known answers, rollouts, and the regression data."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs
from nsmooth import controllers
from nsmooth_envs.evaluation import episode_metrics, rollout

DATA = Path(__file__).parent / "data"


def _trace(e, xi=None, violation=None, u=None):
    e = np.asarray(e, float)
    steps = len(e)
    return {
        "e": e,
        "xi": np.zeros((steps, 2)) if xi is None else np.asarray(xi, float),
        "violation": np.zeros((steps, 2), bool) if violation is None else np.asarray(violation),
        "u": np.zeros((steps, 2)) if u is None else np.asarray(u, float),
    }


def test_rms_whole_run_and_steady_state():
    e = np.stack([np.arange(1.0, 5.0), np.zeros(4)], axis=1)  # e1 = 1, 2, 3, 4 at t = 1, 2, 3, 4
    m = episode_metrics(_trace(e), dt=1.0, transient=2.0)
    assert m["rms_e"][0] == pytest.approx(math.sqrt((1 + 4 + 9 + 16) / 4)) and m["rms_e"][1] == 0
    assert m["rms_e_ss"][0] == pytest.approx(math.sqrt((9 + 16) / 2))  # t > 2 s: steps 3 and 4
    assert m["max_abs_e_ss"][0] == 4.0
    assert m["steps"] == 4 and m["seconds"] == 4.0


def test_steady_state_metrics_are_nan_when_the_episode_ends_in_the_transient():
    m = episode_metrics(_trace(np.ones((5, 2))), dt=0.1, transient=2.0)
    assert np.all(np.isnan(m["rms_e_ss"])) and np.all(np.isnan(m["max_abs_e_ss"]))


def test_violation_count_fraction_and_first_exit():
    viol = np.zeros((10, 2), bool)
    viol[2, 1] = viol[4, 0] = viol[4, 1] = True  # steps 3 and 5 (one joint, then both)
    xi = np.full((10, 2), 0.5)
    xi[4] = (1.5, 2.5)
    m = episode_metrics(_trace(np.zeros((10, 2)), xi=xi, violation=viol), dt=0.1, transient=0.4)
    assert m["violation_steps"] == 2 and m["violation_fraction"] == pytest.approx(0.2)
    assert m["violation_fraction_ss"] == pytest.approx(1 / 6)  # t > 0.4 s: steps 5..10, one violates
    assert m["first_exit_s"] == pytest.approx(0.3)
    assert list(m["max_xi"]) == [1.5, 2.5]
    clean = episode_metrics(_trace(np.zeros((3, 2))), dt=0.1)
    assert clean["violation_steps"] == 0 and math.isnan(clean["first_exit_s"])


def test_control_rms_total_variation_and_peak():
    u = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 3.0]])  # from the reset torque 0
    m = episode_metrics(_trace(np.zeros((3, 2)), u=u), dt=0.01)
    assert m["tv_u"][0] == 5.0 and m["tv_u"][1] == 3.0  # |1-0| + |-1-1| + |1+1|; |3-0|
    assert m["rms_u"][0] == 1.0 and m["rms_u"][1] == pytest.approx(math.sqrt(3.0))
    assert list(m["peak_u"]) == [1.0, 3.0]


@pytest.mark.parametrize(
    "reason, failed",
    [("joint_limit", True), ("nonfinite_state", True), ("funnel_violation", False), ("", False)],
)
def test_failure_is_a_physical_termination(reason, failed):
    m = episode_metrics(_trace(np.zeros((3, 2))), dt=0.1, termination_reason=reason)
    assert m["failed"] == failed and m["termination_reason"] == reason


def test_vector_rollout_equals_single_rollouts_seeded_s_plus_k():
    venv = gym.make_vec("BLFPendulum-v0", 3, episode_seconds=0.5, param_spread=0.2)
    batch = rollout(controllers.make("BLF-CESN-WDF", venv), venv, seed=7)
    for k in range(3):
        env = gym.make("BLFPendulum-v0", episode_seconds=0.5, param_spread=0.2)
        single = rollout(controllers.make("BLF-CESN-WDF", env), env, seed=7 + k)
        for name, value in single.metrics.items():
            assert np.array_equal(batch.metrics[name][k], value[0], equal_nan=value.dtype.kind == "f"), name


def test_rollout_records_traces_and_measures_a_falling_pendulum():
    env = gym.make("BLFPendulum-v0")
    result = rollout(lambda obs: np.zeros(2), env, record=True)  # a plain callable
    m = result.metrics
    assert m["failed"][0] and m["termination_reason"][0] == "joint_limit"
    steps = int(m["steps"][0])
    assert 0 < steps < env.unwrapped.episode_steps
    tr = result.traces
    assert tr["e"].shape == (steps, 1, 2) and tr["t"][-1] == pytest.approx(steps * env.unwrapped.dt)
    np.testing.assert_allclose(tr["e"][:, 0], tr["q"][:, 0] - tr["yd"][:, 0])
    assert m["violation_steps"][0] == tr["violation"][:, 0].any(axis=1).sum()


def test_a_policy_that_raises_fails_its_episode_without_raising():
    class Flaky:
        calls = 0

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.calls += 1
            if self.calls > 5:
                raise RuntimeError("boom")
            return np.zeros(2), state

    result = rollout(Flaky(), gym.make("BLFScorbot-v0"))
    assert result.metrics["failed"][0] and "boom" in result.errors[0]
    assert result.metrics["steps"][0] == 5


@pytest.mark.parametrize("plant", list(nsmooth_envs.ENV_IDS.values()))
def test_blf_cesn_wo_reproduces_the_stored_trajectory(plant):
    """Drift in physics or controller shows here (data: tests/data/make_regression.py)."""
    spec = importlib.util.spec_from_file_location("make_regression", DATA / "make_regression.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    stored = np.load(DATA / f"regression_{plant}.npz")
    env_id = next(i for i, p in nsmooth_envs.ENV_IDS.items() if p == plant)
    now = module.trajectory(env_id, len(stored["actions"]))
    np.testing.assert_allclose(now["obs"], stored["obs"], rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(now["actions"], stored["actions"], rtol=1e-9, atol=1e-8)


def test_one_diverging_env_fails_alone_in_a_batch():
    """A controller in safe mode flags the env whose state broke; only that episode fails."""
    venv = gym.make_vec("BLFPendulum-v0", 3, episode_seconds=0.2)
    ctrl = controllers.make("BLF-CESN-WO", venv, safe_mode=True)

    class Poisoned:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            action, state = ctrl.predict(obs, state, episode_start)
            if int(round(obs[0, -1] / 1e-3)) == 50:
                state.rho[1, 0, 0] = np.nan  # env 1 breaks at its 51st sample
            return action, state

    m = rollout(Poisoned(), venv).metrics
    assert m["failed"].tolist() == [False, True, False]
    assert m["steps"].tolist() == [200, 51, 200]
