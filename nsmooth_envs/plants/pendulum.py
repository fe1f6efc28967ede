"""Spring-coupled double inverted pendulum with LuGre friction and deadzone (SPEC §2, eqs 61–63).

State ``x = [θ1, θ2, θ̇1, θ̇2, z1, z2]`` (rad from upright, counter-clockwise positive; rad/s;
LuGre bristle states). Two pendulums of length ``r`` stand ``d`` apart; a spring–damper joins
their midpoints (the ``r/2`` lever arms of eqs 61–62).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._compile import jit_inline
from .._vmath import vsincos
from ..nonsmooth import DeadzoneParams, LuGreParams, joint_torques
from ..params import flatten, layout
from ._base import PlantSpec, batched_rates

__all__ = ["PendulumParams", "rates", "derivatives", "spring_length", "spring_torques", "holding_torques",
           "PLANT"]


@dataclass(frozen=True)
class PendulumParams:
    """Physical parameters; every default is the paper's value (SPEC §2) unless tagged.

    :param J: moments of inertia, kg·m²
    :param m: masses, kg
    :param r: pendulum length, m (the spring acts at ``r/2``)
    :param d: distance between the pivots, m
    :param k: spring stiffness, N/m
    :param b: spring damping, N·s/m
    :param g: gravity, m/s² [A3: not stated in the paper]
    :param l: spring rest length, m [A4: not stated; ``l = d``, relaxed when both are upright]
    :param friction: LuGre parameters, both joints (SPEC §2)
    :param deadzone: actuator deadzones ±20 and ±10 N·m, unit slopes (SPEC §2)
    :param torque_limit: actuator saturation |u| ≤ torque_limit, N·m [A15: not given; chosen
        above the largest peak the paper's controllers reached in SPEC's scratch study (451 N·m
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


_L = layout(PendulumParams)
_J, _M, _R, _D, _K, _B, _G, _REST = (
    _L["J"], _L["m"], _L["r"], _L["d"], _L["k"], _L["b"], _L["g"], _L["l"]
)
_FRICTION, _DEADZONE = _L["friction.sigma0"], _L["deadzone.dr"]


@jit_inline
def _spring_geometry(s1, c1, s2, c2, r, d):
    """Horizontal (X) and vertical (Y) offset between the spring's ends, and its length p.

    ``p = sqrt(X² + Y²)`` equals the paper's ``sqrt(d² + d r (sinθ1 − sinθ2) + (r²/2)(1 −
    cos(θ2 − θ1)))`` [A1: the square root is implied], and ``θs = atan2(Y, X)`` [A2].
    """
    big_x = d + 0.5 * r * (s1 - s2)
    big_y = 0.5 * r * (c2 - c1)
    return big_x, big_y, np.sqrt(big_x * big_x + big_y * big_y)


@jit_inline
def rates(x, u, p, stride, lane):
    """Time derivatives of the state (eqs 61–63), branch-free, of one lane or a batch.

    Fields first and flat: field ``k`` of lane ``j`` is ``a[k * stride + j]``, so that in the
    compiled kernels' loops over lanes (envs) every field is one base address plus a constant
    offset, and LLVM vectorizes them. The spring angle θs enters only through
    ``cos(θi − θs) = (cos θi X + sin θi Y) / p`` (``cos θs = X/p``, ``sin θs = Y/p``), which
    avoids atan2.

    :param x: states, ``6 · stride``
    :param u: commanded torques, ``2 · stride``, N·m, already saturated
    :param p: flat :class:`PendulumParams`, ``P · stride``
    :param stride: lanes per field
    :param lane: which lane: an int, or an index array for a batch
    :return: tuple of the six derivatives
    """
    q1, q2, v1, v2 = x[lane], x[stride + lane], x[2 * stride + lane], x[3 * stride + lane]
    s1, c1 = vsincos(q1)
    s2, c2 = vsincos(q2)
    r, d = p[_R * stride + lane], p[_D * stride + lane]
    static1, static2, lever1, lever2, inv_length = _static(s1, c1, s2, c2, p, stride, lane)
    sin21 = s2 * c1 - c2 * s1
    length_dot = (d * r * (c1 * v1 - c2 * v2) + 0.5 * r * r * sin21 * (v2 - v1)) * (0.5 * inv_length)
    damping = p[_B * stride + lane] * length_dot
    z1_dot, friction1, applied1 = joint_torques(v1, x[4 * stride + lane], u[lane], p, stride,
                                                lane, 0, _FRICTION, _DEADZONE)  # fmt: skip
    z2_dot, friction2, applied2 = joint_torques(v2, x[5 * stride + lane], u[stride + lane], p, stride,
                                                lane, 1, _FRICTION, _DEADZONE)  # fmt: skip
    a1 = (static1 - lever1 * damping - friction1 + applied1) / p[_J * stride + lane]
    a2 = (static2 + lever2 * damping - friction2 + applied2) / p[(_J + 1) * stride + lane]
    return v1, v2, a1, a2, z1_dot, z2_dot


@jit_inline
def _static(s1, c1, s2, c2, p, stride, lane):
    """Gravity + spring-stiffness torques on both joints, the spring's lever arms
    ``(r/2) cos(θi − θs)`` (the torques the actuators must cancel to hold the pendulums still)
    and ``1 / p`` (one division where there were three: divisions dominate a vectorized
    :func:`rates`)."""
    r = p[_R * stride + lane]
    big_x, big_y, length = _spring_geometry(s1, c1, s2, c2, r, p[_D * stride + lane])
    inv_length = 1.0 / length
    stiffness = p[_K * stride + lane] * (length - p[_REST * stride + lane])
    lever1 = 0.5 * r * (c1 * big_x + s1 * big_y) * inv_length
    lever2 = 0.5 * r * (c2 * big_x + s2 * big_y) * inv_length
    g_r = p[_G * stride + lane] * r
    return (p[_M * stride + lane] * g_r * s1 - lever1 * stiffness,
            p[(_M + 1) * stride + lane] * g_r * s2 + lever2 * stiffness, lever1, lever2, inv_length)


@jit_inline
def holding_torques(q1, q2, p):
    """Actuator torques that hold the pendulums still at ``(q1, q2)`` (no friction), N·m.

    :param p: flat params ``(P,)``
    """
    s1, c1 = vsincos(q1)
    s2, c2 = vsincos(q2)
    static1, static2, _, _, _ = _static(s1, c1, s2, c2, p, 1, 0)
    return -static1, -static2


def derivatives(x: np.ndarray, u: np.ndarray, params: PendulumParams | np.ndarray) -> np.ndarray:
    """``x_dot = f(x, u, params)`` on batched arrays (leading batch axes, state last).

    :param x: state ``(..., 6)``
    :param u: commanded torque ``(..., 2)``, N·m (the deadzone is applied here; saturate first)
    :param params: :class:`PendulumParams` or its flat vector ``(..., P)``
    :return: ``(..., 6)``
    """
    p = flatten(params) if isinstance(params, PendulumParams) else params
    return batched_rates(rates, x, u, p)


def spring_length(q: np.ndarray, params: PendulumParams = PendulumParams()) -> np.ndarray:
    """Spring length p(θ1, θ2), m, for ``q`` of shape ``(..., 2)``."""
    q = np.asarray(q, float)
    s1, c1 = vsincos(q[..., 0])
    s2, c2 = vsincos(q[..., 1])
    return _spring_geometry(s1, c1, s2, c2, params.r, params.d)[2]


def spring_torques(q: np.ndarray, params: PendulumParams = PendulumParams()) -> np.ndarray:
    """Spring torques on both joints at rest (θ̇ = 0), as the dynamics apply them, N·m.

    With ``b = 0`` these must equal ``−k (p − l) ∂p/∂θi`` (energy consistency, SPEC §2).
    """
    q = np.asarray(q, float)
    s1, c1 = vsincos(q[..., 0])
    s2, c2 = vsincos(q[..., 1])
    static1, static2, _, _, _ = _static(s1, c1, s2, c2, flatten(params), 1, 0)
    gravity = params.g * params.r * np.stack([params.m[0] * s1, params.m[1] * s2], axis=-1)
    return np.stack([static1, static2], axis=-1) - gravity


def _links(q: np.ndarray, params: PendulumParams) -> list:
    """Rods and spring as segments (m): pivots at x = ∓d/2, θ from upright, CCW positive."""
    half = params.d / 2
    tips = [(-half - params.r * np.sin(q[0]), params.r * np.cos(q[0])),
            (half - params.r * np.sin(q[1]), params.r * np.cos(q[1]))]  # fmt: skip
    mids = [(-half - 0.5 * params.r * np.sin(q[0]), 0.5 * params.r * np.cos(q[0])),
            (half - 0.5 * params.r * np.sin(q[1]), 0.5 * params.r * np.cos(q[1]))]  # fmt: skip
    return [((-half, 0.0), tips[0]), ((half, 0.0), tips[1]), (mids[0], mids[1])]


PLANT = PlantSpec(
    name="pendulum",
    plant_id=0,
    params_cls=PendulumParams,
    q0=(float(np.pi / 3.6), float(np.pi / 4)),
    randomized=("J", "m", "k", "b", "friction.sigma0", "friction.sigma1", "friction.Tv",
                "friction.Ts", "friction.Tc", "deadzone.dr", "deadzone.dl"),  # fmt: skip
    links=_links,
)
