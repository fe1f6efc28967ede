"""nsmooth_envs: the nonsmooth plants of Han & Lee (IEEE TIE 2014) as Gymnasium environments.

``import nsmooth_envs`` registers ``BLFPendulum-v0`` and ``BLFScorbot-v0`` (single envs through
``gymnasium.make``, batched ones through ``gymnasium.make_vec``). Nothing here imports torch,
stable-baselines3 or matplotlib.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from .core import OBS_NAMES
from .env import TrackingEnv, obs_index
from .funnel import FunnelParams
from .plants import PLANTS, PendulumParams, ScorbotParams
from .references import MultiSine, Reference, Sines, SmoothRandom
from .vector import TrackingVectorEnv
from .wrappers import RecordFunnelStatistics, RecordFunnelStatisticsVector, VideoFrames

__all__ = [
    "TrackingEnv",
    "TrackingVectorEnv",
    "obs_index",
    "OBS_NAMES",
    "FunnelParams",
    "PendulumParams",
    "ScorbotParams",
    "Reference",
    "Sines",
    "MultiSine",
    "SmoothRandom",
    "RecordFunnelStatistics",
    "RecordFunnelStatisticsVector",
    "VideoFrames",
    "ENV_IDS",
    "plant_of",
    "env_id_of",
]
__version__ = "0.1.0"

ENV_IDS = {spec.env_id: name for name, spec in PLANTS.items()}
"""Registered env ids and the plant each runs (read from the plants' specs, :data:`PLANTS`)."""


def plant_of(env_id: str) -> str:
    """The plant a registered env id runs; a clear error lists the ids."""
    try:
        return ENV_IDS[env_id]
    except KeyError:
        raise ValueError(f"unknown env id {env_id!r}; available: {', '.join(ENV_IDS)}") from None


def env_id_of(plant: str) -> str:
    """The registered env id of ``plant``; a clear error lists the plants."""
    try:
        return PLANTS[plant].env_id
    except KeyError:
        raise ValueError(f"unknown plant {plant!r}; available: {', '.join(PLANTS)}") from None


for _env_id, _plant in ENV_IDS.items():
    if _env_id not in registry:
        # No max_episode_steps: the env truncates itself at episode_seconds, which stays right
        # when dt is changed (a TimeLimit of fixed steps would not).
        register(
            id=_env_id,
            entry_point="nsmooth_envs.env:TrackingEnv",
            vector_entry_point="nsmooth_envs.vector:TrackingVectorEnv",
            kwargs={"plant": _plant},
        )
