"""Fixed-step RK4 with substeps, shared by every plant (DESIGN §1).

The commanded torque is held constant over a control period (zero-order hold) and the state is
advanced by ``substeps`` classical RK4 steps of ``dt / substeps``. The LuGre bristle states are
integrated with the mechanical states; they are not stiff at the paper's σ0 (SPEC §1).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ._compile import jit, jit_parallel
from .plants import NX, get_plant, plant_rates

__all__ = ["rk4_row", "integrate"]


@jit
def rk4_row(plant_id, x, u, p, h, substeps, scratch):
    """Advance one state row ``x`` (in place) by ``substeps`` RK4 steps of ``h``.

    :param scratch: a float64 work array of length ``NX`` (allocated once per batch chunk)
    """
    for _ in range(substeps):
        k1 = plant_rates(plant_id, x, u, p)
        for i in range(NX):
            scratch[i] = x[i] + 0.5 * h * k1[i]
        k2 = plant_rates(plant_id, scratch, u, p)
        for i in range(NX):
            scratch[i] = x[i] + 0.5 * h * k2[i]
        k3 = plant_rates(plant_id, scratch, u, p)
        for i in range(NX):
            scratch[i] = x[i] + h * k3[i]
        k4 = plant_rates(plant_id, scratch, u, p)
        for i in range(NX):
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


def _integrate_rows(plant_id, x, u, p, dt, substeps):
    n = x.shape[0]
    chunks = min(n, 64)
    for c in prange(chunks):
        scratch = np.empty(NX)
        for b in range(c * n // chunks, (c + 1) * n // chunks):
            rk4_row(plant_id, x[b], u[b], p[b], dt / substeps, substeps, scratch)


_integrate_serial = jit(_integrate_rows)
_integrate_parallel = jit_parallel(_integrate_rows)

# Below this batch size numba's thread pool costs more than it saves.
PARALLEL_MIN_BATCH = 256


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
    u = np.ascontiguousarray(np.broadcast_to(np.asarray(u, np.float64), (x.shape[0], 2)))
    p = np.ascontiguousarray(np.broadcast_to(np.asarray(params, np.float64),
                                             (x.shape[0], np.shape(params)[-1])))  # fmt: skip
    kernel = _integrate_parallel if x.shape[0] >= PARALLEL_MIN_BATCH else _integrate_serial
    kernel(get_plant(plant).plant_id, x, u, p, float(dt), int(substeps))
    return x
