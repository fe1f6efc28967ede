"""FUNNEL-CT-KF (controllers/funnel_ct.py, docs/controllers.md#funnel-ct-kf): its law against an
independent numpy re-implementation of the docstring's equations from docs/model.md's arm model,
its registration, its refusals, and that it holds the funnel on a short combination run."""

import math

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs  # noqa: F401  (registers the ids)
from nsmooth import controllers
from nsmooth_envs.scenarios import ENCODER_14BIT

NAME = "FUNNEL-CT-KF"


def arm_model(q):
    """docs/model.md#scorbot written out again: M(q) and G(q) of the nominal arm, (n, 2, 2), (n, 2)."""
    l1, l2, lc1, lc2, m1, m2, mp, i1, i2, ir, g = (
        0.221,
        0.221,
        0.11,
        0.11,
        2.83,
        3.24,
        0.76,
        0.021,
        0.022,
        0.2,
        9.81,
    )
    c2 = np.cos(q[:, 1])
    m11 = (
        m1 * lc1**2
        + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2)
        + mp * (l1**2 + l2**2 + 2 * l1 * l2 * c2)
        + i1
        + i2
        + ir
    )
    m12 = m2 * (lc2**2 + l1 * lc2 * c2) + mp * (l2**2 + l1 * l2 * c2) + i2
    m22 = m2 * lc2**2 + mp * l2**2 + i2 + ir
    mass = np.stack([np.stack([m11, m12], -1), np.stack([m12, np.full_like(m11, m22)], -1)], -2)
    g2 = (m2 * lc2 + mp * l2) * g * np.cos(q[:, 0] + q[:, 1])
    g1 = (m1 * lc1 + (m2 + mp) * l1) * g * np.cos(q[:, 0]) + g2
    return mass, np.stack([g1, g2], -1)


def smooth_deadzone_inverse(ud, d=2.0, eps=0.5):
    """docs/model.md#deadzone-inverse with unit slopes and break points ±d."""
    phi = 1.0 / (1.0 + np.exp(-2.0 * ud / eps))
    return (ud + d) * phi + (ud - d) * (1.0 - phi)


def test_law_matches_an_independent_implementation():
    env = gym.make("BLFScorbot-v0", action_delay=1)
    ctrl = controllers.make(NAME, env, omega=50.0, zeta=0.8, centre_rate=3.0)
    rng = np.random.default_rng(0)
    n, h = 64, env.unwrapped.dt
    names = env.unwrapped.obs_names
    obs = np.zeros((n, len(names)))
    col = {name: i for i, name in enumerate(names)}
    t = rng.uniform(0.01, 5.0, n)
    obs[:, col["t"]] = t
    for j in range(2):
        for f, scale in (
            ("yd", 0.3),
            ("yd_dot", 1.0),
            ("yd_ddot", 3.0),
            ("upper_dot", 0.1),
            ("lower_dot", 0.05),
        ):
            obs[:, col[f"{f}_{j}"]] = rng.normal(0, scale, n)
        obs[:, col[f"upper_{j}"]] = rng.uniform(0.005, 0.2, n)
        obs[:, col[f"lower_{j}"]] = -rng.uniform(0.005, 0.2, n)
    x = np.stack([rng.normal(0, 0.3, (n, 2)), rng.normal(0, 1, (n, 2)), rng.normal(0, 5, (n, 2))], -1)
    state = ctrl.initial_state(n)
    state.rho0[...] = rng.uniform(0.1, 0.9, (n, 2))
    state.aim_dot_prev[...] = rng.normal(0, 0.1, (n, 2))
    rho0, prev = state.rho0.copy(), state.aim_dot_prev.copy()
    u = ctrl.law(obs, x, state, np.zeros(n, bool))

    # the docstring's equations, again
    f = {
        k: obs[:, [col[f"{k}_0"], col[f"{k}_1"]]]
        for k in ("yd", "yd_dot", "yd_ddot", "upper", "lower", "upper_dot", "lower_dot")
    }
    lam, tau = 3.0, 1 * h
    rho = 0.5 + (rho0 - 0.5) * np.exp(-lam * t)[:, None]
    rho_dot = -lam * (rho0 - 0.5) * np.exp(-lam * t)[:, None]
    aim = f["lower"] + rho * (f["upper"] - f["lower"])
    aim_dot = f["lower_dot"] + rho * (f["upper_dot"] - f["lower_dot"]) + rho_dot * (f["upper"] - f["lower"])
    r = f["yd"] + tau * f["yd_dot"] + tau**2 / 2 * f["yd_ddot"] + aim + tau * aim_dot
    r_dot = f["yd_dot"] + tau * f["yd_ddot"] + aim_dot
    r_ddot = f["yd_ddot"] + (aim_dot - prev) / h
    a_star = r_ddot - 50.0**2 * (x[..., 0] - r) - 2 * 0.8 * 50.0 * (x[..., 1] - r_dot) - x[..., 2]
    mass, grav = arm_model(x[..., 0])
    ud = grav + np.einsum("nij,nj->ni", mass, a_star)
    ud = np.clip(ud, -40.0 + 2.0, 40.0 - 2.0)  # what the saturated actuator can apply past the deadzone
    np.testing.assert_allclose(u, smooth_deadzone_inverse(ud), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(state.aim_dot_prev, aim_dot, rtol=1e-12)


def test_registered_and_refuses():
    assert NAME in controllers.available()
    env = gym.make("BLFPendulum-v0")
    ctrl = controllers.make(NAME, env)
    obs, _ = env.reset(seed=0)
    u, state = ctrl.predict(obs)
    assert u.shape == (2,) and np.all(np.abs(u) <= 500.0)
    before = {k: v.copy() for k, v in state.arrays().items()}
    bad = obs.copy()
    bad[env.unwrapped.obs_names.index("lower_0")] = 1.0  # no funnel: lower above upper
    with pytest.raises(ValueError, match="no funnel"):
        ctrl.predict(bad, state)
    bad = obs.copy()
    bad[0] = math.inf
    with pytest.raises(ValueError, match="non-finite"):
        ctrl.predict(bad, state)
    for k, v in state.arrays().items():
        np.testing.assert_array_equal(v, before[k])
    with pytest.raises(ValueError, match="omega"):
        controllers.make(NAME, env, omega=-1.0)
    with pytest.raises(TypeError):
        controllers.make(NAME, env, kp=3.0)
    with pytest.raises(ValueError, match="no tuned gains"):
        import dataclasses

        controllers.FunnelComputedTorque(
            dataclasses.replace(controllers.NominalPlant.from_env(env), name="other")
        )


def test_aim_starts_at_the_initial_place_and_episode_start_resets_it():
    env = gym.make_vec("BLFScorbot-v0", 2, vectorization_mode="vector_entry_point")
    ctrl = controllers.make(NAME, env)
    obs, _ = env.reset(seed=[0, 1], options={"q0": np.array([[0.1, -0.05], [-0.15, 0.02]])})
    names = env.unwrapped.obs_names
    e = obs[:, [names.index("e_0"), names.index("e_1")]]
    up = obs[:, [names.index("upper_0"), names.index("upper_1")]]
    lo = obs[:, [names.index("lower_0"), names.index("lower_1")]]
    _, state = ctrl.predict(obs, None, np.ones(2, bool))
    np.testing.assert_allclose(state.rho0, np.clip((e - lo) / (up - lo), 0.1, 0.9))
    aim, _ = ctrl.aim(obs, state.rho0)
    np.testing.assert_allclose(aim, lo + state.rho0 * (up - lo))


def test_holds_a_short_combination_run():
    # Two 3 s episodes of the combination on each plant (tuning seeds): inside the funnel on every
    # step by the env's own info, torque off the bound on nearly every step.
    for env_id in ("BLFPendulum-v0", "BLFScorbot-v0"):
        env = gym.make_vec(
            env_id,
            2,
            vectorization_mode="vector_entry_point",
            action_delay=1,
            encoder_resolution=ENCODER_14BIT,
            param_spread=0.3,
            reference="smooth_random",
            episode_seconds=3.0,
        )
        ctrl = controllers.make(NAME, env)
        obs, _ = env.reset(seed=[11, 12])
        u_max = env.unwrapped._core.u_max
        at_bound = 0
        for _ in range(3000):
            u, _ = ctrl.predict(obs)
            obs, _, term, _, info = env.step(u)
            e = info["tracking_error"]
            assert np.all((info["funnel_lower"] < e) & (e < info["funnel_upper"])), env_id
            assert not term.any()
            at_bound += int(np.any(np.abs(info["commanded_torque"]) >= 0.999 * u_max))
        assert at_bound < 300
        env.close()


def test_defaults_are_the_tuning_result():
    import json
    from pathlib import Path

    from nsmooth.controllers.funnel_ct import FUNNEL_CT_GAINS

    for plant in ("pendulum", "scorbot"):
        path = Path(__file__).parents[1] / "results" / "tuning" / plant / f"{NAME}.json"
        best = json.loads(path.read_text())["best"]["params"]
        for key, value in FUNNEL_CT_GAINS[plant].items():
            assert value == pytest.approx(best[key], rel=1e-3), (plant, key)
