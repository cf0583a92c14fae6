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
    # Under jit the shape probe and the loop body share one trace of the segment (tracing an MJX
    # step with its controller takes seconds: traced twice, it doubled every pass's start-up).
    segment = jax.jit(segment)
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


def run_refill(
    segment: Callable[[Any, Any, jax.Array], tuple[Any, Any]],
    initial,
    items,
    *,
    slots: int,
    n_steps: int,
    segment_steps: int,
    done: Callable[[Any], jax.Array],
):
    """Run N items (pushes) through ``slots`` environments: a slot whose item is finished takes the next one.

    The batch's width stays ``slots`` (one compiled program), but a finished
    rollout stops costing steps: its slot goes on with a waiting item from
    the end of the segment it finished in. Each item runs the same steps it
    would run alone (its own step count from 0, its own cap), so its final
    carry equals the fixed-length scan's. Items finished from the start are
    never simulated. No records: a slot holds different items over time.

    Args:
      segment: ``(carry, slot_items, k0) -> (carry, None)``: steps
        ``k0 ... k0 + S - 1`` of every slot, with ``carry`` and ``slot_items``
        (the inputs of each slot's item) of leading axis ``slots`` and
        ``k0`` (slots,) int32, each slot's step count of its item.
      initial: every item's carry before its step 0, leading axis N.
      items: pytree of the items' inputs, leading axis N.
      slots: environments simulated side by side (static, clipped to [1, N]).
      n_steps: the hard cap of one item, steps (static).
      segment_steps: S, steps per segment (static; clipped to [1, n_steps]).
      done: carry -> bool (leading axis), the item is finished.

    Returns:
      (final carries, leading axis N; steps_run, int32 scalar: segments
      simulated x S, the steps the ``slots`` environments took side by side).
    """
    n_items = int(jax.tree.leaves(initial)[0].shape[0])
    width = max(1, min(int(slots), n_items))
    size = max(1, min(int(segment_steps), int(n_steps)))
    most_segments = n_items * -(-int(n_steps) // size)  # every item alone, one after the other: a bound
    idle_item = n_items  # the index of "no item": out of range, so a write to it is dropped

    waiting = done(initial)
    queue = jnp.argsort(waiting, stable=True).astype(jnp.int32)  # the items to simulate first, in order
    n_queued = jnp.sum(~waiting).astype(jnp.int32)

    def take(tree, index):
        return jax.tree.map(lambda x: x[jnp.clip(index, 0, n_items - 1)], tree)

    first = jnp.arange(width, dtype=jnp.int32)
    slot_item = jnp.where(first < n_queued, queue[jnp.clip(first, 0, n_items - 1)], idle_item)
    carry = take(initial, slot_item)
    state = (jnp.zeros((), jnp.int32), carry, slot_item, jnp.zeros((width,), jnp.int32),
             jnp.minimum(width, n_queued), initial)

    def cond(s):
        i, _, slot_item, _, _, _ = s
        return (i < most_segments) & jnp.any(slot_item != idle_item)

    def body(s):
        i, carry, slot_item, k0, next_item, finals = s
        carry, _ = segment(carry, take(items, slot_item), k0)
        k0 = k0 + size
        finished = done(carry) & (slot_item != idle_item)
        finals = jax.tree.map(lambda f, c: f.at[jnp.where(finished, slot_item, idle_item)].set(c, mode="drop"),
                              finals, carry)
        rank = jnp.cumsum(finished.astype(jnp.int32)) - 1
        position = next_item + rank
        refill = finished & (position < n_queued)
        new_item = jnp.where(refill, queue[jnp.clip(position, 0, n_items - 1)],
                             jnp.where(finished, idle_item, slot_item))
        fresh = take(initial, new_item)
        carry = jax.tree.map(lambda a, b: jnp.where(refill.reshape(refill.shape + (1,) * (a.ndim - 1)), a, b),
                             fresh, carry)
        k0 = jnp.where(refill, 0, k0)
        return i + 1, carry, new_item, k0, next_item + jnp.sum(refill).astype(jnp.int32), finals

    i, _, _, _, _, finals = jax.lax.while_loop(cond, body, state)
    return finals, i * size


def run_batch(
    step: Callable[..., tuple[Any, Any]],
    carry,
    inputs: tuple,
    *,
    slots: int,
    n_steps: int,
    segment_steps: int,
    done: Callable[[Any], jax.Array],
):
    """A batch's rollout: side by side (``run_segments``) or, with ``slots`` < B, through refill (``run_refill``).

    A segment is a ``lax.scan`` over a vmapped step, not a vmap of each
    environment's scan: batching a scan re-traces its body until the
    batched carries settle, so the scan of a vmapped step traces the MJX
    step once, in about half the time, for the same program.

    Args:
      step: ``(*inputs_of_one, carry_of_one, k) -> (carry, out)``: step ``k``
        (int32 scalar, the environment's step count) of one environment;
        ``out`` a pytree of per-step records or None.
      carry: the batch's carries, leading axis B. inputs: a tuple of
        pytrees of the environments' inputs, leading axis B.
      slots: environments side by side (B or more: the whole batch).
      n_steps, segment_steps: as ``run_segments``. done: carry -> (B,) bool.

    Returns:
      (final carry, records with (B, n_steps, ...) arrays or None (none with
      refill), steps_run).
    """
    batch = int(done(carry).shape[0])
    size = max(1, min(int(segment_steps), int(n_steps)))
    n_inputs = len(inputs)

    def scan_segment(c, ins, k0, k_axis):
        vstep = jax.vmap(step, in_axes=(0,) * (n_inputs + 1) + (k_axis,))
        ks = jnp.arange(size, dtype=jnp.int32)
        ks = k0 + ks if k_axis is None else k0[None, :] + ks[:, None]  # (S,) or (S, slots)
        c, out = jax.lax.scan(lambda cc, k: vstep(*ins, cc, k), c, ks)
        return c, jax.tree.map(lambda o: jnp.swapaxes(o, 0, 1), out)  # records (B, S, ...)

    if slots < batch:
        final, steps_run = run_refill(lambda c, ins, k0: scan_segment(c, ins, k0, 0), carry, inputs, slots=slots,
                                      n_steps=n_steps, segment_steps=segment_steps, done=done)
        return final, None, steps_run
    return run_segments(lambda c, k0: scan_segment(c, inputs, k0, None), carry, n_steps=n_steps,
                        segment_steps=segment_steps, all_done=lambda c: jnp.all(done(c)))
