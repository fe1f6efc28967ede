"""One place that decides how the physics is compiled and run in parallel.

The physics functions are plain arithmetic; decorated with :func:`jit_inline` they become numba
dispatchers that run compiled on numpy arrays *and* are inlined into the per-row kernels, so one
source serves the batched API, the single env and the vector env. ``NUMBA_DISABLE_JIT=1`` runs
the same source interpreted (slow, for debugging), and ``f.py_func`` is the interpreted original.

Large batches run the same serial kernel on disjoint row ranges in a few threads (the kernels
release the GIL). One compiled kernel serves every batch size, so a row's result does not depend
on how the batch was split (bitwise). The threads are numba's own (``parallel=True``, a
:func:`jit_threads` wrapper that calls the serial kernel once per range) when its threading layer
is OpenMP or TBB: their workers spin briefly between calls, and handing a range to them costs
about 6 µs here, where waking a sleeping Python pool thread costs about 115 µs (a 2-vCPU VM,
benchmarks/env_throughput.py). Otherwise (numba's own ``workqueue`` layer, which is slower still
and not thread-safe, or a child forked from a process that had started numba's threads: GNU
OpenMP is not fork-safe) a Python thread pool runs the ranges.
"""

from __future__ import annotations

import functools
import os
import tempfile
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from numba.misc.appdirs import AppDirs

__all__ = [
    "jit",
    "jit_inline",
    "jit_threads",
    "run_rows",
    "splits",
    "num_threads",
    "cache_location",
    "caching",
    "PARALLEL_MIN_BATCH",
]

# Below this batch size a thread hand-off costs more than it saves.
PARALLEL_MIN_BATCH = 256


def _writable(path: str) -> bool:
    """Whether numba could cache into ``path`` (its own test: make it, write a file in it)."""
    try:
        os.makedirs(path, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
        return True
    except OSError:
        return False


def cache_location(in_tree: str, user_wide: str, fallback: str) -> tuple[bool, str | None]:
    """Where the compiled kernels are cached: ``(cache, directory to give numba or None)``.

    numba caches next to the sources (``in_tree``), else in the user's cache (``user_wide``), and
    raises "cannot cache function" when neither is writable (a read-only install without a
    writable home). Then ``fallback`` (a per-user temporary directory) serves, and where nothing
    is writable the kernels are compiled in every process (``cache`` False), with a one-line
    warning either way. ``NUMBA_CACHE_DIR`` set by the user always wins.
    """
    if numba.config.CACHE_DIR or _writable(in_tree) or _writable(user_wide):
        return True, None
    if _writable(fallback):
        warnings.warn(
            f"nsmooth_envs: no writable numba cache next to the package or in the home; caching "
            f"compiled kernels in {fallback} (set NUMBA_CACHE_DIR to choose)",
            stacklevel=2,
        )
        return True, fallback
    warnings.warn(
        "nsmooth_envs: no writable directory for numba's cache; the kernels are compiled in "
        "every process (set NUMBA_CACHE_DIR to a writable directory)",
        stacklevel=2,
    )
    return False, None


_CACHE, _cache_dir = cache_location(
    os.path.join(os.path.dirname(os.path.abspath(__file__)), "__pycache__"),
    AppDirs(appname="numba", appauthor=False).user_cache_dir,
    os.path.join(tempfile.gettempdir(), f"nsmooth-numba-{os.getuid() if hasattr(os, 'getuid') else 0}"),
)
if _cache_dir is not None:
    numba.config.CACHE_DIR = _cache_dir  # read when a function is decorated: before any is


def caching() -> bool:
    """Whether numba caches the compiled kernels on disk here (so that another process loads
    what this one compiled)."""
    return _CACHE


def jit(fn):
    """Compile ``fn`` with numba: nopython, GIL released, cached on disk (new processes and
    async-vector-env workers load it instead of compiling), numpy's error model (a float
    division by zero gives inf or NaN, as in numpy, instead of a check that raises: such a
    branch in a loop body keeps the loop from vectorizing)."""
    return numba.njit(cache=_CACHE, nogil=True, error_model="numpy")(fn)


def jit_inline(fn):
    """:func:`jit`, and inlined into compiled callers at numba-IR level.

    For the small functions the step kernels call per row (physics, funnel, reference): a call
    boundary costs reference counting on every array argument, and inlining halves the
    4096-env step (benchmarks/env_throughput.py). They stay callable from Python on arrays.

    Not for the large stages a kernel calls once per block of lanes (the step, its finish, the
    observation, RK4: plain :func:`jit`, compiled once each and shared by the kernels that call
    them): numba's IR inliner deep-copies the callee block by block, each copy taking the
    callee's whole variable scope along, so inlining a callee that has itself inlined much costs
    time quadratic in its size; inlined, those four made 64 s of the 75 s the step kernel took to
    compile, and a call per block of 64 lanes costs nothing measurable.
    """
    return numba.njit(cache=_CACHE, nogil=True, error_model="numpy", inline="always")(fn)


def jit_threads(fn):
    """:func:`jit` with ``parallel=True``, for the one wrapper per row kernel that
    :func:`run_rows` hands a split batch to: ``fn(edges, *args)`` calls the serial kernel on rows
    ``[edges[t], edges[t + 1])`` for each ``t`` in a ``numba.prange`` and returns the kernels'
    results, an int64 array (the kernel itself stays serial: the same compiled code for every
    batch size).

    Why one wrapper per kernel (``kernel.step_threads``, ``integrate._integrate_threads``,
    ``nsmooth.controllers.dsc.kernel.dsc_threads``, six lines each) and not one shared wrapper taking the
    kernel as an argument: numba keys a compiled function's cache on its argument types, and a
    jitted function passed as an argument is typed by its dispatcher object, new in every process.
    A shared ``threads(fn, edges, *args)`` had 0 cache hits across processes (misses only, two
    runs of the same script) and recompiled the whole kernel it calls, 5.5 s, at every start. A
    closure made by a factory cannot be cached at all."""
    return numba.njit(cache=_CACHE, nogil=True, error_model="numpy", parallel=True)(fn)


def num_threads() -> int:
    """Threads for large batches: ``NSMOOTH_NUM_THREADS`` or the CPUs this process may use."""
    env = os.environ.get("NSMOOTH_NUM_THREADS")
    if env:
        return max(1, int(env))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


_pool: ThreadPoolExecutor | None = None
_pool_pid = -1
_pool_lock = threading.Lock()


def _executor(workers: int) -> ThreadPoolExecutor:
    """A process-wide pool, made anew after a fork (a forked child has no pool threads)."""
    global _pool, _pool_pid
    with _pool_lock:
        if _pool is None or _pool_pid != os.getpid() or _pool._max_workers != workers:
            _pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="nsmooth")
            _pool_pid = os.getpid()
        return _pool


def _workers(n: int) -> int:
    """Row ranges :func:`run_rows` splits ``n`` rows into: one per thread, ≥ 128 rows each."""
    if n < PARALLEL_MIN_BATCH:
        return 1
    return min(num_threads(), n // (PARALLEL_MIN_BATCH // 2))


def splits(n: int) -> bool:
    """Whether :func:`run_rows` splits a batch of ``n`` rows across threads."""
    return _workers(n) > 1


# numba's threading layer, once known: whether it spins (omp, tbb) and this process may use it
_layer_lock = threading.Lock()
_layer_fast: bool | None = None


def _after_fork_in_child() -> None:
    """A forked child must not enter numba's threads if its parent had started them: GNU
    OpenMP is not fork-safe (numba ends such a child with SIGTERM), so the child uses the pool
    (whatever the layer: which one the parent had is not worth the risk). The locks are made
    anew: another thread of the parent may have held one at the fork."""
    global _layer_fast, _layer_lock, _pool_lock
    from numba.np.ufunc import parallel

    _layer_lock, _pool_lock = threading.Lock(), threading.Lock()
    if getattr(parallel, "_is_initialized", True):
        _layer_fast = False


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


def _numba_threads(threaded, edges: np.ndarray, args: tuple) -> np.ndarray | None:
    """``threaded(edges, *args)`` if numba's threading layer is a fast one that this process may
    use, else None (nothing ran). The first call probes the layer, under a lock: ``workqueue``
    must not be entered from two threads at once."""
    global _layer_fast
    if _layer_fast is False:
        return None
    if _layer_fast is None:
        with _layer_lock:
            if _layer_fast is None:
                out = threaded(edges, *args)
                try:
                    _layer_fast = numba.threading_layer() in ("omp", "tbb")
                except ValueError:  # no layer started (nothing ran in parallel)
                    _layer_fast = False
                return out
        if not _layer_fast:  # another thread probed while this one waited for the lock
            return None
    return threaded(edges, *args)


@functools.lru_cache(maxsize=64)
def _edges(n: int, workers: int) -> np.ndarray:
    """Row ranges of ``n`` rows for ``workers`` threads (read-only; made once, 4 µs each)."""
    edges = np.linspace(0, n, workers + 1).astype(np.int64)
    edges.flags.writeable = False
    return edges


def run_rows(kernel, n: int, *args, threaded=None) -> list:
    """``kernel(lo, hi, *args)`` over rows ``[0, n)``: inline for small ``n``, else split
    into one contiguous range per thread. Returns the kernels' results in row order.

    :param threaded: the kernel's :func:`jit_threads` wrapper (kernels then return an int); the
        ranges run on numba's threads when they are fast here, else on a Python thread pool
    """
    workers = _workers(n)
    if workers <= 1:
        return [kernel(0, n, *args)]
    edges = _edges(n, workers)
    if threaded is not None:
        out = _numba_threads(threaded, edges, args)
        if out is not None:
            return out.tolist()
    pool = _executor(workers - 1)
    ranges = list(zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True))
    # the calling thread runs the last range itself (the kernels release the GIL): one
    # hand-off fewer per call
    futures = [pool.submit(kernel, lo, hi, *args) for lo, hi in ranges[:-1]]
    last = kernel(ranges[-1][0], ranges[-1][1], *args)
    return [f.result() for f in futures] + [last]
