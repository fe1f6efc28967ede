"""Controllers that know nothing of the funnel: zero torque and PD with reference feedforward."""

from __future__ import annotations

from typing import Any

import numpy as np


class _Policy:
    """The SB3 ``predict`` protocol on one observation ``(23,)`` or a batch ``(n, 23)``."""

    def __init__(self, env: Any) -> None:
        names = env.unwrapped.obs_names
        self._e = [names.index(f"e_{i}") for i in range(2)]
        self._e_dot = [names.index(f"e_dot_{i}") for i in range(2)]
        self.u_max = float(env.unwrapped.nominal_params.torque_limit)

    def _torque(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:  # fmt: skip
        """:return: ``(torques, state)``, torques of shape ``(2,)`` or ``(n, 2)``, N·m"""
        obs = np.asarray(observation, dtype=np.float64)
        if obs.shape[-1] != 23 or obs.ndim not in (1, 2):
            raise ValueError(f"observation must be (23,) or (n, 23), got {obs.shape}")
        u = np.clip(self._torque(np.atleast_2d(obs)), -self.u_max, self.u_max)
        return (u[0] if obs.ndim == 1 else u), state


class ZeroTorque(_Policy):
    """Always zero torque: the open-loop plant."""

    def _torque(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((obs.shape[0], 2))


class PD(_Policy):
    """``u = −kp e − kd ė`` per joint (no model, no funnel knowledge).

    :param kp: proportional gains, N·m/rad (default: per plant, stiff enough to beat gravity)
    :param kd: derivative gains, N·m·s/rad
    """

    def __init__(self, env: Any, kp: Any = None, kd: Any = None) -> None:
        super().__init__(env)
        pendulum = env.unwrapped.plant_name == "pendulum"
        self.kp = np.broadcast_to(np.asarray(kp if kp is not None else
                                             (400.0 if pendulum else 300.0), float), (2,))  # fmt: skip
        self.kd = np.broadcast_to(np.asarray(kd if kd is not None else
                                             (40.0 if pendulum else 20.0), float), (2,))  # fmt: skip
        if np.any(self.kp < 0) or np.any(self.kd < 0):
            raise ValueError(f"PD gains must be >= 0, got kp={self.kp}, kd={self.kd}")

    def _torque(self, obs: np.ndarray) -> np.ndarray:
        return -self.kp * obs[:, self._e] - self.kd * obs[:, self._e_dot]
