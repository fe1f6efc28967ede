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
the seed and every metric of :mod:`nsmooth_envs.evaluation`), a chunk's rows in one fsynced
write; the finished table is rewritten in (chunk, seed) order, so that it is the same file on
every backend. ``resume=True`` keeps the chunks whose rows are all there and well formed
(:func:`scan_table`) and reruns the others: missing, cut by a crash, or failed. A chunk that
raises is retried once; if it fails again (or its worker process dies) its episodes are recorded
as failed rows (``termination_reason`` :data:`TASK_FAILED`, with the error) and the sweep goes
on. One run at a time per folder (:class:`nsmooth_envs.files.FolderLock`). The backends are in
:mod:`nsmooth.agents.common.backends` (``map_backend`` is re-exported here).
"""

from __future__ import annotations

import csv
import io
import itertools
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

from nsmooth.agents.common.backends import BACKENDS, Backend, check_ray_address, map_backend
from nsmooth.agents.common.options import MAX_BATCH
from nsmooth.agents.common.output import missing_folders, remove_folders
from nsmooth_envs.files import (
    LOCK_NAME,
    FolderLock,
    append_text,
    atomic_write_text,
    dumps_json,
    ensure_writable_dir,
)

__all__ = [
    "SweepSpec",
    "chunk_env_kwargs",
    "MAX_CHUNKS",
    "run_sweep",
    "map_backend",
    "run_chunk",
    "read_table",
    "BACKENDS",
    "scan_table",
    "failed_chunks",
    "TASK_FAILED",
]

TASK_FAILED = "task failed"
"""``termination_reason`` of the rows of a chunk whose task failed (rerun by ``resume``)."""
_EOL = "\r\n"  # the csv module's line end
AXES = ("variant", "spread", "psi_ss_scale", "reference", "dt")
MAX_CHUNKS = 10**6
"""Most chunks (tasks) a sweep plans: the plan is held in memory and handed to the backend at once."""
_PER_JOINT = ("rms_e", "rms_e_ss", "max_abs_e_ss", "max_xi", "rms_u", "tv_u", "peak_u")
_SCALARS = (
    "violation_steps",
    "violation_fraction",
    "violation_fraction_ss",
    "first_exit_s",
    "failed",
    "steps",
    "seconds",
)
COLUMNS = (
    "chunk",
    *AXES,
    "seed",
    *(f"{m}_{j}" for m in _PER_JOINT for j in (1, 2)),
    *_SCALARS,
    "termination_reason",
    "error",
)


@dataclass(frozen=True)
class SweepSpec:
    """The grid (each axis a tuple of values) and how to cut it into tasks.

    :param env_id: registered env id
    :param variants: controller names (``nsmooth.controllers.available()``)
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
        import nsmooth_envs
        from nsmooth import controllers
        from nsmooth_envs.references import REFERENCE_NAMES

        nsmooth_envs.plant_of(self.env_id)  # a clear error for an unknown id
        for v in self.variants:
            if v not in controllers.available():
                raise ValueError(f"unknown variant {v!r}; available: {', '.join(controllers.available())}")
        for r in self.references:
            if r not in REFERENCE_NAMES:
                raise ValueError(f"unknown reference {r!r}; available: {', '.join(REFERENCE_NAMES)}")
        for name, values, ok in (
            ("spread", self.spreads, lambda x: 0 <= x < 1),
            ("psi_ss_scale", self.psi_ss_scales, lambda x: x > 0),
            ("dt", self.dts, lambda x: x >= 0),
        ):
            for x in values:
                if not (isinstance(x, int | float) and math.isfinite(x) and ok(x)):
                    raise ValueError(f"bad {name} value {x!r}")
        if self.seeds < 1 or self.chunk_episodes < 1 or not self.episode_seconds > 0:
            raise ValueError("seeds and chunk_episodes must be >= 1, episode_seconds > 0")
        if min(self.chunk_episodes, self.seeds) > MAX_BATCH:
            raise ValueError(
                f"chunk_episodes must be at most {MAX_BATCH} (a chunk is one vector env), "
                f"got {self.chunk_episodes} (of {self.seeds} episodes)"
            )
        axes = (self.variants, self.spreads, self.psi_ss_scales, self.references, self.dts)
        if not all(len(values) for values in axes):
            raise ValueError("every axis needs at least one value")
        for name, values in zip(AXES, axes, strict=True):
            if len(set(values)) != len(values):  # the same scenario twice: duplicate rows
                raise ValueError(f"{name} lists a value twice: {', '.join(map(str, values))}")
        chunks = math.prod(map(len, axes)) * -(-self.seeds // min(self.chunk_episodes, self.seeds))
        if chunks > MAX_CHUNKS:
            raise ValueError(
                f"the sweep has {chunks} chunks (scenarios x episodes / chunk_episodes), more than "
                f"{MAX_CHUNKS}: fewer episodes or values, or larger chunks"
            )
        self._check_envs()

    def _check_envs(self) -> None:
        """Each value of the env's axes (and ``episode_seconds``) checked by the env itself, as
        :func:`run_chunk` builds it: one env per value, the other axes at the paper's scenario."""
        import gymnasium as gym

        paper = {"variant": None, "spread": 0.0, "psi_ss_scale": 1.0, "reference": "paper", "dt": 0.0}
        for axis, values in zip(
            AXES[1:], (self.spreads, self.psi_ss_scales, self.references, self.dts), strict=True
        ):
            for value in values:
                try:
                    gym.make(self.env_id, **chunk_env_kwargs(self, {**paper, axis: value})).close()
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"{self.env_id} refuses {axis} {value!r}: {exc}") from None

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


def chunk_env_kwargs(spec: SweepSpec, scenario: dict[str, Any]) -> dict[str, Any]:
    """The env kwargs of one scenario of ``spec`` (what its chunks' vector envs are built with)."""
    import nsmooth_envs
    from nsmooth_envs.plants import get_plant

    funnel = get_plant(nsmooth_envs.plant_of(spec.env_id)).funnel
    kwargs: dict[str, Any] = {
        "param_spread": float(scenario["spread"]),
        "reference": scenario["reference"],
        "episode_seconds": spec.episode_seconds,
        "funnel": replace(funnel, psi_ss=tuple(float(scenario["psi_ss_scale"]) * x for x in funnel.psi_ss)),
    }
    if scenario["dt"]:
        kwargs["dt"] = float(scenario["dt"])
    return kwargs


def run_chunk(spec: SweepSpec, chunk: tuple[int, dict[str, Any], int, int]) -> list[dict[str, Any]]:
    """Run one task (picklable: what the joblib and Ray workers call); one row per episode."""
    import gymnasium as gym

    import nsmooth_envs  # noqa: F401  (registers the ids in a fresh worker process)
    from nsmooth.agents.common.contenders import controller_factory
    from nsmooth_envs.evaluation import rollout

    chunk_id, scenario, seed0, n = chunk
    env = gym.make_vec(spec.env_id, n, **chunk_env_kwargs(spec, scenario))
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
        row["error"] = _one_line(result.errors.get(k, ""))
        rows.append(row)
    return rows


def _failed_rows(chunk: tuple[int, dict[str, Any], int, int], error: str) -> list[dict[str, Any]]:
    chunk_id, scenario, seed0, n = chunk
    rows = []
    for k in range(n):
        row = {c: math.nan for c in COLUMNS}
        row.update(
            {
                "chunk": chunk_id,
                **scenario,
                "seed": seed0 + k,
                "failed": True,
                "termination_reason": TASK_FAILED,
                "error": _one_line(error),
            }
        )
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


def _one_line(text: str) -> str:
    return " | ".join(part.strip() for part in str(text).splitlines() if part.strip())


def _csv_text(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator=_EOL).writerows(rows)
    return buf.getvalue()


def _row_ok(fields: list[str], spec_chunks: list[Chunk]) -> bool:
    """A line of ``sweep.csv`` is a whole, well-formed row of one of this sweep's chunks."""
    if len(fields) != len(COLUMNS):
        return False
    row = dict(zip(COLUMNS, fields, strict=True))
    try:
        chunk_id, seed = int(row["chunk"]), int(row["seed"])
        for name in COLUMNS[COLUMNS.index("seed") + 1 : COLUMNS.index("termination_reason")]:
            if name != "failed":
                float(row[name])
    except ValueError:
        return False
    if not 0 <= chunk_id < len(spec_chunks) or row["failed"] not in ("True", "False"):
        return False
    _, scenario, seed0, n = spec_chunks[chunk_id]
    return seed0 <= seed < seed0 + n and all(row[a] == str(scenario[a]) for a in AXES)


def scan_table(table: Path, spec: SweepSpec) -> tuple[list[str], set[int]]:
    """The lines of ``table`` that belong to complete chunks, and those chunks' ids.

    A chunk is complete when each of its seeds has exactly one well-formed row and it did not
    fail as a task (those are rerun); a last line without its newline (a writer killed mid-line)
    is never a row. :class:`ValueError` if the header is not this version's."""
    text = table.read_bytes().decode("utf-8", errors="replace")
    lines = text.split("\n")
    lines = lines[:-1]  # after the last newline: "" or an unfinished line
    if not lines or lines[0].rstrip("\r") != ",".join(COLUMNS):
        raise ValueError(
            f"{table} is not a sweep table of this version (its header differs); use another --out"
        )
    spec_chunks = spec.chunks()
    by_chunk: dict[int, list[tuple[int, str, str]]] = {}
    for line in lines[1:]:
        line = line.rstrip("\r")
        try:
            fields = next(csv.reader([line]))
        except (csv.Error, StopIteration):
            continue
        if _row_ok(fields, spec_chunks):
            chunk_id, seed = int(fields[0]), int(fields[COLUMNS.index("seed")])
            reason = fields[COLUMNS.index("termination_reason")]
            by_chunk.setdefault(chunk_id, []).append((seed, reason, line))
    done, kept = set(), []
    for chunk_id, rows in sorted(by_chunk.items()):
        _, _, seed0, n = spec_chunks[chunk_id]
        seeds = sorted(seed for seed, _, _ in rows)
        if seeds == list(range(seed0, seed0 + n)) and all(r != TASK_FAILED for _, r, _ in rows):
            done.add(chunk_id)
            kept += [line for _, _, line in sorted(rows)]
    return kept, done


def failed_chunks(table: str | Path) -> dict[int, str]:
    """``{chunk: error}`` for the chunks of ``table`` that failed as tasks."""
    return {int(r["chunk"]): r["error"] for r in read_table(table) if r["termination_reason"] == TASK_FAILED}


def read_table(path: str | Path) -> list[dict[str, str]]:
    """The rows of a ``sweep.csv`` sorted by (chunk, seed) (the order the backends finish in
    differs; the content does not)."""
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    return sorted(rows, key=lambda r: (int(r["chunk"]), int(r["seed"])))


def _sorted_table(table: Path) -> None:
    """Rewrite ``table`` (atomically) with its rows in (chunk, seed) order: the same file
    whatever the backend, the chunking of the work in time, or the interruptions."""
    header, *lines = table.read_bytes().decode().split(_EOL)[:-1]
    key = [(int(f[0]), int(f[COLUMNS.index("seed")]), line) for line in lines for f in csv.reader([line])]
    atomic_write_text(table, _EOL.join([header, *(line for *_, line in sorted(key))]) + _EOL)


def _refuse(spec: SweepSpec, out: Path, resume: bool) -> Path | None:
    """Raise if ``out`` holds what this run may not continue (read only, before anything is
    made): a table without ``resume``, another sweep's spec, a table of another version."""
    table, spec_file = out / "sweep.csv", out / "spec.json"
    if not table.exists():
        return None
    if not resume:
        raise FileExistsError(f"{table} exists: pass resume=True (--resume) or another folder")
    if spec_file.exists() and spec_file.read_text() != _spec_json(spec):
        raise ValueError(f"{out} holds a different sweep (spec.json differs); use another --out")
    with table.open("rb") as f:
        header = f.readline().decode("utf-8", errors="replace").rstrip("\r\n")
    if header != ",".join(COLUMNS):
        raise ValueError(
            f"{table} is not a sweep table of this version (its header differs); use another --out"
        )
    return table


def _prepare(spec: SweepSpec, out: Path, resume: bool) -> tuple[list[str], set[int]]:
    """Check ``out`` against the run (raise before any work) and return what ``resume`` keeps."""
    table = _refuse(spec, out, resume)
    return ([], set()) if table is None else scan_table(table, spec)


def _spec_json(spec: SweepSpec) -> str:
    return dumps_json(asdict(spec), sort_keys=True)


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    backend: str = "serial",
    jobs: int | None = None,
    address: str | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Run (or resume) a sweep into ``out/sweep.csv``; returns that path.

    Everything is checked before the work starts (the spec, ``out`` a writable folder that no
    other run holds, the Ray address); nothing is written until the backend is up. Each chunk's
    rows are appended in one fsynced write; at the end the table is rewritten in (chunk, seed)
    order. A task that fails (twice) is recorded as failed rows (``termination_reason`` ``"task
    failed"``, see :func:`failed_chunks`).

    :param backend: ``"serial"``, ``"joblib"`` (processes on this machine) or ``"ray"``
    :param jobs: workers (joblib processes / local Ray CPUs; default: the CPUs of this machine)
    :param address: with ``"ray"``: an existing cluster (``host:port``); default a local one,
        started with ``include_dashboard=False`` and always shut down. A node of the cluster that
        lacks the project, or runs another version of it, gets this driver's packages shipped
        (:class:`~nsmooth.agents.common.backends.Backend`); one that cannot run them even then stops the sweep
        before any work, named (:class:`~nsmooth.agents.common.backends.RayNodeError`)
    :param resume: keep the complete chunks already in ``sweep.csv`` and run the others (the
        missing, the partly written and the failed ones)
    """
    spec.validate()
    pool = Backend(backend, jobs, address)  # a bad backend name or address fails here
    if pool.address:  # one that does not answer: refused before a folder is made
        check_ray_address(pool.address, pool.connect_timeout)
    out = Path(out)
    _refuse(spec, out, resume)  # read only: nothing made yet
    made = missing_folders(out)
    ensure_writable_dir(out)
    table = out / "sweep.csv"
    with FolderLock(out):
        try:
            kept, done = _prepare(spec, out, resume)  # again, held: another run may have written
            with pool:
                _start_table(spec, out, kept)
                made = []
                _run_chunks(spec, table, pool, done, progress)
            _sorted_table(table)
        finally:
            if made:  # failed before writing anything (e.g. a Ray node that cannot run): no trace
                (out / LOCK_NAME).unlink(missing_ok=True)
                remove_folders(made)
    return table


def _start_table(spec: SweepSpec, out: Path, kept: list[str]) -> None:
    """``spec.json`` and ``sweep.csv`` holding only the header and the kept rows (atomically)."""
    atomic_write_text(out / "spec.json", _spec_json(spec))
    atomic_write_text(out / "sweep.csv", _EOL.join([",".join(COLUMNS), *kept]) + _EOL)


def _run_chunks(
    spec: SweepSpec, table: Path, pool: Backend, done: set[int], progress: Callable[[int, int], None] | None
) -> None:
    chunks = [c for c in spec.chunks() if c[0] not in done]
    finished, total = len(done), len(spec.chunks())
    if progress is not None:
        progress(finished, total)
    for index, rows, error in pool.imap(partial(run_chunk_with_retry, spec), chunks):
        if error is not None:  # the worker itself died (Ray's retries spent, joblib's pool lost)
            rows = _failed_rows(chunks[index], error)
        append_text(table, _csv_text(rows))
        finished += 1
        if progress is not None:
            progress(finished, total)
