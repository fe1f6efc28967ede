"""What every plant shares: the state layout and :class:`PlantSpec`, everything the rest of the
package knows about a plant.

A plant is one module (``plants/pendulum.py``) that defines its parameters, its equations and one
``PLANT = PlantSpec(...)``, plus one line in the registry (``plants/__init__.py``). Every
per-plant default lives in its spec: nothing elsewhere branches on a plant's name, and a table
elsewhere that has no entry for a plant says so by name (:func:`per_plant`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from ..funnel import FunnelParams
from ..references import REFERENCE_NAMES, Reference

__all__ = ["PlantSpec", "Drawing", "NX", "batched_rates", "per_plant"]

# State layout shared by every plant: joint angles, joint velocities, LuGre bristle states
# (``x = [q_0, q_1, qdot_0, qdot_1, z_0, z_1]``).
NX = 6

_T = TypeVar("_T")


@dataclass(frozen=True)
class Drawing:
    """How :func:`nsmooth_envs.render.draw_frame` draws a plant.

    :param segments: ``segments(q, params) -> [((x0, y0), (x1, y1), kind), ...]`` in metres,
        ``kind`` ``"link"`` or ``"spring"``; the first point of every ``"link"`` is a joint
    :param box: ``box(params) -> (x_min, x_max, y_min, y_max)``, m: what the picture must hold
        (every pose the plant can take before its episode ends)
    :param joint_names: the joints' labels in the frame
    """

    segments: Callable[[np.ndarray, Any], list]
    box: Callable[[Any], tuple[float, float, float, float]]
    joint_names: tuple[str, str] = ("joint 1", "joint 2")


@dataclass(frozen=True)
class PlantSpec:
    """One plant: its parameters, its paper scenario and every default the task, the envs, the
    renderer and the controllers take from it.

    :param name: short name (``"pendulum"``, ``"scorbot"``)
    :param plant_id: the integer the compiled kernels switch on (the registry's order)
    :param env_id: the Gymnasium id the package registers for it (``nsmooth_envs.ENV_IDS`` is read
        from the specs)
    :param params_cls: the frozen params dataclass (defaults = the paper's values)
    :param derivatives: ``derivatives(x, u, params) -> x_dot`` on batched arrays
    :param q0: the paper scenario's initial joint angles, rad
    :param reference: the paper scenario's reference
    :param random_references: the random reference families, by name, scaled for the plant
    :param funnel: the paper's funnel for the plant
    :param randomized: params fields that ``param_spread`` scales
    :param mass_matrix: ``mass_matrix(q, params) -> (..., 2, 2)``, kg·m², for ``q (..., 2)``
    :param holding_torques: ``holding_torques(q, params) -> (..., 2)``, N·m: the torques that hold
        the plant still at ``q`` (no friction, no deadzone)
    :param drawing: how to draw it
    :param dt: default control period, s
    :param substeps: default RK4 steps per control period
    """

    name: str
    plant_id: int
    env_id: str
    params_cls: type
    derivatives: Callable[..., np.ndarray]
    q0: tuple[float, float]
    reference: Reference
    random_references: Mapping[str, Reference]
    funnel: FunnelParams
    randomized: tuple[str, ...]
    mass_matrix: Callable[[np.ndarray, Any], np.ndarray]
    holding_torques: Callable[[np.ndarray, Any], np.ndarray]
    drawing: Drawing
    dt: float = 1e-3
    substeps: int = 2

    def make_reference(self, reference: str | Reference) -> Reference:
        """A :class:`~nsmooth_envs.references.Reference` from a name in
        :data:`~nsmooth_envs.references.REFERENCE_NAMES` (scaled for this plant) or an instance
        (returned as is).

        :raises TypeError: neither a string nor a ``Reference``
        :raises ValueError: an unknown name
        """
        if isinstance(reference, Reference):
            return reference
        if not isinstance(reference, str):
            raise TypeError(
                f"reference must be one of {REFERENCE_NAMES} or a Reference instance, got "
                f"{reference!r} ({type(reference).__name__})"
            )
        if reference == "paper":
            return self.reference
        if reference in self.random_references:
            return self.random_references[reference]
        raise ValueError(
            f"unknown reference {reference!r}; use one of {REFERENCE_NAMES} or a Reference instance"
        )

    def nominal_inertia(self, params: Any) -> tuple[float, float]:
        """Inertia per joint, kg·m² (the diagonal of M(q) at ``q = 0``): ``1/g_i2`` of the
        strict-feedback form (docs/model.md#pendulum, #scorbot)."""
        m = np.asarray(self.mass_matrix(np.zeros(2), params), dtype=float)
        return float(m[0, 0]), float(m[1, 1])


def per_plant(table: Mapping[str, _T], plant: str, what: str) -> _T:
    """``table[plant]``, or a clear error naming the plant, what is missing and the plants the
    table knows: the one way a per-plant table outside a plant's module is read.

    :param what: what the table holds, for the message (``"paper gains"``)
    """
    try:
        return table[plant]
    except KeyError:
        raise ValueError(f"no {what} for plant {plant!r}; known: {', '.join(sorted(table))}") from None


def batched_rates(rates: Callable, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """A plant's fields-first ``rates(x, u, p, stride, lane)`` on rows: ``x (..., 6)``,
    ``u (..., 2)``, ``p (P,)`` or ``(..., P)`` → ``x_dot (..., 6)`` (the public ``derivatives``)."""
    x = np.asarray(x, dtype=np.float64)
    lead = x.shape[:-1]
    rows = x.reshape(-1, NX)
    n = rows.shape[0]
    u = np.broadcast_to(np.asarray(u, dtype=np.float64), lead + (2,)).reshape(n, 2)
    p = np.asarray(p, dtype=np.float64)
    p = np.broadcast_to(p, lead + p.shape[-1:]).reshape(n, p.shape[-1])
    xs, us, ps = rows.T.ravel(), u.T.ravel(), p.T.ravel()
    out = np.empty((n, NX))
    # one call per row with an int lane, as the kernels call it: compiled from cold in 1.4 s, where
    # a lane array (every operation broadcast) took 27 s, paid by the first LQR design of a machine
    for lane in range(n):
        out[lane] = rates(xs, us, ps, n, lane)
    return out.reshape(lead + (NX,))
