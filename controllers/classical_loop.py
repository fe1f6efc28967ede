"""Classical controllers' torques compiled, and their closed loop with the env
(:mod:`nsmooth_envs.closed_loop`): every controller of :mod:`nsmooth.controllers.classical` and the
:class:`~nsmooth.controllers.lqr.LQR` computes its torques here, in ``predict`` (all rows) and in
the loop :func:`nsmooth_envs.evaluation.rollout` runs (the active rows), so the two are bitwise the
same by construction (tests/test_closed_loop.py). Each class keeps its law written in numpy
(``_torque``), the reference these compiled laws are tested against (tests/test_classical.py).

The nominal model is the plants' own compiled code (:func:`~nsmooth_envs.plants.plant_holding`,
:func:`~nsmooth_envs.plants.plant_mass`), the friction's smooth sign ``tanh`` is
:func:`~nsmooth_envs.vmath.vtanh` (plain arithmetic: the same bits on every CPU)."""

from __future__ import annotations

import math

from nsmooth_envs.closed_loop import ENDED, FAULT, FIRST_ROW, OK, before_control, control_ok, step_and_measure
from nsmooth_envs.compiled import jit, jit_inline
from nsmooth_envs.nonsmooth import deadzone_inverse, lugre_stribeck
from nsmooth_envs.plants import plant_holding, plant_mass
from nsmooth_envs.vmath import vtanh

__all__ = [
    "clip",
    "classical_commit",
    "ZERO",
    "PD",
    "PID",
    "PID_DZ",
    "CT_PD",
    "CT_FF",
    "LQR",
    "COLUMNS",
    "classical_rows",
    "classical_loop",
]

ZERO = 0
"""The law of a ``ctrl`` group (``ctrl[0]``): zero torque."""
PD = 1
"""``u = −kp e − kd ė``."""
PID = 2
"""``u = −kp e − ki ∫e dt − kd ė``, the integral clamped."""
PID_DZ = 3
"""PID-DZ: holding torques, PID on the error predicted over the delay, conditional integration,
the smooth deadzone inverse."""
CT_PD = 4
"""CT-PD: ``M(q) (ÿd − kd ė − kp e) + G(q)``."""
CT_FF = 5
"""CT-FF: computed torque on the error predicted over the delay, nominal friction feedforward,
the smooth deadzone inverse."""
LQR = 6
"""The LQR: holding and inertial feedforward, ``−K [e; ė; commands in flight]``, the deadzone
inverse."""

COLUMNS = ("e", "e_dot", "q", "yd_ddot", "velocity")
"""The observation columns a law reads per joint, in ``cols[j]``'s order (``velocity``: CT-FF's
friction velocity, ``yd_dot`` or ``qdot``)."""
_E, _E_DOT, _Q, _YD_DDOT, _VELOCITY = range(len(COLUMNS))


@jit_inline
def clip(v, lo, hi):
    """``np.clip`` of one number (NaN stays NaN): every compiled law's saturation."""
    return v if v != v else min(max(v, lo), hi)


@jit_inline
def _pid_dz(b, j, e, e_dot, hold, ctrl, reset_row):
    """PID-DZ's command for env ``b``, joint ``j`` (:class:`~nsmooth.controllers.classical.PIDDeadzone`'s
    ``_torque``, one number at a time); its integral into ``pending``."""
    gains, limits, integral, pending, model = ctrl[2], ctrl[3], ctrl[4], ctrl[5], ctrl[8]
    u_max, h = limits
    delay, dz, eps = model[2], model[3], model[4]
    kp, ki, kd = gains[0, j], gains[1, j], gains[2, j]
    ahead = e + (delay * h) * e_dot if delay != 0 else e
    held = hold - kp * ahead - kd * e_dot
    start = 0.0 if reset_row else integral[b, j]
    grown = start + e * h
    pending[b, j] = grown if abs(held - ki * grown) < u_max else start
    return deadzone_inverse(held - ki * pending[b, j], dz[0, j], dz[1, j], dz[2, j], dz[3, j], eps)


@jit_inline
def _friction(v, j, friction):
    """The nominal friction's steady state at velocity ``v`` on joint ``j``: ``g(v) tanh(v/εv) +
    Tv v`` (:meth:`~nsmooth.controllers.nominal.NominalModel.friction`); ``friction = (table
    (4, 2): vs, Ts, Tc, Tv, εv)``."""
    table, eps = friction
    return lugre_stribeck(v, table[0, j], table[1, j], table[2, j]) * vtanh(v / eps) + table[3, j] * v


@jit_inline
def _lqr(b, obs, cols, hold, mass, reset, model, u_max):
    """The LQR's desired torques ``(ud0, ud1)`` for env ``b`` (:class:`~nsmooth.controllers.lqr.LQR`'s
    ``_torque``); its commands in flight, shifted and the new one (saturated) appended, into
    ``flight_next`` (committed with the rest of the state once the torques are clean)."""
    dz, gain, flight, flight_next = model[3], model[7], model[8], model[10]
    delay = flight.shape[1]
    fresh = reset[b]  # the env applies zero torque before the first command [A16]
    m11, m12, m22 = mass
    a0, a1 = obs[b, cols[0, _YD_DDOT]], obs[b, cols[1, _YD_DDOT]]
    ff0, ff1 = hold[0] + (m11 * a0 + m12 * a1), hold[1] + (m12 * a0 + m22 * a1)
    out = [0.0, 0.0]
    for i in range(2):
        total = 0.0  # K x summed over the state in order: e, ė, the commands in flight
        for j in range(2):
            total += obs[b, cols[j, _E]] * gain[i, j]
        for j in range(2):
            total += obs[b, cols[j, _E_DOT]] * gain[i, 2 + j]
        for k in range(delay):
            f0, f1 = (0.0, 0.0) if fresh else (flight[b, k, 0], flight[b, k, 1])
            total += (f0 - ff0) * gain[i, 4 + 2 * k]
            total += (f1 - ff1) * gain[i, 5 + 2 * k]
        out[i] = (ff0 if i == 0 else ff1) - total
    if delay:
        for k in range(delay - 1):
            for i in range(2):
                flight_next[b, k, i] = 0.0 if fresh else flight[b, k + 1, i]
        for i in range(2):  # what the saturated actuator will apply through the nominal deadzone
            lo, hi = dz[3, i] * (-u_max - dz[1, i]), dz[2, i] * (u_max - dz[0, i])
            flight_next[b, delay - 1, i] = clip(out[i], lo, hi)
    return out[0], out[1]


@jit
def classical_rows(lo, hi, obs, reset, ctrl):
    """The torques of the envs ``[lo, hi)`` into ``u``, each joint clipped to ``±u_max``.

    ``ctrl = (law, cols, gains, limits, integral, pending, u, fault, model)``: the law (:data:`ZERO`
    … :data:`LQR`), the observation columns per joint ``(2, 5)`` (:data:`COLUMNS`), the gains
    ``(kp, ki, kd)`` per joint ``(3, 2)``, ``(u_max, dt)``, the error integrals ``(n, 2)`` and where
    their next values go (``pending``), the torques, zero fault codes (a torque that
    is not finite is the only failure), and ``model = (plant_id, p_flat, delay, deadzone (4, 2): dr,
    dl, mr, ml, eps, e_dot_prev (n, 2), friction (table (4, 2): vs, Ts, Tc, Tv, εv), K (2, m),
    in_flight (n, d, 2), e_dot_next, in_flight_next)``: the nominal model and what the model-based
    laws keep (placeholders where a law has none). The state is only read: its next values go to
    ``pending``, ``e_dot_next`` and ``in_flight_next``, which :func:`classical_commit` commits once
    every active row's torque is clean (``predict`` restores the state when one is not); every law
    zeroes its integral where ``reset`` is set."""
    law, cols, gains, limits, integral, pending, u = (
        ctrl[0],
        ctrl[1],
        ctrl[2],
        ctrl[3],
        ctrl[4],
        ctrl[5],
        ctrl[6],
    )
    model = ctrl[8]
    plant_id, p_nom, delay, dz, eps, e_dot_next = model[0], model[1], model[2], model[3], model[4], model[9]
    u_max, dt = limits
    uses_model = law >= PID_DZ
    for b in range(lo, hi):
        if reset[b]:  # (the integral as the commit leaves it, for a law without one)
            pending[b, 0], pending[b, 1] = 0.0, 0.0
        hold, mass = (0.0, 0.0), (0.0, 0.0, 0.0)
        if uses_model:
            q1, q2 = obs[b, cols[0, _Q]], obs[b, cols[1, _Q]]
            hold = plant_holding(plant_id, q1, q2, p_nom)
            if law != PID_DZ:
                mass = plant_mass(plant_id, q1, q2, p_nom)
        if law == LQR:
            ud0, ud1 = _lqr(b, obs, cols, hold, mass, reset, model, u_max)
            u[b, 0] = clip(deadzone_inverse(ud0, dz[0, 0], dz[1, 0], dz[2, 0], dz[3, 0], eps), -u_max, u_max)
            u[b, 1] = clip(deadzone_inverse(ud1, dz[0, 1], dz[1, 1], dz[2, 1], dz[3, 1], eps), -u_max, u_max)
            continue
        if law == CT_PD or law == CT_FF:
            e0, e1 = obs[b, cols[0, _E]], obs[b, cols[1, _E]]
            d0, d1 = obs[b, cols[0, _E_DOT]], obs[b, cols[1, _E_DOT]]
            e_dot_next[b, 0], e_dot_next[b, 1] = d0, d1
            if law == CT_FF and delay != 0:  # the error predicted over the delay (predict_error)
                e0, e1 = e0 + (delay * dt) * d0, e1 + (delay * dt) * d1
            a0 = obs[b, cols[0, _YD_DDOT]] - gains[2, 0] * d0 - gains[0, 0] * e0
            a1 = obs[b, cols[1, _YD_DDOT]] - gains[2, 1] * d1 - gains[0, 1] * e1
            m11, m12, m22 = mass
            v0, v1 = m11 * a0 + m12 * a1, m12 * a0 + m22 * a1
            if law == CT_PD:
                u[b, 0], u[b, 1] = clip(v0 + hold[0], -u_max, u_max), clip(v1 + hold[1], -u_max, u_max)
                continue
            for j in range(2):
                v = v0 if j == 0 else v1
                desired = v + hold[j] + _friction(obs[b, cols[j, _VELOCITY]], j, model[6])
                u[b, j] = clip(
                    deadzone_inverse(desired, dz[0, j], dz[1, j], dz[2, j], dz[3, j], eps), -u_max, u_max
                )
            continue
        for j in range(2):
            e, e_dot = obs[b, cols[j, _E]], obs[b, cols[j, _E_DOT]]
            e_dot_next[b, j] = e_dot
            kp, ki, kd = gains[0, j], gains[1, j], gains[2, j]
            if law == ZERO:
                v = 0.0
            elif law == PD:
                v = -kp * e - kd * e_dot
            elif law == PID:  # the integral by the rectangle rule, clamped so that ki |∫e| <= u_max
                bound = u_max / max(ki, 1e-300) if ki > 0 else math.inf
                start = 0.0 if reset[b] else integral[b, j]
                pending[b, j] = clip(start + e * dt, -bound, bound)
                v = -kp * e - ki * pending[b, j] - kd * e_dot
            else:
                v = _pid_dz(b, j, e, e_dot, hold[j], ctrl, reset[b])
            u[b, j] = clip(v, -u_max, u_max)


@jit
def classical_commit(ctrl):
    """Commit a step's state (:func:`classical_rows`' ``pending``, ``e_dot_next``, ``in_flight_next``)."""
    model = ctrl[8]
    ctrl[4][...] = ctrl[5]
    model[5][...] = model[9]
    model[8][...] = model[10]


@jit
def classical_loop(k0, k1, last, skip, env, acc, check, ctrl):
    """Steps ``[k0, k1)`` of a classical controller and the env together; returns ``(k, code)``
    (:mod:`nsmooth_envs.closed_loop`)."""
    obs, reset = check[0], check[1]
    u, fault = ctrl[6], ctrl[7]
    for k in range(k0, k1):
        if not (skip and k == k0):
            code = before_control(env, acc, check)
            if code != OK:
                return k, code
            classical_rows(FIRST_ROW, obs.shape[0], obs, reset, ctrl)
            if not control_ok(acc[1], u, fault):
                return k, FAULT
            classical_commit(ctrl)
        if step_and_measure(env, u, k, last, acc) == 0:
            return k + 1, ENDED
    return k1, OK
