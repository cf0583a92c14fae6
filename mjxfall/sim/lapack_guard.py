"""Batched LAPACK calls that cannot deadlock XLA:CPU on a machine with few cores.

jaxlib runs a batched LAPACK call on the CPU (``potrf``, ``trsm``,
``getrf``, ``syevd``: ``jax.scipy.linalg.cho_factor`` and ``cho_solve`` in
every MJX step, ``jnp.linalg.solve`` and ``eigvalsh`` in inertia shaping) by
splitting the batch into tasks on XLA's intra-op thread pool and *blocking*
until they finish, once the batch holds more than about 200,000 FLOP of work
(``GetLapackBatchChunkSize``/``ParallelBatchMap`` in ``jaxlib/cpu/lapack_kernels.cc``).
The call itself runs on a thread of that pool. When XLA runs as many such
calls at once as the pool has threads (two independent Cholesky factorisations
of one MJX step on a 2-core machine: the mass matrix and the solver's Hessian),
every thread waits for tasks that no thread is left to run: the process sits
at 0 % CPU forever. ``benchmarks/lapack_pool_deadlock.py`` reproduces it with
nothing but ``jnp.linalg.cholesky``.

:func:`install` replaces the vmap rule of those primitives: a batch whose
work would be split is factorised in a ``lax.map`` over chunks small enough
that jaxlib runs each chunk inline on its own thread. Each matrix goes through
the same LAPACK routine, so results are bit for bit those of the unchunked
call; what is lost is LAPACK's own split of one call over the pool (XLA still
runs independent work beside it). It applies only where the deadlock can
happen: tracing for the CPU backend on a machine whose pool has fewer than
:data:`SAFE_POOL_THREADS` threads (one per schedulable core). An MJX step has
at most two or three LAPACK calls that can run at once, so a pool of four or
more always keeps a thread free. ``MJXFALL_LAPACK_GUARD=0`` turns it off.
"""

from __future__ import annotations

import math
import os
from typing import Callable

import jax
from jax.interpreters import batching
from jax.lax import linalg

LAPACK_INLINE_FLOP = 200_000
"""jaxlib's ``kMinWorkPerTask``: a batched call with less work than this runs inline (not split)."""

SAFE_POOL_THREADS = 4
"""Pools with at least this many threads are left alone."""

ENV = "MJXFALL_LAPACK_GUARD"


def pool_threads() -> int:
    """Threads of XLA:CPU's intra-op pool: one per core this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def needed() -> bool:
    """Whether batched LAPACK calls traced now could deadlock (CPU backend, a small pool, guard not turned off)."""
    if os.environ.get(ENV, "1").strip() in ("0", "false", "no", "off"):
        return False
    return pool_threads() < SAFE_POOL_THREADS and jax.default_backend() == "cpu"


def _element_shape(value, dim):
    shape = tuple(value.shape)
    return shape if dim is None else shape[:dim] + shape[dim + 1:]


def _cholesky_flop(vals, dims, params) -> int:
    shape = _element_shape(vals[0], dims[0])
    n = shape[-1]
    return math.prod(shape[:-2]) * (n ** 3 // 3)


def _triangular_solve_flop(vals, dims, params) -> int:
    shape = _element_shape(vals[1], dims[1])
    rows, cols = shape[-2], shape[-1]
    return math.prod(shape[:-2]) * rows * cols * (rows if params.get("left_side", False) else cols)


def _lu_flop(vals, dims, params) -> int:
    shape = _element_shape(vals[0], dims[0])
    rows, cols = shape[-2], shape[-1]
    return math.prod(shape[:-2]) * rows * cols * min(rows, cols)


def _eigh_flop(vals, dims, params) -> int:
    shape = _element_shape(vals[0], dims[0])
    n = shape[-1]
    # An over-estimate of jaxlib's syevd cost: smaller chunks are still inline.
    return math.prod(shape[:-2]) * 10 * n ** 3


def chunk_size(flop_per_element: int) -> int:
    """Largest number of batch elements whose LAPACK work stays below the split threshold (at least 1)."""
    return max(1, (LAPACK_INLINE_FLOP - 1) // max(int(flop_per_element), 1))


def _chunked_rule(prim, original: Callable, flop: Callable):
    def rule(axis_data, vals, dims, **params):
        size = int(axis_data.size)
        chunk = chunk_size(flop(vals, dims, params))
        if size <= chunk or not needed():
            return original(axis_data, vals, dims, **params)
        mapped = [i for i, d in enumerate(dims) if d is not None]
        moved = [jax.numpy.moveaxis(vals[i], dims[i], 0) for i in mapped]

        def one(*xs):
            args = list(vals)
            for i, x in zip(mapped, xs):
                args[i] = x
            return prim.bind(*args, **params)

        out = jax.lax.map(lambda xs: one(*xs), tuple(moved), batch_size=chunk)
        if prim.multiple_results:
            return out, [0] * len(out)
        return out, 0

    rule.mjxfall_lapack_guard = True
    return rule


_FLOP = {
    linalg.cholesky_p: _cholesky_flop,
    linalg.triangular_solve_p: _triangular_solve_flop,
    linalg.lu_p: _lu_flop,
    linalg.eigh_p: _eigh_flop,
}


def install() -> None:
    """Put the chunking vmap rule on the batched LAPACK primitives (idempotent; the check runs at trace time)."""
    for prim, flop in _FLOP.items():
        original = batching.fancy_primitive_batchers[prim]
        if getattr(original, "mjxfall_lapack_guard", False):
            continue
        batching.fancy_primitive_batchers[prim] = _chunked_rule(prim, original, flop)


__all__ = ["LAPACK_INLINE_FLOP", "SAFE_POOL_THREADS", "chunk_size", "install", "needed", "pool_threads"]
