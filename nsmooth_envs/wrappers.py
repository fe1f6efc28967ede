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

import re
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorWrapper

from .evaluation import MetricAccumulator, rms_over_joints

__all__ = [
    "RecordFunnelStatistics",
    "RecordFunnelStatisticsVector",
    "VideoFrames",
    "FUNNEL_STATISTICS",
    "funnel_statistics",
]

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


_EMPTY_RENDER = "Trying to capture render frame but 'env.render()' has just been called"


class VideoFrames(gym.Wrapper):
    """Frames at a video's rate, not one per control period: ``RecordVideo(VideoFrames(env, 50),
    folder)`` records a 10 s episode at 1 kHz as 500 frames of a 50 fps video (a frame per step
    would be 10 000 frames, drawn at about 10 ms each, in a 1000 fps file).

    The frame is drawn only every ``stride = round(1 / (fps dt))`` steps and at each reset;
    :meth:`render` follows Gymnasium's ``"rgb_array_list"`` mode (the frames drawn since the last
    call), which ``RecordVideo`` records one frame per call from. On the steps between frames it
    returns an empty list, on which ``RecordVideo`` would warn at every call: this wrapper
    silences that one warning.

    :param env: an nsmooth env made with ``render_mode="rgb_array"`` (or a wrapper of one)
    :param fps: frames per second of episode time (the video's frame rate, ``metadata["render_fps"]``)
    """

    def __init__(self, env: gym.Env, fps: int = 50) -> None:
        super().__init__(env)
        if env.render_mode != "rgb_array":
            raise ValueError(
                f"VideoFrames needs an env made with render_mode='rgb_array', got {env.render_mode!r}"
            )
        if isinstance(fps, bool) or not isinstance(fps, int | np.integer) or fps < 1:
            raise ValueError(f"fps must be a whole number of frames per second >= 1, got {fps!r}")
        dt = float(env.unwrapped.dt)
        self.stride = max(1, round(1.0 / (fps * dt)))
        self.metadata = {**env.metadata, "render_fps": max(1, round(1.0 / (self.stride * dt)))}
        self._frames: list[np.ndarray] = []
        self._steps = 0
        warnings.filterwarnings("ignore", message=f".*{re.escape(_EMPTY_RENDER)}")

    @property
    def render_mode(self) -> str:
        """``"rgb_array_list"``: :meth:`render` returns the frames drawn since its last call."""
        return "rgb_array_list"

    def reset(self, **kwargs: Any):
        """Reset the env and draw the episode's first frame."""
        out = self.env.reset(**kwargs)
        self._steps, self._frames = 0, [self.env.render()]
        return out

    def step(self, action: Any):
        """Step the env; draw a frame every ``stride`` steps and at the episode's last."""
        out = self.env.step(action)
        self._steps += 1
        if self._steps % self.stride == 0 or out[2] or out[3]:
            self._frames.append(self.env.render())
        return out

    def render(self) -> list[np.ndarray]:
        """The frames drawn since the last call (an empty list between frames)."""
        frames, self._frames = self._frames, []
        return frames
