"""Safe fall regions among circular objects (DESIGN 3.1).

The robot is a circle of radius ``robot_radius`` about its CoM ground
projection. Growing every object by that radius shrinks the robot to a point
at the origin (configuration space). A grown object at distance d with radius
R hides the arc of directions centred on it with half-width asin(R / d); the
safe fall regions are what is left of the circle of directions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjxfall import _struct
from mjxfall.kernels.angles import TWO_PI, mod_2pi, safe_atan2, safe_norm

# Arc-endpoint comparisons tolerate this much rounding (rad); gaps narrower
# than it are treated as closed (two grown objects touching).
ANGLE_EPS = 1e-5


@_struct.dataclass
class BlockedArcs:
    """Directions hidden by each object, one arc per input row.

    Attributes:
      centre: (N,) direction of the object from the origin, rad in [0, 2*pi).
      half_width: (N,) half-width of the hidden arc, rad in [0, pi/2].
      counted: (N,) bool, the object is real (r > 0) and within reach.
    """

    centre: jax.Array
    half_width: jax.Array
    counted: jax.Array


@_struct.dataclass
class SafeRegions:
    """Safe fall regions on the circle of directions, fixed size N.

    A region runs counter-clockwise from ``start`` over ``width``. At most one
    region per object; rows with ``valid`` False are padding.

    Attributes:
      start: (N,) rad in [0, 2*pi).
      width: (N,) rad in (0, 2*pi].
      valid: (N,) bool.
    """

    start: jax.Array
    width: jax.Array
    valid: jax.Array

    @property
    def bisector(self) -> jax.Array:
        """(N,) direction halfway through each region, rad in [0, 2*pi)."""
        return mod_2pi(self.start + 0.5 * self.width)

    @property
    def count(self) -> jax.Array:
        """Number of valid regions (int32 scalar)."""
        return jnp.sum(self.valid.astype(jnp.int32), axis=-1)


def blocked_arcs(objects, robot_radius, robot_height, reach_factor=1.5) -> BlockedArcs:
    """The arc of fall directions each object blocks.

    Args:
      objects: (N, 3) rows ``[x, y, r]`` in metres relative to the CoM ground
        projection; rows with r <= 0 are padding.
      robot_radius: radius of the robot circle, m.
      robot_height: standing height, m; objects whose grown circle comes
        nearer than ``reach_factor * robot_height`` count.
      reach_factor: reach in robot heights.

    Returns:
      BlockedArcs with N rows.
    """
    objects = jnp.asarray(objects)
    x, y, r = objects[:, 0], objects[:, 1], objects[:, 2]
    grown = r + robot_radius
    dist = safe_norm(objects[:, :2])
    reach = reach_factor * robot_height
    counted = (r > 0) & (dist - grown <= reach)
    # asin(R/d) has an infinite slope at R = d; above a ratio of 1 - 1e-6 the
    # arc is the half circle, and the clipped branch keeps the gradient finite.
    ratio = grown / jnp.maximum(dist, 1e-12)
    limit = 1.0 - 1e-6
    inside = ratio >= limit
    half_width = jnp.where(inside, 0.5 * jnp.pi, jnp.arcsin(jnp.where(inside, 0.5, ratio)))
    centre = mod_2pi(safe_atan2(y, x))
    return BlockedArcs(centre=centre, half_width=half_width.astype(centre.dtype), counted=counted)


def safe_fall_regions(objects, robot_radius, robot_height, reach_factor=1.5) -> SafeRegions:
    """Safe fall regions: the circle minus the union of blocked arcs.

    Every region starts at the counter-clockwise end of some blocked arc that
    no other arc covers, and runs to the nearest arc start beyond it, so one
    candidate region per object suffices and the result has fixed size N.

    Args:
      objects: (N, 3) rows ``[x, y, r]``, m, relative to the CoM ground
        projection; r <= 0 rows are padding. N may be 0.
      robot_radius: robot circle radius, m (half the maximum leg spread).
      robot_height: standing height, m.
      reach_factor: objects nearer than this many robot heights count.

    Returns:
      SafeRegions of size max(N, 1). No counted object: one region of width
      2*pi starting at 0. Everything blocked: no valid region.
    """
    objects = jnp.asarray(objects)
    if objects.shape[0] == 0:
        objects = jnp.zeros((1, 3), dtype=objects.dtype)
    arcs = blocked_arcs(objects, robot_radius, robot_height, reach_factor)
    arc_start = mod_2pi(arcs.centre - arcs.half_width)
    arc_end = mod_2pi(arcs.centre + arcs.half_width)
    arc_width = 2.0 * arcs.half_width
    n = objects.shape[0]
    others = ~jnp.eye(n, dtype=bool) & arcs.counted[None, :]

    # covered[i, k]: end of arc i lies in [start_k, end_k - eps) of another arc k.
    offset = mod_2pi(arc_end[:, None] - arc_start[None, :])
    covered = jnp.any(others & (offset < arc_width[None, :] - ANGLE_EPS), axis=1)
    # Distance from the end of arc i counter-clockwise to the next arc start.
    to_next = mod_2pi(arc_start[None, :] - arc_end[:, None])
    to_next = jnp.where(arcs.counted[None, :], to_next, TWO_PI)
    # Arc i's own start is 2*pi - width_i away; guard its rounding to ~0.
    to_next = jnp.where(jnp.eye(n, dtype=bool), TWO_PI - arc_width[:, None], to_next)
    gap = jnp.min(to_next, axis=1)
    candidate = arcs.counted & ~covered & (gap > ANGLE_EPS)
    # Arcs sharing an end (to rounding) would report the same region twice.
    same_end = jnp.abs(mod_2pi(arc_end[:, None] - arc_end[None, :] + jnp.pi) - jnp.pi) <= ANGLE_EPS
    earlier = jnp.tril(jnp.ones((n, n), dtype=bool), k=-1)
    duplicate = jnp.any(same_end & earlier & candidate[None, :], axis=1)
    valid = candidate & ~duplicate

    none_counted = ~jnp.any(arcs.counted)
    first = jnp.arange(n) == 0
    start = jnp.where(none_counted, 0.0, jnp.where(valid, arc_end, 0.0)).astype(arc_end.dtype)
    width = jnp.where(none_counted, jnp.where(first, TWO_PI, 0.0), jnp.where(valid, gap, 0.0)).astype(arc_end.dtype)
    valid = jnp.where(none_counted, first, valid)
    return SafeRegions(start=start, width=width, valid=valid)
