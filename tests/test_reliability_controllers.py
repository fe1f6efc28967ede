"""Every controller on a finite but extreme observation entry (issue: PID-DZ, CT-FF and LQR returned
``[nan, nan]`` for ``q_0 = 1e308``; the DSC raised only after its adaptive state had moved).

The rule: ``predict`` never returns a non-finite torque; an observation it cannot control raises
``ValueError`` (naming the entry and the env row) or ``FloatingPointError``, and a refused call changes
no state: the state it was given, the controller's own arrays, the DSC's ``fault`` flags.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from nsmooth import controllers

NAMES = [name for name in controllers.available() if name != "NMPC"]  # NMPC: CasADi, slow
CASES = [
    ("q_0", 1e308),
    ("q_1", -1e308),
    ("qdot_0", 1e200),
    ("e_0", -1e200),
    ("e_dot_1", 1e308),
    ("yd_ddot_0", 1e200),
    ("upper_0", 1e308),
    ("lower_0", 1e308),
    ("lower_1", -1e308),
    ("upper_1", 5e-324),
    ("lower_0", -5e-324),
    ("upper_dot_0", 1e308),
    ("t", 1e308),
]


def _make(name, env, **overrides):
    try:
        return controllers.make(name, env, **overrides)
    except ImportError as err:  # LQR without python-control
        pytest.skip(str(err))


def _warm(env_id, name, n, **overrides):
    """A controller ``n`` envs into an episode (a few steps: its state is not the initial one)."""
    env = gym.make_vec(env_id, n)
    ctrl = _make(name, env, **overrides)
    obs, _ = env.reset(seed=0)
    state = None
    for _ in range(3):
        action, state = ctrl.predict(obs, state)
        obs, *_ = env.step(action)
    return env, ctrl, obs, state


def _arrays(ctrl, state):
    """Every array a call could change: the state's, and the controller's own (one level deep)."""
    out = {}
    if state is not None:
        out.update({f"state.{k}": v.copy() for k, v in state.arrays().items()})
    if ctrl.state is not None:
        out.update({f"ctrl.state.{k}": v.copy() for k, v in ctrl.state.arrays().items()})
    for key, value in vars(ctrl).items():
        if isinstance(value, np.ndarray):
            out[f"ctrl.{key}"] = value.copy()
    return out


def _changed(before, after):
    """The names of the arrays that differ (or appeared, or went)."""
    return sorted(
        k
        for k in before.keys() | after.keys()
        if k not in before or k not in after or not np.array_equal(before[k], after[k], equal_nan=True)
    )


@pytest.mark.parametrize("env_id", ["BLFPendulum-v0", "BLFScorbot-v0"])
@pytest.mark.parametrize("name", NAMES)
def test_an_extreme_entry_gives_finite_torques_or_a_refusal_that_changes_nothing(env_id, name):
    n = 2
    failures = []
    for entry, value in CASES:
        env, ctrl, obs, state = _warm(env_id, name, n)  # afresh for each case
        names = env.unwrapped.obs_names
        limit = env.unwrapped.nominal_params.torque_limit
        bad = obs.copy()
        bad[1, names.index(entry)] = value  # row 1: the env named in the error
        before = _arrays(ctrl, state)
        try:
            action, returned = ctrl.predict(bad, state)
        except (ValueError, FloatingPointError) as err:
            changed = _changed(before, _arrays(ctrl, state))
            if changed:
                failures.append(f"{entry}={value}: raised {type(err).__name__} but changed {changed}")
            if isinstance(err, ValueError) and entry not in str(err):
                failures.append(f"{entry}={value}: ValueError does not name the entry: {err}")
            if isinstance(err, ValueError) and "1" not in str(err):
                failures.append(f"{entry}={value}: ValueError does not name env 1: {err}")
            continue
        if not np.all(np.isfinite(action)):
            failures.append(f"{entry}={value}: returned non-finite torques {action.tolist()}")
        elif np.any(np.abs(action) > limit * (1 + 1e-12)):
            failures.append(f"{entry}={value}: torques {action.tolist()} beyond the bound {limit}")
        # an accepted call leaves a state the next ordinary sample is still controlled from
        try:
            again, _ = ctrl.predict(obs, returned)
        except (ValueError, FloatingPointError):
            again = np.zeros((n, 2))
        if not np.all(np.isfinite(again)):
            failures.append(f"{entry}={value}: accepted, then non-finite torques on an ordinary sample")
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("name", ["BLF-CESN-WO", "QLF-CMAC-WO"])
@pytest.mark.parametrize("entry, value", [("q_0", 1e308), ("upper_1", 5e-324), ("lower_0", 1e308)])
def test_safe_mode_flags_the_extreme_env_and_the_others_go_on_as_without_it(name, entry, value):
    """Safe mode (DSCConfig.safe_mode): a fault is a flag and zero torque for that env, not an exception;
    the other envs' state and torques are what they would have been with that env's sample ordinary."""
    env, ctrl, obs, state = _warm("BLFPendulum-v0", name, 3, safe_mode=True)
    reference = state.copy()
    good, reference = ctrl.predict(obs, reference)
    bad = obs.copy()
    bad[1, env.unwrapped.obs_names.index(entry)] = value
    try:
        action, state = ctrl.predict(bad, state)
    except ValueError as err:  # refused before any env moved: nothing changed
        assert entry in str(err)
        return
    assert np.all(np.isfinite(action)) and np.array_equal(action[1], np.zeros(2))
    assert state.fault[1] != 0 and state.fault[0] == 0 and state.fault[2] == 0
    np.testing.assert_array_equal(action[[0, 2]], good[[0, 2]])
    for key, value_ in state.arrays().items():
        assert np.array_equal(value_[[0, 2]], getattr(reference, key)[[0, 2]], equal_nan=True), key
