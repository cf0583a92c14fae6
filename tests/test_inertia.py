"""Inertia shaping kernels (mjxfall.kernels.inertia) and their MJX readers (mjxfall.sim.shaping).

References:
  * CRB inertia at the CoM: MuJoCo C's own composite inertia of the whole
    tree, ``MjData.crb[trunk][:6]`` after ``mj_forward`` (``mj_crb``: the
    composite rigid body inertia of the root's subtree about
    ``subtree_com[root]``, the whole-robot CoM, in MuJoCo's
    ``[xx, yy, zz, xy, xz, yz]`` order); about another point P the
    parallel-axis theorem from it (total mass ``body_subtreemass``).
  * Angular momentum: MuJoCo C's ``mj_objectVelocity`` of every body.
  * Inertia Jacobian (float32 jacfwd through ``mjx.kinematics``): central
    finite differences (h = 1e-5 rad) of the same CRB computed with MuJoCo
    C's ``mj_kinematics`` in float64, with the anchor foot re-placed in
    NumPy. Tolerance: 2e-4 of the largest |entry| (float32 rounding of
    kinematics chains ~1e-6 relative; measured below 3e-5).
  * Desired inertia: 4096 seeded random (I_P, L, u_d) in float32 and the
    edges (L = 0, u_d along and against L): ``I_d w_d = L`` to 1e-4 of |L|
    and every eigenvalue of I_d positive.

One jitted ``inertia_jacobian`` (about 25-100 s to compile on a loaded
2-core CPU; the persistent cache keeps it) is shared by a module fixture.
Finite Jacobians over many states: tests/test_shaping.py (every step of
the closed loop, and a random batch through the controller hook).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import mjxfall
from mjxfall.kernels import inertia as ik
from mjxfall.robot import load_robot, nominal_data
from mjxfall.sim import shaping as sh

from tests.test_robot import ASIMO_SPEC

CRB_ATOL = 2e-5  # kg m^2 (inertias of 0.3-20 kg m^2 in float32)
CRB_RTOL = 2e-6
JAC_TOL = 2e-4  # of max |J|
FD_STEP = 1e-5  # rad
CONSTRAINT_RTOL = 1e-4
N_RANDOM = 4096


@pytest.fixture(scope="module")
def robot():
    return load_robot(None, ASIMO_SPEC)


@pytest.fixture(scope="module")
def mx(robot):
    return mjx.put_model(robot.mj_model)


def _random_data(robot, seed, joint_scale=0.3, vel_scale=0.5):
    m = robot.mj_model
    rng = np.random.default_rng(seed)
    d = nominal_data(robot)
    q = d.qpos[robot.qpos_adr] + rng.normal(size=robot.n_joints) * joint_scale
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    d.qpos[robot.qpos_adr] = np.clip(q, lo, hi)
    # Tilt and move the root too.
    quat = np.array([1.0, *rng.normal(size=3) * 0.2])
    d.qpos[robot.root_qpos_adr + 3 : robot.root_qpos_adr + 7] = quat / np.linalg.norm(quat)
    d.qpos[robot.root_qpos_adr : robot.root_qpos_adr + 3] += rng.normal(size=3) * 0.1
    d.qvel[:] = rng.normal(size=m.nv) * vel_scale
    mujoco.mj_forward(m, d)
    return d


def _numpy_crb(m, d, point, bodies, anchor=None, ref=None):
    """CRB about ``point`` with NumPy; with ``anchor``, body poses re-placed so the anchor has its pose in ``ref``."""
    xipos = d.xipos[bodies].copy()
    ximat = d.ximat[bodies].reshape(-1, 3, 3).copy()
    if anchor is not None:
        t = ref.xmat[anchor].reshape(3, 3) @ d.xmat[anchor].reshape(3, 3).T
        xipos = (xipos - d.xpos[anchor]) @ t.T + ref.xpos[anchor]
        ximat = np.einsum("ij,bjk->bik", t, ximat)
    r = xipos - point
    out = np.zeros((3, 3))
    for k, b in enumerate(bodies):
        out += ximat[k] @ np.diag(m.body_inertia[b]) @ ximat[k].T
        out += m.body_mass[b] * (r[k] @ r[k] * np.eye(3) - np.outer(r[k], r[k]))
    return out


@pytest.fixture(scope="module")
def jac_fn(mx, robot):
    return jax.jit(lambda dx, p, a: sh.inertia_jacobian(mx, dx, robot, p, a))


# --------------------------------------------------------------------------
# CRB inertia


def test_vec_roundtrip_and_order():
    inertia = np.array([[1.0, 0.1, 0.2], [0.1, 2.0, 0.3], [0.2, 0.3, 3.0]])
    v = np.asarray(ik.inertia_to_vec(jnp.asarray(inertia)))
    np.testing.assert_allclose(v, [1.0, 2.0, 3.0, 0.1, 0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ik.vec_to_inertia(jnp.asarray(v))), inertia, rtol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_crb_at_com_equals_mujoco_composite_inertia(robot, mx, seed):
    m = robot.mj_model
    d = _random_data(robot, seed)
    dx = mjx.put_data(m, d)
    bodies = sh.robot_bodies(robot)
    com = d.subtree_com[robot.trunk_body]
    got = np.asarray(sh.crb_inertia_vec_from_data(mx, dx, jnp.asarray(com, jnp.float32), bodies))
    want = d.crb[robot.trunk_body][:6]  # MuJoCo C: composite inertia of the whole tree about its CoM
    # The crb's first moment about its own CoM is zero: the reference point is the CoM.
    assert np.abs(d.crb[robot.trunk_body][6:9]).max() < 1e-9
    np.testing.assert_allclose(got, want, rtol=CRB_RTOL, atol=CRB_ATOL)


@pytest.mark.parametrize("seed", [3, 4])
def test_crb_about_cop_follows_parallel_axis(robot, mx, seed):
    m = robot.mj_model
    d = _random_data(robot, seed)
    dx = mjx.put_data(m, d)
    com = d.subtree_com[robot.trunk_body]
    mass = m.body_subtreemass[robot.trunk_body]
    rng = np.random.default_rng(seed)
    for _ in range(3):
        p = np.array([*rng.normal(size=2) * 0.2, robot.floor_z])
        got = np.asarray(sh.crb_inertia_from_data(mx, dx, jnp.asarray(p, jnp.float32), sh.robot_bodies(robot)))
        i_com = np.asarray(ik.vec_to_inertia(jnp.asarray(d.crb[robot.trunk_body][:6])))
        want = i_com + mass * ((com - p) @ (com - p) * np.eye(3) - np.outer(com - p, com - p))
        np.testing.assert_allclose(got, want, rtol=CRB_RTOL * 10, atol=CRB_ATOL * 10)
        steiner = np.asarray(ik.parallel_axis(jnp.asarray(i_com), mass, jnp.asarray(com), jnp.asarray(p)))
        np.testing.assert_allclose(steiner, want, rtol=1e-6, atol=1e-6)


def test_angular_momentum_matches_mujoco(robot, mx):
    m = robot.mj_model
    d = _random_data(robot, 5, vel_scale=1.0)
    dx = mjx.put_data(m, d)
    p = np.array([0.1, -0.05, robot.floor_z])
    got = np.asarray(sh.angular_momentum_from_data(mx, dx, jnp.asarray(p, jnp.float32), sh.robot_bodies(robot)))
    want = np.zeros(3)
    for b in sh.robot_bodies(robot):
        v6 = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, int(b), v6, 0)  # world frame, at the body CoM
        rot = d.ximat[b].reshape(3, 3)
        want += rot @ np.diag(m.body_inertia[b]) @ rot.T @ v6[:3] + m.body_mass[b] * np.cross(d.xipos[b] - p, v6[3:])
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


# --------------------------------------------------------------------------
# Jacobian


@pytest.mark.parametrize("anchored", [False, True])
def test_inertia_jacobian_matches_central_differences(robot, mx, jac_fn, anchored):
    m = robot.mj_model
    d = _random_data(robot, 7)
    bodies = sh.robot_bodies(robot)
    p = np.array([0.12, -0.08, robot.floor_z])
    anchor = int(robot.foot_bodies[1]) if anchored else None
    dx = mjx.put_data(m, d)
    vec, jac = jac_fn(dx, jnp.asarray(p, jnp.float32), None if anchor is None else jnp.int32(anchor))
    vec, jac = np.asarray(vec), np.asarray(jac)
    assert np.isfinite(jac).all()
    np.testing.assert_allclose(vec, np.asarray(ik.inertia_to_vec(jnp.asarray(_numpy_crb(m, d, p, bodies)))),
                               rtol=1e-5, atol=1e-5)
    fd = np.zeros((6, robot.n_joints))
    work = mujoco.MjData(m)
    for j, adr in enumerate(robot.qpos_adr):
        vals = []
        for s in (1.0, -1.0):
            work.qpos[:] = d.qpos
            work.qpos[adr] += s * FD_STEP
            mujoco.mj_kinematics(m, work)
            crb = _numpy_crb(m, work, p, bodies, anchor, d)
            vals.append(np.array([crb[a, b] for a, b in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))]))
        fd[:, j] = (vals[0] - vals[1]) / (2 * FD_STEP)
    err = np.abs(jac - fd).max() / np.abs(fd).max()
    print(f"anchored={anchored}: max |J| {np.abs(fd).max():.3f} kg m^2/rad, max error {err:.2e} of it")
    assert err < JAC_TOL
    if anchored:
        # Upper-body joints do not move the anchor foot relative to the root: same columns either way.
        vec0, jac0 = jac_fn(dx, jnp.asarray(p, jnp.float32), None)
        up = np.asarray(robot.upper_body)
        np.testing.assert_allclose(jac[:, up], np.asarray(jac0)[:, up], rtol=1e-3, atol=1e-4 * np.abs(fd).max())


# --------------------------------------------------------------------------
# Desired inertia


def _random_inputs(n, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, 3, 3))
    inertia = np.einsum("bij,bkj->bik", a, a) + 0.05 * np.eye(3)
    momentum = rng.normal(size=(n, 3)) * rng.uniform(0.01, 30.0, (n, 1))
    direction = rng.uniform(-np.pi, np.pi, n)
    return inertia.astype(np.float32), momentum.astype(np.float32), direction.astype(np.float32)


def _check_desired(out, inertia, momentum):
    i_d = np.asarray(out.inertia, np.float64)
    w = np.asarray(out.omega, np.float64)
    resid = np.einsum("bij,bj->bi", i_d, w) - momentum
    scale = np.linalg.norm(momentum, axis=-1)
    rel = np.linalg.norm(resid, axis=-1) / scale
    eig = np.linalg.eigvalsh(0.5 * (i_d + np.swapaxes(i_d, 1, 2)))
    np.testing.assert_allclose(i_d, np.swapaxes(i_d, 1, 2), atol=1e-6 * np.abs(i_d).max())
    return rel, eig


def test_desired_inertia_constraint_and_positive_definite_random():
    inertia, momentum, direction = _random_inputs(N_RANDOM, 0)
    out = jax.jit(jax.vmap(ik.desired_inertia))(inertia, momentum, direction)
    rel, eig = _check_desired(out, inertia, momentum)
    print(f"max |I_d w_d - L| / |L| {rel.max():.2e}; min eigenvalue {eig.min():.2e}; "
          f"axis limited in {np.mean(np.asarray(out.limited)):.0%}")
    assert rel.max() < CONSTRAINT_RTOL
    assert (eig[:, 0] > 0).all()
    assert np.asarray(out.active).all()
    # w_d lies within max_angle of L, and along z x u_d where that was already so.
    cos = np.einsum("bi,bi->b", np.asarray(out.axis), momentum) / np.linalg.norm(momentum, axis=-1)
    assert (cos >= np.cos(ik.DEFAULT_MAX_ANGLE) - 1e-4).all()  # float32 rounding: 1.2e-5 seen
    free = ~np.asarray(out.limited)
    want = np.stack([-np.sin(direction), np.cos(direction), np.zeros_like(direction)], -1)
    np.testing.assert_allclose(np.asarray(out.axis)[free], want[free], atol=1e-5)
    # The moment of inertia about the axis is kept (the magnitude rule).
    ax = np.asarray(out.axis, np.float64)
    np.testing.assert_allclose(np.einsum("bi,bij,bj->b", ax, np.asarray(out.inertia, np.float64), ax),
                               np.einsum("bi,bij,bj->b", ax, inertia.astype(np.float64), ax), rtol=1e-4)


def test_desired_inertia_realistic_falls_need_no_turning():
    """A robot tipping towards +x about a pivot: L along +y; asking for u_d within 70 deg keeps the axis."""
    inertia = np.diag([18.0, 19.0, 1.5]).astype(np.float32)
    momentum = np.array([0.0, 8.0, 0.0], np.float32)
    for deg in (-60.0, -20.0, 0.0, 30.0, 65.0):
        out = ik.desired_inertia(inertia, momentum, np.radians(deg))
        assert not bool(out.limited)
        w = np.asarray(out.omega)
        np.testing.assert_allclose(np.asarray(out.inertia) @ w, momentum, atol=1e-4)
        assert np.linalg.eigvalsh(np.asarray(out.inertia)).min() > 0
        fall = np.degrees(np.arctan2(-w[0], w[1]))
        assert abs(fall - deg) < 1e-3  # z x u_d: the rotation tips the CoM towards u_d


def test_desired_inertia_edges():
    inertia = np.diag([2.0, 3.0, 1.0]).astype(np.float32)
    # Zero momentum: nothing to steer, I_d = I_P.
    out = ik.desired_inertia(inertia, np.zeros(3, np.float32), 0.3)
    assert not bool(out.active)
    np.testing.assert_allclose(np.asarray(out.inertia), inertia)
    np.testing.assert_allclose(np.asarray(out.omega), 0.0)
    # Desired axis along L, and exactly against it.
    for deg in (0.0, 180.0):
        mom = np.array([0.0, 5.0, 0.0], np.float32)
        out = ik.desired_inertia(inertia, mom, np.radians(deg))
        rel, eig = _check_desired(jax.tree.map(lambda x: x[None], out), inertia[None], mom[None])
        assert rel.max() < CONSTRAINT_RTOL and (eig > 0).all()
        assert bool(out.limited) == (deg == 180.0)
    # NaN direction: inactive, finite.
    out = ik.desired_inertia(inertia, np.array([0.0, 5.0, 0.0], np.float32), np.nan)
    assert not bool(out.active) and np.isfinite(np.asarray(out.inertia)).all()


def test_desired_inertia_gradients_finite_at_edges():
    inertia = jnp.diag(jnp.array([2.0, 3.0, 1.0]))

    def loss(mom, theta):
        return jnp.sum(ik.desired_inertia(inertia, mom, theta).inertia ** 2)

    for mom, theta in ((jnp.zeros(3), 0.3), (jnp.array([0.0, 5.0, 0.0]), 0.0), (jnp.array([0.0, 5.0, 0.0]), jnp.pi),
                       (jnp.array([1.0, 2.0, 0.5]), 1.0)):
        g = jax.grad(loss, argnums=(0, 1))(mom, jnp.asarray(theta, jnp.float32))
        assert all(np.isfinite(np.asarray(x)).all() for x in g)


# --------------------------------------------------------------------------
# Shaping velocities


def _jac(seed, n=8):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(6, n)).astype(np.float32)


def test_whole_body_velocity_descends_and_respects_limits():
    n = 8
    jac = _jac(0, n)
    err = np.random.default_rng(1).normal(size=6).astype(np.float32)
    rng_ = np.tile(np.array([[-1.0, 1.0]], np.float32), (n, 1))
    vlim = np.full(n, 100.0, np.float32)
    qd = np.asarray(ik.shaping_velocity(jac, err, np.ones(n, bool), np.zeros(n, np.float32), rng_, vlim, 0.005,
                                        gain=1.0, damping=1e-4))
    # Redundant (8 joints, 6 rows), nearly undamped: the rate is met exactly.
    np.testing.assert_allclose(jac @ qd, err, atol=1e-3)
    # A joint at its upper limit that the solution pushes up is held, and the rest re-solved.
    k = int(np.argmax(qd))
    q = np.zeros(n, np.float32)
    q[k] = 1.0
    qd2 = np.asarray(ik.shaping_velocity(jac, err, np.ones(n, bool), q, rng_, vlim, 0.005, gain=1.0, damping=1e-4))
    assert qd2[k] <= 0.0
    assert np.dot(jac @ qd2, err) > 0  # still a descent direction
    # Speed limits: scaled down together, direction kept.
    small = np.full(n, 0.1, np.float32)
    qd3 = np.asarray(ik.shaping_velocity(jac, err, np.ones(n, bool), np.zeros(n, np.float32), rng_, small, 0.005,
                                         gain=1.0, damping=1e-4))
    assert np.abs(qd3).max() <= 0.1 + 1e-6
    np.testing.assert_allclose(qd3 / np.abs(qd3).max(), qd / np.abs(qd).max(), atol=1e-4)


def test_partial_velocity_uses_only_its_joints_and_compensates_placement():
    n = 10
    jac = _jac(2, n)
    err = np.random.default_rng(3).normal(size=6).astype(np.float32)
    pis = np.zeros(n, bool)
    pis[3:10] = True  # 7 joints for 6 rows
    qd_fp = np.zeros(n, np.float32)
    qd_fp[:3] = [0.5, -0.2, 0.3]
    committed = jac @ qd_fp
    rng_ = np.tile(np.array([[-3.0, 3.0]], np.float32), (n, 1))
    qd = np.asarray(ik.shaping_velocity(jac, err, pis, np.zeros(n, np.float32), rng_, np.full(n, 100.0, np.float32),
                                        0.005, committed, gain=2.0, damping=1e-4))
    assert (qd[~pis] == 0.0).all()
    # Eq. 8: the total rate J_PIS qd_PIS + J_FP qd_FP is k (I_d - I).
    np.testing.assert_allclose(jac @ (qd + qd_fp), 2.0 * err, atol=2e-3)


def test_public_names_exported():
    for name in ("crb_inertia", "desired_inertia", "inertia_to_vec", "vec_to_inertia", "shaping_velocity",
                 "parallel_axis", "fall_rotation_axis", "DesiredInertia"):
        assert hasattr(mjxfall, name), name
