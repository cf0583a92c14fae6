"""Object-hit detection, touchdown geometry and the outcome bookkeeping (DESIGN 3.9).

References: brute-force sampling (points in spheres and in the real geoms,
tested against the cylinders one by one), exact support functions of
MuJoCo's primitive geoms, and hand-made monitor sequences. Robot
configurations come from MuJoCo C kinematics (random joint angles and root
poses); the JAX functions are fed its ``geom_xpos``/``geom_xmat``, so no MJX
step is compiled here.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxfall.robot import load_robot
from mjxfall.sim import outcomes
from mjxfall.sim.outcomes import Status

from tests.test_robot import ASIMO_SPEC, HUMANOID_SPEC

_G = mujoco.mjtGeom


@pytest.fixture(scope="module")
def asimo():
    return load_robot(None, ASIMO_SPEC)


@pytest.fixture(scope="module")
def humanoid():
    return load_robot(None, HUMANOID_SPEC)


def _ball(n: int, rng) -> np.ndarray:
    """n points uniform in the unit ball, plus n on its surface."""
    v = rng.normal(size=(2 * n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.concatenate([v[:n] * rng.uniform(0, 1, (n, 1)) ** (1 / 3), v[n:]])


def _inside_cylinders(points: np.ndarray, objects: np.ndarray, floor_z: float = 0.0) -> np.ndarray:
    """(P, N) how deep each point is inside each cylinder (negative outside), m."""
    h = np.linalg.norm(points[:, None, :2] - objects[None, :, :2], axis=-1)
    z = points[:, None, 2] - floor_z
    return np.minimum(np.minimum(objects[None, :, 2] - h, objects[None, :, 3] - z), z)


# --------------------------------------------------------------------------
# Sphere against cylinder


def test_sphere_cylinder_test_matches_brute_force():
    rng = np.random.default_rng(0)
    n = 400
    centres = np.column_stack([rng.uniform(-0.6, 0.6, n), rng.uniform(-0.6, 0.6, n), rng.uniform(-0.3, 1.7, n)])
    radii = rng.uniform(0.02, 0.3, n)
    objects = np.column_stack([rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n), rng.uniform(0.1, 0.5, n), rng.uniform(0.2, 1.5, n)])
    dist = np.asarray(
        jax.jit(jax.vmap(lambda c, o: outcomes.sphere_cylinder_distance(c[None], o[None])[0, 0]))(
            jnp.asarray(centres, jnp.float32), jnp.asarray(objects, jnp.float32)
        )
    )
    unit = _ball(20000, rng)
    mismatched = 0
    for k in range(n):
        pts = centres[k] + radii[k] * unit
        brute = _inside_cylinders(pts, objects[k : k + 1]).max() > 0
        formula = dist[k] < radii[k]
        if brute != formula:
            # Only a borderline case may differ (sampling resolution), within 2 % of the radius.
            assert abs(dist[k] - radii[k]) < 0.02 * radii[k], (k, dist[k], radii[k])
            mismatched += 1
    hits = int(np.sum(dist < radii))
    assert 0.15 * n < hits < 0.85 * n  # both outcomes well represented
    assert mismatched <= 3


def test_a_sphere_passing_over_the_rim_is_not_counted():
    """dh = dz = 0.75 rho: the plain "bottom below top and within r + rho" test says hit; it does not touch."""
    rho, r, height = 0.1, 0.3, 1.0
    c = np.array([[r + 0.75 * rho, 0.0, height + 0.75 * rho]])
    o = np.array([[0.0, 0.0, r, height]])
    d = float(outcomes.sphere_cylinder_distance(jnp.asarray(c), jnp.asarray(o))[0, 0])
    assert d == pytest.approx(0.75 * rho * math.sqrt(2), rel=1e-5) and d > rho
    assert _inside_cylinders(c + rho * _ball(20000, np.random.default_rng(1)), o).max() < 0


# --------------------------------------------------------------------------
# Cover spheres of the geoms


def _sample_geom(m, g: int, n: int, rng, volume: bool = True) -> np.ndarray:
    """Points of geom g, geom frame: volume and surface (corners included); boxes: surface only unless ``volume``.

    The cover of a box covers its surface only (see mjxfall.sim.outcomes).
    """
    t, size = m.geom_type[g], m.geom_size[g]
    if t == _G.mjGEOM_SPHERE:
        return size[0] * _ball(n, rng)
    if t == _G.mjGEOM_CAPSULE:
        axis = np.column_stack([np.zeros(2 * n), np.zeros(2 * n), rng.uniform(-size[1], size[1], 2 * n)])
        return axis + size[0] * _ball(n, rng)
    if t == _G.mjGEOM_BOX:
        vol = rng.uniform(-1, 1, (n, 3))
        face = rng.uniform(-1, 1, (n, 3))
        k = rng.integers(0, 3, n)
        face[np.arange(n), k] = np.sign(face[np.arange(n), k])
        edge = rng.uniform(-1, 1, (n, 3))
        for j in range(3):
            rows = np.arange(n) % 3 != j
            edge[rows, j] = np.sign(edge[rows, j])
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        return np.concatenate(([vol] if volume else []) + [face, edge, corners]) * size
    raise AssertionError(t)


def _inside_geom(m, g: int, local: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Whether each sphere (geom frame) lies inside geom g, up to 1e-9 m."""
    t, size = m.geom_type[g], m.geom_size[g]
    if t == _G.mjGEOM_SPHERE:
        return np.linalg.norm(local, axis=1) + radius <= size[0] + 1e-9
    if t == _G.mjGEOM_CAPSULE:
        z = np.clip(local[:, 2], -size[1], size[1])
        return np.linalg.norm(local - np.column_stack([0 * z, 0 * z, z]), axis=1) + radius <= size[0] + 1e-9
    return np.all(np.abs(local) + radius[:, None] <= size + 1e-9, axis=1)


#: Documented worst gaps of the cover (module docstring of mjxfall.sim.outcomes), in sphere radii.
_GAP_BOUND = {_G.mjGEOM_SPHERE: 1e-6, _G.mjGEOM_CAPSULE: 0.0323, _G.mjGEOM_BOX: 0.733}


@pytest.mark.parametrize("which", ["asimo", "humanoid"])
def test_cover_spheres_lie_inside_and_cover_their_geoms(which, request):
    robot = request.getfixturevalue(which)
    m = robot.mj_model
    tables = outcomes.geom_tables(robot)
    rng = np.random.default_rng(2)
    assert set(tables.sphere_geom) == set(tables.geoms)
    assert set(tables.geoms) >= set(robot.floor_contact_geoms)
    for g in tables.geoms:
        rows = tables.sphere_geom == g
        local, radius = tables.sphere_local[rows], tables.sphere_radius[rows]
        assert np.all(tables.sphere_body[rows] == m.geom_bodyid[g])
        assert _inside_geom(m, int(g), local, radius).all(), g
        pts = _sample_geom(m, int(g), 4000, rng, volume=False)
        gap = (np.linalg.norm(pts[:, None, :] - local[None], axis=-1) - radius[None]).min(axis=1).max()
        assert gap <= _GAP_BOUND[int(m.geom_type[g])] * radius.max() + 1e-9, (g, gap, radius.max())
    if which == "asimo":
        # The ASIMO-like model: 13 collision geoms (the floor pairs), the visor and ankles left out.
        assert len(tables.geoms) == 13 and tables.n_spheres < 600
        names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in tables.geoms}
        assert "visor" not in names and "l_ankle" not in names


# --------------------------------------------------------------------------
# Hits on whole robot configurations


def _random_configs(robot, n: int, rng):
    """MjData copies at random joint angles and root poses (kinematics only)."""
    m = robot.mj_model
    out = []
    for _ in range(n):
        d = mujoco.MjData(m)
        d.qpos[:] = robot.nominal_qpos
        lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
        d.qpos[robot.qpos_adr] = rng.uniform(np.maximum(lo, -1.0), np.minimum(hi, 1.0))
        axis = rng.normal(size=3)
        quat = np.zeros(4)
        mujoco.mju_axisAngle2Quat(quat, axis / np.linalg.norm(axis), rng.uniform(0, 1.4))
        a = robot.root_qpos_adr
        d.qpos[a : a + 3] = [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.2, 0.8)]
        d.qpos[a + 3 : a + 7] = quat
        mujoco.mj_kinematics(m, d)
        out.append(d)
    return out


def test_object_hits_match_brute_force_on_random_configurations(asimo):
    robot, m = asimo, asimo.mj_model
    tables = outcomes.geom_tables(robot)
    rng = np.random.default_rng(4)
    configs = _random_configs(robot, 24, rng)
    n_obj = 6
    objects = np.column_stack(
        [rng.uniform(-1.2, 1.2, (24 * n_obj, 2)), rng.uniform(0.05, 0.4, 24 * n_obj), rng.uniform(0.2, 1.6, 24 * n_obj)]
    ).reshape(24, n_obj, 4)
    xpos = np.stack([d.geom_xpos for d in configs])
    xmat = np.stack([d.geom_xmat.reshape(-1, 3, 3) for d in configs])
    hits = jax.tree.map(
        np.asarray,
        jax.jit(jax.vmap(lambda a, b, o: outcomes.object_hits(a, b, o, tables, robot.floor_z)))(
            jnp.asarray(xpos, jnp.float32), jnp.asarray(xmat, jnp.float32), jnp.asarray(objects, jnp.float32)
        ),
    )
    gap = {int(g): _GAP_BOUND[int(m.geom_type[g])] * tables.sphere_radius[tables.sphere_geom == g].max() for g in tables.geoms}
    n_hit = n_deep = 0
    for k, d in enumerate(configs):
        deep = np.zeros(n_obj, bool)  # some covered geom point is inside by more than that geom's cover gap
        touched = np.zeros(n_obj, bool)  # some geom point is inside at all
        overlapping = [set() for _ in range(n_obj)]
        for g in tables.geoms:
            rot = d.geom_xmat[g].reshape(3, 3)
            pts = d.geom_xpos[g] + _sample_geom(m, int(g), 3000, rng) @ rot.T
            depth = _inside_cylinders(pts, objects[k], robot.floor_z).max(axis=0)
            covered = d.geom_xpos[g] + _sample_geom(m, int(g), 3000, rng, volume=False) @ rot.T
            deep |= _inside_cylinders(covered, objects[k], robot.floor_z).max(axis=0) > gap[int(g)] + 1e-4
            touched |= depth > 0
            for j in np.nonzero(depth > 0)[0]:
                overlapping[j].add(int(g))
        # Cover spheres lie inside the geoms: a cover hit (1 mm deep, for the sampling) is a real overlap ...
        assert not np.any(hits.hit[k] & (hits.depth[k] > 1e-3) & ~touched), k
        # ... and a real overlap deeper than the cover's gap is always found.
        assert np.all(hits.hit[k][deep]), k
        for j in np.nonzero(hits.hit[k] & (hits.depth[k] > 1e-3))[0]:
            assert hits.geom[k, j] in overlapping[j] and hits.body[k, j] == m.geom_bodyid[hits.geom[k, j]]
        assert np.all(hits.geom[k][~hits.hit[k]] == -1)
        n_hit += int(hits.hit[k].sum())
        n_deep += int(deep.sum())
    assert n_hit >= 20 and n_deep >= 15  # the sample exercises both outcomes
    assert n_hit < 24 * n_obj - 20


def test_padding_objects_never_hit(asimo):
    robot = asimo
    tables = outcomes.geom_tables(robot)
    d = _random_configs(robot, 1, np.random.default_rng(5))[0]
    torso = d.xpos[mujoco.mj_name2id(robot.mj_model, mujoco.mjtObj.mjOBJ_BODY, "torso")]
    x, y = torso[:2]
    objects = np.array([[x, y, 0.5, 2.0], [x, y, 0.0, 2.0], [x, y, -0.3, 2.0], [x, y, 0.5, 0.0], [x, y, 0.5, -1.0]])
    hits = outcomes.object_hits(
        jnp.asarray(d.geom_xpos), jnp.asarray(d.geom_xmat.reshape(-1, 3, 3)), jnp.asarray(objects), tables, robot.floor_z
    )
    np.testing.assert_array_equal(np.asarray(hits.hit), [True, False, False, False, False])
    np.testing.assert_array_equal(np.asarray(hits.geom)[1:], -1)
    np.testing.assert_array_equal(np.asarray(outcomes.valid_objects(jnp.asarray(objects))), [True, False, False, False, False])


# --------------------------------------------------------------------------
# Touchdown geometry


@pytest.mark.parametrize("which", ["asimo", "humanoid"])
def test_lowest_points_are_exact(which, request):
    robot = request.getfixturevalue(which)
    m = robot.mj_model
    tables = outcomes.geom_tables(robot)
    rng = np.random.default_rng(6)
    assert not set(tables.floor_geoms) & set(robot.foot_geoms)
    for d in _random_configs(robot, 5, rng):
        low = np.asarray(
            outcomes.lowest_points(jnp.asarray(d.geom_xpos), jnp.asarray(d.geom_xmat.reshape(-1, 3, 3)), tables)
        )
        for i, g in enumerate(tables.floor_geoms):
            rot = d.geom_xmat[g].reshape(3, 3)
            pts = d.geom_xpos[g] + _sample_geom(m, int(g), 3000, rng) @ rot.T
            assert pts[:, 2].min() >= low[i] - 1e-6  # nothing lower
            assert pts[:, 2].min() <= low[i] + 0.01  # and it is attained (sampling resolution)
        on = bool(outcomes.non_foot_on_floor(jnp.asarray(d.geom_xpos), jnp.asarray(d.geom_xmat.reshape(-1, 3, 3)), tables, robot.floor_z))
        assert on == bool(low.min() - robot.floor_z <= outcomes.FLOOR_TOL)


# --------------------------------------------------------------------------
# Monitor and outcome


def _hits(flags, depth=None, geom=None, body=None):
    flags = jnp.asarray(flags, bool)
    n = flags.shape[0]
    depth = jnp.where(flags, jnp.asarray(depth if depth is not None else np.ones(n), jnp.float32), -jnp.inf)
    geom = jnp.where(flags, jnp.asarray(geom if geom is not None else np.arange(n) + 10), -1).astype(jnp.int32)
    body = jnp.where(flags, jnp.asarray(body if body is not None else np.arange(n) + 20), -1).astype(jnp.int32)
    return outcomes.ObjectHits(hit=flags, sphere=jnp.zeros(n, jnp.int32), depth=depth, geom=geom, body=body)


def _read(time, com, touchdown, hits, speed=None, energy=0.0, resting=False, standing=False):
    n = hits.hit.shape[0]
    return outcomes.Readout(
        time=jnp.asarray(time, jnp.float32), com=jnp.asarray(com, jnp.float32), touchdown=jnp.asarray(touchdown),
        hits=hits, approach_speed=jnp.asarray(speed if speed is not None else np.zeros(n), jnp.float32),
        energy=jnp.asarray(energy, jnp.float32), trunk_rot=jnp.eye(3), settled=jnp.asarray(True),
        resting=jnp.asarray(resting), standing=jnp.asarray(standing))


REST = 3  # steps of rest that make "at rest" in these tests


def _update(mon, *args, active=True, **kwargs):
    return outcomes.update_monitor(mon, _read(*args, **kwargs), jnp.asarray(active), REST)


def test_monitor_records_the_first_hit_and_touchdown():
    mon = outcomes.init_monitor(3)
    com = jnp.array([0.1, 0.0, 0.6])
    mon = _update(mon, 0.1, com, False, _hits([False, False, False]))
    assert not bool(mon.hit) and int(mon.hit_object) == -1 and np.isnan(float(mon.hit_speed))
    # Two objects at once: the deeper one is the first hit, with its approach speed and the energy then.
    mon = _update(mon, 0.2, com, False, _hits([False, True, True], depth=[0, 0.01, 0.03]), speed=[0.0, 0.4, 1.5],
                  energy=12.5)
    assert int(mon.hit_object) == 2 and int(mon.hit_geom) == 12 and int(mon.hit_body) == 22 and float(mon.hit_time) == pytest.approx(0.2)
    assert float(mon.hit_speed) == pytest.approx(1.5) and float(mon.hit_energy) == pytest.approx(12.5)
    # Later hits add to hit_objects but do not replace the first.
    mon = _update(mon, 0.3, com, True, _hits([True, False, False]), speed=[3.0, 0.0, 0.0], energy=40.0)
    assert int(mon.hit_object) == 2 and float(mon.hit_time) == pytest.approx(0.2) and float(mon.hit_speed) == pytest.approx(1.5)
    np.testing.assert_array_equal(np.asarray(mon.hit_objects), [True, True, True])
    assert bool(mon.touched) and float(mon.touchdown_time) == pytest.approx(0.3)
    # Inactive steps change nothing.
    before = jax.tree.map(np.asarray, mon)
    after = jax.tree.map(np.asarray, _update(mon, 0.4, 2 * com, True, _hits([True, True, True]), resting=True,
                                             active=False))
    jax.tree.map(np.testing.assert_array_equal, before, after)


def test_rest_needs_consecutive_resting_steps():
    mon = outcomes.init_monitor(1)
    com = jnp.array([0.0, 0.0, 0.68])
    for k, resting in enumerate([True, True, False, True, True]):
        mon = _update(mon, 0.1 * k, com, False, _hits([False]), resting=resting, standing=True)
        assert not bool(mon.at_rest)  # the streak was broken at the third step
    mon = _update(mon, 0.5, com, False, _hits([False]), resting=True, standing=True)
    assert bool(mon.at_rest) and int(mon.rest_steps) == REST and float(mon.end_time) == pytest.approx(0.5)


def _finish(mon, controlled=True, fall_triggered=True):
    com_ctrl = jnp.array([0.05, 0.0, 0.68])
    return jax.tree.map(np.asarray, outcomes.finish_outcome(mon, com_ctrl, jnp.asarray(controlled),
                                                            jnp.asarray(fall_triggered)))


def _at_rest(mon, com, standing, t0=2.0):
    for k in range(REST):
        mon = _update(mon, t0 + 0.005 * k, com, False, _hits([False, False]), resting=True, standing=standing)
    return mon


def test_outcome_status_direction_and_safety():
    """Each status of DESIGN 3.9 from a constructed monitor, and the verdict fields."""
    base = outcomes.init_monitor(2)
    standing = jnp.array([0.05, 0.0, 0.68])
    # Nothing seen by the cap: delayed, never harmless.
    out = _finish(base)
    assert out.status == Status.DELAYED and not out.harmless and not out.safe and np.isnan(out.actual_direction)
    # Standing at rest: caught after a fall trigger, no_fall without one; both harmless.
    still = _at_rest(base, standing, True)
    assert _finish(still).status == Status.CAUGHT and _finish(still).caught and _finish(still).harmless
    assert _finish(still, fall_triggered=False).status == Status.NO_FALL and _finish(still, fall_triggered=False).harmless
    # At rest but not standing (kneeling, a sole off the floor): delayed.
    assert _finish(_at_rest(base, standing, False)).status == Status.DELAYED
    # Standing but still moving at the cap: delayed, not caught (a fall the step only postponed).
    moving = _update(base, 2.9, standing, False, _hits([False, False]), resting=False, standing=True)
    assert _finish(moving).status == Status.DELAYED and not _finish(moving).harmless
    # A touchdown is a fall whenever it happens.
    fell = _update(base, 2.4, jnp.array([0.05, 0.5, 0.3]), True, _hits([False, False]))
    out = _finish(fell)
    assert out.status == Status.FELL and out.fell and out.safe and out.harmless
    assert out.actual_direction == pytest.approx(math.pi / 2, abs=1e-6) and out.touchdown_time == pytest.approx(2.4)
    assert np.isnan(_finish(fell, controlled=False).actual_direction)
    # A hit after touchdown, and a hit without any fall: both hits, never harmless.
    hit = _update(fell, 2.6, jnp.zeros(3), False, _hits([False, True]))
    out = _finish(hit)
    assert out.status == Status.FELL and out.hit and not out.safe and not out.harmless and out.hit_object == 1
    lean = _at_rest(_update(base, 1.0, standing, False, _hits([True, False])), standing, True)
    out = _finish(lean)
    assert out.status == Status.CAUGHT and out.hit and not out.harmless
    diverged = _finish(fell.replace(diverged=jnp.array(True)))
    assert diverged.status == Status.DIVERGED and not diverged.safe and not diverged.harmless
    marked = outcomes.mark_unavoidable(outcomes.finish_outcome(fell, standing, True, True), jnp.array(True))
    assert int(marked.status) == Status.UNAVOIDABLE and bool(marked.harmless)
    kept = outcomes.mark_unavoidable(outcomes.finish_outcome(still, standing, True, True), jnp.array(True))
    assert int(kept.status) == Status.CAUGHT


def test_status_labels_come_from_the_enum():
    from mjxfall import store

    assert store.STATUS_LABELS == tuple(s.name.lower() for s in Status)
    assert [Status(i).label for i in range(len(Status))] == list(store.STATUS_LABELS)


# --------------------------------------------------------------------------
# The run-to-rest monitor step on real MJX states


def _lying(robot, speed, dx=0.0):
    """MuJoCo C data of the robot lying on its back on the floor, ``dx`` m along +x, sliding along +x at ``speed`` m/s."""
    from mjxfall.robot import nominal_data

    m = robot.mj_model
    d = nominal_data(robot)
    a = robot.root_qpos_adr
    d.qpos[a] += dx
    d.qpos[a + 2] = robot.floor_z + 0.12
    d.qpos[a + 3:a + 7] = [math.cos(-math.pi / 4), 0.0, math.sin(-math.pi / 4), 0.0]  # pitched back 90 deg
    d.qvel[:] = 0.0
    d.qvel[robot.mj_model.jnt_dofadr[m.body_jntadr[robot.trunk_body]]] = speed
    d.time = 2.0
    mujoco.mj_forward(m, d)
    return d


def test_monitor_step_runs_on_past_touchdown_and_sees_a_later_hit(asimo):
    """A robot already down is not finished while it still moves, a post it slides into then is a hit, and
    it is finished once at rest: the CoM within the rest ball for the rest time (the rule of DESIGN 3.9; the
    old monitor stopped a margin after touchdown)."""
    from mujoco import mjx

    from mjxfall.sim.rollout import make_rollout_config

    m = asimo.mj_model
    mx = mjx.put_model(m)
    tables = outcomes.geom_tables(asimo)
    config = make_rollout_config(m.opt.timestep, horizon=1.5, max_time=3.0)
    moving, still = (mjx.put_data(m, _lying(asimo, v)) for v in (0.5, 0.0))
    slid = mjx.put_data(m, _lying(asimo, 0.5, dx=0.05))  # 5 cm on: out of the 1 cm rest ball
    post = jnp.array([[float(moving.subtree_com[asimo.trunk_body][0]), 0.0, 0.3, 1.0]], jnp.float32)
    step = jax.jit(lambda dk, mon, objects: outcomes.monitor_step(mx, dk, dk, mon, jnp.asarray(True), asimo, tables,
                                                                 objects, config, 0.1))
    fallen = outcomes.init_monitor(1).replace(touched=jnp.array(True), touchdown_time=jnp.float32(1.0),
                                              touchdown_com=jnp.zeros(3))
    # Down and sliding, no object: not finished (the old rule stopped at touchdown + margin).
    mon, advance, finished = step(moving, fallen, jnp.zeros((1, 4)))
    assert bool(advance) and not bool(finished) and not bool(mon.at_rest) and not bool(mon.hit)
    mon, _, finished = step(slid, mon.replace(rest_steps=jnp.int32(config.rest_steps - 1)), jnp.zeros((1, 4)))
    assert not bool(finished) and int(mon.rest_steps) == 0  # moved 5 cm: a new rest window
    # A post under the sliding body, a second after touchdown: a hit, with its severity.
    mon, _, finished = step(moving, fallen, post)
    assert bool(mon.hit) and float(mon.hit_time) == pytest.approx(2.0) and not bool(finished)
    assert float(mon.hit_energy) == pytest.approx(0.5 * float(m.body_subtreemass[asimo.trunk_body]) * 0.25, rel=0.2)
    # Still: the rest streak grows one step at a time and ends the rollout when it reaches the rest time.
    mon, _, _ = step(still, fallen, jnp.zeros((1, 4)))  # the window's first step: where it starts
    assert int(mon.rest_steps) == 0
    mon = mon.replace(rest_steps=jnp.int32(config.rest_steps - 2))
    mon, _, finished = step(still, mon, jnp.zeros((1, 4)))
    assert not bool(finished) and int(mon.rest_steps) == config.rest_steps - 1
    mon, _, finished = step(still, mon, jnp.zeros((1, 4)))
    assert bool(finished) and bool(mon.at_rest)
    out = outcomes.finish_outcome(mon, jnp.zeros(3), jnp.asarray(True), jnp.asarray(True))
    assert int(out.status) == Status.FELL and bool(out.at_rest)


def test_rotation_angle_is_exact_near_zero_and_at_large_angles():
    def rot_z(a):
        c, s = math.cos(a), math.sin(a)
        return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], jnp.float32)

    for a in (0.0, 1e-3, 0.035, 1.0, 3.0):
        assert float(outcomes.rotation_angle(rot_z(0.3), rot_z(0.3 + a))) == pytest.approx(a, abs=2e-6)
    assert math.isnan(float(outcomes.rotation_angle(jnp.full((3, 3), jnp.nan), jnp.eye(3))))
