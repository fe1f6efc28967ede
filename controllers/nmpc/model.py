"""The two plants' equations in CasADi (docs/model.md#nonsmooth, #pendulum, #scorbot): a copy of
``nsmooth_envs.plants`` for the NMPC.

The numba physics cannot be traced by CasADi, so the equations are written here once more, on
the same named parameters (:class:`~nsmooth_envs.plants.pendulum.Pendulum`,
:class:`~nsmooth_envs.plants.scorbot.Arm`, :class:`~nsmooth_envs.nonsmooth.Joint`), read from the
same flat parameter vector (:func:`nsmooth_envs.params.flatten`). ``tests/test_nmpc.py`` holds
:func:`rates` equal to ``PlantSpec.derivatives`` to 1e-9 on random states, torques and
parameters of both plants.

Two readings of the same equations:

* **exact** (``smoothing=0``, input the commanded torque ``u``): what the env integrates, the
  deadzone ``D(u)`` and ``|v|`` of LuGre as they are;
* **prediction** (:class:`PredictionModel`, input the *applied* torque ``w = D(u)``): the NMPC
  plans the torque after the deadzone and commands the nominal deadzone's exact inverse
  (:func:`deadzone_inverse_exact`), so the plan is smooth in its input; ``|v|`` in the bristle
  rate is ``sqrt(v² + ε²)`` so that the NLP has derivatives everywhere.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from nsmooth_envs.nonsmooth import DeadzoneParams, Joint, LuGreParams
from nsmooth_envs.params import offsets
from nsmooth_envs.plants import NX, PendulumParams, ScorbotParams, per_plant
from nsmooth_envs.plants.pendulum import Pendulum
from nsmooth_envs.plants.scorbot import Arm
from nsmooth_envs.vmath import EXP_FLOOR

__all__ = [
    "rates",
    "applied_rates",
    "joint_params",
    "pendulum_params",
    "arm_params",
    "deadzone",
    "lugre",
    "deadzone_inverse_exact",
    "PredictionModel",
    "rk4",
    "PARAM_CLASSES",
]

PARAM_CLASSES: dict[str, type] = {"pendulum": PendulumParams, "scorbot": ScorbotParams}
"""The params dataclass of each plant, whose flat vector :func:`rates` reads."""

_LG, _DZ = offsets(LuGreParams), offsets(DeadzoneParams)


# --- the parameters, by name (the only code here that knows the flat layout) -------------------


def joint_params(p, friction_at: int, deadzone_at: int, j: int) -> Joint:
    """Joint ``j``'s friction and deadzone from the flat params ``p`` (as
    :func:`nsmooth_envs.nonsmooth.load_joint`)."""
    f, d = friction_at + j, deadzone_at + j
    return Joint(
        p[f + _LG.sigma0],
        p[f + _LG.sigma1],
        p[f + _LG.Tv],
        p[f + _LG.vs],
        p[f + _LG.Ts],
        p[f + _LG.Tc],
        p[d + _DZ.dr],
        p[d + _DZ.dl],
        p[d + _DZ.mr],
        p[d + _DZ.ml],
    )


def pendulum_params(p) -> tuple[Pendulum, Joint, Joint]:
    """The pendulum's named parameters from its flat vector (as ``plants.pendulum.load``)."""
    at = offsets(PendulumParams)
    P = Pendulum(
        p[at.J], p[at.J + 1], p[at.m], p[at.m + 1], p[at.r], p[at.d], p[at.k], p[at.b], p[at.g], p[at.l]
    )
    return P, *(joint_params(p, at.friction_sigma0, at.deadzone_dr, j) for j in range(2))


def arm_params(p) -> tuple[Arm, Joint, Joint]:
    """The arm's named parameters from its flat vector (as ``plants.scorbot.load``)."""
    at = offsets(ScorbotParams)
    A = Arm(
        p[at.l],
        p[at.l + 1],
        p[at.lc],
        p[at.lc + 1],
        p[at.m],
        p[at.m + 1],
        p[at.payload],
        p[at.inertia],
        p[at.inertia + 1],
        p[at.rotor_inertia],
        p[at.g],
    )
    return A, *(joint_params(p, at.friction_sigma0, at.deadzone_dr, j) for j in range(2))


# --- the nonsmooth elements (docs/model.md#nonsmooth)
# --------------------------------------------------------


def deadzone(u, J: Joint):
    """``D(u) = mr max(u − dr, 0) + ml min(u − dl, 0)``."""
    return J.mr * ca.fmax(u - J.dr, 0.0) + J.ml * ca.fmin(u - J.dl, 0.0)


def deadzone_inverse_exact(w: np.ndarray, dr, dl, mr, ml) -> np.ndarray:
    """The command ``u`` whose deadzone output is ``w`` exactly: ``w/mr + dr`` for ``w > 0``,
    ``w/ml + dl`` for ``w < 0``, 0 for ``w = 0`` (numpy, per joint)."""
    w = np.asarray(w, dtype=np.float64)
    return np.where(w > 0, w / mr + dr, np.where(w < 0, w / ml + dl, 0.0))


def lugre(v, z, J: Joint, smoothing: float = 0.0):
    """LuGre: ``g(v) = Tc + (Ts − Tc) exp(−(v/vs)²)`` (the exponent floored at ``EXP_FLOOR`` as
    the env does), ``z' = v − σ0 |v| z / g(v)``, ``Tf = σ0 z + σ1 z' + Tv v``.

    :param smoothing: ``ε`` of ``|v| ≈ sqrt(v² + ε²)``, rad/s (0: the exact ``|v|``)
    :return: ``(z_dot, friction)``
    """
    ratio = v / J.vs
    stribeck = J.Tc + (J.Ts - J.Tc) * ca.exp(ca.fmax(-ratio * ratio, EXP_FLOOR))
    speed = ca.fabs(v) if smoothing == 0 else ca.sqrt(v * v + smoothing * smoothing)
    z_dot = v - J.sigma0 * speed * z / stribeck
    return z_dot, J.sigma0 * z + J.sigma1 * z_dot + J.Tv * v


# --- the plants (docs/model.md#pendulum, #scorbot)
# --------------------------------------------------------------------


def _pendulum_accelerations(q, v, applied, friction, p):
    """``J1 θ̈1 = m1 g r sinθ1 − (r/2) F cos(θ1 − θs) − Tf1 + D1``, ``J2 θ̈2 = m2 g r sinθ2 +
    (r/2) F cos(θ2 − θs) − Tf2 + D2``, ``F = k (p − l) + b ṗ`` (eqs 61–63, [A1], [A2]): the
    spring's ``cos(θi − θs) = (cosθi X + sinθi Y) / p`` with ``X = d + (r/2)(sinθ1 − sinθ2)``,
    ``Y = (r/2)(cosθ2 − cosθ1)``, ``p = sqrt(X² + Y²)``."""
    P = pendulum_params(p)[0]
    s1, c1, s2, c2 = ca.sin(q[0]), ca.cos(q[0]), ca.sin(q[1]), ca.cos(q[1])
    big_x = P.d + 0.5 * P.r * (s1 - s2)
    big_y = 0.5 * P.r * (c2 - c1)
    length = ca.sqrt(big_x * big_x + big_y * big_y)
    lever1 = 0.5 * P.r * (c1 * big_x + s1 * big_y) / length
    lever2 = 0.5 * P.r * (c2 * big_x + s2 * big_y) / length
    elastic = P.k * (length - P.l)
    sin21 = s2 * c1 - c2 * s1  # sin(θ2 − θ1)
    length_dot = (P.d * P.r * (c1 * v[0] - c2 * v[1]) + 0.5 * P.r * P.r * sin21 * (v[1] - v[0])) / (
        2 * length
    )
    damping = P.b * length_dot
    gravity_r = P.g * P.r
    a1 = (P.m1 * gravity_r * s1 - lever1 * elastic - lever1 * damping - friction[0] + applied[0]) / P.J1
    a2 = (P.m2 * gravity_r * s2 + lever2 * elastic + lever2 * damping - friction[1] + applied[1]) / P.J2
    return a1, a2


def _arm_accelerations(q, v, applied, friction, p):
    """``M(q) q̈ + C(q, q̇) q̇ + G(q) = D(u) − Tf`` solved in closed form (docs/model.md#scorbot), with
    ``C = [[h q̇2, h (q̇1 + q̇2)], [−h q̇1, 0]]``, ``h = −(m2 lc2 + mp l2) l1 sin q2``."""
    A = arm_params(p)[0]
    c2, s2 = ca.cos(q[1]), ca.sin(q[1])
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
    h = -(A.m2 * A.lc2 + A.mp * A.l2) * A.l1 * s2
    g2 = (A.m2 * A.lc2 + A.mp * A.l2) * A.g * ca.cos(q[0] + q[1])
    g1 = (A.m1 * A.lc1 + (A.m2 + A.mp) * A.l1) * A.g * ca.cos(q[0]) + g2
    rhs1 = applied[0] - friction[0] - (h * v[1] * v[0] + h * (v[0] + v[1]) * v[1]) - g1
    rhs2 = applied[1] - friction[1] + h * v[0] * v[0] - g2
    det = m11 * m22 - m12 * m12
    return (m22 * rhs1 - m12 * rhs2) / det, (m11 * rhs2 - m12 * rhs1) / det


_ACCELERATIONS: dict[str, Callable] = {"pendulum": _pendulum_accelerations, "scorbot": _arm_accelerations}
_JOINTS: dict[str, Callable] = {"pendulum": pendulum_params, "scorbot": arm_params}


def applied_rates(plant: str, x, w, p, smoothing: float = 0.0):
    """``ẋ`` of ``x = [q1, q2, q̇1, q̇2, z1, z2]`` under the *applied* torques ``w`` (after the
    deadzone), a CasADi column of 6.

    :param smoothing: ``ε`` of LuGre's ``|v|`` (0: exact)
    """
    accelerations = per_plant(_ACCELERATIONS, plant, "CasADi model")
    _, joint1, joint2 = _JOINTS[plant](p)
    z1_dot, friction1 = lugre(x[2], x[4], joint1, smoothing)
    z2_dot, friction2 = lugre(x[3], x[5], joint2, smoothing)
    a1, a2 = accelerations(x[0:2], x[2:4], w, (friction1, friction2), p)
    return ca.vertcat(x[2], x[3], a1, a2, z1_dot, z2_dot)


def rates(plant: str, x, u, p):
    """``ẋ = f(x, u, p)`` exactly as the env's physics (``PlantSpec.derivatives``): ``u`` is the
    commanded (saturated) torque, the deadzone is applied here."""
    _, joint1, joint2 = per_plant(_JOINTS, plant, "CasADi model")(p)
    return applied_rates(plant, x, ca.vertcat(deadzone(u[0], joint1), deadzone(u[1], joint2)), p)


def rk4(f: Callable, x, w, h: float, steps: int):
    """``steps`` classical RK4 steps of ``h / steps`` of ``ẋ = f(x, w)`` with ``w`` held."""
    dt = h / steps
    for _ in range(steps):
        k1 = f(x, w)
        k2 = f(x + 0.5 * dt * k1, w)
        k3 = f(x + 0.5 * dt * k2, w)
        k4 = f(x + dt * k3, w)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@dataclass(frozen=True)
class PredictionModel:
    """The NMPC's model of one plant: applied torque in, state after one control interval out.

    :param plant: plant name
    :param interval: the control interval (the plan's zero-order hold), s
    :param rk4_steps: RK4 steps per interval (the bristle rate ``σ0 |v| / g(v)`` reaches
        ~200 1/s at 10 rad/s on the pendulum: 10 ms needs two steps to stay accurate)
    :param smoothing: ``ε`` of LuGre's ``|v|``, rad/s
    """

    plant: str
    interval: float
    rk4_steps: int = 2
    smoothing: float = 1e-3

    def step_function(self, n_params: int) -> ca.Function:
        """``F(x, w, p) -> x⁺`` over one interval, as a CasADi SX function."""
        x, w, p = ca.SX.sym("x", NX), ca.SX.sym("w", 2), ca.SX.sym("p", n_params)

        def f(state, torque):
            return applied_rates(self.plant, state, torque, p, self.smoothing)

        return ca.Function(
            "F", [x, w, p], [rk4(f, x, w, self.interval, self.rk4_steps)], ["x", "w", "p"], ["x_next"]
        )
