"""Write the regression trajectories the tests compare against (run from the repository root):

    python tests/data/make_regression.py

For each plant: BLF-CESN-WO on the paper scenario (seed 0, default dt), the first 400 steps'
observations and actions, to ``tests/data/regression_<plant>.npz``. Re-run it only when a change
of physics or controller is intended, and say so in the commit.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

import nsmooth_envs
from nsmooth import controllers

STEPS = 400


def trajectory(env_id: str, steps: int = STEPS) -> dict[str, np.ndarray]:
    env = gym.make(env_id)
    ctrl = controllers.make("BLF-CESN-WO", env)
    obs, _ = env.reset(seed=0)
    observations, actions = [obs], []
    for _ in range(steps):
        action, _ = ctrl.predict(obs)
        obs, *_ = env.step(action)
        observations.append(obs)
        actions.append(action)
    return {"obs": np.array(observations), "actions": np.array(actions)}


if __name__ == "__main__":
    for env_id, plant in nsmooth_envs.ENV_IDS.items():
        path = Path(__file__).with_name(f"regression_{plant}.npz")
        np.savez(path, **trajectory(env_id))
        print(f"wrote {path}")
