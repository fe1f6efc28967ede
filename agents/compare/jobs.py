"""How ``nsmooth compare`` runs: a numbered folder per run, and the plants in parallel processes.

* :func:`~nsmooth.agents.common.output.new_run_dir`: ``ROOT/run-0001``, ``run-0002`` … (made with an
exclusive ``mkdir``, so
  two runs started at once never share one); :func:`~nsmooth.agents.common.output.point_latest` then points
  ``ROOT/latest`` at
  the finished run (a symlink replaced atomically; a ``LATEST`` file holding the run's name
  where the file system has no symlinks).
* :func:`run_plants`: each plant is a :class:`PlantJob` (plain data, so it can go to another
  process), one task each on a :class:`~nsmooth.agents.common.backends.Backend` (serial: here,
  one after another). On a cold numba cache most of a first run is compiling the env's kernels
  and the controllers' (numba caches them on disk for every later process); a parallel backend
  splits that work in two rounds of two warm-up tasks (:mod:`nsmooth.agents.common.warmup`),
  then runs the plants on the same workers, each loading what the others compiled. The tables are the
  same as a serial run's (every episode is seeded).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import nsmooth_envs
from nsmooth.agents.common.backends import Backend
from nsmooth.agents.common.contenders import controller_factory
from nsmooth.agents.common.output import stage
from nsmooth.agents.common.warmup import warm_kernels
from nsmooth.agents.compare.agent_folders import agent_factories
from nsmooth.agents.compare.run import compare_plant, write_results
from nsmooth_envs.plants import get_plant

__all__ = ["PlantJob", "PlantOutcome", "run_plant", "run_plants"]


@dataclass(frozen=True)
class PlantJob:
    """One plant of ``nsmooth compare``: what to run and where its files go.

    :param controllers: controller names (``nsmooth.controllers.make``)
    :param agents: the ``--agents`` value (:func:`nsmooth.agents.compare.agent_folders.agent_factories`)
    :param out: the plant's folder
    :param options: :func:`nsmooth.agents.compare.run.compare_plant`'s keyword arguments (``episodes``,
        ``randomize``, ``seed``, ``dt``, ``transient``, ``episode_seconds``)
    :param meta: what ``metrics.json`` records beside them (scenario, command)
    """

    env_id: str
    controllers: tuple[str, ...]
    agents: str | None
    out: str
    options: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    figures: bool = True
    progress: bool | None = None


@dataclass
class PlantOutcome:
    """What :func:`run_plant` hands back: the table rows, the files written, the wall time."""

    env_id: str
    rows: list[dict[str, Any]]
    written: list[str]
    seconds: float


def run_plant(job: PlantJob) -> PlantOutcome:
    """Run one plant's policies and write its files (:func:`nsmooth.agents.compare.run.write_results`)."""
    start = time.perf_counter()
    policies = {name: controller_factory(name) for name in job.controllers}
    policies.update(agent_factories(job.agents, job.env_id))
    if job.progress is not False:
        stage(f"{job.env_id}: {len(policies)} rows")
    rows, results = compare_plant(job.env_id, policies, progress=job.progress, **job.options)
    torque_limit = get_plant(nsmooth_envs.ENV_IDS[job.env_id]).params_cls().torque_limit
    meta = {**job.meta, **job.options, "torque_limit": torque_limit}
    written = write_results(Path(job.out), job.env_id, rows, results, meta, figures=job.figures)
    return PlantOutcome(job.env_id, rows, [str(p) for p in written], time.perf_counter() - start)


def _agent_folders(job: PlantJob) -> list[Path]:
    """The agent folders the jobs compare (what the warm-up compiles their loops on)."""
    from nsmooth.agents.compare.agent_folders import agent_folders

    try:
        return [folder for folder, _ in agent_folders(job.agents)]
    except ValueError:  # the run reports a bad --agents
        return []


def run_plants(jobs: Sequence[PlantJob], backend: Backend) -> list[PlantOutcome]:
    """Every job, in order, each a task on ``backend`` (entered by the caller; a backend that is
    not :attr:`~nsmooth.agents.common.backends.Backend.parallel`, or a single job: all here, one
    after another). A parallel backend first compiles the env kernels and the controllers' in two
    rounds of two tasks at once (a warm-up that failed is left for the run to report), then runs the jobs, the
    first with its progress bar and the others without (without a terminal, each with its lines);
    a job's error is raised. Each stage (the warm-up, a plant's start) writes a line to stderr
    (:func:`~nsmooth.agents.common.output.stage`): a log shows progress from the first seconds."""
    if not backend.parallel or len(jobs) < 2:
        return [run_plant(job) for job in jobs]
    start = time.perf_counter()
    stage("compiling the env and controller kernels in two processes (numba caches them: a first run only)")
    from nsmooth.agents.rl.trained import load_agent

    warm_kernels(
        backend, [job.env_id for job in jobs], jobs[0].controllers, _agent_folders(jobs[0]), load_agent
    )
    stage("kernels ready", start)
    # one bar on a terminal (two would overwrite each other); in a log every plant's lines
    quiet = [jobs[0], *(replace(job, progress=False) if sys.stderr.isatty() else job for job in jobs[1:])]
    outcomes = {index: result for index, result, _ in backend.imap(run_plant, quiet, catch=False)}
    return [outcomes[index] for index in range(len(jobs))]
