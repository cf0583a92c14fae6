"""Support polygon geometry (DESIGN 3.3).

Sole rectangles, the convex hull of the soles in contact, the capture point,
and the boundary feature (edge or vertex) of the polygon nearest a point.

Polygons are fixed-size: ``vertices`` (M, 2) in m with a boolean ``mask``
(M,); the ``n`` valid vertices come first, counter-clockwise, and edge ``k``
runs from valid vertex ``k`` to valid vertex ``(k + 1) mod n``. The polygon
lies in the ground plane z = 0 of the world frame (z up).

Tolerances are absolute lengths in m, chosen for coordinates of a few metres
about the origin (the planner's ground frame), also in float32.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjxfall import _struct

# Points closer than this are one point, and a point this close to a line is
# on it (hull construction, nearest-edge ties), m.
_LENGTH_TOL = 1e-6
# Edges shorter than this have no direction of their own, m.
_DEGENERATE_LENGTH = 1e-9
# An edge parameter this close to 0 or 1 means the nearest point is a vertex.
_VERTEX_T_TOL = 1e-6
# Lowest CoM height used in omega = sqrt(g / z), m; keeps z <= 0 finite.
_MIN_HEIGHT = 1e-6


def _cross(a: jax.Array, b: jax.Array) -> jax.Array:
    """z component of the cross product of 2-D vectors, over the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _safe_norm(x: jax.Array, axis: int = -1) -> jax.Array:
    """Euclidean norm over ``axis`` with a zero (not NaN) gradient at 0."""
    squared = jnp.sum(x * x, axis=axis)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1)), 0)


def _safe_unit(x: jax.Array, fallback: jax.Array) -> jax.Array:
    """x / |x| over the last axis, ``fallback`` where x is zero; NaN-free gradient."""
    length = _safe_norm(x)
    positive = (length > 0)[..., None]
    return jnp.where(positive, x / jnp.where(positive, length[..., None], 1), fallback)


def sole_corners(center: jax.Array, yaw: jax.Array, half_extents: jax.Array) -> jax.Array:
    """Corners of a sole rectangle, counter-clockwise.

    Leading batch dimensions broadcast (``(..., 2), (...), (..., 2)`` gives
    ``(..., 4, 2)``).

    Args:
      center: (2,) sole centre in the ground plane, m.
      yaw: scalar sole yaw, rad (counter-clockwise from +x).
      half_extents: (2,) half length along the sole's own x axis and half
        width, m.

    Returns:
      (4, 2) corners, m: back-right, front-right, front-left, back-left in the
      sole's frame.
    """
    center = jnp.asarray(center)
    dtype = jnp.result_type(center, yaw, half_extents, float)
    signs = jnp.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype)
    local = signs * jnp.asarray(half_extents, dtype)[..., None, :]
    cos = jnp.cos(jnp.asarray(yaw, dtype))[..., None]
    sin = jnp.sin(jnp.asarray(yaw, dtype))[..., None]
    x = cos * local[..., 0] - sin * local[..., 1]
    y = sin * local[..., 0] + cos * local[..., 1]
    return jnp.asarray(center, dtype)[..., None, :] + jnp.stack([x, y], axis=-1)


def _convex_hull(points: jax.Array, valid: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Convex hull of the valid points, packed counter-clockwise.

    Point i is a hull vertex iff for some other point j, every point lies left
    of the line i -> j or on it ahead of i (O(N^3) tests, fine for N = 4 feet
    x 4 corners). A point inside a hull edge fails this (the edge's other end
    lies behind it on the line), so collinear points are dropped; duplicates
    are dropped first.

    Args:
      points: (N, 2) points, m.
      valid: (N,) bool, which points take part.

    Returns:
      vertices (N, 2) and mask (N,) as described in the module docstring;
      padding rows repeat the first vertex.
    """
    n = points.shape[0]
    index = jnp.arange(n)
    diff = points[None, :, :] - points[:, None, :]  # diff[i, j] = p_j - p_i
    dist = _safe_norm(diff)
    earlier = index[None, :] < index[:, None]
    duplicate = jnp.any(valid[None, :] & earlier & (dist <= _LENGTH_TOL), axis=1)
    unique = valid & ~duplicate

    # Line i -> j against point k: signed offset left of the line, and the
    # position along it from i, both in m.
    line_length = jnp.where(dist > 0, dist, 1)[:, :, None]
    offset = _cross(diff[:, :, None, :], diff[:, None, :, :]) / line_length
    along = jnp.sum(diff[:, :, None, :] * diff[:, None, :, :], axis=-1) / line_length
    point_ok = (offset > _LENGTH_TOL) | ((offset >= -_LENGTH_TOL) & (along >= -_LENGTH_TOL))
    all_ok = jnp.all(point_ok | ~unique[None, None, :], axis=2)
    supporting = all_ok & unique[:, None] & unique[None, :] & (dist > _LENGTH_TOL)
    on_hull = jnp.any(supporting, axis=1)
    # A single distinct point has no such line but is its own hull.
    on_hull = jnp.where(jnp.any(supporting), on_hull, unique)

    count = jnp.sum(on_hull)
    centroid = jnp.sum(jnp.where(on_hull[:, None], points, 0), axis=0) / jnp.maximum(count, 1)
    rel = jax.lax.stop_gradient(points - centroid)
    angle = jnp.arctan2(rel[:, 1], rel[:, 0])
    key = jnp.where(on_hull, angle, 4.0)  # 4 > pi: padding sorts last
    order = jnp.argsort(key, stable=True)
    vertices = points[order]
    mask = on_hull[order]
    vertices = jnp.where(mask[:, None], vertices, vertices[0])
    return vertices, mask


def support_polygon(
    sole_centers: jax.Array,
    sole_yaws: jax.Array,
    sole_half_extents: jax.Array,
    in_contact: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Support polygon: convex hull of the corners of the soles in contact.

    Args:
      sole_centers: (F, 2) sole centres, m.
      sole_yaws: (F,) sole yaws, rad.
      sole_half_extents: (F, 2) half length and half width of each sole, m.
      in_contact: (F,) bool, which soles touch the ground.

    Returns:
      vertices: (4F, 2) hull vertices, m; the valid ones first,
        counter-clockwise; padding rows repeat the first vertex.
      mask: (4F,) bool, True for the valid vertices; all False when no sole is
        in contact.
    """
    corners = sole_corners(sole_centers, sole_yaws, sole_half_extents)
    points = corners.reshape(-1, 2)
    valid = jnp.repeat(jnp.asarray(in_contact, bool), 4)
    return _convex_hull(points, valid)


def capture_point(com_pos: jax.Array, com_vel: jax.Array, gravity: float = 9.81) -> jax.Array:
    """Instantaneous capture point xi = c_xy + v_xy / omega, omega = sqrt(g / c_z).

    Args:
      com_pos: (3,) CoM position, m.
      com_vel: (3,) CoM velocity, m/s.
      gravity: gravitational acceleration, m/s^2.

    Returns:
      (2,) capture point in the ground plane, m. Heights below 1 um are
      treated as 1 um.
    """
    height = jnp.maximum(com_pos[2], _MIN_HEIGHT)
    return com_pos[:2] + com_vel[:2] * jnp.sqrt(height / gravity)


@_struct.dataclass
class BoundaryPoint:
    """The point of a polygon's boundary nearest a query point.

    Attributes:
      point: (2,) nearest boundary point, m.
      edge: int32 index of its edge (edge k runs from valid vertex k to valid
        vertex k + 1 mod n). When the nearest point is a vertex, the adjacent
        edge whose line the query point is farthest outside of.
      t: edge parameter of ``point`` in [0, 1].
      is_vertex: bool, the nearest point is a vertex (the query point lies in
        that vertex's normal cone).
      vertex: int32 index of that vertex; meaningful when ``is_vertex``.
      outward_normal: (2,) unit outward normal of ``edge``. For a polygon of a
        single point, the unit vector from it to the query point ((1, 0) when
        they coincide).
      signed_distance: distance from the query point to the boundary, m;
        negative inside, positive outside, +inf for an empty polygon. Polygons
        of one or two vertices have no inside.
    """

    point: jax.Array
    edge: jax.Array
    t: jax.Array
    is_vertex: jax.Array
    vertex: jax.Array
    outward_normal: jax.Array
    signed_distance: jax.Array


@_struct.dataclass
class _Edges:
    """Per-edge data of a packed polygon, computed once per polygon.

    Attributes:
      start: (M, 2) first vertex of each edge, m.
      delta: (M, 2) end minus start, m.
      length: (M,) edge length, m.
      unit: (M, 2) unit direction, zero for degenerate edges.
      normal: (M, 2) unit outward normal (right of the direction), zero for
        degenerate edges.
      proper: (M,) bool, valid and not degenerate.
      valid: (M,) bool, the edge exists (k < n).
      next_vertex: (M,) int32 index of each edge's end vertex.
      count: int32 number of valid vertices n.
    """

    start: jax.Array
    delta: jax.Array
    length: jax.Array
    unit: jax.Array
    normal: jax.Array
    proper: jax.Array
    valid: jax.Array
    next_vertex: jax.Array
    count: jax.Array


def _polygon_edges(vertices: jax.Array, mask: jax.Array) -> _Edges:
    """Edge data of a polygon given as (M, 2) packed vertices and (M,) mask."""
    m = vertices.shape[0]
    count = jnp.sum(mask).astype(jnp.int32)
    index = jnp.arange(m, dtype=jnp.int32)
    next_vertex = jnp.where(index + 1 < count, index + 1, 0).astype(jnp.int32)
    delta = vertices[next_vertex] - vertices
    length = _safe_norm(delta)
    valid = index < count
    proper = valid & (length > _DEGENERATE_LENGTH)
    unit = jnp.where(proper[:, None], delta / jnp.where(proper, length, 1)[:, None], 0)
    normal = jnp.stack([unit[:, 1], -unit[:, 0]], axis=-1)
    return _Edges(
        start=vertices,
        delta=delta,
        length=length,
        unit=unit,
        normal=normal,
        proper=proper,
        valid=valid,
        next_vertex=next_vertex,
        count=count,
    )


def _nearest_on_edges(point: jax.Array, edges: _Edges) -> BoundaryPoint:
    """nearest_boundary_point on precomputed edges: O(M) per query point."""
    dtype = edges.start.dtype
    rel = point - edges.start
    t_raw = jnp.where(
        edges.proper,
        jnp.sum(rel * edges.unit, axis=-1) / jnp.where(edges.proper, edges.length, 1),
        0,
    )
    t = jnp.clip(t_raw, 0, 1)
    closest = edges.start + t[:, None] * edges.delta
    dist = _safe_norm(point - closest)
    fallback = jnp.array([1.0, 0.0], dtype)
    normal = jnp.where(edges.proper[:, None], edges.normal, _safe_unit(rel, fallback))
    line_offset = jnp.where(edges.proper, jnp.sum(rel * edges.normal, axis=-1), dist)

    inf = jnp.array(jnp.inf, dtype)
    min_dist = jnp.min(jnp.where(edges.valid, dist, inf))
    # Among (near-)ties, e.g. the two edges at a vertex or the two sides of a
    # segment, the edge whose line faces the point gives the right normal.
    candidate = edges.valid & (dist <= min_dist + _LENGTH_TOL)
    edge = jnp.argmax(jnp.where(candidate, line_offset, -inf)).astype(jnp.int32)

    t_edge = t_raw[edge]
    is_vertex = (t_edge <= _VERTEX_T_TOL) | (t_edge >= 1 - _VERTEX_T_TOL) | ~edges.proper[edge]
    vertex = jnp.where(t[edge] < 0.5, edge, edges.next_vertex[edge]).astype(jnp.int32)

    inside = (edges.count >= 3) & jnp.all(~edges.proper | (line_offset <= 0))
    signed = jnp.where(inside, -min_dist, min_dist)
    return BoundaryPoint(
        point=closest[edge],
        edge=edge,
        t=t[edge],
        is_vertex=is_vertex,
        vertex=vertex,
        outward_normal=normal[edge],
        signed_distance=signed,
    )


def nearest_boundary_point(point: jax.Array, vertices: jax.Array, mask: jax.Array) -> BoundaryPoint:
    """The boundary feature of a convex polygon nearest a 2-D point.

    Args:
      point: (2,) query point, m.
      vertices: (M, 2) packed counter-clockwise polygon vertices, m (as from
        ``support_polygon``).
      mask: (M,) bool, the valid vertices (packed first).

    Returns:
      A ``BoundaryPoint``. Polygons of one or two valid vertices (a point, a
      segment) work and give finite values; an empty polygon gives
      ``signed_distance = +inf``.
    """
    vertices = jnp.asarray(vertices)
    point = jnp.asarray(point, jnp.result_type(point, vertices, float))
    return _nearest_on_edges(point, _polygon_edges(vertices.astype(point.dtype), mask))


def polygon_signed_distance(point: jax.Array, vertices: jax.Array, mask: jax.Array) -> jax.Array:
    """Distance from a 2-D point to a convex polygon's boundary, m.

    Args:
      point: (2,) query point, m.
      vertices: (M, 2) packed counter-clockwise polygon vertices, m.
      mask: (M,) bool, the valid vertices.

    Returns:
      Scalar, negative inside, positive outside, +inf for an empty polygon.
    """
    return nearest_boundary_point(point, vertices, mask).signed_distance
