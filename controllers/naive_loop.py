"""The naive baselines' torques compiled, and their closed loop with the env
(:mod:`nsmooth_envs.closed_loop`): :class:`~nsmooth.controllers.classical.ZeroTorque`,
:class:`~nsmooth.controllers.classical.PD` and :class:`~nsmooth.controllers.classical.PID` as
:func:`nsmooth_envs.evaluation.rollout` runs them, bitwise their ``predict`` (the same operations
in the same order on the same numbers; tests/test_closed_loop.py)."""

from __future__ import annotations

import math

from nsmooth_envs.closed_loop import ENDED, FAULT, OK, before_control, control_ok, step_and_measure
from nsmooth_envs.compiled import jit, jit_inline

__all__ = ["ZERO", "PD", "PID", "naive_rows", "naive_loop"]

ZERO = 0
"""The law of a ``ctrl`` group (``ctrl[0]``): zero torque."""
PD = 1
"""``u = −kp e − kd ė``."""
PID = 2
"""``u = −kp e − ki ∫e dt − kd ė``, the integral clamped."""


@jit_inline
def _clip(v, lo, hi):
    """``np.clip`` of one number (NaN stays NaN)."""
    return v if v != v else min(max(v, lo), hi)


@jit
def naive_rows(lo, hi, obs, reset, ctrl):
    """The torques of the envs ``[lo, hi)`` into ``u``, each joint clipped to ``±u_max``.

    ``ctrl = (law, cols, gains, limits, integral, pending, u, fault)``: the law (:data:`ZERO`, :data:`PD`,
    :data:`PID`), the observation columns of ``e`` and ``ė`` per joint ``(2, 2)``, the gains
    ``(kp, ki, kd)`` per joint ``(3, 2)``, ``(u_max, dt)``, the error integrals ``(n, 2)`` and
    where their next values go (``pending``: committed once every active row's torque is clean,
    as ``predict`` restores the state when one is not), the torques and zero fault codes (a torque
    that is not finite is the only failure)."""
    law, cols, gains, limits, integral, pending, u = (
        ctrl[0],
        ctrl[1],
        ctrl[2],
        ctrl[3],
        ctrl[4],
        ctrl[5],
        ctrl[6],
    )
    u_max, dt = limits
    for b in range(lo, hi):
        for j in range(2):
            if law == ZERO:
                u[b, j] = 0.0
                continue
            e, e_dot = obs[b, cols[j, 0]], obs[b, cols[j, 1]]
            kp, ki, kd = gains[0, j], gains[1, j], gains[2, j]
            if law == PD:
                v = -kp * e - kd * e_dot
            else:  # PID: the integral by the rectangle rule, clamped so that ki |∫e| <= u_max
                bound = u_max / max(ki, 1e-300) if ki > 0 else math.inf
                pending[b, j] = _clip((0.0 if reset[b] else integral[b, j]) + e * dt, -bound, bound)
                v = -kp * e - ki * pending[b, j] - kd * e_dot
            u[b, j] = _clip(v, -u_max, u_max)


@jit
def naive_loop(k0, k1, last, skip, env, acc, check, ctrl):
    """Steps ``[k0, k1)`` of a naive baseline and the env together; returns ``(k, code)``
    (:mod:`nsmooth_envs.closed_loop`)."""
    obs, reset = check[0], check[1]
    integral, pending, u, fault = ctrl[4], ctrl[5], ctrl[6], ctrl[7]
    for k in range(k0, k1):
        if not (skip and k == k0):
            code = before_control(env, acc, check)
            if code != OK:
                return k, code
            naive_rows(0, obs.shape[0], obs, reset, ctrl)
            if not control_ok(acc[1], u, fault):
                return k, FAULT
            integral[...] = pending
        if step_and_measure(env, u, k, last, acc) == 0:
            return k + 1, ENDED
    return k1, OK
