"""Fixed-step RK4 with substeps, shared by every plant (docs/design.md#layout).

The commanded torque is held constant over a control period (zero-order hold) and the state is
advanced by ``substeps`` classical RK4 steps of ``dt / substeps``. The LuGre bristle states are
integrated with the mechanical states; they are not stiff at the paper's σ0 (docs/model.md#nonsmooth).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from .compiled import jit, jit_threads, run_rows
from .lanes import LANES, load_lanes, store_lanes
from .plants import NX, compiled_plant, plant_slopes

__all__ = ["rk4_lanes", "integrate"]


@jit
def rk4_lanes(plant_id, x, u, p, h, substeps, m, stage, total, slope):
    """Advance lanes ``[0, m)`` of the flat fields-first block of states ``x`` (in place) by
    ``substeps`` classical RK4 steps of ``h`` under the torques ``u``.

    Every loop runs over the lanes innermost, so each lane's arithmetic is that of a scalar
    RK4: a lane's result depends neither on the other lanes nor on ``m``.

    :param x: block of states, ``NX`` fields × :data:`LANES` lanes
    :param u: block of torques, 2 fields
    :param p: block of parameters, P fields
    :param stage: work block of ``NX`` fields: the stage's state
    :param total: work block of ``NX`` fields: the weighted sum of the stage slopes
    :param slope: work block of ``NX`` fields: the slopes
    """
    for _ in range(substeps):
        for i in range(NX):
            for j in range(i * LANES, i * LANES + m):
                stage[j] = x[j]
                total[j] = 0.0
        for s in range(4):
            plant_slopes(plant_id, stage, u, p, LANES, m, slope)
            weight = 1.0 if (s == 0 or s == 3) else 2.0  # RK4 weights 1, 2, 2, 1
            advance = 0.5 * h if s < 2 else h  # next stage at t + h/2, t + h/2, t + h
            for i in range(NX):
                for j in range(i * LANES, i * LANES + m):
                    total[j] += weight * slope[j]
                    stage[j] = x[j] + advance * slope[j]
        for i in range(NX):
            for j in range(i * LANES, i * LANES + m):
                x[j] += h / 6.0 * total[j]


@jit
def _integrate_rows(lo, hi, plant_id, x, u, p, dt, substeps):
    block, torque, params = np.empty(NX * LANES), np.empty(2 * LANES), np.empty(p.shape[1] * LANES)
    stage, total, slope = np.empty(NX * LANES), np.empty(NX * LANES), np.empty(NX * LANES)
    rows = np.empty(LANES, dtype=np.int64)
    for start in range(lo, hi, LANES):
        m = min(LANES, hi - start)
        for j in range(m):
            rows[j] = start + j
        load_lanes(x, rows, m, block)
        load_lanes(u, rows, m, torque)
        load_lanes(p, rows, m, params)
        rk4_lanes(plant_id, block, torque, params, dt / substeps, substeps, m, stage, total, slope)
        store_lanes(block, rows, m, x)
    return -1


@jit_threads
def _integrate_threads(edges, *args):
    """:func:`_integrate_rows` on the row ranges ``edges`` in numba's threads."""
    out = np.empty(edges.shape[0] - 1, dtype=np.int64)
    for t in prange(edges.shape[0] - 1):
        out[t] = _integrate_rows(edges[t], edges[t + 1], *args)
    return out


def integrate(
    plant: str, x: np.ndarray, u: np.ndarray, params: np.ndarray, dt: float, substeps: int = 1
) -> np.ndarray:
    """One control period of the plant under a held torque, for a batch.

    :param plant: plant name (``"pendulum"``, ``"scorbot"``)
    :param x: states ``(n, 6)``
    :param u: commanded torques ``(n, 2)``, N·m, applied as given (saturate first)
    :param params: flat parameters, ``(P,)`` for all rows or ``(n, P)`` per row
    :param dt: control period, s
    :param substeps: RK4 steps per control period
    :return: the new states ``(n, 6)`` (the input is not modified)
    """
    x = np.array(x, dtype=np.float64, ndmin=2)
    n = x.shape[0]
    u = np.ascontiguousarray(np.broadcast_to(np.asarray(u, np.float64), (n, 2)))
    params = np.asarray(params, np.float64)
    p = np.ascontiguousarray(np.broadcast_to(params, (n, params.shape[-1])))
    run_rows(
        _integrate_rows,
        n,
        compiled_plant(plant).plant_id,
        x,
        u,
        p,
        float(dt),
        int(substeps),
        threaded=_integrate_threads,
    )
    return x
