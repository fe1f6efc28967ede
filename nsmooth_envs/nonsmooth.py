"""Nonsmooth actuator and joint elements: deadzone, its smooth inverse, LuGre friction
(docs/model.md#nonsmooth).

Every function here is branch-free arithmetic compiled once by :func:`nsmooth_envs.compiled.jit`:
the same dispatcher runs on batched numpy arrays (the public API, the scipy reference in the
tests) and on scalars inside the per-row kernels of :mod:`nsmooth_envs.integrate`. There is no
second, scalar copy of the physics.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .compiled import jit, jit_inline
from .params import check_fields, offsets
from .vmath import EXP_FLOOR, vexp_floored

__all__ = [
    "DeadzoneParams",
    "LuGreParams",
    "deadzone",
    "deadzone_inverse",
    "lugre_stribeck",
    "lugre_rates",
    "lugre_steady_state",
    "joint_torques",
    "load_joint",
    "Joint",
    "STATIC_TO_COULOMB_MIN",
]

STATIC_TO_COULOMB_MIN = 1e-6
"""Smallest ``Ts / Tc`` of :class:`LuGreParams`: the Stribeck curve at rest, computed as
``Tc + (Ts − Tc)``, then keeps ``Ts`` to ~1e-10 relative (the ratios of real joints are near 1:
the pendulum's 5 / 4.8, the arm's 2.5 / 2)."""


@dataclass(frozen=True)
class DeadzoneParams:
    """Actuator deadzone per joint (docs/model.md#nonsmooth, Tao & Kokotović 1994); defaults: pendulum,
    docs/model.md#pendulum.

    :param dr: right break point, N·m (> 0)
    :param dl: left break point, N·m (< 0)
    :param mr: right slope (> 0)
    :param ml: left slope (> 0)
    """

    dr: tuple[float, float] = (20.0, 10.0)
    dl: tuple[float, float] = (-20.0, -10.0)
    mr: tuple[float, float] = (1.0, 1.0)
    ml: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self) -> None:
        check_fields(self, positive=("mr", "ml"), nonnegative=("dr",), nonpositive=("dl",))


@dataclass(frozen=True)
class LuGreParams:
    """LuGre friction per joint (docs/model.md#nonsmooth, Canudas de Wit et al. 1995); defaults: pendulum,
    docs/model.md#pendulum.

    :param sigma0: bristle stiffness, N·m/rad
    :param sigma1: bristle damping, N·m·s/rad
    :param Tv: viscous coefficient, N·m·s/rad
    :param vs: Stribeck velocity, rad/s
    :param Ts: static (stiction) torque, N·m (> 0, and at least ``STATIC_TO_COULOMB_MIN · Tc``)
    :param Tc: Coulomb torque, N·m

    The bristle rate ``z' = v − σ0 |v| z / g(v)`` divides by the Stribeck curve ``g(v) = Tc +
    (Ts − Tc) exp(−(v/vs)²)``, whose value at rest is ``Ts``: ``Ts = 0`` (or a ``Ts`` so far below
    ``Tc`` that ``Tc + (Ts − Tc)`` rounds to 0) would make friction NaN, so it is refused.
    """

    sigma0: tuple[float, float] = (100.0, 100.0)
    sigma1: tuple[float, float] = (1.0, 1.0)
    Tv: tuple[float, float] = (1.0, 1.0)
    vs: tuple[float, float] = (0.1, 0.1)
    Ts: tuple[float, float] = (5.0, 5.0)
    Tc: tuple[float, float] = (4.8, 4.8)

    def __post_init__(self) -> None:
        check_fields(self, positive=("vs", "Ts"), nonnegative=("sigma0", "sigma1", "Tv", "Tc"))
        ts, tc = np.atleast_1d(np.asarray(self.Ts, float)), np.atleast_1d(np.asarray(self.Tc, float))
        if np.any(ts < STATIC_TO_COULOMB_MIN * tc):
            raise ValueError(
                f"LuGreParams.Ts must be >= {STATIC_TO_COULOMB_MIN:g} · Tc (g(0) = Ts must not "
                f"round to 0 in Tc + (Ts − Tc)), got Ts={self.Ts!r}, Tc={self.Tc!r}"
            )


@jit_inline
def deadzone(u, dr, dl, mr, ml):
    """Deadzone output D(u) (docs/model.md#nonsmooth).

    ``mr (u - dr)`` above ``dr``, ``ml (u - dl)`` below ``dl``, zero between; written with
    max/min so that it is branch-free on arrays and on scalars alike.

    :param u: commanded torque, N·m (array or scalar; all arguments broadcast)
    :return: applied torque, N·m
    """
    return mr * np.maximum(u - dr, 0.0) + ml * np.minimum(u - dl, 0.0)


@jit_inline
def deadzone_inverse(ud, dr, dl, mr, ml, eps=0.5):
    """Smooth deadzone inverse used by the *-WDF compensators (docs/model.md#nonsmooth).

    ``u = (ud/mr + dr) phi + (ud/ml + dl) (1 - phi)`` with ``phi = 1 / (1 + exp(-2 ud / eps))``.
    ``deadzone(deadzone_inverse(ud))`` equals ``ud`` up to a residual that vanishes as
    ``|ud| / eps`` grows (at most ~1 N·m at ``eps = 0.5``).

    :param ud: desired applied torque, N·m
    :param eps: smoothing width, N·m
    :return: commanded torque, N·m
    """
    phi = 1.0 / (1.0 + np.exp(np.minimum(-2.0 * ud / eps, -EXP_FLOOR)))
    return (ud / mr + dr) * phi + (ud / ml + dl) * (1.0 - phi)


@jit_inline
def lugre_stribeck(v, vs, Ts, Tc):
    """Stribeck curve g(v) = Tc + (Ts - Tc) exp(-(v/vs)^2) (docs/model.md#nonsmooth), N·m (exp without a call,
    :func:`nsmooth_envs.vmath.vexp_floored`, so that loops over envs vectorize)."""
    ratio = v / vs
    return Tc + (Ts - Tc) * vexp_floored(-ratio * ratio)


@jit_inline
def lugre_rates(v, z, sigma0, sigma1, Tv, vs, Ts, Tc):
    """LuGre bristle rate and friction torque (docs/model.md#nonsmooth).

    ``z' = v - sigma0 |v| z / g(v)``, ``Tf = sigma0 z + sigma1 z' + Tv v``.

    :param v: joint velocity, rad/s
    :param z: bristle deflection (hidden state), rad
    :return: ``(z_dot, friction_torque)``
    """
    z_dot = v - sigma0 * np.abs(v) * z / lugre_stribeck(v, vs, Ts, Tc)
    return z_dot, sigma0 * z + sigma1 * z_dot + Tv * v


@jit
def lugre_steady_state(v, Tv, vs, Ts, Tc):
    """Friction at constant velocity, ``g(v) sgn(v) + Tv v`` (docs/model.md#nonsmooth): what LuGre converges
    to."""
    return lugre_stribeck(v, vs, Ts, Tc) * np.sign(v) + Tv * v


class Joint(NamedTuple):
    """One joint's friction and deadzone parameters as named floats (one lane's, or arrays of
    a batch's): what :func:`load_joint` reads from a flat parameter block."""

    sigma0: float
    sigma1: float
    Tv: float
    vs: float
    Ts: float
    Tc: float
    dr: float
    dl: float
    mr: float
    ml: float


# Offsets inside the flattened LuGreParams / DeadzoneParams blocks (see nsmooth_envs.params).
_LG = offsets(LuGreParams)
_DZ = offsets(DeadzoneParams)


@jit_inline
def load_joint(p, stride, lane, j, friction_at, deadzone_at):
    """Joint ``j``'s :class:`Joint` from fields-first plant parameters ``p`` (field ``k`` of lane
    ``lane`` at ``p[k * stride + lane]``; one row of params is ``stride = 1, lane = 0``), whose
    ``friction`` and ``deadzone`` blocks start at ``friction_at`` and ``deadzone_at``: the only
    code that knows where a joint's parameters lie."""
    f, d = friction_at + j, deadzone_at + j
    return Joint(
        p[(f + _LG.sigma0) * stride + lane],
        p[(f + _LG.sigma1) * stride + lane],
        p[(f + _LG.Tv) * stride + lane],
        p[(f + _LG.vs) * stride + lane],
        p[(f + _LG.Ts) * stride + lane],
        p[(f + _LG.Tc) * stride + lane],
        p[(d + _DZ.dr) * stride + lane],
        p[(d + _DZ.dl) * stride + lane],
        p[(d + _DZ.mr) * stride + lane],
        p[(d + _DZ.ml) * stride + lane],
    )


@jit_inline
def joint_torques(v, z, u, joint):
    """LuGre friction and deadzone at one joint.

    :param v: joint velocity, rad/s
    :param z: bristle state, rad
    :param u: commanded torque (already saturated), N·m
    :param joint: its :class:`Joint`
    :return: ``(z_dot, friction_torque, applied_torque)``
    """
    z_dot, friction = lugre_rates(v, z, joint.sigma0, joint.sigma1, joint.Tv, joint.vs, joint.Ts, joint.Tc)
    return z_dot, friction, deadzone(u, joint.dr, joint.dl, joint.mr, joint.ml)
