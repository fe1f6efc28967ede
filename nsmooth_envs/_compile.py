"""One place that decides how the physics is compiled and run in parallel.

The physics functions are plain arithmetic; decorated with :func:`jit_inline` they become numba
dispatchers that run compiled on numpy arrays *and* are inlined into the per-row kernels, so one
source serves the batched API, the single env and the vector env. ``NUMBA_DISABLE_JIT=1`` runs
the same source interpreted (slow, for debugging), and ``f.py_func`` is the interpreted original.

Large batches run the same serial kernel on disjoint row ranges in a few threads (the kernels
release the GIL). One compiled kernel serves every batch size, so a row's result does not depend
on how the batch was split (bitwise), and there is no second, parallel build to compile.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

__all__ = ["jit", "jit_inline", "run_rows", "splits", "num_threads", "PARALLEL_MIN_BATCH"]

# Below this batch size a thread hand-off costs more than it saves.
PARALLEL_MIN_BATCH = 256


def jit(fn):
    """Compile ``fn`` with numba: nopython, GIL released, cached on disk (new processes and
    async-vector-env workers load it instead of compiling), numpy's error model (a float
    division by zero gives inf or NaN, as in numpy, instead of a check that raises: such a
    branch in a loop body keeps the loop from vectorizing)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


def jit_inline(fn):
    """:func:`jit`, and inlined into compiled callers at numba-IR level.

    For the small functions the step kernels call per row (physics, funnel, reference): a call
    boundary costs reference counting on every array argument, and inlining halves the
    4096-env step (benchmarks/env_throughput.py). They stay callable from Python on arrays.
    """
    return numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")(fn)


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


def splits(n: int) -> bool:
    """Whether :func:`run_rows` splits a batch of ``n`` rows across threads."""
    return n >= PARALLEL_MIN_BATCH and min(num_threads(), n // (PARALLEL_MIN_BATCH // 2)) > 1


def run_rows(kernel, n: int, *args) -> list:
    """``kernel(lo, hi, *args)`` over rows ``[0, n)``: inline for small ``n``, else split
    into one contiguous range per thread. Returns the kernels' results in row order."""
    if not splits(n):
        return [kernel(0, n, *args)]
    workers = min(num_threads(), n // (PARALLEL_MIN_BATCH // 2))
    edges = np.linspace(0, n, workers + 1).astype(np.int64)
    pool = _executor(workers - 1)
    ranges = list(zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True))
    # the calling thread runs the last range itself (the kernels release the GIL): one
    # hand-off fewer per call
    futures = [pool.submit(kernel, lo, hi, *args) for lo, hi in ranges[:-1]]
    last = kernel(ranges[-1][0], ranges[-1][1], *args)
    return [f.result() for f in futures] + [last]
