"""Point-mass inverted pendulum fall prediction (DESIGN 3.3).

The CoM is a point mass on a massless rigid link to a pivot on the support
polygon's boundary, chosen each step from the capture point's nearest
boundary feature:

- an edge interior: a hinge about the edge's line. The CoM keeps its distance
  to the line, its velocity along the edge is dropped, and it moves in the
  plane normal to the edge;
- a vertex: a spherical pendulum about the vertex (fixed distance to it).

Gravity acts along -z; the link force is along the pivot-to-CoM vector (its
part normal to the edge for a hinge) and is bilateral (the pivot may pull,
so there is no lift-off). Each step integrates the mode chosen at its start
with classical RK4, then projects position and velocity back onto that mode's
constraint. Entering a mode (the first step included) also drops the velocity
components the new constraint forbids: along the hinge axis, and along the
link, as in a plastic impact. The touchdown crossing within a step is found on the cubic
Hermite curve through the step's end states. The polygon lies in the ground
plane z = 0.

A capture point inside the polygon by more than ``no_fall_margin`` means the
robot recovers: at the start nothing is integrated; mid-way (a CoM that rose
towards an edge without the energy to pass it and fell back) the state is
frozen there, with ``falls = False``.

Layout: inside the step loop every vector is kept as separate scalar
components (x, y, z) and the polygon's edges as a Python list of scalars, so
that under ``vmap`` each quantity is one flat (lanes,) array and a step is a
few elementwise loops. Arrays with a minor axis of 3 (or 8 edges) vectorise
poorly on XLA:CPU and cost several times as much; ``_materialize`` marks the
values that XLA should compute once per step rather than once per use
(benchmarks/README.md, planner section).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjxfall import _struct
from mjxfall.kernels import support

# A remaining time shorter than this fraction of dt is roundoff, not a step.
_MIN_STEP_FRACTION = 1e-3


#: Whether ``_materialize`` stores its values (True), leaves XLA free to recompute them (False), or
#: decides by the default backend when the kernel is traced (None: store on the CPU only). Read at
#: trace time, so set it before the first call of a jitted function. Measured with
#: ``benchmarks/planner.py --materialize``: storing is 2.6x faster on XLA:CPU; on an H100, where each
#: stored value is a round trip through device memory, recomputing is 5 % faster at 262,144 pushes
#: per call and 47 % at 4,096 (benchmarks/README.md).
MATERIALIZE: bool | None = None


def _materialize_enabled() -> bool:
    """``MATERIALIZE``, with None resolved against ``jax.default_backend()``."""
    return jax.default_backend() == "cpu" if MATERIALIZE is None else MATERIALIZE


def _materialize(tree, one):
    """The floating-point leaves of ``tree`` divided by ``one`` (a traced 1): the same values.

    XLA fuses a cheap elementwise producer into every one of its consumers,
    so a step's chains of adds and selects would be recomputed once per
    state component and per use (3-4x the work on XLA:CPU, measured). A division is an
    'expensive' op that XLA does not duplicate: it computes these values once
    and stores them. ``one`` must not be a compile-time constant, or XLA
    folds the division away, and must have the shape of the values: XLA
    turns a division by a broadcast into a multiplication by its inverse.
    With ``MATERIALIZE`` off, ``tree`` is returned as it is.
    """
    if not _materialize_enabled():
        return tree
    return jax.tree.map(lambda x: x / one if jnp.issubdtype(jnp.result_type(x), jnp.floating) else x, tree)


@_struct.dataclass
class FallPrediction:
    """Outcome of one pendulum fall prediction.

    Attributes:
      direction: fall direction, rad in [-pi, pi): angle of the final minus
        initial CoM ground projection; 0 when the CoM did not move.
      time: time of touchdown, s; without touchdown, the time integrated until
        the integration stopped (0 when the robot does not fall at all).
      falls: bool, the CoM reached the touchdown height.
      recovered: bool, the integration stopped because the capture point came
        inside the polygon by more than ``no_fall_margin`` (at the start or
        mid-way): the fall is caught. False when the robot fell, and when
        the horizon (or ``max_time``) ended the integration first: a fall
        that has not landed yet is not a caught one.
      final_pos: (3,) CoM position at the end (at touchdown, if reached), m.
      final_vel: (3,) CoM velocity at the end, m/s.
      path_pos: (n_steps + 1, 3) CoM position after each step (row 0 is the
        initial state; rows after a stop repeat the final state), m.
      path_vel: (n_steps + 1, 3) CoM velocity likewise, m/s.
      initial_pivot: (2,) pivot used at the first step: the boundary point
        nearest the initial capture point, m.
      initial_is_vertex: bool, the first step tips about a vertex (spherical
        pendulum) rather than an edge (hinge).
    """

    direction: jax.Array
    time: jax.Array
    falls: jax.Array
    recovered: jax.Array
    final_pos: jax.Array
    final_vel: jax.Array
    path_pos: jax.Array
    path_vel: jax.Array
    initial_pivot: jax.Array
    initial_is_vertex: jax.Array


def _wrap_angle(angle: jax.Array) -> jax.Array:
    """Wrap angles to [-pi, pi), rad."""
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi


def _safe_angle(vector: jax.Array) -> jax.Array:
    """atan2 of a 2-D vector; 0 (with zero gradient) for the zero vector."""
    moved = jnp.sum(vector * vector) > 0
    x = jnp.where(moved, vector[0], 1)
    y = jnp.where(moved, vector[1], 0)
    return jnp.where(moved, _wrap_angle(jnp.arctan2(y, x)), 0)


def _safe_sqrt(squared):
    """sqrt with a zero (not NaN) gradient at 0."""
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1)), 0)


class _Edge(NamedTuple):
    """One polygon edge as scalars: start and end vertices (m), unit direction, length (m).

    The outward normal is (uy, -ux); ``length`` is 1 where the edge is not
    proper, so that it divides safely.
    """

    sx: jax.Array
    sy: jax.Array
    ex: jax.Array
    ey: jax.Array
    ux: jax.Array
    uy: jax.Array
    length: jax.Array
    proper: jax.Array
    valid: jax.Array


def _edge_list(polygon: jax.Array, polygon_mask: jax.Array) -> tuple[list[_Edge], jax.Array]:
    """The (M, 2) packed polygon as M ``_Edge`` rows and its vertex count."""
    edges = support._polygon_edges(polygon, polygon_mask)
    end = polygon[edges.next_vertex]
    length = jnp.where(edges.proper, edges.length, 1)
    rows = [
        _Edge(
            sx=edges.start[k, 0], sy=edges.start[k, 1], ex=end[k, 0], ey=end[k, 1],
            ux=edges.unit[k, 0], uy=edges.unit[k, 1], length=length[k], proper=edges.proper[k], valid=edges.valid[k],
        )
        for k in range(polygon.shape[0])
    ]
    return rows, edges.count


class _Nearest(NamedTuple):
    """``support._nearest_on_edges`` of one point, as the pendulum needs it (scalars)."""

    px: jax.Array  # nearest boundary point, m
    py: jax.Array
    is_vertex: jax.Array
    pivot_x: jax.Array  # the mode's pivot: the vertex, or the edge's start
    pivot_y: jax.Array
    axis_x: jax.Array  # the edge's unit direction; 0 for a vertex
    axis_y: jax.Array
    signed_distance: jax.Array


def _nearest(qx, qy, edges: list[_Edge], count, one) -> _Nearest:
    """The boundary feature nearest (qx, qy): ``support._nearest_on_edges`` unrolled over the edges.

    Same rule and tolerances: the nearest edges within ``_LENGTH_TOL``, of
    them the first whose line the point is farthest outside of. The rule is
    support's; this is its component-wise form for the pendulum's step loop
    (module docstring), held equal to ``support.nearest_boundary_point`` by
    tests/test_support.py.
    """
    dist, offset, t_raw, t, cx, cy = [], [], [], [], [], []
    for e in edges:
        rx, ry = qx - e.sx, qy - e.sy
        tr = jnp.where(e.proper, (rx * e.ux + ry * e.uy) / e.length, 0)
        tc = jnp.clip(tr, 0, 1)
        px, py = e.sx + tc * (e.ex - e.sx), e.sy + tc * (e.ey - e.sy)
        d = _safe_sqrt((qx - px) ** 2 + (qy - py) ** 2)
        dist.append(d)
        offset.append(jnp.where(e.proper, rx * e.uy - ry * e.ux, d))
        t_raw.append(tr)
        t.append(tc)
        cx.append(px)
        cy.append(py)
    dist, offset, t_raw, t, cx, cy = _materialize((dist, offset, t_raw, t, cx, cy), one)
    min_dist = jnp.inf
    inside = count >= 3
    for e, d, off in zip(edges, dist, offset):
        min_dist = jnp.minimum(min_dist, jnp.where(e.valid, d, jnp.inf))
        inside = inside & (~e.proper | (off <= 0))
    # (+inf for an empty polygon, kept out of the division for finite gradients.)
    min_dist = jnp.where(count > 0, _materialize(jnp.where(count > 0, min_dist, 0), one), jnp.inf)
    # argmax over the tied edges' offsets (the first maximum wins), as an
    # index: selecting every field inside this serial chain would make XLA
    # re-run the chain once per field.
    best = -jnp.inf
    chosen = jnp.zeros((), jnp.int32)
    for k, e in enumerate(edges):
        take = e.valid & (dist[k] <= min_dist + support._LENGTH_TOL) & (offset[k] > best)
        best = jnp.where(take, offset[k], best)
        chosen = jnp.where(take, k, chosen)
    chosen = _materialize(chosen.astype(min_dist.dtype), one)
    sel = None
    for k, e in enumerate(edges):
        fields = (t_raw[k], t[k], e.proper, e.sx, e.sy, e.ex, e.ey, e.ux, e.uy, cx[k], cy[k])
        sel = fields if sel is None else tuple(jnp.where(chosen == k, new, old) for new, old in zip(fields, sel))
    tr, tc, proper, sx, sy, ex, ey, ux, uy, px, py = sel
    is_vertex = (tr <= support._VERTEX_T_TOL) | (tr >= 1 - support._VERTEX_T_TOL) | ~proper
    at_start = tc < 0.5
    return _Nearest(
        px=px,
        py=py,
        is_vertex=is_vertex,
        pivot_x=jnp.where(is_vertex & ~at_start, ex, sx),
        pivot_y=jnp.where(is_vertex & ~at_start, ey, sy),
        axis_x=jnp.where(is_vertex, 0, ux),
        axis_y=jnp.where(is_vertex, 0, uy),
        signed_distance=jnp.where(inside, -min_dist, min_dist),
    )


class _Mode(NamedTuple):
    """The constraint of one step: pivot (qx, qy, 0) and unit hinge axis (ax, ay, 0), m.

    The axis is zero for a vertex pivot; ``active`` is False for an empty
    polygon (free fall).
    """

    qx: jax.Array
    qy: jax.Array
    ax: jax.Array
    ay: jax.Array
    active: jax.Array


def _arm(p, mode: _Mode):
    """Pivot-to-CoM vector normal to the hinge axis, 3 components, m."""
    rx, ry = p[0] - mode.qx, p[1] - mode.qy
    along = rx * mode.ax + ry * mode.ay
    return rx - along * mode.ax, ry - along * mode.ay, p[2]


def _acceleration(p, v, mode: _Mode, gravity):
    """CoM acceleration under gravity and the link force, 3 components, m/s^2."""
    arm = _arm(p, mode)
    v_axis = v[0] * mode.ax + v[1] * mode.ay
    vn = (v[0] - v_axis * mode.ax, v[1] - v_axis * mode.ay, v[2])
    arm_sq = arm[0] * arm[0] + arm[1] * arm[1] + arm[2] * arm[2]
    usable = mode.active & (arm_sq > 0)
    # Link force per unit mass and arm length (positive pushes the CoM away
    # from the pivot) that keeps d^2/dt^2 |arm|^2 = 0.
    push = -(-gravity * arm[2] + vn[0] * vn[0] + vn[1] * vn[1] + vn[2] * vn[2]) / jnp.where(usable, arm_sq, 1)
    push = jnp.where(usable, push, 0)
    return push * arm[0], push * arm[1], push * arm[2] - gravity


def _unit(x, y, z):
    length = _safe_sqrt(x * x + y * y + z * z)
    positive = length > 0
    inv = jnp.where(positive, 1 / jnp.where(positive, length, 1), 0)
    return x * inv, y * inv, z * inv


def _project_velocity(p, v, mode: _Mode):
    """Drop the velocity along the hinge axis and along the arm, 3 components, m/s."""
    radial = _unit(*_arm(p, mode))
    v_axis = v[0] * mode.ax + v[1] * mode.ay
    w = (v[0] - v_axis * mode.ax, v[1] - v_axis * mode.ay, v[2])
    w_radial = w[0] * radial[0] + w[1] * radial[1] + w[2] * radial[2]
    return tuple(jnp.where(mode.active, wi - w_radial * ri, vi) for wi, ri, vi in zip(w, radial, v))


def _project_position(p, mode: _Mode, arm_length):
    """Put the CoM back at ``arm_length`` from the pivot (or hinge line), 3 components, m."""
    rx, ry = p[0] - mode.qx, p[1] - mode.qy
    along = rx * mode.ax + ry * mode.ay
    radial = _unit(rx - along * mode.ax, ry - along * mode.ay, p[2])
    base = (mode.qx + along * mode.ax, mode.qy + along * mode.ay, 0)
    return tuple(jnp.where(mode.active, bi + arm_length * ri, pi) for bi, ri, pi in zip(base, radial, p))


def _axpy(a, x, y):
    """y + a x over 3 components."""
    return tuple(yi + a * xi for xi, yi in zip(x, y))


def _rk4_step(p, v, h, mode, gravity, one):
    """One classical Runge-Kutta step of size h (s) in a fixed mode."""

    def accel(p, v):
        return _acceleration(p, v, mode, gravity)

    k1x, k1v = v, accel(p, v)
    k1v = _materialize(k1v, one)
    k2x = _axpy(0.5 * h, k1v, v)
    k2v = accel(_axpy(0.5 * h, k1x, p), k2x)
    k2v = _materialize(k2v, one)
    k3x = _axpy(0.5 * h, k2v, v)
    k3v = accel(_axpy(0.5 * h, k2x, p), k3x)
    k3v = _materialize(k3v, one)
    k4x = _axpy(h, k3v, v)
    k4v = accel(_axpy(h, k3x, p), k4x)
    p = tuple(pi + (h / 6) * (a + 2 * b + 2 * c + d) for pi, a, b, c, d in zip(p, k1x, k2x, k3x, k4x))
    v = tuple(vi + (h / 6) * (a + 2 * b + 2 * c + d) for vi, a, b, c, d in zip(v, k1v, k2v, k3v, k4v))
    return p, v


def _hermite(pos0, vel0, pos1, vel1, h, s):
    """Cubic Hermite position and velocity at fraction s of a step of h s (one component).

    Matches position and velocity at both ends, so the error is O(h^4) in
    position (linear interpolation would be O(h^2), visible in the energy).
    """
    s2, s3 = s * s, s * s * s
    pos = (
        (2 * s3 - 3 * s2 + 1) * pos0
        + (s3 - 2 * s2 + s) * h * vel0
        + (3 * s2 - 2 * s3) * pos1
        + (s3 - s2) * h * vel1
    )
    vel = (
        (6 * s2 - 6 * s) * (pos0 - pos1) / jnp.where(h > 0, h, 1)
        + (3 * s2 - 4 * s + 1) * vel0
        + (3 * s2 - 2 * s) * vel1
    )
    return pos, vel


def _crossing_fraction(z0, vz0, z1, vz1, h, height):
    """Fraction of the step at which the Hermite height curve reaches height.

    Starts from the linear guess and takes two Newton steps; meaningful when
    z0 > height >= z1.
    """
    drop = z0 - z1
    s = jnp.clip((z0 - height) / jnp.where(drop > 0, drop, 1), 0, 1)
    for _ in range(2):
        z, vz = _hermite(z0, vz0, z1, vz1, h, s)
        slope = vz * h  # dz/ds
        falling = slope < 0
        s = jnp.where(falling, s - (z - height) / jnp.where(falling, slope, -1), s)
        s = jnp.clip(s, 0, 1)
    return s


def _choose_mode(p, v, edges: list[_Edge], count, gravity, no_fall_margin, one):
    """The mode of the nearest boundary feature to the capture point of (p, v), whether it is caught, and the feature.

    Returns:
      (``_Mode``, bool: the capture point is inside the polygon by more than
      ``no_fall_margin``, ``_Nearest``).
    """
    root = jnp.sqrt(jnp.maximum(p[2], support._MIN_HEIGHT) / gravity)  # capture point xi = c + v / omega
    near = _nearest(p[0] + v[0] * root, p[1] + v[1] * root, edges, count, one)
    mode = _Mode(qx=near.pivot_x, qy=near.pivot_y, ax=near.axis_x, ay=near.axis_y, active=count > 0)
    return mode, near.signed_distance < -no_fall_margin, near


def _step_size(start, end_time, dt: float):
    """The size of the step that starts at ``start`` (s) on a grid of dt up to ``end_time``: 0 past it, and 0
    for a sliver (under ``_MIN_STEP_FRACTION`` of dt) that is roundoff."""
    size = jnp.clip(end_time - start, 0, dt)
    return jnp.where(size > _MIN_STEP_FRACTION * dt, size, 0)


def _initial_carry(p0, v0, edges: list[_Edge], count, touchdown_height, gravity, no_fall_margin):
    """The step loop's carry at time 0, and the initial ``_Nearest`` feature (for the initial pivot).

    The carry is ``(p, v, time, done, fell, caught, locked)``: the CoM state
    (3 scalars each), the time reached, s, three flags and the hinge ``_Mode``
    the fall has locked onto (``active`` False until it does).
    """
    _, _, initial = _choose_mode(p0, v0, edges, count, gravity, no_fall_margin, 1 + 0 * p0[2])
    landed_at_start = p0[2] <= touchdown_height
    zero = jnp.zeros_like(p0[2])
    no = jnp.zeros(jnp.shape(p0[2]), bool)
    unlocked = _Mode(zero, zero, zero, zero, no)
    return (p0, v0, zero, landed_at_start, landed_at_start, no, unlocked), initial


def _fall_step(carry, start, h, edges: list[_Edge], count, touchdown_height, gravity, no_fall_margin):
    """One step of ``predict_fall``'s loop: the carry of ``_initial_carry`` advanced from ``start`` by ``h`` s.

    Every value is a scalar per lane (the module docstring), so the same
    function runs under ``lax.scan`` and inside a Pallas kernel on a block
    of lanes (``mjxfall.kernels.pendulum_pallas``).
    """
    p, v, time, done, fell, caught, locked = carry
    one = 1 + 0 * p[2]  # for _materialize: traced, and shaped like the state
    found, recovered, near = _choose_mode(p, v, edges, count, gravity, no_fall_margin, one)
    # Once the body tips about an edge it keeps that hinge (the capture point then only moves
    # along the edge normal); a vertex pivot hands over to the edge whose region the capture
    # point enters. Re-choosing a hinge every step would chatter between it and its end vertex.
    mode = _Mode(*(jnp.where(locked.active, held, new) for held, new in zip(locked, found)))
    mode, p, v = _materialize((mode, p, v), one)
    hinge = _Mode(found.qx, found.qy, found.ax, found.ay, ~near.is_vertex & found.active)
    locked = _Mode(*(jnp.where(locked.active, held, new) for held, new in zip(locked, hinge)))
    v_start = _materialize(_project_velocity(p, v, mode), one)
    arm = _arm(p, mode)
    arm_length = _safe_sqrt(arm[0] * arm[0] + arm[1] * arm[1] + arm[2] * arm[2])
    new_p, new_v = _materialize(_rk4_step(p, v_start, h, mode, gravity, one), one)
    new_p = _project_position(new_p, mode, arm_length)
    new_v = _project_velocity(new_p, new_v, mode)
    new_p, new_v = _materialize((new_p, new_v), one)

    landed = new_p[2] <= touchdown_height
    fraction = _crossing_fraction(p[2], v_start[2], new_p[2], new_v[2], h, touchdown_height)
    fraction = jnp.where(landed, fraction, 1)
    fraction = _materialize(fraction, one)
    ends = [_hermite(a, b, c, d, h, fraction) for a, b, c, d in zip(p, v_start, new_p, new_v)]

    advance = ~done & ~recovered & (h > 0)
    p = tuple(jnp.where(advance, e[0], pi) for e, pi in zip(ends, p))
    v = tuple(jnp.where(advance, e[1], vi) for e, vi in zip(ends, v))
    time = jnp.where(advance, start + fraction * h, time)
    fell = fell | (advance & landed)
    caught = caught | (~done & recovered & (h > 0))
    done = done | ~advance | landed
    return (p, v, time, done, fell, caught, locked)


def predict_fall(
    com_pos: jax.Array,
    com_vel: jax.Array,
    polygon: jax.Array,
    polygon_mask: jax.Array,
    touchdown_height: jax.Array,
    *,
    dt: float = 0.005,
    n_steps: int = 300,
    max_time: jax.Array | None = None,
    gravity: float = 9.81,
    no_fall_margin: float = 0.0,
) -> FallPrediction:
    """Predict a fall with the point-mass inverted pendulum (DESIGN 3.3).

    Args:
      com_pos: (3,) world CoM position, m.
      com_vel: (3,) world CoM velocity, m/s.
      polygon: (M, 2) packed counter-clockwise support polygon in the ground
        plane z = 0, m (as from ``support.support_polygon``).
      polygon_mask: (M,) bool, its valid vertices. An empty polygon gives a
        free fall.
      touchdown_height: CoM height at which the fall has landed, m. A CoM
        starting at or below it has landed at time 0.
      dt: step size, s (static).
      n_steps: number of steps (static); the horizon is ``dt * n_steps``.
      max_time: optional scalar, s (may be traced): stop at
        ``min(max_time, horizon)`` even without touchdown, so a fall can be
        continued from ``final_pos``/``final_vel`` on another polygon.
      gravity: gravitational acceleration, m/s^2.
      no_fall_margin: the robot recovers while the capture point is inside
        the polygon by more than this, m.

    Returns:
      A ``FallPrediction``; its dtype follows the inputs. Under ``jit``, a
      caller that uses neither ``path_pos`` nor ``path_vel`` does not pay
      for recording them (the scan's per-step outputs are dead code).
    """
    dtype = jnp.result_type(com_pos, com_vel, polygon, float)
    com_pos = jnp.asarray(com_pos, dtype)
    com_vel = jnp.asarray(com_vel, dtype)
    polygon = jnp.asarray(polygon, dtype)
    touchdown_height = jnp.asarray(touchdown_height, dtype)
    horizon = dt * n_steps
    end_time = jnp.asarray(horizon if max_time is None else jnp.minimum(max_time, horizon), dtype)
    edges, count = _edge_list(polygon, polygon_mask)

    def step(carry, schedule):
        start, h = schedule
        carry = _fall_step(carry, start, h, edges, count, touchdown_height, gravity, no_fall_margin)
        return carry, (carry[0], carry[1])

    p0 = (com_pos[0], com_pos[1], com_pos[2])
    v0 = (com_vel[0], com_vel[1], com_vel[2])
    carry, initial = _initial_carry(p0, v0, edges, count, touchdown_height, gravity, no_fall_margin)
    # Step starts from the index, not a running sum, and no sliver steps from
    # roundoff at a max_time that is a multiple of dt.
    starts = jnp.arange(n_steps).astype(dtype) * dt
    sizes = _step_size(starts, end_time, dt)
    (p, v, time, _, falls, recovered, _), (path_p, path_v) = jax.lax.scan(step, carry, (starts, sizes))
    final_pos = jnp.stack(p)
    return FallPrediction(
        direction=_safe_angle(final_pos[:2] - com_pos[:2]),
        time=time,
        falls=falls,
        recovered=recovered,
        final_pos=final_pos,
        final_vel=jnp.stack(v),
        path_pos=jnp.concatenate([com_pos[None], jnp.stack(path_p, axis=-1)]),
        path_vel=jnp.concatenate([com_vel[None], jnp.stack(path_v, axis=-1)]),
        initial_pivot=jnp.stack([initial.px, initial.py]),
        initial_is_vertex=initial.is_vertex,
    )
