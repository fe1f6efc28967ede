"""One place that decides how the physics is compiled.

The physics functions are plain arithmetic; decorated with :func:`jit` they become numba
dispatchers that run compiled on numpy arrays *and* inside the per-row kernels, so one source
serves the batched API, the single env and the vector env. ``NUMBA_DISABLE_JIT=1`` runs the
same source interpreted (slow, for debugging), and ``f.py_func`` is the interpreted original.
"""

from __future__ import annotations

import numba

__all__ = ["jit", "jit_parallel"]


def jit(fn):
    """Compile ``fn`` with numba (nopython, cached on disk so new processes start fast)."""
    return numba.njit(cache=True)(fn)


def jit_parallel(fn):
    """Compile ``fn`` with ``prange`` loops run on numba's thread pool (large batches only)."""
    return numba.njit(cache=True, parallel=True)(fn)
