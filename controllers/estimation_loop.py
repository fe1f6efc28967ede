"""The Kalman estimator of :mod:`nsmooth.controllers.estimation` compiled, the ``FUNNEL-CT-KF``
law of :mod:`nsmooth.controllers.funnel_ct` compiled, and their closed loop with the env
(:mod:`nsmooth_envs.closed_loop`): what ``predict`` runs for
:class:`~nsmooth.controllers.estimation.Estimated` and
:class:`~nsmooth.controllers.funnel_ct.FunnelComputedTorque`, and what
:func:`nsmooth_envs.evaluation.rollout` runs for them in one compiled loop when the inner
controller is a classical law (:mod:`nsmooth.controllers.classical_loop`), bitwise the same
(tests/test_closed_loop.py). The numpy classes keep the estimator as written in the docstrings
(``KalmanEstimator.update`` / ``advance``, ``FunnelComputedTorque.law``): the reference the
compiled code is tested against (tests/test_estimation.py).

A step splits in two so that nothing moves before the torque is known to be clean:
:func:`estimate_rows` reads the state and writes only scratch (the posterior, the estimate
predicted over the commands in flight, the observation the inner controller sees);
:func:`advance_rows` commits (the applied torque recorded, the time update).

``est = (gain (3, 2), h, delay, plant_id, p_flat, deadzone (4, 2), u_max, uses_velocity, cols (2, 7),
x (n, 2, 3), pending (n, d+1, 2), started (n,), post (n, 2, 3), fresh (n,), ahead (n, 2, 3))``:
the measurement-update gain (its second column zero without a measured q̇), the period, the
nominal delay, model and deadzone, the torque bound, whether q̇ is measured, the observation
columns per joint (:data:`EST_COLUMNS`), the estimator's state
(:class:`~nsmooth.controllers.estimation.EstimatorState`) and the scratch.
"""

from __future__ import annotations

import math

from nsmooth_envs.closed_loop import ENDED, FAULT, FIRST_ROW, OK, before_control, control_ok, step_and_measure
from nsmooth_envs.compiled import jit, jit_inline
from nsmooth_envs.nonsmooth import deadzone, deadzone_inverse
from nsmooth_envs.plants import plant_holding, plant_mass

from .classical_loop import classical_commit, classical_rows, clip

__all__ = [
    "EST_COLUMNS",
    "FUNNEL_COLUMNS",
    "INNER",
    "FUNNEL",
    "estimate_rows",
    "advance_rows",
    "funnel_rows",
    "funnel_commit",
    "estimated_loop",
]

EST_COLUMNS = ("q", "qdot", "yd", "yd_dot", "yd_ddot", "e", "e_dot")
"""The observation columns the estimator reads and rewrites per joint, in ``cols[j]``'s order."""
FUNNEL_COLUMNS = ("e", "yd", "yd_dot", "yd_ddot", "upper", "lower", "upper_dot", "lower_dot")
"""The columns the ``FUNNEL-CT-KF`` law reads per joint."""
INNER = 0
"""``estimated_loop``'s kind: a classical law on the estimated observation."""
FUNNEL = 1
"""``estimated_loop``'s kind: the ``FUNNEL-CT-KF`` law on the estimate."""


@jit_inline
def _model_step(q0, q1, v0, v1, w0, w1, tau0, tau1, h, plant_id, p):
    """One period of the estimator's model (``KalmanEstimator._step``): ``a = M̂(q)⁻¹ (τ − Ĝ(q)) +
    w``, then ``q += h v + h²/2 a``, ``v += h a``."""
    m11, m12, m22 = plant_mass(plant_id, q0, q1, p)
    g0, g1 = plant_holding(plant_id, q0, q1, p)
    r0, r1 = tau0 - g0, tau1 - g1
    det = m11 * m22 - m12 * m12
    a0 = (m22 * r0 - m12 * r1) / det + w0
    a1 = (m11 * r1 - m12 * r0) / det + w1
    half = 0.5 * h * h
    return q0 + (h * v0 + half * a0), q1 + (h * v1 + half * a1), v0 + h * a0, v1 + h * a1


@jit
def estimate_rows(lo, hi, obs, reset, est, seen):
    """The measurement update and the delay predictor of the envs ``[lo, hi)``
    (``KalmanEstimator.update``) into ``post``, ``fresh`` and ``ahead``, and the observation the
    inner controller sees into ``seen`` (``predicted_observation``); the state is only read."""
    gain, h, delay, plant_id, p, cols = est[0], est[1], est[2], est[3], est[4], est[8]
    uses_v, x, pending, started, post, fresh, ahead = (
        est[7],
        est[9],
        est[10],
        est[11],
        est[12],
        est[13],
        est[14],
    )
    t_ahead = delay * h
    for b in range(lo, hi):
        new = reset[b] or started[b] == 0.0
        fresh[b] = new
        for j in range(2):
            q = obs[b, cols[j, 0]]
            if new:  # the first estimate: the measured q, the measured q̇ or 0, no disturbance
                prior_q, prior_v, prior_w = q, obs[b, cols[j, 1]] if uses_v else 0.0, 0.0
            else:
                prior_q, prior_v, prior_w = x[b, j, 0], x[b, j, 1], x[b, j, 2]
            i0 = q - prior_q
            i1 = obs[b, cols[j, 1]] - prior_v if uses_v else 0.0
            post[b, j, 0] = prior_q + (gain[0, 0] * i0 + gain[0, 1] * i1)
            post[b, j, 1] = prior_v + (gain[1, 0] * i0 + gain[1, 1] * i1)
            post[b, j, 2] = prior_w + (gain[2, 0] * i0 + gain[2, 1] * i1)
        q0, q1, v0, v1 = post[b, 0, 0], post[b, 1, 0], post[b, 0, 1], post[b, 1, 1]
        w0, w1 = post[b, 0, 2], post[b, 1, 2]
        for k in range(1, delay + 1):  # the commands in flight (none yet on a fresh row)
            tau0, tau1 = (0.0, 0.0) if new else (pending[b, k, 0], pending[b, k, 1])
            q0, q1, v0, v1 = _model_step(q0, q1, v0, v1, w0, w1, tau0, tau1, h, plant_id, p)
        ahead[b, 0, 0], ahead[b, 0, 1], ahead[b, 0, 2] = q0, v0, w0
        ahead[b, 1, 0], ahead[b, 1, 1], ahead[b, 1, 2] = q1, v1, w1
        for c in range(obs.shape[1]):
            seen[b, c] = obs[b, c]
        for j in range(2):  # the reference extrapolated at constant acceleration to t + d h
            acc, yd_dot = obs[b, cols[j, 4]], obs[b, cols[j, 3]]
            yd = obs[b, cols[j, 2]] + t_ahead * yd_dot + 0.5 * t_ahead * t_ahead * acc
            yd_dot = yd_dot + t_ahead * acc
            qj, vj = ahead[b, j, 0], ahead[b, j, 1]
            seen[b, cols[j, 0]], seen[b, cols[j, 1]] = qj, vj
            seen[b, cols[j, 2]], seen[b, cols[j, 3]] = yd, yd_dot
            seen[b, cols[j, 5]], seen[b, cols[j, 6]] = qj - yd, vj - yd_dot


@jit
def advance_rows(lo, hi, est, u):
    """Commit the step of the envs ``[lo, hi)`` (``KalmanEstimator.advance``): a fresh row's
    state started, the command ``u`` recorded as the torque it applies through the saturation
    and the nominal deadzone, and the time update from the posterior with the torque acting
    over the coming period."""
    h, delay, plant_id, p, dz, u_max = est[1], est[2], est[3], est[4], est[5], est[6]
    x, pending, started, post, fresh = est[9], est[10], est[11], est[12], est[13]
    for b in range(lo, hi):
        if fresh[b]:
            for k in range(delay + 1):
                pending[b, k, 0], pending[b, k, 1] = 0.0, 0.0
            started[b] = 1.0
        for k in range(delay):
            pending[b, k, 0], pending[b, k, 1] = pending[b, k + 1, 0], pending[b, k + 1, 1]
        for j in range(2):
            applied = clip(u[b, j], -u_max, u_max)
            pending[b, delay, j] = deadzone(applied, dz[0, j], dz[1, j], dz[2, j], dz[3, j])
        w0, w1 = post[b, 0, 2], post[b, 1, 2]
        q0, q1, v0, v1 = _model_step(
            post[b, 0, 0], post[b, 1, 0], post[b, 0, 1], post[b, 1, 1], w0, w1,
            pending[b, 0, 0], pending[b, 0, 1], h, plant_id, p,
        )  # fmt: skip
        x[b, 0, 0], x[b, 0, 1], x[b, 0, 2] = q0, v0, w0
        x[b, 1, 0], x[b, 1, 1], x[b, 1, 2] = q1, v1, w1


@jit
def funnel_rows(lo, hi, obs, est, law, u):
    """The ``FUNNEL-CT-KF`` torques of the envs ``[lo, hi)`` into ``u``
    (``FunnelComputedTorque.law``) from the estimate :func:`estimate_rows` left in ``ahead``.

    ``law = (cols (2, 8) (FUNNEL_COLUMNS), t_col, (kp, kd, centre_rate, rho_min, eps), rho0 (n, 2),
    aim_dot_prev (n, 2), rho0_next, aim_dot_next)``: the state is only read; the aim's initial
    place (new on a fresh row) and its last rate go to ``rho0_next`` and ``aim_dot_next``, which
    :func:`funnel_commit` commits once the torques are clean."""
    h, delay, plant_id, p, dz, u_max, fresh, ahead = (
        est[1],
        est[2],
        est[3],
        est[4],
        est[5],
        est[6],
        est[13],
        est[14],
    )
    cols, t_col, gains, rho0, aim_dot_prev, rho0_next, aim_dot_next = law
    kp, kd, centre_rate, rho_min, eps = gains
    t_ahead = delay * h
    for b in range(lo, hi):
        t = obs[b, t_col]
        decay = math.exp(-centre_rate * t)
        a_star = [0.0, 0.0]
        for j in range(2):
            e, yd, yd_dot, acc = (
                obs[b, cols[j, 0]],
                obs[b, cols[j, 1]],
                obs[b, cols[j, 2]],
                obs[b, cols[j, 3]],
            )
            upper, lower = obs[b, cols[j, 4]], obs[b, cols[j, 5]]
            width, width_dot = upper - lower, obs[b, cols[j, 6]] - obs[b, cols[j, 7]]
            place = min(max((e - lower) / width, rho_min), 1.0 - rho_min) if fresh[b] else rho0[b, j]
            rho0_next[b, j] = place
            rho = 0.5 + (place - 0.5) * decay
            rho_dot = -centre_rate * (place - 0.5) * decay
            aim = lower + rho * width
            aim_dot = obs[b, cols[j, 7]] + rho * width_dot + rho_dot * width
            previous = aim_dot if fresh[b] else aim_dot_prev[b, j]
            aim_ddot = (aim_dot - previous) / h
            aim_dot_next[b, j] = aim_dot
            r = yd + t_ahead * yd_dot + 0.5 * t_ahead * t_ahead * acc + aim + t_ahead * aim_dot
            r_dot = yd_dot + t_ahead * acc + aim_dot
            q_hat, v_hat, w_hat = ahead[b, j, 0], ahead[b, j, 1], ahead[b, j, 2]
            a_star[j] = acc + aim_ddot - kp * (q_hat - r) - kd * (v_hat - r_dot) - w_hat
        q0, q1 = ahead[b, 0, 0], ahead[b, 1, 0]
        g0, g1 = plant_holding(plant_id, q0, q1, p)
        m11, m12, m22 = plant_mass(plant_id, q0, q1, p)
        desired = (g0 + (m11 * a_star[0] + m12 * a_star[1]), g1 + (m12 * a_star[0] + m22 * a_star[1]))
        for j in range(2):  # what the saturated actuator can apply, through the deadzone inverse
            lo_j, hi_j = dz[3, j] * (-u_max - dz[1, j]), dz[2, j] * (u_max - dz[0, j])
            ud = clip(desired[j], lo_j, hi_j)
            u[b, j] = deadzone_inverse(ud, dz[0, j], dz[1, j], dz[2, j], dz[3, j], eps)


@jit
def funnel_commit(law):
    """Commit a step's ``FUNNEL-CT-KF`` state (:func:`funnel_rows`' ``rho0_next``, ``aim_dot_next``)."""
    law[3][...] = law[5]
    law[4][...] = law[6]


@jit
def estimated_loop(k0, k1, last, skip, env, acc, check, ctrl):
    """Steps ``[k0, k1)`` of an estimated controller and the env together; returns ``(k, code)``
    (:mod:`nsmooth_envs.closed_loop`). ``ctrl = (kind, est, seen, inner, law, u, fault)``: :data:`INNER`
    (a classical law's ``ctrl`` group, :func:`~nsmooth.controllers.classical_loop.classical_rows`,
    on the estimated observation ``seen``; ``law`` a placeholder) or :data:`FUNNEL` (``law`` the
    group of :func:`funnel_rows`; ``inner`` a placeholder), the torques and zero fault codes."""
    obs, reset = check[0], check[1]
    kind, est, seen, inner, law, u, fault = ctrl
    n = obs.shape[0]
    for k in range(k0, k1):
        if not (skip and k == k0):
            code = before_control(env, acc, check)
            if code != OK:
                return k, code
            estimate_rows(FIRST_ROW, n, obs, reset, est, seen)
            if kind == INNER:
                classical_rows(FIRST_ROW, n, seen, reset, inner)
            else:
                funnel_rows(FIRST_ROW, n, obs, est, law, u)
            if not control_ok(acc[1], u, fault):
                return k, FAULT
            if kind == INNER:
                classical_commit(inner)  # the inner law's state
            else:
                funnel_commit(law)
            advance_rows(FIRST_ROW, n, est, u)
        if step_and_measure(env, u, k, last, acc) == 0:
            return k + 1, ENDED
    return k1, OK
