"""MJX pass 1 (the no-controller baseline) and the No Action restart.

References: MuJoCo's C engine running the same controller written here in
NumPy (``mj_step1``; controller; ``mj_step2``, with an independent convex
hull, polygon distance and collinearity fit), exact geom support functions
for the robot's reach, MuJoCo C quantities (``subtree_com``,
``mj_subtreeVel``) for the state readers of ``mjxfall.sim.mjx_state``.

One batch of 8 pushes is simulated; pass 1 is compiled once (module
fixture) and run three times (no objects, objects placed from the C
reference, and pass 2 No Action through the same compiled scan).

Figures measured here (CPU, float32 MJX vs float64 C, 5 ms Euler, Newton 4
iterations), see ``test_mjx_matches_mujoco_c``:
  pushes 400 N at 0 deg, 400 N at 135 deg, 450 N at 250 deg (0.1 s at the
  CoM height): the CoM paths over the push and the 0.3 s after it agree
  within 0.01, 0.09 and 0.24 mm (tolerance 2 mm); fall and control triggers
  fire on the same step (0.080/0.160, 0.095/0.175, 0.095/0.175 s); the
  touchdown times agree within 0, 10 and 0 ms (1.045, 1.46 vs 1.45, 1.26 s;
  tolerance 50 ms); the fall directions within 0.00, 0.55 and 0.49 deg
  (0, 169.95 vs 170.50, -93.25 vs -92.76 deg; tolerance 2 deg).
  The robot's exact reach along those directions (C, collision geoms, from
  the CoM at the control trigger) is 1.43, 1.46 and 1.43 m; objects 5 cm
  beyond it are not hit in MJX, objects 0.7 m out are (by the torso, the
  torso and the right upper arm).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxfall.kernels.planner import default_planner_config
from mjxfall.kernels.push import Push
from mjxfall.robot import load_robot, nominal_data
from mjxfall.sim import mjx_state, outcomes, rollout
from mjxfall.sim.outcomes import Status
from mjxfall.sim.pd import pd_ctrl

from tests.test_robot import ASIMO_SPEC

HORIZON_S = 1.6
MAX_TIME_S = 2.0  # the cap: 400 steps; rollouts run to rest or to it
MARGIN_S = 0.4  # the C reference runs this long past touchdown
PUSH_S = 0.1
COMPARE_S = PUSH_S + 0.3  # CoM paths compared over the push and 0.3 s after it

# Pushes: 0-2 compared with MuJoCo C, 3 gentle, 4 absurd (finite but runaway), 5 NaN force, 6-9 random.
_RNG = np.random.default_rng(7)
DIRECTIONS_DEG = np.concatenate([[0.0, 135.0, 250.0, 30.0, 0.0, 0.0], _RNG.uniform(0.0, 360.0, 4)])
FORCES_N = np.concatenate([[400.0, 400.0, 450.0, 50.0, 1.0e7, np.nan], _RNG.uniform(380.0, 500.0, 4)])
C_ENVS = (0, 1, 2)
GENTLE, ABSURD, NAN_PUSH = 3, 4, 5
RANDOM = (6, 7, 8, 9)
B = len(FORCES_N)
N_OBJ = 3

# Tolerances (measured figures in the module docstring).
COM_TOL = 0.002  # m, CoM path, MJX vs C, first COMPARE_S
DIR_TOL = math.radians(2.0)  # fall direction, MJX vs C
TD_TOL = 0.05  # s, touchdown time, MJX vs C
ENERGY_TOL = 0.10  # relative, kinetic energy at the first hit (the paths drift apart by then)
REACH_CLEARANCE = 0.05  # m beyond the C robot's exact reach (MJX/C path differences)


@pytest.fixture(scope="module")
def robot():
    return load_robot(None, ASIMO_SPEC)


@pytest.fixture(scope="module")
def mx(robot):
    return mjx.put_model(robot.mj_model)


def make_config(robot) -> rollout.RolloutConfig:
    """This module's RolloutConfig (tests/test_engine.py runs the same program on Warp)."""
    return rollout.make_rollout_config(
        robot.mj_model.opt.timestep, horizon=HORIZON_S, max_time=MAX_TIME_S, record_com=True
    )


def make_pushes(robot) -> Push:
    """This module's batch of B pushes at the CoM height."""
    com_height = float(nominal_data(robot).subtree_com[robot.trunk_body][2] - robot.floor_z)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return Push(
        direction=f32(np.deg2rad(DIRECTIONS_DEG)),
        force=f32(FORCES_N),
        duration=f32(np.full(B, PUSH_S)),
        height=f32(np.full(B, com_height)),
    )


@pytest.fixture(scope="module")
def config(robot):
    return make_config(robot)


@pytest.fixture(scope="module")
def pushes(robot):
    return make_pushes(robot)


@pytest.fixture(scope="module")
def run(mx, robot, pushes, config):
    """pass1 of the batch with given objects (B, N_OBJ, 4); compiled on first use."""

    def go(objects):
        res = rollout.pass1(mx, robot, pushes, jnp.asarray(objects, jnp.float32), config)
        return jax.tree.map(np.asarray, res)

    return go


@pytest.fixture(scope="module")
def empty(run):
    """Pass 1 with padding objects only."""
    return run(np.zeros((B, N_OBJ, 4)))


# --------------------------------------------------------------------------
# The same controller in NumPy on MuJoCo C


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (Andrew's monotone chain), counter-clockwise, (H, 2)."""
    pts = sorted(set(map(tuple, np.round(points, 12))))
    if len(pts) <= 2:
        return np.asarray(pts)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.asarray(lower[:-1] + upper[:-1])


def _signed_distance(point: np.ndarray, hull: np.ndarray) -> float:
    """Distance to a convex polygon's boundary, negative inside; +inf when empty."""
    if len(hull) == 0:
        return math.inf
    if len(hull) == 1:
        return float(np.linalg.norm(point - hull[0]))
    dists, inside = [], len(hull) >= 3
    for k in range(len(hull)):
        a, b = hull[k], hull[(k + 1) % len(hull)]
        ab = b - a
        t = np.clip(np.dot(point - a, ab) / np.dot(ab, ab), 0.0, 1.0)
        dists.append(np.linalg.norm(point - (a + t * ab)))
        if ab[0] * (point - a)[1] - ab[1] * (point - a)[0] < 0:
            inside = False
    d = float(min(dists))
    return -d if inside else d


def _collinearity(points: np.ndarray) -> float:
    centred = points - points.mean(axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    return float(np.max(np.abs(centred @ vecs[:, 0])))


def _support(m, d, g: int, u: np.ndarray) -> float:
    """max over the points p of geom g of p . u (exact: sphere, capsule, box)."""
    c, rot, size = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g]
    t = m.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return float(c @ u + size[0])
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return float(c @ u + abs(rot[:, 2] @ u) * size[1] + size[0])
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return float(c @ u + np.abs(rot.T @ u) @ size)
    raise AssertionError(t)


def _lowest(m, d, g: int) -> float:
    """Height of the lowest point of geom g."""
    return -_support(m, d, g, np.array([0.0, 0.0, -1.0]))


def c_pass1(robot, direction, force, duration, height, n_steps, planner=None, max_incl=math.radians(60.0)):
    """Pass 1 on MuJoCo C with the controller in NumPy. Returns a dict of what happened.

    Mirrors mjxfall.sim.rollout: the controller reads the kinematics of the
    current state (mj_step1), sets ctrl and the push wrench, then mj_step2.
    """
    pc = planner or default_planner_config()
    m = robot.mj_model
    d = nominal_data(robot)
    dt = m.opt.timestep
    trunk, floor = robot.trunk_body, robot.floor_z
    every = max(1, round(pc.control_stride * pc.dt / dt))
    window, tol = pc.collinear_window, float(pc.collinear_tolerance)
    limit, margin, incl_limit = float(pc.control_time_limit), float(pc.fall_margin), float(pc.inclination_limit)
    half = robot.sole_half_extents
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    geoms = outcomes.collision_geoms(robot)
    non_foot = [g for g in geoms if g not in set(robot.foot_geoms)]
    fdir = np.array([math.cos(direction), math.sin(direction), 0.0]) * force

    fell = motors_off = ctrl_trig = steady = touched = False
    q_lock = robot.nominal_joints.copy()
    steps = 0
    ring: list[np.ndarray] = []
    out = dict(com=[], energy=[], fall_time=None, control_time=None, touchdown_time=None, frames=[])
    mass = np.zeros((m.nv, m.nv))
    for _ in range(n_steps):
        mujoco.mj_step1(m, d)
        t = d.time
        com = d.subtree_com[trunk].copy()
        mujoco.mj_subtreeVel(m, d)
        vel = d.subtree_linvel[trunk].copy()
        zaxis = d.xmat[trunk].reshape(3, 3)[:, 2]
        incl = math.atan2(math.hypot(zaxis[0], zaxis[1]), zaxis[2])
        centres, axes = robot.sole_frames(d)
        corners = centres[:, None, :] + np.einsum("kij,kcj->kci", axes[:, :, :2], signs[None] * half[:, None, :])
        contact = (corners[..., 2].min(axis=1) - floor <= mjx_state.CONTACT_HEIGHT_TOL) & (
            axes[:, 2, 2] >= math.cos(mjx_state.CONTACT_TILT_TOL)
        )
        cp = com[:2] + vel[:2] * math.sqrt(max(com[2] - floor, 1e-6) / 9.81)
        yaws = np.arctan2(axes[:, 1, 0], axes[:, 0, 0])
        pts = []
        for k in range(2):
            if contact[k]:
                rz = np.array([[math.cos(yaws[k]), -math.sin(yaws[k])], [math.sin(yaws[k]), math.cos(yaws[k])]])
                pts.append(centres[k, :2] + (signs * half[k]) @ rz.T)
        hull = _hull(np.concatenate(pts)) if pts else np.zeros((0, 2))
        trig = _signed_distance(cp, hull) > margin or incl > incl_limit
        q = d.qpos[robot.qpos_adr]
        if trig and not fell:
            fell, q_lock, steps, out["fall_time"] = True, q.copy(), 0, t
        motors_off = motors_off or incl > max_incl
        target = q_lock if fell else robot.nominal_joints
        d.ctrl[:] = pd_ctrl(robot, d.qpos, d.qvel, target, torque_scale=0.0 if motors_off else 1.0)
        if fell and not ctrl_trig and steps % every == 0:
            ring = (ring + [cp])[-window:]
            steady_now = len(ring) >= window and _collinearity(np.asarray(ring)) < tol
            if steady_now or steps * dt >= limit - 0.5 * dt:
                ctrl_trig, steady, out["control_time"], out["com_control"] = True, steady_now, t, com.copy()
        if fell:
            steps += 1
        wrench = np.zeros(6)
        if t < duration - 0.5 * dt:
            dz = floor + height - d.xipos[trunk][2]
            wrench = np.concatenate([fdir, np.cross([0.0, 0.0, dz], fdir)])
        d.xfrc_applied[trunk] = wrench
        out["com"].append(com)
        mujoco.mj_fullM(m, d, mass)
        out["energy"].append(0.5 * d.qvel @ mass @ d.qvel)
        out["frames"].append((d.geom_xpos.copy(), d.geom_xmat.copy()))
        low = com[2] - floor < robot.touchdown_height or min(_lowest(m, d, g) for g in non_foot) - floor <= outcomes.FLOOR_TOL
        if low and not touched:
            touched, out["touchdown_time"], out["com_touchdown"] = True, t, com.copy()
        if touched and t >= out["touchdown_time"] + MARGIN_S - 0.5 * dt:
            break
        mujoco.mj_step2(m, d)
    out["com"] = np.asarray(out["com"])
    out["energy"] = np.asarray(out["energy"])
    out["steady"] = steady
    if touched and ctrl_trig:
        delta = out["com_touchdown"][:2] - out["com_control"][:2]
        out["direction"] = math.atan2(delta[1], delta[0])
    return out


def c_reach(robot, frames, origin_xy: np.ndarray, direction: float) -> float:
    """Farthest extent (m) of the collision geoms along ``direction`` from ``origin_xy``, over all frames."""
    m = robot.mj_model
    u = np.array([math.cos(direction), math.sin(direction), 0.0])
    data = mujoco.MjData(m)
    best = -math.inf
    for xpos, xmat in frames:
        data.geom_xpos[:] = xpos
        data.geom_xmat[:] = xmat
        for g in outcomes.collision_geoms(robot):
            best = max(best, _support(m, data, int(g), u))
    return best - float(np.append(origin_xy, 0.0) @ u)


@pytest.fixture(scope="module")
def c_runs(robot, config):
    height = float(nominal_data(robot).subtree_com[robot.trunk_body][2] - robot.floor_z)
    return {
        e: c_pass1(robot, math.radians(DIRECTIONS_DEG[e]), FORCES_N[e], PUSH_S, height, config.n_steps) for e in C_ENVS
    }


# --------------------------------------------------------------------------
# State readers against MuJoCo C


def test_state_readers_match_mujoco_c(robot, mx):
    """CoM, CoM velocity, inclination, soles and contacts of random states vs MuJoCo C."""
    m = robot.mj_model
    rng = np.random.default_rng(3)
    states = []
    for k in range(4):
        qpos = robot.nominal_qpos.copy()
        qpos[robot.qpos_adr] += rng.normal(0.0, 0.15, robot.n_joints) * (k > 0)
        tilt = rng.normal(0.0, 0.2, 3) * (k > 0)
        quat = np.zeros(4)
        mujoco.mju_axisAngle2Quat(quat, tilt / max(np.linalg.norm(tilt), 1e-9), np.linalg.norm(tilt))
        qpos[robot.root_qpos_adr + 3 : robot.root_qpos_adr + 7] = quat
        qpos[robot.root_qpos_adr + 2] += 0.02 * k
        states.append((qpos, rng.normal(0.0, 1.0, m.nv)))
    qpos = jnp.asarray(np.stack([s[0] for s in states]), jnp.float32)
    qvel = jnp.asarray(np.stack([s[1] for s in states]), jnp.float32)

    @jax.jit
    @jax.vmap
    def read(qp, qv):
        dk = mjx.forward(mx, mjx.make_data(mx).replace(qpos=qp, qvel=qv))
        rs = mjx_state.planner_state(dk, robot)
        return rs, mjx_state.com_position(dk, robot), mjx_state.trunk_inclination(dk, robot), mjx_state.sole_frames(dk, robot)

    rs, com, incl, (centres, axes) = jax.tree.map(np.asarray, read(qpos, qvel))
    d = mujoco.MjData(m)
    for k, (qp, qv) in enumerate(states):
        d.qpos[:], d.qvel[:] = qp, qv
        mujoco.mj_forward(m, d)
        mujoco.mj_subtreeVel(m, d)
        np.testing.assert_allclose(com[k], d.subtree_com[robot.trunk_body], atol=1e-5)
        np.testing.assert_allclose(rs.com_pos[k], d.subtree_com[robot.trunk_body] - [0, 0, robot.floor_z], atol=1e-5)
        np.testing.assert_allclose(rs.com_vel[k], d.subtree_linvel[robot.trunk_body], atol=1e-4)
        z = d.xmat[robot.trunk_body].reshape(3, 3)[2, 2]
        assert incl[k] == pytest.approx(math.acos(np.clip(z, -1, 1)), abs=1e-3)
        c_centres, c_axes = robot.sole_frames(d)
        np.testing.assert_allclose(centres[k], c_centres, atol=1e-5)
        np.testing.assert_allclose(axes[k], c_axes, atol=1e-5)
        np.testing.assert_allclose(rs.sole_yaws[k], np.arctan2(c_axes[:, 1, 0], c_axes[:, 0, 0]), atol=1e-4)
        signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
        corners = c_centres[:, None, :] + np.einsum("kij,kcj->kci", c_axes[:, :, :2], signs[None] * robot.sole_half_extents[:, None, :])
        expect = (corners[..., 2].min(axis=1) - robot.floor_z <= mjx_state.CONTACT_HEIGHT_TOL) & (
            c_axes[:, 2, 2] >= math.cos(mjx_state.CONTACT_TILT_TOL)
        )
        np.testing.assert_array_equal(rs.in_contact[k], expect)
    # The nominal pose (k = 0) stands on both soles; the raised, tilted, bent ones do not.
    assert rs.in_contact[0].all() and not rs.in_contact[3].all()


# --------------------------------------------------------------------------
# Pass 1


def test_no_nan_and_absurd_pushes_diverge(empty):
    """Random pushes stay finite; 1e7 N (finite, 8.9e3 rad/s after one step in C) and a NaN force are DIVERGED."""
    out = empty.outcome
    assert np.isfinite(empty.final_qpos).all()  # diverged ones keep their last finite state
    assert np.isfinite(empty.latched.qpos).all() and np.isfinite(empty.latched.qvel).all()
    ok = empty.control_triggered
    assert np.isfinite(empty.planner_state.com_pos[ok]).all() and np.isfinite(empty.planner_state.com_vel[ok]).all()
    for e in (ABSURD, NAN_PUSH):
        assert out.status[e] == Status.DIVERGED and not out.safe[e] and not out.hit[e]
        assert empty.final_time[e] == 0.0  # frozen at the first step
    others = np.setdiff1d(np.arange(B), [ABSURD, NAN_PUSH])
    assert (out.status[others] != Status.DIVERGED).all()
    assert empty.fall_triggered[list(RANDOM)].all() and np.isfinite(empty.com_path[list(RANDOM)]).all()
    # Outcome fields are NaN only where they do not apply.
    fell = out.fell
    assert np.isfinite(out.touchdown_time[fell]).all() and np.isnan(out.touchdown_time[~fell]).all()
    assert np.isfinite(out.actual_direction[fell & ok]).all()


def test_gentle_push_does_not_fall(empty):
    e = GENTLE
    assert not empty.fall_triggered[e] and not empty.control_triggered[e]
    out = jax.tree.map(lambda x: x[e], empty.outcome)
    assert out.status == Status.NO_FALL and not out.fell and not out.safe and out.harmless
    # Run to rest: it stopped early, standing still, well before the cap.
    assert out.at_rest and out.end_time < MAX_TIME_S - 0.5
    com = empty.com_path[e]
    assert np.abs(com[:, :2]).max() < 0.03 and com[:, 2].min() > 0.65


def test_the_scan_stops_with_its_slowest_environment(empty, config, robot):
    """The batch simulates the steps of its slowest environment, rounded up to a segment (``mjxfall.sim.segments``;
    here one push is still moving at the 2 s cap: tests/test_validate.py shows a pass that stops before it); a
    finished environment is frozen, so its recorded CoM stands still after its last monitored step, which is
    what makes the filled records equal the full-length scan's."""
    dt = robot.mj_model.opt.timestep
    size = rollout.segment_length(config)
    last = np.rint(empty.outcome.end_time / dt).astype(int)  # each env's last monitored step
    needed = int(last.max()) + 1
    steps_run = empty.steps_run
    assert (steps_run == steps_run[0]).all()
    assert steps_run[0] == min(-(-needed // size) * size, config.n_steps)
    for e in range(B):
        tail = empty.com_path[e][last[e] + 1:]  # the state after its last step on (empty: ran to the cap)
        np.testing.assert_array_equal(tail, np.broadcast_to(tail[:1], tail.shape))


def test_hard_pushes_fall_and_trigger(empty):
    for e in C_ENVS:
        assert empty.fall_triggered[e] and empty.control_triggered[e]
        assert empty.fall_time[e] < empty.control_time[e] < empty.outcome.touchdown_time[e] <= HORIZON_S
        assert empty.outcome.status[e] == Status.FELL and empty.outcome.fell[e]
        # The latched state is the state at the control trigger.
        assert empty.latched.time[e] == pytest.approx(empty.control_time[e], abs=1e-6)
        assert empty.latched.controller.control_triggered[e] and empty.latched.controller.fall_triggered[e]
        np.testing.assert_allclose(empty.planner_state.com_pos[e][:2], empty.com_at_control[e][:2], atol=1e-6)


def test_mjx_matches_mujoco_c(empty, c_runs, robot):
    dt = robot.mj_model.opt.timestep
    n = int(round(COMPARE_S / dt))
    for e in C_ENVS:
        c = c_runs[e]
        err = np.linalg.norm(empty.com_path[e][:n] - c["com"][:n], axis=1).max()
        print(f"env {e}: CoM path {err * 1e3:.2f} mm; fall trigger MJX {empty.fall_time[e]:.3f} C {c['fall_time']:.3f}; "
              f"control MJX {empty.control_time[e]:.3f} C {c['control_time']:.3f}; touchdown MJX "
              f"{empty.outcome.touchdown_time[e]:.3f} C {c['touchdown_time']:.3f}; direction MJX "
              f"{math.degrees(empty.outcome.actual_direction[e]):.2f} C {math.degrees(c['direction']):.2f} deg")
        assert err < COM_TOL
        assert abs(empty.fall_time[e] - c["fall_time"]) <= 1.5 * dt
        assert abs(empty.control_time[e] - c["control_time"]) <= 4.5 * dt
        assert abs(empty.outcome.touchdown_time[e] - c["touchdown_time"]) < TD_TOL
        diff = (empty.outcome.actual_direction[e] - c["direction"] + math.pi) % (2 * math.pi) - math.pi
        assert abs(diff) < DIR_TOL


# --------------------------------------------------------------------------
# Object hits


def test_no_objects_nothing_hit(empty):
    out = empty.outcome
    assert not out.hit.any() and not out.hit_objects.any()
    assert (out.hit_object == -1).all() and (out.hit_body == -1).all() and np.isnan(out.hit_time).all()
    np.testing.assert_array_equal(out.safe, out.fell & (out.status != Status.DIVERGED))


@pytest.fixture(scope="module")
def placed(robot, run, empty, c_runs):
    """Objects on each compared fall path (0.7 m out) and just beyond the C robot's reach."""
    objects = np.zeros((B, N_OBJ, 4))
    reach = {}
    for e in C_ENVS:
        c = c_runs[e]
        origin = c["com_control"][:2]
        theta = c["direction"]
        u = np.array([math.cos(theta), math.sin(theta)])
        r = 0.15
        reach[e] = c_reach(robot, c["frames"], origin, theta)
        objects[e, 0] = [*(origin + 0.7 * u), r, 1.0]
        objects[e, 1] = [*(origin + (reach[e] + r + REACH_CLEARANCE) * u), r, 2.0]
        # Padding right on the path: never hit.
        objects[e, 2] = [*(origin + 0.5 * u), 0.0, 1.0]
    # The gentle push: a person 0.45 m in front, outside the robot (sole tips at 0.12 m).
    objects[GENTLE, 0] = [0.45 + 0.2, 0.0, 0.2, 1.7]
    return objects, reach, run(objects)


def test_objects_on_the_path_are_hit_and_beyond_reach_are_not(placed, robot):
    objects, reach, res = placed
    out = res.outcome
    for e in C_ENVS:
        print(f"env {e}: C reach {reach[e]:.3f} m; hit at {out.hit_time[e]:.3f} s by body {out.hit_body[e]}")
        assert out.hit[e] and out.hit_object[e] == 0 and not out.safe[e]
        np.testing.assert_array_equal(out.hit_objects[e], [True, False, False])
        assert out.hit_geom[e] in set(outcomes.collision_geoms(robot))
        assert robot.mj_model.geom_bodyid[out.hit_geom[e]] == out.hit_body[e]
        assert res.fall_time[e] < out.hit_time[e] <= out.end_time[e]
        assert out.hit_speed[e] > 0.0 and out.hit_energy[e] > 0.0
    assert not out.hit[GENTLE]


def test_hit_energy_matches_mujoco_c(placed, c_runs, robot):
    """The kinetic energy recorded at the first hit is MuJoCo C's 0.5 qvel' M qvel at that time (within 5 %)."""
    _, _, res = placed
    dt = robot.mj_model.opt.timestep
    for e in C_ENVS:
        k = int(round(res.outcome.hit_time[e] / dt))
        c_energy = c_runs[e]["energy"][k]
        mjx_energy = float(res.outcome.hit_energy[e])
        print(f"env {e}: energy at the first hit MJX {mjx_energy:.2f} J, C {c_energy:.2f} J; "
              f"approach speed {res.outcome.hit_speed[e]:.2f} m/s")
        assert mjx_energy == pytest.approx(c_energy, rel=ENERGY_TOL)


def test_objects_do_not_change_the_physics(placed, empty):
    np.testing.assert_array_equal(placed[2].final_qpos, empty.final_qpos)
    np.testing.assert_array_equal(placed[2].outcome.touchdown_time, empty.outcome.touchdown_time)


# --------------------------------------------------------------------------
# Pass 2, No Action, from the latched state


def test_pass2_no_action_reproduces_pass1(mx, robot, pushes, config, placed):
    objects, _, p1 = placed
    p1j = jax.tree.map(jnp.asarray, p1)
    o2 = jax.tree.map(np.asarray, rollout.pass2_no_action(mx, robot, pushes, jnp.asarray(objects, jnp.float32), p1j, config))
    o1 = p1.outcome
    np.testing.assert_array_equal(o2.status, o1.status)
    np.testing.assert_array_equal(o2.fell, o1.fell)
    np.testing.assert_array_equal(o2.hit_objects, o1.hit_objects)
    fell = o1.fell
    np.testing.assert_allclose(o2.touchdown_time[fell], o1.touchdown_time[fell], atol=0.011)
    np.testing.assert_allclose(o2.actual_direction[fell], o1.actual_direction[fell], atol=math.radians(0.5))
    np.testing.assert_allclose(o2.hit_time[o1.hit], o1.hit_time[o1.hit], atol=0.011)


def test_restart_data_rebuilds_the_latched_state(mx, empty):
    e = C_ENVS[0]
    lat = jax.tree.map(lambda x: jnp.asarray(x[e]), empty.latched)
    dx = rollout.restart_data(mx, lat)
    np.testing.assert_array_equal(np.asarray(dx.qpos), empty.latched.qpos[e])
    np.testing.assert_array_equal(np.asarray(dx.qvel), empty.latched.qvel[e])
    np.testing.assert_array_equal(np.asarray(dx.qacc_warmstart), empty.latched.qacc_warmstart[e])
    assert float(dx.time) == pytest.approx(float(empty.control_time[e]), abs=1e-6)


def test_a_confirmation_window_delays_the_fall_trigger_by_its_steps(robot, mx):
    """``fall_confirm_time``: the fall trigger fires once its condition has held that long in a row. One pass-1
    controller step, repeated on a state whose capture point is far outside the soles (the trunk moving at
    1 m/s): it fires at the first step without a window and at the fifth with 0.02 s (4 steps of 5 ms more);
    a step where the condition fails starts the count again."""
    d = mujoco.MjData(robot.mj_model)
    d.qpos[:] = robot.nominal_qpos
    d.qvel[int(robot.root_dof_adr)] = 1.0
    mujoco.mj_forward(robot.mj_model, d)
    moving = mjx.put_data(robot.mj_model, d)
    d.qvel[:] = 0.0
    mujoco.mj_forward(robot.mj_model, d)
    still = mjx.put_data(robot.mj_model, d)
    dt = float(robot.mj_model.opt.timestep)
    push = Push(direction=jnp.float32(0.0), force=jnp.float32(0.0), duration=jnp.float32(0.1),
                height=jnp.float32(np.nan))

    def fired_at(confirm_time, states):
        config = rollout.make_rollout_config(dt, fall_confirm_time=confirm_time)
        step = jax.jit(lambda dx, ctl: rollout._controller(mx, dx, ctl, robot, config, dt, push)[0])
        ctl = rollout._initial_controller(robot, config.planner.collinear_window)
        for k, dx in enumerate(states):
            ctl = step(dx, ctl)
            if bool(ctl.fall_triggered):
                return k
        return None

    assert rollout.make_rollout_config(dt, fall_confirm_time=0.02).fall_confirm_steps == 5
    assert fired_at(0.0, [moving] * 8) == 0
    assert fired_at(0.02, [moving] * 8) == 4
    assert fired_at(0.02, [moving, moving, moving, still] + [moving] * 8) == 8
    assert fired_at(0.02, [still] * 8) is None
