"""Spring-coupled double inverted pendulum with LuGre friction and deadzone (docs/model.md#pendulum, eqs
61–63).

State ``x = [θ1, θ2, θ̇1, θ̇2, z1, z2]`` (rad from upright, counter-clockwise positive; rad/s;
LuGre bristle states). Two pendulums of length ``r`` stand ``d`` apart; a spring–damper joins
their midpoints (the ``r/2`` lever arms of eqs 61–62).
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
    "PendulumParams",
    "Pendulum",
    "load",
    "rates",
    "derivatives",
    "spring_length",
    "spring_torques",
    "holding_torques",
    "mass_matrix",
    "PLANT",
]


@dataclass(frozen=True)
class PendulumParams:
    """Physical parameters; every default is the paper's value (docs/model.md#pendulum) unless tagged.

    :param J: moments of inertia, kg·m²
    :param m: masses, kg
    :param r: pendulum length, m (the spring acts at ``r/2``)
    :param d: distance between the pivots, m
    :param k: spring stiffness, N/m
    :param b: spring damping, N·s/m
    :param g: gravity, m/s² [A3: not stated in the paper]
    :param l: spring rest length, m [A4: not stated; ``l = d``, relaxed when both are upright]
    :param friction: LuGre parameters, both joints (docs/model.md#pendulum)
    :param deadzone: actuator deadzones ±20 and ±10 N·m, unit slopes (docs/model.md#pendulum)
    :param torque_limit: actuator saturation |u| ≤ torque_limit, N·m [A15: not given; chosen
        above the largest peak the paper's controllers reached in a scratch study (451 N·m
        over 30 s) so that they do not saturate]
    :param joint_limit: |θ| beyond this has fallen past horizontal: the episode terminates, rad
    """

    J: tuple[float, float] = (0.5, 0.625)
    m: tuple[float, float] = (2.0, 2.5)
    r: float = 0.5
    d: float = 0.5
    k: float = 150.0
    b: float = 1.0
    g: float = 9.81
    l: float = 0.5  # noqa: E741 (the paper's symbol)
    friction: LuGreParams = field(default_factory=LuGreParams)
    deadzone: DeadzoneParams = field(default_factory=DeadzoneParams)
    torque_limit: float = 500.0
    joint_limit: float = float(np.pi / 2)

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("J", "m", "r", "d", "torque_limit", "joint_limit"),
            nonnegative=("k", "b", "g", "l"),
            may_be_inf=("joint_limit",),
        )


class Pendulum(NamedTuple):
    """One lane's :class:`PendulumParams` (friction and deadzone aside) as named floats."""

    J1: float
    J2: float
    m1: float
    m2: float
    r: float
    d: float
    k: float
    b: float
    g: float
    l: float  # noqa: E741 (the paper's symbol)


_AT = offsets(PendulumParams)


@jit_inline
def load(p, stride, lane):
    """Lane ``lane`` of the fields-first flat parameters ``p`` (field ``k`` at
    ``p[k * stride + lane]``; one row of params: ``stride = 1, lane = 0``): the plant's
    :class:`Pendulum` and the :class:`~nsmooth_envs.nonsmooth.Joint` of each joint. The only
    code that knows the pendulum's parameter layout."""
    at = _AT
    params = Pendulum(
        p[at.J * stride + lane],
        p[(at.J + 1) * stride + lane],
        p[at.m * stride + lane],
        p[(at.m + 1) * stride + lane],
        p[at.r * stride + lane],
        p[at.d * stride + lane],
        p[at.k * stride + lane],
        p[at.b * stride + lane],
        p[at.g * stride + lane],
        p[at.l * stride + lane],
    )
    joint1 = load_joint(p, stride, lane, 0, at.friction_sigma0, at.deadzone_dr)
    joint2 = load_joint(p, stride, lane, 1, at.friction_sigma0, at.deadzone_dr)
    return params, joint1, joint2


@jit_inline
def spring(s1, c1, s2, c2, P):
    """The spring between the rods' midpoints at angles with sines ``s`` and cosines ``c``
    (eqs 61–62): its lever arms ``(r/2) cos(θi − θs)``, ``1/p`` and its elastic force
    ``k (p − l)``.

    ``p = sqrt(X² + Y²)`` with ``X = d + (r/2)(sinθ1 − sinθ2)``, ``Y = (r/2)(cosθ2 − cosθ1)``
    equals the paper's ``sqrt(d² + d r (sinθ1 − sinθ2) + (r²/2)(1 − cos(θ2 − θ1)))`` [A1], and
    ``θs = atan2(Y, X)`` [A2] enters only through ``cos(θi − θs) = (cosθi X + sinθi Y) / p``,
    which needs no atan2. One ``1/p`` serves all three quotients (divisions dominate a
    vectorized :func:`rates`).
    """
    big_x = P.d + 0.5 * P.r * (s1 - s2)
    big_y = 0.5 * P.r * (c2 - c1)
    length = np.sqrt(big_x * big_x + big_y * big_y)
    inv_length = 1.0 / length
    lever1 = 0.5 * P.r * (c1 * big_x + s1 * big_y) * inv_length
    lever2 = 0.5 * P.r * (c2 * big_x + s2 * big_y) * inv_length
    return lever1, lever2, inv_length, length, P.k * (length - P.l)


@jit_inline
def rates(x, u, p, stride, lane):
    """Time derivatives of the state (eqs 61–63), of one lane or a batch:

    ``J1 θ̈1 = m1 g r sinθ1 − (r/2) F cos(θ1 − θs) − Tf1 + D1(u1)``,
    ``J2 θ̈2 = m2 g r sinθ2 + (r/2) F cos(θ2 − θs) − Tf2 + D2(u2)``, ``F = k (p − l) + b ṗ``.

    ``F`` is applied as its elastic and damping parts, each times its lever arm, in the order of
    the stored trajectories (their sum first would round differently).

    Fields first and flat: field ``k`` of lane ``j`` is ``a[k * stride + j]``, so that in the
    compiled kernels' loops over lanes (envs) every field is one base address plus a constant
    offset, and LLVM vectorizes them.

    :param x: states, ``6 · stride``
    :param u: commanded torques, ``2 · stride``, N·m, already saturated
    :param p: flat :class:`PendulumParams`, ``P · stride``
    :param stride: lanes per field
    :param lane: which lane: an int, or an index array for a batch
    :return: tuple of the six derivatives
    """
    q1, q2, v1, v2 = x[lane], x[stride + lane], x[2 * stride + lane], x[3 * stride + lane]
    P, joint1, joint2 = load(p, stride, lane)
    s1, c1 = vsincos(q1)
    s2, c2 = vsincos(q2)
    lever1, lever2, inv_length, _, elastic = spring(s1, c1, s2, c2, P)
    sin21 = s2 * c1 - c2 * s1  # sin(θ2 − θ1)
    length_dot = (P.d * P.r * (c1 * v1 - c2 * v2) + 0.5 * P.r * P.r * sin21 * (v2 - v1)) * (0.5 * inv_length)
    damping = P.b * length_dot
    z1_dot, friction1, applied1 = joint_torques(v1, x[4 * stride + lane], u[lane], joint1)
    z2_dot, friction2, applied2 = joint_torques(v2, x[5 * stride + lane], u[stride + lane], joint2)
    gravity_r = P.g * P.r
    a1 = (P.m1 * gravity_r * s1 - lever1 * elastic - lever1 * damping - friction1 + applied1) / P.J1
    a2 = (P.m2 * gravity_r * s2 + lever2 * elastic + lever2 * damping - friction2 + applied2) / P.J2
    return v1, v2, a1, a2, z1_dot, z2_dot


@jit_inline
def holding(q1, q2, p):
    """Actuator torques that hold the pendulums still at ``(q1, q2)`` (no friction), N·m:
    gravity and the spring at rest.

    :param p: flat params ``(P,)``
    """
    P, _, _ = load(p, 1, 0)
    s1, c1 = vsincos(q1)
    s2, c2 = vsincos(q2)
    lever1, lever2, _, _, elastic = spring(s1, c1, s2, c2, P)
    gravity_r = P.g * P.r
    return -(P.m1 * gravity_r * s1 - lever1 * elastic), -(P.m2 * gravity_r * s2 + lever2 * elastic)


def derivatives(x: np.ndarray, u: np.ndarray, params: PendulumParams | np.ndarray) -> np.ndarray:
    """``x_dot = f(x, u, params)`` on batched arrays (leading batch axes, state last).

    :param x: state ``(..., 6)``
    :param u: commanded torque ``(..., 2)``, N·m (the deadzone is applied here; saturate first)
    :param params: :class:`PendulumParams` or its flat vector ``(..., P)``
    :return: ``(..., 6)``
    """
    p = flatten(params) if isinstance(params, PendulumParams) else params
    return batched_rates(rates, x, u, p)


def _load_row(params: PendulumParams) -> Pendulum:
    return load(flatten(params), 1, 0)[0]


def spring_length(q: np.ndarray, params: PendulumParams = PendulumParams()) -> np.ndarray:
    """Spring length p(θ1, θ2), m, for ``q`` of shape ``(..., 2)``."""
    q = np.asarray(q, float)
    s1, c1 = vsincos(q[..., 0])
    s2, c2 = vsincos(q[..., 1])
    return spring(s1, c1, s2, c2, _load_row(params))[3]


def spring_torques(q: np.ndarray, params: PendulumParams = PendulumParams()) -> np.ndarray:
    """Spring torques on both joints at rest (θ̇ = 0), as the dynamics apply them, N·m.

    With ``b = 0`` these must equal ``−k (p − l) ∂p/∂θi`` (energy consistency, docs/model.md#pendulum).
    """
    q = np.asarray(q, float)
    s1, c1 = vsincos(q[..., 0])
    s2, c2 = vsincos(q[..., 1])
    lever1, lever2, _, _, elastic = spring(s1, c1, s2, c2, _load_row(params))
    return np.stack(np.broadcast_arrays(-lever1 * elastic, lever2 * elastic), axis=-1)


def holding_torques(q: np.ndarray, params: PendulumParams = PendulumParams()) -> np.ndarray:
    """Torques that hold the pendulums still at ``q (..., 2)`` (gravity and spring), N·m."""
    from . import batched_holding  # the registry's compiled loop (the registry imports this module)

    return batched_holding("pendulum", q, flatten(params))


def mass_matrix(q: np.ndarray, params: PendulumParams = PendulumParams()) -> np.ndarray:
    """``diag(J1, J2)``, kg·m², of shape ``(..., 2, 2)`` for ``q (..., 2)`` (the rods are
    decoupled but for the spring)."""
    lead = np.shape(q)[:-1]
    return np.broadcast_to(np.diag(np.asarray(params.J, float)), lead + (2, 2)).copy()


def _segments(q: np.ndarray, params: PendulumParams) -> list:
    """Rods and spring (m): pivots at x = ∓d/2, θ from upright, CCW positive; the spring joins
    the rods' midpoints."""
    half, r = params.d / 2, params.r
    pivots = ((-half, 0.0), (half, 0.0))
    tips = [(x0 - r * np.sin(a), r * np.cos(a)) for (x0, _), a in zip(pivots, q, strict=True)]
    mids = [(x0 - 0.5 * r * np.sin(a), 0.5 * r * np.cos(a)) for (x0, _), a in zip(pivots, q, strict=True)]
    return [(pivots[0], tips[0], "link"), (pivots[1], tips[1], "link"), (mids[0], mids[1], "spring")]


def _box(params: PendulumParams) -> tuple[float, float, float, float]:
    """What a picture must hold: the rods stay above their pivots (past horizontal the episode
    ends)."""
    reach = params.d / 2 + params.r
    return -reach, reach, -0.2 * params.r, 1.2 * params.r


PLANT = PlantSpec(
    name="pendulum",
    plant_id=0,
    env_id="BLFPendulum-v0",
    params_cls=PendulumParams,
    derivatives=derivatives,
    q0=(float(np.pi / 3.6), float(np.pi / 4)),
    reference=Sines(amplitude=(0.5, 0.4), omega=(2 * np.pi, np.pi)),
    random_references={
        "multisine": MultiSine((0.5, 0.4), (0.5 * np.pi, 2.5 * np.pi)),
        "smooth_random": SmoothRandom((0.5, 0.4), 1.0),
    },
    funnel=FunnelParams(psi0=(np.pi / 3, np.pi / 2), psi_ss=(np.pi / 360, np.pi / 360), M=0.2, a=1.0),
    randomized=(
        "J",
        "m",
        "k",
        "b",
        "friction.sigma0",
        "friction.sigma1",
        "friction.Tv",
        "friction.Ts",
        "friction.Tc",
        "deadzone.dr",
        "deadzone.dl",
    ),
    mass_matrix=mass_matrix,
    holding_torques=holding_torques,
    drawing=Drawing(_segments, _box, joint_names=("rod 1", "rod 2")),
    dt=1e-3,
    substeps=2,
)
