"""Scenario sweeps on one machine (joblib) or a Ray cluster: ``nsmooth sweep``.

A :class:`SweepSpec` is a grid over the axes controller ``variant`` × plant parameter ``spread``
× funnel width (``psi_ss_scale``: ψss times this) × ``reference`` × control period ``dt``, with
``seeds`` episodes (seeds ``0 … seeds−1``) per scenario. The work goes out in chunks of
``chunk_episodes`` episodes of one scenario, each run as *one* batched rollout through a vector
env (:func:`nsmooth_envs.evaluation.rollout`): a task takes seconds, not milliseconds, so the
backends pay their overhead once per chunk. Env ``k`` of a vector env reset with seed ``s``
equals the single env with seed ``s + k`` (bitwise), so the table does not depend on the chunking
nor on the backend.

Rows stream to ``sweep.csv`` as chunks finish (one row per episode: the scenario's parameters,
the seed and every metric of :mod:`nsmooth_envs.evaluation`); ``resume=True`` skips every chunk
already written. A chunk that raises is retried once; if it fails again its episodes are recorded
with the error and the sweep goes on.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import socket
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SweepSpec", "run_sweep", "map_backend", "run_chunk", "read_table", "BACKENDS", "summary_figure"]

BACKENDS = ("serial", "joblib", "ray")
AXES = ("variant", "spread", "psi_ss_scale", "reference", "dt")
_PER_JOINT = ("rms_e", "rms_e_ss", "max_abs_e_ss", "max_xi", "rms_u", "tv_u", "peak_u")
_SCALARS = ("violation_steps", "violation_fraction", "violation_fraction_ss", "first_exit_s", "failed",
            "steps", "seconds")  # fmt: skip
COLUMNS = ("chunk", *AXES, "seed", *(f"{m}_{j}" for m in _PER_JOINT for j in (1, 2)), *_SCALARS,
           "termination_reason", "error")  # fmt: skip


@dataclass(frozen=True)
class SweepSpec:
    """The grid (each axis a tuple of values) and how to cut it into tasks.

    :param env_id: registered env id
    :param variants: controller names (``controllers.available()``)
    :param spreads: plant parameter spreads (``param_spread``, in [0, 1))
    :param seeds: episodes per scenario, seeds ``0 … seeds − 1``
    :param psi_ss_scales: funnel steady-state width ψss × scale (> 0; 1 = the paper's)
    :param references: reference names (``"paper"``, ``"multisine"``, ``"smooth_random"``)
    :param dts: control periods, s (``0``: the env's default)
    :param episode_seconds: episode length, s
    :param chunk_episodes: episodes per task (one vector env)
    :param transient: steady state after this, s
    """

    env_id: str = "BLFPendulum-v0"
    variants: tuple[str, ...] = ("BLF-CESN-WO",)
    spreads: tuple[float, ...] = (0.0,)
    seeds: int = 10
    psi_ss_scales: tuple[float, ...] = (1.0,)
    references: tuple[str, ...] = ("paper",)
    dts: tuple[float, ...] = (0.0,)
    episode_seconds: float = 10.0
    chunk_episodes: int = 50
    transient: float = 2.0

    def validate(self) -> None:
        """Every axis value checked before any work starts (a clear message names the bad one)."""
        import controllers
        import nsmooth_envs
        from nsmooth_envs.references import REFERENCE_NAMES

        if self.env_id not in nsmooth_envs.ENV_IDS:
            raise ValueError(f"unknown env id {self.env_id!r}; available: {', '.join(nsmooth_envs.ENV_IDS)}")
        for v in self.variants:
            if v not in controllers.available():
                raise ValueError(f"unknown variant {v!r}; available: {', '.join(controllers.available())}")
        for r in self.references:
            if r not in REFERENCE_NAMES:
                raise ValueError(f"unknown reference {r!r}; available: {', '.join(REFERENCE_NAMES)}")
        for name, values, ok in (("spread", self.spreads, lambda x: 0 <= x < 1),
                                 ("psi_ss_scale", self.psi_ss_scales, lambda x: x > 0),
                                 ("dt", self.dts, lambda x: x >= 0)):  # fmt: skip
            for x in values:
                if not (isinstance(x, int | float) and math.isfinite(x) and ok(x)):
                    raise ValueError(f"bad {name} value {x!r}")
        if self.seeds < 1 or self.chunk_episodes < 1 or not self.episode_seconds > 0:
            raise ValueError("seeds and chunk_episodes must be >= 1, episode_seconds > 0")
        axes = (self.variants, self.spreads, self.psi_ss_scales, self.references, self.dts)
        if not all(len(values) for values in axes):
            raise ValueError("every axis needs at least one value")

    def scenarios(self) -> list[dict[str, Any]]:
        """The grid, in a fixed order."""
        grid = itertools.product(self.variants, self.spreads, self.psi_ss_scales, self.references, self.dts)
        return [dict(zip(AXES, values, strict=True)) for values in grid]

    def chunks(self) -> list[tuple[int, dict[str, Any], int, int]]:
        """``(chunk id, scenario, first seed, number of episodes)`` for every task."""
        out = []
        for scenario in self.scenarios():
            for lo in range(0, self.seeds, self.chunk_episodes):
                out.append((len(out), scenario, lo, min(self.chunk_episodes, self.seeds - lo)))
        return out


def run_chunk(spec: SweepSpec, chunk: tuple[int, dict[str, Any], int, int]) -> list[dict[str, Any]]:
    """Run one task (picklable: what the joblib and Ray workers call); one row per episode."""
    import gymnasium as gym

    import nsmooth_envs  # noqa: F401  (registers the ids in a fresh worker process)
    from nsmooth_envs.evaluation import rollout

    from .compare import controller_factory

    chunk_id, scenario, seed0, n = chunk
    probe = gym.make(spec.env_id).unwrapped
    funnel = probe.funnel
    kwargs: dict[str, Any] = {"param_spread": float(scenario["spread"]), "reference": scenario["reference"],
                              "episode_seconds": spec.episode_seconds,
                              "funnel": replace(funnel, psi_ss=tuple(float(scenario["psi_ss_scale"]) * x
                                                                     for x in funnel.psi_ss))}  # fmt: skip
    if scenario["dt"]:
        kwargs["dt"] = float(scenario["dt"])
    env = gym.make_vec(spec.env_id, n, **kwargs)
    try:
        policy = controller_factory(scenario["variant"])(env)
        result = rollout(policy, env, seed=seed0, transient=spec.transient)
    finally:
        env.close()
    rows = []
    for k in range(n):
        m = result.metrics
        row: dict[str, Any] = {"chunk": chunk_id, **scenario, "seed": seed0 + k}
        for name in _PER_JOINT:
            row[f"{name}_1"], row[f"{name}_2"] = (float(x) for x in m[name][k])
        for name in _SCALARS:
            row[name] = m[name][k].item() if hasattr(m[name][k], "item") else m[name][k]
        row["termination_reason"] = str(m["termination_reason"][k])
        row["error"] = result.errors.get(k, "")
        rows.append(row)
    return rows


def _failed_rows(chunk: tuple[int, dict[str, Any], int, int], error: str) -> list[dict[str, Any]]:
    chunk_id, scenario, seed0, n = chunk
    rows = []
    for k in range(n):
        row = {c: math.nan for c in COLUMNS}
        row.update({"chunk": chunk_id, **scenario, "seed": seed0 + k, "failed": True,
                    "termination_reason": "task failed", "error": error})  # fmt: skip
        rows.append(row)
    return rows


Chunk = tuple[int, dict[str, Any], int, int]


def run_chunk_with_retry(spec: SweepSpec, chunk: Chunk) -> list[dict[str, Any]]:
    """:func:`run_chunk`, retried once; a second failure becomes rows that carry the error."""
    try:
        return run_chunk(spec, chunk)
    except Exception:
        try:
            return run_chunk(spec, chunk)
        except Exception as exc:
            return _failed_rows(chunk, f"{type(exc).__name__}: {exc}")


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast (instead of hanging) if a Ray head at ``host:port`` does not answer."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout):
            pass
    except (OSError, ValueError) as exc:
        raise ConnectionError(f"cannot reach the Ray cluster at {address!r}: {exc}") from None


def _call(fn: Callable, item: Any) -> Any:
    return fn(item)


def map_backend(fn: Callable[[Any], Any], items: list, backend: str = "serial", jobs: int | None = None,
                address: str | None = None) -> Iterator[Any]:  # fmt: skip
    """``fn(item)`` for every item on a backend, yielded as they finish (joblib and Ray: in any
    order). ``fn`` must be picklable (a module-level function or a ``functools.partial`` of one).

    :param backend: ``"serial"``, ``"joblib"`` (processes here) or ``"ray"`` (a local cluster of
        ``jobs`` CPUs, started with ``include_dashboard=False`` and always shut down, or the
        cluster at ``address``)
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; available: {', '.join(BACKENDS)}")
    jobs = jobs or len(os.sched_getaffinity(0))
    if backend == "serial":
        for item in items:
            yield fn(item)
    elif backend == "joblib":
        from joblib import Parallel, delayed

        yield from Parallel(n_jobs=jobs, return_as="generator_unordered")(delayed(fn)(i) for i in items)
    else:
        import ray

        if address:
            _check_reachable(address)
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(num_cpus=jobs, include_dashboard=False, log_to_driver=False)
        try:
            task = ray.remote(_call)
            pending = [task.remote(fn, item) for item in items]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        finally:
            ray.shutdown()  # always, also on error or Ctrl-C


def read_table(path: str | Path) -> list[dict[str, str]]:
    """The rows of a ``sweep.csv`` sorted by (chunk, seed) (the order the backends finish in
    differs; the content does not)."""
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    return sorted(rows, key=lambda r: (int(r["chunk"]), int(r["seed"])))


def run_sweep(spec: SweepSpec, out: str | Path, backend: str = "serial", jobs: int | None = None,
              address: str | None = None, resume: bool = False,
              progress: Callable[[int, int], None] | None = None) -> Path:  # fmt: skip
    """Run (or resume) a sweep into ``out/sweep.csv``; returns that path.

    :param backend: ``"serial"``, ``"joblib"`` (processes on this machine) or ``"ray"``
    :param jobs: workers (joblib processes / local Ray CPUs; default: the CPUs of this machine)
    :param address: with ``"ray"``: an existing cluster (``host:port``); default a local one,
        started with ``include_dashboard=False`` and always shut down
    :param resume: keep the rows already in ``sweep.csv`` and run only the chunks it lacks
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; available: {', '.join(BACKENDS)}")
    spec.validate()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = out / "sweep.csv"
    spec_file = out / "spec.json"
    import json

    spec_json = json.dumps(asdict(spec), sort_keys=True)
    done: set[int] = set()
    if resume and table.exists():
        if spec_file.exists() and spec_file.read_text() != spec_json:
            raise ValueError(f"{out} holds a different sweep (spec.json differs); use another --out")
        done = {int(r["chunk"]) for r in read_table(table)}
    elif table.exists():
        raise FileExistsError(f"{table} exists: pass resume=True (--resume) or another folder")
    spec_file.write_text(spec_json)
    chunks = [c for c in spec.chunks() if c[0] not in done]
    new_file = not table.exists()
    finished = len(done)
    total = len(spec.chunks())
    with table.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        if new_file:
            writer.writeheader()
        if progress is not None:
            progress(finished, total)
        for rows in map_backend(partial(run_chunk_with_retry, spec), chunks, backend, jobs, address):
            writer.writerows(rows)
            f.flush()
            finished += 1
            if progress is not None:
                progress(finished, total)
    return table


def summary_figure(table: str | Path, out: str | Path) -> Path:
    """``summary.png``: violation rate and steady-state RMS (joint mean) against each swept axis."""
    import matplotlib

    matplotlib.use("Agg")
    import warnings

    import matplotlib.pyplot as plt

    warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN group (no steady state) plots as a gap
    rows = read_table(table)
    axes = [a for a in AXES if len({r[a] for r in rows}) > 1] or ["variant"]
    fig, grid = plt.subplots(2, len(axes), figsize=(4.2 * len(axes), 7), squeeze=False)
    variants = sorted({r["variant"] for r in rows})

    def rate(group: list[dict[str, str]]) -> float:
        return 100 * float(np.mean([float(r["violation_steps"] or "nan") > 0 for r in group]))

    def rms(group: list[dict[str, str]]) -> float:
        return float(np.nanmean([0.5 * (float(r["rms_e_ss_1"]) + float(r["rms_e_ss_2"])) for r in group]))

    for col, axis in enumerate(axes):
        values = sorted({r[axis] for r in rows}, key=lambda v: (_num(v), v))
        x = np.arange(len(values))
        # one line per variant (an axis other than the variant would otherwise mix them)
        lines = [(None, rows)] if axis == "variant" else [(v, [r for r in rows if r["variant"] == v])
                                                          for v in variants]  # fmt: skip
        for label, subset in lines:
            groups = [[r for r in subset if r[axis] == v] for v in values]
            grid[0, col].plot(x, [rate(g) if g else np.nan for g in groups], marker="o", label=label)
            grid[1, col].plot(x, [rms(g) if g else np.nan for g in groups], marker="o", label=label)
        grid[0, col].set_ylabel("episodes leaving the funnel (%)")
        grid[0, col].set_ylim(-3, 103)
        grid[1, col].set_ylabel("mean RMS error after transient (rad)")
        grid[1, col].set_yscale("log")
        for row in range(2):
            grid[row, col].set_xticks(x, values, rotation=30, fontsize=8)
            grid[row, col].set_xlabel(axis)
            grid[row, col].grid(alpha=0.3)
        if axis != "variant":
            grid[0, col].legend(fontsize=8)
    fig.suptitle(f"sweep: {len(rows)} episodes", fontsize=12)
    fig.tight_layout()
    path = Path(out) / "summary.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _num(v: str) -> float:
    try:
        return float(v)
    except ValueError:
        return math.inf
