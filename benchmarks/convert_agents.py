"""One-off: convert agent folders of the old pickle format into the ``nsmooth-agent/1`` format.

    python benchmarks/convert_agents.py results/rl/*-s*/ [--keep] [--steps 2000]

The old format (``model.zip`` of SB3 + ``vecnormalize.pkl``) can only be read by unpickling,
which runs whatever code the files name: THIS SCRIPT UNPICKLES THEM, so run it only on folders
you trust (the shipped ``results/rl`` agents were trained in this repository). For each folder it

1. loads the SB3 model and the ``VecNormalize`` statistics the old way;
2. writes ``policy.pth`` (the policy's ``state_dict``), ``obs_stats.npz`` and ``agent.json``
   (:func:`nsmooth.agents.rl.agent_file.write_agent`; the final metrics and training time are kept);
3. loads the folder with :func:`nsmooth.agents.rl.trained.load_agent` (no pickle) and checks that the new
   agent commands bitwise the old one's torques on the observations of the old agent's own
   ``--steps`` plant steps of the paper scenario (seed 0);
4. only then deletes ``model.zip`` and ``vecnormalize.pkl`` (``--keep``: leaves them).

``--reference FILE --reference-of PPO-s0,SAC-s0`` also stores those folders' observations and old
torques (``<name>_obs``, ``<name>_u``) in ``FILE``, for a test that the converted agents still
act as the old ones did (tests/test_agents.py).
"""

from __future__ import annotations

import argparse
import json
import pickle
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nsmooth.agents.rl.agent_file import AGENT_FORMAT, ObsStats, write_agent
from nsmooth.agents.rl.config import TrainConfig
from nsmooth.agents.rl.train import evaluated_agent
from nsmooth.agents.rl.trained import TrainedAgent, load_agent
from nsmooth.controllers.base import NominalPlant

OLD_FILES = ("model.zip", "vecnormalize.pkl")


def load_old(folder: Path) -> tuple[Any, TrainConfig, ObsStats | None, dict[str, Any]]:
    """The old folder's SB3 model, config, statistics and ``agent.json`` (UNPICKLES: trusted only)."""
    import stable_baselines3 as sb3

    meta = json.loads((folder / "agent.json").read_text())
    saved = json.loads((folder / "config.json").read_text())
    config = TrainConfig.from_dict(saved, str(folder / "config.json"))
    if meta.get("config") != saved:
        raise ValueError(f"{folder}: agent.json and config.json disagree")
    model = getattr(sb3, config.algo).load(folder / "model.zip", device="cpu")
    stats = None
    if config.normalize_obs:
        with (folder / "vecnormalize.pkl").open("rb") as f:
            stats = ObsStats.from_vec_normalize(pickle.load(f))  # trusted only: see the docstring
    return model, config, stats, meta


def closed_loop(agent: TrainedAgent, env_id: str, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``agent`` on the paper scenario (seed 0): the ``(steps, n_obs)`` observations it saw and
    the ``(steps, 2)`` torques it commanded."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    seen, commanded = [], []
    for k in range(steps):
        u, _ = agent.predict(obs[None], episode_start=np.array([k == 0]))
        seen.append(obs)
        commanded.append(u[0])
        obs, _, terminated, truncated, _ = env.step(u[0])
        if terminated or truncated:
            break
    return np.array(seen), np.array(commanded)


def replay(agent: TrainedAgent, observations: np.ndarray) -> np.ndarray:
    """The torques ``agent`` commands on a fixed observation sequence (one episode from step 0)."""
    agent.reset()
    return np.array(
        [
            agent.predict(obs[None], episode_start=np.array([k == 0]))[0][0]
            for k, obs in enumerate(observations)
        ]
    )


def convert(folder: str | Path, steps: int = 2000, keep: bool = False) -> dict[str, Any]:
    """Convert one trusted old-format folder in place; returns what was checked (``obs`` and
    ``u``: the old agent's observations and torques)."""
    import stable_baselines3 as sb3

    folder = Path(folder)
    meta = json.loads((folder / "agent.json").read_text())
    if meta.get("format") == AGENT_FORMAT:
        return {"folder": str(folder), "skipped": "already converted"}
    model, config, stats, meta = load_old(folder)
    extra = {k: v for k, v in meta.items() if k not in ("config", "format")}
    extra["converted_from"] = f"model.zip + vecnormalize.pkl (stable-baselines3 {sb3.__version__})"
    # the old policy as a loaded agent runs it: its compiled actor (nsmooth.agents.rl.actor)
    old = evaluated_agent(model, config, NominalPlant.from_env(gym.make(config.env_id)), stats)
    write_agent(folder, model.policy, config, stats, extra)
    new = load_agent(folder)
    obs, before = closed_loop(old, config.env_id, steps)
    after = replay(new, obs)
    if not np.array_equal(before, after):
        gap = np.abs(before - after).max()
        raise AssertionError(
            f"{folder}: the converted agent acts differently (max |Δu| = {gap:.3g} N·m); old files kept"
        )
    if not keep:
        for name in OLD_FILES:
            (folder / name).unlink(missing_ok=True)
    return {
        "folder": str(folder),
        "steps_compared": int(before.shape[0]),
        "identical": True,
        "obs": obs,
        "u": before,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--steps", type=int, default=2000, help="plant steps compared before/after")
    parser.add_argument("--keep", action="store_true", help="keep model.zip and vecnormalize.pkl")
    parser.add_argument("--reference", type=Path, default=None, help="store old observations/torques here")
    parser.add_argument("--reference-of", default="", help="folder names whose references to store")
    parser.add_argument("--reference-steps", type=int, default=300)
    args = parser.parse_args()
    wanted = {n.strip() for n in args.reference_of.split(",") if n.strip()}
    stored = {}
    for folder in args.folders:
        done = convert(folder, args.steps, args.keep)
        if folder.name in wanted and "u" in done:
            stored[f"{folder.name}_obs"] = done["obs"][: args.reference_steps]
            stored[f"{folder.name}_u"] = done["u"][: args.reference_steps]
        print({k: v for k, v in done.items() if k not in ("obs", "u")}, flush=True)
    if args.reference is not None and stored:
        np.savez_compressed(args.reference, **stored)
        print(f"wrote {args.reference} ({', '.join(sorted(stored))})")


if __name__ == "__main__":
    main()
