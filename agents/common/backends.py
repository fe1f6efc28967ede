"""Where tasks run: this process (``serial``), processes on this machine (``processes``: the
standard library's, spawned; ``joblib``: loky's, needs the joblib extra) or a Ray cluster
(``ray``: a local one, or an existing one at ``host:port``, by default ``RAY_ADDRESS``'s when
set). Every piece of parallel work of the package runs on it: ``nsmooth benchmark`` (its
plants), ``nsmooth compare`` (its plants, :mod:`nsmooth.agents.compare.jobs`), ``nsmooth sweep``
(:mod:`nsmooth.agents.sweep.run`), ``nsmooth train --seeds``, the RL recipe
(:mod:`nsmooth.agents.rl.recipe`) and :mod:`nsmooth.agents.rl.rllib_example`.

A worker process of the ``processes`` and ``joblib`` backends watches its parent (the driver): a
daemon thread started once per worker polls ``os.getppid()`` every
:data:`PARENT_POLL_SECONDS` and ends the worker (``os._exit(1)``) once the driver is gone, so
that a driver killed with SIGKILL leaves no worker running its task on (they used to for minutes).
A local Ray instance's processes die with their driver too
(:func:`~nsmooth.agents.common.backends_ray.start_local_ray`).

:class:`Backend` connects on entering (a Ray address is checked first: it must have a port and
answer like a gRPC server within ``connect_timeout`` seconds, so that a wrong address fails in
seconds with a clear message instead of hanging in ``ray.init``; an existing cluster's nodes that
lack the project get it shipped, :mod:`nsmooth.agents.common.backends_ray`) and always shuts a Ray
connection down on leaving. Inside ``with`` its workers are kept between calls: the ``processes``
backend keeps one pool (joblib's loky and Ray keep theirs anyway), so a first ``imap`` that
compiles the kernels leaves them loaded for the next one (how ``nsmooth compare`` splits the
compilation). :meth:`Backend.imap` yields ``(index, result, error)`` as tasks finish; with
``catch=True`` a task that raised, or whose worker died (Ray's ``WorkerCrashedError`` once its
retries are spent, joblib's ``TerminatedWorkerError``, the standard library's
``BrokenProcessPool``), comes back as ``error`` (a one-line message) instead of ending the
iteration. :func:`map_backend` is the plain form: the results, any error raised.
"""

from __future__ import annotations

import importlib.util
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from nsmooth.agents.common.backends_ray import (
    NODE_CHECK_SECONDS,
    PROJECT_PACKAGES,
    RAY_TASK_RETRIES,
    RayNodeError,
    check_ray_address,
    error_line,
    node_report,
    parse_address,
    project_fingerprint,
    project_runtime_env,
    ray_imap,
    ship_if_needed,
    start_local_ray,
)

__all__ = [
    "BACKENDS",
    "Backend",
    "backend_for",
    "map_backend",
    "parse_address",
    "check_ray_address",
    "RAY_TASK_RETRIES",
    "NODE_CHECK_SECONDS",
    "PROJECT_PACKAGES",
    "RayNodeError",
    "project_fingerprint",
    "node_report",
    "project_runtime_env",
    "start_local_ray",
    "watch_parent",
]

BACKENDS = ("serial", "processes", "joblib", "ray")
PARENT_POLL_SECONDS = 1.0
"""How often a worker process checks that its driver is still alive."""


Outcome = tuple[int, Any, "str | None"]
"""``(index of the item, result or None, error message or None)``."""


_watched_parent: int | None = None  # the driver this worker process watches (None: none yet)
_watch_guard = threading.Lock()


def watch_parent(parent: int) -> None:
    """End this process (``os._exit(1)``) within :data:`PARENT_POLL_SECONDS` once ``parent`` is
    no longer its parent (it died: this process was reparented). Idempotent: one daemon thread per
    process, watching the first ``parent`` given; nothing if ``parent`` is not this process's parent
    (the task runs in the driver itself, or further away)."""
    global _watched_parent
    with _watch_guard:
        if _watched_parent is not None or os.getppid() != parent:
            return
        _watched_parent = parent

    def poll() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_SECONDS)
        os._exit(1)

    threading.Thread(target=poll, name="nsmooth-watch-parent", daemon=True).start()


def _watched(parent: int, call: Callable, fn: Callable, index: int, item: Any) -> Outcome:
    """``call(fn, index, item)`` in a worker process that watches ``parent``
    (:func:`watch_parent`)."""
    watch_parent(parent)
    return call(fn, index, item)


def _indexed(fn: Callable, index: int, item: Any) -> tuple[int, Any, None]:
    return index, fn(item), None


def _guarded(fn: Callable, index: int, item: Any) -> tuple[int, Any, str | None]:
    """``(index, fn(item), None)``, or ``(index, None, "Type: message")`` if it raised."""
    try:
        return index, fn(item), None
    except Exception as exc:
        return index, None, f"{type(exc).__name__}: {exc}"


class Backend:
    """``with Backend("ray", jobs=4) as b: for index, result, error in b.imap(fn, items): ...``

    :param name: ``"serial"``, ``"processes"`` (spawned processes here, standard library),
        ``"joblib"`` (loky's processes here) or ``"ray"``
    :param jobs: workers (processes, CPUs of a local Ray; default: this machine's CPUs)
    :param address: with ``"ray"``: an existing cluster (``host:port``, ``ray://host:port`` or
        ``auto``), whose nodes get the project shipped if one lacks it
        (:mod:`~nsmooth.agents.common.backends_ray`); default the environment's ``RAY_ADDRESS``
        if set, else a local one (:func:`~nsmooth.agents.common.backends_ray.start_local_ray`)
    :param connect_timeout: seconds a Ray address has to answer
    """

    def __init__(
        self,
        name: str = "serial",
        jobs: int | None = None,
        address: str | None = None,
        connect_timeout: float = 5.0,
    ) -> None:
        if name not in BACKENDS:
            raise ValueError(f"unknown backend {name!r}; available: {', '.join(BACKENDS)}")
        if jobs is not None and jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        if address and name != "ray":
            raise ValueError("an address is for the ray backend only")
        if name == "ray" and not address:  # what a bare ray.init() would join (it refuses num_cpus there)
            from_env = os.environ.get("RAY_ADDRESS", "")
            address = from_env if from_env not in ("", "local") else None  # Ray's "local": start one
        if address and address != "auto":
            parse_address(address)  # a malformed address fails here, before any work
        self.name, self.address, self.connect_timeout = name, address, connect_timeout
        self.jobs = jobs or len(os.sched_getaffinity(0))
        self._ray: Any = None
        self._reaper: Any = None  # what kills a local Ray instance if this process is killed
        self._pool: Any = None  # the processes backend's pool, kept inside ``with``
        self._entered = False
        self.shipped = False
        """Whether the project was shipped to the cluster (``runtime_env``): some node lacked it."""
        self.node_problems: dict[str, str] = {}
        """Node (``ip (id)``) → why the project had to be shipped to it, from the check on connecting."""

    @property
    def parallel(self) -> bool:
        """Whether tasks may run at the same time (not ``serial``, and more than one job or a
        cluster)."""
        return self.name != "serial" and (self.jobs > 1 or self.address is not None)

    def __enter__(self) -> Backend:
        self._entered = True
        if self.name != "ray":
            return self
        if self.address:
            check_ray_address(self.address, self.connect_timeout)
        import ray

        if not self.address:
            self._reaper = start_local_ray(ray, self.jobs)
            self._ray = ray
            return self
        ray.init(address=self.address, include_dashboard=False, log_to_driver=False)
        self._ray = ray
        try:
            self.node_problems = ship_if_needed(ray, self.address)
        except RayNodeError as exc:
            self.shipped, self.node_problems = True, exc.problems
            self.__exit__()
            raise
        except BaseException:
            self.__exit__()
            raise
        self.shipped = bool(self.node_problems)
        return self

    def __exit__(self, *exc: object) -> None:
        self._entered = False
        if self._pool is not None:
            pool, self._pool = self._pool, None
            pool.shutdown(wait=True, cancel_futures=True)
        if self._ray is not None:
            self._ray.shutdown()  # always, also on error or Ctrl-C
            self._ray = None
        if self._reaper is not None:  # Ray shut down its processes itself
            self._reaper.terminate()
            self._reaper.wait()
            self._reaper = None

    def imap(self, fn: Callable[[Any], Any], items: list, catch: bool = True) -> Iterator[Outcome]:
        """``(index, fn(items[index]), error)`` for every item as it finishes (processes, joblib
        and Ray: in any order). ``fn`` must be picklable (a module-level function, a ``functools.partial`` of
        one; Ray also takes closures). ``catch=False``: errors are raised, ``error`` is None."""
        if self.name == "serial":
            for index, item in enumerate(items):
                yield _guarded(fn, index, item) if catch else (index, fn(item), None)
        elif self.name == "processes":
            yield from self._processes(fn, items, catch)
        elif self.name == "joblib":
            yield from self._joblib(fn, items, catch)
        else:
            if self._ray is None:
                raise RuntimeError("use the Ray backend inside `with Backend(...)`")
            yield from ray_imap(self._ray, _guarded if catch else _indexed, fn, items, catch)

    def _process_pool(self, tasks: int) -> tuple[Any, bool]:
        """The pool of spawned workers (fork is unsafe once numba's threads ran), each watching
        this process (:func:`watch_parent`), and whether it is this call's own: inside ``with``
        one pool of ``jobs`` workers (started as tasks need them) serves every call, outside a
        pool of at most ``tasks`` workers is made and shut down per call."""
        from concurrent.futures import ProcessPoolExecutor

        if self._pool is not None:
            return self._pool, False
        pool = ProcessPoolExecutor(
            max_workers=self.jobs if self._entered else min(self.jobs, tasks),
            mp_context=multiprocessing.get_context("spawn"),
            initializer=watch_parent,
            initargs=(os.getpid(),),
        )
        if self._entered:
            self._pool = pool
        return pool, not self._entered

    def _processes(self, fn: Callable, items: list, catch: bool) -> Iterator[Outcome]:
        """The tasks on :meth:`_process_pool`; a worker that died breaks the pool: its task and
        the ones not done fail with ``BrokenProcessPool`` (the next call gets a new pool).
        Leaving early (an error raised, the iteration closed) cancels the tasks not started."""
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        if not items:
            return
        call = _guarded if catch else _indexed
        pool, own = self._process_pool(len(items))
        pending: dict[Any, int] = {}
        try:
            pending = {pool.submit(call, fn, k, item): k for k, item in enumerate(items)}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    index = pending.pop(future)
                    try:
                        yield future.result()
                    except Exception as exc:  # a worker died (BrokenProcessPool), or unpicklable
                        if isinstance(exc, BrokenProcessPool) and pool is self._pool:
                            self._pool = None  # broken for good: the next call makes a new one
                        if not catch:
                            raise
                        yield index, None, error_line(exc)
        finally:
            for future in pending:
                future.cancel()
            if own or self._pool is not pool:
                pool.shutdown(wait=True, cancel_futures=True)

    def _joblib(self, fn: Callable, items: list, catch: bool) -> Iterator[Outcome]:
        from joblib import Parallel, delayed

        parallel = Parallel(n_jobs=self.jobs, return_as="generator_unordered")
        call = _guarded if catch else _indexed
        tasks = (delayed(_watched)(os.getpid(), call, fn, k, item) for k, item in enumerate(items))
        if not catch:
            yield from parallel(tasks)
            return
        left = set(range(len(items)))
        try:
            for out in parallel(tasks):
                left.discard(out[0])
                yield out
        except Exception as exc:  # a worker process died: its pool is gone, the rest are lost
            for k in sorted(left):
                yield k, None, error_line(exc)


def backend_for(name: str | None, jobs: int | None, address: str | None, tasks: int) -> Backend:
    """The backend a command's ``--backend``, ``--jobs`` and ``--address`` name for ``tasks``
    tasks: by default ``processes`` (one spawned process per task, at most one per CPU), or
    ``serial`` for one task or one CPU; a local backend gets at most ``tasks`` workers.

    :raises ValueError: ``jobs`` < 1, an address without ``ray``, a backend whose package is not
        installed
    """
    if jobs is not None and jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    from nsmooth.agents.common.output import cpu_count

    cpus = cpu_count()  # (os.sched_getaffinity: Linux only)
    workers = jobs if jobs is not None else min(tasks, cpus)
    name = name or ("processes" if workers > 1 and tasks > 1 else "serial")
    if name in ("joblib", "ray") and importlib.util.find_spec(name) is None:
        raise ValueError(f"--backend {name} needs {name} installed (pip install -e '.[{name}]')")
    if address and name != "ray":
        raise ValueError(f"--address is for --backend ray only, not {name}")
    return Backend(name, jobs=max(1, min(workers, tasks)) if name != "ray" else workers, address=address)


def map_backend(
    fn: Callable[[Any], Any],
    items: list,
    backend: str = "serial",
    jobs: int | None = None,
    address: str | None = None,
) -> Iterator[Any]:
    """``fn(item)`` for every item on a backend, yielded as they finish (processes, joblib and
    Ray: in any order); the first error is raised. ``fn`` must be picklable (a module-level
    function or a ``functools.partial`` of one).

    :param backend: ``"serial"``, ``"processes"`` or ``"joblib"`` (processes here) or ``"ray"``
        (a local cluster of ``jobs`` CPUs, started with ``include_dashboard=False`` and always
        shut down, or the cluster at ``address``)
    """
    with Backend(backend, jobs, address) as pool:
        for _index, result, _error in pool.imap(fn, items, catch=False):
            yield result
