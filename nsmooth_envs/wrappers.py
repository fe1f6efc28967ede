"""Wrappers that put the funnel's episode metrics where RL libraries' loggers look.

:class:`RecordFunnelStatistics` (single env) and :class:`RecordFunnelStatisticsVector` (vector
env) add, at the end of every episode, the episode's funnel metrics to ``info["episode"]``, the
dict Gymnasium's ``RecordEpisodeStatistics`` and SB3's ``Monitor`` fill with ``r``, ``l`` and
``t``: wrap them *outside* those wrappers and the entries merge into their dict, so SB3,
CleanRL and TorchRL loggers see them without :func:`nsmooth_envs.evaluation.rollout`.

The metrics are :class:`~nsmooth_envs.evaluation.MetricAccumulator`'s (the module docstring of
:mod:`nsmooth_envs.evaluation` defines them), as scalars:

* ``funnel_violation_fraction``, ``funnel_violation_fraction_ss``: share of the episode's steps
  (after the transient) in which a joint was on or outside the funnel;
* ``funnel_max_xi``: the largest normalised error over both joints (≥ 1: it left the funnel);
* ``funnel_rms_e_ss``: the steady-state RMS tracking error over both joints, rad;
* ``funnel_first_exit_s``: when it first left the funnel (NaN: never);
* ``funnel_failed``: the episode ended in a physical failure (a fall, a blow-up).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorWrapper

from .evaluation import MetricAccumulator, rms_over_joints

__all__ = ["RecordFunnelStatistics", "RecordFunnelStatisticsVector", "FUNNEL_STATISTICS", "funnel_statistics"]

FUNNEL_STATISTICS = (
    "funnel_violation_fraction",
    "funnel_violation_fraction_ss",
    "funnel_max_xi",
    "funnel_rms_e_ss",
    "funnel_first_exit_s",
    "funnel_failed",
)
"""The keys the wrappers add to ``info["episode"]``."""


def funnel_statistics(metrics: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """:data:`FUNNEL_STATISTICS` ``(n,)`` from a :meth:`MetricAccumulator.result`."""
    rms_ss = rms_over_joints(metrics["rms_e_ss"])
    return {
        "funnel_violation_fraction": metrics["violation_fraction"],
        "funnel_violation_fraction_ss": metrics["violation_fraction_ss"],
        "funnel_max_xi": np.max(metrics["max_xi"], axis=1),
        "funnel_rms_e_ss": rms_ss,
        "funnel_first_exit_s": metrics["first_exit_s"],
        "funnel_failed": metrics["failed"],
    }


def _as_batch(info: dict[str, Any]) -> dict[str, Any]:
    return {
        key: np.asarray(info[key])[None] for key in ("tracking_error", "xi", "violation", "commanded_torque")
    }


class RecordFunnelStatistics(gym.Wrapper):
    """Adds :data:`FUNNEL_STATISTICS` to ``info["episode"]`` at the end of every episode.

    :param env: an nsmooth env (or a wrapper of one)
    :param transient: the steady state starts after this many seconds
    """

    def __init__(self, env: gym.Env, transient: float = 2.0) -> None:
        super().__init__(env)
        self._acc = MetricAccumulator(1, env.unwrapped.dt, transient)

    def reset(self, **kwargs: Any):
        """Reset the env and the episode's statistics (arguments as the env's ``reset``)."""
        self._acc.restart(0)
        return self.env.reset(**kwargs)

    def step(self, action: Any):
        """Step the env; on the step that ends the episode, add :data:`FUNNEL_STATISTICS` to
        ``info["episode"]``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        batch = _as_batch(info)
        batch["termination_reason"] = np.array([info.get("termination_reason", "")], dtype=object)
        self._acc.update(batch, np.array([terminated]), np.array([truncated]))
        if terminated or truncated:
            stats = funnel_statistics(self._acc.result())
            info = dict(info)
            info["episode"] = {**info.get("episode", {}), **{k: v[0].item() for k, v in stats.items()}}
        return obs, reward, terminated, truncated, info


class RecordFunnelStatisticsVector(VectorWrapper):
    """:class:`RecordFunnelStatistics` for a vector env: ``infos["episode"]`` holds the
    statistics as arrays ``(num_envs,)`` with their ``"_key"`` masks (and ``infos["_episode"]``)
    set for the envs whose episode ended at this step, Gymnasium's vector convention. Works in the
    ``NEXT_STEP`` and ``SAME_STEP`` autoreset modes (and ``DISABLED``, where the envs are reset
    through ``reset(options={"reset_mask": ...})``).

    :param env: an nsmooth vector env (``gymnasium.make_vec``), or a wrapper of one
    :param transient: the steady state starts after this many seconds
    """

    def __init__(self, env: gym.vector.VectorEnv, transient: float = 2.0) -> None:
        super().__init__(env)
        self._acc = MetricAccumulator(self.num_envs, env.unwrapped.dt, transient)
        self._mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        self._restart = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed: Any = None, options: dict | None = None):
        """Reset the envs (all, or those of ``options["reset_mask"]``) and their statistics."""
        result = self.env.reset(seed=seed, options=options)  # first: a refused reset changes nothing
        mask = None if options is None else options.get("reset_mask")
        self._acc.restart(slice(None) if mask is None else np.asarray(mask, dtype=bool))
        self._restart[:] = False
        return result

    def step(self, actions: Any):
        """Step the envs; where an episode ends, its statistics go to ``infos["episode"]`` with
        their masks."""
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        step_infos = infos
        ended = terminated | truncated
        if self._mode == AutoresetMode.SAME_STEP and ended.any():  # the step's info is final_info
            step_infos = {
                key: np.where(_column(ended, infos[key]), infos["final_info"][key], infos[key])
                for key in ("tracking_error", "xi", "violation", "commanded_torque")
            }
            step_infos["termination_reason"] = infos["final_info"].get("termination_reason")
        batch = {key: step_infos[key] for key in ("tracking_error", "xi", "violation", "commanded_torque")}
        reasons = step_infos.get("termination_reason")
        batch["termination_reason"] = np.full(self.num_envs, "", dtype=object) if reasons is None else reasons
        self._acc.update(batch, terminated, truncated)  # rows that ended are inactive: not counted
        if self._restart.any():  # NEXT_STEP: this step reset the envs that ended at the last one
            self._acc.restart(self._restart)
        if ended.any():
            stats = funnel_statistics(self._acc.result())
            episode = dict(infos.get("episode", {}))
            for key, values in stats.items():
                episode[key], episode["_" + key] = np.where(ended, values, np.zeros_like(values)), ended
            infos = {**infos, "episode": episode, "_episode": infos.get("_episode", ended) | ended}
            if self._mode == AutoresetMode.SAME_STEP:
                self._acc.restart(ended)
        self._restart = ended if self._mode == AutoresetMode.NEXT_STEP else np.zeros_like(ended)
        return obs, rewards, terminated, truncated, infos


def _column(mask: np.ndarray, like: np.ndarray) -> np.ndarray:
    """``mask (n,)`` shaped to broadcast against ``like (n, ...)``."""
    return mask.reshape((-1,) + (1,) * (np.ndim(like) - 1))
