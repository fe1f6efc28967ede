"""Planar vertical 2-link arm standing in for the paper's Scorbot ER-4u (docs/model.md#scorbot) [A5].

The paper takes the Scorbot's dynamics from Han & Lee 2013, which is not available; this is a
shoulder–elbow arm with ER-4u-like public data. State ``x = [q1, q2, q̇1, q̇2, z1, z2]``:
shoulder angle from the horizontal (``q1 = 0``: upper arm horizontal, counter-clockwise/up
positive), elbow angle relative to the upper arm (``q2 = 0``: forearm in line), rad; rad/s;
LuGre bristle states.

``q = 0`` is the pose where gravity loads the shoulder most (≈ 16.9 N·m), chosen deliberately so
the benchmark is not easier than the robot. With friction (Ts = 2.5 N·m) and deadzone (2 N·m) the
worst case needs ≈ 21.4 N·m, more than the ≈ 20 N·m motor estimate; the bound is therefore
40 N·m, which leaves the paper's controllers headroom over gravity, friction and deadzone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..compiled import jit_inline
from ..funnel import FunnelParams
from ..nonsmooth import DeadzoneParams, LuGreParams, joint_torques, load_joint
from ..params import check_fields, flatten, offsets
from ..references import MultiSine, Sines, SmoothRandom
from ..vmath import vsincos
from ._base import Drawing, PlantSpec, batched_rates

__all__ = [
    "ScorbotParams",
    "Arm",
    "load",
    "rates",
    "derivatives",
    "gravity_torques",
    "inertia_matrix",
    "PLANT",
]


@dataclass(frozen=True)
class ScorbotParams:
    """Physical parameters (docs/model.md#scorbot; ER-4u-like public data [A5], estimates where stated).

    :param l: link lengths (shoulder→elbow, elbow→tip), m
    :param lc: distances of the link centres of mass from their joints, m
    :param m: link masses, kg
    :param payload: tip payload, kg
    :param inertia: link inertias about their centres of mass, kg·m²
    :param rotor_inertia: reflected rotor inertia per joint (gear ≈ 508:1; an estimate), kg·m²
    :param g: gravity, m/s²
    :param friction: LuGre, scaled to Tc = 2, Ts = 2.5 N·m (assumed: not published)
    :param deadzone: ±2 N·m, unit slopes (assumed: not published)
    :param torque_limit: |u| ≤ torque_limit, N·m (see the module docstring for why 40)
    :param joint_limit: |q| beyond this terminates the episode (a safety envelope), rad
    """

    l: tuple[float, float] = (0.221, 0.221)  # noqa: E741 (the paper's symbol)
    lc: tuple[float, float] = (0.11, 0.11)
    m: tuple[float, float] = (2.83, 3.24)
    payload: float = 0.76
    inertia: tuple[float, float] = (0.021, 0.022)
    rotor_inertia: float = 0.2
    g: float = 9.81
    friction: LuGreParams = field(default_factory=lambda: LuGreParams(Ts=(2.5, 2.5), Tc=(2.0, 2.0)))
    deadzone: DeadzoneParams = field(default_factory=lambda: DeadzoneParams(dr=(2.0, 2.0), dl=(-2.0, -2.0)))
    torque_limit: float = 40.0
    joint_limit: float = float(np.pi / 2)

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("l", "m", "torque_limit", "joint_limit"),
            nonnegative=("lc", "payload", "inertia", "rotor_inertia", "g"),
            may_be_inf=("joint_limit",),
        )


class Arm(NamedTuple):
    """One lane's :class:`ScorbotParams` (friction and deadzone aside) as named floats."""

    l1: float
    l2: float
    lc1: float
    lc2: float
    m1: float
    m2: float
    mp: float
    I1: float
    I2: float
    Ir: float
    g: float


_AT = offsets(ScorbotParams)


@jit_inline
def load(p, stride, lane):
    """Lane ``lane`` of the fields-first flat parameters ``p`` (field ``k`` at
    ``p[k * stride + lane]``; one row of params: ``stride = 1, lane = 0``): the arm's
    :class:`Arm` and the :class:`~nsmooth_envs.nonsmooth.Joint` of each joint. The only code
    that knows the arm's parameter layout."""
    at = _AT
    arm = Arm(
        p[at.l * stride + lane],
        p[(at.l + 1) * stride + lane],
        p[at.lc * stride + lane],
        p[(at.lc + 1) * stride + lane],
        p[at.m * stride + lane],
        p[(at.m + 1) * stride + lane],
        p[at.payload * stride + lane],
        p[at.inertia * stride + lane],
        p[(at.inertia + 1) * stride + lane],
        p[at.rotor_inertia * stride + lane],
        p[at.g * stride + lane],
    )
    joint1 = load_joint(p, stride, lane, 0, at.friction_sigma0, at.deadzone_dr)
    joint2 = load_joint(p, stride, lane, 1, at.friction_sigma0, at.deadzone_dr)
    return arm, joint1, joint2


@jit_inline
def gravity(c1, c12, A):
    """G(q) of docs/model.md#scorbot from ``cos q1`` and ``cos(q1 + q2)``, N·m (q = 0: both links horizontal):
    ``G1 = (m1 lc1 + (m2 + mp) l1) g cos q1 + G2``, ``G2 = (m2 lc2 + mp l2) g cos(q1 + q2)``."""
    g2 = (A.m2 * A.lc2 + A.mp * A.l2) * A.g * c12
    return (A.m1 * A.lc1 + (A.m2 + A.mp) * A.l1) * A.g * c1 + g2, g2


@jit_inline
def _cos_q1_q12(q1, q2):
    """``cos q1`` and ``cos(q1 + q2)``, the angles gravity acts through."""
    _, c1 = vsincos(q1)
    _, c12 = vsincos(q1 + q2)
    return c1, c12


@jit_inline
def holding(q1, q2, p):
    """Actuator torques that hold the arm still at ``(q1, q2)`` (no friction): G(q), N·m.

    :param p: flat params ``(P,)``
    """
    c1, c12 = _cos_q1_q12(q1, q2)
    return gravity(c1, c12, load(p, 1, 0)[0])


@jit_inline
def inertia(s2, c2, A):
    """M11, M12, M22 of M(q) and the Coriolis factor h of docs/model.md#scorbot (they depend on q2 only):

    ``M11 = m1 lc1² + m2 (l1² + lc2² + 2 l1 lc2 cos q2) + mp (l1² + l2² + 2 l1 l2 cos q2) + I1 + I2
    + Ir``, ``M12 = m2 (lc2² + l1 lc2 cos q2) + mp (l2² + l1 l2 cos q2) + I2``,
    ``M22 = m2 lc2² + mp l2² + I2 + Ir``, ``h = −(m2 lc2 + mp l2) l1 sin q2``.
    """
    m11 = (
        A.m1 * A.lc1 * A.lc1
        + A.m2 * (A.l1 * A.l1 + A.lc2 * A.lc2 + 2.0 * A.l1 * A.lc2 * c2)
        + A.mp * (A.l1 * A.l1 + A.l2 * A.l2 + 2.0 * A.l1 * A.l2 * c2)
        + A.I1
        + A.I2
        + A.Ir
    )
    m12 = A.m2 * (A.lc2 * A.lc2 + A.l1 * A.lc2 * c2) + A.mp * (A.l2 * A.l2 + A.l1 * A.l2 * c2) + A.I2
    m22 = A.m2 * A.lc2 * A.lc2 + A.mp * A.l2 * A.l2 + A.I2 + A.Ir
    return m11, m12, m22, -(A.m2 * A.lc2 + A.mp * A.l2) * A.l1 * s2


@jit_inline
def rates(x, u, p, stride, lane):
    """Time derivatives of the state, ``M(q) q̈ + C(q, q̇) q̇ + G(q) = D(u) − Tf(q̇)`` solved in
    closed form, with ``C = [[h q̇2, h (q̇1 + q̇2)], [−h q̇1, 0]]``.

    Fields first, as :func:`nsmooth_envs.plants.pendulum.rates`.

    :param x: states, ``6 · stride``
    :param u: commanded torques, ``2 · stride``, N·m, already saturated
    :param p: flat :class:`ScorbotParams`, ``P · stride``
    :param stride: lanes per field
    :param lane: which lane: an int, or an index array for a batch
    :return: tuple of the six derivatives
    """
    q1, q2, v1, v2 = x[lane], x[stride + lane], x[2 * stride + lane], x[3 * stride + lane]
    A, joint1, joint2 = load(p, stride, lane)
    s2, c2 = vsincos(q2)
    m11, m12, m22, h = inertia(s2, c2, A)
    c1, c12 = _cos_q1_q12(q1, q2)
    g1, g2 = gravity(c1, c12, A)
    z1_dot, friction1, applied1 = joint_torques(v1, x[4 * stride + lane], u[lane], joint1)
    z2_dot, friction2, applied2 = joint_torques(v2, x[5 * stride + lane], u[stride + lane], joint2)
    rhs1 = applied1 - friction1 - (h * v2 * v1 + h * (v1 + v2) * v2) - g1
    rhs2 = applied2 - friction2 + h * v1 * v1 - g2
    det = m11 * m22 - m12 * m12
    return v1, v2, (m22 * rhs1 - m12 * rhs2) / det, (m11 * rhs2 - m12 * rhs1) / det, z1_dot, z2_dot


def derivatives(x: np.ndarray, u: np.ndarray, params: ScorbotParams | np.ndarray) -> np.ndarray:
    """``x_dot = f(x, u, params)`` on batched arrays (leading batch axes, state last).

    :param x: state ``(..., 6)``
    :param u: commanded torque ``(..., 2)``, N·m (the deadzone is applied here; saturate first)
    :param params: :class:`ScorbotParams` or its flat vector ``(..., P)``
    :return: ``(..., 6)``
    """
    p = flatten(params) if isinstance(params, ScorbotParams) else params
    return batched_rates(rates, x, u, p)


def gravity_torques(q: np.ndarray, params: ScorbotParams = ScorbotParams()) -> np.ndarray:
    """G(q), N·m, for ``q`` of shape ``(..., 2)``: the torque that holds the arm still."""
    from . import batched_holding  # the registry's compiled loop (the registry imports this module)

    return batched_holding("scorbot", q, flatten(params))


def inertia_matrix(q: np.ndarray, params: ScorbotParams = ScorbotParams()) -> np.ndarray:
    """M(q), kg·m², of shape ``(..., 2, 2)`` for ``q`` of shape ``(..., 2)``."""
    s2, c2 = vsincos(np.asarray(q, float)[..., 1])
    m11, m12, m22, _ = np.broadcast_arrays(*inertia(s2, c2, load(flatten(params), 1, 0)[0]))
    return np.stack([np.stack([m11, m12], -1), np.stack([m12, m22], -1)], -2)


def _segments(q: np.ndarray, params: ScorbotParams) -> list:
    """Upper arm and forearm (m), shoulder at the origin."""
    elbow = (params.l[0] * np.cos(q[0]), params.l[0] * np.sin(q[0]))
    tip = (elbow[0] + params.l[1] * np.cos(q[0] + q[1]), elbow[1] + params.l[1] * np.sin(q[0] + q[1]))
    return [((0.0, 0.0), elbow, "link"), (elbow, tip, "link")]


def _box(params: ScorbotParams) -> tuple[float, float, float, float]:
    """What a picture must hold: the arm's reach around the shoulder."""
    reach = sum(params.l)
    return -reach, reach, -reach, reach


PLANT = PlantSpec(
    name="scorbot",
    plant_id=1,
    env_id="BLFScorbot-v0",
    params_cls=ScorbotParams,
    derivatives=derivatives,
    q0=(-0.08, 0.15),
    reference=Sines(amplitude=(0.1, 0.1), omega=(2.5132, 2.5132)),
    random_references={
        "multisine": MultiSine((0.1, 0.1), (1.0, 4.0)),
        "smooth_random": SmoothRandom((0.1, 0.1), 1.0),
    },
    funnel=FunnelParams(psi0=(0.2, 0.2), psi_ss=(0.0075, 0.005), M=0.5, a=1.0),
    randomized=(
        "l",
        "lc",
        "m",
        "payload",
        "inertia",
        "rotor_inertia",
        "friction.sigma0",
        "friction.sigma1",
        "friction.Tv",
        "friction.Ts",
        "friction.Tc",
        "deadzone.dr",
        "deadzone.dl",
    ),
    mass_matrix=inertia_matrix,
    holding_torques=gravity_torques,
    drawing=Drawing(_segments, _box, joint_names=("shoulder", "elbow")),
    dt=1e-3,
    substeps=2,
)
