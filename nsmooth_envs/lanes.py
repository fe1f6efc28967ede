"""Fields-first lane blocks: the layout every compiled loop over envs works on.

A block holds :data:`LANES` envs (lanes), field by field: field ``k`` of lane ``j`` is
``block[k * LANES + j]``. Loops over the lanes of one field then run over contiguous memory with
a constant stride, which LLVM vectorizes. Rows of a batch array are copied into a block and
back element by element: a view of the batch array per row would cost an atomic reference count
that the threads of a split batch contend for.
"""

from __future__ import annotations

from .compiled import jit_inline

__all__ = ["LANES", "load_lanes", "store_lane", "store_lanes", "copy_fields"]

# Envs advanced together by one pass of the compiled loops (their innermost loop runs over
# these lanes, which LLVM vectorizes); 64 lanes of six states stay in the L1 cache.
LANES = 64


@jit_inline
def load_lanes(src, rows, m, dst):
    """``dst[k * LANES + j] = src[rows[j], k]`` for lanes ``j < m``: rows of a batch array into a
    flat fields-first block."""
    for k in range(src.shape[1]):
        for j in range(m):
            dst[k * LANES + j] = src[rows[j], k]


@jit_inline
def store_lane(src, j, row, dst):
    """Lane ``j`` of a block back into ``dst[row]``: ``dst[row, k] = src[k * LANES + j]``."""
    for k in range(dst.shape[1]):
        dst[row, k] = src[k * LANES + j]


@jit_inline
def store_lanes(src, rows, m, dst):
    """The inverse of :func:`load_lanes`: :func:`store_lane` for lanes ``j < m``."""
    for j in range(m):
        store_lane(src, j, rows[j], dst)


@jit_inline
def copy_fields(src, dst, fields, m):
    """``dst = src`` on the first ``fields`` fields of lanes ``j < m``."""
    for i in range(fields):
        for j in range(i * LANES, i * LANES + m):
            dst[j] = src[j]
