"""The nominal plant's terms a model-based controller adds to its feedback
(:class:`NominalModel`): what PID-DZ, CT-FF, the LQR, the Kalman estimator and FUNNEL-CT-KF know
of the plant, from the :class:`~nsmooth.controllers.base.NominalPlant`'s parameters."""

from __future__ import annotations

import numpy as np

from nsmooth_envs.nonsmooth import deadzone_inverse, lugre_stribeck
from nsmooth_envs.params import flatten
from nsmooth_envs.plants import batched_holding, get_plant

from .base import NominalPlant

__all__ = ["NominalModel"]


class NominalModel:
    """The nominal plant's terms a model-based classical controller adds to its feedback: the
    holding torques ``G(q)``, the inertial torque ``M(q) a``, the steady-state friction and the
    deadzone inverse, all from the :class:`~nsmooth.controllers.base.NominalPlant`'s parameters.

    :param plant: the nominal plant
    :param deadzone_eps: smoothing ε of the deadzone inverse, N·m (docs/model.md#nonsmooth: 0.5)
    :param friction_eps: εv of the smoothed ``sgn v = tanh(v/εv)`` in the friction model, rad/s
    """

    def __init__(self, plant: NominalPlant, deadzone_eps: float = 0.5, friction_eps: float = 0.01) -> None:
        if not (np.isfinite(deadzone_eps) and deadzone_eps > 0):
            raise ValueError(f"deadzone_eps must be > 0 N·m, got {deadzone_eps}")
        if not (np.isfinite(friction_eps) and friction_eps > 0):
            raise ValueError(f"friction_eps must be > 0 rad/s, got {friction_eps}")
        self.spec, self.params = get_plant(plant.name), plant.params
        self.flat_params = flatten(plant.params)  # flattened once: the per-step call is compiled
        self.deadzone_eps, self.friction_eps = float(deadzone_eps), float(friction_eps)
        dz, fr = plant.params.deadzone, plant.params.friction
        self.dr, self.dl, self.mr, self.ml = (
            np.asarray(getattr(dz, f), float) for f in ("dr", "dl", "mr", "ml")
        )
        self.vs, self.Ts, self.Tc, self.Tv = (
            np.asarray(getattr(fr, f), float) for f in ("vs", "Ts", "Tc", "Tv")
        )

    def holding(self, q: np.ndarray) -> np.ndarray:
        """``G(q)``: the torques that hold the plant still at ``q (n, 2)`` (gravity; the pendulum's
        spring), N·m: the plant's ``holding_torques`` on parameters flattened once (a compiled loop
        over the rows: the same function on arrays compiled for ~25 s on a cold cache)."""
        return batched_holding(self.spec.name, q, self.flat_params)

    def inertial(self, q: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
        """``M(q) a``, N·m, for ``q`` and ``a`` of shape ``(n, 2)``."""
        return np.einsum("nij,nj->ni", self.spec.mass_matrix(q, self.params), acceleration)

    def friction(self, v: np.ndarray) -> np.ndarray:
        """The nominal LuGre friction at constant velocity ``v (n, 2)``, N·m: the Coulomb, Stribeck
        and viscous steady state ``g(v) sgn v + Tv v`` (docs/model.md#nonsmooth), ``g(v) = Tc + (Ts − Tc)
        exp(−(v/vs)²)``, with ``sgn v`` smoothed to ``tanh(v/εv)`` (no jump at a reversal)."""
        return lugre_stribeck(v, self.vs, self.Ts, self.Tc) * np.tanh(v / self.friction_eps) + self.Tv * v

    def saturated(self, desired: np.ndarray) -> np.ndarray:
        """``desired (n, 2)`` clipped to what the saturated actuator can apply through the nominal
        deadzone, ``[ml (−u_max − dl), mr (u_max − dr)]``, N·m."""
        u_max = float(self.params.torque_limit)
        return np.clip(desired, self.ml * (-u_max - self.dl), self.mr * (u_max - self.dr))

    def through_deadzone(self, desired: np.ndarray) -> np.ndarray:
        """The command whose nominal deadzone output is ``desired (n, 2)``, N·m: the smooth
        inverse :func:`nsmooth_envs.nonsmooth.deadzone_inverse` (as the *-WDF variants use)."""
        return deadzone_inverse(desired, self.dr, self.dl, self.mr, self.ml, self.deadzone_eps)
