"""Where tasks run: this process (``serial``), processes on this machine (``joblib``) or a Ray
cluster (``ray``: a local one, or an existing one at ``host:port``). Used by ``nsmooth sweep``
(:mod:`agents.sweep`) and ``nsmooth train --seeds``.

:class:`Backend` connects on entering (a Ray address is checked first: it must have a port and
answer like a gRPC server within ``connect_timeout`` seconds, so that a wrong address fails in
seconds with a clear message instead of hanging in ``ray.init``) and always shuts a Ray
connection down on leaving. :meth:`Backend.imap` yields ``(index, result, error)`` as tasks
finish; with ``catch=True`` a task that raised, or whose worker died (Ray's
``WorkerCrashedError`` once its retries are spent, joblib's ``TerminatedWorkerError``), comes
back as ``error`` (a one-line message) instead of ending the iteration. :func:`map_backend` is the
plain form: the results, any error raised.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["BACKENDS", "Backend", "map_backend", "parse_address", "check_ray_address", "RAY_TASK_RETRIES"]

BACKENDS = ("serial", "joblib", "ray")
RAY_TASK_RETRIES = 2
"""Ray reruns a task whose worker died this many times before reporting it failed."""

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
        raise ConnectionError(f"{address!r} accepts connections but gave no Ray (gRPC) answer within "
                              f"{timeout:g} s: is this the Ray head's GCS port?") from None
    except OSError as exc:
        raise ConnectionError(f"cannot reach the Ray cluster at {address!r}: {exc.strerror or exc}") from None
    if len(head) < 9 or head[3] != 4:
        raise ConnectionError(f"{address!r} answers, but not as a Ray cluster (no gRPC handshake): "
                              "is this the Ray head's GCS port?")


Outcome = tuple[int, Any, "str | None"]
"""``(index of the item, result or None, error message or None)``."""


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


class Backend:
    """``with Backend("ray", jobs=4) as b: for index, result, error in b.imap(fn, items): ...``

    :param name: ``"serial"``, ``"joblib"`` (processes here) or ``"ray"``
    :param jobs: workers (joblib processes, CPUs of a local Ray; default: this machine's CPUs)
    :param address: with ``"ray"``: an existing cluster (``host:port``, ``ray://host:port`` or
        ``auto``); default a local one, started with ``include_dashboard=False``
    :param connect_timeout: seconds a Ray address has to answer
    """

    def __init__(self, name: str = "serial", jobs: int | None = None, address: str | None = None,
                 connect_timeout: float = 5.0) -> None:
        if name not in BACKENDS:
            raise ValueError(f"unknown backend {name!r}; available: {', '.join(BACKENDS)}")
        if jobs is not None and jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        if address and name != "ray":
            raise ValueError("an address is for the ray backend only")
        if address and address != "auto":
            parse_address(address)  # a malformed address fails here, before any work
        self.name, self.address, self.connect_timeout = name, address, connect_timeout
        self.jobs = jobs or len(os.sched_getaffinity(0))
        self._ray: Any = None

    def __enter__(self) -> Backend:
        if self.name == "ray":
            if self.address:
                check_ray_address(self.address, self.connect_timeout)
            import ray

            if self.address:
                ray.init(address=self.address, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(num_cpus=self.jobs, include_dashboard=False, log_to_driver=False)
            self._ray = ray
        return self

    def __exit__(self, *exc: object) -> None:
        if self._ray is not None:
            self._ray.shutdown()  # always, also on error or Ctrl-C
            self._ray = None

    def imap(self, fn: Callable[[Any], Any], items: list, catch: bool = True) -> Iterator[Outcome]:
        """``(index, fn(items[index]), error)`` for every item as it finishes (joblib and Ray: in
        any order). ``fn`` must be picklable (a module-level function, a ``functools.partial`` of
        one; Ray also takes closures). ``catch=False``: errors are raised, ``error`` is None."""
        if self.name == "serial":
            for index, item in enumerate(items):
                yield _guarded(fn, index, item) if catch else (index, fn(item), None)
        elif self.name == "joblib":
            yield from self._joblib(fn, items, catch)
        else:
            if self._ray is None:
                raise RuntimeError("use the Ray backend inside `with Backend(...)`")
            yield from self._ray_imap(fn, items, catch)

    def _joblib(self, fn: Callable, items: list, catch: bool) -> Iterator[Outcome]:
        from joblib import Parallel, delayed

        parallel = Parallel(n_jobs=self.jobs, return_as="generator_unordered")
        call = _guarded if catch else _indexed
        if not catch:
            yield from parallel(delayed(call)(fn, k, item) for k, item in enumerate(items))
            return
        left = set(range(len(items)))
        try:
            for out in parallel(delayed(call)(fn, k, item) for k, item in enumerate(items)):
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
                yield index, None, _message(exc)
                continue
            yield result


def map_backend(fn: Callable[[Any], Any], items: list, backend: str = "serial", jobs: int | None = None,
                address: str | None = None) -> Iterator[Any]:
    """``fn(item)`` for every item on a backend, yielded as they finish (joblib and Ray: in any
    order); the first error is raised. ``fn`` must be picklable (a module-level function or a
    ``functools.partial`` of one).

    :param backend: ``"serial"``, ``"joblib"`` (processes here) or ``"ray"`` (a local cluster of
        ``jobs`` CPUs, started with ``include_dashboard=False`` and always shut down, or the
        cluster at ``address``)
    """
    with Backend(backend, jobs, address) as pool:
        for _index, result, _error in pool.imap(fn, items, catch=False):
            yield result
