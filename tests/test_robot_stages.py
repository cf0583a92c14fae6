"""The stages of ``load_robot`` (``mjxfall.robot.loader``), each on its own.

Each stage is run on the shipped models (ASIMO-like: box soles, its own floor
pairs; MuJoCo's humanoid: rectangle soles, pairs added) and checked against
the spec's numbers and MuJoCo C (kinematics, actuator forces, contact
parameter mixing), then fed a bad spec to show its one-line error. Stages
that edit the MjSpec (floor, contacts) get a fresh ``parse`` per test.
"""

from __future__ import annotations

import math
import pathlib
import re
import types

import mujoco
import numpy as np
import pytest

from mjxfall.robot import RobotSpecError, load_robot
from mjxfall.robot import loader as L

ROOT = pathlib.Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"
ASIMO_XML = MODELS / "asimo_like.xml"
ASIMO_SPEC = MODELS / "asimo_like.toml"
HUMANOID_SPEC = MODELS / "mjx_humanoid.toml"

_GEOM = mujoco.mjtObj.mjOBJ_GEOM
_BODY = mujoco.mjtObj.mjOBJ_BODY
_JOINT = mujoco.mjtObj.mjOBJ_JOINT


def _run_stages(spec_path: pathlib.Path) -> types.SimpleNamespace:
    """Every stage in load_robot's order; the results by name."""
    s = types.SimpleNamespace()
    s.parsed = L.parse(None, spec_path)
    s.m_floor, s.floor0 = L.resolve_floor(s.parsed)
    s.trunk = L.resolve_trunk(s.parsed, s.m_floor)
    s.soles = L.resolve_soles(s.parsed, s.m_floor, s.trunk)
    s.m, s.floor = L.resolve_contacts(s.parsed, s.m_floor, s.floor0, s.trunk, s.soles)
    s.joints = L.resolve_joints(s.parsed, s.m, s.trunk, s.soles)
    s.actuators = L.resolve_actuators(s.parsed, s.m, s.joints)
    s.tables = L.resolve_joint_tables(s.parsed, s.m, s.joints, s.actuators)
    L.check_planner(s.parsed)
    s.pose = L.nominal_pose(s.parsed, s.m, s.floor, s.trunk, s.soles, s.joints, s.tables)
    s.geoms = L.geom_sets(s.m, s.floor, s.trunk, s.soles)
    s.figures = L.planner_figures(s.parsed, s.m, s.floor, s.trunk, s.geoms, s.pose, s.soles)
    return s


@pytest.fixture(scope="module")
def asimo() -> types.SimpleNamespace:
    return _run_stages(ASIMO_SPEC)


@pytest.fixture(scope="module")
def humanoid() -> types.SimpleNamespace:
    return _run_stages(HUMANOID_SPEC)


def _spec_with(tmp_path: pathlib.Path, pattern: str, repl: str, text: str | None = None) -> pathlib.Path:
    """The ASIMO-like spec (absolute model path) with one regex substitution."""
    if text is None:
        text = ASIMO_SPEC.read_text().replace('model = "asimo_like.xml"', f'model = "{ASIMO_XML.as_posix()}"')
    new, n = re.subn(pattern, repl, text, count=1, flags=re.M)
    assert n == 1, pattern
    path = tmp_path / "spec.toml"
    path.write_text(new)
    return path


def _raises(fn, *args) -> str:
    with pytest.raises(RobotSpecError) as info:
        fn(*args)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def _id(m: mujoco.MjModel, obj, name: str) -> int:
    i = mujoco.mj_name2id(m, obj, name)
    assert i >= 0, name
    return i


def _is_ancestor(m: mujoco.MjModel, anc: int, body: int) -> bool:
    while body > 0:
        if body == anc:
            return True
        body = int(m.body_parentid[body])
    return False


# --------------------------------------------------------------------------
# parse


def test_parse_reads_the_spec_and_compiles_its_model(asimo, humanoid):
    p = asimo.parsed
    assert p.spec.name == "asimo_like" and p.spec.trunk == "pelvis"
    assert p.spec_path == ASIMO_SPEC and p.model_path.resolve() == ASIMO_XML.resolve()
    ref = mujoco.MjModel.from_xml_path(str(ASIMO_XML))
    assert (p.model.nq, p.model.nv, p.model.nu, p.model.ngeom, p.model.npair) == (
        ref.nq,
        ref.nv,
        ref.nu,
        ref.ngeom,
        ref.npair,
    )
    # pkg:// resolves to the file inside the installed mujoco.mjx package.
    assert humanoid.parsed.model_path.parts[-4:] == ("mjx", "test_data", "humanoid", "humanoid.xml")
    # An explicit model_path wins over the spec's field.
    assert L.parse(str(ASIMO_XML), HUMANOID_SPEC).model_path == ASIMO_XML


def test_parse_checks_the_shape_not_the_names(tmp_path):
    path = _spec_with(tmp_path, r'"l_hip_pitch", "l_knee"', '"l_hip_pitchX", "l_knee"')
    parsed = L.parse(None, path)  # a wrong joint name is not parse's business
    assert parsed.spec.legs.left[2] == "l_hip_pitchX"
    m, _ = L.resolve_floor(parsed)
    trunk = L.resolve_trunk(parsed, m)
    soles = L.resolve_soles(parsed, m, trunk)
    msg = _raises(L.resolve_joints, parsed, m, trunk, soles)
    assert msg.startswith(f"{path}: legs.left[2]: no joint named 'l_hip_pitchX' in ") and msg.endswith("asimo_like.xml")


def test_parse_rejects_a_bad_field_in_one_line(tmp_path):
    path = _spec_with(tmp_path, r"^leg_spread", "leg_sprad")
    assert _raises(L.parse, None, path) == f"{path}: planner.leg_sprad: unknown field (did you mean 'leg_spread'?)"
    path = _spec_with(tmp_path, r"^lift_time", "lift_tim")
    assert _raises(L.parse, None, path) == (
        f"{path}: planner.lift_tim: unknown field (did you mean 'lift_time'?) (and 1 more)"
    )
    path = _spec_with(tmp_path, r'^trunk = "pelvis"', "trunk = 3")
    assert _raises(L.parse, None, path) == f"{path}: trunk: input should be a valid string (got int 3)"
    absent = tmp_path / "absent.xml"
    assert _raises(L.parse, absent, ASIMO_SPEC).endswith(f"asimo_like.toml: model_path: no such model file {absent}")


# --------------------------------------------------------------------------
# floor


def test_resolve_floor_takes_the_named_plane(asimo):
    m, floor = L.resolve_floor(L.parse(None, ASIMO_SPEC))
    assert floor == L.Floor(name="floor", geom=_id(m, _GEOM, "floor"), z=0.0)
    assert m.geom_type[floor.geom] == mujoco.mjtGeom.mjGEOM_PLANE
    assert asimo.m_floor is asimo.parsed.model  # nothing added, nothing recompiled


def test_resolve_floor_adds_a_plane_where_the_spec_names_none(tmp_path):
    s = mujoco.MjSpec.from_file(str(ASIMO_XML))
    for pair in list(s.pairs):
        s.delete(pair)
    s.delete(s.geom("floor"))
    (tmp_path / "nofloor.xml").write_text(s.to_xml())
    path = _spec_with(tmp_path, r'^floor = "floor".*$', "")
    parsed = L.parse(tmp_path / "nofloor.xml", path)
    m, floor = L.resolve_floor(parsed)
    assert m.ngeom == parsed.model.ngeom + 1
    assert floor.name == "floor" and floor.z == 0.0 and m.geom_bodyid[floor.geom] == 0
    assert m.geom_type[floor.geom] == mujoco.mjtGeom.mjGEOM_PLANE
    assert m.geom_contype[floor.geom] == 0 and m.geom_conaffinity[floor.geom] == 0  # pairs only
    # On the model that has a floor, leaving contacts.floor out is an error.
    msg = _raises(L.resolve_floor, L.parse(None, path))
    assert msg.startswith(f"{path}: contacts.floor: missing; ")
    assert msg.endswith("asimo_like.xml has a geom named 'floor': set floor = \"floor\"")


# --------------------------------------------------------------------------
# trunk


@pytest.mark.parametrize("which, name", [("asimo", "pelvis"), ("humanoid", "torso")])
def test_resolve_trunk_finds_the_free_body_and_its_subtree(which, name, request):
    s = request.getfixturevalue(which)
    m, trunk = s.m_floor, s.trunk
    assert trunk.body == _id(m, _BODY, name)
    assert m.jnt_type[trunk.root_joint] == mujoco.mjtJoint.mjJNT_FREE and m.jnt_bodyid[trunk.root_joint] == trunk.body
    brute = [b for b in range(m.nbody) if _is_ancestor(m, trunk.body, b)]
    assert list(trunk.subtree) == brute
    assert len(brute) == m.nbody - 1  # the whole robot: every body but the world


def test_resolve_trunk_rejects_a_body_without_free_joint(tmp_path):
    path = _spec_with(tmp_path, r'^trunk = "pelvis"', 'trunk = "torso"')
    parsed = L.parse(None, path)
    assert _raises(L.resolve_trunk, parsed, parsed.model) == (
        f"{path}: trunk: body 'torso' has no free joint (the trunk must be free-floating)"
    )


# --------------------------------------------------------------------------
# soles


def test_resolve_soles_gives_the_bottom_faces_of_the_sole_boxes(asimo):
    m, soles = asimo.m_floor, asimo.soles
    geoms = [_id(m, _GEOM, "l_sole"), _id(m, _GEOM, "r_sole")]
    assert soles.foot_bodies == (_id(m, _BODY, "l_foot"), _id(m, _BODY, "r_foot"))
    assert soles.sole_geoms == tuple(geoms)
    np.testing.assert_allclose(soles.half_extents, [[0.11, 0.075], [0.11, 0.075]], atol=1e-12)
    np.testing.assert_allclose(soles.sole_pos, [[0.02, 0.0, -0.1], [0.02, 0.0, -0.1]], atol=1e-12)
    np.testing.assert_allclose(soles.sole_rot, np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-12)
    # MuJoCo C at a bent pose: the sole centre is the box's bottom-face centre, its axes the box's.
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[7:] = np.linspace(-0.3, 0.3, m.nq - 7)
    mujoco.mj_kinematics(m, d)
    for k, g in enumerate(geoms):
        b = soles.foot_bodies[k]
        rot_b = d.xmat[b].reshape(3, 3)
        rot_g = d.geom_xmat[g].reshape(3, 3)
        bottom = d.geom_xpos[g] - rot_g[:, 2] * m.geom_size[g][2]
        np.testing.assert_allclose(d.xpos[b] + rot_b @ soles.sole_pos[k], bottom, atol=1e-12)
        np.testing.assert_allclose(rot_b @ soles.sole_rot[k], rot_g, atol=1e-12)


def test_resolve_soles_gives_the_spec_rectangles(humanoid):
    soles = humanoid.soles
    assert soles.sole_geoms == (-1, -1)
    np.testing.assert_array_equal(soles.sole_pos, [[0.035, 0.0, -0.027], [0.035, 0.0, -0.027]])
    np.testing.assert_array_equal(soles.half_extents, [[0.132, 0.057], [0.132, 0.057]])
    np.testing.assert_array_equal(soles.sole_rot, np.broadcast_to(np.eye(3), (2, 3, 3)))


def test_resolve_soles_turns_a_rectangle_by_its_yaw(tmp_path):
    path = _spec_with(
        tmp_path,
        r'^sole_geom = "l_sole".*$',
        f"sole = {{ center = [0.01, 0.02, -0.1], half_extents = [0.1, 0.05], yaw = {math.pi / 2} }}",
    )
    parsed = L.parse(None, path)
    soles = L.resolve_soles(parsed, parsed.model, L.resolve_trunk(parsed, parsed.model))
    assert soles.sole_geoms[0] == -1 and soles.sole_geoms[1] == _id(parsed.model, _GEOM, "r_sole")
    np.testing.assert_allclose(soles.sole_rot[0], [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], atol=1e-15)
    np.testing.assert_array_equal(soles.sole_pos[0], [0.01, 0.02, -0.1])
    np.testing.assert_array_equal(soles.half_extents[0], [0.1, 0.05])


def test_resolve_soles_rejects_a_sole_geom_that_is_not_a_box(tmp_path):
    path = _spec_with(tmp_path, r'^sole_geom = "r_sole"', 'sole_geom = "r_ankle"')
    parsed = L.parse(None, path)
    trunk = L.resolve_trunk(parsed, parsed.model)
    assert _raises(L.resolve_soles, parsed, parsed.model, trunk) == f"{path}: feet.right.sole_geom: geom 'r_ankle' is not a box"



def test_footprint_sole_of_a_box_foot_is_its_bottom_face(asimo):
    """With no sole given, the ASIMO-like foot's collision geoms (an ankle sphere, the sole box) give the
    box's bottom face: its lowest points are the box's four bottom corners."""
    m = asimo.m_floor
    for k, body in enumerate(asimo.soles.foot_bodies):
        centre, half = L.footprint_sole(m, body)
        np.testing.assert_allclose(centre, asimo.soles.sole_pos[k], atol=1e-12)
        np.testing.assert_allclose(half, asimo.soles.half_extents[k], atol=1e-12)


def test_a_capsule_foot_gets_a_sole_that_holds_its_ground_contacts(tmp_path):
    """MuJoCo's humanoid with no sole in its spec: each foot's sole is the rectangle of its two capsules'
    bottom lines, and every floor contact of the feet (MuJoCo C, the robot 1 mm into the floor at the
    nominal pose) lies in it."""
    text = HUMANOID_SPEC.read_text()
    text = re.sub(r"^sole = .*$", "", text, flags=re.M)
    path = tmp_path / "humanoid.toml"
    path.write_text(text)
    robot = load_robot(None, path)
    assert np.all(robot.sole_geoms == -1)
    assert np.all(robot.sole_half_extents > 0.01)
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.nominal_qpos
    d.qpos[robot.root_qpos_adr + 2] -= 0.001
    mujoco.mj_forward(m, d)
    centres, axes = robot.sole_frames(d)
    seen = 0
    for c in d.contact[: d.ncon]:
        for k, foot in enumerate(robot.foot_bodies):
            if foot in (m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]):
                local = axes[k].T @ (c.pos - centres[k])
                assert np.all(np.abs(local[:2]) <= robot.sole_half_extents[k] + 1e-3), (k, local)
                seen += 1
    assert seen >= 4  # each capsule touches at both ends of its bottom line
    # Inside the hand-written footprint of models/mjx_humanoid.toml, which adds the capsules' radii.
    assert np.all(robot.sole_half_extents <= np.array([0.132, 0.057]) + 1e-9)


def test_a_foot_without_collision_geoms_needs_a_sole(tmp_path):
    xml = ASIMO_XML.read_text().replace('<geom name="l_sole" type="box"', '<geom name="l_sole" type="box" contype="0" conaffinity="0"')
    xml = xml.replace('<geom name="l_ankle" type="sphere"', '<geom name="l_ankle" type="sphere" contype="0" conaffinity="0"')
    xml = xml.replace('<pair name="floor_l_sole" geom1="floor" geom2="l_sole"/>', "")
    (tmp_path / "robot.xml").write_text(xml)
    text = ASIMO_SPEC.read_text().replace('model = "asimo_like.xml"', f'model = "{(tmp_path / "robot.xml").as_posix()}"')
    path = _spec_with(tmp_path, r'^sole_geom = "l_sole".*$', "", text)
    parsed = L.parse(None, path)
    trunk = L.resolve_trunk(parsed, parsed.model)
    assert _raises(L.resolve_soles, parsed, parsed.model, trunk) == (
        f"{path}: feet.left: body 'l_foot' has no collision geom to take a sole from; give sole_geom or sole")

# --------------------------------------------------------------------------
# contacts


def _pairs(m: mujoco.MjModel, floor: int) -> set[int]:
    """The geoms that have a <pair> with the floor."""
    out = set()
    for i in range(m.npair):
        g1, g2 = int(m.pair_geom1[i]), int(m.pair_geom2[i])
        if floor in (g1, g2):
            out.add(g2 if g1 == floor else g1)
    return out


def test_resolve_contacts_keeps_a_model_that_already_collides(asimo):
    assert asimo.m is asimo.m_floor and asimo.floor == asimo.floor0
    assert set(asimo.soles.sole_geoms) <= _pairs(asimo.m, asimo.floor.geom)


def test_resolve_contacts_adds_floor_pairs_for_the_listed_bodies(humanoid):
    m0, m, floor = humanoid.m_floor, humanoid.m, humanoid.floor
    listed = set(humanoid.parsed.spec.contacts.bodies) | {"foot_left", "foot_right"}
    want = {g for g in range(m.ngeom) if mujoco.mj_id2name(m, _BODY, int(m.geom_bodyid[g])) in listed}
    before = _pairs(m0, floor.geom)
    assert before == {_id(m0, _GEOM, n) for n in ("foot1_left", "foot2_left", "foot1_right", "foot2_right")}
    assert _pairs(m, floor.geom) == want | before
    assert m.npair == m0.npair + len(want - before) == 19
    for g in want - before:
        name = mujoco.mj_id2name(m, _GEOM, g)
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_PAIR, f"mjxfall_floor_{name}") >= 0


_BLOCKS_XML = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05" friction="1 0.005 0.0001" solref="0.02 1"
          solimp="0.9 0.95 0.001 0.5 2" solmix="1" {c}/>
    <body name="base" pos="0 0 0.1">
      <freejoint/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.1 0.1 0.1"/>
      <body name="lf" pos="0 0.2 0">
        <geom name="lfs" type="box" size="0.1 0.05 0.02" pos="0 0 -0.1" friction="0.6 0.02 0.001"
              solref="0.04 0.7" solimp="0.8 0.9 0.002 0.4 3" solmix="3" condim="6" margin="0.01" {c}/>
      </body>
      <body name="rf" pos="0 -0.2 0">
        <geom name="rfs" type="box" size="0.1 0.05 0.02" pos="0 0 -0.1" friction="0.3 0.01 0.002"
              solref="0.03 0.9" priority="1" condim="4" {c}/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

_BLOCKS_SPEC = """
name = "blocks"
model = "blocks.xml"
trunk = "base"
upper_body = []
[feet.left]
body = "lf"
sole_geom = "lfs"
[feet.right]
body = "rf"
sole_geom = "rfs"
[legs]
left = ["a", "b", "c"]
right = ["d", "e", "f"]
[pd]
kp = {}
kd = {}
[limits]
velocity = {}
[planner]
leg_spread = 0.6
touchdown_height = 0.05
lift_time = 0.1
landing_time = 0.1
min_foot_gap = 0.1
[contacts]
floor = "floor"
"""


def _contact_params(m: mujoco.MjModel, g: int) -> list[tuple]:
    """MuJoCo C: the parameters of every contact of geom g at qpos0 (the boxes sink 2 cm)."""
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    out = []
    for c in d.contact[: d.ncon]:
        if g in (c.geom1, c.geom2):
            out.append((int(c.dim), tuple(c.friction), tuple(c.solref), tuple(c.solimp), float(c.includemargin)))
    assert out, g
    return out


def test_added_pairs_mix_contact_parameters_as_mujoco_does(tmp_path):
    """Pairs added to a non-colliding model give the contacts MuJoCo's own geom mixing gives."""
    (tmp_path / "blocks.xml").write_text(_BLOCKS_XML.format(c='contype="0" conaffinity="0"'))
    (tmp_path / "native.xml").write_text(_BLOCKS_XML.format(c='contype="1" conaffinity="1"'))
    (tmp_path / "blocks.toml").write_text(_BLOCKS_SPEC)
    parsed = L.parse(None, tmp_path / "blocks.toml")
    m, floor = L.resolve_floor(parsed)
    trunk = L.resolve_trunk(parsed, m)
    soles = L.resolve_soles(parsed, m, trunk)
    m_pairs, _ = L.resolve_contacts(parsed, m, floor, trunk, soles)
    assert m.npair == 0 and m_pairs.npair == 2
    native = mujoco.MjModel.from_xml_path(str(tmp_path / "native.xml"))
    for name in ("lfs", "rfs"):  # lfs: equal priority, solmix-weighted; rfs: higher priority wins
        got = _contact_params(m_pairs, _id(m_pairs, _GEOM, name))
        ref = _contact_params(native, _id(native, _GEOM, name))
        assert len(got) == len(ref)
        for a, b in zip(got, ref):
            assert a[0] == b[0], name
            for x, y in zip(a[1:], b[1:]):
                np.testing.assert_allclose(x, y, rtol=0, atol=1e-12, err_msg=name)


def test_resolve_contacts_rejects_a_body_outside_the_trunk(tmp_path):
    path = _spec_with(tmp_path, r"^bodies = \[\]", 'bodies = ["world"]')
    parsed = L.parse(None, path)
    m, floor = L.resolve_floor(parsed)
    trunk = L.resolve_trunk(parsed, m)
    soles = L.resolve_soles(parsed, m, trunk)
    assert _raises(L.resolve_contacts, parsed, m, floor, trunk, soles) == (
        f"{path}: contacts.bodies[0]: body 'world' is not part of the trunk 'pelvis'"
    )


# --------------------------------------------------------------------------
# joints and actuators


def test_resolve_joints_finds_the_asimo_like_leg_joints(asimo):
    m, j, spec = asimo.m, asimo.joints, asimo.parsed.spec
    left = ["l_hip_yaw", "l_hip_roll", "l_hip_pitch", "l_knee", "l_ankle_pitch", "l_ankle_roll"]
    right = [n.replace("l_", "r_", 1) for n in left]
    assert j.names == tuple(left + right + list(spec.upper_body)) and len(j.names) == 19
    np.testing.assert_array_equal(j.left_leg, np.arange(6))
    np.testing.assert_array_equal(j.right_leg, np.arange(6, 12))
    np.testing.assert_array_equal(j.upper_body, np.arange(12, 19))
    for arr in (j.ids, j.qpos_adr, j.dof_adr, j.left_leg, j.right_leg, j.upper_body):
        assert arr.dtype == np.int32
    np.testing.assert_array_equal(j.ids, [_id(m, _JOINT, n) for n in j.names])
    np.testing.assert_array_equal(j.qpos_adr, m.jnt_qposadr[j.ids])
    np.testing.assert_array_equal(j.dof_adr, m.jnt_dofadr[j.ids])
    assert j.fields["l_knee"] == "legs.left[3]" and j.fields["r_knee"] == "legs.right[3]"
    assert j.fields["torso_yaw"] == "upper_body[0]"
    # Each leg's joints sit on the chain from the trunk to its own foot, not the other's.
    lf, rf = asimo.soles.foot_bodies
    for k in j.left_leg:
        b = int(m.jnt_bodyid[j.ids[k]])
        assert _is_ancestor(m, b, lf) and not _is_ancestor(m, b, rf)
    for k in j.right_leg:
        b = int(m.jnt_bodyid[j.ids[k]])
        assert _is_ancestor(m, b, rf) and not _is_ancestor(m, b, lf)
    np.testing.assert_array_equal(j.joint_range[3], [-0.05, 2.4])  # the knee's <joint range>
    np.testing.assert_array_equal(j.joint_range, m.jnt_range[j.ids])  # all limited here


def test_resolve_joints_rejects_legs_of_different_lengths(tmp_path):
    path = _spec_with(tmp_path, r', "r_ankle_roll"\]', "]")
    parsed = L.parse(None, path)
    trunk = L.resolve_trunk(parsed, parsed.model)
    soles = L.resolve_soles(parsed, parsed.model, trunk)
    assert _raises(L.resolve_joints, parsed, parsed.model, trunk, soles) == (
        f"{path}: legs.right: 5 joints but legs.left has 6; both legs need the same count"
    )


@pytest.mark.parametrize("which", ["asimo", "humanoid"])
def test_resolve_actuators_gives_each_joints_motor_and_its_scale(which, request):
    s = request.getfixturevalue(which)
    m, j, a = s.m, s.joints, s.actuators
    assert a.ids.dtype == np.int32 and sorted(a.ids) == list(range(m.nu))
    np.testing.assert_array_equal(m.actuator_trnid[a.ids, 0], j.ids)
    # MuJoCo C: unit ctrl on one motor gives its joint exactly `scale` of torque.
    d = mujoco.MjData(m)
    for k in range(len(j.names)):
        d.ctrl[:] = 0.0
        d.ctrl[a.ids[k]] = 1.0
        mujoco.mj_forward(m, d)
        assert d.qfrc_actuator[j.dof_adr[k]] == pytest.approx(a.scale[k], rel=1e-12)
    if which == "humanoid":  # gears 20 to 120
        np.testing.assert_array_equal(a.scale, m.actuator_gear[a.ids, 0])
        assert a.scale.min() >= 20.0 and a.scale.max() <= 120.0


def test_resolve_actuators_rejects_a_motor_with_bias(tmp_path):
    s = mujoco.MjSpec.from_file(str(ASIMO_XML))
    s.actuator("l_knee").biastype = mujoco.mjtBias.mjBIAS_AFFINE
    (tmp_path / "biased.xml").write_text(s.to_xml())
    parsed = L.parse(tmp_path / "biased.xml", ASIMO_SPEC)
    m = parsed.model
    trunk = L.resolve_trunk(parsed, m)
    joints = L.resolve_joints(parsed, m, trunk, L.resolve_soles(parsed, m, trunk))
    assert _raises(L.resolve_actuators, parsed, m, joints).endswith(
        "asimo_like.toml: legs.left[3]: actuator 'l_knee' of joint 'l_knee' is not a plain torque motor"
        " (the PD lives in the controller)"
    )


# --------------------------------------------------------------------------
# per-joint tables


def test_resolve_joint_tables_asimo_like(asimo):
    m, j, a, t = asimo.m, asimo.joints, asimo.actuators, asimo.tables
    kp = dict(zip(j.names, t.kp))
    assert kp["l_hip_yaw"] == 800.0 and kp["r_knee"] == 2500.0 and kp["l_ankle_roll"] == 1500.0
    assert kp["torso_yaw"] == 800.0 and kp["r_shoulder_roll"] == 300.0 and kp["l_elbow"] == 150.0
    kd = dict(zip(j.names, t.kd))
    assert kd["l_hip_roll"] == 30.0 and kd["r_elbow"] == 2.5
    vel = dict(zip(j.names, t.velocity_limit))
    assert vel["torso_yaw"] == 4.0 and vel["l_knee"] == 6.0 and vel["r_hip_yaw"] == 5.0
    # No [limits.torque]: the motors' ctrlrange (gear 1).
    np.testing.assert_array_equal(t.torque_limit, m.actuator_ctrlrange[a.ids, 1])
    assert t.nominal == {
        "l_hip_pitch": -0.3,
        "l_knee": 0.6,
        "l_ankle_pitch": -0.3,
        "r_hip_pitch": -0.3,
        "r_knee": 0.6,
        "r_ankle_pitch": -0.3,
        "l_shoulder_roll": 0.1,
        "l_elbow": -0.3,
        "r_shoulder_roll": -0.1,
        "r_elbow": -0.3,
    }


def _tables(path: pathlib.Path) -> tuple[L.Joints, L.JointTables]:
    parsed = L.parse(None, path)
    m = parsed.model
    trunk = L.resolve_trunk(parsed, m)
    joints = L.resolve_joints(parsed, m, trunk, L.resolve_soles(parsed, m, trunk))
    return joints, L.resolve_joint_tables(parsed, m, joints, L.resolve_actuators(parsed, m, joints))


def test_resolve_joint_tables_precedence_and_torque_table(tmp_path):
    """An exact name beats a pattern, the last matching pattern wins, a torque entry lowers the limit."""
    path = _spec_with(
        tmp_path,
        r'^"\*_elbow" = 6.0$',
        '"*_elbow" = 6.0\nl_knee = 3.0\n"l_*" = 2.0\n[limits.torque]\n"r_k*" = 50.0',
    )
    joints, t = _tables(path)
    vel = dict(zip(joints.names, t.velocity_limit))
    assert vel["l_knee"] == 3.0  # exact
    assert vel["l_hip_yaw"] == 2.0 and vel["l_elbow"] == 2.0  # the last pattern
    assert vel["r_knee"] == 6.0 and vel["r_hip_yaw"] == 5.0 and vel["torso_yaw"] == 4.0
    tq = dict(zip(joints.names, t.torque_limit))
    assert tq["r_knee"] == 50.0
    assert tq["l_knee"] == 150.0  # the actuator's


def test_resolve_joint_tables_rejects_a_negative_gain(tmp_path):
    path = _spec_with(tmp_path, r"^torso_yaw = 800.0$", "torso_yaw = -800.0")
    with pytest.raises(RobotSpecError) as info:
        _tables(path)
    assert str(info.value) == f"{path}: pd.kp: joint 'torso_yaw': negative gain -800.0"


# --------------------------------------------------------------------------
# planner table, nominal pose, geom sets, planner figures


def test_check_planner_rejects_a_non_positive_figure(tmp_path, asimo):
    assert L.check_planner(asimo.parsed) is None
    path = _spec_with(tmp_path, r"^leg_spread = 0.60", "leg_spread = 0.0")
    assert _raises(L.check_planner, L.parse(None, path)) == f"{path}: planner.leg_spread: 0.0 is not positive"


@pytest.mark.parametrize("which", ["asimo", "humanoid"])
def test_nominal_pose_stands_on_the_floor_above_the_origin(which, request):
    s = request.getfixturevalue(which)
    m, qpos = s.m, s.pose.qpos
    np.testing.assert_array_equal(s.pose.data.qpos, qpos)
    # The joint angles: the spec's, else qpos0.
    for i, name in enumerate(s.joints.names):
        assert qpos[s.joints.qpos_adr[i]] == s.tables.nominal.get(name, m.qpos0[s.joints.qpos_adr[i]])
    # MuJoCo C from scratch: soles flat on the floor, CoM above the origin.
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    for k, b in enumerate(s.soles.foot_bodies):
        rot_b = d.xmat[b].reshape(3, 3)
        centre = d.xpos[b] + rot_b @ s.soles.sole_pos[k]
        assert abs(centre[2] - s.floor.z) < 1e-9
        assert (rot_b @ s.soles.sole_rot[k])[2, 2] == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(d.subtree_com[s.trunk.body][:2], 0.0, atol=1e-9)


def test_nominal_pose_rejects_a_tilted_sole(tmp_path):
    path = _spec_with(tmp_path, r'^"\*_ankle_pitch" = -0.30$', '"*_ankle_pitch" = 0.0')
    s = types.SimpleNamespace(parsed=L.parse(None, path))
    m, floor = L.resolve_floor(s.parsed)
    trunk = L.resolve_trunk(s.parsed, m)
    soles = L.resolve_soles(s.parsed, m, trunk)
    joints = L.resolve_joints(s.parsed, m, trunk, soles)
    tables = L.resolve_joint_tables(s.parsed, m, joints, L.resolve_actuators(s.parsed, m, joints))
    msg = _raises(L.nominal_pose, s.parsed, m, floor, trunk, soles, joints, tables)
    assert msg == f"{path}: nominal: the left sole is tilted 17.2 deg at the nominal pose"


def test_geom_sets_asimo_like(asimo):
    m, g = asimo.m, asimo.geoms
    assert set(g.robot) == set(range(m.ngeom)) - {asimo.floor.geom}
    assert set(g.foot) == {_id(m, _GEOM, n) for n in ("l_ankle", "l_sole", "r_ankle", "r_sole")}
    assert set(g.floor_contact) == _pairs(m, asimo.floor.geom)  # the file's pairs, nothing else
    for arr in (g.robot, g.foot, g.floor_contact):
        assert arr.dtype == np.int32


@pytest.mark.parametrize("which", ["asimo", "humanoid"])
def test_planner_figures_equal_planner_params(which, request):
    s = request.getfixturevalue(which)
    fig = s.figures
    pl = s.parsed.spec.planner
    assert (fig.leg_spread, fig.touchdown_height, fig.lift_time, fig.landing_time, fig.min_foot_gap) == (
        pl.leg_spread,
        pl.touchdown_height,
        pl.lift_time,
        pl.landing_time,
        pl.min_foot_gap,
    )
    p = load_robot(None, s.parsed.spec_path).planner_params()
    for name in ("leg_spread", "touchdown_height", "height", "lift_time", "landing_time", "min_foot_gap"):
        assert np.asarray(getattr(p, name)) == np.float32(getattr(fig, name)), name


def test_planner_figures_measure_the_height_unless_given(tmp_path, asimo):
    m, d = asimo.m, asimo.pose.data
    head = _id(m, _GEOM, "head")  # a sphere, the highest geom
    assert asimo.figures.height == pytest.approx(d.geom_xpos[head][2] + m.geom_size[head][0] - asimo.floor.z, abs=1e-12)
    assert 1.28 < asimo.figures.height < 1.32
    path = _spec_with(tmp_path, r"^min_foot_gap = 0.16.*$", "min_foot_gap = 0.16\nheight = 1.25")
    assert _run_stages(path).figures.height == 1.25
    path = _spec_with(tmp_path, r"^touchdown_height = 0.35", "touchdown_height = 0.9")
    s = types.SimpleNamespace(parsed=L.parse(None, path))
    assert _raises(L.planner_figures, s.parsed, asimo.m, asimo.floor, asimo.trunk, asimo.geoms, asimo.pose) == (
        f"{path}: planner.touchdown_height: 0.9 m is not below the nominal CoM height"
    )


# --------------------------------------------------------------------------
# the composition


@pytest.mark.parametrize("which", ["asimo", "humanoid"])
def test_load_robot_is_the_composition_of_the_stages(which, request):
    s = request.getfixturevalue(which)
    r = load_robot(None, s.parsed.spec_path)
    pairs = [
        (r.sole_pos, s.soles.sole_pos),
        (r.sole_half_extents, s.soles.half_extents),
        (r.joint_ids, s.joints.ids),
        (r.actuator_scale, s.actuators.scale),
        (r.kp, s.tables.kp),
        (r.torque_limit, s.tables.torque_limit),
        (r.nominal_qpos, s.pose.qpos),
        (r.floor_contact_geoms, s.geoms.floor_contact),
    ]
    for a, b in pairs:
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert r.joint_names == s.joints.names and r.height == s.figures.height
    assert r.mj_model.npair == s.m.npair and r.floor_geom == s.floor.geom



def test_planner_figures_left_out_come_from_the_robot(tmp_path, asimo):
    """Without leg_spread, touchdown_height and min_foot_gap the spec's figures are derived: 0.9 x the
    hip-to-sole leg length at the nominal pose, half the nominal CoM height, the sole width + 1 cm."""
    text = ASIMO_SPEC.read_text().replace('model = "asimo_like.xml"', f'model = "{ASIMO_XML.as_posix()}"')
    text = re.sub(r"^(leg_spread|touchdown_height|min_foot_gap) = .*$", "", text, flags=re.M)
    path = tmp_path / "derived.toml"
    path.write_text(text)
    robot = load_robot(None, path)
    m, d = asimo.m, asimo.pose.data
    hip = _id(m, _BODY, "l_thigh")
    sole = d.xpos[asimo.soles.foot_bodies[0]] + d.xmat[asimo.soles.foot_bodies[0]].reshape(3, 3) @ asimo.soles.sole_pos[0]
    assert robot.leg_spread == pytest.approx(0.9 * np.linalg.norm(d.xpos[hip] - sole), abs=1e-9)
    com_height = d.subtree_com[asimo.trunk.body][2] - asimo.floor.z
    assert robot.touchdown_height == pytest.approx(0.5 * com_height, abs=1e-9)
    assert robot.min_foot_gap == pytest.approx(2 * 0.075 + 0.01, abs=1e-12)
    # Close to the figures the bundled spec states by hand.
    assert abs(robot.leg_spread - 0.60) < 0.02 and abs(robot.touchdown_height - 0.35) < 0.02


def test_robot_derived_step_radii_differ_between_robots_and_are_reachable():
    """Step radii left out of [planner] come from the robot's stance and leg spread: MuJoCo's humanoid
    gets others than the ASIMO-like robot, every one wider than its stance, and every step of the
    grid from the nominal stance is allowable (within the leg spread, feet not crossing)."""
    import jax.numpy as jnp

    from mjxfall.kernels.robot_params import LEFT, RIGHT
    from mjxfall.kernels.strategies import allowable_step, step_targets
    from mjxfall.sweep.config import PlannerSettings

    radii = {}
    for spec in (ASIMO_SPEC, HUMANOID_SPEC):
        params = load_robot(None, spec).planner_params()
        config = PlannerSettings().to_config(1.5, params)
        r = np.asarray(config.step_radii, np.float64)
        stance = float(np.linalg.norm(np.subtract(*np.asarray(params.foot_positions, np.float64))))
        spread = float(params.leg_spread)
        np.testing.assert_allclose(r, stance + (spread - stance) * (np.arange(3) + 0.5) / 3, atol=1e-4)
        assert np.all(r > stance) and np.all(r <= spread)
        feet = params.foot_positions
        for swing, side in ((LEFT, 1.0), (RIGHT, -1.0)):
            stance_foot = 1 - swing
            targets = step_targets(feet[stance_foot], params.foot_yaws[stance_foot], config.step_radii,
                                   side * config.step_angles)
            for t in np.asarray(targets):
                ok = allowable_step(jnp.asarray(t), feet[stance_foot], params.foot_yaws[stance_foot], swing,
                                    params.leg_spread, 0.0)
                assert bool(ok), (spec.name, swing, t)
        radii[spec.name] = r
    assert np.max(np.abs(radii["asimo_like.toml"] - radii["mjx_humanoid.toml"])) > 0.01
    # An explicit table wins.
    assert np.asarray(PlannerSettings(step_radii=(0.3,)).to_config(1.5, params).step_radii).tolist() == pytest.approx([0.3])
