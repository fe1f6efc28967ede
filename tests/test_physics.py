"""Physics against independent references: solve_ivp, energy, LuGre steady state, deadzone."""

import numba
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nsmooth_envs.integrate import integrate
from nsmooth_envs.nonsmooth import deadzone, deadzone_inverse, lugre_rates, lugre_steady_state
from nsmooth_envs.params import flatten, layout, unflatten
from nsmooth_envs.plants import PendulumParams, ScorbotParams, get_plant, pendulum, scorbot

PLANTS = {
    "pendulum": (pendulum, PendulumParams(), (np.pi / 3.6, np.pi / 4)),
    "scorbot": (scorbot, ScorbotParams(), (-0.08, 0.15)),
}


def _pd_torques(name: str, steps: int, dt: float) -> np.ndarray:
    """A torque sequence recorded once from a PD + gravity loop (then replayed open loop)."""
    module, params, q0 = PLANTS[name]
    p = flatten(params)
    x = np.array([[*q0, 0.0, 0.0, 0.0, 0.0]])
    torques = np.empty((steps, 2))
    kp, kd = (300.0, 40.0) if name == "pendulum" else (150.0, 15.0)
    for k in range(steps):
        t = k * dt
        yd = np.array([0.3 * np.sin(2 * np.pi * t), 0.2 * np.sin(np.pi * t)])
        u = -kp * (x[0, :2] - yd) - kd * x[0, 2:4]
        u += 25.0 * np.tanh(u / 5.0)  # push through the deadzone smoothly
        torques[k] = u
        x = integrate(name, x, u, p, dt, 1)
    return torques


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_rk4_matches_solve_ivp_over_two_seconds(name):
    module, params, q0 = PLANTS[name]
    dt, substeps = get_plant(name).dt, get_plant(name).substeps
    steps = round(2.0 / dt)
    torques = _pd_torques(name, steps, dt)
    p = flatten(params)
    x = np.array([[*q0, 0.0, 0.0, 0.0, 0.0]])
    ref = x[0].copy()
    worst = 0.0
    for k in range(steps):
        x = integrate(name, x, torques[k], p, dt, substeps)
        sol = solve_ivp(
            lambda _t, s, u=torques[k]: module.derivatives(s, u, p),
            (0.0, dt),
            ref,
            method="DOP853",
            rtol=1e-10,
            atol=1e-12,
        )
        ref = sol.y[:, -1]
        worst = max(worst, float(np.max(np.abs(x[0, :2] - ref[:2]))))
    dz = params.deadzone  # the sequence really swept each joint across its deadzone
    assert np.all(np.ptp(torques, axis=0) > np.subtract(dz.dr, dz.dl))
    assert worst < 1e-6, f"max angle error {worst:.2e} rad over 2 s"


def _finite_difference(f, q, h=1e-6):
    grads = []
    for i in range(2):
        dq = np.zeros(2)
        dq[i] = h
        grads.append((f(q + dq) - f(q - dq)) / (2 * h))
    return np.array(grads)


@pytest.mark.parametrize("q", [(0.3, -0.2), (np.pi / 3.6, np.pi / 4), (-1.0, 0.7), (0.0, 0.0)])
def test_spring_torques_are_minus_k_stretch_dp_dtheta(q):
    params = PendulumParams(b=0.0)
    q = np.asarray(q)
    dp = _finite_difference(lambda s: pendulum.spring_length(s, params), q)
    expected = -params.k * (pendulum.spring_length(q, params) - params.l) * dp
    np.testing.assert_allclose(pendulum.spring_torques(q, params), expected, atol=1e-6)
    # and the dynamics apply exactly that torque (at rest, no friction, no input)
    accel = pendulum.derivatives(np.array([*q, 0, 0, 0, 0]), np.zeros(2), params)[2:4]
    gravity = np.array(params.m) * params.g * params.r * np.sin(q)
    np.testing.assert_allclose(np.array(params.J) * accel - gravity, expected, atol=1e-6)


@pytest.mark.parametrize("v", [-3.0, -0.05, 0.02, 0.5, 4.0])
def test_lugre_reaches_stribeck_plus_viscous_at_constant_speed(v):
    f = PendulumParams().friction
    args = (f.sigma0[0], f.sigma1[0], f.Tv[0], f.vs[0], f.Ts[0], f.Tc[0])
    settle = 30.0 * f.Ts[0] / (f.sigma0[0] * abs(v))  # 30 bristle time constants
    sol = solve_ivp(
        lambda _t, z: [lugre_rates(v, z[0], *args)[0]],
        (0, settle),
        [0.0],
        method="LSODA",
        rtol=1e-10,
        atol=1e-12,
    )
    friction = lugre_rates(v, sol.y[0, -1], *args)[1]
    expected = lugre_steady_state(v, f.Tv[0], f.vs[0], f.Ts[0], f.Tc[0])
    assert abs(friction - expected) < 1e-6
    assert abs(expected) >= f.Tc[0]  # at least Coulomb friction, in the direction of motion


def test_deadzone_is_zero_inside_and_shifted_outside():
    u = np.array([-30.0, -20.0, -5.0, 0.0, 9.99, 10.0, 25.0])
    out = deadzone(u, 10.0, -20.0, 2.0, 0.5)
    np.testing.assert_allclose(out, [-5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 30.0])


@pytest.mark.parametrize("dz", [(20.0, -20.0, 1.0, 1.0), (10.0, -5.0, 2.0, 0.5)])
def test_deadzone_inverse_round_trips(dz):
    ud = np.linspace(-60, 60, 2401)
    back = deadzone(deadzone_inverse(ud, *dz), *dz)
    assert np.max(np.abs(back - ud)) <= 1.0  # the smooth inverse's residual (docs/model.md#nonsmooth)
    far = np.abs(ud) > 5.0
    np.testing.assert_allclose(back[far], ud[far], atol=1e-6)


def test_params_flatten_round_trip_and_layout():
    for cls in (PendulumParams, ScorbotParams):
        vec = flatten(cls())
        assert vec.shape == (layout(cls)["_size"],)
        assert unflatten(cls, vec) == cls()
    lay = layout(PendulumParams)
    vec = flatten(PendulumParams())
    assert vec[lay["friction.Ts"]] == 5.0 and vec[lay["deadzone.dr"] + 1] == 10.0


def test_scorbot_gravity_at_horizontal_is_about_17_nm():
    g = scorbot.gravity_torques(np.zeros(2))
    assert 16.0 < g[0] < 18.0  # docs/model.md#scorbot: ≈ 17 N·m at the shoulder with horizontal links
    # holding torque: the arm with G(q) + deadzone applied and no friction motion stays still
    x_dot = scorbot.derivatives(np.zeros(6), g + 2.0, ScorbotParams())
    np.testing.assert_allclose(x_dot[2:4], 0.0, atol=1e-9)


def _ulps(got: np.ndarray, want: np.ndarray) -> float:
    return float(np.max(np.abs(got - want) / np.spacing(np.maximum(np.abs(want), 1e-300))))


def _compiled_each(fn, xs: np.ndarray) -> np.ndarray:
    """``fn`` applied to each float of ``xs`` inside a compiled loop (the kernels' path)."""
    import numba

    @numba.njit
    def each(xs):
        out = np.empty((2, xs.shape[0]))
        for i in range(xs.shape[0]):
            value = fn(xs[i])
            if isinstance(value, tuple):
                out[0, i], out[1, i] = value
            else:
                out[0, i] = out[1, i] = value
        return out

    return each(xs)


def test_vsincos_is_within_two_ulp_of_libm_and_the_same_compiled_and_interpreted():
    from nsmooth_envs.vmath import vsincos

    rng = np.random.default_rng(0)
    xs = np.concatenate(
        [
            rng.uniform(-4, 4, 50_000),
            rng.uniform(-1e4, 1e4, 50_000),
            [0.0, np.pi / 2, -np.pi, np.pi / 4, 1e-300],
        ]
    )
    s, c = vsincos.py_func(xs)
    assert _ulps(s, np.sin(xs)) <= 2 and _ulps(c, np.cos(xs)) <= 2
    assert np.max(np.abs(s - np.sin(xs))) < 2.3e-16 and np.max(np.abs(c - np.cos(xs))) < 2.3e-16
    compiled = _compiled_each(vsincos, xs)
    assert np.array_equal(compiled[0], s) and np.array_equal(compiled[1], c)
    assert np.all(np.isnan(vsincos(np.array([np.nan, np.inf]))[0]))


def test_vexp_is_within_one_ulp_of_libm_exact_in_its_power_of_two_and_keeps_nan():
    from nsmooth_envs.vmath import pow2, vexp

    rng = np.random.default_rng(1)
    xs = np.concatenate([rng.uniform(-50, 0, 50_000), rng.uniform(-700, 700, 50_000), [0.0, -50.0]])
    e = vexp.py_func(xs)
    assert _ulps(e, np.exp(xs)) <= 1
    assert np.array_equal(_compiled_each(vexp, xs)[0], e) and np.array_equal(vexp(xs), e)
    ks = np.arange(-1022.0, 1024.0)
    exact = np.ldexp(1.0, ks.astype(int))
    assert np.array_equal(pow2(ks), exact)  # interpreted, and compiled on floats and arrays:
    assert np.array_equal(_compiled_each(pow2, ks)[0], exact)
    assert np.array_equal(numba.njit(lambda k: pow2(k))(ks), exact)
    assert np.isnan(vexp(np.nan)) and vexp(-1e9) > 0 and np.isfinite(vexp(1e9))


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_batched_integrate_equals_each_row_alone(name):
    """``integrate`` on 300 states (split across threads) gives bitwise what each state gives
    alone, with per-row parameters and torques."""
    module, params, q0 = PLANTS[name]
    rng = np.random.default_rng(3)
    n = 300
    x = np.zeros((n, 6))
    x[:, :2] = np.asarray(q0) + rng.uniform(-0.2, 0.2, (n, 2))
    x[:, 2:4] = rng.uniform(-2.0, 2.0, (n, 2))
    u = rng.uniform(-30.0, 30.0, (n, 2))
    p = np.tile(flatten(params), (n, 1)) * rng.uniform(0.9, 1.1, (n, 1))
    batch = integrate(name, x, u, p, 1e-3, 2)
    alone = np.array([integrate(name, x[k], u[k], p[k], 1e-3, 2)[0] for k in range(n)])
    assert np.array_equal(batch, alone)
    assert not np.array_equal(batch, x)
