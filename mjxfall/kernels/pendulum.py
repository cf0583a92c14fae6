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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjxfall import _struct
from mjxfall.kernels import support

# A remaining time shorter than this fraction of dt is roundoff, not a step.
_MIN_STEP_FRACTION = 1e-3


@_struct.dataclass
class FallPrediction:
    """Outcome of one pendulum fall prediction.

    Attributes:
      direction: fall direction, rad in [-pi, pi): angle of the final minus
        initial CoM ground projection; 0 when the CoM did not move.
      time: time of touchdown, s; without touchdown, the time integrated until
        the integration stopped (0 when the robot does not fall at all).
      falls: bool, the CoM reached the touchdown height.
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


def _dot(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.sum(a * b, axis=-1)


@_struct.dataclass
class _Mode:
    """The constraint of one step.

    Attributes:
      pivot: (3,) a point of the pivot (the vertex, or a point of the edge's
        line) in the ground plane, m.
      axis: (3,) unit hinge axis along the edge; zero for a vertex pivot.
      active: bool, a pivot exists (False for an empty polygon: free fall).
    """

    pivot: jax.Array
    axis: jax.Array
    active: jax.Array


def _arm(pos: jax.Array, mode: _Mode) -> jax.Array:
    """Pivot-to-CoM vector normal to the hinge axis, (3,) m."""
    rel = pos - mode.pivot
    return rel - _dot(rel, mode.axis) * mode.axis


def _acceleration(pos: jax.Array, vel: jax.Array, mode: _Mode, gravity_vec: jax.Array) -> jax.Array:
    """CoM acceleration under gravity and the link force, (3,) m/s^2."""
    arm = _arm(pos, mode)
    vel_normal = vel - _dot(vel, mode.axis) * mode.axis
    arm_sq = _dot(arm, arm)
    usable = mode.active & (arm_sq > 0)
    # Link force per unit mass and arm length (positive pushes the CoM away
    # from the pivot) that keeps d^2/dt^2 |arm|^2 = 0.
    push = -(_dot(arm, gravity_vec) + _dot(vel_normal, vel_normal)) / jnp.where(usable, arm_sq, 1)
    return gravity_vec + jnp.where(usable, push, 0) * arm


def _project_velocity(pos: jax.Array, vel: jax.Array, mode: _Mode) -> jax.Array:
    """Drop the velocity along the hinge axis and along the arm, (3,) m/s."""
    radial = support._safe_unit(_arm(pos, mode), jnp.zeros_like(pos))
    projected = vel - _dot(vel, mode.axis) * mode.axis
    projected = projected - _dot(projected, radial) * radial
    return jnp.where(mode.active, projected, vel)


def _project_position(pos: jax.Array, mode: _Mode, arm_length: jax.Array) -> jax.Array:
    """Put the CoM back at ``arm_length`` from the pivot (or hinge line), (3,) m."""
    rel = pos - mode.pivot
    along = _dot(rel, mode.axis) * mode.axis
    radial = support._safe_unit(rel - along, jnp.zeros_like(pos))
    return jnp.where(mode.active, mode.pivot + along + arm_length * radial, pos)


def _rk4_step(pos, vel, h, mode, gravity_vec):
    """One classical Runge-Kutta step of size h (s) in a fixed mode."""

    def accel(p, v):
        return _acceleration(p, v, mode, gravity_vec)

    k1x, k1v = vel, accel(pos, vel)
    k2x = vel + 0.5 * h * k1v
    k2v = accel(pos + 0.5 * h * k1x, k2x)
    k3x = vel + 0.5 * h * k2v
    k3v = accel(pos + 0.5 * h * k2x, k3x)
    k4x = vel + h * k3v
    k4v = accel(pos + h * k3x, k4x)
    pos = pos + (h / 6) * (k1x + 2 * k2x + 2 * k3x + k4x)
    vel = vel + (h / 6) * (k1v + 2 * k2v + 2 * k3v + k4v)
    return pos, vel


def _hermite(pos0, vel0, pos1, vel1, h, s):
    """Cubic Hermite position and velocity at fraction s of a step of h s.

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


def _crossing_fraction(pos0, vel0, pos1, vel1, h, height):
    """Fraction of the step at which the Hermite height curve reaches height.

    Starts from the linear guess and takes two Newton steps; meaningful when
    pos0[2] > height >= pos1[2].
    """
    drop = pos0[2] - pos1[2]
    s = jnp.clip((pos0[2] - height) / jnp.where(drop > 0, drop, 1), 0, 1)
    for _ in range(2):
        z, vz = _hermite(pos0[2], vel0[2], pos1[2], vel1[2], h, s)
        slope = vz * h  # dz/ds
        falling = slope < 0
        s = jnp.where(falling, s - (z - height) / jnp.where(falling, slope, -1), s)
        s = jnp.clip(s, 0, 1)
    return s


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
      A ``FallPrediction``; its dtype follows the inputs.
    """
    dtype = jnp.result_type(com_pos, com_vel, polygon, float)
    com_pos = jnp.asarray(com_pos, dtype)
    com_vel = jnp.asarray(com_vel, dtype)
    polygon = jnp.asarray(polygon, dtype)
    touchdown_height = jnp.asarray(touchdown_height, dtype)
    gravity_vec = jnp.array([0.0, 0.0, -gravity], dtype)
    horizon = dt * n_steps
    end_time = jnp.asarray(horizon if max_time is None else jnp.minimum(max_time, horizon), dtype)

    edges = support._polygon_edges(polygon, polygon_mask)
    zero = jnp.zeros((), dtype)

    def choose_mode(pos, vel):
        capture = support.capture_point(pos, vel, gravity)
        near = support._nearest_on_edges(capture, edges)
        vertex_pivot = polygon[near.vertex]
        pivot_xy = jnp.where(near.is_vertex, vertex_pivot, edges.start[near.edge])
        axis_xy = jnp.where(near.is_vertex, 0, edges.unit[near.edge])
        mode = _Mode(
            pivot=jnp.concatenate([pivot_xy, zero[None]]),
            axis=jnp.concatenate([axis_xy, zero[None]]),
            active=edges.count > 0,
        )
        recovered = near.signed_distance < -no_fall_margin
        return mode, recovered, near

    def step(carry, index):
        pos, vel, time, done, fell, locked = carry
        found, recovered, near = choose_mode(pos, vel)
        # Once the body tips about an edge it keeps that hinge (the capture point then only moves
        # along the edge normal); a vertex pivot hands over to the edge whose region the capture
        # point enters. Re-choosing a hinge every step would chatter between it and its end vertex.
        mode = jax.tree.map(lambda held, new: jnp.where(locked.active, held, new), locked, found)
        hinge = ~near.is_vertex & found.active
        locked = jax.tree.map(
            lambda held, new: jnp.where(locked.active, held, new),
            locked,
            _Mode(pivot=found.pivot, axis=found.axis, active=hinge),
        )
        # Step start from the index, not a running sum, and no sliver steps
        # from roundoff at a max_time that is a multiple of dt.
        start = index.astype(dtype) * dt
        h = jnp.clip(end_time - start, 0, dt)
        h = jnp.where(h > _MIN_STEP_FRACTION * dt, h, 0)
        vel_start = _project_velocity(pos, vel, mode)
        arm_length = support._safe_norm(_arm(pos, mode))
        new_pos, new_vel = _rk4_step(pos, vel_start, h, mode, gravity_vec)
        new_pos = _project_position(new_pos, mode, arm_length)
        new_vel = _project_velocity(new_pos, new_vel, mode)

        landed = new_pos[2] <= touchdown_height
        fraction = _crossing_fraction(pos, vel_start, new_pos, new_vel, h, touchdown_height)
        fraction = jnp.where(landed, fraction, 1)
        new_pos, new_vel = _hermite(pos, vel_start, new_pos, new_vel, h, fraction)

        advance = ~done & ~recovered & (h > 0)
        pos = jnp.where(advance, new_pos, pos)
        vel = jnp.where(advance, new_vel, vel)
        time = jnp.where(advance, start + fraction * h, time)
        fell = fell | (advance & landed)
        done = done | ~advance | landed
        return (pos, vel, time, done, fell, locked), (pos, vel)

    _, _, initial = choose_mode(com_pos, com_vel)
    landed_at_start = com_pos[2] <= touchdown_height
    unlocked = _Mode(pivot=jnp.zeros(3, dtype), axis=jnp.zeros(3, dtype), active=jnp.asarray(False))
    carry = (com_pos, com_vel, zero, landed_at_start, landed_at_start, unlocked)
    (final_pos, final_vel, time, _, falls, _), (path_pos, path_vel) = jax.lax.scan(
        step, carry, jnp.arange(n_steps)
    )
    return FallPrediction(
        direction=_safe_angle(final_pos[:2] - com_pos[:2]),
        time=time,
        falls=falls,
        final_pos=final_pos,
        final_vel=final_vel,
        path_pos=jnp.concatenate([com_pos[None], path_pos]),
        path_vel=jnp.concatenate([com_vel[None], path_vel]),
        initial_pivot=initial.point,
        initial_is_vertex=initial.is_vertex,
    )
