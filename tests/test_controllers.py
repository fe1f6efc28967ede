"""The paper's controllers: protocol, numerical safety, persistence, and the issue's claims.

The claims are pinned on the paper scenarios at the env's default dt; a 10 s pendulum episode
costs well under a second, so the zero-violation claims run full length here.
``benchmarks/controller_claims.py`` prints the full-length numbers for the closing note.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs
from nsmooth import controllers
from nsmooth.controllers.approximators import (
    EchoStateReservoir,
    ReceptiveFields,
    adapt_weights,
    rbf_features,
    readout,
    reservoir_step,
)
from nsmooth_envs.evaluation import rollout

BLF = ("BLF-CESN-WO", "BLF-CESN-WF", "BLF-CESN-WDF")
QLF = ("QLF-CMAC-WO", "QLF-CESN-WO", "QLF-CESN-WF", "QLF-CESN-WDF")


def run(
    env_id: str,
    name: str,
    n: int = 1,
    seconds: float | None = None,
    seed: int = 0,
    options: dict | None = None,
    env_kwargs: dict | None = None,
    **overrides,
) -> dict:
    """Closed loop of ``n`` envs; per-env violation steps, first exit, failures, error traces."""
    env = gym.make_vec(env_id, n, **(env_kwargs or {}))
    ctrl = controllers.make(name, env, **overrides)
    obs, _ = env.reset(seed=seed, options=options)
    steps = env.unwrapped.episode_steps if seconds is None else round(seconds / env.unwrapped.dt)
    violations = np.zeros(n, int)
    failed = np.zeros(n, bool)
    errors, actions = [], []
    for _ in range(steps):
        action, _ = ctrl.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        violations += info["violation"].any(axis=1)
        failed |= terminated
        errors.append(info["tracking_error"])
        actions.append(action)
        if (terminated | truncated).any():
            break
    return {"violations": violations, "failed": failed, "e": np.array(errors), "u": np.array(actions)}


# ---- the claims -------------------------------------------------------------------------


@pytest.mark.parametrize("name", BLF)
def test_blf_variants_never_leave_the_funnel_on_the_paper_scenarios(env_id, name):
    r = run(env_id, name)
    assert len(r["e"]) == 10_000 and not r["failed"][0]
    assert r["violations"][0] == 0


@pytest.mark.parametrize("name", QLF)
def test_qlf_variants_leave_the_pendulum_funnel(name):
    r = run("BLFPendulum-v0", name, seconds=2.0)
    assert r["violations"][0] > 0


def test_cesn_tracks_better_than_cmac_under_qlf():
    """Table I: RMS error of QLF-CESN-WO below QLF-CMAC-WO (pendulum, whole run and after 2 s)."""
    cesn, cmac = run("BLFPendulum-v0", "QLF-CESN-WO"), run("BLFPendulum-v0", "QLF-CMAC-WO")
    rms = [np.sqrt(np.mean(r["e"][:, 0] ** 2, axis=0)) for r in (cesn, cmac)]
    late = [np.sqrt(np.mean(r["e"][2000:, 0] ** 2, axis=0)) for r in (cesn, cmac)]
    assert np.all(rms[0] < rms[1]) and np.all(late[0] < late[1])


def test_half_sample_prediction_is_what_holds_the_funnel_at_1ms():
    """docs/paper.md#a11: the plain sampled law leaves the pendulum funnel at 1 ms; the default
    discretisation holds it at 1 ms and still at 2 ms (and leaves at 3 ms: the slowest rate)."""
    plain = run("BLFPendulum-v0", "BLF-CESN-WO", prediction=0.0)
    assert plain["violations"][0] > 0
    for dt in (1e-3, 2e-3):
        held = run("BLFPendulum-v0", "BLF-CESN-WO", env_kwargs={"dt": dt})
        assert held["violations"][0] == 0 and len(held["e"]) == round(10 / dt)
    assert run("BLFPendulum-v0", "BLF-CESN-WO", env_kwargs={"dt": 3e-3})["violations"][0] > 0


def test_projecting_rho1_is_what_stops_the_arm_chattering():
    """The paper's unbounded ρ̂1 makes the arm's 1 kHz torque a ±40 N·m relay; projected, it is
    smooth (module docstring of controllers.dsc). Both hold the funnel."""
    u_max = 40.0
    for rho1_max, most in ((math.inf, None), (1.0, 0.01)):
        r = run("BLFScorbot-v0", "BLF-CESN-WO", seconds=5.0, rho1_max=rho1_max)
        saturated = np.mean(np.abs(r["u"]) >= u_max, axis=0).max()
        assert r["violations"][0] == 0
        if most is None:
            assert saturated > 0.3
        else:
            assert saturated < most


def _random_initial_errors(env_id: str, n: int, seed: int = 0) -> np.ndarray:
    psi0 = np.asarray(gym.make(env_id).unwrapped.funnel.psi0, float)
    return np.random.default_rng(seed).uniform(-0.9, 0.9, (n, 2)) * psi0  # yd(0) = 0


@pytest.mark.parametrize("name", BLF)
def test_randomized_plants_and_initial_errors_do_not_diverge(env_id, name):
    """±20 % plants, random e(0) inside the funnel: no failure, finite torques; the pendulum
    (and the arm with gravity compensation) stays inside the funnel."""
    n = 16
    options = {"param_spread": 0.2, "q0": _random_initial_errors(env_id, n)}
    r = run(env_id, name, n=n, seconds=2.0, options=options)
    assert not r["failed"].any() and np.all(np.isfinite(r["u"]))
    if env_id == "BLFPendulum-v0":
        assert r["violations"].sum() == 0
    else:
        held = run(env_id, name, n=n, seconds=2.0, options=options, gravity_compensation=True)
        violating = [(x["violations"] > 0).sum() for x in (held, r)]
        assert violating[0] <= 1 and violating[0] < violating[1]  # the paper design needs it here


# ---- an independent implementation of docs/model.md#dsc ---------------------------------------------------


def _reference_law(obs_seq, names, cfg, plant, reservoirs=None):
    """docs/model.md#dsc written out in numpy for one env, one sample at a time (no compensators); the
    CESN path uses the reservoirs' weights but its own update."""
    h, (j1, j2) = plant.dt, plant.inertia
    J = (j1, j2)
    gains = cfg.gains
    nc = cfg.n_blocks
    ranges = cfg.input_ranges or controllers.dsc.INPUT_RANGES[plant.name]
    c1 = np.linspace(-ranges[0], ranges[0], nc)
    c2 = np.linspace(-ranges[1], ranges[1], nc)
    w1_, w2_ = 2 * ranges[0] / (nc - 1), 2 * ranges[1] / (nc - 1)
    n_w = nc if reservoirs is None else cfg.reservoir_size
    W = np.zeros((2, 2, n_w))
    X = np.zeros((2, 2, cfg.reservoir_size))
    Y = np.zeros((2, 2))
    rho = np.zeros((2, 2))
    z2 = np.zeros(2)
    v_prev = None
    out = []
    col = {name: k for k, name in enumerate(names)}
    for k, o in enumerate(obs_seq):
        u = np.zeros(2)
        for i in range(2):

            def g(f, o=o, i=i):
                return o[col[f"{f}_{i}"]]

            x1, x2 = g("q"), g("qdot")
            a_hat = 0.0 if k == 0 else (x2 - v_prev[i]) / h
            tau = cfg.prediction * h
            x1p, x2p = x1 + tau * x2 + tau**2 / 2 * a_hat, x2 + tau * a_hat
            yd = g("yd") + tau * g("yd_dot") + tau**2 / 2 * g("yd_ddot")
            yd_dot = g("yd_dot") + tau * g("yd_ddot")
            e = x1p - yd
            eta = (g("upper") + tau * g("upper_dot")) if e >= 0 else (g("lower") + tau * g("lower_dot"))
            eta_dot = g("upper_dot") if e >= 0 else g("lower_dot")
            theta1 = np.exp(-(((x1p - c1) / w1_) ** 2))
            theta2 = np.exp(-(((x1p - c1) / w1_) ** 2) - ((x2p - c2) / w2_) ** 2)
            chis = []
            for s, th in enumerate((theta1, theta2)):
                if reservoirs is None:
                    chi = th
                else:
                    wt = reservoirs[2 * i + s].weights
                    X[i, s] = (1 - cfg.leak) * X[i, s] + np.tanh(
                        wt.w_in @ th + wt.w_d @ X[i, s] + wt.w_fb * Y[i, s] + wt.bias
                    )
                    chi = X[i, s].copy()
                Y[i, s] = W[i, s] @ chi
                chis.append(chi)
            if cfg.lyapunov == "BLF":
                xi = min(e / eta, cfg.xi_max)
                F1 = xi / ((1 - xi**2) ** 2 * eta)
                r1 = xi / (xi + gains.kappa1[i])
                alpha1 = (
                    -gains.c1[i] * xi * eta - Y[i, 0] - rho[i, 0] * np.sign(e) * r1 + xi * eta_dot + yd_dot
                )
                drive1 = abs(F1) * r1
            else:
                F1 = e
                alpha1 = -gains.c1[i] * e - Y[i, 0] - rho[i, 0] * e / (abs(e) + gains.kappa1[i]) + yd_dot
                drive1 = e**2 / (abs(e) + gains.kappa1[i])
            if k == 0:
                z2[i] = alpha1
            z2_dot = (alpha1 - z2[i]) / gains.Ts
            S2 = x2p - z2[i]
            ud = J[i] * (
                -gains.c2[i] * S2 - Y[i, 1] - rho[i, 1] * S2 / (abs(S2) + gains.kappa2[i]) - F1 + z2_dot
            )
            u[i] = np.clip(ud, -plant.torque_limit, plant.torque_limit)
            z2_next = alpha1 + (z2[i] - alpha1) * math.exp(-h / gains.Ts)
            if abs(ud) >= plant.torque_limit or (cfg.lyapunov == "BLF" and e / eta >= cfg.xi_max):
                z2[i] = z2_next  # adaptation frozen (freeze_adaptation)
                continue
            # semi-implicit leaky laws and the exact filter update (controllers.dsc docstring)
            hg1, hg2 = h * gains.gamma1[i], h * gains.gamma2[i]
            W[i, 0] = (W[i, 0] + hg1 * F1 * chis[0]) / (1 + hg1 * gains.kw1[i])
            W[i, 1] = (W[i, 1] + hg2 * S2 * chis[1]) / (1 + hg2 * gains.kw2[i])
            rho[i, 0] = np.clip(
                (rho[i, 0] + h * gains.gamma_rho1[i] * drive1)
                / (1 + h * gains.gamma_rho1[i] * gains.k_rho1[i]),
                0.0,
                cfg.rho1_max,
            )
            rho[i, 1] = np.clip(
                (rho[i, 1] + h * gains.gamma_rho2[i] * S2**2 / (abs(S2) + gains.kappa2[i]))
                / (1 + h * gains.gamma_rho2[i] * gains.k_rho2[i]),
                0.0,
                cfg.rho2_max,
            )
            z2[i] = z2_next
        v_prev = o[[col["qdot_0"], col["qdot_1"]]]
        out.append(u)
    return np.array(out)


@pytest.mark.parametrize("name", ["QLF-CMAC-WO", "BLF-CESN-WO", "QLF-CESN-WO"])
def test_compiled_law_matches_an_independent_numpy_implementation(env_id, name):
    env = gym.make(env_id)
    ctrl = controllers.make(name, env)
    obs, _ = env.reset(seed=0)
    observations, actions = [], []
    for _ in range(300):
        action, _ = ctrl.predict(obs)
        observations.append(obs)
        actions.append(action)
        obs, *_ = env.step(action)
    cfg = ctrl.config
    reservoirs = (
        None
        if "CMAC" in name
        else [
            EchoStateReservoir(
                cfg.n_blocks, cfg.reservoir_size, cfg.leak, cfg.wd_scale, seed=[cfg.reservoir_seed, i, s]
            )
            for i in range(2)
            for s in range(2)
        ]
    )
    expected = _reference_law(observations, env.unwrapped.obs_names, ctrl.config, ctrl.plant, reservoirs)
    np.testing.assert_allclose(np.array(actions), expected, rtol=1e-9, atol=1e-9)


def test_kernel_constants_are_read_back_by_name():
    """The kernel's per-joint constants are one flattened JointConstants per joint, read by name:
    every field comes back as the gain, plant or config value it was made from."""
    from nsmooth.controllers.dsc.config import joint_constants
    from nsmooth.controllers.dsc.law import load_constants

    env = gym.make("BLFScorbot-v0")
    ctrl = controllers.make("BLF-CESN-WDF", env, rho2_max=7.0)
    cfg, plant = ctrl.config, ctrl.plant
    fr, dz = plant.params.friction, plant.params.deadzone
    g = joint_constants(cfg, plant)
    for i in range(2):
        k = load_constants(g, i)
        gains = cfg.gains
        assert (k.c1, k.c2, k.kappa2, k.Ts) == (gains.c1[i], gains.c2[i], gains.kappa2[i], gains.Ts)
        assert (k.inertia, k.torque_limit) == (plant.inertia[i], plant.torque_limit)
        assert (k.dr, k.dl, k.stribeck_velocity) == (dz.dr[i], dz.dl[i], fr.vs[i])
        assert (k.rho1_max, k.rho2_max, k.xi_max, k.prediction) == (cfg.rho1_max, 7.0, cfg.xi_max, 0.5)
        assert k.theta0 == (fr.Tc[i], fr.Ts[i] - fr.Tc[i], fr.Tv[i])


def test_blf_step_one_evaluates_the_barrier_below_its_pole():
    """Inside the funnel F1 = ξ/((1 − ξ²)² η) [A7]; at or past the bound ξ is clamped at xi_max,
    so F1 and α1 stay finite and equal to their values at the clamp [A8]."""
    from nsmooth.controllers.dsc.config import joint_constants
    from nsmooth.controllers.dsc.law import Sample, blf_step_one, load_constants

    ctrl = controllers.make("BLF-CESN-WO", gym.make("BLFPendulum-v0"))
    k = load_constants(joint_constants(ctrl.config, ctrl.plant), 0)
    eta = 0.1
    inside = blf_step_one(Sample(0.0, 0.0, 0.0, 0.05, eta, 0.0), 0.0, 0.0, k, True)
    assert inside.xi == 0.5 and inside.f1 == pytest.approx(0.5 / ((1 - 0.25) ** 2 * eta))
    at_clamp, past = (
        blf_step_one(Sample(0.0, 0.0, 0.0, xi * eta, eta, 0.0), 0.0, 0.0, k, True) for xi in (k.xi_max, 3.0)
    )
    assert past.xi == pytest.approx(3.0) and math.isfinite(past.f1)
    assert (past.f1, past.alpha1) == pytest.approx((at_clamp.f1, at_clamp.alpha1))


# ---- approximators ------------------------------------------------------------------------------


def test_receptive_fields_are_products_of_gaussians_over_the_range():
    fields = ReceptiveFields((1.0, 4.0), n_blocks=8)
    x = np.array([[0.3, -1.0], [-2.0, 5.0]])
    theta = np.empty((2, 8))
    for b in range(2):
        rbf_features(x[b], 2, fields.centres, fields.widths, theta[b])
    centres = [np.linspace(-1, 1, 8), np.linspace(-4, 4, 8)]
    widths = [2 / 7, 8 / 7]
    expected = np.exp(-(((x[:, :1] - centres[0]) / widths[0]) ** 2)) * np.exp(
        -(((x[:, 1:] - centres[1]) / widths[1]) ** 2)
    )
    np.testing.assert_allclose(theta, expected, rtol=1e-12, atol=2e-22)  # exp floored at e^-50
    assert theta[0].max() > 0.1 and theta[1].max() < 1e-20


def test_reservoir_has_the_echo_state_property():
    """Two different initial states driven by the same inputs forget where they started."""
    res = EchoStateReservoir(8, size=20, leak=0.7, seed=3)
    assert res.contraction < 1.0
    w = res.weights
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (2, 20))
    scratch = np.empty(20)
    for _ in range(200):
        theta = rng.uniform(0, 1, 8)
        for j in range(2):
            reservoir_step(x[j], theta, 0.0, w.w_in_t, w.w_d_t, w.w_fb, w.bias, res.leak, scratch)
    assert np.abs(x[0] - x[1]).max() < 1e-12
    with pytest.raises(ValueError, match="echo-state"):
        EchoStateReservoir(8, wd_scale=1.2)


def test_reservoir_weights_come_from_the_seed():
    a, b, c = (EchoStateReservoir(8, seed=s).weights for s in (1, 1, 2))
    assert np.array_equal(a.w_d, b.w_d) and not np.array_equal(a.w_d, c.w_d)


def test_cesn_and_cmac_learn_a_static_map_with_the_adaptive_law():
    """Driven by the approximation error, both readouts reduce it (the online law converges):
    the CMAC reads ``y = ŴᵀΘ``, the CESN ``y = ŴᵀX`` of the reservoir fed with Θ and its last y."""
    fields = ReceptiveFields((1.0,), n_blocks=8)
    res = EchoStateReservoir(8, seed=0)
    w_res = res.weights
    for cesn in (False, True):
        theta, state, scratch = np.empty(8), np.zeros(res.size), np.empty(res.size)
        w, y = np.zeros(res.size if cesn else 8), 0.0
        errors, scale = [], []
        for k in range(6000):
            x = np.array([np.sin(0.01 * k)])
            rbf_features(x, 1, fields.centres, fields.widths, theta)
            if cesn:
                reservoir_step(
                    state, theta, y, w_res.w_in_t, w_res.w_d_t, w_res.w_fb, w_res.bias, res.leak, scratch
                )
            chi = state.copy() if cesn else theta.copy()
            y = readout(w, chi)
            err = np.sin(2 * x[0]) - y
            errors.append(abs(err))
            scale.append(abs(np.sin(2 * x[0])))
            adapt_weights(w, chi, err, 20.0, 1e-4, 1e-3)
        assert np.mean(errors[-1000:]) < 0.2 * np.mean(scale[-1000:])  # vs. no approximator


# ---- the policy protocol ------------------------------------------------------------------------


def test_available_lists_the_seven_variants_and_the_baselines():
    names = controllers.available()
    assert names[:7] == [*QLF, *BLF] and {"PID", "CT-PD"} <= set(names)
    env = gym.make("BLFPendulum-v0")
    with pytest.raises(ValueError, match="available: QLF-CMAC-WO"):
        controllers.make("BLF-MAGIC", env)
    with pytest.raises(TypeError, match="unknown override"):
        controllers.make("BLF-CESN-WO", env, c3=1.0)


@pytest.mark.parametrize(
    "overrides",
    [
        {"Ts": 0.0},
        {"Ts": -0.01},
        {"c1": (-1.0, 5.0)},
        {"kappa2": 0.0},
        {"gamma2": -1.0},
        {"xi_max": 1.0},
        {"rho1_max": 0.0},
        {"c2": float("nan")},
    ],
)
def test_gains_that_break_an_assumption_are_rejected(overrides):
    with pytest.raises(ValueError):
        controllers.make("BLF-CESN-WO", gym.make("BLFPendulum-v0"), **overrides)


def test_paper_gains_are_the_defaults():
    env = gym.make("BLFScorbot-v0")
    blf, qlf = controllers.make("BLF-CESN-WO", env), controllers.make("QLF-CESN-WO", env)
    assert blf.config.gains.c1 == (1.0, 0.5) and blf.config.gains.Ts == 0.002
    assert qlf.config.gains.c1 == (100.0, 50.0) and qlf.config.gains.c2 == (5.0, 5.0)
    pend = controllers.make("BLF-CESN-WDF", gym.make("BLFPendulum-v0"))
    assert pend.config.gains.c2 == (10.0, 10.0) and pend.config.deadzone_compensation


def test_a_plant_without_paper_gains_or_default_gains_is_refused_by_name():
    import dataclasses

    plant = dataclasses.replace(controllers.NominalPlant.from_env(gym.make("BLFPendulum-v0")), name="arm9")
    with pytest.raises(ValueError, match="no paper gains for plant 'arm9'; known: pendulum, scorbot"):
        controllers.make("BLF-CESN-WO", plant)
    with pytest.raises(ValueError, match="no CMAC input ranges for plant 'arm9'"):
        controllers.DSC(controllers.DSCConfig(), plant)
    with pytest.raises(ValueError, match="no default gains of PD for plant 'arm9'"):
        controllers.make("PD", plant)
    assert controllers.make("PD", plant, kp=1.0, kd=1.0).kp[0] == 1.0  # nothing left to a default


@pytest.mark.parametrize("name", ["BLF-CESN-WDF", "QLF-CMAC-WO", "PID", "CT-PD"])
def test_batched_rows_equal_single_env_controllers(name):
    """Env k of a batch gets bitwise the action a controller of its own would give, at n = 3 and
    at n = 300 (split across threads)."""
    for n in (3, 300):
        venv = gym.make_vec("BLFPendulum-v0", n)
        options = {"q0": _random_initial_errors("BLFPendulum-v0", n, seed=1)}
        obs, _ = venv.reset(seed=0, options=options)
        batch = controllers.make(name, venv)
        singles = [controllers.make(name, venv) for _ in (0, n - 1)]
        for _ in range(50):
            action, _ = batch.predict(obs)
            for ctrl, k in zip(singles, (0, n - 1), strict=True):
                single, _ = ctrl.predict(obs[k])
                assert np.array_equal(single, action[k])
            obs, *_ = venv.step(action)


def test_episode_start_resets_only_that_env():
    venv = gym.make_vec("BLFPendulum-v0", 2)
    obs, _ = venv.reset(seed=0)
    ctrl = controllers.make("BLF-CESN-WO", venv)
    state = None
    for _ in range(30):
        action, state = ctrl.predict(obs, state)
        obs, *_ = venv.step(action)
    fresh = controllers.make("BLF-CESN-WO", venv)
    fresh_action, _ = fresh.predict(obs[1:])
    kept = state.copy()
    action, state = ctrl.predict(obs, state, episode_start=np.array([False, True]))
    assert np.array_equal(action[1], fresh_action[0])
    continued, _ = controllers.make("BLF-CESN-WO", venv).predict(obs[:1])
    assert not np.array_equal(action[0], continued[0])  # env 0 kept its adapted state
    assert not np.array_equal(kept.w[0], np.zeros_like(kept.w[0]))


def test_a_new_episode_restarts_the_controller_even_without_episode_start():
    env = gym.make("BLFPendulum-v0")
    ctrl = controllers.make("BLF-CESN-WO", env)
    obs0, _ = env.reset(seed=0)
    first, _ = ctrl.predict(obs0)
    obs = obs0
    for _ in range(20):
        obs, *_ = env.step(ctrl.predict(obs)[0])
    again, _ = env.reset(seed=0)
    assert np.array_equal(ctrl.predict(again)[0], first)


def test_evaluate_policy_runs_a_controller_unchanged():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    vec = make_vec_env("BLFPendulum-v0", n_envs=2, env_kwargs={"episode_seconds": 0.3})
    ctrl = controllers.make("BLF-CESN-WO", vec)
    rewards, lengths = evaluate_policy(ctrl, vec, n_eval_episodes=4, return_episode_rewards=True)
    assert lengths == [300] * 4
    assert np.all(np.isfinite(rewards)) and min(rewards) > 0  # inside the funnel: positive reward


def test_controller_reads_observations_only_and_works_at_any_dt():
    env = gym.make("BLFPendulum-v0", dt=2e-4)
    ctrl = controllers.make("BLF-CESN-WO", env)
    assert ctrl.plant.dt == 2e-4
    with pytest.raises(ValueError, match="observation must be"):
        ctrl.predict(np.zeros(5))


def test_signals_are_exposed_for_plotting():
    env = gym.make("BLFPendulum-v0")
    ctrl = controllers.make("BLF-CESN-WO", env)
    obs, info = env.reset(seed=0)
    for _ in range(5):
        action, _ = ctrl.predict(obs)
        obs, _, _, _, info = env.step(action)
    signals = ctrl.signals()
    assert set(controllers.SIGNALS) == set(signals) and signals["xi"].shape == (1, 2)
    assert 0 < signals["xi"][0, 0] < 1 and signals["rho1"][0, 0] > 0 and signals["W2_norm"][0, 0] > 0
    np.testing.assert_allclose(signals["u"][0], action)
    state = ctrl.state  # the signals are the state the call left
    for s in range(2):
        np.testing.assert_allclose(signals[f"W{s + 1}_norm"], np.linalg.norm(state.w[:, :, s], axis=-1))
        np.testing.assert_array_equal(signals[f"rho{s + 1}"], state.rho[:, :, s])


# ---- numerical safety and persistence -----------------------------------------------------------


def test_nonfinite_observation_and_state_raise_naming_the_variable():
    env = gym.make("BLFPendulum-v0")
    ctrl = controllers.make("BLF-CESN-WO", env)
    obs, _ = env.reset(seed=0)
    bad = obs.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="non-finite observation"):
        ctrl.predict(bad)
    _, state = ctrl.predict(obs)
    state.w[0, 0, 1, 3] = np.inf
    obs, *_ = env.step(np.zeros(2))
    with pytest.raises(FloatingPointError, match="W_hat"):
        ctrl.predict(obs, state)


def test_safe_mode_outputs_zero_torque_and_flags_the_fault():
    env = gym.make("BLFPendulum-v0")
    ctrl = controllers.make("BLF-CESN-WO", env, safe_mode=True)
    obs, _ = env.reset(seed=0)
    _, state = ctrl.predict(obs)
    state.rho[0, 1, 0] = np.nan
    obs, *_ = env.step(np.zeros(2))
    action, state = ctrl.predict(obs, state)
    assert np.array_equal(action, np.zeros(2)) and controllers.dsc.FAULTS[state.fault[0]] == "rho_hat"
    obs, *_ = env.step(action)
    action, state = ctrl.predict(obs, state)  # restarted: finite again
    assert np.all(np.isfinite(action)) and state.fault[0] == 0


@pytest.mark.parametrize("name", ["BLF-CESN-WDF", "PID"])
def test_save_and_load_resume_a_run_exactly(tmp_path, name):
    env = gym.make("BLFScorbot-v0")
    ctrl = controllers.make(name, env)
    obs, _ = env.reset(seed=0)
    for _ in range(100):
        obs, *_ = env.step(ctrl.predict(obs)[0])
    path = ctrl.save(tmp_path / "ctrl")
    clone = controllers.load(path)
    assert clone.name == name and clone.plant.dt == ctrl.plant.dt
    for _ in range(50):
        action, _ = ctrl.predict(obs)
        assert np.array_equal(clone.predict(obs)[0], action)
        obs, *_ = env.step(action)


def test_pid_integral_resets_with_the_episode():
    env = gym.make("BLFPendulum-v0")
    pid = controllers.make("PID", env)
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        obs, *_ = env.step(pid.predict(obs)[0])
    assert np.all(pid.state.integral != 0)
    obs, _ = env.reset(seed=0)
    pid.predict(obs)
    np.testing.assert_allclose(pid.state.integral, (obs[[5, 16]] * env.unwrapped.dt)[None])
    with pytest.raises(ValueError, match="gain ki"):
        controllers.make("PID", env, ki=-1.0)


def test_friction_model_at_nominal_parameters_matches_lugre_steady_state():
    from nsmooth.controllers.compensation import friction_feedforward, friction_regressor
    from nsmooth_envs.nonsmooth import lugre_steady_state

    fr = gym.make("BLFPendulum-v0").unwrapped.nominal_params.friction
    theta = np.array([fr.Tc[0], fr.Ts[0] - fr.Tc[0], fr.Tv[0]])
    phi = np.empty(3)
    for v in (-3.0, -0.2, -0.05, 0.05, 0.2, 3.0):  # |v| >> εv = 0.01 rad/s
        friction_regressor(v, 0.01, fr.vs[0], phi)
        expected = lugre_steady_state(v, fr.Tv[0], fr.vs[0], fr.Ts[0], fr.Tc[0])
        assert friction_feedforward(theta, phi) == pytest.approx(expected, rel=1e-3)


@pytest.mark.parametrize("env_id", list(nsmooth_envs.ENV_IDS))
def test_friction_estimates_start_from_the_nominal_model_and_restart_with_the_episode(env_id):
    """θ̂(0) = [Tc, Ts − Tc, Tv] of the nominal plant (docs/paper.md#a14) at the first step and again
    after an episode start: one adaptation step moves it by O(h Γf), far less than its size."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    fr = env.unwrapped.nominal_params.friction
    nominal = np.array([[fr.Tc[i], fr.Ts[i] - fr.Tc[i], fr.Tv[i]] for i in range(2)])
    ctrl = controllers.make("BLF-CESN-WF", env)
    _, state = ctrl.predict(obs)
    np.testing.assert_allclose(state.theta[0], nominal, rtol=1e-2)
    for _ in range(300):
        obs, *_ = env.step(ctrl.predict(obs, state)[0])
    assert not np.allclose(state.theta[0], nominal, rtol=1e-2)  # it adapted
    _, state = ctrl.predict(obs, state, episode_start=np.array([True]))
    np.testing.assert_allclose(state.theta[0], nominal, rtol=1e-2)


@pytest.mark.parametrize("env_id", list(nsmooth_envs.ENV_IDS))
@pytest.mark.parametrize("name", ["BLF-CESN-WO", "BLF-CESN-WDF"])
def test_blf_compensates_a_known_actuation_delay_and_holds_the_funnel(env_id, name):
    """docs/paper.md#a16: the controller knows the delay (NominalPlant.from_env) and looks ahead over it."""
    env = gym.make(env_id, action_delay=1)
    ctrl = controllers.make(name, env)
    assert ctrl.plant.action_delay == 1
    assert rollout(ctrl, env, seed=0).metrics["violation_steps"][0] == 0


def test_without_delay_compensation_the_pendulum_leaves_the_funnel():
    env = gym.make("BLFPendulum-v0", action_delay=1)
    metrics = rollout(controllers.make("BLF-CESN-WO", env, compensate_delay=False), env, seed=0).metrics
    assert metrics["violation_steps"][0] > 1000 and metrics["max_xi"][0].max() > 100


def _one_step_in(n):
    """``n`` pendulums one step into an episode under BLF-CESN-WO: the env, the controller, the
    observation, its state and a copy of the state's arrays (to compare after a refused call)."""
    env = gym.make_vec("BLFPendulum-v0", n)
    ctrl = controllers.make("BLF-CESN-WO", env)
    obs, _ = env.reset(seed=0)
    _, state = ctrl.predict(obs)
    obs, *_ = env.step(ctrl.predict(obs, state)[0])
    return env, ctrl, obs, state, {k: v.copy() for k, v in state.arrays().items()}


@pytest.mark.parametrize("n", [4, 300])
def test_a_predict_that_raises_changes_no_envs_state(n):
    """A retry after a refused call gives what the call would have given (issue: torques 0.32 N·m off)."""
    env, ctrl, obs, state, before = _one_step_in(n)
    bad = obs.copy()
    bad[n - 1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite observation"):
        ctrl.predict(bad, state)
    for key in ("w", "x", "y", "rho", "z2", "v_prev", "theta", "started"):
        np.testing.assert_array_equal(getattr(state, key), before[key], err_msg=key)


def test_another_controllers_state_is_refused_even_for_the_same_batch():
    env = gym.make("BLFPendulum-v0")
    obs, _ = env.reset(seed=0)
    _, cesn_state = controllers.make("BLF-CESN-WO", env).predict(obs)
    cmac = controllers.make("QLF-CMAC-WO", env)
    with pytest.raises(ValueError, match="not this controller's state"):
        cmac.predict(obs, cesn_state)
    assert cmac.predict(obs, cmac.initial_state(1))[0].shape == (2,)  # made by hand: its shapes decide


@pytest.mark.parametrize(
    "field, value", [("upper_1", -0.01), ("lower_0", 0.02), ("upper_0", 0.0), ("lower_1", np.inf)]
)
def test_a_bad_funnel_row_in_a_split_batch_raises_and_changes_no_envs_state(monkeypatch, field, value):
    """The pre-check of a batch split across threads is the kernel's own: a funnel that is not
    one (not lower < 0 < upper) in the last range refuses the call before the first range moves."""
    from nsmooth_envs.compiled import splits

    monkeypatch.setenv("NSMOOTH_NUM_THREADS", "2")
    n = 300
    assert splits(n)
    env, ctrl, obs, state, before = _one_step_in(n)
    bad = obs.copy()
    bad[n - 1, env.unwrapped.obs_names.index(field)] = value
    with pytest.raises(ValueError, match=rf"not lower < 0 < upper\) in env\(s\) \[{n - 1}\]"):
        ctrl.predict(bad, state)
    for key in ("w", "x", "y", "rho", "z2", "v_prev", "theta", "started", "signals", "fault"):
        assert before[key].tobytes() == getattr(state, key).tobytes(), key  # a refused call moves nothing
    good, _ = ctrl.predict(obs, state)  # the retry gives what the call would have given
    assert np.all(np.isfinite(good))
