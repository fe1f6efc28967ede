"""The plants: pure dynamics on batched arrays, parameters as frozen dataclasses."""

from __future__ import annotations

from .._compile import jit_inline
from . import pendulum, scorbot
from ._base import N_JOINTS, NX, STATE_FIELDS, PlantSpec
from .pendulum import PendulumParams
from .scorbot import ScorbotParams

__all__ = ["PLANTS", "PlantSpec", "PendulumParams", "ScorbotParams", "plant_slopes", "holding_torques",
           "get_plant",
           "NX", "N_JOINTS", "STATE_FIELDS"]  # fmt: skip

PLANTS: dict[str, PlantSpec] = {spec.name: spec for spec in (pendulum.PLANT, scorbot.PLANT)}
assert [s.plant_id for s in PLANTS.values()] == list(range(len(PLANTS)))


@jit_inline
def plant_slopes(plant_id, x, u, p, stride, m, out):
    """State derivatives of plant ``plant_id`` for lanes ``[0, m)`` of the flat fields-first
    blocks ``x``, ``u``, ``p`` (field ``k`` of lane ``j`` at ``k * stride + j``), into ``out``
    (same layout as ``x``): the one switch the compiled kernels go through.

    The switch stands outside the loop over lanes so that each plant's loop is branch-free and
    vectorizes. (Numba cannot take a function as a cheap argument: a dispatcher argument costs
    ~12 µs per call from Python.)
    """
    if plant_id == 0:
        for j in range(m):
            _store(out, stride, j, pendulum.rates(x, u, p, stride, j))
    else:
        for j in range(m):
            _store(out, stride, j, scorbot.rates(x, u, p, stride, j))


@jit_inline
def _store(out, stride, j, slopes):
    """The six slopes of lane ``j`` into ``out`` (unrolled: a loop over a tuple would not
    vectorize)."""
    out[j], out[stride + j], out[2 * stride + j] = slopes[0], slopes[1], slopes[2]
    out[3 * stride + j], out[4 * stride + j], out[5 * stride + j] = slopes[3], slopes[4], slopes[5]


@jit_inline
def holding_torques(plant_id, q1, q2, p):
    """Torques that hold plant ``plant_id`` still at ``(q1, q2)`` (gravity, and the pendulum's
    spring), N·m: the static part of a nominal model a controller may cancel.

    :param p: flat params ``(P,)``
    """
    if plant_id == 0:
        return pendulum.holding_torques(q1, q2, p)
    return scorbot.holding_torques(q1, q2, p)


def get_plant(name: str) -> PlantSpec:
    """The :class:`PlantSpec` called ``name``; a clear error lists the known ones."""
    try:
        return PLANTS[name]
    except KeyError:
        raise ValueError(f"unknown plant {name!r}; available: {sorted(PLANTS)}") from None
