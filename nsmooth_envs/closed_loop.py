"""The closed loop compiled whole: env and controller stepped together over whole episodes, with
no Python per step (docs/performance.md#fused-loop).

:func:`nsmooth_envs.evaluation.rollout` runs a policy this way when the policy offers a compiled
loop (``policy.closed_loop(n)``, a :class:`Fused`; the DSC family, every classical law,
FUNNEL-CT-KF and the classical laws behind the Kalman estimator of :mod:`nsmooth.controllers`
do) and the env is an nsmooth env as ``gymnasium.make`` / ``gymnasium.make_vec`` return it (a
recorded rollout included); otherwise step by step through ``predict``. Both give the same
metrics bitwise (tests/test_closed_loop.py): the compiled loop runs the same kernels on the same
arrays, the env's :func:`~nsmooth_envs.kernel.step_rows` and the controller's own, and measures
with the same :func:`accumulate`.

A controller family writes its loop as a module-level compiled function (numba caches those, not
closures or functions handed in as arguments), ``loop(k0, k1, last, skip, env, acc, check,
ctrl)``: for each step ``k`` of ``[k0, k1)``, unless ``skip`` holds for the first one,
:func:`before_control`, the controller's own kernel on ``check``'s observations, and
:func:`control_ok` on its torques; then :func:`step_and_measure` (``nsmooth.controllers.dsc.loop``
is one, in 20 lines), returning ``(k, code)``: the step it stopped at and why (:data:`OK` the
chunk is done, :data:`ENDED` every episode ended, :data:`REFILL` the measurement noise needs new draws before
step ``k``, :data:`REFUSED` an active row's observation is outside the policy's range before step
``k``'s control, :data:`FAULT` step ``k``'s control faulted, the env not yet stepped). The driver
(:func:`run`) handles each in Python and re-enters.

The argument groups (plain tuples):

* ``env = (task, state, uniform, held, info, noise, obs)``: the core's kernel arguments
  (:meth:`~nsmooth_envs.core.TrackingCore.loop_arguments`), an info block, ``noise = (noisy,
  chunk)`` and the observations the step writes (``check[0]``);
* ``acc = (sums, active, end_code, dt, transient, u_bound, scratch, traces)``: the accumulator's
  running sums and active rows (:class:`~nsmooth_envs.evaluation.MetricAccumulator`), each row's
  status when its episode ended, ``scratch = (e, xi, viol, u)`` ``(n, 2)`` buffers and the
  per-step traces (:func:`new_traces`; kept for a recorded rollout);
* ``check = (obs, reset, low, high, t_col, half_dt, *extra)``: the observations (updated in place
  by the env step), the controller's restart flags, the policy's observation range, the time
  column and half a control period, then what the policy's :attr:`Fused.check` adds (a trained
  agent's loop: :mod:`nsmooth.agents.rl.loop`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker

from .compiled import jit
from .core import NOISE_CHUNK, TrackingCore
from .env import TrackingEnv
from .kernel import step_rows
from .task import INFO, OBS_NAMES, STATUS
from .traces import TRACE_FIELDS
from .vector import TrackingVectorEnv

__all__ = [
    "Fused",
    "OK",
    "FIRST_ROW",
    "ENDED",
    "REFILL",
    "REFUSED",
    "FAULT",
    "accumulate",
    "before_control",
    "control_ok",
    "step_and_measure",
    "record",
    "new_traces",
    "traces_of",
    "core_of",
    "run",
]

OK = 0
"""A compiled loop's chunk of steps is done."""
ENDED = 1
"""Every episode ended."""
REFILL = 2
"""An active row has used its measurement-noise draws up: refill before the step."""
REFUSED = 3
"""An active row observes outside the policy's range, before the step's control."""
FAULT = 4
"""The step's control faulted (or gave a torque that is not finite); the env not yet stepped."""

FIRST_ROW = np.int64(0)
"""Where a compiled loop's row kernels start, as an int64 and not the literal ``0``: numba compiles
a callee once per argument type, a literal ``0`` a type of its own, so a loop calling
``kernel(0, n, ...)`` compiled a second copy of each kernel beside the one ``predict`` and the env
call from Python with an int (the env's step and the DSC's rows, ~30 s of a cold start)."""
ONE_PERIOD = np.int64(1)
"""The env's ``repeat`` in a compiled loop, for the same reason."""

CHUNK = 100
"""Steps per entry into a compiled loop: progress is reported this often (as ``rollout`` does)."""


class Fused(NamedTuple):
    """A policy's compiled loop for ``n`` envs (what ``policy.closed_loop(n)`` returns)."""

    loop: Any
    """The module-level compiled loop (module docstring)."""
    args: tuple
    """Its ``ctrl`` group: the controller's kernel arguments."""
    state: Any
    """The controller state the loop advances (``policy.state`` afterwards, as ``predict(obs)``
    leaves it)."""
    torques: np.ndarray
    """The ``(n, 2)`` array the controller writes its torques into."""
    low: np.ndarray
    """The policy's observation range, low ends ``(obs_dim,)``."""
    high: np.ndarray
    """The high ends."""
    half_dt: float
    """An observation with ``t`` below it starts an episode (half the policy's control period, as
    ``predict`` restarts)."""
    failure: Callable[[], np.ndarray]
    """Called when the loop stops on :data:`FAULT`: raises what ``predict`` would have raised, or
    returns the rows the controller zeroed (safe mode)."""
    check: tuple = ()
    """More of the ``check`` group, after its six (a trained agent's loop: the per-row refusals
    and what its failure handler reads, :mod:`nsmooth.agents.rl.loop`)."""


@jit
def accumulate(lo, hi, e, xi, viol, u, active, dt, transient, u_bound, sums):
    """One step of every metric for the active rows of ``[lo, hi)`` (the definitions of
    :mod:`nsmooth_envs.evaluation`); ``sums`` is :attr:`MetricAccumulator.sums`; a torque at or
    beyond ``u_bound`` counts as saturated."""
    (
        steps,
        steps_ss,
        sum_e2,
        sum_e2_ss,
        max_abs_e_ss,
        max_xi,
        violation_steps,
        violation_steps_ss,
        first_exit,
        sum_u2,
        tv_u,
        peak_u,
        u_prev,
        saturated_steps,
    ) = sums
    for b in range(lo, hi):
        if not active[b]:
            continue
        steps[b] += 1
        t = steps[b] * dt
        steady = t > transient + 1e-9 * dt
        if steady:
            steps_ss[b] += 1
        if viol[b, 0] or viol[b, 1]:
            violation_steps[b] += 1
            if steady:
                violation_steps_ss[b] += 1
            if math.isnan(first_exit[b]):
                first_exit[b] = t
        if abs(u[b, 0]) >= u_bound or abs(u[b, 1]) >= u_bound:
            saturated_steps[b] += 1
        for j in range(2):
            e2 = e[b, j] * e[b, j]
            sum_e2[b, j] += e2
            if steady:
                sum_e2_ss[b, j] += e2
                max_abs_e_ss[b, j] = max(max_abs_e_ss[b, j], abs(e[b, j]))
            max_xi[b, j] = max(max_xi[b, j], xi[b, j])
            sum_u2[b, j] += u[b, j] * u[b, j]
            tv_u[b, j] += abs(u[b, j] - u_prev[b, j])
            peak_u[b, j] = max(peak_u[b, j], abs(u[b, j]))
            u_prev[b, j] = u[b, j]


@jit
def before_control(env, acc, check):
    """Before a step's control: :data:`REFILL` when an active row has used its noise draws up,
    :data:`REFUSED` when an active row observes outside ``[low, high]`` (as ``predict`` refuses),
    else :data:`OK` with ``reset`` set where an episode starts (``t`` below half a period, as
    ``predict`` restarts a controller)."""
    noise_pos, noisy, chunk = env[1][7], env[5][0], env[5][1]
    active = acc[1]
    obs, reset, low, high, t_col, half_dt = check
    for b in range(obs.shape[0]):
        if not active[b]:
            continue
        if noisy and noise_pos[b] >= chunk:
            return REFILL
        for c in range(obs.shape[1]):
            if not (low[c] <= obs[b, c] <= high[c]):
                return REFUSED
    for b in range(obs.shape[0]):
        reset[b] = obs[b, t_col] < half_dt
    return OK


@jit
def control_ok(active, u, fault):
    """Whether every active row's control came out clean: no fault code, finite torques."""
    for b in range(u.shape[0]):
        if active[b] and (fault[b] != 0 or not (math.isfinite(u[b, 0]) and math.isfinite(u[b, 1]))):
            return False
    return True


_TRACED_INFO = (
    INFO.tracking_error,
    INFO.funnel_upper,
    INFO.funnel_lower,
    INFO.xi,
    INFO.commanded_torque,
    INFO.applied_torque,
    INFO.friction_torque,
)
"""The info rows of the traces after ``q`` and ``yd``, in :data:`~nsmooth_envs.traces.TRACE_FIELDS`' order."""


def new_traces(total: int, n: int, recording: bool) -> tuple:
    """The ``traces`` of an ``acc`` group: ``(recording, t (T,), values (T, 9, n, 2), violation
    (T, n, 2), q_cols, yd_cols)``, the values in :data:`~nsmooth_envs.traces.TRACE_FIELDS`' order
    (empty arrays when not recording)."""
    steps = total if recording else 0
    q_cols = np.array([OBS_NAMES.index(f"q_{j}") for j in range(2)], dtype=np.int64)
    yd_cols = np.array([OBS_NAMES.index(f"yd_{j}") for j in range(2)], dtype=np.int64)
    values = np.zeros((steps, 2 + len(_TRACED_INFO), n, 2))
    return recording, np.zeros(steps), values, np.zeros((steps, n, 2), dtype=bool), q_cols, yd_cols


def traces_of(traces: tuple) -> dict[str, np.ndarray]:
    """The traces as :func:`~nsmooth_envs.evaluation.rollout` returns them: ``{field: (T, n, 2)}``
    (views of the one array the loop writes) and ``t``."""
    _, t, values, violation, _, _ = traces
    named = [f for f in TRACE_FIELDS if f not in ("t", "violation")]
    return {"t": t, **{f: values[:, i] for i, f in enumerate(named)}, "violation": violation}


@jit
def record(k, dt, info, obs, active, traces):
    """Step ``k``'s traces of the active rows: what :func:`nsmooth_envs.traces.record_step` keeps
    (a row's values after its episode ended are its last ones once the traces are finished)."""
    t, values, violation, q_cols, yd_cols = traces[1], traces[2], traces[3], traces[4], traces[5]
    t[k] = (k + 1) * dt
    for b in range(obs.shape[0]):
        if not active[b]:
            continue
        for j in range(2):
            values[k, 0, b, j] = obs[b, q_cols[j]]
            values[k, 1, b, j] = obs[b, yd_cols[j]]
            for f in range(len(_TRACED_INFO)):
                values[k, 2 + f, b, j] = info[_TRACED_INFO[f] + j, b]
            violation[k, b, j] = info[INFO.violation + j, b] != 0.0


@jit
def step_and_measure(env, u, k, last, acc):
    """Step ``k`` of the env's active rows under torques ``u (n, 2)``, then measure it: the
    metrics (:func:`accumulate`) and the rows whose episode ended (terminated, truncated, or
    ``k == last``; their status in ``end_code``). Returns the rows still active."""
    task, state, uniform, held, info = env[0], env[1], env[2], env[3], env[4]
    sums, active, end_code, dt, transient, u_bound, scratch, traces = acc
    e, xi, viol, uc = scratch
    obs = env[6]
    n = u.shape[0]
    step_rows(
        FIRST_ROW,
        n,
        task[0],
        task[1],
        task[2],
        task[3],
        task[4],
        task[5],
        task[6],
        task[7],
        task[8],
        state[0],
        state[1],
        state[2],
        state[3],
        state[4],
        state[5],
        state[6],
        state[7],
        state[8],
        state[9],
        u.reshape(-1),
        active,
        uniform,
        ONE_PERIOD,
        held,
        obs,
        info,
    )
    for b in range(n):
        for j in range(2):
            e[b, j] = info[INFO.tracking_error + j, b]
            xi[b, j] = info[INFO.xi + j, b]
            viol[b, j] = info[INFO.violation + j, b] != 0.0
            uc[b, j] = info[INFO.commanded_torque + j, b]
    if traces[0]:
        record(k, dt, info, obs, active, traces)
    accumulate(FIRST_ROW, n, e, xi, viol, uc, active, dt, transient, u_bound, sums)
    left = 0
    for b in range(n):
        if not active[b]:
            continue
        status = int(info[INFO.status, b])
        if status != STATUS.ok:
            end_code[b] = status
        if status != STATUS.ok or state[1][b] >= task[3] or k == last:
            active[b] = False
        else:
            left += 1
    return left


_PASSIVE = (OrderEnforcing, PassiveEnvChecker)  # what gymnasium.make puts around an env


def core_of(env: Any) -> TrackingCore | None:
    """The env's :class:`~nsmooth_envs.core.TrackingCore` when stepping it directly is what
    ``env.step`` does: an nsmooth vector env, or a single env under only the wrappers
    ``gymnasium.make`` adds, with no ``"human"`` rendering; else None (a wrapper may change what a
    step means)."""
    if getattr(env, "render_mode", None) == "human":
        return None
    if type(env) is TrackingVectorEnv:
        return env.core
    while type(env) in _PASSIVE:
        env = env.env
    return env.core if type(env) is TrackingEnv else None


def run(
    fused: Fused,
    core: TrackingCore,
    obs: np.ndarray,
    accumulator: Any,
    total: int,
    on: dict[str, Callable],
    traces: tuple,
) -> np.ndarray:
    """Drive ``fused.loop`` over ``total`` steps from ``obs (n, obs_dim)`` (after the env's reset).

    :param accumulator: the :class:`~nsmooth_envs.evaluation.MetricAccumulator` it measures into
    :param on: the driver's callbacks: ``progress(step, total)`` (or None), ``refused(obs)``
        (an observation the policy refuses: fail every active row as ``predict`` would),
        ``failed(exc)`` (the control raised: every active row fails), ``faulted(rows)`` (safe
        mode: those rows fail, the others go on)
    :param traces: :func:`new_traces`
    :return: each row's status code where its episode terminated (0 elsewhere)
    """
    n = core.n
    end_code = np.zeros(n, dtype=np.int64)
    scratch = (np.empty((n, 2)), np.empty((n, 2)), np.zeros((n, 2), dtype=bool), np.empty((n, 2)))
    env = (*core.loop_arguments(), np.empty((INFO.size, n)), (core.noisy, NOISE_CHUNK), obs)
    acc = (
        accumulator.sums,
        accumulator.active,
        end_code,
        accumulator.dt,
        accumulator.transient,
        accumulator.u_bound,
        scratch,
        traces,
    )
    t_col = OBS_NAMES.index("t")
    check = (obs, np.ones(n, dtype=bool), fused.low, fused.high, t_col, fused.half_dt, *fused.check)
    k, skip = 0, False
    while k < total:
        stop = min(total, (k // CHUNK + 1) * CHUNK)
        k, code = fused.loop(k, stop, total - 1, skip, env, acc, check, fused.args)
        skip = False
        if code == OK and on["progress"] is not None:
            on["progress"](k, total)
        elif code == ENDED:  # (the loop through predict reports a chunk's end and the last step)
            if on["progress"] is not None and (k % CHUNK == 0 or k == total):
                on["progress"](k, total)
            break
        elif code == REFILL:
            core.refill_noise()
        elif code == REFUSED:
            on["refused"](obs)
            break
        elif code == FAULT:
            try:
                rows = fused.failure()
            except Exception as exc:  # what predict raised: every active row fails, the run ends
                on["failed"](exc)
                break
            on["faulted"](rows)
            skip = True  # the control of step k ran: its env step is next
    return end_code
