"""The plants: pure dynamics on batched arrays, parameters as frozen dataclasses."""

from __future__ import annotations

from .._compile import jit_inline
from . import pendulum, scorbot
from ._base import N_JOINTS, NX, STATE_FIELDS, PlantSpec
from .pendulum import PendulumParams
from .scorbot import ScorbotParams

__all__ = ["PLANTS", "PlantSpec", "PendulumParams", "ScorbotParams", "plant_rates", "holding_torques",
           "get_plant",
           "NX", "N_JOINTS", "STATE_FIELDS"]  # fmt: skip

PLANTS: dict[str, PlantSpec] = {spec.name: spec for spec in (pendulum.PLANT, scorbot.PLANT)}
assert [s.plant_id for s in PLANTS.values()] == list(range(len(PLANTS)))


@jit_inline
def plant_rates(plant_id, x, u, p):
    """State derivatives of plant ``plant_id``: the one switch the compiled kernels go through.

    Numba cannot take a function as a cheap argument (a dispatcher argument costs ~12 µs per call
    from Python), so the integrator switches on an integer instead; the branch is free.
    """
    if plant_id == 0:
        return pendulum.rates(x, u, p)
    return scorbot.rates(x, u, p)


@jit_inline
def holding_torques(plant_id, q1, q2, p):
    """Torques that hold plant ``plant_id`` still at ``(q1, q2)`` (gravity, and the pendulum's
    spring), N·m: the static part of a nominal model a controller may cancel."""
    if plant_id == 0:
        return pendulum.holding_torques(q1, q2, p)
    return scorbot.holding_torques(q1, q2, p)


def get_plant(name: str) -> PlantSpec:
    """The :class:`PlantSpec` called ``name``; a clear error lists the known ones."""
    try:
        return PLANTS[name]
    except KeyError:
        raise ValueError(f"unknown plant {name!r}; available: {sorted(PLANTS)}") from None
