"""The compiled loops that advance and observe a batch of tracking tasks, block by block.

:class:`~nsmooth_envs.core.TrackingCore` hands them three groups of arrays (plain tuples: a
tuple argument costs numba's dispatcher no more than its items would):

* ``task = (layout, dt, substeps, n_steps, ref_kind, sensor, terminate_on_violation,
  reward_kind, charge_discount)``: the configuration (``reward_kind``: the index of the env's
  ``reward_type``; ``charge_discount``: the terminal charge's, :func:`~nsmooth_envs.task.terminal_charge`);
  ``layout`` holds the plant's id and the offsets of its ``friction`` and ``deadzone`` blocks,
  ``torque_limit`` and ``joint_limit`` in its flat parameters; ``sensor`` the measurement model
  (:data:`~nsmooth_envs.task.SENSOR`: noise stds, encoder resolution);
* ``state = (x, steps, p, ref, fun, branch, noise_buf, noise_pos, actuator, seen)``: every env's
  state, rows of batch arrays (states, step counts, parameters, reference coefficients, funnel
  parameters and branch, pre-drawn measurement noise and the position in it, the commands the
  actuator has yet to apply ``(n, action_delay, 2)``, the last quantised angles ``(n, 2)``);
* the call's action, masks and outputs.

The envs go through in blocks of :data:`~nsmooth_envs.lanes.LANES`, copied fields first so that
RK4 and the task's arithmetic run as vector loops over the block. A lane's result depends
neither on the other lanes nor on the block's size, so env ``k`` of a vector env equals the
single env bitwise. What is observed, paid and ended is :mod:`nsmooth_envs.task`'s. The stages
run once per block (:func:`_step`, :func:`_finish`, :func:`_observe`, RK4) are compiled functions of
their own, not inlined: inlining them is what made the kernels slow to compile
(:func:`~nsmooth_envs.compiled.jit_inline`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from .compiled import jit, jit_inline, jit_threads
from .funnel import bounds, xi
from .integrate import rk4_lanes
from .lanes import LANES, copy_fields, load_lanes, store_lane
from .nonsmooth import joint_torques, load_joint
from .plants import NX
from .references import SINES, reference_lanes
from .task import (
    INFO,
    OBS,
    SENSOR,
    STATUS,
    episode_status,
    physical_status,
    quantise,
    reward,
    terminal_charge,
    write_info,
    write_observation,
    write_time,
)

__all__ = ["LAYOUT", "layout_array", "step_rows", "step_threads", "observe_rows"]

LAYOUT = ("friction.sigma0", "deadzone.dr", "torque_limit", "joint_limit")
"""The parameter fields whose offsets ``task[0]`` (the layout array) holds after the plant's id,
in this order (:func:`layout_array` makes it)."""
_PLANT_ID, _FRICTION_AT, _DEADZONE_AT, _TORQUE_LIMIT_AT, _JOINT_LIMIT_AT = range(1 + len(LAYOUT))


def layout_array(plant_id: int, offsets: dict[str, int]) -> np.ndarray:
    """``task[0]``: the plant's id, then the offset of each :data:`LAYOUT` field in its flat
    parameters (``offsets``: :func:`nsmooth_envs.params.layout`)."""
    return np.array([plant_id, *(offsets[name] for name in LAYOUT)], dtype=np.int64)


@jit_inline
def _work_blocks(ref, ref_kind):
    """Work blocks of :func:`_observe`: times, reference (6 fields), funnel (branch and
    parameters, 5 fields per joint), observation, info (rows of one array of constant shape: with
    a row length known only at run time LLVM could not tell the rows apart, and the loops
    writing them ran 1.6x slower), and a fields-first block of the sine coefficients
    ``ref (n, 2, L)`` of a lane block (2 L fields; empty for other references, whose L can be
    large)."""
    wide = np.empty((5, max(OBS.size, INFO.size, 10) * LANES))
    coef = np.empty(ref.shape[1] * ref.shape[2] * LANES if ref_kind == SINES else 0)
    return wide[3, :LANES], wide[4, : NX * LANES], wide[0], wide[1], wide[2], coef


@jit_inline
def _draw_noise(sensor, noise_buf, noise_pos, rows, live, m, noise):
    """The measurement noise (q and q̇ per joint, 4 fields) of the live lanes ``j < m`` from the
    pre-drawn ``noise_buf`` (one draw per lane and step), once per block: an inlined helper
    handed the noise arrays once per lane cost a reference count per lane (7 % of the step)."""
    noisy = sensor[SENSOR.std_q] > 0.0 or sensor[SENSOR.std_qdot] > 0.0
    for j in range(m):
        if live[j]:
            b = rows[j]
            k = noise_pos[b]
            for i in range(4):
                noise[i * LANES + j] = noise_buf[b, k, i] * sensor[i // 2] if noisy else 0.0
            if noisy:
                noise_pos[b] = k + 1


@jit
def _observe(task, state, blocks, lanes, work, obs, info):
    """Observation and the observed info fields (:data:`~nsmooth_envs.task.INFO_FIELDS`) of the
    live lanes of a block, into rows of ``obs`` and columns of ``info``.

    The arithmetic runs over the lanes innermost, into blocks; a last loop copies the live
    lanes into their rows. Every batch array is indexed in place: an array handed to an inlined
    helper costs an atomic reference count, and a view per env one more on the shared batch
    array, which the threads contend for.

    :param blocks: ``(x, u, command, p, noise)`` lane blocks: states, the torques acting, the
        commands issued (they differ under an action delay), parameters, noise
    :param lanes: ``(m, rows, live)``: lanes in use, their env rows, which are live
    """
    layout, dt, ref_kind, resolution = task[0], task[1], task[4], task[5][SENSOR.resolution]
    steps, ref, fun, branch, seen = state[1], state[3], state[4], state[5], state[9]
    x, u, command, p, noise = blocks
    m, rows, live = lanes
    times, reference, funnel, ob, ib, coef = work
    for j in range(m):
        b = rows[j]
        times[j] = steps[b] * dt
        for i in range(2):
            funnel[5 * i * LANES + j] = branch[b, i]
            for k in range(4):
                funnel[(5 * i + 1 + k) * LANES + j] = fun[b, i, k]
    reference_lanes(ref_kind, ref, rows, m, times, LANES, reference, coef)
    for i in range(2):
        f = 5 * i * LANES
        for j in range(m):
            yd = (
                reference[3 * i * LANES + j],
                reference[(3 * i + 1) * LANES + j],
                reference[(3 * i + 2) * LANES + j],
            )
            walls = bounds(
                times[j],
                funnel[f + j],
                funnel[f + LANES + j],
                funnel[f + 2 * LANES + j],
                funnel[f + 3 * LANES + j],
                funnel[f + 4 * LANES + j],
            )
            q, v = x[i * LANES + j], x[(2 + i) * LANES + j]
            measured = (q + noise[i * LANES + j], v + noise[(2 + i) * LANES + j])
            e = q - yd[0]
            joint = load_joint(p, LANES, j, i, layout[_FRICTION_AT], layout[_DEADZONE_AT])
            _, friction, applied = joint_torques(v, x[(4 + i) * LANES + j], u[i * LANES + j], joint)
            write_observation(ob, LANES, j, i, measured, yd, walls)
            write_info(
                ib,
                LANES,
                j,
                i,
                e,
                (walls[0], walls[1]),
                xi(e, walls[0], walls[1]),
                (command[i * LANES + j], applied, friction),
            )
    if resolution > 0.0:  # after the loop above, which stays branch-free (it vectorizes)
        _encoder_readings(x, noise, (m, rows, live), seen, (resolution, dt), ob)
    for j in range(m):
        write_time(ob, LANES, j, times[j])
        ib[INFO.cost * LANES + j] = ib[INFO.violation * LANES + j] + ib[(INFO.violation + 1) * LANES + j]
    for j in range(m):
        if live[j]:
            b = rows[j]
            for k in range(OBS.size):
                obs[b, k] = ob[k * LANES + j]
    for k in range(INFO.observed):
        for j in range(m):
            if live[j]:
                info[k, rows[j]] = ib[k * LANES + j]


@jit_inline
def _encoder_readings(x, noise, lanes, seen, encoder, ob):
    """An encoder's readings replace the measured q and q̇ of the lanes' observations [A17]: the
    nearest count (plus noise), and the counts' difference over the period as the velocity; the
    errors ``e``, ``e_dot`` follow. The live lanes' counts are kept in ``seen``."""
    m, rows, live = lanes
    resolution, dt = encoder
    for i in range(2):
        o = i * OBS.per_joint
        for j in range(m):
            counts = quantise(x[i * LANES + j], resolution)
            q = counts + noise[i * LANES + j]
            v = (counts - seen[rows[j], i]) / dt + noise[(2 + i) * LANES + j]
            ob[(o + OBS.e) * LANES + j] = q - ob[(o + OBS.yd) * LANES + j]
            ob[(o + OBS.e_dot) * LANES + j] = v - ob[(o + OBS.yd_dot) * LANES + j]
            ob[(o + OBS.q) * LANES + j], ob[(o + OBS.qdot) * LANES + j] = q, v
            if live[j]:
                seen[rows[j], i] = counts


@jit
def _finish(task, state, blocks, lanes, previous, work, obs, info):
    """After a control period of the live lanes of a block: their status, observation, info and
    reward (:mod:`nsmooth_envs.task`). A lane whose state became non-finite is put back to
    ``previous``, its state before the period: a NaN is never observed.

    :param blocks: ``(x, u, command, p, noise, status)`` lane blocks
    """
    n_steps, sensor, terminate_on_violation, kind = task[3], task[5], task[6], task[7]
    layout = task[0]
    steps, noise_buf, noise_pos = state[1], state[6], state[7]
    x, u, command, p, noise, status = blocks
    m, rows, live = lanes
    for j in range(m):
        if not live[j]:
            continue
        steps[rows[j]] += 1
        finite = True
        for i in range(NX):
            if not math.isfinite(x[i * LANES + j]):
                finite = False
        if not finite:
            for i in range(NX):
                x[i * LANES + j] = previous[i * LANES + j]
        status[j] = physical_status(finite, x[j], x[LANES + j], p[layout[_JOINT_LIMIT_AT] * LANES + j])
    _draw_noise(sensor, noise_buf, noise_pos, rows, live, m, noise)
    _observe(task, state, (x, u, command, p, noise), lanes, work, obs, info)
    for j in range(m):
        if not live[j]:
            continue
        b = rows[j]
        r = reward(
            kind,
            info[INFO.xi, b],
            info[INFO.xi + 1, b],
            info[INFO.violation, b],
            info[INFO.violation + 1, b],
            command[j],
            command[LANES + j],
            p[layout[_TORQUE_LIMIT_AT] * LANES + j],
        )
        code = episode_status(status[j], info[INFO.cost, b], terminate_on_violation)
        if code != STATUS.ok:
            r += terminal_charge(code, n_steps - steps[b], kind, task[8])
        info[INFO.reward, b] = r
        info[INFO.status, b] = code


@jit_inline
def _actuate(actuator, lanes, command, torque):
    """One control period of a delayed actuator [A16], for the live lanes: it applies the
    oldest command it holds and takes this period's (``actuator (n, d, 2)``, oldest first; zero
    before the first ``d`` commands)."""
    m, rows, live = lanes
    delay = actuator.shape[1]
    for j in range(m):
        if live[j]:
            b = rows[j]
            for i in range(2):
                torque[i * LANES + j] = actuator[b, 0, i]
                for k in range(delay - 1):
                    actuator[b, k, i] = actuator[b, k + 1, i]
                actuator[b, delay - 1, i] = command[i * LANES + j]


@jit_inline
def _first_bad_action(lo, hi, u, active, held):
    """The first active row in ``[lo, hi)`` with a non-finite action, or -1; zeroes ``held``."""
    for b in range(lo, hi):
        if active[b] and not (math.isfinite(u[2 * b]) and math.isfinite(u[2 * b + 1])):
            return b
        held[b] = 0
    return -1


@jit
def step_rows(
    lo,
    hi,
    layout,
    dt,
    substeps,
    n_steps,
    ref_kind,
    sensor,
    terminate_on_violation,
    reward_kind,
    charge_discount,
    x,
    steps,
    p,
    ref,
    fun,
    branch,
    noise_buf,
    noise_pos,
    actuator,
    seen,
    u,
    active,
    uniform,
    repeat,
    held,
    obs,
    info,
):
    """``repeat`` control periods under the same action for the active rows in ``[lo, hi)``;
    returns the first row with a non-finite action (then nothing is modified), or -1. ``u``:
    the torques flat, env ``b``'s at ``u[2 b]``, ``u[2 b + 1]`` (a single env's action as it is).

    Flat parameters: numba's dispatcher types a tuple argument in Python, 0.3–0.6 µs a call more
    than the same items passed one by one (5 % of a single env's step). They are grouped into
    ``task`` and ``state`` (the module docstring) at once, as :func:`_step` takes them.
    """
    task = (
        layout, dt, substeps, n_steps, ref_kind, sensor, terminate_on_violation, reward_kind, charge_discount
    )  # fmt: skip
    state = (x, steps, p, ref, fun, branch, noise_buf, noise_pos, actuator, seen)
    return _step(lo, hi, task, state, u, active, uniform, repeat, held, obs, info)


@jit
def _step(lo, hi, task, state, u, active, uniform, repeat, held, obs, info):
    """:func:`step_rows` on grouped arguments. ``uniform``: every row of the parameters is the
    same, so their block is filled once. A row's repeat stops early at the step that terminates
    or truncates its episode. Its info column is the last step's, except that reward and cost are
    the sums over the steps taken; ``held[b]`` is how many were taken.
    """
    bad = _first_bad_action(lo, hi, u, active, held)
    if bad >= 0:
        return bad
    layout, dt, substeps, n_steps = task[0], task[1], task[2], task[3]
    x, steps, p, actuator = state[0], state[1], state[2], state[8]
    # Work blocks: rows of a few 2-D arrays (a row of a C array stays contiguous to numba, so the
    # loops still vectorize; a single env calls this at every step, and each allocation costs
    # about 0.1 µs, a quarter of a plant step)
    five = np.empty((5, NX * LANES))
    block, previous, stage, total, slope = five[0], five[1], five[2], five[3], five[4]
    narrow = np.empty((3, 4 * LANES))
    command, noise = narrow[0], narrow[1]
    delayed = actuator.shape[1] > 0
    torque = narrow[2] if delayed else command  # the torque acting: the command, or an older one
    params = np.empty(p.shape[1] * LANES)
    work = _work_blocks(state[3], task[4])
    sums = np.empty((2, LANES))
    reward_sum, cost_sum = sums[0], sums[1]
    ints = np.empty((3, LANES), dtype=np.int64)
    rows, live, status = ints[0], ints[1], ints[2]
    if uniform:  # as many lanes as a block of this range can fill
        for j in range(min(LANES, hi - lo)):
            rows[j] = lo
        load_lanes(p, rows, min(LANES, hi - lo), params)
    b = lo
    while b < hi:
        m = 0
        while b < hi and m < LANES:
            if active[b]:
                rows[m] = b
                m += 1
            b += 1
        load_lanes(x, rows, m, block)
        if not uniform:
            load_lanes(p, rows, m, params)
        for j in range(m):
            u_max = params[layout[_TORQUE_LIMIT_AT] * LANES + j]
            for i in range(2):
                command[i * LANES + j] = min(max(u[2 * rows[j] + i], -u_max), u_max)
            live[j], reward_sum[j], cost_sum[j] = 1, 0.0, 0.0
        lanes = (m, rows, live)
        for _ in range(repeat):
            if delayed:
                _actuate(actuator, lanes, command, torque)
            copy_fields(block, previous, NX, m)
            rk4_lanes(
                layout[_PLANT_ID], block, torque, params, dt / substeps, substeps, m, stage, total, slope
            )
            _finish(
                task, state, (block, torque, command, params, noise, status), lanes, previous, work, obs, info
            )
            running = 0
            for j in range(m):
                if not live[j]:
                    continue  # its episode ended earlier in the repeat; its lane is discarded
                row = rows[j]
                reward_sum[j] += info[INFO.reward, row]
                cost_sum[j] += info[INFO.cost, row]
                held[row] += 1
                if info[INFO.status, row] != STATUS.ok or steps[row] >= n_steps:
                    live[j] = 0
                    store_lane(block, j, row, x)
                else:
                    running += 1
            if running == 0:
                break
        for j in range(m):
            info[INFO.reward, rows[j]], info[INFO.cost, rows[j]] = reward_sum[j], cost_sum[j]
            if live[j]:
                store_lane(block, j, rows[j], x)
    return -1


@jit_threads
def step_threads(edges, *args):
    """:func:`step_rows` on the row ranges ``edges`` in numba's threads (see
    :func:`~nsmooth_envs.compiled.run_rows`)."""
    out = np.empty(edges.shape[0] - 1, dtype=np.int64)
    for t in prange(edges.shape[0] - 1):
        out[t] = step_rows(edges[t], edges[t + 1], *args)
    return out


@jit
def observe_rows(task, state, rows, obs, info):
    """First observation and info of the envs ``rows`` (just reset; zero torque, reward 0,
    status ok; with an encoder, ``seen`` already holds the rows' first counts: velocity 0)."""
    x, p, sensor, noise_buf, noise_pos = state[0], state[2], task[5], state[6], state[7]
    block, params = np.empty(NX * LANES), np.empty(p.shape[1] * LANES)
    narrow = np.empty((2, 4 * LANES))
    zero, noise = narrow[0], narrow[1]
    zero[:] = 0.0
    lane, live = np.empty(LANES, dtype=np.int64), np.ones(LANES, dtype=np.int64)
    work = _work_blocks(state[3], task[4])
    for start in range(0, rows.shape[0], LANES):
        m = min(LANES, rows.shape[0] - start)
        for j in range(m):
            b = rows[start + j]
            lane[j] = b
            info[INFO.reward, b] = 0.0
            info[INFO.status, b] = STATUS.ok
        _draw_noise(sensor, noise_buf, noise_pos, lane, live, m, noise)
        load_lanes(x, lane, m, block)
        load_lanes(p, lane, m, params)
        _observe(task, state, (block, zero, zero, params, noise), (m, lane, live), work, obs, info)
