"""``segments.run_segments`` against the fixed-length ``lax.scan`` it replaces (a toy rollout, exact).

The toy environment counts up by its own increment until it reaches its
target, then is finished and frozen, as a rollout is at rest: the segmented
run must give the fixed-length scan's final carry and records bit for bit,
and simulate only the steps of the slowest environment rounded up to a
segment.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxfall.sim.segments import run_batch, run_refill, run_segments

N_STEPS = 23  # not a multiple of the segment sizes below
TARGETS = np.array([3.0, 7.0, 11.5, 0.0])  # env 3 is finished from the start
INCREMENTS = np.array([1.0, 0.5, 1.0, 1.0])


def _step(carry, k):
    """One step of every env: count while not done; record the value and the step index."""
    value, done = carry
    active = ~done
    value = jnp.where(active, value + INCREMENTS, value)
    done = done | (value >= TARGETS) | (k >= N_STEPS - 1)
    return (value, done), {"value": value, "k": jnp.full(value.shape, k)}


def _start():
    return jnp.zeros(len(TARGETS)), jnp.asarray(TARGETS <= 0)


def _reference():
    """The fixed-length scan, records as (B, T)."""
    final, rec = jax.lax.scan(_step, _start(), jnp.arange(N_STEPS))
    return final, jax.tree.map(lambda r: r.T, rec)


def _segmented(segment_steps, start=None):
    def segment(carry, k0):
        final, rec = jax.lax.scan(_step, carry, k0 + jnp.arange(min(segment_steps, N_STEPS)))
        return final, jax.tree.map(lambda r: r.T, rec)

    return jax.jit(lambda c: run_segments(segment, c, n_steps=N_STEPS, segment_steps=segment_steps,
                                          all_done=lambda c: jnp.all(c[1])))(_start() if start is None else start)


@pytest.mark.parametrize("segment_steps", [1, 4, 5, N_STEPS, 100])
def test_equals_the_fixed_length_scan(segment_steps):
    (value, done), rec = _reference()
    (value_s, done_s), rec_s, steps_run = _segmented(segment_steps)
    np.testing.assert_array_equal(value_s, value)
    np.testing.assert_array_equal(done_s, done)
    np.testing.assert_array_equal(rec_s["value"], rec["value"])
    # Frozen envs repeat their last value; the step index is not frozen, so the filled tail shows where the
    # loop stopped: every later frame repeats the last step simulated.
    size = min(segment_steps, N_STEPS)
    slowest = int(np.max(np.ceil(TARGETS / INCREMENTS)))  # steps the slowest env needs: 14
    expected = min(-(-slowest // size) * size, -(-N_STEPS // size) * size)
    assert int(steps_run) == expected
    last = min(expected, N_STEPS) - 1
    np.testing.assert_array_equal(rec_s["k"][0], np.minimum(np.arange(N_STEPS), last))


def test_a_batch_finished_from_the_start_runs_one_segment():
    start = (jnp.zeros(len(TARGETS)), jnp.ones(len(TARGETS), bool))
    (value, done), rec, steps_run = _segmented(4, start)
    assert int(steps_run) == 4
    np.testing.assert_array_equal(value, 0.0)
    np.testing.assert_array_equal(rec["value"], np.zeros((len(TARGETS), N_STEPS)))
    assert rec["value"].shape == (len(TARGETS), N_STEPS)


def test_without_records():
    def segment(carry, k0):
        final, _ = jax.lax.scan(_step, carry, k0 + jnp.arange(5))
        return final, None

    (value, _), rec, steps_run = run_segments(segment, _start(), n_steps=N_STEPS, segment_steps=5,
                                              all_done=lambda c: jnp.all(c[1]))
    assert rec is None
    np.testing.assert_array_equal(value, _reference()[0][0])
    assert int(steps_run) == 15


# --------------------------------------------------------------------------
# run_refill: N items through fewer slots

ITEM_TARGETS = np.array([3.0, 7.0, 11.5, 0.0, 2.0, 30.0, 5.0, 0.0, 9.0])  # 3 and 7 finished from the start
ITEM_INCREMENTS = np.array([1.0, 0.5, 1.0, 1.0, 1.0, 1.0, 2.0, 1.0, 1.0])


def _item_step(carry, inputs, k):
    """One step of every slot on its own item (``inputs``: target, increment); ``k`` (slots,) its step count."""
    value, done = carry
    target, increment = inputs
    value = jnp.where(done, value, value + increment)
    done = done | (value >= target) | (k >= N_STEPS - 1)
    return value, done


def _item_reference():
    """Each item alone, the fixed-length scan of N_STEPS."""
    value = np.zeros(len(ITEM_TARGETS))
    done = ITEM_TARGETS <= 0
    for k in range(N_STEPS):
        value = np.where(done, value, value + ITEM_INCREMENTS)
        done = done | (value >= ITEM_TARGETS) | (k >= N_STEPS - 1)
    return value, done


def _schedule(slots, size):
    """Segments the refill takes: slots filled in queue order, a finished slot refilled at its segment's end."""
    queue = [min(int(np.ceil(t / i)), N_STEPS) for t, i in zip(ITEM_TARGETS, ITEM_INCREMENTS) if t > 0]
    running = [queue.pop(0) for _ in range(min(slots, len(queue)))]  # steps each slot's item still needs
    segments = 0
    while running:
        segments += 1
        running = [r - size for r in running]
        running = [r if r > 0 else queue.pop(0) for r in running if r > 0 or queue]
    return segments


@pytest.mark.parametrize("slots,segment_steps", [(1, 4), (2, 5), (3, 1), (4, 7), (9, 4), (20, 23)])
def test_refill_gives_every_item_its_own_run(slots, segment_steps):
    n = len(ITEM_TARGETS)
    initial = (jnp.zeros(n), jnp.asarray(ITEM_TARGETS <= 0))
    items = (jnp.asarray(ITEM_TARGETS), jnp.asarray(ITEM_INCREMENTS))
    size = min(segment_steps, N_STEPS)

    def segment(carry, inputs, k0):
        def body(c, j):
            return _item_step(c, inputs, k0 + j), None

        return jax.lax.scan(body, carry, jnp.arange(size))

    run = jax.jit(lambda init, it: run_refill(segment, init, it, slots=slots, n_steps=N_STEPS,
                                              segment_steps=segment_steps, done=lambda c: c[1]))
    (value, done), steps_run = run(initial, items)
    ref_value, ref_done = _item_reference()
    np.testing.assert_array_equal(value, ref_value)
    np.testing.assert_array_equal(done, ref_done)
    assert int(steps_run) == _schedule(min(slots, n), size) * size


def test_refill_with_every_item_finished_runs_nothing():
    n = len(ITEM_TARGETS)
    initial = (jnp.full(n, 5.0), jnp.ones(n, bool))

    def segment(carry, inputs, k0):
        return (carry[0] + 1.0, carry[1]), None  # would change the values if it ran

    (value, _), steps_run = run_refill(segment, initial, (jnp.zeros(n),), slots=3, n_steps=N_STEPS,
                                       segment_steps=4, done=lambda c: c[1])
    assert int(steps_run) == 0
    np.testing.assert_array_equal(value, 5.0)


# --------------------------------------------------------------------------
# run_batch: one environment's step, scanned over the vmapped batch


def _env_step(inputs, carry, k):
    """One step of one env (the batch form of ``_item_step``), with a record of its value and step count."""
    target, increment = inputs
    value, done = carry
    value = jnp.where(done, value, value + increment)
    done = done | (value >= target) | (k >= N_STEPS - 1)
    return (value, done), {"value": value, "k": k}


@pytest.mark.parametrize("slots", [0, 3])
def test_run_batch_traces_the_step_once_and_gives_each_env_its_own_run(slots):
    n = len(ITEM_TARGETS)
    initial = (jnp.zeros(n), jnp.asarray(ITEM_TARGETS <= 0))
    items = (jnp.asarray(ITEM_TARGETS), jnp.asarray(ITEM_INCREMENTS))
    traces = []

    def step(inputs, carry, k):
        traces.append(1)  # a Python side effect: runs once per trace of the step
        out = _env_step(inputs, carry, k)
        return out if slots == 0 else (out[0], None)

    run = jax.jit(lambda init, it: run_batch(step, init, (it,), slots=slots or n, n_steps=N_STEPS, segment_steps=4,
                                             done=lambda c: c[1]))
    (value, done), rec, steps_run = run(initial, items)
    assert len(traces) == 1  # the records' shape probe and the loop share one trace
    ref_value, ref_done = _item_reference()
    np.testing.assert_array_equal(value, ref_value)
    np.testing.assert_array_equal(done, ref_done)
    if slots:
        assert rec is None and int(steps_run) == _schedule(slots, 4) * 4
        return
    slowest = max(min(int(np.ceil(t / i)), N_STEPS) for t, i in zip(ITEM_TARGETS, ITEM_INCREMENTS))
    assert int(steps_run) == -(-slowest // 4) * 4
    assert rec["value"].shape == (n, N_STEPS)
    np.testing.assert_array_equal(rec["value"][:, -1], ref_value)  # the filled tail repeats the last frame
    np.testing.assert_array_equal(rec["k"][0], np.minimum(np.arange(N_STEPS), int(steps_run) - 1))
