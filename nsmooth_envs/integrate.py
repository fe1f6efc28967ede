"""Fixed-step RK4 with substeps, shared by every plant (DESIGN §1).

The commanded torque is held constant over a control period (zero-order hold) and the state is
advanced by ``substeps`` classical RK4 steps of ``dt / substeps``. The LuGre bristle states are
integrated with the mechanical states; they are not stiff at the paper's σ0 (SPEC §1).
"""

from __future__ import annotations

import numpy as np

from ._compile import jit, jit_inline, run_rows
from .plants import NX, get_plant, plant_rates

__all__ = ["rk4_row", "integrate"]


@jit_inline
def rk4_row(plant_id, x, u, p, h, substeps, stage, total):
    """Advance one state row ``x`` (in place) by ``substeps`` classical RK4 steps of ``h``.

    The four stages are a loop around one call of the plant, so each plant's dynamics is
    inlined once, not four times (compile time).

    :param stage: work array of length ``NX`` (the stage's state)
    :param total: work array of length ``NX`` (the weighted sum of the stage slopes)
    """
    for _ in range(substeps):
        for i in range(NX):
            stage[i] = x[i]
            total[i] = 0.0
        for s in range(4):
            k = plant_rates(plant_id, stage, u, p)
            weight = 1.0 if (s == 0 or s == 3) else 2.0  # RK4 weights 1, 2, 2, 1
            advance = 0.5 * h if s < 2 else h  # next stage at t + h/2, t + h/2, t + h
            for i in range(NX):
                total[i] += weight * k[i]
                stage[i] = x[i] + advance * k[i]
        for i in range(NX):
            x[i] += h / 6.0 * total[i]


@jit
def _integrate_rows(lo, hi, plant_id, x, u, p, dt, substeps):
    work = np.empty((2, NX))
    for b in range(lo, hi):
        rk4_row(plant_id, x[b], u[b], p[b], dt / substeps, substeps, work[0], work[1])


def integrate(plant: str, x: np.ndarray, u: np.ndarray, params: np.ndarray, dt: float,
              substeps: int = 1) -> np.ndarray:  # fmt: skip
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
    run_rows(_integrate_rows, n, get_plant(plant).plant_id, x, u, p, float(dt), int(substeps))
    return x
