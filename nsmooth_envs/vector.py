"""``TrackingVectorEnv``: ``num_envs`` copies of :class:`~nsmooth_envs.env.TrackingEnv` in one
batched kernel (``gymnasium.make_vec(id, num_envs)``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .core import INFO_ARRAY_KEYS, INFO_SLICES, OBS_NAMES, TERMINATION_REASONS, make_core, step_outcome
from .env import TaskAttributes
from .funnel import FunnelParams
from .references import Reference
from .task import INFO

__all__ = ["TrackingVectorEnv"]


class TrackingVectorEnv(TaskAttributes, VectorEnv):
    """``num_envs`` independent tracking tasks stepped together; see
    :class:`~nsmooth_envs.env.TrackingEnv` for the task, spaces, reward and kwargs.

    * Seeding follows Gymnasium's vector envs: ``reset(seed=s)`` seeds env ``k`` with ``s + k``
      (or ``seed`` may be a list), so env ``k`` equals ``TrackingEnv`` reset with ``seed=s + k``.
    * Autoreset is ``AutoresetMode.NEXT_STEP``: the step after an env terminates or truncates
      returns its reset observation and info, reward 0, and ignores its action.
    * ``infos`` holds every key of the single env's ``info`` batched along axis 0, each with
      the Gymnasium ``"_key"`` mask; ``termination_reason`` (a string array, masked to the envs
      that terminated) appears on steps where some env terminated.
    * ``reset(options=...)`` applies the options to every env being reset; ``q0`` and ``qdot0``
      may also be given per env, shape ``(num_envs, 2)``;
      ``options["reset_mask"]`` (bool, ``(num_envs,)``) resets only those envs.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, plant: str = "pendulum", *, dt: float | None = None,
                 substeps: int | None = None, episode_seconds: float = 10.0,
                 reference: str | Reference = "paper", funnel: FunnelParams | None = None,
                 params: Any = None, param_spread: float = 0.0,
                 obs_noise: float | Sequence[float] = 0.0, terminate_on_violation: bool = False,
                 max_episode_steps: int | None = None) -> None:
        # max_episode_steps (which gymnasium.make_vec may pass) is not used: truncation is by
        # episode_seconds, see TrackingEnv
        self._core = make_core(plant, num_envs, dt=dt, substeps=substeps, episode_seconds=episode_seconds,
                               reference=reference, funnel=funnel, params=params,
                               param_spread=param_spread, obs_noise=obs_noise,
                               terminate_on_violation=terminate_on_violation)
        self.num_envs = self._core.n
        self.plant_name = self._core.plant.name
        u_max = self._core.u_max
        self.single_action_space = gym.spaces.Box(-u_max, u_max, (2,), np.float64)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (len(OBS_NAMES),),
                                                       np.float64)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.obs_names = OBS_NAMES
        self.render_mode = None
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._last_obs, self._last_block = self._core.new_buffers()

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        core, n = self._core, self.num_envs
        if seed is not None:
            core.seed([seed + k for k in range(n)] if isinstance(seed, int) else list(seed))
        self._np_random = core.rngs[0]
        mask = None if options is None else options.get("reset_mask")
        rows = np.arange(n) if mask is None else np.flatnonzero(np.asarray(mask, dtype=bool))
        obs, block = core.new_buffers()
        core.reset(rows, options, obs, block)
        if mask is not None:  # envs not reset keep their last observation
            keep = np.setdiff1d(np.arange(n), rows)
            obs[keep], block[:, keep] = self._last_obs[keep], self._last_block[:, keep]
        self._autoreset[rows] = False
        self._last_obs, self._last_block = obs, block
        return obs, self._infos(block, np.zeros(n, dtype=np.int64))

    def step(self, actions: Any):
        core = self._core
        obs, block = core.new_buffers()
        resetting = self._autoreset
        some = bool(resetting.any())
        stepping = ~resetting if some else None  # None: every env (no mask to apply)
        core.step(actions, stepping, obs, block)
        if some:
            core.reset(np.flatnonzero(resetting), None, obs, block)
        rewards, terminated, truncated, status = step_outcome(core, block)
        rewards = rewards.copy()
        if some:
            truncated &= stepping
            terminated &= stepping
            rewards[resetting] = 0.0
        self._autoreset = terminated | truncated
        self._last_obs, self._last_block = obs, block
        return obs, rewards, terminated, truncated, self._infos(block, status)

    def _infos(self, block: np.ndarray, status: np.ndarray) -> dict[str, Any]:
        every = np.ones(self.num_envs, dtype=bool)
        infos: dict[str, Any] = {}
        for key in INFO_ARRAY_KEYS:
            infos[key], infos["_" + key] = block[INFO_SLICES[key]].T, every
        violation = block[INFO_SLICES["violation"]].astype(bool).T  # exactly 0.0 or 1.0
        infos["violation"], infos["_violation"] = violation, every
        infos["cost"], infos["_cost"] = block[INFO.cost].copy(), every
        ended = status != 0
        if ended.any():  # Gymnasium's convention: a key set for some envs, with its mask
            infos["termination_reason"] = np.asarray(TERMINATION_REASONS)[status]
            infos["_termination_reason"] = ended
        return infos
