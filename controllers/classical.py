"""Controllers that know nothing of the funnel: zero torque, PD, PID and computed-torque PD.

They share the policy protocol of :mod:`controllers.base` (batched, per-env state where they
have one) and read the same observation fields as the paper's controllers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nsmooth_envs.plants import get_plant, per_plant

from .base import ArrayState, NominalPlant, StatefulPolicy

__all__ = ["ZeroTorque", "PD", "PID", "ComputedTorquePD"]

class _EmptyState(ArrayState):
    ARRAYS = ("started",)

    def __init__(self, n: int) -> None:
        self.started = np.zeros(n)


class _IntegralState(ArrayState):
    ARRAYS = ("integral",)

    def __init__(self, n: int) -> None:
        self.integral = np.zeros((n, 2))


class _Classical(StatefulPolicy):
    """Per-joint gains broadcast to ``(2,)``, validated ``>= 0``; error columns looked up once."""

    _gains: tuple[str, ...] = ()
    # default gains per plant: stiff enough to beat gravity and the deadzone, not tuned to the
    # funnel (read through per_plant: a plant without an entry is refused by name)
    _default_gains: dict[str, dict[str, float]] = {}

    def __init__(self, plant: NominalPlant, name: str | None = None, **gains: Any) -> None:
        super().__init__(plant, name or type(self).__name__)
        missing = [g for g in self._gains if gains.get(g) is None]
        defaults = (per_plant(self._default_gains, plant.name, f"default gains of {type(self).__name__}")
                    if missing else {})
        unknown = set(gains) - set(self._gains)
        if unknown:
            raise TypeError(f"{self.name}: unknown gain(s) {sorted(unknown)}; known: {list(self._gains)}")
        for g in self._gains:
            value = gains.get(g)
            arr = np.broadcast_to(np.asarray(defaults[g] if value is None else value, float), (2,)).copy()
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ValueError(f"{self.name}: gain {g} must be finite and >= 0, got {arr}")
            setattr(self, g, arr)
        names = plant.obs_names
        self._cols = {f: [names.index(f"{f}_{i}") for i in range(2)]
                      for f in ("q", "qdot", "yd_ddot", "e", "e_dot")}

    def initial_state(self, n: int) -> ArrayState:
        return _EmptyState(n)

    def _field(self, obs: np.ndarray, f: str) -> np.ndarray:
        return obs[:, self._cols[f]]

    def _compute(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        if not np.all(np.isfinite(obs)):
            raise ValueError(f"{self.name}: non-finite observation")
        u_max = self.plant.torque_limit
        return np.clip(self._torque(obs, state, reset), -u_max, u_max)

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _config_dict(self) -> dict[str, Any]:
        return {g: getattr(self, g).tolist() for g in self._gains}


class ZeroTorque(_Classical):
    """Always zero torque: the open-loop plant."""

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        return np.zeros((obs.shape[0], 2))


class PD(_Classical):
    """``u = −kp e − kd ė`` per joint, N·m (no model, no funnel knowledge).

    :param kp: N·m/rad (default per plant, stiff enough to beat gravity and the deadzone)
    :param kd: N·m·s/rad
    """

    _gains = ("kp", "kd")
    _default_gains = {"pendulum": {"kp": 400.0, "kd": 40.0}, "scorbot": {"kp": 300.0, "kd": 20.0}}

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        return -self.kp * self._field(obs, "e") - self.kd * self._field(obs, "e_dot")


class PID(_Classical):
    """``u = −kp e − ki ∫e dt − kd ė`` per joint, N·m; the integral (rectangle rule at the env's
    ``dt``) is clamped so that ``ki |∫e| ≤ u_max`` (anti-windup). State: the integral per env.

    :param kp: N·m/rad
    :param ki: N·m/(rad·s)
    :param kd: N·m·s/rad
    """

    _gains = ("kp", "ki", "kd")
    _default_gains = {"pendulum": {"kp": 400.0, "ki": 400.0, "kd": 40.0},
                      "scorbot": {"kp": 300.0, "ki": 300.0, "kd": 20.0}}

    def initial_state(self, n: int) -> ArrayState:
        return _IntegralState(n)

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        e = self._field(obs, "e")
        state.integral[reset] = 0.0
        state.integral += e * self.plant.dt
        bound = np.where(self.ki > 0, self.plant.torque_limit / np.maximum(self.ki, 1e-300), np.inf)
        np.clip(state.integral, -bound, bound, out=state.integral)
        return -self.kp * e - self.ki * state.integral - self.kd * self._field(obs, "e_dot")


class ComputedTorquePD(_Classical):
    """Computed torque with the nominal rigid-body model, no friction or deadzone model:
    ``u = M(q) (ÿd − kd ė − kp e) + G(q)`` where ``G`` holds the torques that keep the plant
    still (pendulum: gravity and spring at rest; arm: gravity). Coriolis terms are left out (at
    the paper's speeds, ≤ 0.3 rad/s on the arm, they are below 0.1 N·m).

    :param kp: 1/s² (acceleration gain)
    :param kd: 1/s
    """

    _gains = ("kp", "kd")
    # acceleration gains: natural frequency 20 rad/s, damping 1
    _default_gains = {"pendulum": {"kp": 400.0, "kd": 40.0}, "scorbot": {"kp": 400.0, "kd": 40.0}}

    def _torque(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        q = self._field(obs, "q")
        e, e_dot = self._field(obs, "e"), self._field(obs, "e_dot")
        v = self._field(obs, "yd_ddot") - self.kd * e_dot - self.kp * e
        spec, p = get_plant(self.plant.name), self.plant.params
        return np.einsum("nij,nj->ni", spec.mass_matrix(q, p), v) + spec.holding_torques(q, p)
