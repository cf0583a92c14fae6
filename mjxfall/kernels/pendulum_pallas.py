"""``predict_fall`` for many lanes in one Pallas kernel: the whole integration on chip.

Under XLA the pendulum's ``lax.scan`` body is several fused kernels per
step, each of which reads and writes the lanes' state through device memory,
and under ``vmap`` every lane runs every step. Here each program of a Pallas (Triton) kernel takes a
block of lanes and runs its steps in registers, so device memory sees each
lane's inputs once and its outcome once; and a block stops as soon as all its
lanes have landed or been caught, where the scan under ``vmap`` runs every
step for every lane.

The step is ``pendulum._fall_step``, the function ``predict_fall``'s scan
runs, so both give the same outcome up to roundoff (tests/test_pendulum_pallas.py).
What is left out is what a Pallas lane cannot hold cheaply: the per-step path
(``path_pos``/``path_vel``) and ``max_time``. In place of the path the kernel
gives the state at a few query times per lane, as ``planner.state_at`` reads
it off the path (the lift's unloading, each step's landing); a caller that
needs the whole path uses ``predict_fall``.

``predict_fall_end`` is written for one lane, with ``predict_fall``'s shapes;
under ``vmap`` (any number of nested ones) every vmapped axis is flattened
into the kernel's lane axis, so the planner's 38 landing solves of each of B
pushes run as one kernel over 38 B lanes (``jax.custom_batching.custom_vmap``).
Off a GPU the kernel runs in Pallas's interpreter (for tests; slow); the
planner uses it only where ``PlannerConfig.pendulum`` says so.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pl_triton

from mjxfall import _struct
from mjxfall.kernels import pendulum
from mjxfall.kernels.pendulum import _Edge

#: Lanes per Pallas program (a power of two, as Triton's blocks must be) and warps of 32 threads per
#: program: one lane per thread. Read when a caller is traced. One warp of 32 lanes planned fastest on one
#: H100 (benchmarks/README.md: 8.1 M pushes/s, against 7.3 M for 64 x 2, 6.7 M for 128 x 4, 5.7 M for 16 x 1
#: and 5.2 M for 64 x 1): a smaller block stops sooner once its lanes are done, and one lane per thread
#: keeps every thread busy.
BLOCK = 32
NUM_WARPS = 1

_EDGE_FIELDS = _Edge._fields  # sx, sy, ex, ey, ux, uy, length, proper, valid
_OUT_FIELDS = ("px", "py", "pz", "vx", "vy", "vz", "time", "falls", "recovered", "pivot_x", "pivot_y", "is_vertex")


@_struct.dataclass
class FallEnd:
    """``pendulum.FallPrediction`` without the per-step path: the outcome of one fall.

    Attributes:
      direction: rad in [-pi, pi); time: s; falls, recovered: bool;
      final_pos, final_vel: (3,) m, m/s; initial_pivot: (2,) m;
      initial_is_vertex: bool. As in ``FallPrediction``.
      query_pos, query_vel: (K, 3) the state at each query time, m, m/s:
        ``planner.state_at`` of the path (linear between the samples at
        multiples of dt); (0, 3) without queries.
    """

    direction: jax.Array
    time: jax.Array
    falls: jax.Array
    recovered: jax.Array
    final_pos: jax.Array
    final_vel: jax.Array
    initial_pivot: jax.Array
    initial_is_vertex: jax.Array
    query_pos: jax.Array
    query_vel: jax.Array


def _query_rows(times, dt: float, n_steps: int):
    """Where ``planner.state_at`` reads time t off a path of n_steps + 1 samples: (row index i0, fraction)."""
    x = jnp.clip(times / dt, 0.0, n_steps)
    i0 = jnp.clip(jnp.floor(x), 0, max(n_steps - 1, 0))
    return i0, x - i0


def _kernel(n_edges: int, n_queries: int, dt: float, n_steps: int, gravity: float, no_fall_margin: float):
    """The Pallas kernel body over refs: 7 state rows, the count, 9 rows per edge, the query times in;
    ``_OUT_FIELDS`` and 6 rows per query out."""
    horizon = dt * n_steps

    def kernel(*refs):
        n_in = 8 + 9 * n_edges + n_queries
        ins, outs = refs[:n_in], refs[n_in:]
        rows = [ref[...] for ref in ins]
        p0, v0, touchdown, count = tuple(rows[0:3]), tuple(rows[3:6]), rows[6], rows[7]
        edges = []
        for k in range(n_edges):
            values = dict(zip(_EDGE_FIELDS, rows[8 + 9 * k: 17 + 9 * k]))
            values["proper"] = values["proper"] > 0.5
            values["valid"] = values["valid"] > 0.5
            edges.append(_Edge(**values))
        queries = [_query_rows(t, dt, n_steps) for t in rows[8 + 9 * n_edges:]]
        carry, initial = pendulum._initial_carry(p0, v0, edges, count, touchdown, gravity, no_fall_margin)
        # A query is written at its step i0 (0 <= i0 < n_steps), or after the loop if the block finished
        # before it; the initial state is a placeholder.
        states = tuple((*p0, *v0) for _ in queries)

        def unfinished(loop_carry):
            i, (_, _, _, done, _, _, _), _ = loop_carry
            return (i < n_steps) & (jnp.max(jnp.where(done, 0.0, 1.0)) > 0)

        def body(loop_carry):
            i, carry, states = loop_carry
            # The schedule of predict_fall without max_time: start i dt, size dt up to the horizon.
            step = i.astype(touchdown.dtype)
            start = step * dt
            h = pendulum._step_size(start, horizon, dt)
            before = (*carry[0], *carry[1])
            carry = pendulum._fall_step(carry, start, h, edges, count, touchdown, gravity, no_fall_margin)
            after = (*carry[0], *carry[1])
            # Path samples i and i + 1 are the states before and after step i.
            states = tuple(
                tuple(jnp.where(step == i0, (1 - frac) * b + frac * a, s) for s, b, a in zip(state, before, after))
                for state, (i0, frac) in zip(states, queries)
            )
            return i + 1, carry, states

        # The block stops once all its lanes are done (landed, caught or past the horizon): a done lane's
        # later steps change nothing, so the outcome is the full loop's.
        end, (p, v, time, _, falls, recovered, _), states = jax.lax.while_loop(
            unfinished, body, (jnp.int32(0), carry, states))
        # The path's samples after the last step run repeat the final state.
        final = (*p, *v)
        states = tuple(tuple(jnp.where(i0 >= end.astype(i0.dtype), f, x) for x, f in zip(state, final))
                       for state, (i0, _) in zip(states, queries))
        values = (*p, *v, time, falls, recovered, initial.px, initial.py, initial.is_vertex)
        values = values + tuple(x for state in states for x in state)
        for ref, value in zip(outs, values):
            ref[...] = value.astype(ref.dtype)

    return kernel


def _solve_lanes(com_pos, com_vel, polygon, polygon_mask, touchdown_height, query_times, *, dt, n_steps, gravity,
                 no_fall_margin, interpret, block, num_warps):
    """The kernel over N lanes: (N, 3), (N, 3), (N, M, 2), (N, M), (N,), (N, K) -> FallEnd with leading axis N."""
    dtype = jnp.result_type(com_pos, com_vel, polygon, float)
    n = com_pos.shape[0]
    padded = -(-max(n, 1) // block) * block
    edges, count = jax.vmap(pendulum._edge_list)(jnp.asarray(polygon, dtype), polygon_mask)
    rows = [com_pos[:, 0], com_pos[:, 1], com_pos[:, 2], com_vel[:, 0], com_vel[:, 1], com_vel[:, 2],
            touchdown_height, count]
    for edge in edges:
        rows.extend(getattr(edge, name) for name in _EDGE_FIELDS)
    n_queries = query_times.shape[1]
    rows.extend(query_times[:, k] for k in range(n_queries))
    # Padding lanes copy lane 0 (a real state), so no lane divides by a zero that data could not give.
    rows = [jnp.asarray(row, dtype) for row in rows]
    rows = [jnp.concatenate([row, jnp.broadcast_to(row[:1], (padded - n,))]) if padded > n else row for row in rows]
    spec = pl.BlockSpec((block,), lambda i: (i,))
    outs = pl.pallas_call(
        _kernel(len(edges), n_queries, dt, n_steps, gravity, no_fall_margin),
        out_shape=[jax.ShapeDtypeStruct((padded,), dtype) for _ in range(len(_OUT_FIELDS) + 6 * n_queries)],
        grid=(padded // block,),
        in_specs=[spec] * len(rows),
        out_specs=[spec] * (len(_OUT_FIELDS) + 6 * n_queries),
        compiler_params=pl_triton.CompilerParams(num_warps=num_warps),
        interpret=interpret,
        name="predict_fall_end",
    )(*rows)
    outs = [x[:n] for x in outs]
    out = dict(zip(_OUT_FIELDS, outs))
    # (N, K, 6): per query px, py, pz, vx, vy, vz.
    queried = jnp.stack(outs[len(_OUT_FIELDS):], axis=-1).reshape(n, n_queries, 6) if n_queries else (
        jnp.zeros((n, 0, 6), dtype))
    final_pos = jnp.stack([out["px"], out["py"], out["pz"]], axis=-1)
    return FallEnd(
        direction=jax.vmap(pendulum._safe_angle)(final_pos[:, :2] - com_pos[:, :2]),
        time=out["time"],
        falls=out["falls"] > 0.5,
        recovered=out["recovered"] > 0.5,
        final_pos=final_pos,
        final_vel=jnp.stack([out["vx"], out["vy"], out["vz"]], axis=-1),
        initial_pivot=jnp.stack([out["pivot_x"], out["pivot_y"]], axis=-1),
        initial_is_vertex=out["is_vertex"] > 0.5,
        query_pos=queried[..., :3],
        query_vel=queried[..., 3:],
    )


@functools.lru_cache(maxsize=None)
def _lanes_function(dt: float, n_steps: int, gravity: float, no_fall_margin: float, interpret: bool, block: int,
                    num_warps: int):
    """``_solve_lanes`` with its settings bound, under a batching rule that folds vmapped axes into the lanes."""

    @jax.custom_batching.custom_vmap
    def lanes(com_pos, com_vel, polygon, polygon_mask, touchdown_height, query_times):
        return _solve_lanes(com_pos, com_vel, polygon, polygon_mask, touchdown_height, query_times, dt=dt,
                            n_steps=n_steps, gravity=gravity, no_fall_margin=no_fall_margin, interpret=interpret,
                            block=block, num_warps=num_warps)

    @lanes.def_vmap
    def _fold(axis_size, in_batched, *args):
        # (B, N, ...) -> (B N, ...), one call, and back: an enclosing vmap folds in again the same way.
        args = [x if batched else jnp.broadcast_to(x, (axis_size,) + x.shape) for x, batched in zip(args, in_batched)]
        lanes_per = args[0].shape[1]
        out = lanes(*(x.reshape((axis_size * lanes_per,) + x.shape[2:]) for x in args))
        out = jax.tree.map(lambda x: x.reshape((axis_size, lanes_per) + x.shape[1:]), out)
        return out, jax.tree.map(lambda _: True, out)

    return lanes


def predict_fall_end(
    com_pos: jax.Array,
    com_vel: jax.Array,
    polygon: jax.Array,
    polygon_mask: jax.Array,
    touchdown_height: jax.Array,
    query_times: jax.Array | None = None,
    *,
    dt: float = 0.005,
    n_steps: int = 300,
    gravity: float = 9.81,
    no_fall_margin: float = 0.0,
    interpret: bool | None = None,
) -> FallEnd:
    """``pendulum.predict_fall`` of one lane, run by the Pallas kernel; see there for the arguments.

    Args:
      com_pos, com_vel: (3,) m, m/s. polygon: (M, 2) m. polygon_mask: (M,)
        bool. touchdown_height: scalar, m. query_times: optional (K,) s:
        the times whose state ``query_pos``/``query_vel`` give. dt, n_steps, gravity,
        no_fall_margin: as ``predict_fall`` (static here).
      interpret: run the kernel in Pallas's interpreter; None: off on a GPU,
        on elsewhere (Triton kernels need a GPU).

    Returns:
      FallEnd. Under ``vmap`` the batch runs as one kernel call over all lanes.
    """
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    lanes = _lanes_function(float(dt), int(n_steps), float(gravity), float(no_fall_margin), bool(interpret),
                            int(BLOCK), int(NUM_WARPS))
    dtype = jnp.result_type(com_pos, com_vel, polygon, float)
    args = (jnp.asarray(com_pos, dtype), jnp.asarray(com_vel, dtype), jnp.asarray(polygon, dtype),
            jnp.asarray(polygon_mask, bool), jnp.asarray(touchdown_height, dtype),
            jnp.zeros((0,), dtype) if query_times is None else jnp.asarray(query_times, dtype))
    out = lanes(*(x[None] for x in args))
    return jax.tree.map(lambda x: x[0], out)
