"""The trained RL agents' rows of the benchmark: every finished run of the RL recipe, one row per
group, on the same scenarios, through the same vector envs and the same
:func:`~nsmooth_envs.evaluation.rollout` as the controllers.

:func:`find_agent_groups` reads a recipe output folder (``ROOT/<plant>/<group>/s<seed>/``, the
layout of :attr:`nsmooth.agents.rl.recipe.RecipeRun.folder`: ``results/rl``, or the shipped copy). A seed
folder is

* **finished** when its ``agent.json`` records its whole budget (``steps_done >=
  config.timesteps``; PPO ends on its first rollout boundary past it, as
  :func:`nsmooth.agents.rl.recipe.run_status` reads it): it is one seed of its group's row;
* **unfinished** (no ``agent.json`` yet, or fewer steps): skipped, and listed as skipped with
  why in the leaderboard (never dropped silently);
* **broken** (an ``agent.json`` that cannot be read, a config that does not parse, an agent of
  another plant, one trained on seeds that reach the benchmark's): a seed of its row whose
  episodes all count as **failed**, with the reason in the cell's errors. A seed whose files do
  not load (:func:`nsmooth.agents.rl.trained.load_agent` raises, e.g. a corrupt ``policy.pth``) or whose
  rollout raises is failed the same way.

Each seed runs every scenario's episodes as one batch: :func:`nsmooth.agents.rl.trained.load_agent` on the
scenario's vector env gives a :class:`~nsmooth.agents.rl.trained.TrainedAgent`, which sees the observation
the controllers see, normalises it with the training statistics, runs one torch forward pass for
all the batch's episodes at each of its steps, holds each action ``action_repeat`` control
periods as the training env's ``ActionRepeat`` did (an agent trained at 100 Hz holds it 10
periods: 10 ms at the plant's 1 ms, 20 ms in ``dt2ms``) and adds its residual to its base
controller's torque (built on the scenario's env and run every period, as in training, with the
shield; a paper variant in safe mode, as the controllers' rows run it, so that an episode whose
base controller faults fails alone).

A group's cell (:func:`group_cell`) pools the episodes of all its seeds (``seeds × episodes``):
the violating share with its Wilson interval and every other metric as
:func:`nsmooth.agents.benchmark.run.summarise` defines them for a controller's cell, on the pooled episodes.
It adds ``seeds``, one record per seed (its own episodes, violating share, failures, errors), so
a reader sees the spread over seeds, and ``share_iqm``, the interquartile mean of the seeds'
shares (rliable's definition, :func:`nsmooth.agents.common.stats.iqm`). There is no best-seed selection: every
finished seed is in the row.

Held out (docs/model.md#seeds): the recipe trains on seeds below
:data:`~nsmooth_envs.scenarios.TUNING_SEEDS_END`; :func:`check_held_out` refuses scenarios with a
seed below it, and a seed whose training envs reach it is broken (above).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nsmooth_envs
from nsmooth.agents.benchmark.cells import EPISODE_METRICS, failed_rollout, summarise
from nsmooth.agents.benchmark.run import has_steady
from nsmooth.agents.common.stats import iqm
from nsmooth_envs import env_id_of
from nsmooth_envs.evaluation import Rollout, rollout
from nsmooth_envs.plants import get_plant
from nsmooth_envs.scenarios import TUNING_SEEDS_END, Scenario

__all__ = [
    "AgentSeed",
    "AgentGroup",
    "AgentSearch",
    "find_agent_groups",
    "check_held_out",
    "pool",
    "seed_rollout",
    "group_cell",
    "run_agent_group",
    "agent_label",
]

_SEED_FOLDER = re.compile(r"^s(\d+)$")


def agent_label(group: str, seeds: int) -> str:
    """A group's row label: ``PPO@1000Hz (RL, 5 seeds)``: RL agents, and how many seeds."""
    return f"{group} (RL, {seeds} seed{'' if seeds == 1 else 's'})"


@dataclass(frozen=True)
class AgentSeed:
    """One finished (or broken) seed of a group.

    :param seed: its training seed (from the folder name ``s<seed>``)
    :param folder: its folder
    :param digest: SHA-256 of its ``agent.json`` (which lists the SHA-256 of its weights): what
        the leaderboard records of it, so that a resumed run sees whether it changed
    :param problem: why it cannot run (``None``: it can); its episodes then count as failed
    """

    seed: int
    folder: Path
    digest: str
    problem: str | None = None


@dataclass
class AgentGroup:
    """The seeds of one recipe group on one plant: one leaderboard row.

    :param plant: the plant
    :param group: the recipe's group name (``PPO@1000Hz``, ``SAC+LQR+shield@100Hz``)
    :param seeds: its finished and broken seeds, by seed
    :param root: the folder it was found under
    """

    plant: str
    group: str
    seeds: list[AgentSeed]
    root: Path

    @property
    def label(self) -> str:
        """The row label (:func:`agent_label`)."""
        return agent_label(self.group, len(self.seeds))

    def fingerprint(self) -> list[list[Any]]:
        """``[[seed, agent.json SHA-256], ...]``: equal exactly when the same trained files would run."""
        return [[s.seed, s.digest] for s in self.seeds]

    def to_dict(self) -> dict[str, Any]:
        """What the leaderboard's JSON records of the group (``agents[label]``)."""
        return {
            "group": self.group,
            "plant": self.plant,
            "root": self.root.as_posix(),
            "seeds": [
                {
                    "seed": s.seed,
                    "folder": s.folder.as_posix(),
                    "agent_json_sha256": s.digest,
                    "problem": s.problem,
                }
                for s in self.seeds
            ],
            "fingerprint": self.fingerprint(),
        }


@dataclass
class AgentSearch:
    """What :func:`find_agent_groups` found: the groups (rows) and the unfinished seeds skipped
    (``{"group", "seed", "folder", "why"}`` each)."""

    groups: list[AgentGroup] = field(default_factory=list)
    skipped: list[dict[str, Any]] = field(default_factory=list)


def _checkpoint_note(folder: Path) -> str:
    steps = [int(p.name[5:]) for p in (folder / "checkpoints").glob("step_*") if p.name[5:].isdigit()]
    return f" (a checkpoint at {max(steps)} agent steps)" if steps else ""


def _examine(folder: Path, plant: str) -> tuple[str, str, str | None]:
    """``(status, digest, why)`` of a seed folder: ``"finished"``, ``"unfinished"`` (skipped) or
    ``"broken"`` (its episodes fail), with why for the last two."""
    meta_path = folder / "agent.json"
    if not meta_path.is_file():
        return "unfinished", "", "no agent.json yet: training has not finished" + _checkpoint_note(folder)
    data = meta_path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    try:
        meta = json.loads(data)
        config = meta["config"]
        budget = int(config["timesteps"])
    except (ValueError, KeyError, TypeError) as exc:
        return "broken", digest, f"{meta_path}: not a readable agent.json ({type(exc).__name__}: {exc})"
    steps = meta.get("steps_done")
    if not isinstance(steps, int) or steps < budget:
        done = "no steps_done" if not isinstance(steps, int) else f"{steps} of {budget} agent steps"
        return "unfinished", digest, f"unfinished: agent.json records {done}" + _checkpoint_note(folder)
    from nsmooth.agents.rl.config import TrainConfig  # no SB3, no torch

    try:
        parsed = TrainConfig.from_dict(config, where=f"{meta_path} config")
    except ValueError as exc:
        return "broken", digest, str(exc)
    if parsed.env_id != env_id_of(plant):
        return "broken", digest, f"{meta_path}: an agent of {parsed.env_id}, filed under {plant}"
    n_envs = int(parsed.settings.get("n_envs", 1))
    if parsed.seed + n_envs > TUNING_SEEDS_END:
        return (
            "broken",
            digest,
            (
                f"{meta_path}: trained on seeds {parsed.seed}-{parsed.seed + n_envs - 1}, "
                f"not all below {TUNING_SEEDS_END} (the benchmark's seeds are held out)"
            ),
        )
    return "finished", digest, None


def find_agent_groups(root: str | Path, plant: str) -> AgentSearch:
    """The recipe groups of ``plant`` under ``root`` (``root/<plant>/<group>/s<seed>/``), each
    with its finished and broken seeds (the module docstring), and the unfinished seeds skipped.
    A group with no seed to run has no row (its seeds are all listed as skipped). Folders that are
    not ``s<seed>`` are not recipe runs and are not looked at.

    :raises ValueError: ``root`` is not a folder
    """
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"--agents {root}: no such folder")
    search = AgentSearch()
    plant_dir = root / plant
    if not plant_dir.is_dir():
        return search
    for group_dir in sorted(p for p in plant_dir.iterdir() if p.is_dir()):
        seeds: list[AgentSeed] = []
        folders = [
            (int(m.group(1)), p)
            for p in group_dir.iterdir()
            if p.is_dir() and (m := _SEED_FOLDER.match(p.name))
        ]
        for seed, folder in sorted(folders):
            status, digest, why = _examine(folder, plant)
            if status == "unfinished":
                search.skipped.append(
                    {"group": group_dir.name, "seed": seed, "folder": folder.as_posix(), "why": why}
                )
            else:
                seeds.append(AgentSeed(seed, folder, digest, why))
        if seeds:
            search.groups.append(AgentGroup(plant, group_dir.name, seeds, root))
    return search


def check_held_out(scenarios: Sequence[Scenario]) -> None:
    """The agents' rule (docs/model.md#seeds): no scenario episode may use a training seed (below
    :data:`~nsmooth_envs.scenarios.TUNING_SEEDS_END`), so that no agent was trained on a
    benchmark episode.

    :raises ValueError: a scenario with such a seed (the message names it)
    """
    for s in scenarios:
        low = min(s.episode_seeds)
        if low < TUNING_SEEDS_END:
            raise ValueError(
                f"scenario {s.name!r} uses seed {low}, below {TUNING_SEEDS_END}: seeds below it "
                "are the RL recipe's training seeds, and agents must not be scored on them"
            )


def pool(results: Sequence[Rollout], names: Sequence[str] | None = None) -> Rollout:
    """The episodes of several rollouts as one (each metric concatenated over episodes); each
    error message gets its rollout's name in front (``s3: AgentFileError: ...``)."""
    metrics = {k: np.concatenate([np.asarray(r.metrics[k]) for r in results]) for k in EPISODE_METRICS}
    errors: dict[int, str] = {}
    offset = 0
    for i, r in enumerate(results):
        prefix = f"{names[i]}: " if names is not None else ""
        errors.update({offset + k: prefix + message for k, message in r.errors.items()})
        offset += len(np.asarray(r.metrics["failed"]))
    return Rollout(metrics, errors=errors)


def seed_rollout(env_id: str, seed: AgentSeed, scenario: Scenario, guard: bool = False) -> Rollout:
    """One seed on every episode of ``scenario``, batched in one vector env (built as the
    controllers' is); never raises: a broken seed, a load error or a raising rollout give
    failed episodes that say why. ``guard``: a residual agent with its descent guard
    (:class:`~nsmooth.agents.rl.trained.TrainedAgent`)."""
    if seed.problem is not None:
        return failed_rollout(scenario.episodes, seed.problem)
    from nsmooth.agents.rl.trained import load_agent

    plant = nsmooth_envs.plant_of(env_id)
    venv = gym.make_vec(
        env_id, scenario.episodes, vectorization_mode="vector_entry_point", **scenario.env_kwargs
    )
    try:
        agent = load_agent(seed.folder, venv, guard=guard)
        return rollout(
            agent,
            venv,
            seed=list(scenario.episode_seeds),
            options=scenario.options(plant),
            transient=scenario.transient,
        )
    except Exception as exc:  # a seed that cannot be loaded or run: its episodes failed, and why
        return failed_rollout(scenario.episodes, f"{type(exc).__name__}: {exc}")
    finally:
        venv.close()


def group_cell(env_id: str, group: AgentGroup, scenario: Scenario, guard: bool = False) -> dict[str, Any]:
    """A group's cell on ``scenario``: its seeds' episodes pooled (the module docstring), with
    ``seeds`` (one record per seed), ``share_iqm`` and ``wall_s``; ``guard``: its residual agents
    with their descent guard."""
    start = time.perf_counter()
    steady = has_steady(scenario)
    u_max = float(get_plant(nsmooth_envs.plant_of(env_id)).params_cls().torque_limit)
    results, records = [], []
    for s in group.seeds:
        t0 = time.perf_counter()
        result = seed_rollout(env_id, s, scenario, guard)
        own = summarise(result, steady, u_max)
        results.append(result)
        records.append(
            {
                "seed": s.seed,
                "episodes": own["episodes"],
                "violating": own["violating"],
                "share": own["share"],
                "failed": own["failed"],
                "rms_ss": own["rms_ss"],
                "max_xi": own["max_xi"],
                "error": own["error"],
                "wall_s": time.perf_counter() - t0,
            }
        )
    cell = {
        **summarise(pool(results, [f"s{s.seed}" for s in group.seeds]), steady, u_max),
        "status": "run",
        "median_solve_ms": math.nan,
        "median_solve_cpu_ms": math.nan,
        "seeds": records,
        "share_iqm": iqm([r["share"] for r in records]),
    }
    cell["wall_s"] = time.perf_counter() - start
    return cell


def run_agent_group(
    env_id: str,
    group: AgentGroup,
    scenarios: Sequence[Scenario],
    progress: Callable[[str], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """A group's row: ``{scenario: cell}`` (:func:`group_cell`) over ``scenarios``.

    :param progress: ``progress(line)`` after each scenario
    """
    cells = {}
    for i, scenario in enumerate(scenarios):
        cells[scenario.name] = cell = group_cell(env_id, group, scenario)
        if progress is not None:
            progress(
                f"[{group.plant} {group.label} {i + 1}/{len(scenarios)}] {scenario.name}: "
                f"{scenario.episodes} episode(s) × {len(group.seeds)} seed(s) "
                f"in {cell['wall_s']:.1f} s, "
                f"{cell['violating']}/{cell['episodes']} violating, {cell['failed']} failed"
            )
    return cells
