"""The compiled closed loop (nsmooth_envs.closed_loop): what ``rollout`` runs for a controller
that offers one gives bitwise the metrics, failures and controller state of the loop through
``predict``; it is used only where it means the same (an nsmooth env as ``gymnasium.make`` and
``make_vec`` give it, no recording), and its driver handles each way a loop stops."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs
from nsmooth import controllers
from nsmooth_envs import closed_loop
from nsmooth_envs.closed_loop import FAULT, OK, REFILL, Fused
from nsmooth_envs.core import NOISE_CHUNK
from nsmooth_envs.evaluation import MetricAccumulator, rollout
from nsmooth_envs.plants import get_plant

FUSED = [
    "QLF-CMAC-WO",
    "QLF-CESN-WF",
    "BLF-CESN-WO",
    "BLF-CESN-WDF",
    "BLF-CESN-WO-TUNED",
    "PID",
    "PD",
    "zero",
    "PID-DZ",
    "CT-PD",
    "CT-FF",
    "LQR",
    "LQR+KF",
    "CT-FF+KF",
    "FUNNEL-CT-KF",
]
# every DSC variant shares one loop and kernel: a CMAC, a friction and a deadzone one, the tuned gains
COMBO = {  # the realism knobs at once (noise draws run out and refill within the episode)
    "episode_seconds": 0.6,
    "param_spread": 0.3,
    "action_delay": 1,
    "encoder_resolution": 2 * np.pi / 2**14,
    "obs_noise": (1e-4, 1e-3),
}


class Plain:
    """A policy without a compiled loop: ``rollout`` steps it through ``predict``."""

    def __init__(self, policy):
        self.policy = policy

    def predict(self, *args, **kwargs):
        return self.policy.predict(*args, **kwargs)


def _never(*args, **kwargs):
    raise AssertionError("predict called on the compiled path")


def _equal(a, b):
    assert a.errors == b.errors
    for key in a.metrics:
        x, y = a.metrics[key], b.metrics[key]
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), key


def _both(make_env, name, **rollout_kwargs):
    out = []
    for wrap in (False, True):
        env = make_env()
        extra = {"estimator": "kalman"} if name.endswith("+KF") else {}
        ctrl = controllers.make(name.removesuffix("+KF"), env, **extra)
        if not wrap:  # the compiled path never calls predict
            ctrl.predict = _never
        out.append((rollout(Plain(ctrl) if wrap else ctrl, env, **rollout_kwargs), ctrl))
    return out


@pytest.mark.parametrize("env_id", nsmooth_envs.ENV_IDS)
@pytest.mark.parametrize("name", FUSED)
def test_the_compiled_loop_is_the_predict_loop_bitwise(env_id, name):
    plant = nsmooth_envs.plant_of(env_id)
    q0 = get_plant(plant).q0
    (fused, ctrl_f), (plain, ctrl_p) = _both(
        lambda: gym.make_vec(env_id, 5, vectorization_mode="vector_entry_point", **COMBO),
        name,
        seed=[3, 1, 4, 1, 5],
        options={"q0": np.asarray(q0) + np.linspace(-1e-3, 1e-3, 10).reshape(5, 2)},
        max_steps=550,  # the last step before the episode's end truncates
    )
    _equal(fused, plain)
    assert (fused.metrics["steps"] == 550).any() or fused.metrics["failed"].any()
    for key, value in ctrl_f.state.arrays().items():  # the controller is left where predict leaves it
        assert np.array_equal(value, getattr(ctrl_p.state, key), equal_nan=True), key


@pytest.mark.parametrize("env_id", nsmooth_envs.ENV_IDS)
@pytest.mark.parametrize("name", ["BLF-CESN-WO", "PID-DZ"])
def test_the_recorded_traces_are_the_predict_loops(env_id, name):
    """Every trace of every episode up to its end, episodes of different lengths among them (the
    pendulum under zero torque falls)."""
    (fused, _), (plain, _) = _both(
        lambda: gym.make_vec(env_id, 3, vectorization_mode="vector_entry_point", **COMBO),
        name,
        seed=[2, 7, 1],
        record=True,
    )
    _equal(fused, plain)
    assert set(fused.traces) == set(plain.traces)
    for key, value in plain.traces.items():
        assert np.array_equal(fused.traces[key], value), key


@pytest.mark.parametrize("env_id", nsmooth_envs.ENV_IDS)
def test_the_compiled_loop_of_a_single_env_and_its_progress(env_id):
    results, ticks = [], []
    for wrap in (False, True):
        env = gym.make(env_id, episode_seconds=0.35)
        ctrl = controllers.make("BLF-CESN-WO", env)
        ticks.append([])
        results.append(
            rollout(Plain(ctrl) if wrap else ctrl, env, seed=7, progress=lambda *a: ticks[-1].append(a))
        )
    _equal(*results)
    assert ticks[0] == ticks[1] == [(100, 350), (200, 350), (300, 350), (350, 350)]


def test_rollout_runs_the_compiled_loop_where_it_means_the_same():
    """``predict`` is never called on the compiled path (a recorded rollout too); a wrapper that
    may change a step takes the loop through predict."""

    class Counted(controllers.PD):
        calls = 0

        def predict(self, *args, **kwargs):
            Counted.calls += 1
            return super().predict(*args, **kwargs)

    env = gym.make("BLFScorbot-v0", episode_seconds=0.2)
    plant = controllers.NominalPlant.from_env(env)
    rollout(Counted(plant), env)
    assert Counted.calls == 0
    rollout(
        Counted(plant), gym.wrappers.RecordEpisodeStatistics(gym.make("BLFScorbot-v0", episode_seconds=0.2))
    )
    assert Counted.calls == 200
    recorded = rollout(Counted(plant), env, record=True)
    assert Counted.calls == 200 and recorded.traces["e"].shape == (200, 1, 2)


def test_a_refused_observation_fails_every_episode_as_predict_does():
    """An active env observing outside the controller's range: the same error in every row and
    the same metrics up to it."""

    def make():
        return gym.make_vec("BLFPendulum-v0", 3, vectorization_mode="vector_entry_point", episode_seconds=0.3)

    results = []
    for wrap in (False, True):
        env = make()
        ctrl = controllers.make("BLF-CESN-WO", env)
        ctrl._obs_high[env.obs_names.index("t")] = 0.1  # refuses from t = 0.1 s
        results.append(rollout(Plain(ctrl) if wrap else ctrl, env, seed=0))
    _equal(*results)
    assert results[0].metrics["failed"].all() and "t=0.1" in results[0].errors[0]


def _driver(codes, failure):
    """A Fused whose loop replays ``codes`` ((k, code) per entry): the driver's side alone."""
    env = gym.make_vec("BLFPendulum-v0", 2, vectorization_mode="vector_entry_point", obs_noise=(1e-4, 0.0))
    obs, _ = env.reset(seed=0)
    core = closed_loop.core_of(env)
    core.noise_pos[:] = NOISE_CHUNK  # both envs' draws used up
    calls = []

    def loop(k0, k1, last, skip, env_args, acc, check, args):
        calls.append((k0, k1, skip))
        return codes.pop(0)

    fused = Fused(loop, (), None, np.zeros((2, 2)), np.full(23, -1e6), np.full(23, 1e6), 5e-4, failure)
    acc = MetricAccumulator(2, 1e-3)
    seen = {"failed": [], "faulted": []}
    on = {
        "progress": None,
        "refused": None,
        "failed": seen["failed"].append,
        "faulted": seen["faulted"].append,
    }
    closed_loop.run(fused, core, np.array(obs), acc, 250, on, closed_loop.new_traces(250, 2, False))
    return calls, seen, core


def test_the_driver_refills_the_noise_and_resumes_a_step_whose_control_faulted():
    faulted = np.array([False, True])
    calls, seen, core = _driver([(40, REFILL), (40, FAULT), (100, OK), (200, OK), (250, OK)], lambda: faulted)
    assert calls == [(0, 100, False), (40, 100, False), (40, 100, True), (100, 200, False), (200, 250, False)]
    assert seen["faulted"] == [faulted] and not seen["failed"]
    assert (core.noise_pos == 0).all()  # fresh draws before the step that needed them


def test_the_driver_ends_the_run_when_the_control_raises():
    def failure():
        raise FloatingPointError("non-finite torque")

    calls, seen, _ = _driver([(60, FAULT)], failure)
    assert calls == [(0, 100, False)]
    assert [str(e) for e in seen["failed"]] == ["non-finite torque"]


def _poisoned(name, env):
    """``name`` for ``env`` with a gain made NaN after construction, so that the first torque is
    not finite (LQR: a gain on ``e``, under a delay that keeps commands in flight; FUNNEL-CT-KF:
    its ``kp``)."""
    ctrl = controllers.make(name, env)
    if name == "LQR":
        ctrl._kernel_args(1, ctrl.initial_state(1), np.zeros((1, 2)))  # its constants, built once
        ctrl._static[3][6][0, 0] = np.nan
    else:
        cols, t_col, gains = ctrl._law_static
        ctrl._law_static = (cols, t_col, (np.nan, *gains[1:]))
    return ctrl


@pytest.mark.parametrize("name", ["LQR", "FUNNEL-CT-KF"])
def test_a_faulted_step_leaves_the_state_the_predict_loop_leaves(name):
    """A step whose torque is not finite raises in both loops, and the compiled loop leaves the
    controller's state as ``predict`` restores it: nothing of the faulted step committed (the
    LQR's commands in flight, FUNNEL-CT-KF's aim and estimate)."""
    runs = []
    for wrap in (False, True):
        env = gym.make_vec("BLFPendulum-v0", 2, vectorization_mode="vector_entry_point", action_delay=2)
        ctrl = _poisoned(name, env)
        result = rollout(Plain(ctrl) if wrap else ctrl, env, seed=[0, 1], max_steps=20)
        runs.append((result, ctrl.state.arrays()))
    (fused, fused_state), (plain, plain_state) = runs
    assert fused.errors and fused.errors == plain.errors
    assert fused.metrics["failed"].all()
    for key, value in plain_state.items():
        assert np.array_equal(fused_state[key], value, equal_nan=True), key


def test_a_gain_changed_after_a_call_is_the_gain_the_next_call_uses():
    """The compiled laws read the gains at each call (they were cached at the first)."""
    env = gym.make_vec("BLFPendulum-v0", 2, vectorization_mode="vector_entry_point")
    obs, _ = env.reset(seed=0)
    ctrl, fresh = controllers.make("PID", env), controllers.make("PID", env)
    ctrl.predict(obs)
    ctrl.kp = ctrl.kp * 0.1
    ctrl.reset()
    fresh.kp = fresh.kp * 0.1
    np.testing.assert_array_equal(ctrl.predict(obs)[0], fresh.predict(obs)[0])
