"""Wrappers for training RL on the nsmooth envs (gymnasium ``Wrapper`` s; SB3 and torch-free).

Stack used by :mod:`agents.train`, innermost first:

1. :class:`ResidualAction` (optional): the agent's torque is *added* to a controller's
   (BLF-CESN-WO by default), which runs at the plant rate; with ``shield_xi`` the residual is
   dropped whenever the funnel margin is thin (ξ above the threshold), so the certified
   controller alone acts there. Beyond the paper.
2. :class:`ActionRepeat`: hold each agent action for ``k`` plant steps (train at 100 Hz on the
   1 kHz plant); reward = mean over the ``k`` steps, ``info["cost"]`` = sum.
3. :class:`CostPenalty` (optional): reward − λ · cost, λ set from outside (the training
   callback raises it while the mean cost exceeds its limit). An adaptive penalty on the reward,
   not constrained RL: the policy gradient never sees the cost as a constraint (no CMDP solver,
   no cost critic).
4. ``gymnasium.wrappers.RescaleAction`` to [−1, 1].
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker

from nsmooth_envs.env import render_fps

__all__ = ["ActionRepeat", "ResidualAction", "CostPenalty"]


class ActionRepeat(gym.Wrapper):
    """Repeat each action ``k`` times; the episode may end inside the repeat.

    Where only Gymnasium's bookkeeping wrappers (``OrderEnforcing`` after reset,
    ``PassiveEnvChecker`` after its first step) stand between this wrapper and a
    :class:`~nsmooth_envs.env.TrackingEnv`, the repeat runs in one kernel call
    (``TrackingEnv.step_held``), with bitwise the result of the loop; otherwise (a
    :class:`ResidualAction` inside, another env) it loops over ``step``.

    :param k: plant steps per agent step (≥ 1)
    """

    def __init__(self, env: gym.Env, k: int) -> None:
        if int(k) < 1:
            raise ValueError(f"action repeat must be >= 1, got {k}")
        super().__init__(env)
        self.k = int(k)
        self._held: Callable | None = None
        if hasattr(env.unwrapped, "dt"):  # a video of this env plays in real time
            self.metadata = {**env.metadata, "render_fps": render_fps(env.unwrapped.dt, self.k)}

    def _held_step(self) -> Callable | None:
        """``TrackingEnv.step_held`` if calling it skips nothing that would act on this step.

        Once found it stays valid: the bookkeeping wrappers only act before the first reset
        and on the first step."""
        if self._held is not None:
            return self._held
        env = self.env
        while isinstance(env, gym.Wrapper):
            if isinstance(env, OrderEnforcing) and env.has_reset:
                env = env.env
            elif isinstance(env, PassiveEnvChecker) and env.checked_step:
                env = env.env
            else:
                return None
        self._held = getattr(env, "step_held", None)
        return self._held

    def step(self, action: Any):
        """Hold ``action`` for ``k`` plant steps (fewer if the episode ends): the last
        observation and info, the mean reward, ``info["cost"]`` summed."""
        held = self._held_step()
        if held is not None:
            return held(action, self.k)
        total, cost, steps = 0.0, 0.0, 0
        for _ in range(self.k):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            cost += float(info.get("cost", 0.0))
            steps += 1
            if terminated or truncated:
                break
        info = dict(info)
        info["cost"] = cost
        return obs, total / steps, terminated, truncated, info


class ResidualAction(gym.Wrapper):
    """Agent action = residual torque added to ``controller``'s, per plant step.

    :param controller: a policy with ``predict`` built for this env (reads the raw observation)
    :param scale: the residual's bound, N·m (action space ``[−scale, scale]²``)
    :param shield_xi: if set, the residual is zeroed while ``max ξ`` of the last step exceeds it
    """

    def __init__(self, env: gym.Env, controller: Any, scale: float, shield_xi: float | None = None) -> None:
        super().__init__(env)
        if not scale > 0:
            raise ValueError(f"residual scale must be > 0 N·m, got {scale}")
        if shield_xi is not None and not 0 < shield_xi < 1:
            raise ValueError(f"shield_xi must be in (0, 1), got {shield_xi}")
        self.controller, self.scale, self.shield_xi = controller, float(scale), shield_xi
        self.action_space = gym.spaces.Box(-self.scale, self.scale, shape=(2,), dtype=np.float64)
        self._obs: np.ndarray | None = None
        self._xi = np.zeros(2)
        self.shielded_steps = 0

    def reset(self, **kwargs: Any):
        """Reset the env and the controller's state."""
        obs, info = self.env.reset(**kwargs)
        self.controller.reset()
        self._obs, self._xi = obs, np.asarray(info["xi"], float)
        return obs, info

    def step(self, action: Any):
        """Apply the controller's torque plus the residual ``action`` (clipped to
        ``±scale``; zero while the shield is up)."""
        base, _ = self.controller.predict(self._obs)
        residual = np.clip(np.asarray(action, dtype=np.float64), -self.scale, self.scale)
        if self.shield_xi is not None and self._xi.max() > self.shield_xi:
            residual = np.zeros(2)
            self.shielded_steps += 1
        obs, reward, terminated, truncated, info = self.env.step(base + residual)
        self._obs, self._xi = obs, np.asarray(info["xi"], float)
        return obs, reward, terminated, truncated, info


class CostPenalty(gym.Wrapper):
    """``reward − lam · info["cost"]``; ``lam`` (≥ 0) is set by the training loop."""

    def __init__(self, env: gym.Env, lam: float = 0.0) -> None:
        super().__init__(env)
        self.lam = float(lam)

    def step(self, action: Any):
        """Step the env; the reward less ``lam · info["cost"]``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, float(reward) - self.lam * float(info.get("cost", 0.0)), terminated, truncated, info
