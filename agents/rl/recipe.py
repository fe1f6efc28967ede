"""The RL recipe: every RL baseline of the benchmark, trained in resumable parts.

:data:`GRID` is the recipe as data: per plant, algorithm, agent rate, residual base and shield,
five training seeds (0-4, below :data:`~nsmooth_envs.scenarios.TUNING_SEEDS_END`: no benchmark
episode is ever trained on) and a budget in agent steps. :func:`run_recipe` trains what is not
finished yet, ``jobs`` runs at a time on a :class:`~nsmooth.agents.common.backends.Backend`
(spawned processes by default, or a Ray cluster whose nodes share ``out``), in the order of
:data:`GRID` (the plain agents first):

* a finished run (its ``agent.json`` records ``steps_done == timesteps``) is skipped;
* a run with a checkpoint of the same run (:attr:`~nsmooth.agents.rl.config.TrainConfig.run_id`) resumes
  from it (:func:`nsmooth.agents.rl.train.train` with ``resume``), so a kill at any moment loses at most
  the steps since the last checkpoint (:data:`CHECKPOINTS` per run);
* a run with no checkpoint starts afresh (its folder holds at most a ``config.json``);
* a run whose checkpoint belongs to another configuration is reported and left alone.

``minutes`` bounds a part: no run starts after it (each task compares its start with the part's
deadline, a ``time.time()`` handed to it), and a running one stops at its next step past it,
saves a checkpoint and is resumed by the next part. The trained agents' folders are
``out/<plant>/<group>/s<seed>`` (:attr:`RecipeRun.folder`); :mod:`nsmooth.agents.rl.report` summarises
them.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import nsmooth_envs
from nsmooth.agents.common.backends import Backend
from nsmooth.agents.rl.config import TrainConfig

__all__ = [
    "EVALUATION",
    "record_evaluation",
    "RecipeRun",
    "GRID",
    "SEEDS",
    "RESIDUAL_SEEDS",
    "CHECKPOINTS",
    "EVALUATIONS",
    "grid",
    "run_status",
    "run_recipe",
    "ship",
    "SHIPPED_FILES",
    "RAISED",
]

SEEDS = (0, 1, 2, 3, 4)
"""Training seeds of every recipe run."""
CHECKPOINTS = 10
"""Checkpoints per run (a kill loses at most a tenth of a run)."""
EVALUATIONS = 20
"""Evaluations on the paper scenario per run (the learning curve's points)."""
ENV_IDS = {plant: env_id for env_id, plant in nsmooth_envs.ENV_IDS.items()}
"""Each plant's env id (the package's registry, ``nsmooth_envs.ENV_IDS``, read the other way)."""


@dataclass(frozen=True)
class RecipeRun:
    """One training run of the recipe.

    :param plant: ``"pendulum"`` or ``"scorbot"``
    :param algo: ``"PPO"``, ``"SAC"`` or ``"TD3"``
    :param action_repeat: control periods per agent action (1: 1 kHz, 10: 100 Hz)
    :param seed: training seed
    :param timesteps: budget, agent steps
    :param residual: the controller the agent's torque is added to (``None``: plain RL)
    :param shield_xi: with ``residual``: the residual is dropped while ξ exceeds this
    :param eval_every: agent steps between evaluations (``None``: ``timesteps //``
        :data:`EVALUATIONS`); set where a budget was raised after the run, so the run keeps its
        evaluations and with them its :attr:`~nsmooth.agents.rl.config.TrainConfig.run_id`
    """

    plant: str
    algo: str
    action_repeat: int
    seed: int
    timesteps: int
    residual: str | None = None
    shield_xi: float | None = None
    eval_every: int | None = None

    @property
    def rate_hz(self) -> int:
        """The agent's rate on the 1 ms plants."""
        return round(1000 / self.action_repeat)

    @property
    def group(self) -> str:
        """``PPO@1000Hz``, ``SAC+BLF-CESN-WO@100Hz``, ``PPO+LQR+shield@1000Hz``: what the report's
        rows are (the seeds of a group are one row)."""
        base = f"+{self.residual}" if self.residual else ""
        shield = "+shield" if self.shield_xi is not None else ""
        return f"{self.algo}{base}{shield}@{self.rate_hz}Hz"

    def folder(self, out: str | Path) -> Path:
        """``out/<plant>/<group>/s<seed>``."""
        return Path(out) / self.plant / self.group / f"s{self.seed}"

    def config(self, out: str | Path) -> TrainConfig:
        """The run's :class:`~nsmooth.agents.rl.config.TrainConfig` (hyperparameters from the YAML files of
        its
        algorithm and rate; residual agents bounded to 20 % of the torque limit)."""
        return TrainConfig(
            algo=self.algo,
            env_id=ENV_IDS[self.plant],
            timesteps=self.timesteps,
            seed=self.seed,
            out=str(self.folder(out)),
            action_repeat=self.action_repeat,
            residual=self.residual,
            residual_scale=0.2,
            shield_xi=self.shield_xi,
            eval_every=self.eval_every or max(self.timesteps // EVALUATIONS, 1),
            checkpoint_every=max(self.timesteps // CHECKPOINTS, 1),
            tensorboard=False,
        )


RAISED = {
    ("PPO", 1, "pendulum"): 3_000_000,
    ("PPO", 10, "pendulum"): 2_000_000,
    ("PPO", 10, "scorbot"): 2_000_000,
}
"""PPO budgets raised to the stated caps (3 M agent steps at 1 kHz, 2 M at 100 Hz: 20 M plant
steps) where the IQM curve still rose at the first budget (its last 20 % gained 2 points or
more); those runs were continued from their final checkpoints and keep the first budget's
evaluation spacing (and with it their run id)."""
RESIDUAL_SEEDS = (0, 1, 2)
"""Seeds of the residual agents (three: the recipe's 3 h hold five for the plain agents only)."""


def grid(seeds: Sequence[int] = SEEDS, residual_seeds: Sequence[int] = RESIDUAL_SEEDS) -> list[RecipeRun]:
    """The recipe's runs, in the order they are trained.

    Budgets (agent steps): PPO 1.5 M at 1 kHz and 1 M at 100 Hz (10 M plant steps), raised to the
    caps where the curve still rose (:data:`RAISED`: the pendulum at 1 kHz to 3 M, both plants at
    100 Hz to 2 M); SAC and TD3 300 k at 100 Hz only (300 episodes; at 1
    kHz the same budget is 30 episodes, and the recipe has no room for both rates: the off-policy
    rate grid was cut, not the seeds); residual
    agents on the pendulum over BLF-CESN-WO and over LQR, PPO at 1 kHz and SAC at 100 Hz, with and
    without the shield, three seeds each.
    """
    runs = []
    for algo, repeat, budget in (
        ("PPO", 1, 1_500_000),
        ("PPO", 10, 1_000_000),
        ("SAC", 10, 300_000),
        ("TD3", 10, 300_000),
    ):
        for plant in ENV_IDS:
            cap = RAISED.get((algo, repeat, plant))
            runs += [
                RecipeRun(
                    plant, algo, repeat, s, cap or budget, eval_every=budget // EVALUATIONS if cap else None
                )
                for s in seeds
            ]
    for base in ("BLF-CESN-WO", "LQR"):
        for algo, repeat, budget in (("PPO", 1, 500_000), ("SAC", 10, 100_000)):
            for shield in (0.9, None):
                runs += [RecipeRun("pendulum", algo, repeat, s, budget, base, shield) for s in residual_seeds]
    return runs


GRID: tuple[RecipeRun, ...] = tuple(grid())


def run_status(run: RecipeRun, out: str | Path) -> str:
    """``"finished"``, ``"resume"`` (a checkpoint of this run), ``"fresh"``, ``"foreign: ..."``
    (a checkpoint of another configuration: left alone) or ``"invalid: ..."`` (the run cannot be
    configured here, e.g. its residual controller is not available)."""
    from nsmooth.agents.rl.checkpoints import check_out, latest_checkpoint

    try:
        config = run.config(out)
    except ValueError as exc:
        return f"invalid: {exc}"
    meta = Path(config.out) / "agent.json"
    if meta.is_file():
        try:
            done = json.loads(meta.read_text())
            if done.get("run_id") == config.run_id and int(done.get("steps_done", -1)) >= config.timesteps:
                return "finished"
        except (OSError, ValueError):
            pass  # an unreadable agent.json: the checkpoint decides
    if latest_checkpoint(config.out) is None:
        return "fresh"
    try:
        check_out(config, resume=True)
    except (ValueError, FileNotFoundError) as exc:
        return f"foreign: {exc}"
    return "resume"


def _train_one(run: RecipeRun, out: str, deadline: float | None) -> dict[str, Any]:
    """Train (or resume) one run in a worker process; stop at ``deadline`` (``time.time()``), at
    the next rollout boundary, with a checkpoint."""
    from nsmooth.agents.rl.train import train

    status = run_status(run, out)
    if status not in ("fresh", "resume"):
        return {"run": run.group, "seed": run.seed, "plant": run.plant, "status": status}
    start = time.perf_counter()
    agent = train(run.config(out), resume=status == "resume", overwrite=status == "fresh", deadline=deadline)
    steps = int(agent.model.num_timesteps) if hasattr(agent, "model") else -1
    return {
        "run": run.group,
        "seed": run.seed,
        "plant": run.plant,
        "status": status,
        "steps": steps,
        "seconds": round(time.perf_counter() - start, 1),
    }


def _train_in_part(out: str, deadline: float | None, run: RecipeRun) -> dict[str, Any] | None:
    """:func:`_train_one` of a task of the recipe, or None if it starts past ``deadline``: the
    part is over (the run is left for the next part)."""
    if deadline is not None and time.time() >= deadline:
        return None
    return _train_one(run, out, deadline)


def run_recipe(
    out: str | Path = "results/rl",
    runs: Sequence[RecipeRun] = GRID,
    jobs: int = 2,
    minutes: float | None = None,
    log: Any = print,
    backend: str = "processes",
    address: str | None = None,
) -> list[dict[str, Any]]:
    """Train every run of ``runs`` not finished in ``out``, ``jobs`` at a time (each a task of a
    :class:`~nsmooth.agents.common.backends.Backend`), for at most ``minutes``; return one record
    per run touched (a run that failed: its ``status`` says ``failed: ...``).

    :param backend: ``"processes"`` (spawned processes: torch's and numba's threads do not
        survive a fork), ``"serial"``, ``"joblib"`` or ``"ray"``
    :param address: with ``"ray"``: an existing cluster, whose nodes must share ``out``
    :raises nsmooth_envs.files.FolderBusyError: another recipe is running in ``out``
    """
    from nsmooth_envs.files import FolderLock

    pool = Backend(backend, jobs=jobs, address=address)  # a bad name or address: refused here
    with FolderLock(out):  # one recipe per folder: a second start is refused, naming the first
        return _run_recipe(out, runs, pool, minutes, log)


def _run_recipe(
    out: str | Path, runs: Sequence[RecipeRun], backend: Backend, minutes: float | None, log: Any
) -> list[dict[str, Any]]:
    deadline = None if minutes is None else time.time() + 60 * minutes
    statuses = {r: run_status(r, out) for r in runs}
    for r, status in statuses.items():
        if status.startswith(("invalid", "foreign")):
            log(f"  skipped {r.plant} {r.group} s{r.seed}: {status}")
    todo = [r for r in runs if statuses[r] in ("fresh", "resume")]
    finished = sum(status == "finished" for status in statuses.values())
    log(
        f"recipe: {finished} of {len(runs)} runs finished; {len(todo)} to train with {backend.jobs} jobs"
        + (f" for at most {minutes:g} min" if minutes else "")
    )
    records: list[dict[str, Any]] = []
    task = functools.partial(_train_in_part, str(out), deadline)
    with backend:
        for index, record, error in backend.imap(task, todo):
            run = todo[index]
            if error is not None:  # a failed run is reported, the others go on
                record = {
                    "run": run.group,
                    "seed": run.seed,
                    "plant": run.plant,
                    "status": f"failed: {error}",
                }
            elif record is None:  # started past the deadline: left for the next part
                continue
            records.append(record)
            log(f"  {run.plant} {run.group} s{run.seed}: {record}")
    return records


SHIPPED_FILES = ("agent.json", "actor.npz", "obs_stats.npz")
"""What a shipped agent is: the actor-only folder (``nsmooth-agent/2``,
:func:`nsmooth.agents.rl.agent_file.write_actor`) :func:`nsmooth.agents.rl.trained.load_agent`
reads (no critic, no checkpoint, no curve)."""


def ship(out: str | Path, dest: str | Path, runs: Sequence[RecipeRun] = GRID) -> list[Path]:
    """Ship the recipe's finished runs in ``out`` into ``dest`` (the package's ``agents/rl/shipped``:
    what ``nsmooth compare`` finds wherever the package is installed) as actor-only folders: each
    run loaded (its files checked against the SHA-256 its ``agent.json`` records), its actor
    written with :func:`~nsmooth.agents.rl.agent_file.write_actor` (atomically, ``agent.json``
    last: a kill leaves no shipped ``agent.json`` whose files are not there; the same run ships the
    same bytes); remove from ``dest`` the runs of ``runs`` whose folder in ``out`` exists and is no
    longer finished (retrained or reconfigured). Return the folders shipped. ``ValueError`` if
    ``out`` holds no finished run (a mistyped ``--out`` must not empty ``dest``) or a finished run's
    files are missing or altered."""
    import shutil

    from nsmooth.agents.rl.agent_file import (
        STATS_FILE,
        AgentFileError,
        load_policy,
        read_agent,
        read_checked,
        write_actor,
    )

    out, dest = Path(out), Path(dest)
    finished = [run for run in runs if run_status(run, out) == "finished"]
    if not finished:
        raise ValueError(f"{out}: no finished recipe run to ship (is it the recipe's output folder?)")
    shipped = []
    for run in finished:
        src, to = run.folder(out), run.folder(dest)
        try:
            _, meta = read_agent(src)
            policy = load_policy(src, meta)
            digest = meta["files"].get(STATS_FILE)
            stats = read_checked(src / STATS_FILE, digest) if digest is not None else None
        except (AgentFileError, KeyError) as exc:
            raise ValueError(f"{src}: cannot be shipped: {exc}") from None
        to.mkdir(parents=True, exist_ok=True)
        write_actor(to, policy, meta, stats)
        record_evaluation(to)
        shipped.append(to)
    keep = {p.resolve() for p in shipped}
    for run in runs:
        folder = run.folder(dest)
        if folder.resolve() not in keep and folder.is_dir() and run.folder(out).is_dir():
            shutil.rmtree(folder)
    return shipped


EVALUATION = "evaluation"
"""The key of a shipped ``agent.json``'s recorded evaluation (:func:`record_evaluation`)."""


def record_evaluation(folder: str | Path) -> dict[str, Any]:
    """Record in ``folder``'s ``agent.json`` (key :data:`EVALUATION`, atomically) what the agent
    does on the paper scenario as it is loaded (:func:`nsmooth.agents.rl.train.evaluate_agent` on
    :func:`~nsmooth.agents.rl.trained.load_agent`: the compiled actor, the same on every machine),
    beside ``final`` (what training measured when the run ended); return it. The same folder, the
    same record: a re-ship writes the same bytes."""
    from nsmooth.agents.rl.train import evaluate_agent
    from nsmooth.agents.rl.trained import load_agent
    from nsmooth_envs.files import write_json

    folder = Path(folder)
    agent = load_agent(folder)
    evaluation = evaluate_agent(agent, agent.config.env_id)
    meta = json.loads((folder / "agent.json").read_text())
    meta[EVALUATION] = evaluation
    write_json(folder / "agent.json", meta)
    return evaluation
