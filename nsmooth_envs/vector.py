"""``TrackingVectorEnv``: ``num_envs`` copies of :class:`~nsmooth_envs.env.TrackingEnv` in one
batched kernel (``gymnasium.make_vec(id, num_envs)``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .core import (
    INFO_ARRAY_KEYS,
    INFO_SLICES,
    OBS_NAMES,
    TERMINATION_REASONS,
    make_core,
    step_outcome,
)
from .env import TaskAttributes, render_fps
from .funnel import FunnelParams
from .references import Reference
from .task import INFO

__all__ = ["TrackingVectorEnv"]


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """An ``AutoresetMode`` from itself, its value (``"SameStep"``) or its name (``"SAME_STEP"``,
    ``"same_step"``)."""
    if isinstance(mode, str) and mode.upper() in AutoresetMode.__members__:
        return AutoresetMode[mode.upper()]
    try:
        return AutoresetMode(mode)
    except ValueError:
        raise ValueError(f"autoreset_mode must be an AutoresetMode or one of "
                         f"{[m.name for m in AutoresetMode]}, got {mode!r}") from None


class TrackingVectorEnv(TaskAttributes, VectorEnv):
    """``num_envs`` independent tracking tasks stepped together; see
    :class:`~nsmooth_envs.env.TrackingEnv` for the task, spaces, reward and kwargs.

    * Seeding follows Gymnasium's vector envs: ``reset(seed=s)`` seeds env ``k`` with ``s + k``
      (or ``seed`` may be a list), so env ``k`` equals ``TrackingEnv`` reset with ``seed=s + k``.
    * ``autoreset_mode`` (``gymnasium.make_vec(id, n, autoreset_mode=...)``, an
      ``AutoresetMode`` or its value), as Gymnasium's ``SyncVectorEnv`` does it:

      - ``NEXT_STEP`` (default): the step after an env terminates or truncates returns its reset
        observation and info, reward 0, and ignores its action;
      - ``SAME_STEP``: an env that ends is reset in the same step; the step returns its reset
        observation and info, with the last observation and info in ``infos["final_obs"]``
        (an object array) and ``infos["final_info"]`` (masked to the envs that ended);
      - ``DISABLED``: nothing is reset; reset ended envs with
        ``reset(options={"reset_mask": mask})`` before stepping them again (stepping one raises).
    * ``infos`` holds every key of the single env's ``info`` batched along axis 0, each with
      the Gymnasium ``"_key"`` mask; ``termination_reason`` (an object array, ``None`` for the
      envs that did not terminate, masked to those that did) appears on steps where some env
      terminated.
    * ``reset(options=...)`` applies the options to every env being reset; ``q0`` and ``qdot0``
      may also be given per env, shape ``(num_envs, 2)``; ``options["reset_mask"]`` (a bool array
      ``(num_envs,)`` with at least one True) resets only those envs (and seeds only those).
    * ``max_episode_steps`` (which ``make_vec`` passes on) truncates episodes after that many
      steps, as ``TimeLimit`` does for the single env.
    * ``render_mode="rgb_array"``: :meth:`render` draws env 0.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, num_envs: int = 1, plant: str = "pendulum", *, dt: float | None = None,
                 substeps: int | None = None, episode_seconds: float = 10.0,
                 reference: str | Reference = "paper", funnel: FunnelParams | None = None,
                 params: Any = None, param_spread: float = 0.0,
                 obs_noise: float | Sequence[float] = 0.0, encoder_resolution: float = 0.0,
                 action_delay: int = 0, terminate_on_violation: bool = False, reward_type: str = "funnel",
                 max_episode_steps: int | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None) -> None:
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._core = make_core(plant, num_envs, dt=dt, substeps=substeps, episode_seconds=episode_seconds,
                               reference=reference, funnel=funnel, params=params,
                               param_spread=param_spread, obs_noise=obs_noise,
                               encoder_resolution=encoder_resolution, action_delay=action_delay,
                               terminate_on_violation=terminate_on_violation, reward_type=reward_type,
                               max_episode_steps=max_episode_steps)
        self.num_envs = self._core.n
        self.plant_name = self._core.plant.name
        u_max = self._core.u_max
        self.single_action_space = gym.spaces.Box(-u_max, u_max, (2,), np.float64)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (len(OBS_NAMES),), np.float64)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.obs_names = OBS_NAMES
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode,
                         "render_fps": render_fps(self._core.dt)}
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._last_obs, self._last_block = self._core.new_buffers()

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        core, n = self._core, self.num_envs
        mask = None if options is None else options.get("reset_mask")
        rows = np.arange(n) if mask is None else np.flatnonzero(self._check_mask(mask))
        if seed is not None:
            seeds = [seed + k for k in range(n)] if isinstance(seed, int) else list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be an int or a list of {n} seeds, got {len(seeds)}")
            reset = np.zeros(n, dtype=bool)
            reset[rows] = True
            core.seed([s if reset[k] else None for k, s in enumerate(seeds)])
            self._np_random_seed = seeds[0]
        self._np_random = core.rngs[0]
        obs, block = core.new_buffers()
        core.reset(rows, options, obs, block)
        if mask is not None:  # envs not reset keep their last observation
            keep = np.setdiff1d(np.arange(n), rows)
            obs[keep], block[:, keep] = self._last_obs[keep], self._last_block[:, keep]
        self._autoreset[rows] = False
        self._last_obs, self._last_block = obs, block
        return obs, self._infos(block, np.zeros(n, dtype=np.int64))

    def _check_mask(self, mask: Any) -> np.ndarray:
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] must be a bool numpy array of shape ({self.num_envs},), "
                             f"got {type(mask).__name__} {getattr(mask, 'dtype', '')} {np.shape(mask)}")
        if not mask.any():
            raise ValueError("options['reset_mask'] must reset at least one env (it is all False)")
        return mask

    def step(self, actions: Any):
        core, mode = self._core, self.autoreset_mode
        resetting = self._autoreset if mode == AutoresetMode.NEXT_STEP else None
        if mode == AutoresetMode.DISABLED and self._autoreset.any():
            raise ValueError(f"env(s) {np.flatnonzero(self._autoreset).tolist()} ended: reset them with "
                             "reset(options={'reset_mask': mask}) before stepping (autoreset_mode=DISABLED)")
        some = resetting is not None and bool(resetting.any())
        stepping = ~resetting if some else None  # None: every env (no mask to apply)
        obs, block = core.new_buffers()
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
        infos = self._infos(block, status)
        if mode == AutoresetMode.SAME_STEP and self._autoreset.any():
            obs, infos = self._reset_ended(obs, block, infos)
        self._last_obs, self._last_block = obs, block
        return obs, rewards, terminated, truncated, infos

    def _reset_ended(self, obs: np.ndarray, block: np.ndarray, infos: dict[str, Any]):
        """SAME_STEP: reset the envs that just ended, keeping their last step's observation and
        info in ``final_obs`` / ``final_info`` (masked to them), as ``SyncVectorEnv`` does."""
        ended = self._autoreset.copy()
        final_obs = np.full(self.num_envs, None, dtype=object)
        for k in np.flatnonzero(ended):
            final_obs[k] = obs[k].copy()
        final_info = {}
        for key, value in infos.items():
            if not key.startswith("_"):
                final_info[key], final_info["_" + key] = value, infos["_" + key] & ended
        new_obs, new_block = obs.copy(), block.copy()
        self._core.reset(np.flatnonzero(ended), None, new_obs, new_block)
        self._autoreset[:] = False
        infos = self._infos(new_block, np.zeros(self.num_envs, dtype=np.int64))
        infos["final_obs"], infos["_final_obs"] = final_obs, ended
        infos["final_info"], infos["_final_info"] = final_info, ended.copy()
        return new_obs, infos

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
            reasons = np.full(self.num_envs, None, dtype=object)
            reasons[ended] = np.asarray(TERMINATION_REASONS, dtype=object)[status[ended]]
            infos["termination_reason"], infos["_termination_reason"] = reasons, ended
        return infos

    def render(self) -> np.ndarray | None:
        """A frame of env 0 (``render_mode="rgb_array"``), as :meth:`TrackingEnv.render`."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        from .render import frame_of

        return frame_of(self._core, 0, self._last_block[:, 0])
