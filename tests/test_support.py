"""Support polygon geometry against numpy references (DESIGN 3.3)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxfall.kernels.support import (
    capture_point,
    nearest_boundary_point,
    polygon_signed_distance,
    sole_corners,
    support_polygon,
)

# One compile per function: every call is padded to these batch sizes.
_polygons = jax.jit(jax.vmap(support_polygon))
_nearest = jax.jit(jax.vmap(nearest_boundary_point))
_signed_distance = jax.jit(jax.vmap(polygon_signed_distance))
_distance_grad = jax.jit(jax.vmap(jax.grad(polygon_signed_distance)))
POLYGON_BATCH = 64
QUERY_BATCH = 256

POINT_TOL = 1e-5  # m, float32 geometry
HALF = np.array([0.11, 0.05])  # sole half length, half width, m


def _np_corners(center, yaw, half):
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    return local @ rot.T + center


def _np_hull(points, tol=1e-9):
    """Andrew's monotone chain, counter-clockwise, without collinear points."""
    pts = sorted({(round(x, 9), round(y, 9)) for x, y in points})
    if len(pts) <= 2:
        return np.array(pts)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= tol:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= tol:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def _same_set(a, b, tol=POINT_TOL):
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return bool(np.all(d.min(axis=1) < tol) and np.all(d.min(axis=0) < tol))


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _signed_area(v):
    x, y = v[:, 0], v[:, 1]
    return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)


def _pad(arrays, size):
    n = len(arrays[0])
    assert n <= size
    return [np.concatenate([a, np.repeat(a[:1], size - n, 0)]) for a in arrays], n


def _run_polygons(centers, yaws, halves, contact):
    (centers, yaws, halves, contact), n = _pad(
        [np.asarray(centers, float), np.asarray(yaws, float), np.asarray(halves, float), np.asarray(contact)],
        POLYGON_BATCH,
    )
    v, m = _polygons(
        jnp.asarray(centers, jnp.float32),
        jnp.asarray(yaws, jnp.float32),
        jnp.asarray(halves, jnp.float32),
        jnp.asarray(contact),
    )
    return np.asarray(v)[:n], np.asarray(m)[:n]


def _queries(points, verts, masks):
    (points, verts, masks), n = _pad([np.asarray(points), np.asarray(verts), np.asarray(masks)], QUERY_BATCH)
    return (jnp.asarray(points, jnp.float32), jnp.asarray(verts, jnp.float32), jnp.asarray(masks)), n


def _run_nearest(points, verts, masks):
    args, n = _queries(points, verts, masks)
    return jax.tree.map(lambda x: np.asarray(x)[:n], _nearest(*args))


def _run_distance_grad(points, verts, masks):
    args, n = _queries(points, verts, masks)
    return np.asarray(_distance_grad(*args))[:n]


def _check_packed_ccw(v, m):
    """Valid vertices first, strictly convex counter-clockwise turns."""
    n = int(m.sum())
    assert np.all(m[:n]) and not np.any(m[n:])
    poly = v[:n]
    if n >= 3:
        assert _signed_area(poly) > 0
        turns = _cross(np.roll(poly, -1, 0) - poly, np.roll(poly, -2, 0) - np.roll(poly, -1, 0))
        assert np.all(turns > 0), turns
    if n < len(m):
        # Padding repeats a valid vertex, so nothing downstream sees garbage.
        assert np.allclose(v[n:], v[0])


def test_sole_corners_counter_clockwise():
    yaw = 0.4
    corners = np.asarray(sole_corners(jnp.array([0.3, -0.2]), jnp.array(yaw), jnp.asarray(HALF)))
    np.testing.assert_allclose(corners, _np_corners(np.array([0.3, -0.2]), yaw, HALF), atol=1e-6)
    assert _signed_area(corners) == pytest.approx(4 * HALF[0] * HALF[1], rel=1e-5)


def test_two_soles_expected_hulls():
    hx, hy = HALF
    cases = [
        # Side by side, aligned: the two inner edges and the collinear
        # front/back corners drop out, leaving the outer 4 corners.
        (((0.0, 0.1), (0.0, -0.1)), (0.0, 0.0),
         [(hx, -0.1 - hy), (hx, 0.1 + hy), (-hx, 0.1 + hy), (-hx, -0.1 - hy)]),
        # Left sole 5 cm ahead: 6 vertices.
        (((0.05, 0.1), (0.0, -0.1)), (0.0, 0.0),
         [(-hx, -0.1 - hy), (hx, -0.1 - hy), (0.05 + hx, 0.1 - hy),
          (0.05 + hx, 0.1 + hy), (0.05 - hx, 0.1 + hy), (-hx, -0.1 + hy)]),
        # Overlapping soles 45 degrees apart: an octagon of all 8 corners.
        (((0.0, 0.0), (0.03, 0.0)), (0.0, np.pi / 4), None),
        # Both soles in one place: duplicate corners count once.
        (((0.02, 0.01), (0.02, 0.01)), (0.3, 0.3),
         _np_corners(np.array([0.02, 0.01]), 0.3, HALF)),
        # Soles meeting corner to corner, so two corners coincide: 6 vertices.
        (((0.0, 0.1), (2 * hx, 0.1 - 2 * hy)), (0.0, 0.0),
         [(-hx, 0.1 - hy), (hx, 0.1 - 2 * hy - hy), (3 * hx, 0.1 - 3 * hy),
          (3 * hx, 0.1 - hy), (hx, 0.1 + hy), (-hx, 0.1 + hy)]),
    ]
    centers = np.array([c for c, _, _ in cases])
    yaws = np.array([y for _, y, _ in cases])
    halves = np.broadcast_to(np.array([[0.1, 0.1]] * 2), (len(cases), 2, 2)).copy()
    halves[[0, 1, 3, 4]] = HALF
    v, m = _run_polygons(centers, yaws, halves, np.ones((len(cases), 2), bool))
    for k, (c, y, expected) in enumerate(cases):
        if expected is None:
            expected = np.concatenate([_np_corners(np.array(c[i]), y[i], halves[k, i]) for i in range(2)])
        assert int(m[k].sum()) == len(expected), k
        assert _same_set(v[k][m[k]], expected), (k, v[k][m[k]])
        _check_packed_ccw(v[k], m[k])


@pytest.mark.parametrize("n_feet", [2, 3])
def test_random_hulls_match_monotone_chain(n_feet):
    rng = np.random.default_rng(n_feet)
    batch = 64
    centers = rng.uniform(-0.25, 0.25, (batch, n_feet, 2))
    yaws = rng.uniform(-np.pi, np.pi, (batch, n_feet))
    halves = rng.uniform(0.02, 0.15, (batch, n_feet, 2))
    contact = rng.random((batch, n_feet)) < 0.7
    contact[np.arange(batch), rng.integers(0, n_feet, batch)] = True
    v, m = _run_polygons(centers, yaws, halves, contact)
    for k in range(batch):
        points = np.concatenate(
            [_np_corners(centers[k, i], yaws[k, i], halves[k, i]) for i in range(n_feet) if contact[k, i]]
        )
        expected = _np_hull(points)
        assert _same_set(v[k][m[k]], expected), k
        _check_packed_ccw(v[k], m[k])


def test_one_and_no_foot_in_contact():
    centers = np.array([[(0.0, 0.1), (0.02, -0.1)]] * 3)
    yaws = np.array([(0.1, -0.3)] * 3)
    halves = np.broadcast_to(HALF, (3, 2, 2))
    contact = np.array([(True, False), (False, True), (False, False)])
    v, m = _run_polygons(centers, yaws, halves, contact)
    for k, foot in enumerate([0, 1]):
        assert int(m[k].sum()) == 4
        assert _same_set(v[k][m[k]], _np_corners(centers[k, foot], yaws[k, foot], HALF))
        _check_packed_ccw(v[k], m[k])
    assert not m[2].any()
    assert np.all(np.isfinite(v[2]))


def test_capture_point_closed_form():
    pos = jnp.array([0.1, -0.2, 0.8])
    vel = jnp.array([0.5, 0.3, -0.1])
    omega = np.sqrt(9.81 / 0.8)
    np.testing.assert_allclose(capture_point(pos, vel), [0.1 + 0.5 / omega, -0.2 + 0.3 / omega], rtol=1e-6)
    np.testing.assert_allclose(
        capture_point(pos, vel, gravity=3.7), [0.1 + 0.5 * np.sqrt(0.8 / 3.7), -0.2 + 0.3 * np.sqrt(0.8 / 3.7)],
        rtol=1e-6,
    )


# --- Distances: random convex polygons against dense boundary sampling. ---

M = 8  # vertex slots of a two-foot polygon


def _random_polygons(rng, count):
    """Packed (count, M, 2) polygons from hulls of 3-8 random points."""
    verts = np.zeros((count, M, 2))
    mask = np.zeros((count, M), bool)
    for k in range(count):
        while True:
            hull = _np_hull(rng.uniform(-0.3, 0.3, (rng.integers(3, M + 1), 2)))
            if len(hull) >= 3:
                break
        verts[k, : len(hull)] = hull
        verts[k, len(hull):] = hull[0]
        mask[k, : len(hull)] = True
    return verts, mask


def _dense_boundary(poly, per_edge=4000):
    s = np.linspace(0, 1, per_edge, endpoint=False)[:, None]
    nxt = np.roll(poly, -1, 0)
    return np.concatenate([a + s * (b - a) for a, b in zip(poly, nxt)])


def _np_inside(point, poly):
    nxt = np.roll(poly, -1, 0)
    return bool(np.all(_cross(nxt - poly, point - poly) > 0))


@pytest.fixture(scope="module")
def random_queries():
    rng = np.random.default_rng(7)
    n_poly, per_poly = 8, 32
    verts, mask = _random_polygons(rng, n_poly)
    verts = np.repeat(verts, per_poly, 0)
    mask = np.repeat(mask, per_poly, 0)
    points = rng.uniform(-0.5, 0.5, (n_poly * per_poly, 2))
    near = _run_nearest(points, verts, mask)
    args, _ = _queries(points, verts, mask)
    signed = np.asarray(_signed_distance(*args))
    return points, verts, mask, near, signed


def test_signed_distance_matches_brute_force(random_queries):
    points, verts, mask, near, signed = random_queries
    np.testing.assert_allclose(signed, near.signed_distance, atol=1e-6)
    n_inside = 0
    for k, p in enumerate(points):
        poly = verts[k][mask[k]]
        boundary = _dense_boundary(poly)
        distance = np.min(np.linalg.norm(boundary - p, axis=1))
        inside = _np_inside(p, poly)
        n_inside += inside
        # Sampling spacing is < 0.2 mm, so the sampled minimum is within 0.1 mm.
        assert signed[k] == pytest.approx(-distance if inside else distance, abs=1e-4), k
        assert (signed[k] < 0) == inside, k
    assert 10 < n_inside < len(points) - 10  # both sides exercised


def test_nearest_boundary_point_matches_brute_force(random_queries):
    points, verts, mask, near, _ = random_queries
    n_vertex = n_edge = 0
    for k, p in enumerate(points):
        poly = verts[k][mask[k]]
        n = len(poly)
        boundary = _dense_boundary(poly)
        d = np.linalg.norm(boundary - p, axis=1)
        sampled = boundary[np.argmin(d)]
        q, e, t = near.point[k], int(near.edge[k]), float(near.t[k])
        a, b = poly[e], poly[(e + 1) % n]
        # The point is on its edge at parameter t, at the reported distance.
        assert 0 <= e < n and 0 <= t <= 1
        np.testing.assert_allclose(q, a + t * (b - a), atol=POINT_TOL)
        assert np.linalg.norm(q - p) == pytest.approx(abs(near.signed_distance[k]), abs=POINT_TOL)
        assert np.linalg.norm(q - p) <= d.min() + POINT_TOL
        tangent = (b - a) / np.linalg.norm(b - a)
        np.testing.assert_allclose(near.outward_normal[k], [tangent[1], -tangent[0]], atol=POINT_TOL)
        if near.signed_distance[k] > 0:
            # Outside a convex polygon the nearest point is unique.
            np.testing.assert_allclose(q, sampled, atol=2e-4)
            at_vertex = np.min(np.linalg.norm(poly - sampled, axis=1)) < 2e-4
            if near.is_vertex[k]:
                n_vertex += 1
                np.testing.assert_allclose(q, poly[int(near.vertex[k])], atol=POINT_TOL)
                # The query lies in the vertex's normal cone: it projects
                # beyond the vertex on both adjacent edges.
                v = int(near.vertex[k])
                assert np.dot(p - poly[v], poly[v] - poly[v - 1]) > -1e-6
                assert np.dot(p - poly[v], poly[(v + 1) % n] - poly[v]) < 1e-6
                assert at_vertex
            else:
                n_edge += 1
                assert 1e-6 < t < 1 - 1e-6
                # The normal points from the edge to the query point.
                np.testing.assert_allclose(near.outward_normal[k], (p - q) / np.linalg.norm(p - q), atol=1e-4)
    assert n_vertex > 10 and n_edge > 10


def test_degenerate_polygons_are_finite():
    # A point polygon and a segment polygon, queried at several places.
    vertex_poly = np.zeros((M, 2))
    vertex_poly[:] = (0.1, 0.2)
    segment_poly = np.zeros((M, 2))
    segment_poly[1:] = (0.3, 0.0)
    one = np.arange(M) < 1
    two = np.arange(M) < 2
    queries = [
        (vertex_poly, one, (0.4, 0.6), 0.5),
        (vertex_poly, one, (0.1, 0.2), 0.0),
        (segment_poly, two, (0.15, 0.1), 0.1),
        (segment_poly, two, (0.15, -0.1), 0.1),
        (segment_poly, two, (-0.3, 0.4), 0.5),
        (segment_poly, two, (0.15, 0.0), 0.0),
    ]
    points = np.array([q[2] for q in queries])
    verts = np.array([q[0] for q in queries])
    masks = np.array([q[1] for q in queries])
    near = _run_nearest(points, verts, masks)
    grads = _run_distance_grad(points, verts, masks)
    for leaf in jax.tree.leaves(near):
        assert np.all(np.isfinite(leaf.astype(float)))
    assert np.all(np.isfinite(grads))
    np.testing.assert_allclose(near.signed_distance, [q[3] for q in queries], atol=1e-6)
    assert near.is_vertex[0] and near.is_vertex[4] and not near.is_vertex[2]
    np.testing.assert_allclose(near.outward_normal[0], [0.6, 0.8], atol=1e-6)
    # The segment's two sides: the normal faces the query point.
    np.testing.assert_allclose(near.outward_normal[2], [0, 1], atol=1e-6)
    np.testing.assert_allclose(near.outward_normal[3], [0, -1], atol=1e-6)


def test_segment_normal_faces_the_point():
    # A generic segment: its two edges tie up to float32 roundoff, and the
    # reported normal must still face the query point.
    rng = np.random.default_rng(3)
    a, b = np.array([0.013, -0.021]), np.array([0.271, 0.113])
    poly = np.repeat(b[None], M, 0)
    poly[0] = a
    two = np.arange(M) < 2
    t = rng.uniform(0.05, 0.95, 200)[:, None]
    normal = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
    side = rng.uniform(-0.2, 0.2, 200)[:, None]
    points = a + t * (b - a) + side * normal
    near = _run_nearest(points, np.broadcast_to(poly, (200, M, 2)), np.broadcast_to(two, (200, M)))
    assert np.all(near.signed_distance == pytest.approx(np.abs(side[:, 0]), abs=1e-6))
    facing = np.sum(near.outward_normal * (points - near.point), axis=1)
    np.testing.assert_allclose(facing, np.abs(side[:, 0]), atol=1e-6)


def test_empty_polygon():
    near = _run_nearest(np.array([[0.1, 0.2]]), np.zeros((1, M, 2)), np.zeros((1, M), bool))
    assert near.signed_distance[0] == np.inf
    assert np.all(np.isfinite(near.point)) and np.all(np.isfinite(near.outward_normal))
    assert np.all(np.isfinite(_run_distance_grad(np.array([[0.1, 0.2]]), np.zeros((1, M, 2)), np.zeros((1, M), bool))))


def test_gradients_finite_on_features():
    """Distance gradients at a vertex, on an edge, inside at a tie, outside."""
    square = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]] + [[-0.1, -0.1]] * (M - 4))
    mask = np.arange(M) < 4
    points = np.array([[0.1, 0.1], [0.1, 0.0], [0.0, 0.0], [0.05, 0.0], [0.3, 0.0], [0.3, 0.3]])
    n = len(points)
    grads = _run_distance_grad(points, np.broadcast_to(square, (n, M, 2)), np.broadcast_to(mask, (n, M)))
    assert np.all(np.isfinite(grads))
    np.testing.assert_allclose(grads[3], [1, 0], atol=1e-6)  # inside, nearest the +x edge
    np.testing.assert_allclose(grads[4], [1, 0], atol=1e-6)
    np.testing.assert_allclose(grads[5], [np.sqrt(0.5)] * 2, atol=1e-6)


def test_pendulum_nearest_feature_is_this_rule(random_queries):
    """The pendulum's component-wise nearest-feature search (``pendulum._nearest``, written out over the edges
    for speed) is ``nearest_boundary_point``: same point, same edge-or-vertex decision and pivot, same signed
    distance, on random polygons and points (segments and single points included)."""
    from mjxfall.kernels import pendulum

    points, verts, mask, near, _ = random_queries

    def one(q, v, m):
        edges, count = pendulum._edge_list(v, m)
        return pendulum._nearest(q[0], q[1], edges, count, jnp.ones((), q.dtype))

    args, n = _queries(points, verts, mask)
    got = jax.tree.map(lambda x: np.asarray(x)[:n], jax.jit(jax.vmap(one))(*args))
    np.testing.assert_allclose(np.stack([got.px, got.py], -1), near.point, atol=1e-6)
    np.testing.assert_array_equal(got.is_vertex, near.is_vertex)
    np.testing.assert_allclose(got.signed_distance, near.signed_distance, atol=1e-6)
    rows = np.arange(len(points))
    vertex_pivot = verts[rows, near.vertex]
    edge_start = verts[rows, near.edge]
    pivot = np.where(near.is_vertex[:, None], vertex_pivot, edge_start)
    np.testing.assert_allclose(np.stack([got.pivot_x, got.pivot_y], -1), pivot, atol=1e-6)
    hinge = ~near.is_vertex
    axis = np.stack([got.axis_x, got.axis_y], -1)
    assert np.all(axis[~hinge] == 0)
    # The hinge axis is the edge's direction: normal to its outward normal.
    np.testing.assert_allclose(np.sum(axis[hinge] * near.outward_normal[hinge], -1), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(axis[hinge], axis=-1), 1.0, atol=1e-6)
