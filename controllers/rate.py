"""A controller at a lower rate than the env's: it acts every ``k``-th control period and its
torque is held in between (a zero-order hold), the way an RL agent at 100 Hz acts on the 1 kHz
plant (:class:`nsmooth.agents.rl.trained.TrainedAgent`, ``action_repeat``).

``HeldPolicy(make, env, k)`` builds the controller for a plant whose control period is ``k``
times the env's (its discretisation, filters and adaptation run at its own rate) and holds each
torque ``k`` steps of the env. So every contender can be compared at every rate.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from .base import NominalPlant

__all__ = ["HeldPolicy", "slower_plant"]


def slower_plant(plant: NominalPlant, k: int) -> NominalPlant:
    """``plant`` as seen by a controller acting every ``k``-th period: control period ``k·dt``;
    an actuation delay of ``d`` env periods stays ``d·dt`` seconds, i.e. ``ceil(d / k)`` of its
    own periods (rounded up: a controller that compensates a delay must not assume less)."""
    if int(k) != k or k < 1:
        raise ValueError(f"k (env periods per controller period) must be a whole number >= 1, got {k}")
    return replace(plant, dt=plant.dt * k, action_delay=-(-plant.action_delay // k))


class HeldPolicy:
    """A ``predict`` policy that runs ``inner`` every ``k``-th call and holds its torque.

    :param make: ``make(plant) -> policy`` (e.g. ``lambda p: controllers.make("LQR", p)``)
    :param env: the env (or its :class:`~nsmooth.controllers.base.NominalPlant`)
    :param k: env control periods per controller period (10: 100 Hz on a 1 kHz env)

    The envs of a batch must be in step (a vector env's episodes that start together, as in
    :func:`nsmooth_envs.evaluation.rollout`): the inner controller's state is batched over all of
    them, so a batch whose envs are due at different steps is refused with ``ValueError``.
    """

    def __init__(self, make: Callable[[NominalPlant], Any], env: Any, k: int) -> None:
        self.env_plant = NominalPlant.from_env(env)
        self.k = int(k)
        self.inner = make(slower_plant(self.env_plant, self.k))
        self.name = f"{getattr(self.inner, 'name', type(self.inner).__name__)}@{self.rate_hz:g}Hz"
        self._count: np.ndarray | None = None
        self._held: np.ndarray | None = None
        self._inner_state: Any = None

    @property
    def rate_hz(self) -> float:
        """The controller's rate, Hz."""
        return 1.0 / (self.env_plant.dt * self.k)

    def reset(self) -> None:
        """Forget every env's state."""
        self._count = self._held = self._inner_state = None

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """Torques ``(2,)`` or ``(n, 2)``: the inner controller's at its steps, else the held ones.
        ``state`` is kept internally (pass ``None``, as SB3's evaluation does for stateless
        models)."""
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        obs = obs.reshape(-1, obs.shape[-1])
        n = obs.shape[0]
        if self._count is None or self._count.shape[0] != n:
            self._count, self._held, self._inner_state = np.zeros(n, dtype=np.int64), np.zeros((n, 2)), None
        starts = (
            np.zeros(n, dtype=bool)
            if episode_start is None
            else np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
        )
        count = np.where(starts, 0, self._count)
        due = count % self.k == 0
        if due.any() and not due.all():
            raise ValueError(
                f"{self.name}: the batch's envs are not in step (due at different env "
                "steps); run them in step or one HeldPolicy per env"
            )
        if due.all():
            u, self._inner_state = self.inner.predict(obs, self._inner_state, starts)
            self._held = np.array(u, dtype=np.float64).reshape(n, 2)
        self._count = count + 1
        held = self._held.copy()
        return (held[0] if single else held), None
