"""The plants: pure dynamics on batched arrays, parameters as frozen dataclasses, and the registry.

A new plant is a module like ``pendulum.py`` (params, ``load``, equations, ``PLANT``), one entry in
:data:`PLANTS` below and one branch in each of the three compiled switches under it
(:func:`plant_slopes`, :func:`plant_holding`, :func:`plant_mass`). A registered plant without its
branches is refused by name where a kernel would run it (:func:`compiled_plant`); everything else reads the
:class:`PlantSpec`.
"""

from __future__ import annotations

import numpy as np

from ..compiled import jit, jit_inline
from ..vmath import vsincos
from . import pendulum, scorbot
from ._base import NX, Drawing, PlantSpec, per_plant
from .pendulum import PendulumParams
from .scorbot import ScorbotParams

__all__ = [
    "PLANTS",
    "PlantSpec",
    "Drawing",
    "PendulumParams",
    "ScorbotParams",
    "get_plant",
    "per_plant",
    "compiled_plant",
    "plant_slopes",
    "plant_holding",
    "plant_mass",
    "batched_holding",
    "NX",
]

PLANTS: dict[str, PlantSpec] = {spec.name: spec for spec in (pendulum.PLANT, scorbot.PLANT)}
"""The registry: name → spec; a spec's ``plant_id`` is its place here."""

# The plants the compiled switches below have a branch for, by plant_id.
_COMPILED = ("pendulum", "scorbot")


@jit_inline
def plant_slopes(plant_id, x, u, p, stride, m, out):
    """State derivatives of plant ``plant_id`` for lanes ``[0, m)`` of the flat fields-first
    blocks ``x``, ``u``, ``p`` (field ``k`` of lane ``j`` at ``k * stride + j``), into ``out``
    (same layout as ``x``): the one switch the compiled kernels go through.

    The switch stands outside the loop over lanes so that each plant's loop is branch-free and
    vectorizes. (Numba cannot take a function as a cheap argument: a dispatcher argument costs
    ~12 µs per call from Python, and a tuple of them is called indirectly, not inlined.)
    """
    if plant_id == 0:
        for j in range(m):
            _store(out, stride, j, pendulum.rates(x, u, p, stride, j))
    elif plant_id == 1:
        for j in range(m):
            _store(out, stride, j, scorbot.rates(x, u, p, stride, j))


@jit_inline
def plant_holding(plant_id, q1, q2, p):
    """Torques that hold plant ``plant_id`` still at ``(q1, q2)`` (gravity, and the pendulum's
    spring), N·m, from its flat params ``p (P,)``: the static part of a nominal model a
    controller may cancel."""
    if plant_id == 0:
        return pendulum.holding(q1, q2, p)
    if plant_id == 1:
        return scorbot.holding(q1, q2, p)
    raise ValueError("plant_holding: no branch for this plant_id (plants/__init__.py)")


@jit_inline
def plant_mass(plant_id, q1, q2, p):
    """``(M11, M12, M22)`` of plant ``plant_id``'s mass matrix at ``(q1, q2)``, kg·m², from its flat
    params ``p (P,)`` (symmetric: ``M21 = M12``): the inertial part of a nominal model
    (docs/model.md#pendulum: ``diag(J1, J2)``; docs/model.md#scorbot: ``M(q2)``)."""
    if plant_id == 0:
        P = pendulum.load(p, 1, 0)[0]
        return P.J1, 0.0, P.J2
    if plant_id == 1:
        s2, c2 = vsincos(q2)
        m11, m12, m22, _ = scorbot.inertia(s2, c2, scorbot.load(p, 1, 0)[0])
        return m11, m12, m22
    raise ValueError("plant_mass: no branch for this plant_id (plants/__init__.py)")


@jit
def _holding_rows(plant_id, q, p, out):
    """:func:`plant_holding` of every row of ``q (n, 2)`` into ``out (n, 2)``."""
    for b in range(q.shape[0]):
        out[b, 0], out[b, 1] = plant_holding(plant_id, q[b, 0], q[b, 1], p)


def batched_holding(plant: str, q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """:func:`plant_holding` of plant ``plant`` at angles ``q (..., 2)`` from its flat params
    ``p (P,)``, N·m, shape ``(..., 2)``: the plants' public ``holding_torques``.

    A compiled loop over the rows, not the same arithmetic on whole arrays: numba compiles that
    array form in about 7 s per plant, the loop in under 1 s for both (bitwise the same values).
    """
    q = np.asarray(q, dtype=np.float64)
    rows = np.ascontiguousarray(q.reshape(-1, 2))
    out = np.empty_like(rows)
    _holding_rows(compiled_plant(plant).plant_id, rows, np.ascontiguousarray(p, dtype=np.float64), out)
    return out.reshape(q.shape)


@jit_inline
def _store(out, stride, j, slopes):
    """The six slopes of lane ``j`` into ``out`` (unrolled: a loop over a tuple would not
    vectorize)."""
    out[j], out[stride + j], out[2 * stride + j] = slopes[0], slopes[1], slopes[2]
    out[3 * stride + j], out[4 * stride + j], out[5 * stride + j] = slopes[3], slopes[4], slopes[5]


def get_plant(name: str) -> PlantSpec:
    """The :class:`PlantSpec` called ``name``; a clear error lists the known ones.

    :raises TypeError: ``name`` is not a string
    :raises ValueError: no plant of that name
    """
    if not isinstance(name, str):
        raise TypeError(
            f"plant must be a string, one of {sorted(PLANTS)}; got {name!r} ({type(name).__name__})"
        )
    try:
        return PLANTS[name]
    except KeyError:
        raise ValueError(f"unknown plant {name!r}; available: {sorted(PLANTS)}") from None


def compiled_plant(name: str) -> PlantSpec:
    """:func:`get_plant`, for code that runs the plant in the compiled kernels: refuses a
    registered plant that the switches above have no branch for (it would run another plant's
    equations)."""
    spec = get_plant(name)
    if spec.plant_id >= len(_COMPILED) or _COMPILED[spec.plant_id] != spec.name:
        raise ValueError(
            f"plant {name!r} has no branch in the compiled switches "
            f"(nsmooth_envs.plants.plant_slopes, plant_holding); compiled: {_COMPILED}"
        )
    return spec


assert [s.plant_id for s in PLANTS.values()] == list(range(len(PLANTS))), "plant_id = registry order"
