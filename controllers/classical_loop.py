"""Classical controllers' torques compiled, and their closed loop with the env
(:mod:`nsmooth_envs.closed_loop`): :class:`~nsmooth.controllers.classical.ZeroTorque`,
:class:`~nsmooth.controllers.classical.PD`, :class:`~nsmooth.controllers.classical.PID` and
:class:`~nsmooth.controllers.classical.PIDDeadzone` as :func:`nsmooth_envs.evaluation.rollout`
runs them, bitwise their ``predict`` (the same operations in the same order on the same numbers,
the nominal model's holding torques and deadzone inverse the same compiled functions;
tests/test_closed_loop.py). CT-PD, CT-FF and the LQR stay on ``predict``: their nominal model
takes numpy's own ``tanh`` and mass matrices, whose last bits a compiled loop cannot promise to
match on every CPU."""

from __future__ import annotations

import math

from nsmooth_envs.closed_loop import ENDED, FAULT, OK, before_control, control_ok, step_and_measure
from nsmooth_envs.compiled import jit, jit_inline
from nsmooth_envs.nonsmooth import deadzone_inverse
from nsmooth_envs.plants import plant_holding

__all__ = ["ZERO", "PD", "PID", "PID_DZ", "classical_rows", "classical_loop"]

ZERO = 0
"""The law of a ``ctrl`` group (``ctrl[0]``): zero torque."""
PD = 1
"""``u = −kp e − kd ė``."""
PID = 2
"""``u = −kp e − ki ∫e dt − kd ė``, the integral clamped."""
PID_DZ = 3
"""PID-DZ: holding torques, PID on the error predicted over the delay, conditional integration,
the smooth deadzone inverse."""


@jit_inline
def _clip(v, lo, hi):
    """``np.clip`` of one number (NaN stays NaN)."""
    return v if v != v else min(max(v, lo), hi)


@jit_inline
def _pid_dz(b, j, e, e_dot, hold, ctrl):
    """PID-DZ's command for env ``b``, joint ``j`` (:class:`~nsmooth.controllers.classical.PIDDeadzone`'s
    ``_torque``, one number at a time); its integral into ``pending``."""
    gains, limits, integral, pending, model = ctrl[2], ctrl[3], ctrl[4], ctrl[5], ctrl[8]
    u_max, h = limits
    delay, dz, eps = model[2], model[3], model[4]
    kp, ki, kd = gains[0, j], gains[1, j], gains[2, j]
    ahead = e + (delay * h) * e_dot if delay != 0 else e
    held = hold - kp * ahead - kd * e_dot
    start = integral[b, j]
    grown = start + e * h
    pending[b, j] = grown if abs(held - ki * grown) < u_max else start
    return deadzone_inverse(held - ki * pending[b, j], dz[0, j], dz[1, j], dz[2, j], dz[3, j], eps)


@jit
def classical_rows(lo, hi, obs, reset, ctrl):
    """The torques of the envs ``[lo, hi)`` into ``u``, each joint clipped to ``±u_max``.

    ``ctrl = (law, cols, gains, limits, integral, pending, u, fault, model)``: the law
    (:data:`ZERO`, :data:`PD`, :data:`PID`, :data:`PID_DZ`), the observation columns of ``e``,
    ``ė`` and ``q`` per joint ``(2, 3)``, the gains ``(kp, ki, kd)`` per joint ``(3, 2)``, ``(u_max,
    dt)``, the error integrals ``(n, 2)`` and where their next values go (``pending``: committed
    once every active row's torque is clean, as ``predict`` restores the state when one is not),
    the torques, zero fault codes (a torque that is not finite is the only failure), and for
    PID-DZ ``(plant_id, p_flat, delay, deadzone (4, 2): dr, dl, mr, ml, eps, e_dot_prev (n, 2))``:
    the nominal model and the last ``ė`` it keeps; every law zeroes its integral where ``reset``
    is set."""
    law, cols, gains, limits, integral, pending, u = (
        ctrl[0],
        ctrl[1],
        ctrl[2],
        ctrl[3],
        ctrl[4],
        ctrl[5],
        ctrl[6],
    )
    plant_id, p_nom = ctrl[8][0], ctrl[8][1]
    u_max, dt = limits
    for b in range(lo, hi):
        if reset[b]:
            integral[b, 0], integral[b, 1] = 0.0, 0.0
        hold = (0.0, 0.0)
        if law == PID_DZ:
            hold = plant_holding(plant_id, obs[b, cols[0, 2]], obs[b, cols[1, 2]], p_nom)
        for j in range(2):
            e, e_dot = obs[b, cols[j, 0]], obs[b, cols[j, 1]]
            ctrl[8][5][b, j] = e_dot
            kp, ki, kd = gains[0, j], gains[1, j], gains[2, j]
            if law == ZERO:
                v = 0.0
            elif law == PD:
                v = -kp * e - kd * e_dot
            elif law == PID:  # the integral by the rectangle rule, clamped so that ki |∫e| <= u_max
                bound = u_max / max(ki, 1e-300) if ki > 0 else math.inf
                pending[b, j] = _clip(integral[b, j] + e * dt, -bound, bound)
                v = -kp * e - ki * pending[b, j] - kd * e_dot
            else:
                v = _pid_dz(b, j, e, e_dot, hold[j], ctrl)
            u[b, j] = _clip(v, -u_max, u_max)


@jit
def classical_loop(k0, k1, last, skip, env, acc, check, ctrl):
    """Steps ``[k0, k1)`` of a classical controller and the env together; returns ``(k, code)``
    (:mod:`nsmooth_envs.closed_loop`)."""
    obs, reset = check[0], check[1]
    integral, pending, u, fault = ctrl[4], ctrl[5], ctrl[6], ctrl[7]
    for k in range(k0, k1):
        if not (skip and k == k0):
            code = before_control(env, acc, check)
            if code != OK:
                return k, code
            classical_rows(0, obs.shape[0], obs, reset, ctrl)
            if not control_ok(acc[1], u, fault):
                return k, FAULT
            integral[...] = pending
        if step_and_measure(env, u, k, last, acc) == 0:
            return k + 1, ENDED
    return k1, OK
