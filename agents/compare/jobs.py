"""How ``nsmooth compare`` runs: a numbered folder per run, and the plants in parallel processes.

* :func:`~nsmooth.agents.common.output.new_run_dir`: ``ROOT/run-0001``, ``run-0002`` … (made with an
exclusive ``mkdir``, so
  two runs started at once never share one); :func:`~nsmooth.agents.common.output.point_latest` then points
  ``ROOT/latest`` at
  the finished run (a symlink replaced atomically; a ``LATEST`` file holding the run's name
  where the file system has no symlinks).
* :func:`run_plants`: each plant is a :class:`PlantJob` (plain data, so it can go to another
  process); with two or more plants and CPUs, the first runs here and the others in spawned
  processes. On a cold numba cache most of a first run is compiling the env's kernels and the
  controllers' (numba caches them on disk for every later process); the jobs split that work:
  this process compiles the env kernels while the others compile the controllers' (a reset
  and one ``predict`` per controller), then wait until the env kernels are in the cache and load
  them. The tables are the same as a serial run's (every episode is seeded).
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nsmooth_envs
from nsmooth.agents.common.contenders import controller_factory
from nsmooth.agents.compare.run import agent_factories, compare_plant, env_kwargs, write_results
from nsmooth_envs import obs_index
from nsmooth_envs.compiled import caching
from nsmooth_envs.plants import get_plant

__all__ = ["PlantJob", "PlantOutcome", "run_plant", "run_plants"]

_WAIT_FOR_KERNELS_S = 900.0  # a worker waits at most this long for the env kernels, then compiles


@dataclass(frozen=True)
class PlantJob:
    """One plant of ``nsmooth compare``: what to run and where its files go.

    :param controllers: controller names (``nsmooth.controllers.make``)
    :param agents: the ``--agents`` value (:func:`nsmooth.agents.compare.run.agent_factories`)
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


def _make_env(job: PlantJob):
    episodes = int(job.options.get("episodes", 1))
    options = job.options
    kwargs = env_kwargs(options.get("randomize", 0.0), options.get("dt"), options.get("episode_seconds"))
    return gym.make(job.env_id, **kwargs) if episodes == 1 else gym.make_vec(job.env_id, episodes, **kwargs)


def warm_env(job: PlantJob) -> None:
    """Compile (or load) the env kernels the job runs: a reset and one step."""
    env = _make_env(job)
    try:
        env.reset(seed=0)
        env.step(np.zeros(env.action_space.shape))
    finally:
        env.close()


def _resting_observation(env: Any) -> np.ndarray:
    """An observation of the plant at rest on its reference at ``t = 0`` inside a funnel of
    ±1 rad, shaped as ``env``'s: what a controller's first ``predict`` compiles on, without a
    reset (which would compile the env's kernels: the other process's work)."""
    obs = np.zeros(env.observation_space.shape)
    for joint in range(2):
        obs[..., obs_index(env, f"upper_{joint}")], obs[..., obs_index(env, f"lower_{joint}")] = 1.0, -1.0
    return obs


def warm_controllers(job: PlantJob) -> None:
    """Compile (or load) the job's controllers: one ``predict`` each on a resting observation
    (an error here is left for the real run to report)."""
    env = _make_env(job)
    try:
        obs = _resting_observation(env)
        for name in job.controllers:
            try:
                controller_factory(name)(env).predict(obs)
            except Exception:  # noqa: BLE001  (the run reports it in the policy's row)
                pass
    finally:
        env.close()


def run_plant(job: PlantJob) -> PlantOutcome:
    """Run one plant's policies and write its files (:func:`nsmooth.agents.compare.run.write_results`)."""
    start = time.perf_counter()
    policies = {name: controller_factory(name) for name in job.controllers}
    policies.update(agent_factories(job.agents, job.env_id))
    rows, results = compare_plant(job.env_id, policies, progress=job.progress, **job.options)
    torque_limit = get_plant(nsmooth_envs.ENV_IDS[job.env_id]).params_cls().torque_limit
    meta = {**job.meta, **job.options, "torque_limit": torque_limit}
    written = write_results(Path(job.out), job.env_id, rows, results, meta, figures=job.figures)
    return PlantOutcome(job.env_id, rows, [str(p) for p in written], time.perf_counter() - start)


_ready: dict[str, Any] = {}  # a worker's two events (set by _init_worker)


def _init_worker(env_ready: Any, controllers_ready: Any) -> None:
    _ready.update(env=env_ready, controllers=controllers_ready)


def _worker(job: PlantJob) -> PlantOutcome:
    """A job in a spawned process: compile the controllers (and say so), then wait until the
    first process has the env kernels in the cache (if numba caches at all) and run."""
    try:
        warm_controllers(job)
    finally:
        _ready["controllers"].set()
    if caching():
        _ready["env"].wait(_WAIT_FOR_KERNELS_S)
    return run_plant(job)


def run_plants(jobs: Sequence[PlantJob], workers: int) -> list[PlantOutcome]:
    """Every job, in order: the first here, the others in up to ``workers - 1`` spawned
    processes (``workers`` ≤ 1 or a single job: all here, one after another). Here the env
    kernels are compiled while a worker compiles the controllers; each then waits for the
    other's, so that no kernel is compiled twice."""
    if workers <= 1 or len(jobs) < 2:
        return [run_plant(job) for job in jobs]
    context = multiprocessing.get_context("spawn")  # fork is unsafe once numba's threads ran
    env_ready, controllers_ready = context.Event(), context.Event()
    quiet = [PlantJob(**{**job.__dict__, "progress": False}) for job in jobs[1:]]
    with ProcessPoolExecutor(
        max_workers=min(workers - 1, len(quiet)),
        mp_context=context,
        initializer=_init_worker,
        initargs=(env_ready, controllers_ready),
    ) as pool:
        futures = [pool.submit(_worker, job) for job in quiet]
        try:
            warm_env(jobs[0])
        finally:
            env_ready.set()  # also on an error here: the workers must not wait for it
        waited = 0.0
        while caching() and not controllers_ready.wait(0.5) and waited < _WAIT_FOR_KERNELS_S:
            waited += 0.5
            if any(f.done() for f in futures):  # a worker that died sets nothing
                break
        first = run_plant(jobs[0])
        return [first, *(f.result() for f in futures)]
