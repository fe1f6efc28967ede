"""What every plant shares: the state layout and the plant description."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["PlantSpec", "STATE_FIELDS", "NX", "N_JOINTS", "batched_rates"]

# State layout shared by both plants: joint angles, joint velocities, LuGre bristle states.
STATE_FIELDS = ("q_0", "q_1", "qdot_0", "qdot_1", "z_0", "z_1")
NX = len(STATE_FIELDS)
N_JOINTS = 2


@dataclass(frozen=True)
class PlantSpec:
    """Everything the task layer needs to know about a plant, besides its dynamics.

    :param name: short name (``"pendulum"``, ``"scorbot"``)
    :param plant_id: integer the compiled kernels switch on
    :param params_cls: the frozen params dataclass (defaults = the paper's values)
    :param q0: the paper scenario's initial joint angles, rad
    :param randomized: params fields that ``param_spread`` scales
    :param links: ``links(q, params) -> list of ((x0, y0), (x1, y1))`` link segments, metres,
        for rendering
    """

    name: str
    plant_id: int
    params_cls: type
    q0: tuple[float, float]
    randomized: tuple[str, ...]
    links: Callable[[np.ndarray, Any], list]


def batched_rates(rates: Callable, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """A plant's fields-first ``rates(x, u, p, lane)`` on rows: ``x (..., 6)``, ``u (..., 2)``,
    ``p (P,)`` or ``(..., P)`` → ``x_dot (..., 6)`` (the public ``derivatives``)."""
    x = np.asarray(x, dtype=np.float64)
    lead = x.shape[:-1]
    rows = x.reshape(-1, NX)
    n = rows.shape[0]
    u = np.broadcast_to(np.asarray(u, dtype=np.float64), lead + (2,)).reshape(n, 2)
    p = np.asarray(p, dtype=np.float64)
    p = np.broadcast_to(p, lead + p.shape[-1:]).reshape(n, p.shape[-1])
    out = rates(rows.T.ravel(), u.T.ravel(), p.T.ravel(), n, np.arange(n))
    return np.stack(np.broadcast_arrays(*out), axis=-1).reshape(lead + (NX,))
