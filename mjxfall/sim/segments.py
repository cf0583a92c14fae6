"""A rollout scan that stops paying once every environment is finished.

A vmapped ``lax.scan`` over the hard cap costs every step of every
environment, though an environment is finished (at rest, diverged) long
before the cap and only repeats its frozen state from then on. ``run_segments``
runs the same per-step body in segments of ``segment_steps`` steps inside a
``lax.while_loop`` that ends after the first segment at whose end every
environment of the batch is finished (or at the cap): the batch costs the
steps of its slowest environment, rounded up to a segment.

The result equals the fixed-length scan's. A finished environment keeps its
integration state and its records, so every output it would have recorded
after the loop ended is its last recorded one; the records are filled that
way. The compiled program depends on the cap only through the record's
length, and on ``segment_steps``.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp


def run_segments(
    segment: Callable[[Any, jax.Array], tuple[Any, Any]],
    carry,
    *,
    n_steps: int,
    segment_steps: int,
    all_done: Callable[[Any], jax.Array],
):
    """Run ``segment`` until ``all_done`` or ``n_steps`` steps; records as one scan of ``n_steps``.

    Args:
      segment: ``(carry, k0) -> (carry, out)``: steps ``k0 ... k0 + S - 1``
        of every environment, with ``out`` a pytree of (B, S, ...) arrays
        (a vmapped ``lax.scan`` of S steps) or None. Steps past the cap must
        leave a finished environment unchanged.
      carry: the batch's state before step 0.
      n_steps: the hard cap, steps (static).
      segment_steps: S, steps per segment (static; clipped to [1, n_steps]).
      all_done: carry -> bool scalar, every environment finished.

    Returns:
      (final carry, out with (B, n_steps, ...) arrays or None, steps_run):
      ``steps_run`` (int32 scalar) is how many steps the batch simulated, a
      multiple of S (at least one segment) and at most the cap rounded up to
      a segment.
    """
    size = max(1, min(int(segment_steps), int(n_steps)))
    n_segments = -(-int(n_steps) // size)
    out_shape = jax.eval_shape(segment, carry, jnp.zeros((), jnp.int32))[1]
    records = jax.tree.map(lambda s: jnp.zeros((s.shape[0], n_segments * size) + s.shape[2:], s.dtype), out_shape)

    def cond(state):
        i, c, _ = state
        return (i < n_segments) & ((i == 0) | ~all_done(c))

    def body(state):
        i, c, rec = state
        c, out = segment(c, i * size)
        rec = jax.tree.map(lambda r, o: jax.lax.dynamic_update_slice_in_dim(r, o, i * size, axis=1), rec, out)
        return i + 1, c, rec

    i, final, records = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), carry, records))
    steps_run = i * size
    # Past the loop's end every environment was finished: its last frame repeats.
    frame = jnp.minimum(jnp.arange(n_steps), steps_run - 1)
    records = jax.tree.map(lambda r: jnp.take(r, frame, axis=1), records)
    return final, records, steps_run
