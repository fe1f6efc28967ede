"""Fuzzing the envs' boundary: every call with random shapes, dtypes and values either returns
finite results or raises ValueError / TypeError, and a refused call changes nothing."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from nsmooth_envs import TrackingEnv, TrackingVectorEnv

_SETTINGS = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
_DTYPES = st.sampled_from([np.float64, np.float32, np.float16, np.int64, np.int8, np.complex128, np.bool_])
_SHAPES = st.sampled_from([(), (2,), (1, 2), (2, 1), (3,), (3, 2), (2, 3), (6,), (3, 2, 1)])
_VALUES = st.floats(allow_nan=True, allow_infinity=True, width=64)


def _floats_of(dtype) -> st.SearchStrategy[float]:
    """Every value of the float ``dtype`` (NaN, infinities and subnormals included) and only
    those: a float64 draw that does not fit a float32 array is an error of hypothesis's, not a
    test of the env."""
    return st.floats(allow_nan=True, allow_infinity=True, width=np.finfo(dtype).bits)


def _arrays(draw, shape, dtype):
    kind = np.dtype(dtype).kind
    if kind == "b":
        return draw(hnp.arrays(dtype, shape))
    if kind == "c":
        return draw(hnp.arrays(dtype, shape, elements=st.complex_numbers(max_magnitude=1e3)))
    elements = _floats_of(dtype) if kind == "f" else st.integers(-100, 100)
    return draw(hnp.arrays(dtype, shape, elements=elements))


def _snapshot(env) -> tuple:
    core = env.unwrapped._core
    return (
        core.x.copy(),
        core.steps.copy(),
        core.p.copy(),
        core.ref.copy(),
        core.branch.copy(),
        core.noise_pos.copy(),
        [r.bit_generator.state for r in core.rngs],
        core.reference,
    )


def _same(a: tuple, b: tuple) -> bool:
    arrays_equal = all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a[:6], b[:6], strict=True))
    return arrays_equal and a[6] == b[6] and a[7] is b[7]


def _finite_results(result) -> bool:
    obs, reward, terminated, truncated, info = result
    numbers = [np.asarray(obs), np.asarray(reward)] + [np.asarray(info[k]) for k in ("xi", "tracking_error")]
    return all(np.all(np.isfinite(x)) for x in numbers)


@pytest.fixture(scope="module")
def envs():
    return {"single": TrackingEnv(obs_noise=1e-4), "vector": TrackingVectorEnv(3, obs_noise=1e-4)}


@_SETTINGS
@given(data=st.data(), which=st.sampled_from(["single", "vector"]))
def test_step_returns_finite_results_or_refuses_and_changes_nothing(envs, data, which):
    env = envs[which]
    env.reset(seed=0)
    action = _arrays(data.draw, data.draw(_SHAPES), data.draw(_DTYPES))
    before = _snapshot(env)
    try:
        result = env.step(action)
    except (ValueError, TypeError):
        assert _same(before, _snapshot(env))
        return
    assert _finite_results(result)


_OPTION_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
    st.lists(st.floats(-4, 4), max_size=4),
    st.none(),
    st.sampled_from(["paper", "multisine", "smooth_random", "ramp"]),
)


@_SETTINGS
@given(
    options=st.dictionaries(
        st.sampled_from(["q0", "qdot0", "param_spread", "reference", "params", "xy"]),
        _OPTION_VALUES,
        max_size=3,
    ),
    which=st.sampled_from(["single", "vector"]),
)
def test_reset_with_random_options_starts_inside_the_funnel_or_refuses_unchanged(envs, options, which):
    env = envs[which]
    env.reset(seed=1)
    env.step(np.zeros((3, 2)) if which == "vector" else np.zeros(2))
    before = _snapshot(env)
    try:
        obs, info = env.reset(options=options)
    except (ValueError, TypeError):
        assert _same(before, _snapshot(env))
        return
    assert np.all(np.isfinite(obs)) and np.all(np.asarray(info["xi"]) < 1.0)


@pytest.fixture(scope="module")
def controller():
    from nsmooth import controllers

    return controllers.make("BLF-CESN-WO", TrackingVectorEnv(3))


@_SETTINGS
@given(data=st.data())
def test_predict_returns_bounded_torques_or_refuses_and_changes_nothing(controller, data):
    env = TrackingVectorEnv(3)
    obs, _ = env.reset(seed=2)
    _, state = controller.predict(obs)
    shape = data.draw(st.sampled_from([(3, 23), (23,), (3, 22), (2, 3, 23), (3,), ()]))
    observation = obs.copy() if shape == (3, 23) else _arrays(data.draw, shape, np.float64)
    if shape == (3, 23):  # the real shape, with random entries spoiled
        rows = data.draw(st.lists(st.integers(0, 2), max_size=3))
        for b in rows:
            observation[b, data.draw(st.integers(0, 22))] = data.draw(_VALUES)
    before = {k: v.copy() for k, v in state.arrays().items()}
    try:
        torques, _ = controller.predict(
            observation, state if observation.ndim == 2 and len(observation) == 3 else None
        )
    except (ValueError, TypeError):
        for key, value in before.items():
            if key not in ("signals", "fault"):  # diagnostics of the refused call, not state
                np.testing.assert_array_equal(getattr(state, key), value, err_msg=key)
        return
    assert np.all(np.isfinite(torques)) and np.all(np.abs(torques) <= controller.plant.torque_limit)
