"""The Ray side of :mod:`nsmooth.agents.common.backends`: a cluster's address checked before
``ray.init`` (a port, a gRPC answer within a timeout), the project shipped to the nodes that lack
it, and the tasks run as Ray tasks that Ray retries when their worker dies.

An existing cluster's nodes may lack the project, or run another version of it (a task there
would fail with "No module named 'agents'", or compute another table). On connecting,
:func:`ship_if_needed` asks every node with CPUs which code it imports
(:func:`project_fingerprint`, a hash of the three packages' sources); if any node cannot import it
or runs other code, it reconnects with the driver's packages shipped in Ray's ``runtime_env``
(``py_modules``), says so on the ``nsmooth.agents.common.backends`` logger, and checks again: a node
that still cannot run them (a missing dependency) stops the run at the start with
:class:`RayNodeError` naming it. A node that ran the shipped code for the first time compiles the
kernels once (about a minute of CPU; numba's cache does not survive the copy). Where every node
already runs the driver's code nothing is shipped.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import logging
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "RAY_TASK_RETRIES",
    "PROJECT_PACKAGES",
    "NODE_CHECK_SECONDS",
    "RayNodeError",
    "project_fingerprint",
    "node_report",
    "project_runtime_env",
    "parse_address",
    "check_ray_address",
    "error_line",
    "ray_error_line",
    "node_problems",
    "ship_if_needed",
    "ray_imap",
    "start_local_ray",
    "REAPER_POLL_SECONDS",
]

RAY_TASK_RETRIES = 2
"""Ray reruns a task whose worker died this many times before reporting it failed."""
PROJECT_PACKAGES = ("nsmooth.agents", "nsmooth.controllers", "nsmooth_envs")
"""What a task imports (import names): shipped to the nodes of a cluster that lack them."""
NODE_CHECK_SECONDS = 120.0
"""How long every node has to report the code it runs (it may have to start a worker first)."""
REAPER_POLL_SECONDS = 0.5
"""How often the reaper of a local Ray instance (:func:`start_local_ray`) looks at its driver."""
_SOURCE_SUFFIXES = (".py", ".yml")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")  # Ray colours the task's name in its errors
_log = logging.getLogger("nsmooth.agents.common.backends")


class RayNodeError(ConnectionError):
    """A node of the Ray cluster cannot run the project, even with it shipped; ``problems``: what
    was wrong per node before shipping (``ip (id)`` → why)."""

    problems: dict[str, str] = {}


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
        return "", error_line(exc)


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


def error_line(exc: BaseException) -> str:
    """``"Type: the first line of its message"``: how a task's error is reported."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def ray_error_line(exc: BaseException) -> str:
    """:func:`error_line`, but of what a Ray task raised: its text's last line
    (``ModuleNotFoundError: No module named 'agents'``) rather than its first
    (``ray::_guarded() (pid=…, ip=…)``)."""
    if not type(exc).__name__.startswith("RayTaskError"):
        return error_line(exc)
    lines = [line.strip() for line in _ANSI.sub("", str(exc)).splitlines() if line.strip()]
    return lines[-1] if lines else error_line(exc)


def ship_if_needed(ray: Any, address: str) -> dict[str, str]:
    """Reconnect to the cluster at ``address`` with the project in the ``runtime_env`` if a node
    lacks it or runs other code; return what was wrong per node (``{}``: nothing, nothing shipped).

    :raises RayNodeError: a node cannot run the project even shipped to it
    """
    here = project_fingerprint()
    problems = {node: problem for node, problem in node_problems(ray, here).items() if problem}
    if not problems:
        return {}
    _log.warning(
        "shipping the project to the Ray cluster at %s (runtime_env py_modules): %s",
        address,
        "; ".join(f"node {n} {p}" for n, p in problems.items()),
    )
    ray.shutdown()
    ray.init(address=address, include_dashboard=False, log_to_driver=False, runtime_env=project_runtime_env())
    still = {node: problem for node, problem in node_problems(ray, here).items() if problem}
    if still:
        error = RayNodeError(
            "the project cannot run on Ray node(s) even shipped to them: "
            + "; ".join(f"{n}: {p}" for n, p in still.items())
        )
        error.problems = problems
        raise error
    return problems


def ray_imap(ray: Any, call: Callable, fn: Callable, items: list, catch: bool) -> Iterator[tuple]:
    """``call(fn, index, item)`` for every item as a Ray task (rerun up to
    :data:`RAY_TASK_RETRIES` times if its worker dies), yielded as they finish; a task Ray could
    not run comes back as ``(index, None, message)`` with ``catch``, else raises."""
    task = ray.remote(max_retries=RAY_TASK_RETRIES)(call)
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
            yield index, None, ray_error_line(exc)
            continue
        yield result


def node_problems(ray: Any, fingerprint: str) -> dict[str, str]:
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
            theirs, error = "", ray_error_line(exc)
        if error:
            problems[name] = f"cannot import the project ({error})"
        elif theirs != fingerprint:
            problems[name] = f"runs other code (fingerprint {theirs}, the driver's {fingerprint})"
        else:
            problems[name] = ""
    return problems


# The reaper of a local Ray instance, run as `python -c` (it imports nothing of the project): it
# remembers every process started below the driver since it started (Ray's gcs_server, raylet,
# agents and workers), and once the driver is gone (this process reparented) kills those still
# running (the same pid and start time) and exits. Stopped with SIGTERM when the driver shuts Ray
# down itself.
_REAPER = """
import os, sys, time
import psutil
driver, poll = int(sys.argv[1]), float(sys.argv[2])
me, since = psutil.Process(), psutil.Process().create_time() - 1.0
seen = {}
while os.getppid() == driver:
    try:
        for child in psutil.Process(driver).children(recursive=True):
            try:
                started = child.create_time()
            except psutil.Error:
                continue
            if child.pid != me.pid and started >= since:
                seen[child.pid] = started
    except psutil.Error:
        break
    time.sleep(poll)
for pid, started in seen.items():
    try:
        process = psutil.Process(pid)
        if process.create_time() == started:
            process.kill()
    except psutil.Error:
        pass
"""


def start_local_ray(ray: Any, cpus: int) -> subprocess.Popen | None:
    """``ray.init`` of a local instance of ``cpus`` CPUs (no dashboard, the workers' output in
    Ray's logs) that dies with this process: Ray's own fate-sharing leaves its dashboard and
    runtime-env agents running for a minute or more after a driver killed with SIGKILL (they
    report the raylet's death to a GCS that is gone), so a reaper process started first kills,
    within :data:`REAPER_POLL_SECONDS` of the driver's death, every process the instance started.
    Return the reaper (None where ``psutil``, a dependency of Ray, is missing), to be stopped
    (``terminate``) after ``ray.shutdown``."""
    reaper = None
    if importlib.util.find_spec("psutil") is not None:
        reaper = subprocess.Popen(
            [sys.executable, "-c", _REAPER, str(os.getpid()), str(REAPER_POLL_SECONDS)],
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # a Ctrl-C of the driver's terminal is not for it
        )
    try:
        ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
    except BaseException:
        if reaper is not None:
            reaper.terminate()
            reaper.wait()
        raise
    return reaper
