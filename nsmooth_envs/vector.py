"""``TrackingVectorEnv``: ``num_envs`` copies of :class:`~nsmooth_envs.env.TrackingEnv` in one
batched kernel (``gymnasium.make_vec(id, num_envs)``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .core import INFO_SLICES, OBS_NAMES, REWARD_FIELD, STATUS_FIELD, TERMINATION_REASONS
from .env import _ARRAY_KEYS, _VALID_KWARGS, TaskAttributes, _make_core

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

    def __init__(self, num_envs: int = 1, plant: str = "pendulum", **kwargs: Any) -> None:
        kwargs.pop("max_episode_steps", None)  # truncation is by episode_seconds, see TrackingEnv
        unknown = set(kwargs) - (set(_VALID_KWARGS) - {"render_mode"})
        if unknown:
            raise TypeError(f"unknown keyword argument(s) {sorted(unknown)}; valid: {_VALID_KWARGS}")
        self._core = _make_core(plant, num_envs, kwargs)
        self.num_envs = self._core.n
        self.plant_name = self._core.plant.name
        u_max = self._core.u_max
        self.single_action_space = gym.spaces.Box(-u_max, u_max, (2,), np.float64)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (len(OBS_NAMES),),
                                                       np.float64)  # fmt: skip
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.obs_names = OBS_NAMES
        self.render_mode = None
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._last_obs, self._last_block = self._core.new_buffers()

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        core, n = self._core, self.num_envs
        if seed is not None:
            seeds = [seed + k for k in range(n)] if isinstance(seed, int) else list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be an int or a list of {n} seeds, got {len(seeds)}")
            for k, s in enumerate(seeds):
                if s is not None:  # the same generator TrackingEnv.reset(seed=s) makes
                    core.rngs[k], _ = gym.utils.seeding.np_random(s)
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
        status = block[STATUS_FIELD].astype(np.int64)
        terminated = status != 0
        truncated = core.steps >= core.n_steps
        rewards = block[REWARD_FIELD].copy()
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
        for key in _ARRAY_KEYS:
            infos[key], infos["_" + key] = block[INFO_SLICES[key]].T, every
        violation = block[INFO_SLICES["violation"]].astype(bool).T  # exactly 0.0 or 1.0
        infos["violation"], infos["_violation"] = violation, every
        infos["cost"], infos["_cost"] = block[INFO_SLICES["cost"].start].copy(), every
        ended = status != 0
        if ended.any():  # Gymnasium's convention: a key set for some envs, with its mask
            infos["termination_reason"] = np.asarray(TERMINATION_REASONS)[status]
            infos["_termination_reason"] = ended
        return infos
