"""What every plant shares: the state layout and the plant description."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["PlantSpec", "STATE_FIELDS", "NX", "N_JOINTS"]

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
