"""Robot layer: spec loading, planner parameters, joint PD, and whole-body behaviour.

References: MuJoCo C kinematics (finite differences of the sole positions for
J_RL), MuJoCo's own actuator model (torques to ctrl), MuJoCo C simulation for
MJX (standing still, falling after a push). The MJX rollout is compiled once
(one jitted scan, one environment) and shared by the module-scope fixture.
"""

from __future__ import annotations

import pathlib
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxfall.kernels.robot_params import RobotParams
from mjxfall.robot import RobotModel, RobotSpecError, load_robot, nominal_data
from mjxfall.sim.model_check import stand_rollout_c, trunk_force_rollout
from mjxfall.sim.pd import joint_pd_torques, torques_to_ctrl

ROOT = pathlib.Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"
ASIMO_XML = MODELS / "asimo_like.xml"
ASIMO_SPEC = MODELS / "asimo_like.toml"
HUMANOID_SPEC = MODELS / "mjx_humanoid.toml"

STAND_S = 2.0  # s, stand-still window
HORIZON_S = 2.5  # s, fall window (and the MJX scan length)
PUSH_N = 300.0  # N, forward, on the trunk
PUSH_S = 0.1  # s
DRIFT_TOL = 0.01  # m


@pytest.fixture(scope="module")
def asimo() -> RobotModel:
    return load_robot(None, ASIMO_SPEC)


@pytest.fixture(scope="module")
def humanoid() -> RobotModel:
    return load_robot(None, HUMANOID_SPEC)


def _push_profile(robot: RobotModel, force: float, n_steps: int) -> np.ndarray:
    """(n_steps, 3) trunk force per step: ``force`` along +x for the first PUSH_S."""
    dt = robot.mj_model.opt.timestep
    f = np.zeros((n_steps, 3))
    f[: int(round(PUSH_S / dt)), 0] = force
    return f


def _c_rollout(robot: RobotModel, forces: np.ndarray) -> np.ndarray:
    """MuJoCo C: joint PD holding the nominal pose, trunk forces per step; CoM per step."""
    coms, finite, _ = stand_rollout_c(robot, forces)
    assert finite
    return coms


@pytest.fixture(scope="module")
def mjx_rollout(asimo):
    """The same loop in MJX: one jitted lax.scan of mjx.step (``mjxfall check-model``'s stand test), compiled
    once."""
    return trunk_force_rollout(asimo)


# --------------------------------------------------------------------------
# Loading and planner parameters


def _check_params_shapes(p: RobotParams, n_leg: int) -> None:
    scalars = ["mass", "com_height", "height", "leg_spread", "touchdown_height", "lift_time", "landing_time", "min_foot_gap",
               "lift_unload_time"]
    for name in scalars:
        assert getattr(p, name).shape == (), name
    assert p.sole_half_extents.shape == (2, 2)
    assert p.foot_positions.shape == (2, 2)
    assert p.foot_yaws.shape == (2,)
    assert p.stance_sole_scale.shape == (2,)
    assert p.foot_jacobian.shape == (3, 2 * n_leg)
    assert p.leg_velocity_limits.shape == (2 * n_leg,)
    for leaf in jax.tree_util.tree_leaves(p):
        assert isinstance(leaf, jax.Array) and leaf.dtype == jnp.float32


def test_asimo_like_loads_with_expected_figures(asimo):
    p = asimo.planner_params()
    _check_params_shapes(p, 6)
    assert asimo.n_leg == 6 and asimo.n_joints == 19
    assert asimo.mj_model.nv == 25 and asimo.mj_model.nu == 19
    assert 45.0 <= float(p.mass) <= 55.0
    assert 0.55 <= float(p.com_height) <= 0.72
    assert abs(float(p.height) - 1.30) < 0.02
    # The sole rectangles are the box geoms' x-y half sizes.
    np.testing.assert_allclose(np.asarray(p.sole_half_extents), [[0.11, 0.075], [0.11, 0.075]], atol=1e-7)
    # Feet 0.18 m apart, symmetric about the CoM projection (the ground-frame origin), facing +x.
    fp = np.asarray(p.foot_positions)
    np.testing.assert_allclose(fp[:, 1], [0.09, -0.09], atol=1e-6)
    np.testing.assert_allclose(fp[0], fp[1] * [1, -1], atol=1e-6)
    assert np.all(np.abs(fp[:, 0]) < 0.03)
    np.testing.assert_allclose(np.asarray(p.foot_yaws), 0.0, atol=1e-6)
    assert float(p.touchdown_height) < float(p.com_height)
    # Torque limits come from the motors' ctrlrange (gear 1).
    np.testing.assert_allclose(asimo.torque_limit, asimo.mj_model.actuator_ctrlrange[asimo.actuator_ids, 1])


def test_nominal_pose_rests_on_the_floor(asimo, humanoid):
    for robot in (asimo, humanoid):
        d = nominal_data(robot)
        centres, axes = robot.sole_frames(d)
        np.testing.assert_allclose(centres[:, 2], robot.floor_z, atol=1e-9)
        np.testing.assert_allclose(axes[:, 2, 2], 1.0, atol=1e-9)  # soles flat
        np.testing.assert_allclose(d.subtree_com[robot.trunk_body][:2], 0.0, atol=1e-9)
        np.testing.assert_allclose(robot.nominal_joints, robot.nominal_qpos[robot.qpos_adr])


def test_asimo_box_soles_touch_the_floor_exactly(asimo):
    """The lowest corners of the sole boxes are on the floor plane at the nominal pose."""
    m = asimo.mj_model
    d = nominal_data(asimo)
    for g in asimo.sole_geoms:
        rot = d.geom_xmat[g].reshape(3, 3)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * m.geom_size[g]
        z = d.geom_xpos[g][2] + corners @ rot[2]
        assert abs(z.min() - asimo.floor_z) < 1e-9


def test_humanoid_spec_loads_from_the_package(humanoid):
    assert humanoid.model_path.is_file()
    assert humanoid.model_path.parts[-4:] == ("mjx", "test_data", "humanoid", "humanoid.xml")
    p = humanoid.planner_params()
    _check_params_shapes(p, 6)
    m = humanoid.mj_model
    np.testing.assert_allclose(float(p.mass), m.body_subtreemass[humanoid.trunk_body], rtol=1e-6)
    # Gears: torque limit = gear x ctrl limit; ctrl = torque / gear.
    np.testing.assert_allclose(humanoid.torque_limit, m.actuator_gear[humanoid.actuator_ids, 0])
    np.testing.assert_allclose(humanoid.actuator_scale, m.actuator_gear[humanoid.actuator_ids, 0])
    # The file's 4 foot pairs plus one floor pair per geom of the 14 listed bodies.
    assert m.npair == 19
    assert set(humanoid.floor_contact_geoms) == set(humanoid.robot_geoms)


def test_explicit_model_path_matches_the_spec_field(asimo):
    r = load_robot(ASIMO_XML, ASIMO_SPEC)
    np.testing.assert_array_equal(r.nominal_qpos, asimo.nominal_qpos)
    np.testing.assert_array_equal(r.qpos_adr, asimo.qpos_adr)
    r2 = load_robot(str(ASIMO_XML), str(ASIMO_SPEC))  # plain strings work too
    assert r2.mj_model.nq == asimo.mj_model.nq


def test_package_exports_and_models_dir():
    import mjxfall.robot as robot
    from mjxfall.robot import asimo_like, loader, model, spec

    assert robot.MODELS_DIR == MODELS and (robot.MODELS_DIR / "asimo_like.toml").is_file()
    assert robot.load_robot is loader.load_robot and robot.RobotModel is model.RobotModel
    assert robot.nominal_data is model.nominal_data and robot.RobotSpecError is spec.RobotSpecError
    assert robot.asimo_like_params is asimo_like.asimo_like_params
    np.testing.assert_array_equal(
        np.asarray(robot.asimo_like_params().foot_jacobian), robot.default_foot_jacobian().astype(np.float32)
    )


def test_asimo_like_params_import_without_mujoco_or_pydantic():
    code = (
        "import sys; sys.modules['mujoco'] = None; sys.modules['pydantic'] = None\n"
        "from mjxfall.robot.asimo_like import asimo_like_params, default_foot_jacobian\n"
        "from mjxfall.robot import asimo_like_params as again\n"
        "assert again is asimo_like_params and default_foot_jacobian().shape == (3, 12)\n"
        "assert float(asimo_like_params().mass) == 50.0\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_mjx_accepts_both_models(asimo, humanoid):
    for robot in (asimo, humanoid):
        mx = mjx.put_model(robot.mj_model)
        assert mx.nv == robot.mj_model.nv


_VARIANT_SPEC = """
name = "variant"
model = "variant.xml"
trunk = "pelvis"
upper_body = ["torso_yaw", "l_shoulder_pitch", "l_shoulder_roll", "l_elbow",
              "r_shoulder_pitch", "r_shoulder_roll", "r_elbow"]
[feet.left]
body = "l_foot"
sole = { center = [0.02, 0.0, -0.10], half_extents = [0.11, 0.075] }
[feet.right]
body = "r_foot"
sole_geom = "r_sole"
[legs]
left = ["l_hip_roll", "l_hip_pitch", "l_knee", "l_ankle_pitch", "l_ankle_roll"]
right = ["r_hip_roll", "r_hip_pitch", "r_knee", "r_ankle_pitch", "r_ankle_roll"]
[nominal]
"*_hip_pitch" = -0.3
"*_knee" = 0.6
"*_ankle_pitch" = -0.3
[pd]
kp = { "*" = 500.0 }
kd = { "*" = 5.0 }
[limits]
velocity = { "*" = 5.0, "*_knee" = 7.0 }
torque = { "*_knee" = 100.0 }
[planner]
leg_spread = 0.6
touchdown_height = 0.35
lift_time = 0.1
landing_time = 0.1
min_foot_gap = 0.16
height = 1.25
[contacts]
bodies = ["torso", "l_shank"]
geoms = ["head"]
"""


def test_any_humanoid_with_a_spec_loads(tmp_path, asimo):
    """A variant made with MjSpec: 5-joint legs, no floor, no pairs, an unnamed geom."""
    s = mujoco.MjSpec.from_file(str(ASIMO_XML))
    for pair in list(s.pairs):
        s.delete(pair)
    s.delete(s.geom("floor"))
    for side in "lr":
        s.delete(s.actuator(f"{side}_hip_yaw"))
        s.delete(s.joint(f"{side}_hip_yaw"))
    s.geom("l_shank").name = ""
    (tmp_path / "variant.xml").write_text(s.to_xml())
    (tmp_path / "variant.toml").write_text(_VARIANT_SPEC)
    r = load_robot(None, tmp_path / "variant.toml")
    m = r.mj_model
    assert r.n_leg == 5 and r.n_joints == 17
    p = r.planner_params()
    _check_params_shapes(p, 5)
    assert float(p.height) == pytest.approx(1.25)
    # The added floor (z = 0) carries the robot, and pairs were added for the soles
    # (the left one through its foot body's two geoms), the torso, the unnamed shank geom and the head.
    assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, r.floor_geom) == "floor"
    assert m.npair == 2 + 1 + 1 + 1 + 1
    d = nominal_data(r)
    centres, _ = r.sole_frames(d)
    np.testing.assert_allclose(centres[:, 2], 0.0, atol=1e-9)
    np.testing.assert_allclose(r.nominal_qpos[2], asimo.nominal_qpos[2], atol=1e-9)  # same legs, same stance height
    # Limits: the spec's torque table lowers the knee's, velocity patterns resolve by precedence.
    knee = r.joint_names.index("l_knee")
    assert r.torque_limit[knee] == 100.0 and r.velocity_limit[knee] == 7.0
    assert r.velocity_limit[r.joint_names.index("l_hip_roll")] == 5.0
    # J_RL of the 5-joint legs equals the ASIMO-like columns without the hip yaws.
    jac = np.asarray(p.foot_jacobian)
    keep = [1, 2, 3, 4, 5, 7, 8, 9, 10, 11]
    np.testing.assert_allclose(jac, np.asarray(asimo.planner_params().foot_jacobian)[:, keep], atol=1e-6)


# --------------------------------------------------------------------------
# Foot-to-foot Jacobian against finite differences of MuJoCo C kinematics


@pytest.mark.parametrize("which", ["asimo", "humanoid"])
def test_foot_jacobian_matches_finite_differences(which, request):
    robot: RobotModel = request.getfixturevalue(which)
    m = robot.mj_model
    d = mujoco.MjData(m)

    def rel(qpos):
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        centres, _ = robot.sole_frames(d)
        return centres[1] - centres[0]

    h = 1e-6
    fd = np.zeros((3, 2 * robot.n_leg))
    for col, k in enumerate(robot.leg_joints):
        qp, qm = robot.nominal_qpos.copy(), robot.nominal_qpos.copy()
        qp[robot.qpos_adr[k]] += h
        qm[robot.qpos_adr[k]] -= h
        fd[:, col] = (rel(qp) - rel(qm)) / (2 * h)
    jac = np.asarray(robot.planner_params().foot_jacobian, dtype=np.float64)
    np.testing.assert_allclose(jac, fd, atol=1e-4)
    np.testing.assert_allclose(robot.foot_jacobian(nominal_data(robot)), fd, atol=1e-6)
    # The legs really move the feet: hip pitch moves the right sole forward.
    assert np.linalg.matrix_rank(fd, tol=1e-3) == 3


# --------------------------------------------------------------------------
# Joint PD and ctrl mapping


def test_joint_pd_torques_numpy_and_jax_agree_and_clip():
    q = np.array([0.0, 0.1, -0.2, 0.5])
    qd = np.array([0.0, 1.0, -1.0, 0.0])
    q_t = np.array([0.1, 0.1, 0.0, 0.0])
    kp = np.array([100.0, 100.0, 200.0, 1000.0])
    kd = np.array([10.0, 10.0, 5.0, 1.0])
    lim = np.array([50.0, 50.0, 50.0, 100.0])
    ref = np.array([10.0, -10.0, 45.0, -100.0])  # hand-computed, the last one clipped from -500
    tau_np = joint_pd_torques(q, qd, q_t, 0.0, kp, kd, lim)
    assert isinstance(tau_np, np.ndarray)
    np.testing.assert_allclose(tau_np, ref)
    f = jax.jit(lambda *a: joint_pd_torques(*a, 0.0, kp, kd, lim))
    tau_jx = f(jnp.asarray(q), jnp.asarray(qd), jnp.asarray(q_t))
    assert isinstance(tau_jx, jax.Array)
    np.testing.assert_allclose(np.asarray(tau_jx), ref, rtol=1e-6)
    # Batched (vmap) as well.
    tau_b = jax.vmap(lambda a: joint_pd_torques(a, qd, q_t, 0.0, kp, kd, lim))(jnp.stack([q, q]))
    np.testing.assert_allclose(np.asarray(tau_b), np.stack([ref, ref]), rtol=1e-6)


@pytest.mark.parametrize("which", ["asimo", "humanoid"])
def test_torques_reach_the_joints_through_the_actuators(which, request):
    """MuJoCo's own actuator model turns our ctrl into exactly the joint torques."""
    robot: RobotModel = request.getfixturevalue(which)
    m = robot.mj_model
    rng = np.random.default_rng(0)
    tau = rng.uniform(-1.0, 1.0, robot.n_joints) * robot.torque_limit
    d = nominal_data(robot)
    d.ctrl[:] = torques_to_ctrl(tau, robot.actuator_ids, robot.actuator_scale, m.nu)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qfrc_actuator[robot.dof_adr], tau, rtol=1e-9, atol=1e-9)
    ctrl_j = torques_to_ctrl(jnp.asarray(tau, dtype=jnp.float32), robot.actuator_ids, robot.actuator_scale, m.nu)
    np.testing.assert_allclose(np.asarray(ctrl_j), d.ctrl, rtol=1e-5, atol=1e-5)


# --------------------------------------------------------------------------
# Whole-body behaviour: stand still, fall when pushed (C and MJX)


def test_stands_still_in_mujoco_c(asimo):
    n = int(round(STAND_S / asimo.mj_model.opt.timestep))
    com0 = nominal_data(asimo).subtree_com[asimo.trunk_body]
    coms = _c_rollout(asimo, np.zeros((n, 3)))
    drift = np.linalg.norm(coms - com0, axis=1).max()
    assert drift < DRIFT_TOL, f"CoM drift {drift * 1e3:.1f} mm"


def test_stands_still_in_mjx_and_matches_c(asimo, mjx_rollout):
    dt = asimo.mj_model.opt.timestep
    n_all = int(round(HORIZON_S / dt))
    n = int(round(STAND_S / dt))
    com0 = nominal_data(asimo).subtree_com[asimo.trunk_body]
    coms, finite = mjx_rollout(np.zeros((n_all, 3)))
    assert finite.all()
    drift = np.linalg.norm(coms[:n] - com0, axis=1).max()
    assert drift < DRIFT_TOL, f"MJX CoM drift {drift * 1e3:.1f} mm"
    coms_c = _c_rollout(asimo, np.zeros((n, 3)))
    assert np.abs(coms[:n] - coms_c).max() < 2e-3  # MJX (float32) tracks MuJoCo C


def _touchdown_time(robot: RobotModel, coms: np.ndarray) -> float | None:
    below = np.nonzero(coms[:, 2] < robot.touchdown_height)[0]
    return float((below[0] + 1) * robot.mj_model.opt.timestep) if len(below) else None


def test_falls_when_pushed_in_mujoco_c(asimo):
    n = int(round(HORIZON_S / asimo.mj_model.opt.timestep))
    t_hard = _touchdown_time(asimo, _c_rollout(asimo, _push_profile(asimo, PUSH_N, n)))
    assert t_hard is not None and t_hard <= HORIZON_S
    # A mild push is absorbed: the threshold lies in between.
    coms = _c_rollout(asimo, _push_profile(asimo, 100.0, n))
    assert _touchdown_time(asimo, coms) is None
    assert coms[:, 2].min() > asimo.planner_params().com_height - 0.02


def test_falls_when_pushed_in_mjx(asimo, mjx_rollout):
    n = int(round(HORIZON_S / asimo.mj_model.opt.timestep))
    coms, finite = mjx_rollout(_push_profile(asimo, PUSH_N, n))
    assert finite.all()
    t = _touchdown_time(asimo, coms)
    assert t is not None and t <= HORIZON_S
    t_c = _touchdown_time(asimo, _c_rollout(asimo, _push_profile(asimo, PUSH_N, n)))
    assert abs(t - t_c) < 0.15  # same fall, timing within 0.15 s of MuJoCo C


def _lowest_point(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> float:
    """Height of the lowest point of a sphere, capsule or box geom."""
    rot = d.geom_xmat[g].reshape(3, 3)
    size = m.geom_size[g]
    z = d.geom_xpos[g][2]
    t = m.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return z - size[0]
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return z - abs(rot[2, 2]) * size[1] - size[0]
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return z - np.abs(rot[2]) @ size
    raise AssertionError(f"geom type {t}")


def _collapse(m: mujoco.MjModel, qpos: np.ndarray, dof: int) -> mujoco.MjData:
    """Motors off from ``qpos`` with a forward nudge, 2 s of MuJoCo C."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    d.qvel[dof] = 0.5
    for _ in range(int(round(2.0 / m.opt.timestep))):
        mujoco.mj_step(m, d)
    return d


def test_humanoid_falls_onto_the_floor_not_through_it(humanoid):
    """Motors off: it collapses, and the floor pairs added at load hold every geom up."""
    m = humanoid.mj_model
    d = _collapse(m, humanoid.nominal_qpos, humanoid.root_dof_adr)
    assert d.subtree_com[humanoid.trunk_body][2] < humanoid.touchdown_height  # it did fall
    lowest = min(_lowest_point(m, d, int(g)) for g in humanoid.robot_geoms)
    assert lowest > humanoid.floor_z - 0.02
    # The file alone (pairs for the feet only) lets the body sink through the floor.
    raw = mujoco.MjModel.from_xml_path(str(humanoid.model_path))
    rd = _collapse(raw, humanoid.nominal_qpos, humanoid.root_dof_adr)
    assert min(_lowest_point(raw, rd, g) for g in range(1, raw.ngeom)) < humanoid.floor_z - 0.1


# --------------------------------------------------------------------------
# Bad specs: one-line RobotSpecError naming the file and the field


def _write_spec(tmp_path: pathlib.Path, edit) -> pathlib.Path:
    text = ASIMO_SPEC.read_text()
    text = text.replace('model = "asimo_like.xml"', f'model = "{ASIMO_XML.as_posix()}"')
    text = edit(text)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


def _error(path, model_path=None) -> str:
    with pytest.raises(RobotSpecError) as info:
        load_robot(model_path, path)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def _sub(pattern, repl):
    def edit(text):
        new, n = re.subn(pattern, repl, text, count=1, flags=re.M)
        assert n == 1, pattern
        return new

    return edit


@pytest.mark.parametrize(
    "edit, expected",
    [
        (_sub(r'"l_hip_pitch", "l_knee"', '"l_hip_pitchX", "l_knee"'), "legs.left[2]: no joint named 'l_hip_pitchX' in "),
        (_sub(r"^lift_time = .*$", ""), "planner.lift_time: missing field"),
        (_sub(r'^"\*_knee" = 2500.0$', '"*_knee" = "stiff"'), "pd.kp.'*_knee': input should be a valid number"),
        (_sub(r'^trunk = "pelvis"', "trunk = 3"), "trunk: input should be a valid string"),
        (_sub(r'^body = "l_foot"', 'body = "l_fot"'), "feet.left.body: no body named 'l_fot' in "),
        (_sub(r'^sole_geom = "r_sole"', 'sole_geom = "r_sol"'), "feet.right.sole_geom: no geom named 'r_sol' in "),
        (_sub(r', "r_ankle_roll"\]', "]"), "legs.right: 5 joints but legs.left has 6"),
        (_sub(r'"l_hip_pitch", "l_knee"', '"l_hip_pitch", "r_knee"'), "legs.right[3]: joint 'r_knee' is already listed at legs.left[3]"),
        (_sub(r'^"\*_elbow" = 2.5$', ""), "pd.kd: no value for joint 'l_elbow'"),
        (_sub(r"^leg_spread", "leg_sprad"), "planner.leg_sprad: unknown field (did you mean 'leg_spread'?)"),
        (_sub(r"^model = .*$", 'model = "nowhere.xml"'), "model: no such model file"),
        (_sub(r"^model = .*$", 'model = "pkg://no_such_pkg_xyz/a.xml"'), "model: 'pkg://no_such_pkg_xyz/a.xml': no installed package"),
        (_sub(r'^"\*_knee" = 0.60$', '"*_knee" = 3.0'), "nominal: joint 'l_knee': 3.0 is outside its range"),
        (_sub(r'^"\*_ankle_pitch" = -0.30$', '"*_ankle_pitch" = 0.0'), "nominal: the left sole is tilted"),
    ],
)
def test_bad_spec_names_file_and_field(tmp_path, edit, expected):
    path = _write_spec(tmp_path, edit)
    msg = _error(path)
    assert msg.startswith(f"{path}: "), msg
    assert expected in msg, msg


def test_missing_spec_file(tmp_path):
    path = tmp_path / "absent.toml"
    assert _error(path) == f"{path}: no such spec file"


def test_missing_model_file_given_as_argument(tmp_path):
    msg = _error(ASIMO_SPEC, tmp_path / "absent.xml")
    assert msg.endswith("asimo_like.toml: model_path: no such model file " + str(tmp_path / "absent.xml")), msg


def test_not_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("name = [unclosed\n")
    assert _error(path).startswith(f"{path}: not valid TOML: ")
