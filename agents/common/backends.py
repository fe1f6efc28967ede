"""Where tasks run: this process (``serial``), processes on this machine (``processes``: the
standard library's, spawned; ``joblib``: loky's, needs the joblib extra) or a Ray cluster
(``ray``: a local one, or an existing one at ``host:port``, by default ``RAY_ADDRESS``'s when
set). Used by ``nsmooth sweep`` (:mod:`nsmooth.agents.sweep.run`), ``nsmooth train --seeds``,
``nsmooth benchmark`` and :mod:`nsmooth.agents.rl.rllib_example`.

A worker process of the ``processes`` and ``joblib`` backends watches its parent (the driver): a
daemon thread started once per worker polls ``os.getppid()`` every
:data:`PARENT_POLL_SECONDS` and ends the worker (``os._exit(1)``) once the driver is gone, so
that a driver killed with SIGKILL leaves no worker running its task on (they used to for minutes).

:class:`Backend` connects on entering (a Ray address is checked first: it must have a port and
answer like a gRPC server within ``connect_timeout`` seconds, so that a wrong address fails in
seconds with a clear message instead of hanging in ``ray.init``) and always shuts a Ray
connection down on leaving. :meth:`Backend.imap` yields ``(index, result, error)`` as tasks
finish; with ``catch=True`` a task that raised, or whose worker died (Ray's
``WorkerCrashedError`` once its retries are spent, joblib's ``TerminatedWorkerError``), comes
back as ``error`` (a one-line message) instead of ending the iteration. :func:`map_backend` is the
plain form: the results, any error raised.

An existing cluster's nodes may lack the project, or run another version of it (a task there
would fail with "No module named 'agents'", or compute another table). On connecting,
:class:`Backend` asks every node with CPUs which code it imports (:func:`project_fingerprint`, a
hash of the three packages' sources); if any node cannot import it or runs other code, it
reconnects with the driver's packages shipped in Ray's ``runtime_env`` (``py_modules``), says so
on the ``nsmooth.agents.common.backends`` logger, and checks again: a node that still cannot run them (a
missing
dependency) stops the run at the start with :class:`RayNodeError` naming it. A node that ran the
shipped code for the first time compiles the kernels once (about a minute of CPU; numba's cache
does not survive the copy). Where every node already runs the driver's code nothing is shipped.
"""

from __future__ import annotations

import hashlib
import importlib
import logging
import multiprocessing
import os
import re
import shutil
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "BACKENDS",
    "Backend",
    "map_backend",
    "parse_address",
    "check_ray_address",
    "RAY_TASK_RETRIES",
    "PROJECT_PACKAGES",
    "RayNodeError",
    "project_fingerprint",
    "node_report",
    "project_runtime_env",
]

BACKENDS = ("serial", "processes", "joblib", "ray")
RAY_TASK_RETRIES = 2
"""Ray reruns a task whose worker died this many times before reporting it failed."""
PROJECT_PACKAGES = ("nsmooth.agents", "nsmooth.controllers", "nsmooth_envs")
"""What a task imports (import names): shipped to the nodes of a cluster that lack them."""
NODE_CHECK_SECONDS = 120.0
"""How long every node has to report the code it runs (it may have to start a worker first)."""
PARENT_POLL_SECONDS = 1.0
"""How often a worker process checks that its driver is still alive."""
_SOURCE_SUFFIXES = (".py", ".yml")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")  # Ray colours the task's name in its errors
_log = logging.getLogger(__name__)


class RayNodeError(ConnectionError):
    """A node of the Ray cluster cannot run the project, even with it shipped."""


def project_fingerprint() -> str:
    """A hash of the sources (``.py``, ``.yml``) of :data:`PROJECT_PACKAGES` as this Python
    imports them: equal on two machines iff they run the same code."""
    digest = hashlib.sha256()
    for name in PROJECT_PACKAGES:
        root = _package_root(name)
        for path in sorted(root.rglob("*")):
            if path.suffix in _SOURCE_SUFFIXES and "__pycache__" not in path.parts and path.is_file():
                digest.update(f"{name}/{path.relative_to(root).as_posix()}\0".encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def node_report(_item: Any = None) -> tuple[str, str]:
    """What a node runs: ``(fingerprint, "")``, or ``("", "Type: message")`` if the project does
    not import there (a task's function: the argument is ignored)."""
    try:
        return project_fingerprint(), ""
    except Exception as exc:
        return "", _message(exc)


def _package_root(name: str) -> Path:
    """The folder a package of :data:`PROJECT_PACKAGES` imports from (``nsmooth.agents`` is a
    namespace package: no ``__file__``)."""
    return Path(next(iter(importlib.import_module(name).__path__)))


def project_runtime_env() -> dict[str, Any]:
    """Ray's ``runtime_env`` that ships :data:`PROJECT_PACKAGES` (this driver's copies) to every
    worker, without the compiled caches: ``nsmooth_envs`` as it is, and ``nsmooth.controllers`` /
    ``nsmooth.agents`` (the repository's ``controllers/`` and ``agents/``) staged under one
    ``nsmooth`` folder, the name a worker imports them by. The stage is one folder per version of
    the sources (``$TMPDIR/nsmooth-ray-<fingerprint>``, as Ray keeps its own session files there),
    built once and renamed into place whole."""
    stage = Path(tempfile.gettempdir()) / f"nsmooth-ray-{project_fingerprint()}"
    if not stage.is_dir():
        build = Path(tempfile.mkdtemp(prefix=f"{stage.name}.", dir=stage.parent))
        for name in PROJECT_PACKAGES:
            if name.startswith("nsmooth."):
                shutil.copytree(
                    _package_root(name),
                    build / "nsmooth" / name.split(".", 1)[1],
                    ignore=shutil.ignore_patterns("__pycache__"),
                )
        try:
            build.rename(stage)
        except OSError:  # another driver staged the same sources first
            shutil.rmtree(build, ignore_errors=True)
    return {
        "py_modules": [str(_package_root("nsmooth_envs")), str(stage / "nsmooth")],
        "excludes": ["__pycache__"],
    }


# The HTTP/2 connection preface and an empty SETTINGS frame: a gRPC server (Ray's GCS, a Ray
# client server) answers with a SETTINGS frame of its own (frame type 4) at once.
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def parse_address(address: str) -> tuple[str, int]:
    """``"host:port"`` or ``"ray://host:port"`` → ``(host, port)``; :class:`ValueError` with a
    clear message if the port is missing or not a number in 1 … 65535."""
    rest = address.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port:
        raise ValueError(f"Ray address {address!r} needs a port: host:port, e.g. 127.0.0.1:6379")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"Ray address {address!r}: the port {port!r} is not a number in 1 ... 65535")
    return host.strip("[]"), int(port)


def check_ray_address(address: str, timeout: float = 5.0) -> None:
    """Fail fast if nothing at ``address`` answers like a Ray cluster: :class:`ValueError` for a
    malformed address, :class:`ConnectionError` if the port is closed or the listener does not
    answer the gRPC handshake within ``timeout`` s. ``"auto"`` is not checked."""
    if address == "auto":
        return
    host, port = parse_address(address)
    try:
        with socket.create_connection((host, port), timeout=timeout) as conn:
            conn.settimeout(timeout)
            conn.sendall(_H2_PREFACE)
            head = b""
            while len(head) < 9:
                part = conn.recv(9 - len(head))
                if not part:
                    break
                head += part
    except TimeoutError:
        raise ConnectionError(
            f"{address!r} accepts connections but gave no Ray (gRPC) answer within "
            f"{timeout:g} s: is this the Ray head's GCS port?"
        ) from None
    except OSError as exc:
        raise ConnectionError(f"cannot reach the Ray cluster at {address!r}: {exc.strerror or exc}") from None
    if len(head) < 9 or head[3] != 4:
        raise ConnectionError(
            f"{address!r} answers, but not as a Ray cluster (no gRPC handshake): "
            "is this the Ray head's GCS port?"
        )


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


def _message(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def _ray_message(exc: BaseException) -> str:
    """:func:`_message`, but of what a Ray task raised: its text's last line (``ModuleNotFoundError:
    No module named 'agents'``) rather than its first (``ray::_guarded() (pid=…, ip=…)``)."""
    if not type(exc).__name__.startswith("RayTaskError"):
        return _message(exc)
    lines = [line.strip() for line in _ANSI.sub("", str(exc)).splitlines() if line.strip()]
    return lines[-1] if lines else _message(exc)


class Backend:
    """``with Backend("ray", jobs=4) as b: for index, result, error in b.imap(fn, items): ...``

    :param name: ``"serial"``, ``"processes"`` (spawned processes here, standard library),
        ``"joblib"`` (loky's processes here) or ``"ray"``
    :param jobs: workers (processes, CPUs of a local Ray; default: this machine's CPUs)
    :param address: with ``"ray"``: an existing cluster (``host:port``, ``ray://host:port`` or
        ``auto``), whose nodes get the project shipped if one lacks it (module docstring);
        default the environment's ``RAY_ADDRESS`` if set, else a local one, started with
        ``include_dashboard=False``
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
        self.shipped = False
        """Whether the project was shipped to the cluster (``runtime_env``): some node lacked it."""
        self.node_problems: dict[str, str] = {}
        """Node (``ip (id)``) → why the project had to be shipped to it, from the check on connecting."""

    def __enter__(self) -> Backend:
        if self.name != "ray":
            return self
        if self.address:
            check_ray_address(self.address, self.connect_timeout)
        import ray

        if not self.address:
            ray.init(num_cpus=self.jobs, include_dashboard=False, log_to_driver=False)
            self._ray = ray
            return self
        ray.init(address=self.address, include_dashboard=False, log_to_driver=False)
        self._ray = ray
        try:
            self._ship_if_needed(ray)
        except BaseException:
            self.__exit__()
            raise
        return self

    def _ship_if_needed(self, ray: Any) -> None:
        """Reconnect with the project in the ``runtime_env`` if a node lacks it or runs other code;
        :class:`RayNodeError` if a node cannot run it even then."""
        here = project_fingerprint()
        self.node_problems = {node: problem for node, problem in _node_problems(ray, here).items() if problem}
        if not self.node_problems:
            return
        _log.warning(
            "shipping the project to the Ray cluster at %s (runtime_env py_modules): %s",
            self.address,
            "; ".join(f"node {n} {p}" for n, p in self.node_problems.items()),
        )
        ray.shutdown()
        ray.init(
            address=self.address,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env=project_runtime_env(),
        )
        self.shipped = True
        still = {node: problem for node, problem in _node_problems(ray, here).items() if problem}
        if still:
            raise RayNodeError(
                "the project cannot run on Ray node(s) even shipped to them: "
                + "; ".join(f"{n}: {p}" for n, p in still.items())
            )

    def __exit__(self, *exc: object) -> None:
        if self._ray is not None:
            self._ray.shutdown()  # always, also on error or Ctrl-C
            self._ray = None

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
            yield from self._ray_imap(fn, items, catch)

    def _processes(self, fn: Callable, items: list, catch: bool) -> Iterator[Outcome]:
        """A :class:`~concurrent.futures.ProcessPoolExecutor` of spawned workers (fork is unsafe
        once numba's threads ran), each watching this process (:func:`watch_parent`); a worker
        that died breaks the pool: its task and the ones not done fail with ``BrokenProcessPool``.
        Leaving early (an error raised, the iteration closed) cancels the tasks not started."""
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        if not items:
            return
        call = _guarded if catch else _indexed
        pool = ProcessPoolExecutor(
            max_workers=min(self.jobs, len(items)),
            mp_context=multiprocessing.get_context("spawn"),
            initializer=watch_parent,
            initargs=(os.getpid(),),
        )
        try:
            pending = {pool.submit(call, fn, k, item): k for k, item in enumerate(items)}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    index = pending.pop(future)
                    try:
                        yield future.result()
                    except Exception as exc:  # a worker died (BrokenProcessPool), or unpicklable
                        if not catch:
                            raise
                        yield index, None, _message(exc)
        finally:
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
                yield k, None, _message(exc)

    def _ray_imap(self, fn: Callable, items: list, catch: bool) -> Iterator[Outcome]:
        ray = self._ray
        task = ray.remote(max_retries=RAY_TASK_RETRIES)(_guarded if catch else _indexed)
        refs = {task.remote(fn, k, item): k for k, item in enumerate(items)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            index = refs[done[0]]
            try:
                result = ray.get(done[0])
            except ray.exceptions.RayError as exc:
                if not catch:
                    raise
                yield index, None, _ray_message(exc)
                continue
            yield result


def _node_problems(ray: Any, fingerprint: str) -> dict[str, str]:
    """Every live node with CPUs → "" if it runs the code whose fingerprint is ``fingerprint``,
    else what is wrong (its import error, other code, no answer within
    :data:`NODE_CHECK_SECONDS`)."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    task = ray.remote(num_cpus=0, max_retries=0)(node_report)
    refs = {}
    for node in ray.nodes():
        if node.get("Alive") and node.get("Resources", {}).get("CPU", 0) > 0:
            name = f"{node['NodeManagerAddress']} ({node['NodeID'][:8]})"
            strategy = NodeAffinitySchedulingStrategy(node["NodeID"], soft=False)
            refs[name] = task.options(scheduling_strategy=strategy).remote()
    if not refs:  # no node with CPUs yet (an autoscaler adds them): nothing to check
        return {}
    ready, _ = ray.wait(list(refs.values()), num_returns=len(refs), timeout=NODE_CHECK_SECONDS)
    problems = {}
    for name, ref in refs.items():
        if ref not in ready:
            problems[name] = f"gave no answer within {NODE_CHECK_SECONDS:g} s"
            continue
        try:
            theirs, error = ray.get(ref)
        except ray.exceptions.RayError as exc:  # the task itself did not unpickle there
            theirs, error = "", _ray_message(exc)
        if error:
            problems[name] = f"cannot import the project ({error})"
        elif theirs != fingerprint:
            problems[name] = f"runs other code (fingerprint {theirs}, the driver's {fingerprint})"
        else:
            problems[name] = ""
    return problems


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
