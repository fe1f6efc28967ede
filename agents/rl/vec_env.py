"""``TrackingVecEnv``: the plain-RL training envs as one SB3 ``VecEnv`` over the batched core.

SB3 trains on ``make_vec_env(make_train_env)``: ``n`` single envs under ``DummyVecEnv``, each
``Monitor`` → ``RescaleAction`` → ``ActionRepeat`` → ``TrackingEnv``. That is ``n`` kernel calls
and ``n`` trips through the wrappers per agent step. This ``VecEnv`` gives bitwise the same
observations, rewards, dones and infos (``tests/test_agents.py`` compares them) with one kernel
call per agent step for all ``n`` envs and the whole action repeat
(:meth:`nsmooth_envs.core.TrackingCore.step` with ``repeat``):

* actions: the same ``RescaleAction`` map to torques (its own function, on the batch);
* action repeat: reward = mean over the periods taken, ``info["cost"]`` = their sum, the
  episode may end inside the repeat (as :class:`nsmooth.agents.rl.wrappers.ActionRepeat`);
* SB3's conventions: same-step reset with ``info["terminal_observation"]``,
  ``info["TimeLimit.truncated"]``, ``Monitor``'s ``info["episode"]`` (``r``, ``l``, ``t``),
  float32 rewards, seeds ``seed + k`` at the first reset.

It serves plain RL only: a residual controller or the adaptive cost penalty keeps the wrapper
stack (:func:`nsmooth.agents.rl.train.make_vec_train_env` decides).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

import nsmooth_envs
from nsmooth_envs.core import TERMINATION_REASONS, make_core
from nsmooth_envs.outcome import info_from_block, step_outcome

__all__ = ["TrackingVecEnv"]


class TrackingVecEnv(VecEnv):
    """``n_envs`` training envs of ``env_id`` (kwargs as ``gymnasium.make``) stepped together,
    each agent action held for ``action_repeat`` control periods.

    :param env_id: a registered id (``"BLFPendulum-v0"``)
    :param n_envs: number of envs
    :param action_repeat: control periods per agent step (≥ 1)
    :param env_kwargs: env kwargs (``reference``, ``param_spread``, ``episode_seconds``, ...)
    """

    def __init__(self, env_id: str, n_envs: int, action_repeat: int, **env_kwargs: Any) -> None:
        if int(action_repeat) != action_repeat or action_repeat < 1:
            raise ValueError(f"action repeat must be >= 1, got {action_repeat}")
        plant = nsmooth_envs.plant_of(env_id)
        # a single env of the same kind, never stepped: its spaces, and RescaleAction's own map
        self._rescale = gym.wrappers.RescaleAction(gym.make(env_id, **env_kwargs), -1.0, 1.0)
        self._core = make_core(plant, n_envs, **env_kwargs)
        self.action_repeat = int(action_repeat)
        self._actions = np.zeros((n_envs, 2))
        self._returns: list[list[float]] = [[] for _ in range(n_envs)]
        self._started = time.time()  # Monitor's clock: its "t" counts from the env's creation
        super().__init__(n_envs, self._rescale.observation_space, self._rescale.action_space)

    # --- VecEnv -----------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        """Reset every env (SB3's ``VecEnv.reset``: seeds from ``seed()``, infos in
        ``reset_infos``).

        :return: observations ``(n_envs, 23)``
        """
        core = self._core
        core.seed(self._seeds)
        obs, block = core.new_buffers()
        core.reset(np.arange(self.num_envs), None, obs, block)
        self.reset_infos = [info_from_block(column) for column in block.T]
        self._returns = [[] for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Take the agents' actions ``(n_envs, 2)`` in [−1, 1] for :meth:`step_wait`."""
        self._actions = np.asarray(actions)

    def step_wait(self):
        """All envs, the whole action repeat, in one kernel call; ended envs are reset at once
        (SB3's ``DummyVecEnv`` conventions: ``terminal_observation``, ``TimeLimit.truncated``,
        ``Monitor``'s ``episode`` record).

        :return: ``(obs, rewards, dones, infos)``, rewards float32 and the mean over the repeat
        """
        core = self._core
        torques = self._rescale.func(self._actions)
        obs, block = core.new_buffers()
        held = core.step(torques, None, obs, block, self.action_repeat).copy()
        rewards, terminated, truncated, status = step_outcome(core, block, held, repeat=self.action_repeat)
        dones = terminated | truncated
        infos = []
        for k in range(self.num_envs):
            info = info_from_block(block[:, k])
            if status[k]:
                info["termination_reason"] = TERMINATION_REASONS[status[k]]
            self._returns[k].append(float(rewards[k]))
            if dones[k]:  # Monitor's record, then DummyVecEnv's conventions
                info["episode"] = {
                    "r": round(sum(self._returns[k]), 6),
                    "l": len(self._returns[k]),
                    "t": round(time.time() - self._started, 6),
                }
            info["TimeLimit.truncated"] = bool(truncated[k] and not terminated[k])
            infos.append(info)
        ended = np.flatnonzero(dones)
        if ended.size:
            for k in ended:
                infos[k]["terminal_observation"] = obs[k].copy()
            new_obs, new_block = core.new_buffers()
            core.reset(ended, None, new_obs, new_block)
            obs[ended] = new_obs[ended]
            for k in ended:
                self.reset_infos[k] = info_from_block(new_block[:, k])
                self._returns[k] = []
        return obs, rewards.astype(np.float32), dones, infos

    def get_state(self) -> dict[str, Any]:
        """Where the envs are, for an exact resume of training: the core's state
        (:meth:`nsmooth_envs.core.TrackingCore.get_state`) and each env's rewards so far in its
        episode (``Monitor``'s record)."""
        return {"core": self._core.get_state(), "returns": [list(r) for r in self._returns]}

    def set_state(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`get_state` of a ``TrackingVecEnv`` made with the same arguments
        (the next :meth:`step_wait` is bitwise what it would have been there); no reset follows
        (the seeds given to ``seed()`` are dropped).

        :raises ValueError: a state of other envs (see ``TrackingCore.set_state``)
        """
        returns = state.get("returns")
        if not isinstance(returns, list) or len(returns) != self.num_envs:
            raise ValueError(f"env state: need the episode rewards of {self.num_envs} envs")
        self._core.set_state(state.get("core", {}))
        self._returns = [[float(r) for r in rs] for rs in returns]
        self._reset_seeds()

    def close(self) -> None:
        """Close the single env kept for the spaces (the batch holds nothing to close)."""
        self._rescale.close()

    def _targets(self, indices: VecEnvIndices) -> Sequence[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attributes of the (identical) envs: those of the single env of the same kind."""
        value = getattr(self._rescale, attr_name)
        return [value for _ in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Refused: the envs are one batch, not separate objects.

        :raises AttributeError: always
        """
        raise AttributeError(f"TrackingVecEnv's envs are one batch: cannot set {attr_name!r} per env")

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        """Refused: the envs are one batch, not separate objects.

        :raises AttributeError: always
        """
        raise AttributeError(f"TrackingVecEnv's envs are one batch: no per-env {method_name!r}")

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """``False`` for every env: the batch runs no Gymnasium wrappers."""
        return [False for _ in self._targets(indices)]
