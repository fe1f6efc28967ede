"""The sensor side (controllers/estimation.py, docs/controllers.md#estimation): the Kalman
estimator's error against the env's true state under an encoder and under noise, the delay
predictor against the delayed plant, the disturbance estimate, and the policy contract of
:class:`~nsmooth.controllers.estimation.Estimated`."""

import dataclasses
import functools

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs
from nsmooth import controllers
from nsmooth.controllers.estimation import Estimated, KalmanEstimator, kalman_gain, predicted_observation
from nsmooth_envs.evaluation import rollout
from nsmooth_envs.scenarios import ENCODER_14BIT

DELTA = ENCODER_14BIT


def run(env_kwargs: dict, steps: int, make_ctrl=None, seeds=(1, 2, 3, 4), plant="BLFScorbot-v0"):
    """A batched run of FUNNEL-CT-KF (or ``make_ctrl(env)``); per step the estimator's prior of
    the next sample (``state.x`` after predict) and the true state after the step."""
    env = gym.make_vec(plant, len(seeds), vectorization_mode="vector_entry_point", **env_kwargs)
    ctrl = make_ctrl(env) if make_ctrl else controllers.make("FUNNEL-CT-KF", env)
    obs, _ = env.reset(seed=list(seeds))
    est, true, seen = [], [], []
    for _ in range(steps):
        u, state = ctrl.predict(obs)
        obs, *_ = env.step(u)
        est.append(state.x.copy())
        true.append(env.unwrapped._core.x[:, :4].copy())  # [q1, q2, q̇1, q̇2], the env's true state
        seen.append(obs.copy())
    env.close()
    return ctrl, np.array(est), np.array(true), np.array(seen)


def test_quantised_encoder_estimate_beats_the_counts():
    # 14-bit encoder, no delay, ±30 % plants, 1 s. The reading's error is uniform in ±δ/2
    # (δ ≈ 3.8e-4 rad): a filter that follows the counts has an RMS q error of δ/√12 ≈ 1.1e-4;
    # the differenced q̇ has an error of up to δ/h ≈ 0.38 rad/s (RMS ≈ δ/(h√6) ≈ 0.16 rad/s).
    # After 0.2 s of convergence the estimate must be within one count everywhere and its
    # velocity at least 5 times better than differencing (RMS < 0.03 rad/s).
    _, est, true, seen = run({"encoder_resolution": DELTA, "param_spread": 0.3}, 1000)
    q_err = est[200:, :, :, 0] - true[200:, :, :2]
    v_err = est[200:, :, :, 1] - true[200:, :, 2:]
    assert np.max(np.abs(q_err)) < DELTA
    v_rms = np.sqrt(np.mean(v_err**2))
    assert v_rms < 0.03
    diff_rms = np.sqrt(np.mean((seen[200:, :, [1, 12]] - true[200:, :, 2:]) ** 2))
    assert diff_rms > 5 * v_rms  # the env's differenced q̇ is as bad as the comment says


def test_noisy_q_estimate_filters_the_noise():
    # White noise of σ = 1e-3 rad on q and 1 rad/s on q̇ (told to the estimator). The estimate's
    # RMS q error must be below half the noise (a filter averages several samples: its bandwidth is
    # well below the 500 Hz Nyquist rate) and its velocity error below a fifth of the q̇ noise.
    def make(env):
        return controllers.make("FUNNEL-CT-KF", env, q_noise=1e-3, v_noise=1.0)

    ctrl, est, true, _ = run({"obs_noise": (1e-3, 1.0)}, 1000, make)
    q_err = est[200:, :, :, 0] - true[200:, :, :2]
    v_err = est[200:, :, :, 1] - true[200:, :, 2:]
    assert np.sqrt(np.mean(q_err**2)) < 0.5e-3
    assert np.sqrt(np.mean(v_err**2)) < 0.2


def test_the_sensor_noise_the_env_states_is_the_estimators_and_holds_the_funnel():
    """The env's ``obs_noise`` reaches the controllers as ``NominalPlant.obs_noise`` (a data sheet's
    number) and sets the estimator's measurement noise. Before, the estimator took q as exact
    (σq = 1e-7 rad without an encoder): FUNNEL-CT-KF followed the noise, its torque chattered at
    the bounds, and it left the arm's funnel in 20 of the benchmark's 20 ``noise3e-4`` and
    ``noise1e-3`` episodes (0 of 20 each since). Here: 3 s of the arm's paper scenario under
    1e-3 rad and 1e-2 rad/s of noise, four episodes."""
    kwargs = {"obs_noise": (1e-3, 1e-2), "episode_seconds": 3.0}
    env = gym.make_vec("BLFScorbot-v0", 4, vectorization_mode="vector_entry_point", **kwargs)
    plant = controllers.NominalPlant.from_env(env)
    assert plant.obs_noise == (1e-3, 1e-2)
    assert controllers.NominalPlant.from_dict(plant.to_dict()) == plant
    old = {k: v for k, v in plant.to_dict().items() if k != "obs_noise"}  # a file saved before it
    assert controllers.NominalPlant.from_dict(old).obs_noise == (0.0, 0.0)
    u_max = float(env.single_action_space.high.max())
    measured = {}
    for told in (True, False):
        seen = plant if told else dataclasses.replace(plant, obs_noise=(0.0, 0.0))
        m = rollout(controllers.make("FUNNEL-CT-KF", seen), env, seed=list(range(4))).metrics
        measured[told] = (int(np.sum(m["violation_steps"] > 0)), float(np.max(m["tv_u"]) / 3.0 / u_max))
    env.close()
    assert measured[True][0] == 0 and measured[True][1] < 10.0, measured  # inside, no chattering (< 20)
    assert measured[False][0] == 4 and measured[False][1] > 20.0, measured  # told nothing: chatters out
    with pytest.raises(ValueError, match="obs_noise"):
        dataclasses.replace(plant, obs_noise=(-1.0, 0.0))


def test_delay_predictor_matches_the_delayed_plant():
    # One period of latency, exact measurements, ±30 % plants: the estimate predicted over the
    # command in flight is the state at the time the next command acts, one period after the
    # sample. Compared with the true state then, its error must be far below how far the joints
    # move in that period (what a controller that ignores the latency is wrong by).
    env = gym.make_vec(
        "BLFPendulum-v0",
        3,
        vectorization_mode="vector_entry_point",
        action_delay=1,
        reference="smooth_random",
        param_spread=0.3,
    )
    ctrl = controllers.make("FUNNEL-CT-KF", env)
    assert ctrl.estimator.delay == 1
    obs, _ = env.reset(seed=[5, 6, 7])
    predicted, now, then = [], [], []
    for k in range(800):
        if ctrl.state is not None:  # the predictor's output, on a copy of the controller's state
            ahead = ctrl.estimator.update(obs, ctrl.state.copy(), np.zeros(3, bool))
        u, _ = ctrl.predict(obs)
        sampled = env.unwrapped._core.x[:, :2].copy()
        obs, *_ = env.step(u)
        if k >= 200:  # after the estimator has converged
            predicted.append(ahead[..., 0].copy())
            now.append(sampled)
            then.append(env.unwrapped._core.x[:, :2].copy())  # the true q when u starts to act
    env.close()
    predicted, now, then = np.array(predicted), np.array(now), np.array(then)
    moved = np.sqrt(np.mean((then - now) ** 2))
    error = np.sqrt(np.mean((then - predicted) ** 2))
    assert moved > 1e-5  # the references move the joints
    assert error < 0.05 * moved


def test_disturbance_state_learns_a_constant_bias():
    # The filter alone on a double integrator with an unknown constant acceleration b and exact
    # measurements: ŵ must converge to b (the integral action the controller relies on).
    h, b = 1e-3, 3.7
    gain = kalman_gain(h, 3e3, 1e-6, None)
    x_true, x_hat = np.zeros(2), np.zeros(3)
    a = np.array([[1, h, h * h / 2], [0, 1, h], [0, 0, 1]])
    for _ in range(2000):
        x_hat = x_hat + gain[:, 0] * (x_true[0] - x_hat[0])
        x_true = np.array([x_true[0] + h * x_true[1] + 0.5 * h * h * b, x_true[1] + h * b])
        x_hat = a @ x_hat
    assert abs(x_hat[2] - b) < 1e-3 * b


def test_estimated_wrapper_contract():
    env = gym.make_vec(
        "BLFScorbot-v0", 2, vectorization_mode="vector_entry_point", action_delay=1, encoder_resolution=DELTA
    )
    ctrl = controllers.make("LQR", env, estimator="kalman")
    assert isinstance(ctrl, Estimated) and ctrl.inner.plant.action_delay == 0
    assert ctrl.estimator.delay == 1
    obs, _ = env.reset(seed=[0, 1])
    u, state = ctrl.predict(obs, None, np.ones(2, bool))
    obs, *_ = env.step(u)
    u, state = ctrl.predict(obs, state)
    snapshot = {k: v.copy() for k, v in state.arrays().items()}
    bad = obs.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        ctrl.predict(bad, state)
    for k, v in state.arrays().items():  # refused before any state moved
        np.testing.assert_array_equal(v, snapshot[k])
    # a batch of two equals each env run alone
    single = controllers.make("LQR", env, estimator="kalman")
    u_single, _ = single.predict(obs[1:2], None, np.ones(1, bool))
    u_fresh, _ = ctrl.predict(obs, None if False else state, np.array([False, True]))
    np.testing.assert_allclose(u_fresh[1], u_single[0], rtol=1e-12, atol=1e-12)
    env.close()
    with pytest.raises(ValueError, match="unknown estimator"):
        controllers.make("LQR", env, estimator="magic")


def test_estimator_refuses_bad_settings():
    plant = controllers.NominalPlant.from_env(gym.make("BLFPendulum-v0"))
    with pytest.raises(ValueError, match="disturbance_std"):
        KalmanEstimator(plant, disturbance_std=-1.0)
    with pytest.raises(ValueError, match="q_noise"):
        KalmanEstimator(dataclasses.replace(plant, action_delay=2), q_noise=np.nan)


def _numpy_estimated(ctrl, obs, state, reset):
    """:class:`Estimated`'s step with the estimator as written in numpy (``update``, the
    predicted observation, the inner law, ``advance``)."""
    x = ctrl.estimator.update(obs, state, reset)
    seen = predicted_observation(obs, x, ctrl._cols, ctrl.estimator.delay * ctrl.plant.dt)
    u, state.inner_state = ctrl.inner.predict(seen, state.inner_state, reset)
    ctrl.estimator.advance(state, u)
    return u


@pytest.mark.parametrize("env_id", nsmooth_envs.ENV_IDS)
@pytest.mark.parametrize("sensor", [{}, {"action_delay": 2, "encoder_resolution": DELTA}])
def test_the_compiled_estimator_and_funnel_law_are_the_numpy_ones(env_id, sensor):
    """``predict`` runs the estimator and the FUNNEL-CT-KF law compiled
    (controllers/estimation_loop.py); along 60 closed-loop steps of 8 envs on ±30 % plants the
    torques and the estimates equal those of the numpy estimator and law to rounding."""
    venv = gym.make_vec(env_id, 8, vectorization_mode="vector_entry_point", param_spread=0.3, **sensor)
    for name in ("LQR", "CT-FF", "FUNNEL-CT-KF"):
        extra = {} if name == "FUNNEL-CT-KF" else {"estimator": "kalman"}
        compiled, written = controllers.make(name, venv, **extra), controllers.make(name, venv, **extra)
        step = (
            written.reference_torque
            if name == "FUNNEL-CT-KF"
            else functools.partial(_numpy_estimated, written)
        )
        state, half = written.initial_state(8), 0.5 * written.plant.dt
        obs, _ = venv.reset(seed=4)
        for k in range(60):
            start = np.full(8, k == 0)
            u, now = compiled.predict(obs, episode_start=start)
            reference = step(obs, state, start | (obs[:, written._t_col] < half))
            np.testing.assert_allclose(u, reference, rtol=1e-9, atol=1e-7, err_msg=f"{name} at step {k}")
            np.testing.assert_allclose(now.x, state.x, rtol=1e-9, atol=1e-12, err_msg=f"{name} at step {k}")
            np.testing.assert_allclose(now.pending, state.pending, rtol=1e-12, atol=1e-9)
            obs, *_ = venv.step(u)
