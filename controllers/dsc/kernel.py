"""The compiled loop of the DSC over a batch of envs: per env, its state copied into row
buffers, the law of :mod:`nsmooth.controllers.dsc.law` per joint in the order of docs/model.md#dsc, the state
copied back, faults.

:class:`~nsmooth.controllers.dsc.policy.DSC` hands :func:`dsc_rows` its arrays in four groups (plain
tuples: a tuple argument costs numba's dispatcher about what its items cost):

* ``law = (cols, h, g, flags, plant_id, p_nom)``: observation columns per joint
  (:data:`~nsmooth.controllers.dsc.law.OBSERVED`), the control period, the joints' constants
  (:func:`~nsmooth.controllers.dsc.config.joint_constants`), the switches
  (:func:`~nsmooth.controllers.dsc.config.switches`), the nominal plant's id and flat parameters;
* ``nets = (w_in_t, w_d_t, w_fb, bias, centres, widths)``: the reservoir weights and CMAC
  fields of every joint and step;
* ``state = (w, x, y, rho, z2, v_prev, theta, started)``: every env's state (:data:`STATE`);
* ``out = (u, signals, fault)``: torques, :data:`SIGNALS` and :data:`FAULTS` codes per env.

What the kernel's shape owes to numba (measured on the 1024-env batch, single thread):

* The per-joint law is written out in the rows loop, calling the law's functions: an inlined
  helper that takes arrays and calls helpers that take arrays keeps a reference count per
  array argument that numba cannot prune, and one such per joint (the whole law as a
  function) cost 30 % of the batch; the approximator loop as a helper cost 6–12 %.
* A store into an array is dropped as dead code when numba sees no live alias of it
  afterwards; its alias analysis follows assignment, indexing and ``reshape``, not tuple
  unpacking (``a, b, c, d = t`` for four or more). Arrays written here are used later under
  the name they are written through (the row buffers are stored back by name), or come from an
  argument by indexing (``u = out[0]``); keep it so. (Numba runs that elimination on every
  kernel that inlines an overload, such as :func:`nsmooth_envs.vmath.pow2`.)
* A view of a shared array costs an atomic reference count that the threads of a split batch
  contend for: a range long enough to run beside others copies the constants it takes views
  of (:data:`THREAD_COPY_ROWS`), and each env's state is copied element by element into row
  buffers (:func:`load_row`, :func:`store_row`) that the law works on.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import prange

from nsmooth_envs.compiled import PARALLEL_MIN_BATCH, jit, jit_inline, jit_threads
from nsmooth_envs.plants import plant_holding

from ..approximators.cmac import rbf_features, readout
from ..approximators.esn import reservoir_step
from .law import (
    OBSERVED,
    adapt_readouts,
    adapt_robust_gains,
    adaptation_frozen,
    blf_step_one,
    commanded_torque,
    filter_rate,
    filter_update,
    held_angle,
    load_constants,
    load_observation,
    load_switches,
    predicted_sample,
    qlf_step_one,
    step_two,
)

__all__ = [
    "SIGNALS",
    "FAULTS",
    "STATE",
    "THREAD_COPY_ROWS",
    "dsc_rows",
    "dsc_threads",
    "load_row",
    "store_row",
    "check_observations",
]


SIGNALS = ("xi", "S2", "alpha1", "z2_dot", "u_desired", "u", "rho1", "rho2", "W1_norm", "W2_norm")
"""Internal signals per env and joint after each call, in the order of ``signals[..., k]``
(:meth:`~nsmooth.controllers.dsc.policy.DSC.signals`): ξ = e/η (unclamped), S2, α1, z2', ud, the
command u, ρ̂1, ρ̂2, ‖Ŵ1‖, ‖Ŵ2‖."""
_SIGNAL = namedtuple("SignalAt", SIGNALS)(*range(len(SIGNALS)))

FAULTS = ("", "observation", "W_hat", "rho_hat", "reservoir", "z2", "theta_hat", "torque")
"""Fault codes of :attr:`~nsmooth.controllers.dsc.policy.DSCState.fault`: the variable that became
non-finite (0: none)."""
_FAULT = namedtuple("FaultCode", ("none", *FAULTS[1:]))(*range(len(FAULTS)))


@jit_inline
def load_row(rows, b, row):
    """``row[...] = rows[b]``: row ``b`` of a batch array ``(n, ...)`` into a buffer of the row's
    shape, element by element in C order (no view of the batch array)."""
    m = row.size
    src, dst = rows.flat, row.flat
    for k in range(m):
        dst[k] = src[b * m + k]


@jit_inline
def store_row(row, rows, b):
    """``rows[b] = row[...]``, the inverse of :func:`load_row`."""
    m = row.size
    src, dst = row.flat, rows.flat
    for k in range(m):
        dst[b * m + k] = src[k]


THREAD_COPY_ROWS = PARALLEL_MIN_BATCH // 2
"""A row range this long may run beside others (:func:`nsmooth_envs.compiled.run_rows` splits
batches of :data:`~nsmooth_envs.compiled.PARALLEL_MIN_BATCH` rows or more into ranges of at
least half that): it copies the shared constants it takes views of, whose reference counts the
threads would contend for. A shorter one runs alone and spares the copies (a microsecond of a
single env's call)."""

STATE = ("w", "x", "y", "rho", "z2", "v_prev", "theta", "started")
"""The :class:`~nsmooth.controllers.dsc.policy.DSCState` arrays of the ``state`` tuple, in its order."""


@jit_inline
def _row_buffers(state, signals):
    """One env's row of every state array but ``started`` (:data:`STATE` order) and of
    ``signals``: the buffers the law works on."""
    return (
        np.empty(state[0].shape[1:]),
        np.empty(state[1].shape[1:]),
        np.empty(state[2].shape[1:]),
        np.empty(state[3].shape[1:]),
        np.empty(state[4].shape[1:]),
        np.empty(state[5].shape[1:]),
        np.empty(state[6].shape[1:]),
        np.empty(signals.shape[1:]),
    )


@jit_inline
def _work_buffers(nc, n_res):
    """The law's work arrays: CMAC features ``(2, nc)`` of both steps, the reservoir's scratch
    ``(n_res,)``, the CMAC inputs ``(2,)``, the friction regressor φ ``(3,)``, the observed
    fields per joint ``(2, len(OBSERVED))``."""
    return np.empty((2, nc)), np.empty(n_res), np.empty(2), np.empty(3), np.empty((2, len(OBSERVED)))


@jit_inline
def _thread_local(nets, rows):
    """The networks' weights and fields, copied for this thread if it runs ``rows`` ≥
    :data:`THREAD_COPY_ROWS` (the law takes views of them per row), else as they are."""
    if rows >= THREAD_COPY_ROWS:
        return nets[0].copy(), nets[1].copy(), nets[2].copy(), nets[3].copy(), nets[4].copy(), nets[5].copy()
    return nets[0], nets[1], nets[2], nets[3], nets[4], nets[5]


@jit_inline
def _load_state(state, b, w, x, y, rho, z2, v_prev, theta):
    """Env ``b``'s state into its row buffers."""
    load_row(state[0], b, w)
    load_row(state[1], b, x)
    load_row(state[2], b, y)
    load_row(state[3], b, rho)
    load_row(state[4], b, z2)
    load_row(state[5], b, v_prev)
    load_row(state[6], b, theta)


@jit_inline
def _store_state(w, x, y, rho, z2, v_prev, theta, state, b):
    """The row buffers back into env ``b``'s state."""
    store_row(w, state[0], b)
    store_row(x, state[1], b)
    store_row(y, state[2], b)
    store_row(rho, state[3], b)
    store_row(z2, state[4], b)
    store_row(v_prev, state[5], b)
    store_row(theta, state[6], b)


@jit_inline
def _restart(w, x, y, rho, theta, ks):
    """An episode's first sample: Ŵ, the reservoirs, y and ρ̂ zero; θ̂ = θ̂(0)."""
    w[:] = 0.0
    x[:] = 0.0
    y[:] = 0.0
    rho[:] = 0.0
    for i in range(2):
        for m in range(3):
            theta[i, m] = ks[i].theta0[m]


_UPPER, _LOWER = OBSERVED.index("upper"), OBSERVED.index("lower")


@jit_inline
def _all_observed_finite(lo, hi, obs, cols, ob, u, fault):
    """Whether every env of ``[lo, hi)`` observes finite values; the others get the
    ``observation`` fault and zero torque (checked before any env's state changes)."""
    ok = True
    for b in range(lo, hi):
        fault[b] = _FAULT.none
        if not _observe(obs, b, cols, ob):
            fault[b], u[b, 0], u[b, 1] = _FAULT.observation, 0.0, 0.0
            ok = False
    return ok


@jit
def check_observations(obs, cols, u, fault):
    """:func:`dsc_rows`' own check of what it observes (finite, and a funnel: ``lower < 0 <
    upper``), over a whole batch: what :class:`~nsmooth.controllers.dsc.policy.DSC` runs before it splits
    a batch across threads, whose ranges would each check only their own rows (and the first
    move while the last refuses). Sets ``fault`` and zero torque where it fails; whether none did."""
    ob = np.empty((2, cols.shape[1]))
    return _all_observed_finite(0, obs.shape[0], obs, cols, ob, u, fault)


@jit_inline
def _observe(obs, b, cols, ob):
    """Env ``b``'s observed fields per joint into ``ob (2, len(OBSERVED))``; whether all are finite
    and the funnel is one (``lower < 0 < upper``: the barrier divides by its bounds)."""
    finite = True
    for i in range(2):
        for c in range(cols.shape[1]):
            ob[i, c] = obs[b, cols[i, c]]
            if not math.isfinite(ob[i, c]):
                finite = False
        if not (ob[i, _UPPER] > 0.0 and ob[i, _LOWER] < 0.0):
            finite = False
    return finite


@jit_inline
def _write_signals(sig, one, two, z2_dot, u, rho, w):
    """One joint's :data:`SIGNALS` into ``sig (len(SIGNALS),)``."""
    at = _SIGNAL
    sig[at.xi], sig[at.S2], sig[at.alpha1] = one.xi, two.s2, one.alpha1
    sig[at.z2_dot], sig[at.u_desired], sig[at.u] = z2_dot, two.ud, u
    sig[at.rho1], sig[at.rho2] = rho[0], rho[1]
    sig[at.W1_norm] = math.sqrt(readout(w[0], w[0]))
    sig[at.W2_norm] = math.sqrt(readout(w[1], w[1]))


@jit_inline
def _fault_code(sig, rho, y, z2, theta, u_sum):
    """The first variable of an env's row that is not finite, as a :data:`FAULTS` code (0:
    none). Scalar checks: a NaN or inf in Ŵ shows in its norm, in a reservoir in its readout y."""
    w_sum, rho_sum, y_sum, z2_sum, th_sum = 0.0, 0.0, 0.0, 0.0, 0.0
    for i in range(2):
        w_sum += sig[i, _SIGNAL.W1_norm] + sig[i, _SIGNAL.W2_norm]
        rho_sum += rho[i, 0] + rho[i, 1]
        y_sum += y[i, 0] + y[i, 1]
        z2_sum += z2[i]
        th_sum += theta[i, 0] + theta[i, 1] + theta[i, 2]
    if not math.isfinite(w_sum):
        return _FAULT.W_hat
    if not math.isfinite(rho_sum):
        return _FAULT.rho_hat
    if not math.isfinite(y_sum):
        return _FAULT.reservoir
    if not math.isfinite(z2_sum):
        return _FAULT.z2
    if not math.isfinite(th_sum):
        return _FAULT.theta_hat
    if not math.isfinite(u_sum):
        return _FAULT.torque
    return _FAULT.none


@jit
def dsc_rows(lo, hi, obs, reset, law, nets, state, out):
    """The law for the envs ``[lo, hi)`` of a batch (the four argument groups: module
    docstring); returns -1 (:func:`nsmooth_envs.compiled.run_rows`). An env restarts where
    ``reset`` is set or its ``started`` is 0; a non-finite observation or state is named in
    ``fault``, and with ``safe_mode`` the env gets zero torque and restarts on the next call."""
    cols, h, g, flags, plant_id, p_nom = law[0], law[1], law[2], law[3], law[4], law[5]
    started = state[7]
    u = out[0]
    fault = out[2]
    ks = (load_constants(g, 0), load_constants(g, 1))
    on = load_switches(flags)
    w_in_t, w_d_t, w_fb, bias, centres, widths = _thread_local(nets, hi - lo)
    w, x, y, rho, z2, v_prev, theta, sig = _row_buffers(state, out[1])
    feats, scratch, inputs, phi, ob = _work_buffers(centres.shape[3], x.shape[2])
    if not _all_observed_finite(lo, hi, obs, cols, ob, u, fault):
        return -1  # no env of the range moves (the policy raises): a call completes or changes nothing
    for b in range(lo, hi):
        _load_state(state, b, w, x, y, rho, z2, v_prev, theta)
        if reset[b] or started[b] == 0.0:  # an episode's first sample: Ŵ, X, y, ρ̂ = 0, θ̂ = θ̂(0)
            _restart(w, x, y, rho, theta, ks)
            started[b] = 0.0
        first = started[b] == 0.0
        fault[b] = _FAULT.none
        if not _observe(obs, b, cols, ob):
            fault[b], u[b, 0], u[b, 1] = _FAULT.observation, 0.0, 0.0
            _store_state(w, x, y, rho, z2, v_prev, theta, state, b)
            continue
        hold = (0.0, 0.0)
        if on.hold:  # gravity compensation, at the predicted angles
            o0, o1 = load_observation(ob, 0), load_observation(ob, 1)
            hold = plant_holding(plant_id, held_angle(o0, ks[0], h), held_angle(o1, ks[1], h), p_nom)
        for i in range(2):
            k, o = ks[i], load_observation(ob, i)
            s = predicted_sample(o, v_prev[i], first, k, h)
            v_prev[i] = o.qdot
            inputs[0], inputs[1] = s.x1, s.x2
            for n in range(2):  # χ and y = Ŵᵀχ of the step-1 and step-2 networks (docs/model.md#cesn)
                rbf_features(inputs, n + 1, centres[i, n], widths[i, n], feats[n])
                if on.cmac:
                    y[i, n] = readout(w[i, n], feats[n])
                else:
                    reservoir_step(
                        x[i, n],
                        feats[n],
                        y[i, n],
                        w_in_t[i, n],
                        w_d_t[i, n],
                        w_fb[i, n],
                        bias[i, n],
                        k.leak,
                        scratch,
                    )
                    y[i, n] = readout(w[i, n], x[i, n])
            if on.qlf:
                one = qlf_step_one(s, y[i, 0], rho[i, 0], k)
            else:
                one = blf_step_one(s, y[i, 0], rho[i, 0], k, on.robust_sign)
            if first:
                z2[i] = one.alpha1  # z2(0) = α1(0) (26)
            z2_dot = filter_rate(one.alpha1, z2[i], k)
            two = step_two(s.x2, z2[i], z2_dot, one.f1, y[i, 1], rho[i, 1], k)
            u[b, i], saturated = commanded_torque(two.ud, hold[i], s.x2, two.s2, theta[i], phi, k, on, h)
            if not adaptation_frozen(saturated, one.xi, k, on):
                chi1 = feats[0] if on.cmac else x[i, 0]
                chi2 = feats[1] if on.cmac else x[i, 1]
                adapt_readouts(w[i, 0], w[i, 1], chi1, chi2, one.f1, two.s2, k, h)
                rho[i, 0], rho[i, 1] = adapt_robust_gains(
                    rho[i, 0], rho[i, 1], one.rho_drive, two.s2, two.r2, k, h
                )
            z2[i] = filter_update(one.alpha1, z2[i], k, h)
            _write_signals(sig[i], one, two, z2_dot, u[b, i], rho[i], w[i])
        started[b] = 1.0
        _store_state(w, x, y, rho, z2, v_prev, theta, state, b)
        store_row(sig, out[1], b)
        fault[b] = _fault_code(sig, rho, y, z2, theta, 0.0 + u[b, 0] + u[b, 1])
        if fault[b] != _FAULT.none and on.safe_mode:
            u[b, 0], u[b, 1] = 0.0, 0.0
            started[b] = 0.0  # restart this env's controller on the next call
    return -1


@jit_threads
def dsc_threads(edges, obs, reset, law, nets, state, out):
    """:func:`dsc_rows` on the row ranges ``edges`` in numba's threads (see
    :func:`nsmooth_envs.compiled.run_rows`). The tuples are taken apart before the parallel
    loop and rebuilt in it: numba's parallel region takes arrays and scalars, not tuples."""
    cols, h, g, flags, plant_id, p_nom = law
    w_in_t, w_d_t, w_fb, bias, centres, widths = nets
    w, x, y, rho, z2, v_prev, theta, started = state
    u, signals, fault = out
    result = np.empty(edges.shape[0] - 1, dtype=np.int64)
    for t in prange(edges.shape[0] - 1):
        result[t] = dsc_rows(
            edges[t],
            edges[t + 1],
            obs,
            reset,
            (cols, h, g, flags, plant_id, p_nom),
            (w_in_t, w_d_t, w_fb, bias, centres, widths),
            (w, x, y, rho, z2, v_prev, theta, started),
            (u, signals, fault),
        )
    return result
