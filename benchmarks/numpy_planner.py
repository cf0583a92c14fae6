"""The plan tier as a plain NumPy loop: the baseline of ``benchmarks/planner.py``.

This is the same math as ``mjxfall.kernels.push.plan_push`` for ONE push,
written the way a user without JAX would write it: ordinary Python loops over
pendulum steps and candidates, small NumPy arrays (3-vectors, polygons of at
most 8 vertices), ``if``/``break`` instead of masks. Nothing is vectorised
across pushes; call ``plan_push_numpy`` once per push.

It ports the kernels' logic step for step (DESIGN 3.1-3.6):

- impulse push state (``push.impulse_push_state``), fall trigger, tipping on
  the double-support polygon, control trigger from the sampled capture points
  (same time grid, same collinearity window), early landing (``late``);
- support polygon: the same supporting-line convex hull, packed
  counter-clockwise by angle about the centroid;
- pendulum (``pendulum.predict_fall``): capture point -> nearest boundary
  feature -> hinge or vertex mode, the hinge locked once chosen, velocity
  projection on entering the mode, classical RK4, projection of position and
  velocity, cubic Hermite touchdown with two Newton steps, recovery freeze;
- candidates (``planner.evaluate_candidates``): NA, LL, LR, steps of each foot
  over the same polar grid, step time from the damped pseudo-inverse of the
  foot Jacobian, allowable region, completeness;
- safe fall regions and scores (``geometry``/``scoring``): merged blocked
  arcs, as ``tests/reference.py`` does, with the kernels' tolerances;
- the decision procedure of ``planner.plan_fall``.

Differences that are not about the math: the loop stops integrating once a
fall has landed or recovered (the kernel runs every step with a mask; the
states it records after a stop repeat the final state, and so do ours), and
with ``lazy=True`` it skips work whose result is never used (no plan without
a fall trigger, no second pendulum for a step that is not allowable or not
complete). ``lazy=False`` (the default) does the same work as the kernel.

Floating point: every array takes the dtype of ``robot_np``/``config_np``
(``numpy_robot``/``numpy_config`` convert with ``dtype=np.float64`` by
default; pass ``np.float32`` to follow the kernels' rounding more closely).
NumPy >= 2 keeps Python scalars weak, like JAX, so float32 stays float32.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

LEFT, RIGHT = 0, 1
NO_ACTION, LIFT_LEFT, LIFT_RIGHT, STEP_LEFT, STEP_RIGHT = 0, 1, 2, 3, 4
STRATEGY_LABELS = {NO_ACTION: "NA", LIFT_LEFT: "LL", LIFT_RIGHT: "LR", STEP_LEFT: "TS-L", STEP_RIGHT: "TS-R"}

TWO_PI = 2.0 * math.pi
GRAVITY = 9.81

# Tolerances, the kernels' values (support.py, pendulum.py, geometry.py, scoring.py).
LENGTH_TOL = 1e-6  # m: one point / on the line
DEGENERATE_LENGTH = 1e-9  # m: an edge without a direction
VERTEX_T_TOL = 1e-6  # edge parameter this close to 0 or 1 = a vertex
MIN_HEIGHT = 1e-6  # m: lowest height in omega = sqrt(g / z)
MIN_STEP_FRACTION = 1e-3  # of dt: shorter remaining time is roundoff
ANGLE_EPS = 1e-5  # rad: arc rounding; narrower gaps are closed
TIE_EPS = 1e-6  # rad: equally near regions
STEP_DAMPING = 1e-2  # m: damping of J_RL#
ARC_LIMIT = 1.0 - 1e-6  # R/d at or above which an arc is the half circle


# ---------------------------------------------------------------------------
# Parameters as NumPy


@dataclasses.dataclass(frozen=True)
class NumpyRobot:
    """``RobotParams`` as NumPy arrays (same fields, same units)."""

    mass: np.ndarray
    com_height: np.ndarray
    height: np.ndarray
    leg_spread: np.ndarray
    touchdown_height: np.ndarray
    sole_half_extents: np.ndarray
    foot_positions: np.ndarray
    foot_yaws: np.ndarray
    foot_jacobian: np.ndarray
    leg_velocity_limits: np.ndarray
    lift_time: np.ndarray
    landing_time: np.ndarray
    min_foot_gap: np.ndarray
    stance_sole_scale: np.ndarray
    lift_unload_time: np.ndarray

    @property
    def robot_radius(self):
        return 0.5 * self.leg_spread

    @property
    def dtype(self):
        return self.com_height.dtype


@dataclasses.dataclass(frozen=True)
class NumpyConfig:
    """``PlannerConfig`` as NumPy arrays; the static fields stay Python numbers."""

    step_radii: np.ndarray
    step_angles: np.ndarray
    w1: np.ndarray
    reach_factor: np.ndarray
    fall_margin: np.ndarray
    lateral_fall_margin: np.ndarray
    inclination_limit: np.ndarray
    collinear_tolerance: np.ndarray
    control_time_limit: np.ndarray
    score_margins: np.ndarray
    dt: float
    n_steps: int
    control_stride: int
    collinear_window: int

    @property
    def n_candidates(self) -> int:
        return 3 + 2 * len(self.step_radii) * len(self.step_angles)


def numpy_robot(robot, dtype=np.float64) -> NumpyRobot:
    """Convert a ``RobotParams`` pytree (or anything with its fields) to NumPy."""
    names = [f.name for f in dataclasses.fields(NumpyRobot)]
    return NumpyRobot(**{n: np.asarray(getattr(robot, n), dtype=dtype) for n in names})


def numpy_config(config, dtype=np.float64) -> NumpyConfig:
    """Convert a ``PlannerConfig`` pytree to NumPy (static fields kept as Python numbers)."""
    traced = ["step_radii", "step_angles", "w1", "reach_factor", "fall_margin", "lateral_fall_margin",
              "inclination_limit", "collinear_tolerance", "control_time_limit", "score_margins"]
    values = {n: np.asarray(getattr(config, n), dtype=dtype) for n in traced}
    return NumpyConfig(
        **values,
        dt=float(config.dt),
        n_steps=int(config.n_steps),
        control_stride=int(config.control_stride),
        collinear_window=int(config.collinear_window),
    )


# ---------------------------------------------------------------------------
# Small helpers


def wrap_angle(a):
    """To [-pi, pi)."""
    return np.mod(a + np.pi, TWO_PI) - np.pi


def mod_2pi(a):
    out = np.mod(a, TWO_PI)
    return np.where(out >= TWO_PI, out - TWO_PI, out)


def norm(x):
    return np.sqrt(np.dot(x, x))


def unit_or(x, fallback):
    length = norm(x)
    return x / length if length > 0 else fallback


def cross2(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


# ---------------------------------------------------------------------------
# Support polygon (support.py)


def sole_corners(center, yaw, half_extents):
    """(4, 2) corners, counter-clockwise: back-right, front-right, front-left, back-left."""
    signs = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype=center.dtype)
    local = signs * half_extents
    c, s = np.cos(yaw), np.sin(yaw)
    x = c * local[:, 0] - s * local[:, 1]
    y = s * local[:, 0] + c * local[:, 1]
    return center + np.stack([x, y], axis=-1)


def convex_hull(points, valid):
    """Supporting-line hull of the valid points (support._convex_hull), packed CCW.

    Point i is a hull vertex iff some line i -> j has every point left of it,
    or on it ahead of i. Returns (vertices (N, 2), mask (N,)) with padding
    rows repeating the first vertex.
    """
    n = len(points)
    diff = points[None, :, :] - points[:, None, :]
    dist = np.sqrt(np.sum(diff * diff, axis=-1))
    earlier = np.arange(n)[None, :] < np.arange(n)[:, None]
    duplicate = np.any(valid[None, :] & earlier & (dist <= LENGTH_TOL), axis=1)
    unique = valid & ~duplicate
    line_length = np.where(dist > 0, dist, 1)[:, :, None]
    offset = cross2(diff[:, :, None, :], diff[:, None, :, :]) / line_length
    along = np.sum(diff[:, :, None, :] * diff[:, None, :, :], axis=-1) / line_length
    point_ok = (offset > LENGTH_TOL) | ((offset >= -LENGTH_TOL) & (along >= -LENGTH_TOL))
    all_ok = np.all(point_ok | ~unique[None, None, :], axis=2)
    supporting = all_ok & unique[:, None] & unique[None, :] & (dist > LENGTH_TOL)
    on_hull = np.any(supporting, axis=1) if supporting.any() else unique
    count = on_hull.sum()
    centroid = points[on_hull].sum(axis=0) / max(count, 1)
    rel = points - centroid
    key = np.where(on_hull, np.arctan2(rel[:, 1], rel[:, 0]), 4.0)
    order = np.argsort(key, kind="stable")
    vertices, mask = points[order], on_hull[order]
    vertices = np.where(mask[:, None], vertices, vertices[0])
    return vertices, mask


def support_polygon(centers, yaws, half_extents, in_contact):
    points = np.concatenate([sole_corners(centers[f], yaws[f], half_extents[f]) for f in range(len(centers))])
    valid = np.repeat(np.asarray(in_contact, bool), 4)
    return convex_hull(points, valid)


def capture_point(pos, vel):
    return pos[:2] + vel[:2] * np.sqrt(max(pos[2], MIN_HEIGHT) / GRAVITY)


class Edges:
    """Per-edge data of a packed polygon (support._polygon_edges)."""

    def __init__(self, vertices, mask):
        m = len(vertices)
        self.vertices = vertices
        self.count = int(mask.sum())
        index = np.arange(m)
        self.next_vertex = np.where(index + 1 < self.count, index + 1, 0)
        self.start = vertices
        self.delta = vertices[self.next_vertex] - vertices
        self.length = np.sqrt(np.sum(self.delta**2, axis=-1))
        self.valid = index < self.count
        self.proper = self.valid & (self.length > DEGENERATE_LENGTH)
        safe_length = np.where(self.proper, self.length, 1)
        self.unit = np.where(self.proper[:, None], self.delta / safe_length[:, None], 0)
        self.normal = np.stack([self.unit[:, 1], -self.unit[:, 0]], axis=-1)


def nearest_boundary(point, edges: Edges):
    """(point, edge, is_vertex, vertex, signed_distance) nearest ``point`` (support._nearest_on_edges)."""
    rel = point - edges.start
    t_raw = np.where(edges.proper, np.sum(rel * edges.unit, axis=-1) / np.where(edges.proper, edges.length, 1), 0)
    t = np.clip(t_raw, 0, 1)
    closest = edges.start + t[:, None] * edges.delta
    gap = point - closest
    dist = np.sqrt(np.sum(gap * gap, axis=-1))
    line_offset = np.where(edges.proper, np.sum(rel * edges.normal, axis=-1), dist)
    if edges.count == 0:
        return closest[0], 0, True, 0, math.inf
    min_dist = dist[edges.valid].min()
    candidate = edges.valid & (dist <= min_dist + LENGTH_TOL)
    edge = int(np.argmax(np.where(candidate, line_offset, -np.inf)))
    is_vertex = t_raw[edge] <= VERTEX_T_TOL or t_raw[edge] >= 1 - VERTEX_T_TOL or not edges.proper[edge]
    vertex = edge if t[edge] < 0.5 else int(edges.next_vertex[edge])
    inside = edges.count >= 3 and bool(np.all(~edges.proper | (line_offset <= 0)))
    return closest[edge], edge, is_vertex, vertex, (-min_dist if inside else min_dist)


# ---------------------------------------------------------------------------
# Pendulum (pendulum.py)


@dataclasses.dataclass
class Mode:
    pivot: np.ndarray  # (3,)
    axis: np.ndarray  # (3,), zero for a vertex
    active: bool


def arm_of(pos, mode: Mode):
    rel = pos - mode.pivot
    return rel - np.dot(rel, mode.axis) * mode.axis


def acceleration(pos, vel, mode: Mode, gravity_vec):
    arm = arm_of(pos, mode)
    vel_normal = vel - np.dot(vel, mode.axis) * mode.axis
    arm_sq = np.dot(arm, arm)
    if not (mode.active and arm_sq > 0):
        return gravity_vec
    push = -(np.dot(arm, gravity_vec) + np.dot(vel_normal, vel_normal)) / arm_sq
    return gravity_vec + push * arm


def project_velocity(pos, vel, mode: Mode):
    if not mode.active:
        return vel
    radial = unit_or(arm_of(pos, mode), np.zeros_like(pos))
    projected = vel - np.dot(vel, mode.axis) * mode.axis
    return projected - np.dot(projected, radial) * radial


def project_position(pos, mode: Mode, arm_length):
    if not mode.active:
        return pos
    rel = pos - mode.pivot
    along = np.dot(rel, mode.axis) * mode.axis
    radial = unit_or(rel - along, np.zeros_like(pos))
    return mode.pivot + along + arm_length * radial


def rk4_step(pos, vel, h, mode, gravity_vec):
    k1x, k1v = vel, acceleration(pos, vel, mode, gravity_vec)
    k2x = vel + 0.5 * h * k1v
    k2v = acceleration(pos + 0.5 * h * k1x, k2x, mode, gravity_vec)
    k3x = vel + 0.5 * h * k2v
    k3v = acceleration(pos + 0.5 * h * k2x, k3x, mode, gravity_vec)
    k4x = vel + h * k3v
    k4v = acceleration(pos + h * k3x, k4x, mode, gravity_vec)
    pos = pos + (h / 6) * (k1x + 2 * k2x + 2 * k3x + k4x)
    vel = vel + (h / 6) * (k1v + 2 * k2v + 2 * k3v + k4v)
    return pos, vel


def hermite(p0, v0, p1, v1, h, s):
    s2, s3 = s * s, s * s * s
    pos = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * h * v0 + (3 * s2 - 2 * s3) * p1 + (s3 - s2) * h * v1
    vel = (6 * s2 - 6 * s) * (p0 - p1) / (h if h > 0 else 1) + (3 * s2 - 4 * s + 1) * v0 + (3 * s2 - 2 * s) * v1
    return pos, vel


def crossing_fraction(p0, v0, p1, v1, h, height):
    drop = p0[2] - p1[2]
    s = np.clip((p0[2] - height) / (drop if drop > 0 else 1), 0, 1)
    for _ in range(2):
        z, vz = hermite(p0[2], v0[2], p1[2], v1[2], h, s)
        slope = vz * h
        if slope < 0:
            s = s - (z - height) / slope
        s = np.clip(s, 0, 1)
    return s


@dataclasses.dataclass
class Fall:
    direction: float
    time: float
    falls: bool
    recovered: bool  # the capture point came inside the polygon: the fall is caught
    final_pos: np.ndarray
    final_vel: np.ndarray
    path_pos: np.ndarray  # (n_steps + 1, 3); rows after the stop repeat the final state
    path_vel: np.ndarray
    steps: int  # pendulum steps actually integrated (for profiling)


def choose_mode(pos, vel, polygon, edges: Edges, no_fall_margin=0.0):
    capture = capture_point(pos, vel)
    _, edge, is_vertex, vertex, signed = nearest_boundary(capture, edges)
    zero = pos[:1] * 0
    if is_vertex:
        pivot_xy, axis_xy = polygon[vertex], np.zeros(2, pos.dtype)
    else:
        pivot_xy, axis_xy = edges.start[edge], edges.unit[edge]
    mode = Mode(pivot=np.concatenate([pivot_xy, zero]), axis=np.concatenate([axis_xy, zero]), active=edges.count > 0)
    return mode, signed < -no_fall_margin, is_vertex


def predict_fall(com_pos, com_vel, polygon, mask, touchdown_height, dt, n_steps):
    """Point-mass pendulum fall, one step at a time (pendulum.predict_fall without max_time)."""
    dtype = com_pos.dtype
    gravity_vec = np.array([0.0, 0.0, -GRAVITY], dtype)
    end_time = dtype.type(dt * n_steps)
    edges = Edges(polygon, mask)
    pos, vel = com_pos, com_vel
    time = dtype.type(0)
    fell = done = bool(com_pos[2] <= touchdown_height)
    caught = False
    locked = None  # the hinge, once the body tips about an edge
    path_pos = [pos]
    path_vel = [vel]
    steps = 0
    for index in range(n_steps):
        if done:
            break
        found, recovered, is_vertex = choose_mode(pos, vel, polygon, edges)
        mode = locked if locked is not None else found
        if locked is None and not is_vertex and found.active:
            locked = found
        start = dtype.type(index) * dtype.type(dt)
        h = np.clip(end_time - start, 0, dtype.type(dt))
        h = h if h > MIN_STEP_FRACTION * dt else dtype.type(0)
        if recovered or not h > 0:
            caught = bool(recovered and h > 0)
            break  # frozen: recovered, or out of time
        vel_start = project_velocity(pos, vel, mode)
        arm_length = norm(arm_of(pos, mode))
        new_pos, new_vel = rk4_step(pos, vel_start, h, mode, gravity_vec)
        new_pos = project_position(new_pos, mode, arm_length)
        new_vel = project_velocity(new_pos, new_vel, mode)
        fraction = dtype.type(1)
        landed = bool(new_pos[2] <= touchdown_height)
        if landed:
            fraction = crossing_fraction(pos, vel_start, new_pos, new_vel, h, touchdown_height)
            new_pos, new_vel = hermite(pos, vel_start, new_pos, new_vel, h, fraction)
        pos, vel = new_pos, new_vel
        time = start + fraction * h
        steps += 1
        path_pos.append(pos)
        path_vel.append(vel)
        if landed:
            fell = done = True
    while len(path_pos) < n_steps + 1:
        path_pos.append(pos)
        path_vel.append(vel)
    delta = pos[:2] - com_pos[:2]
    direction = wrap_angle(np.arctan2(delta[1], delta[0])) if np.dot(delta, delta) > 0 else dtype.type(0)
    return Fall(direction, time, fell, caught, pos, vel, np.array(path_pos), np.array(path_vel), steps)


def state_at(path_pos, path_vel, time, dt):
    """Linear interpolation of a recorded path at ``time`` (planner.state_at)."""
    last = len(path_pos) - 1
    x = np.clip(time / dt, 0.0, last)
    i0 = int(np.clip(np.floor(x), 0, max(last - 1, 0)))
    frac = x - i0
    i1 = min(i0 + 1, last)
    return (1 - frac) * path_pos[i0] + frac * path_pos[i1], (1 - frac) * path_vel[i0] + frac * path_vel[i1]


# ---------------------------------------------------------------------------
# Triggers (triggers.py)


def collinearity_residual(points):
    centred = points - points.mean(axis=0)
    sxx, syy = np.sum(centred[:, 0] ** 2), np.sum(centred[:, 1] ** 2)
    sxy = np.sum(centred[:, 0] * centred[:, 1])
    phi = 0.5 * np.arctan2(2.0 * sxy, 1.0 if (sxx == syy and sxy == 0) else sxx - syy)
    normal = np.array([-np.sin(phi), np.cos(phi)])
    return np.max(np.abs(centred @ normal))


def first_control_trigger(capture_points, sample_times, tolerance, time_limit, window):
    """Index of the first sample with K collinear capture points or past the limit, and steadiness."""
    count = len(capture_points)
    for index in range(count):
        steady = index >= window - 1 and collinearity_residual(capture_points[index - window + 1 : index + 1]) < tolerance
        if steady or sample_times[index] >= time_limit - 1e-6 or index == count - 1:
            return index, bool(steady)
    raise AssertionError("unreachable")


# ---------------------------------------------------------------------------
# Safe fall regions and scores (geometry.py, scoring.py; cf. tests/reference.py)


def safe_regions(objects, robot_radius, robot_height, reach_factor):
    """Safe regions as a list of (start, width): the circle minus the merged blocked arcs.

    Gaps narrower than ANGLE_EPS count as closed, as in the kernel.
    """
    arcs = []
    for x, y, r in objects:
        if r <= 0:
            continue
        grown = r + robot_radius
        d = math.hypot(x, y)
        if d - grown > reach_factor * robot_height:
            continue
        ratio = grown / max(d, 1e-12)
        half = math.pi / 2 if ratio >= ARC_LIMIT else math.asin(ratio)
        arcs.append((math.atan2(y, x) % TWO_PI, half))
    if not arcs:
        return [(0.0, TWO_PI)]
    intervals = []
    for centre, half in arcs:
        a = (centre - half) % TWO_PI
        b = a + 2 * half
        if b > TWO_PI:
            intervals += [(a, TWO_PI), (0.0, b - TWO_PI)]
        else:
            intervals.append((a, b))
    intervals.sort()
    merged = [list(intervals[0])]
    for a, b in intervals[1:]:
        if a <= merged[-1][1] + ANGLE_EPS:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    gaps = [(b0, a1 - b0) for (_, b0), (a1, _) in zip(merged, merged[1:])]
    gaps.append((merged[-1][1] % TWO_PI, merged[0][0] + TWO_PI - merged[-1][1]))
    return [(s % TWO_PI, w) for s, w in gaps if w > ANGLE_EPS]


def region_of(theta, regions):
    """(index, inside): the region containing theta, else the nearest (ties to the wider)."""
    best, best_key, inside_any = 0, None, False
    distances = []
    for start, width in regions:
        offset = (theta - start) % TWO_PI
        inside = offset <= width
        inside_any |= inside
        distances.append(0.0 if inside else min(offset - width, TWO_PI - offset))
    nearest = min(distances)
    for j, (start, width) in enumerate(regions):
        if distances[j] <= nearest + TIE_EPS and (best_key is None or width > best_key):
            best, best_key = j, width
    return best, inside_any


def score_direction(theta, regions, w1):
    """DESIGN 3.2 score of one direction; lower is safer, +inf without a region."""
    if not regions:
        return math.inf
    j, inside = region_of(theta, regions)
    start, width = regions[j]
    if width >= TWO_PI - ANGLE_EPS:
        return 0.0
    widest = max(w for _, w in regions)
    s1 = 1.0 - width / widest if inside else 1.0
    bisector = (start + 0.5 * width) % TWO_PI
    s2 = abs(wrap_angle(theta - bisector)) / (0.5 * max(width, ANGLE_EPS))
    return w1 * s1 + (1 - w1) * s2


def score_within(theta, margin, regions, w1, n_samples=2):
    """The worst score within +-margin of theta (scoring.worst_score_within): the worse of its two ends (exact
    inside one safe region), and above 1 wherever the cone does not lie inside one."""
    samples = [theta - margin + 2.0 * margin * k / (n_samples - 1) for k in range(n_samples)]
    worst = max(score_direction(t, regions, w1) for t in samples)
    if not regions or any(width >= TWO_PI - ANGLE_EPS for _, width in regions):
        return worst
    contained = any((theta - margin - start) % TWO_PI + 2.0 * margin <= width for start, width in regions)
    return worst if contained else max(worst, float(np.nextafter(1.0, 2.0)))


def nearest_safe_bisector(theta, regions):
    if not regions:
        return float(wrap_angle(theta))
    j, _ = region_of(theta, regions)
    start, width = regions[j]
    if width >= TWO_PI - ANGLE_EPS:
        return float(wrap_angle(theta))
    return float(wrap_angle(start + 0.5 * width))


# ---------------------------------------------------------------------------
# Strategies, candidates and the decision (strategies.py, planner.py)


def damped_pinv(matrix, damping):
    m = matrix.shape[0]
    gram = matrix @ matrix.T + damping**2 * np.eye(m, dtype=matrix.dtype)
    return matrix.T @ np.linalg.solve(gram, np.eye(m, dtype=matrix.dtype))


def allowable_step(target, stance_center, stance_yaw, swing, leg_spread, min_foot_gap):
    offset = target - stance_center
    lateral = -np.sin(stance_yaw) * offset[0] + np.cos(stance_yaw) * offset[1]
    side = 1.0 if swing == LEFT else -1.0
    return bool(np.dot(offset, offset) <= leg_spread**2 and side * lateral >= min_foot_gap)


def _fall(pos, vel, centers, yaws, contact, robot: NumpyRobot, config: NumpyConfig):
    # One sole alone counts with its stance_sole_scale share (planner.robot_polygon).
    scale = robot.stance_sole_scale if int(np.sum(contact)) == 1 else np.ones(2, robot.dtype)
    polygon, mask = support_polygon(centers, yaws, robot.sole_half_extents * scale, contact)
    return predict_fall(pos, vel, polygon, mask, robot.touchdown_height, config.dt, config.n_steps)


def evaluate_candidates(com_pos, com_vel, centers, yaws, contact, robot: NumpyRobot, config: NumpyConfig, lazy=False):
    """Every candidate's predicted fall, in the kernel's order [NA, LL, LR, TS-L (R x A), TS-R (R x A)]."""
    dtype = com_pos.dtype
    rows = []  # (strategy, target, valid, complete, fall, switch_time)
    both_down = bool(contact[LEFT] and contact[RIGHT])
    n_pendulum_steps = 0

    na = _fall(com_pos, com_vel, centers, yaws, contact, robot, config)
    n_pendulum_steps += na.steps
    rows.append((NO_ACTION, None, True, True, na, 0.0))
    lift_pos, lift_vel = state_at(na.path_pos, na.path_vel, robot.lift_unload_time, config.dt)
    lift_complete = not (na.falls and na.time <= robot.lift_time)
    for lifted, strategy in ((LEFT, LIFT_LEFT), (RIGHT, LIFT_RIGHT)):
        stays = contact & (np.arange(2) != lifted)
        after = _fall(lift_pos, lift_vel, centers, yaws, stays, robot, config)
        n_pendulum_steps += after.steps
        rows.append((strategy, None, lift_complete and both_down, lift_complete, after, robot.lift_unload_time))

    horizon = config.dt * config.n_steps
    n_leg = robot.foot_jacobian.shape[1] // 2
    for swing, strategy in ((LEFT, STEP_LEFT), (RIGHT, STEP_RIGHT)):
        stance = 1 - swing
        # The swing leg alone moves the foot (strategies.swing_leg_jacobian).
        swing_jac = robot.foot_jacobian.copy()
        swing_jac[:, (n_leg if swing == LEFT else 0):(2 * n_leg if swing == LEFT else n_leg)] = 0.0
        pinv = damped_pinv(swing_jac, dtype.type(STEP_DAMPING))
        tipping = _fall(com_pos, com_vel, centers, yaws, np.arange(2) == stance, robot, config)
        n_pendulum_steps += tipping.steps
        side = 1.0 if swing == LEFT else -1.0
        for radius in config.step_radii:
            for angle in config.step_angles:
                a = side * angle + yaws[stance]
                target = centers[stance] + radius * np.array([np.cos(a), np.sin(a)], dtype)
                # d(p_R - p_L): the right foot moving adds, the left foot moving subtracts.
                displacement = np.concatenate([side * -(target - centers[swing]), np.zeros(1, dtype)])
                dtheta = pinv @ displacement
                duration = robot.lift_time + robot.landing_time + (15.0 / 8.0) * np.max(np.abs(dtheta) / robot.leg_velocity_limits)
                complete = not (tipping.falls and tipping.time <= duration) and duration < horizon
                allowed = allowable_step(
                    target, centers[stance], yaws[stance], swing, robot.leg_spread, robot.min_foot_gap
                )
                valid = bool(contact[stance]) and allowed and complete
                if lazy and not valid:
                    rows.append((strategy, target, valid, complete, None, duration))
                    continue
                land_pos, land_vel = state_at(tipping.path_pos, tipping.path_vel, duration, config.dt)
                landed_centers = centers.copy()
                landed_centers[swing] = target
                after = _fall(land_pos, land_vel, landed_centers, yaws, np.ones(2, bool), robot, config)
                n_pendulum_steps += after.steps
                rows.append((strategy, target, valid, complete, after, duration))
    return rows, n_pendulum_steps


def plan_fall(com_pos, com_vel, centers, yaws, contact, objects, steady, robot, config, lazy=False):
    """The decision procedure of DESIGN 3.6 (planner.plan_fall) as a dict."""
    relative = np.array(objects, dtype=com_pos.dtype).reshape(-1, 3)
    relative[:, :2] -= com_pos[:2]
    regions = safe_regions(relative.tolist(), float(robot.robot_radius), float(robot.height), float(config.reach_factor))
    rows, n_pendulum_steps = evaluate_candidates(com_pos, com_vel, centers, yaws, contact, robot, config, lazy)
    w1 = float(config.w1)
    n = len(rows)
    strategy = np.array([r[0] for r in rows], np.int32)
    target = np.full((n, 2), np.nan)
    direction = np.full(n, np.nan)
    time = np.full(n, np.nan)
    falls = np.zeros(n, bool)
    caught = np.zeros(n, bool)
    score = np.full(n, np.inf)
    valid = np.array([r[2] for r in rows], bool)
    complete = np.array([r[3] for r in rows], bool)
    switch = np.array([float(r[5]) for r in rows])
    for i, (_, tgt, ok, _, fall, sw) in enumerate(rows):
        if tgt is not None:
            target[i] = tgt
        if fall is None:
            continue
        delta = fall.final_pos[:2] - com_pos[:2]
        at_origin = abs(delta[0]) <= 1e-12 and abs(delta[1]) <= 1e-12  # angles.safe_atan2
        direction[i] = 0.0 if at_origin else wrap_angle(math.atan2(delta[1], delta[0]))
        time[i] = float(sw) + float(fall.time)
        falls[i] = fall.falls
        caught[i] = fall.recovered
        kind = 0 if strategy[i] == 0 else (2 if strategy[i] >= STEP_LEFT else 1)
        cone = score_within(direction[i], float(config.score_margins[kind]), regions, w1)
        raw = cone if cone <= 1.0 else 1.0 + score_direction(direction[i], regions, w1)
        # A caught fall (the capture point back inside the polygon) scores 0; one not yet landed is scored.
        s = 0.0 if fall.recovered and math.isfinite(raw) else raw
        score[i] = s if ok else math.inf

    unavoidable = not regions
    lifts = score[1:3]
    best_lift = 1 + int(np.argmin(lifts))
    bound = 1.0 if score.min() <= 1.0 else 2.0  # safe over the cone; where none is, the own score <= 1
    if unavoidable:
        chosen = 0
    elif steady and score[0] <= bound:
        chosen = 0
    elif steady and score[best_lift] <= bound:
        chosen = best_lift
    else:
        chosen = int(np.argmin(score))
    predicted = float(direction[chosen])
    # Shaping only where the predicted direction itself is unsafe (its score without the error cone).
    partial = bool(not caught[chosen] and score_direction(predicted, regions, w1) > 1.0 and not unavoidable)
    desired = nearest_safe_bisector(predicted, regions) if partial else predicted
    is_step = strategy[chosen] >= STEP_LEFT
    return dict(
        chosen=chosen,
        strategy=int(strategy[chosen]),
        strategy_label=STRATEGY_LABELS[int(strategy[chosen])],
        step_target=target[chosen] if is_step else np.full(2, np.nan),
        predicted_direction=predicted,
        predicted_time=float(time[chosen]),
        predicted_score=float(score[chosen]),
        desired_direction=desired,
        partial_shaping=partial,
        unavoidable=unavoidable,
        regions=regions,
        n_regions=len(regions),
        candidate_strategy=strategy,
        candidate_target=target,
        candidate_valid=valid,
        candidate_complete=complete,
        candidate_direction=direction,
        candidate_time=time,
        candidate_falls=falls,
        candidate_caught=caught,
        candidate_switch_time=switch,
        candidate_score=score,
        pendulum_steps=n_pendulum_steps,
    )


def impulse_push_state(direction, force, duration, height, robot: NumpyRobot):
    dtype = robot.dtype
    speed = force * duration * height / (robot.mass * robot.com_height)
    com_pos = np.array([0.0, 0.0, robot.com_height], dtype)
    com_vel = np.array([speed * np.cos(direction), speed * np.sin(direction), 0.0], dtype)
    return com_pos, com_vel


def exit_direction(cp, edges: Edges):
    """The unit outward direction where the capture point leaves the polygon: the nearest edge's normal, or
    at a vertex (cp outside) the direction from it to cp (triggers.directional_margin)."""
    point, edge, is_vertex, _, signed = nearest_boundary(cp, edges)
    gap = cp - point
    size = float(np.hypot(*gap))
    if is_vertex and signed > 0 and size > 1e-9:
        return gap / size
    if edges.proper[edge]:
        return edges.normal[edge]
    return gap / size if size > 1e-9 else np.array([1.0, 0.0])


def to_control_trigger(direction, force, duration, height, robot: NumpyRobot, config: NumpyConfig):
    """Impulse, fall trigger, tipping on both feet, control trigger (push.to_control_trigger)."""
    dtype = robot.dtype
    com_pos, com_vel = impulse_push_state(direction, force, duration, height, robot)
    contact = np.ones(2, bool)
    polygon, mask = support_polygon(robot.foot_positions, robot.foot_yaws, robot.sole_half_extents, contact)
    cp = capture_point(com_pos, com_vel)
    edges = Edges(polygon, mask)
    heading = math.atan2(np.sin(robot.foot_yaws).sum(), np.cos(robot.foot_yaws).sum())
    margin = float(config.fall_margin) + float(config.lateral_fall_margin) * abs(
        float(np.dot(exit_direction(cp, edges), [-math.sin(heading), math.cos(heading)])))
    falls = bool(nearest_boundary(cp, edges)[4] > margin or 0.0 > config.inclination_limit)
    tipping = predict_fall(com_pos, com_vel, polygon, mask, robot.touchdown_height, config.dt, config.n_steps)
    stride = config.control_stride
    samples_pos, samples_vel = tipping.path_pos[::stride], tipping.path_vel[::stride]
    sample_times = np.arange(len(samples_pos), dtype=dtype) * dtype.type(stride * config.dt)
    cps = np.array([capture_point(p, v) for p, v in zip(samples_pos, samples_vel)])
    index, steady = first_control_trigger(
        cps, sample_times, config.collinear_tolerance, config.control_time_limit, config.collinear_window
    )
    elapsed = sample_times[index]
    late = bool(tipping.falls and tipping.time <= elapsed)
    if late:
        elapsed = max(tipping.time - dtype.type(config.dt), dtype.type(0))
    pos, vel = state_at(tipping.path_pos, tipping.path_vel, elapsed, config.dt)
    return dict(
        falls=falls,
        fall_time=float(duration),
        control_time=float(duration + elapsed),
        steady=steady and not late,
        late=late,
        com_pos=pos,
        com_vel=vel,
        tipping_steps=tipping.steps,
    )


def plan_push_numpy(direction_rad, force_n, duration_s, height_m, objects, robot_np: NumpyRobot,
                    config_np: NumpyConfig, lazy=False) -> dict:
    """The plan tier for one push (``mjxfall.kernels.push.plan_push``) as a NumPy loop.

    Args:
      direction_rad, force_n, duration_s, height_m: the push (rad, N, s, m).
      objects: (N, 3) ``[x, y, r]`` rows in the ground frame, m; r <= 0 rows are padding.
      robot_np, config_np: from ``numpy_robot`` / ``numpy_config``.
      lazy: skip work whose result is unused (no plan when the fall trigger
        does not fire; no landing pendulum for an invalid step). With
        ``lazy=True`` skipped candidates have NaN directions.

    Returns:
      dict with the trigger fields (falls, steady, late, fall_time,
      control_time) and the plan fields of ``plan_fall`` (chosen, strategy,
      candidate_*, predicted_direction, desired_direction, partial_shaping,
      unavoidable, ...). With ``lazy`` and no fall trigger, only the trigger
      fields and ``planned=False``.
    """
    dtype = robot_np.dtype
    cast = lambda x: dtype.type(x)  # noqa: E731
    trigger = to_control_trigger(cast(direction_rad), cast(force_n), cast(duration_s), cast(height_m), robot_np, config_np)
    out = dict(trigger, planned=False, pendulum_steps=trigger["tipping_steps"])
    if lazy and not trigger["falls"]:
        return out
    plan = plan_fall(
        trigger["com_pos"], trigger["com_vel"], robot_np.foot_positions, robot_np.foot_yaws, np.ones(2, bool),
        objects, trigger["steady"], robot_np, config_np, lazy=lazy,
    )
    out.update(plan, planned=True)
    out["pendulum_steps"] = plan["pendulum_steps"] + trigger["tipping_steps"]
    return out


__all__ = ["NumpyConfig", "NumpyRobot", "numpy_config", "numpy_robot", "plan_push_numpy", "STRATEGY_LABELS"]
