"""Wrappers for training RL on the nsmooth envs (gymnasium ``Wrapper`` s; SB3 and torch-free).

Stack used by :mod:`nsmooth.agents.rl.train`, innermost first:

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

:class:`FunnelStatistics` (optional, outside the repeat) adds the episode's funnel metrics to
``info["episode"]`` at its last step, as :class:`nsmooth_envs.RecordFunnelStatistics` does at
the plant's rate: for a trainer that only sees ``info`` (RLlib's callbacks,
:mod:`nsmooth.agents.rl.rllib_example`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker

from nsmooth_envs.env import render_fps
from nsmooth_envs.evaluation import MetricAccumulator
from nsmooth_envs.outcome import folded_periods
from nsmooth_envs.wrappers import funnel_statistics

__all__ = ["ActionRepeat", "ResidualAction", "CostPenalty", "FunnelStatistics", "steady_inside_fraction"]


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
        observation and info, the mean reward (where the episode terminated, over the steps taken
        and those after its end that the env's terminal charge stands for, at most ``k``),
        ``info["cost"]`` summed."""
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
        core = getattr(self.env.unwrapped, "_core", None)  # the steps the terminal charge stands for
        left = core.n_steps - int(core.steps[0]) if core is not None else self.k
        return obs, total / folded_periods(steps, terminated, self.k, left), terminated, truncated, info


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


def steady_inside_fraction(
    metrics: Mapping[str, Any], episode_steps: int, dt: float, transient: float = 2.0
) -> float:
    """The share of an episode's steps after ``transient`` seconds spent inside the funnel, the
    steps a fallen (or otherwise shortened) episode did not live counted outside, so a fall never
    reads better than a working agent (what :func:`nsmooth.agents.rl.train.evaluate_agent` reports).

    :param metrics: one episode's :meth:`~nsmooth_envs.evaluation.MetricAccumulator.result`
        (row 0)
    :param episode_steps: steps of a full episode
    :param dt: seconds per step
    """
    full_ss = max(episode_steps - round(transient / dt), 1)
    lived_ss = max(int(metrics["steps"][0]) - round(transient / dt), 0)
    vf_ss = float(metrics["violation_fraction_ss"][0])
    return (1.0 - vf_ss) * lived_ss / full_ss if lived_ss else 0.0


class FunnelStatistics(gym.Wrapper):
    """:class:`nsmooth_envs.RecordFunnelStatistics` at the agent's step, for an env under
    :class:`ActionRepeat`: at the step that ends an episode, ``info["episode"]`` gets
    :data:`nsmooth_envs.wrappers.FUNNEL_STATISTICS` and ``funnel_inside_fraction_ss``
    (:func:`steady_inside_fraction`: a fallen episode's missing steps counted outside).

    The metrics are sampled at this wrapper's step: the state after each held action, a step
    of ``k · dt`` seconds. ``RecordFunnelStatistics`` cannot stand here (it counts steps of the
    plant's ``dt``, so its transient would be ``k`` times too long), and inside the repeat it
    would step the plant one period at a time through Python instead of in one kernel call (on
    the pendulum at ``k = 10``: 0.88 ms per agent step instead of 0.1 ms).

    :param transient: steady state is ``t > transient``, s
    """

    def __init__(self, env: gym.Env, transient: float = 2.0) -> None:
        super().__init__(env)
        repeat, inner = 1, env
        while isinstance(inner, gym.Wrapper):
            repeat *= inner.k if isinstance(inner, ActionRepeat) else 1
            inner = inner.env
        self.transient, self.step_seconds = float(transient), float(env.unwrapped.dt) * repeat
        """The steady state's start, s, and the seconds per step of the wrapped env."""
        self.episode_steps = math.ceil(int(env.unwrapped.episode_steps) / repeat)
        """Steps of a full episode, at this wrapper's step."""
        self._acc = MetricAccumulator(1, self.step_seconds, self.transient)

    def reset(self, **kwargs: Any):
        """Reset the env and the episode's statistics (arguments as the env's ``reset``)."""
        self._acc.restart(0)
        return self.env.reset(**kwargs)

    def step(self, action: Any):
        """Step the env; on the step that ends the episode, the statistics in ``info["episode"]``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._acc.update(info, np.array([terminated]), np.array([truncated]))
        if terminated or truncated:
            metrics = self._acc.result()
            stats = {key: value[0].item() for key, value in funnel_statistics(metrics).items()}
            stats["funnel_inside_fraction_ss"] = steady_inside_fraction(
                metrics, self.episode_steps, self.step_seconds, self.transient
            )
            info = dict(info)
            info["episode"] = {**info.get("episode", {}), **stats}
        return obs, reward, terminated, truncated, info
