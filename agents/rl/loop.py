"""A trained agent's torque, compiled, and its closed loop with the env (docs/performance.md#fused-loop).

:func:`agent_rows` is what :class:`~nsmooth.agents.rl.trained.TrainedAgent` (with a compiled
:class:`~nsmooth.agents.rl.actor.Actor`) and :class:`~nsmooth.agents.compare.stacked.SeedGroup`
compute each plant step from the observation and the base controller's torque: the action
repeat's count, the actor on the rows whose held action is due, the residual's scale, the shield
and the descent guard (:func:`combine_rows`), the torque bound. The loops below run it with the
env's step and, for a residual agent, the base controller's compiled law
(:mod:`nsmooth.controllers.classical_loop`, :mod:`nsmooth.controllers.dsc.loop`), so a rollout of
a trained agent runs with no Python per step (:mod:`nsmooth_envs.closed_loop`), bitwise the loop
through ``predict`` (tests/test_agent_loop.py).

``ag``, the agent's argument group: ``(actor, seed_of, held, count, repeat, scale, limit, due,
combine)``: the :class:`~nsmooth.agents.rl.actor.Actor`'s ``args``; each row's seed; the held
actions ``(n, 2)`` in ``[−1, 1]`` and the periods since each was chosen ``(n,)``; the action
repeat; N·m per unit of action; the torque bound; a scratch ``(n,)`` of row indices; and
:func:`combine_rows`' group ``(shield, guard, horizon, cols, plant_id, params)``: the shield's
``max ξ`` (∞: none); whether the guard is on and its horizon (s); the observation columns ``(7, 2)``
of :data:`GUARD_FIELDS`; the nominal plant's id and flat parameters (the guard's inertia).
"""

from __future__ import annotations

import math

from nsmooth.agents.rl.actor import actor_rows
from nsmooth.controllers.classical_loop import classical_commit, classical_rows
from nsmooth.controllers.dsc.kernel import dsc_rows
from nsmooth_envs.closed_loop import ENDED, FAULT, FIRST_ROW, OK, REFILL, REFUSED, step_and_measure
from nsmooth_envs.compiled import jit
from nsmooth_envs.funnel import xi
from nsmooth_envs.plants import plant_mass

__all__ = [
    "GUARD_FIELDS",
    "combine_rows",
    "agent_rows",
    "bound_rows",
    "agent_loop",
    "agent_classical_loop",
    "agent_dsc_loop",
    "before_agent_control",
]

GUARD_FIELDS = ("q", "e", "e_dot", "upper", "lower", "upper_dot", "lower_dot")
"""The observation fields of ``ag``'s ``cols``, in order."""


@jit
def _max_xi(e0, e1, up0, up1, lo0, lo1):
    """``max ξ`` over the two joints, NaN if either is (as ``ndarray.max``)."""
    x0, x1 = xi(e0, up0, lo0), xi(e1, up1, lo1)
    if math.isnan(x0) or math.isnan(x1):
        return math.nan
    return x0 if x0 >= x1 else x1


@jit
def combine_rows(lo, hi, obs, residual, base_u, cfg, u):
    """Rows ``[lo, hi)``: ``u = base_u + residual`` (N·m, before the bound), the residual zeroed
    where the shield is up (``max ξ`` of the observation above ``shield``) and, with the guard,
    where it does not descend (docs/rl.md#guard): predicted ``horizon`` ahead, ``e + h ė`` and the
    bounds ``+ h ḃ``, the residual adding ``h²/2 · M(q)⁻¹ r`` on the nominal inertia, it must
    leave ``max ξ`` no higher than the base alone; a residual that is not finite passes (the torque
    check then fails the step)."""
    shield, guard, h, cols, plant_id, params = cfg
    for b in range(lo, hi):
        r0, r1 = residual[b, 0], residual[b, 1]
        up0, up1 = obs[b, cols[3, 0]], obs[b, cols[3, 1]]
        lo0, lo1 = obs[b, cols[4, 0]], obs[b, cols[4, 1]]
        ratio = _max_xi(obs[b, cols[1, 0]], obs[b, cols[1, 1]], up0, up1, lo0, lo1)
        if ratio > shield:
            r0, r1 = 0.0, 0.0
        if guard and math.isfinite(r0) and math.isfinite(r1):
            m11, m12, m22 = plant_mass(plant_id, obs[b, cols[0, 0]], obs[b, cols[0, 1]], params)
            if abs(m11) >= abs(m12):  # M⁻¹ r by LU with partial pivoting (gesv's order, not its bits)
                f = m12 / m11
                a1 = (r1 - f * r0) / (m22 - f * m12)
                a0 = (r0 - m12 * a1) / m11
            else:
                f = m11 / m12
                a1 = (r0 - f * r1) / (m12 - f * m22)
                a0 = (r1 - m22 * a1) / m12
            e0 = obs[b, cols[1, 0]] + h * obs[b, cols[2, 0]]
            e1 = obs[b, cols[1, 1]] + h * obs[b, cols[2, 1]]
            pu0, pu1 = up0 + h * obs[b, cols[5, 0]], up1 + h * obs[b, cols[5, 1]]
            pl0, pl1 = lo0 + h * obs[b, cols[6, 0]], lo1 + h * obs[b, cols[6, 1]]
            alone = _max_xi(e0, e1, pu0, pu1, pl0, pl1)
            pushed = _max_xi(e0 + 0.5 * h * h * a0, e1 + 0.5 * h * h * a1, pu0, pu1, pl0, pl1)
            if not pushed <= alone:
                r0, r1 = 0.0, 0.0
        u[b, 0] = base_u[b, 0] + r0
        u[b, 1] = base_u[b, 1] + r1


@jit
def bound_rows(u, limit):
    """``u`` clipped to ``±limit`` in place (a NaN stays NaN, as ``np.clip``)."""
    for b in range(u.shape[0]):
        for j in range(2):
            if u[b, j] < -limit:
                u[b, j] = -limit
            elif u[b, j] > limit:
                u[b, j] = limit


@jit
def agent_rows(obs, reset, live, ag, base_u, has_base, u):
    """One plant step of the agent's rows: ``count`` restarted where ``reset``; the actor on the
    ``live`` rows whose held action is due (every ``repeat`` periods); the held action times
    ``scale``, over the base torque ``base_u`` when ``has_base`` (:func:`combine_rows`); the
    bound. Writes ``u (n, 2)``."""
    actor, seed_of, held, count, repeat, scale, limit, due, cfg = ag
    n = obs.shape[0]
    m = 0
    for b in range(n):
        if reset[b]:
            count[b] = 0
        if live[b] and count[b] % repeat == 0:
            due[m] = b
            m += 1
    actor_rows(due[:m], seed_of, obs, actor, held)
    for b in range(n):
        count[b] += 1
        u[b, 0] = held[b, 0] * scale
        u[b, 1] = held[b, 1] * scale
    if has_base:
        combine_rows(FIRST_ROW, n, obs, u, base_u, cfg, u)
    bound_rows(u, limit)


@jit
def before_agent_control(env, acc, check):
    """:func:`nsmooth_envs.closed_loop.before_control` with the observation range checked per row:
    ``check = (obs, reset, low, high, t_col, half_dt, refused, seen, was_active, group)``; an
    active row outside the range is flagged in ``refused (n,)`` and the call returns
    :data:`~nsmooth_envs.closed_loop.REFUSED` (one agent: the driver asks ``predict`` for its
    error) or, for a ``group`` of seeds, :data:`~nsmooth_envs.closed_loop.FAULT` (the group fails a
    refused seed alone; the loop then keeps the observations and the active rows in ``seen``,
    ``was_active`` for the failure handler, :func:`_keep`)."""
    noise_pos, noisy, chunk = env[1][7], env[5][0], env[5][1]
    active = acc[1]
    obs, reset, low, high, t_col, half_dt, refused = (
        check[0],
        check[1],
        check[2],
        check[3],
        check[4],
        check[5],
        check[6],
    )
    code = OK
    for b in range(obs.shape[0]):
        if active[b] and noisy and noise_pos[b] >= chunk:
            return REFILL
    for b in range(obs.shape[0]):
        reset[b] = obs[b, t_col] < half_dt
        refused[b] = False
        if not active[b]:
            continue
        for c in range(obs.shape[1]):
            if not (low[c] <= obs[b, c] <= high[c]):
                refused[b] = True
                code = FAULT if check[9] else REFUSED
    return code


@jit
def _keep(check, active):
    """What a group's failure handler reads: the observations and the active rows."""
    check[7][...] = check[0]
    check[8][...] = active


@jit
def _clean(active, u, fault, refused):
    """Whether every active row came out clean: not refused, no base fault, finite torques."""
    for b in range(u.shape[0]):
        if active[b] and (
            refused[b] or fault[b] != 0 or not (math.isfinite(u[b, 0]) and math.isfinite(u[b, 1]))
        ):
            return False
    return True


@jit
def agent_loop(k0, k1, last, skip, env, acc, check, ctrl):
    """Steps ``[k0, k1)`` of a plain agent and the env together; ``ctrl = (ag, u, fault, live,
    zero)`` (``zero``: the ``(n, 2)`` base torque of a plain agent); returns ``(k, code)``."""
    obs, reset, refused = check[0], check[1], check[6]
    ag, u, fault, live, zero = ctrl
    for k in range(k0, k1):
        if not (skip and k == k0):
            code = before_agent_control(env, acc, check)
            if code == REFILL or code == REFUSED:
                return k, code
            agent_rows(obs, reset, live, ag, zero, False, u)
            if code == FAULT or not _clean(acc[1], u, fault, refused):
                _keep(check, acc[1])
                return k, FAULT
        if step_and_measure(env, u, k, last, acc) == 0:
            return k + 1, ENDED
    return k1, OK


@jit
def agent_classical_loop(k0, k1, last, skip, env, acc, check, ctrl):
    """Steps ``[k0, k1)`` of a residual agent over a classical law and the env together;
    ``ctrl = (ag, u, fault, live, base)`` (``base``: the law's kernel arguments, its torques
    ``base[6]``); returns ``(k, code)``."""
    obs, reset, refused = check[0], check[1], check[6]
    ag, u, fault, live, base = ctrl
    for k in range(k0, k1):
        if not (skip and k == k0):
            code = before_agent_control(env, acc, check)
            if code == REFILL or code == REFUSED:
                return k, code
            classical_rows(FIRST_ROW, obs.shape[0], obs, reset, base)
            agent_rows(obs, reset, live, ag, base[6], True, u)
            # committed whatever comes next: the seeds that go on need their base's step; a seed
            # (or a lone agent) that fails here is not stepped again, so its rows' state is unused
            classical_commit(base)
            if code == FAULT or not _clean(acc[1], u, base[7], refused):
                _keep(check, acc[1])
                return k, FAULT
        if step_and_measure(env, u, k, last, acc) == 0:
            return k + 1, ENDED
    return k1, OK


@jit
def agent_dsc_loop(k0, k1, last, skip, env, acc, check, ctrl):
    """Steps ``[k0, k1)`` of a residual agent over the DSC and the env together;
    ``ctrl = (ag, u, fault, live, base, edges)`` (``base``: :func:`dsc_rows`' groups, its torques
    and faults ``base[3][0]``, ``base[3][2]``; ``edges``: the seeds' row ranges ``[edges[s],
    edges[s + 1])``, each a call of the DSC's rows of its own, as each seed's base runs in
    ``predict``: the DSC's rows stop at a refused observation in their range, which must not stop
    another seed's, and a failed seed's are not run); returns ``(k, code)``."""
    obs, reset, refused = check[0], check[1], check[6]
    ag, u, fault, live, base, edges = ctrl
    law, nets, state, out = base
    for k in range(k0, k1):
        if not (skip and k == k0):
            code = before_agent_control(env, acc, check)
            if code == REFILL or code == REFUSED:
                return k, code
            for seed in range(edges.shape[0] - 1):
                if live[edges[seed]]:
                    dsc_rows(edges[seed], edges[seed + 1], obs, reset, law, nets, state, out)
            agent_rows(obs, reset, live, ag, out[0], True, u)
            if code == FAULT or not _clean(acc[1], u, out[2], refused):
                _keep(check, acc[1])
                return k, FAULT
        if step_and_measure(env, u, k, last, acc) == 0:
            return k + 1, ENDED
    return k1, OK
