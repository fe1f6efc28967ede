"""The task, batched: plant + reference + funnel + reward for ``n`` envs at once.

:class:`TrackingCore` owns the state arrays of ``n`` independent envs and advances them with one
compiled kernel per control period. :class:`~nsmooth_envs.env.TrackingEnv` is a core of one,
:class:`~nsmooth_envs.vector.TrackingVectorEnv` a core of ``num_envs``: the physics, the funnel
and the reward run through the same code for both, so env ``k`` of a vector env and a single env
with the same seed produce bitwise the same episode.

Time: the action is held over the control period ``dt`` (zero-order hold) and applied with **no
computation latency** (the observation at ``t`` and the torque over ``[t, t + dt)``); the funnel
and violation are evaluated at the control instants.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import prange

from ._compile import jit, jit_inline, jit_threads, run_rows, splits
from .funnel import PENDULUM_FUNNEL, SCORBOT_FUNNEL, FunnelParams, bounds, branch_from_error, xi
from .integrate import LANES, load_lanes, rk4_lanes, store_lane
from .nonsmooth import joint_torques
from .params import flatten, layout, randomization_mask
from .plants import NX, get_plant
from .references import SINES, Reference, evaluate_reference, make_reference, reference_lanes

__all__ = ["TrackingCore", "OBS_NAMES", "INFO_SLICES", "TERMINATION_REASONS", "REWARD_FIELD",
           "STATUS_FIELD"]

_PER_JOINT = ("q", "qdot", "yd", "yd_dot", "yd_ddot", "e", "e_dot",
              "upper", "lower", "upper_dot", "lower_dot")  # fmt: skip
OBS_NAMES: tuple[str, ...] = tuple(f"{f}_{i}" for i in range(2) for f in _PER_JOINT) + ("t",)
_NF = len(_PER_JOINT)
_NO = len(OBS_NAMES)

# Fields of the per-step info block the kernel writes, ``(fields, n)``: the envs turn them into
# `info` entries. Fields first, so that the vector env reads a field of every env as one
# contiguous row (a column of a row-major block touches a cache line per env; at 4096 envs, half
# of them written by the other thread's core, reading the status column cost 15 µs).
_INFO_FIELDS = (("tracking_error", 2), ("funnel_upper", 2), ("funnel_lower", 2), ("xi", 2),
                ("violation", 2), ("cost", 1), ("commanded_torque", 2), ("applied_torque", 2),
                ("friction_torque", 2), ("reward", 1), ("status", 1))  # fmt: skip
INFO_SLICES: dict[str, slice] = {}
_pos = 0
for _name, _width in _INFO_FIELDS:
    INFO_SLICES[_name] = slice(_pos, _pos + _width)
    _pos += _width
_NI = _pos
_E, _UP, _LO, _XI, _VIOL, _COST = 0, 2, 4, 6, 8, 10
_CMD, _APPLIED, _FRICTION, _REWARD, _STATUS = 11, 13, 15, 17, 18
assert [INFO_SLICES[k].start for k, _ in _INFO_FIELDS] == [
    _E, _UP, _LO, _XI, _VIOL, _COST, _CMD, _APPLIED, _FRICTION, _REWARD, _STATUS]
REWARD_FIELD, STATUS_FIELD = _REWARD, _STATUS

# status codes written by the kernel
_OK, _NONFINITE, _JOINT_LIMIT, _VIOLATED = 0, 1, 2, 3
TERMINATION_REASONS = ("", "nonfinite_state", "joint_limit", "funnel_violation")

# Reward (env docstrings): per output 1 − ξ² inside the funnel, −VIOLATION_PENALTY on or outside
# it, minus EFFORT_WEIGHT · mean((u/u_max)²). Inside always beats outside whatever the torque.
VIOLATION_PENALTY = 1.0
EFFORT_WEIGHT = 0.01
# The worst reward one step can give; a terminating step is charged it for every step left, so
# ending an episode early (falling, or violating with terminate_on_violation) never pays.
WORST_STEP_REWARD = -(2 * VIOLATION_PENALTY + EFFORT_WEIGHT)

_NOISE_CHUNK = 256  # measurement-noise draws are made this many steps at a time, per env


@jit_inline
def _observe(plant, x, u, p, m, rows, live, steps, dt, ref_kind, ref, fun, branch, noise, work,
             obs, info):  # fmt: skip
    """Observation and funnel/friction info of the live lanes ``j < m`` (env ``rows[j]``, at
    its time ``steps * dt``) of the flat fields-first blocks ``x`` (state), ``u`` (torque),
    ``p`` (parameters) and ``noise`` (q and q̇ noise per joint), into rows of ``obs`` and
    columns of ``info`` (fields first, see :data:`INFO_SLICES`).

    The arithmetic runs over the lanes innermost, into blocks; a last loop copies the live
    lanes into their rows. One call serves a whole block, and every batch array is indexed in
    place: an array handed to an inlined helper costs an atomic reference count, and a view per
    env one more on the shared batch array, which the threads contend for.

    :param work: :func:`_observe_work` blocks
    """
    times, reference, funnel, ob, ib, coef = work
    for j in range(m):
        b = rows[j]
        times[j] = steps[b] * dt
        for i in range(2):
            funnel[5 * i * LANES + j] = branch[b, i]
            for k in range(4):
                funnel[(5 * i + 1 + k) * LANES + j] = fun[b, i, k]
    reference_lanes(ref_kind, ref, rows, m, times, LANES, reference, coef)
    friction_at, deadzone_at = plant[1], plant[2]
    for i in range(2):
        o = i * _NF
        f = 5 * i * LANES
        for j in range(m):
            t = times[j]
            yd = reference[3 * i * LANES + j]
            yd_dot, yd_ddot = reference[(3 * i + 1) * LANES + j], reference[(3 * i + 2) * LANES + j]
            upper, lower, upper_dot, lower_dot = bounds(
                t, funnel[f + j], funnel[f + LANES + j], funnel[f + 2 * LANES + j],
                funnel[f + 3 * LANES + j], funnel[f + 4 * LANES + j])  # fmt: skip
            q, v = x[i * LANES + j], x[(2 + i) * LANES + j]
            q_meas, v_meas = q + noise[i * LANES + j], v + noise[(2 + i) * LANES + j]
            e = q - yd
            xi_i = xi(e, upper, lower)
            torque = u[i * LANES + j]
            _, friction, applied = joint_torques(v, x[(4 + i) * LANES + j], torque, p, LANES, j, i,
                                                 friction_at, deadzone_at)  # fmt: skip
            ob[o * LANES + j], ob[(o + 1) * LANES + j], ob[(o + 2) * LANES + j] = q_meas, v_meas, yd
            ob[(o + 3) * LANES + j], ob[(o + 4) * LANES + j] = yd_dot, yd_ddot
            ob[(o + 5) * LANES + j], ob[(o + 6) * LANES + j] = q_meas - yd, v_meas - yd_dot
            ob[(o + 7) * LANES + j], ob[(o + 8) * LANES + j] = upper, lower
            ob[(o + 9) * LANES + j], ob[(o + 10) * LANES + j] = upper_dot, lower_dot
            ib[(_E + i) * LANES + j], ib[(_UP + i) * LANES + j] = e, upper
            ib[(_LO + i) * LANES + j], ib[(_XI + i) * LANES + j] = lower, xi_i
            ib[(_VIOL + i) * LANES + j] = 1.0 if xi_i >= 1.0 else 0.0
            ib[(_CMD + i) * LANES + j], ib[(_APPLIED + i) * LANES + j] = torque, applied
            ib[(_FRICTION + i) * LANES + j] = friction
    for j in range(m):
        ob[2 * _NF * LANES + j] = times[j]
        ib[_COST * LANES + j] = ib[_VIOL * LANES + j] + ib[(_VIOL + 1) * LANES + j]
    for j in range(m):
        if live[j]:
            b = rows[j]
            for k in range(_NO):
                obs[b, k] = ob[k * LANES + j]
    for k in range(_REWARD):
        for j in range(m):
            if live[j]:
                info[k, rows[j]] = ib[k * LANES + j]


@jit_inline
def _observe_work(reference, ref, ref_kind):
    """Work blocks of :func:`_observe` besides ``reference`` (6 fields): times, funnel (branch
    and parameters, 5 fields per joint), observation, info (rows of one array of constant
    shape, see :func:`_step_rows`: with a row length known only at run time LLVM could not
    tell the rows apart, and the loops writing them ran 1.6x slower), and a fields-first block
    of the sine coefficients ``ref (n, 2, L)`` of a lane block (2 L fields; empty for other
    references, whose L can be large)."""
    wide = np.empty((4, max(_NO, _NI, 10) * LANES))
    coef = np.empty(ref.shape[1] * ref.shape[2] * LANES if ref_kind == SINES else 0)
    return wide[3, :LANES], reference, wide[0], wide[1], wide[2], coef


@jit_inline
def _noise_blocks():
    """Torque (2 fields) and measurement noise (4 fields) blocks."""
    narrow = np.empty((2, 4 * LANES))
    return narrow[0], narrow[1]


@jit_inline
def _finish(plant, x, previous, u, p, m, rows, live, steps, dt, n_steps, ref_kind, ref, fun,
            branch, noise_std, noise_buf, noise_pos, terminate_on_violation, status, noise, work,
            obs, info):  # fmt: skip
    """After a control period of the live lanes of a block: status, observation, info,
    reward (``status``, ``noise`` and ``work`` are work blocks)."""
    for j in range(m):
        if not live[j]:
            continue
        b = rows[j]
        steps[b] += 1
        code = _OK
        for i in range(NX):
            if not math.isfinite(x[i * LANES + j]):
                code = _NONFINITE
        q_max = p[(plant[3] + 1) * LANES + j]
        if code == _NONFINITE:
            for i in range(NX):
                x[i * LANES + j] = previous[i * LANES + j]  # never hand out a NaN observation
        elif abs(x[j]) > q_max or abs(x[LANES + j]) > q_max:
            code = _JOINT_LIMIT
        status[j] = code
        # the lane's noise draw, written in place (its twin is in _observe_rows): an inlined
        # helper taking the noise arrays cost a reference count per lane, 7 % of the step
        noisy = noise_std[0] > 0.0 or noise_std[1] > 0.0
        k = noise_pos[b]
        for i in range(4):
            noise[i * LANES + j] = noise_buf[b, k, i] * noise_std[i // 2] if noisy else 0.0
        if noisy:
            noise_pos[b] = k + 1
    _observe(plant, x, u, p, m, rows, live, steps, dt, ref_kind, ref, fun, branch, noise, work, obs,
             info)
    for j in range(m):
        if not live[j]:
            continue
        b = rows[j]
        u_max = p[plant[3] * LANES + j]
        reward = -EFFORT_WEIGHT * 0.5 * ((u[j] / u_max) ** 2 + (u[LANES + j] / u_max) ** 2)
        for i in range(2):
            if info[_VIOL + i, b] > 0.0:
                reward -= VIOLATION_PENALTY
            else:
                reward += 1.0 - info[_XI + i, b] * info[_XI + i, b]
        code = status[j]
        if code == _OK and terminate_on_violation and info[_COST, b] > 0.0:
            code = _VIOLATED
        if code != _OK:
            reward += WORST_STEP_REWARD * max(n_steps - steps[b], 0)
        info[_REWARD, b] = reward
        info[_STATUS, b] = code


@jit
def _step_rows(lo, hi, plant, x, steps, u, p, uniform, dt, substeps, n_steps, ref_kind, ref, fun,
               branch, noise_std, noise_buf, noise_pos, active, terminate_on_violation, repeat, held,
               obs, info):  # fmt: skip
    """``repeat`` control periods under the same action for the active rows in ``[lo, hi)``;
    returns the first row with a non-finite action (then nothing is modified), or -1.

    ``uniform``: every row of ``p`` is the same, so the parameter block is filled once.

    The active rows go through in blocks of :data:`~nsmooth_envs.integrate.LANES`, copied
    fields first so that RK4 runs as vector loops over the block. A row's repeat stops early at
    the step that terminates or truncates its episode. Its info column is the last step's, except
    that reward and cost are the sums over the steps taken; ``held[b]`` is how many were taken.
    """
    for b in range(lo, hi):
        if active[b] and not (math.isfinite(u[b, 0]) and math.isfinite(u[b, 1])):
            return b
        held[b] = 0
    # Work blocks: rows of a few 2-D arrays (a row of a C array stays contiguous to numba, so the
    # loops still vectorize; a single env calls this at every step, and each allocation costs
    # about 0.1 µs, a quarter of a plant step)
    six = np.empty((6, NX * LANES))
    state, previous, stage, total, slope = six[0], six[1], six[2], six[3], six[4]
    torque, noise = _noise_blocks()
    params = np.empty(p.shape[1] * LANES)
    work = _observe_work(six[5], ref, ref_kind)
    ones = np.empty((2, LANES))
    reward, cost = ones[0], ones[1]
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
        load_lanes(x, rows, m, state)
        if not uniform:
            load_lanes(p, rows, m, params)
        for j in range(m):
            u_max = params[plant[3] * LANES + j]
            for i in range(2):
                torque[i * LANES + j] = min(max(u[rows[j], i], -u_max), u_max)
            live[j], reward[j], cost[j] = 1, 0.0, 0.0
        for _ in range(repeat):
            for i in range(NX):
                for j in range(i * LANES, i * LANES + m):
                    previous[j] = state[j]
            rk4_lanes(plant[0], state, torque, params, dt / substeps, substeps, m, stage, total, slope)
            _finish(plant, state, previous, torque, params, m, rows, live, steps, dt, n_steps,
                    ref_kind, ref, fun, branch, noise_std, noise_buf, noise_pos,
                    terminate_on_violation, status, noise, work, obs, info)  # fmt: skip
            running = 0
            for j in range(m):
                if not live[j]:
                    continue  # its episode ended earlier in the repeat; its lane is discarded
                row = rows[j]
                reward[j] += info[_REWARD, row]
                cost[j] += info[_COST, row]
                held[row] += 1
                if info[_STATUS, row] != _OK or steps[row] >= n_steps:
                    live[j] = 0
                    store_lane(state, j, row, x)
                else:
                    running += 1
            if running == 0:
                break
        for j in range(m):
            info[_REWARD, rows[j]], info[_COST, rows[j]] = reward[j], cost[j]
            if live[j]:
                store_lane(state, j, rows[j], x)
    return -1


@jit_threads
def _step_threads(edges, *args):
    """:func:`_step_rows` on the row ranges ``edges`` in numba's threads (see
    :func:`~nsmooth_envs._compile.run_rows`)."""
    out = np.empty(edges.shape[0] - 1, dtype=np.int64)
    for t in prange(edges.shape[0] - 1):
        out[t] = _step_rows(edges[t], edges[t + 1], *args)
    return out


@jit
def _observe_rows(plant, x, steps, dt, p, ref_kind, ref, fun, branch, noise_std, noise_buf,
                  noise_pos, rows, obs, info):  # fmt: skip
    """First observation and info of the envs ``rows`` (just reset; zero torque)."""
    state, params = np.empty(NX * LANES), np.empty(p.shape[1] * LANES)
    zero, noise = _noise_blocks()
    zero[:] = 0.0
    noise[:] = 0.0
    lane, live = np.empty(LANES, dtype=np.int64), np.ones(LANES, dtype=np.int64)
    work = _observe_work(np.empty(NX * LANES), ref, ref_kind)
    for start in range(0, rows.shape[0], LANES):
        m = min(LANES, rows.shape[0] - start)
        for j in range(m):
            b = rows[start + j]
            lane[j] = b
            if noise_std[0] > 0.0 or noise_std[1] > 0.0:
                for i in range(4):
                    noise[i * LANES + j] = noise_buf[b, noise_pos[b], i] * noise_std[i // 2]
                noise_pos[b] += 1
            info[_REWARD, b] = 0.0
            info[_STATUS, b] = _OK
        load_lanes(x, lane, m, state)
        load_lanes(p, lane, m, params)
        _observe(plant, state, zero, params, m, lane, live, steps, dt, ref_kind, ref, fun, branch,
                 noise, work, obs, info)  # fmt: skip


_RESET_OPTIONS = ("q0", "qdot0", "params", "param_spread", "reference")


def _check_positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")
    return value


class TrackingCore:
    """``n`` independent tracking tasks on one plant, advanced together.

    Construction arguments are the env kwargs (see :class:`nsmooth_envs.env.TrackingEnv`).
    """

    def __init__(self, plant: str, num_envs: int, *, dt: float, substeps: int,
                 episode_seconds: float, reference: str | Reference, funnel: FunnelParams | None,
                 params: Any, param_spread: float, obs_noise: float | Sequence[float],
                 terminate_on_violation: bool) -> None:  # fmt: skip
        self.plant = get_plant(plant)
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.n = int(num_envs)
        self.dt = _check_positive("dt", dt)
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.substeps = int(substeps)
        self.episode_seconds = _check_positive("episode_seconds", episode_seconds)
        self.n_steps = max(1, round(self.episode_seconds / self.dt))
        params_cls = self.plant.params_cls
        if params is None:
            params = params_cls()
        if not isinstance(params, params_cls):
            raise TypeError(f"params must be a {params_cls.__name__}, got {type(params).__name__}")
        self.nominal_params = params
        self._nominal = flatten(params)
        if not np.all(np.isfinite(self._nominal)):
            raise ValueError(f"params must be finite, got {params!r}")
        self.param_spread = self._check_spread(param_spread)
        self._spread_mask = randomization_mask(params_cls, self.plant.randomized)
        if funnel is None:
            funnel = PENDULUM_FUNNEL if self.plant.name == "pendulum" else SCORBOT_FUNNEL
        if not isinstance(funnel, FunnelParams):
            raise TypeError(f"funnel must be a FunnelParams, got {type(funnel).__name__}")
        self.funnel = funnel
        std = np.broadcast_to(np.asarray(obs_noise, dtype=np.float64), (2,)).copy()
        if not (np.all(np.isfinite(std)) and np.all(std >= 0)):
            raise ValueError(f"obs_noise must be finite and >= 0 (rad, rad/s), got {obs_noise!r}")
        self.noise_std = std
        self.terminate_on_violation = bool(terminate_on_violation)
        lay = layout(params_cls)
        self._plant_info = np.array([self.plant.plant_id, lay["friction.sigma0"],
                                     lay["deadzone.dr"], lay["torque_limit"]], dtype=np.int64)  # fmt: skip
        self.u_max = float(params.torque_limit)
        # state of every env
        n = self.n
        self.x = np.zeros((n, NX))
        self.steps = np.zeros(n, dtype=np.int64)
        self.p = np.tile(self._nominal, (n, 1))
        self._uniform_p = True  # every row of p the same: the step kernel loads it once
        self._set_reference(reference)
        self.fun = np.tile(funnel.as_array(), (n, 1, 1))
        self.branch = np.ones((n, 2))
        self._noisy = bool(np.any(std > 0))
        self.noise_buf = np.zeros((n, _NOISE_CHUNK, 4) if self._noisy else (1, 1, 4))
        self.noise_pos = np.full(n, _NOISE_CHUNK, dtype=np.int64)
        self.rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(n)]
        self._all = np.ones(n, dtype=bool)
        self._held = np.zeros(n, dtype=np.int64)
        if not self.reference.random:
            self._initial_state(self.plant.q0, (0.0, 0.0), self._fixed_ref)  # fail early

    # --- reset ----------------------------------------------------------------------------
    @staticmethod
    def _check_spread(spread: float) -> float:
        spread = float(spread)
        if not (math.isfinite(spread) and 0.0 <= spread < 1.0):
            raise ValueError(f"param_spread must be in [0, 1), got {spread!r}")
        return spread

    def _set_reference(self, reference: str | Reference) -> None:
        """Adopt a reference family: its fixed coefficients (if not random) and a buffer of the
        right shape for every env's episode coefficients."""
        self.reference = make_reference(reference, self.plant.name)
        self._fixed_ref = None if self.reference.random else self.reference.sample(None, 0.0)
        self._default_start: tuple[np.ndarray, np.ndarray] | None = None
        probe = self._sample_reference(np.random.default_rng(0))
        self.ref = np.zeros((self.n,) + probe.shape)

    def _sample_reference(self, rng: np.random.Generator) -> np.ndarray:
        if self._fixed_ref is not None:
            return self._fixed_ref
        return self.reference.sample(rng, self.episode_seconds)

    def _initial_state(self, q0, qdot0, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Initial state row and funnel branch; raises if e(0) is not strictly inside."""
        q0 = np.asarray(q0, dtype=np.float64).reshape(2)
        qdot0 = np.asarray(qdot0, dtype=np.float64).reshape(2)
        if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(qdot0))):
            raise ValueError(f"initial state must be finite, got q0={q0}, qdot0={qdot0}")
        e0 = q0 - np.array([evaluate_reference(self.reference.kind, ref[None], 0, i, 0.0)[0]
                            for i in range(2)])  # fmt: skip
        branch = branch_from_error(e0)
        f = self.funnel.as_array()
        upper, lower, _, _ = bounds(0.0, branch, f[:, 0], f[:, 1], f[:, 2], f[:, 3])
        xi0 = xi(e0, upper, lower)
        if np.any(xi0 >= 1.0):
            raise ValueError(
                f"the initial tracking error e(0)={e0} lies outside the funnel "
                f"(lower={lower}, upper={upper}, xi(0)={xi0}); widen funnel.psi0 or move q0"
            )
        return np.concatenate([q0, qdot0, np.zeros(2)]), branch

    def _per_row(self, value: Any, name: str) -> np.ndarray:
        """A reset option given for all envs ``(2,)`` or per env ``(n, 2)`` → ``(n, 2)``."""
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape not in ((2,), (self.n, 2)):
            raise ValueError(f"options[{name!r}] must have shape (2,) or ({self.n}, 2), got {arr.shape}")
        return np.broadcast_to(arr, (self.n, 2))

    def reset(self, rows: np.ndarray, options: dict | None, obs: np.ndarray,
              info: np.ndarray) -> None:  # fmt: skip
        """Start new episodes in ``rows`` (each drawing from its own ``self.rngs[b]``) and write
        their first observation and info into ``obs`` / ``info``."""
        options = dict(options or {})
        unknown = set(options) - set(_RESET_OPTIONS) - {"reset_mask"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid: {_RESET_OPTIONS}")
        if "reference" in options:
            if len(rows) != self.n:
                raise ValueError("options['reference'] needs every env reset at once")
            self._set_reference(options["reference"])
        spread = self._check_spread(options.get("param_spread", self.param_spread))
        base = self._nominal
        if "params" in options:
            if not isinstance(options["params"], self.plant.params_cls):
                raise TypeError(f"options['params'] must be a {self.plant.params_cls.__name__}")
            base = flatten(options["params"])
        q0 = self._per_row(options.get("q0", self.plant.q0), "q0")
        qdot0 = self._per_row(options.get("qdot0", (0.0, 0.0)), "qdot0")
        n_random = int(self._spread_mask.sum())
        if spread > 0:
            self._uniform_p = False
        else:
            self._uniform_p = len(rows) == self.n or (self._uniform_p and np.array_equal(self.p[0], base))
        self.p[rows], self.steps[rows] = base, 0
        # One start for every row when nothing about it is drawn or given per env (autoreset of
        # a large batch would otherwise pay the per-row Python below on every step); the
        # default one is computed once per reference.
        shared = self._fixed_ref is not None and q0.strides[0] == 0 and qdot0.strides[0] == 0
        if shared:
            if "q0" in options or "qdot0" in options:
                start = self._initial_state(q0[0], qdot0[0], self._fixed_ref)
            else:
                if self._default_start is None:
                    self._default_start = self._initial_state(q0[0], qdot0[0], self._fixed_ref)
                start = self._default_start
            self.x[rows], self.branch[rows] = start
            self.ref[rows] = self._fixed_ref
        if spread > 0 or self._noisy or not shared:
            for b in rows:  # each env draws from its own generator, in the single env's order
                rng = self.rngs[b]
                if spread > 0:
                    self.p[b, self._spread_mask] *= 1.0 + spread * rng.uniform(-1.0, 1.0, n_random)
                if not shared:
                    ref = self._sample_reference(rng)
                    self.x[b], self.branch[b] = self._initial_state(q0[b], qdot0[b], ref)
                    self.ref[b] = ref
                if self._noisy:
                    self.noise_buf[b] = rng.standard_normal((_NOISE_CHUNK, 4))
                    self.noise_pos[b] = 0
        _observe_rows(self._plant_info, self.x, self.steps, self.dt, self.p, self.reference.kind,
                      self.ref, self.fun, self.branch, self.noise_std, self.noise_buf,
                      self.noise_pos, np.asarray(rows, dtype=np.int64), obs, info)  # fmt: skip

    # --- step -----------------------------------------------------------------------------
    def new_buffers(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh output arrays (never reused, so users may keep what they are handed): the
        observations ``(n, len(OBS_NAMES))`` and the info block ``(fields, n)``."""
        return np.empty((self.n, len(OBS_NAMES))), np.empty((_NI, self.n))

    def step(self, action: np.ndarray, active: np.ndarray | None, obs: np.ndarray,
             info: np.ndarray, repeat: int = 1) -> np.ndarray:  # fmt: skip
        """Advance the ``active`` rows (all when None) by ``repeat`` control periods under the
        same action (each row stopping at the end of its episode).

        ``repeat = k`` gives bitwise what ``k`` calls with ``repeat = 1`` give, in one kernel
        call (action repeat for RL, without ``k`` trips through Python). ``info``'s reward and
        cost fields are then the sums over the steps taken, the rest the last step's.

        :return: the number of control periods each row took, ``(n,)`` (a buffer of the core's,
            overwritten by the next call)
        """
        u = np.asarray(action, dtype=np.float64)
        if u.size != 2 * self.n:
            raise ValueError(f"action must have shape {(self.n, 2) if self.n > 1 else (2,)} "
                             f"(commanded torques, N·m), got shape {u.shape}")  # fmt: skip
        if int(repeat) != repeat or repeat < 1:
            raise ValueError(f"repeat must be a positive integer, got {repeat!r}")
        u = u.reshape(self.n, 2)
        active = self._all if active is None else active
        held = self._held
        if self._noisy and repeat > 1:  # the noise buffer is refilled between periods
            reward, cost = np.zeros(self.n), np.zeros(self.n)
            held = np.zeros(self.n, dtype=np.int64)
            running = active.copy()
            for _ in range(int(repeat)):
                self.step(u, running, obs, info)
                reward[running] += info[_REWARD, running]
                cost[running] += info[_COST, running]
                held[running] += 1
                running &= (info[_STATUS, :] == _OK) & (self.steps < self.n_steps)
                if not running.any():
                    break
            info[_REWARD, active], info[_COST, active] = reward[active], cost[active]
            return held
        if self._noisy:
            refill = np.flatnonzero(self.noise_pos >= _NOISE_CHUNK)
            for b in refill:
                self.noise_buf[b] = self.rngs[b].standard_normal((_NOISE_CHUNK, 4))
            self.noise_pos[refill] = 0
        args = (self._plant_info, self.x, self.steps, u, self.p, self._uniform_p, self.dt, self.substeps,
                self.n_steps, self.reference.kind, self.ref, self.fun, self.branch, self.noise_std,
                self.noise_buf, self.noise_pos, active, self.terminate_on_violation, int(repeat),
                held, obs, info)  # fmt: skip
        if not splits(self.n):  # one kernel call, which checks every action first
            bad = _step_rows(0, self.n, *args)
        else:  # threads split the batch: check every action before any row moves (a finite
            # sum has no NaN or inf in it: the full check only runs when the sum is not finite)
            bad_rows = []
            if not math.isfinite(float(u.sum())):
                bad_rows = np.flatnonzero(active & ~np.isfinite(u).all(axis=1))
            bad = int(bad_rows[0]) if len(bad_rows) else max(run_rows(_step_rows, self.n, *args,
                                                                  threaded=_step_threads))
        if bad >= 0:
            where = f" of env {bad}" if self.n > 1 else ""
            raise ValueError(
                f"action{where} must be finite, got {u[bad].tolist()}; the state is unchanged"
            )
        return held
