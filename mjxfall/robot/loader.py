"""``load_robot``: an MJCF humanoid plus its spec file, resolved once, in stages.

:func:`load_robot` is the composition of these stages, each a function of the
results before it (schema and conventions: :mod:`mjxfall.robot.spec`):

1. :func:`parse`: read the spec, find, parse and compile the MJCF.
2. :func:`resolve_floor`: the floor plane (added at z = 0 if the spec names
   none).
3. :func:`resolve_trunk`: the free-floating trunk body and its subtree.
4. :func:`resolve_soles`: the foot bodies and the sole rectangles.
5. :func:`resolve_contacts`: floor pairs for the soles and the listed bodies
   and geoms that do not collide with the floor yet.
6. :func:`resolve_joints`: the controlled joints (left leg, right leg, upper
   body) and their addresses.
7. :func:`resolve_actuators`: the one plain motor of each controlled joint.
8. :func:`resolve_joint_tables`: nominal angles, PD gains, velocity and
   torque limits per joint.
9. :func:`check_planner`: the ``[planner]`` figures are positive.
10. :func:`nominal_pose`: the nominal qpos, soles flat on the floor, CoM
    above the origin.
11. :func:`geom_sets`: robot, foot and floor-contact geoms.
12. :func:`planner_figures`: the planner's figures (height measured if not
    given).

Arguments common to the stages: ``parsed`` is what :func:`parse` returned
(the spec, and the file names for messages); ``m`` is the compiled model as
the stage before left it; the others are earlier stages' results, named
after their types (``floor: Floor``, ``trunk: Trunk``, ...). Every stage
raises :class:`RobotSpecError` with a one-line message naming the file and
the field. The stages that add to the model (floor, contacts) edit
``Parsed.mjspec`` in place and return the recompiled model, so each runs
once per :func:`parse`.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
import pathlib
from typing import Any, Optional

import mujoco
import numpy as np

from mjxfall.robot.model import RobotModel
from mjxfall.robot.spec import (
    PathLike,
    RobotSpecError,
    _Ctx,
    _display,
    _read_spec,
    _resolve_model_path,
    _Spec,
)

_SOLE_HEIGHT_TOL = 2e-3  # m, largest height difference of the two soles at rest
_SOLE_TILT_TOL = math.radians(2.0)  # rad, largest sole tilt at the nominal pose
_MIN_LEG_JOINTS = 3

_OBJ_BODY = mujoco.mjtObj.mjOBJ_BODY
_OBJ_JOINT = mujoco.mjtObj.mjOBJ_JOINT
_OBJ_GEOM = mujoco.mjtObj.mjOBJ_GEOM
_OBJ_ACTUATOR = mujoco.mjtObj.mjOBJ_ACTUATOR


# --------------------------------------------------------------------------
# Stage results


@dataclasses.dataclass(frozen=True, eq=False)
class Parsed:
    """The validated spec and its MJCF, as :func:`parse` read them.

    Attributes:
      spec: the validated spec.
      spec_path, model_path: the spec file and the MJCF file it resolved to.
      mjspec: the MJCF as an editable ``MjSpec`` (:func:`resolve_floor` and
        :func:`resolve_contacts` add to it).
      model: ``mjspec`` compiled as read.
      ctx: the error helper, naming both files.
    """

    spec: _Spec
    spec_path: pathlib.Path
    model_path: pathlib.Path
    mjspec: mujoco.MjSpec
    model: mujoco.MjModel
    ctx: _Ctx


@dataclasses.dataclass(frozen=True)
class Floor:
    """The floor plane: geom name, geom id (in the model it came with), height z (m)."""

    name: str
    geom: int
    z: float


@dataclasses.dataclass(frozen=True)
class Trunk:
    """The free-floating trunk: body id, its free joint's id, the ids of its subtree's bodies."""

    body: int
    root_joint: int
    subtree: tuple[int, ...]


@dataclasses.dataclass(frozen=True, eq=False)
class Soles:
    """Feet and soles, ordered [left, right]; the geometry is in the foot body frames.

    Attributes:
      foot_bodies: the two foot body ids.
      sole_geoms: the two sole box geoms, -1 where the spec gave a rectangle.
      sole_pos: (2, 3) sole centre (on the sole plane).
      sole_rot: (2, 3, 3) sole frame axes (columns).
      half_extents: (2, 2) half length (x) and half width (y), m.
    """

    foot_bodies: tuple[int, int]
    sole_geoms: tuple[int, int]
    sole_pos: np.ndarray
    sole_rot: np.ndarray
    half_extents: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class Joints:
    """The controlled joints: left leg, right leg, upper body, in spec order.

    Attributes:
      names: (n,) joint names.
      fields: joint name -> the spec field that lists it (``"legs.left[2]"``).
      ids, qpos_adr, dof_adr: (n,) int32 MuJoCo joint ids and addresses.
      left_leg, right_leg, upper_body: int32 positions in the joint order.
      joint_range: (n, 2) joint limits (-inf, inf where unlimited).
    """

    names: tuple[str, ...]
    fields: dict[str, str]
    ids: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    left_leg: np.ndarray
    right_leg: np.ndarray
    upper_body: np.ndarray
    joint_range: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class Actuators:
    """(n,) int32 actuator id of each controlled joint and its torque per unit ctrl (gear x gain)."""

    ids: np.ndarray
    scale: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class JointTables:
    """The spec's per-joint tables, resolved over the controlled joints.

    Attributes:
      nominal: joint name -> nominal angle, for the joints the spec sets.
      kp, kd: (n,) PD gains.
      velocity_limit: (n,) rad/s.
      torque_limit: (n,) N m (the spec's, else the actuator's).
    """

    nominal: dict[str, float]
    kp: np.ndarray
    kd: np.ndarray
    velocity_limit: np.ndarray
    torque_limit: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class NominalPose:
    """The nominal qpos (nq,) and an ``MjData`` at it after ``mj_forward``."""

    qpos: np.ndarray
    data: mujoco.MjData


@dataclasses.dataclass(frozen=True, eq=False)
class GeomSets:
    """int32 geom ids: the trunk's subtree, the foot bodies, and those of the robot that collide with the floor."""

    robot: np.ndarray
    foot: np.ndarray
    floor_contact: np.ndarray


@dataclasses.dataclass(frozen=True)
class PlannerFigures:
    """The planner's figures from the spec (m, s); ``height`` measured from the model if not given."""

    leg_spread: float
    touchdown_height: float
    height: float
    lift_time: float
    landing_time: float
    min_foot_gap: float
    stance_sole_scale: tuple[float, float] = (1.0, 1.0)
    lift_unload_time: Optional[float] = None


# --------------------------------------------------------------------------
# Model helpers


def _name_id(m: mujoco.MjModel, obj, name: str) -> int:
    return mujoco.mj_name2id(m, obj, name)


def _body_id(ctx: _Ctx, m: mujoco.MjModel, name: str, field: str) -> int:
    i = _name_id(m, _OBJ_BODY, name)
    if i < 0:
        raise ctx.error(field, f"no body named {name!r} in {ctx.model}")
    return i


def _geom_id(ctx: _Ctx, m: mujoco.MjModel, name: str, field: str) -> int:
    i = _name_id(m, _OBJ_GEOM, name)
    if i < 0:
        raise ctx.error(field, f"no geom named {name!r} in {ctx.model}")
    return i


def _joint_id(ctx: _Ctx, m: mujoco.MjModel, name: str, field: str) -> int:
    i = _name_id(m, _OBJ_JOINT, name)
    if i < 0:
        raise ctx.error(field, f"no joint named {name!r} in {ctx.model}")
    return i


def _is_pattern(key: str) -> bool:
    return any(c in key for c in "*?[")


def _per_joint(
    ctx: _Ctx,
    table: dict[str, float],
    field: str,
    names: list[str],
    all_joint_names: set[str],
    *,
    required: bool,
) -> dict[str, float]:
    """Resolve a name-or-pattern table to {joint: value} over ``names``."""
    for key in table:
        if _is_pattern(key):
            if not any(fnmatch.fnmatchcase(n, key) for n in names):
                raise ctx.error(f"{field}.{key!r}", "pattern matches no joint of legs or upper_body")
        elif key not in all_joint_names:
            raise ctx.error(f"{field}.{key}", f"no joint named {key!r} in {ctx.model}")
        elif key not in names:
            raise ctx.error(f"{field}.{key}", f"joint {key!r} is in neither legs nor upper_body")
    out: dict[str, float] = {}
    for n in names:
        if n in table:
            out[n] = table[n]
            continue
        for key, value in table.items():
            if _is_pattern(key) and fnmatch.fnmatchcase(n, key):
                out[n] = value
        if n not in out and required:
            raise ctx.error(field, f"no value for joint {n!r}")
    return out


def _mix_pair_params(m: mujoco.MjModel, g1: int, g2: int) -> dict[str, Any]:
    """Contact parameters of geoms g1, g2 by MuJoCo's mixing rules."""
    if m.geom_priority[g1] != m.geom_priority[g2]:
        g = g1 if m.geom_priority[g1] > m.geom_priority[g2] else g2
        fr = m.geom_friction[g]
        return dict(
            condim=int(m.geom_condim[g]),
            friction=[fr[0], fr[0], fr[1], fr[2], fr[2]],
            solref=list(m.geom_solref[g]),
            solimp=list(m.geom_solimp[g]),
            margin=float(max(m.geom_margin[g1], m.geom_margin[g2])),
            gap=float(max(m.geom_gap[g1], m.geom_gap[g2])),
        )
    fr = np.maximum(m.geom_friction[g1], m.geom_friction[g2])
    s1, s2 = float(m.geom_solmix[g1]), float(m.geom_solmix[g2])
    mix = 0.5 if s1 + s2 < mujoco.mjMINVAL else s1 / (s1 + s2)
    sr1, sr2 = m.geom_solref[g1], m.geom_solref[g2]
    if sr1[0] > 0 and sr2[0] > 0:
        solref = mix * sr1 + (1 - mix) * sr2
    else:  # direct (negative) solref: MuJoCo takes the minimum
        solref = np.minimum(sr1, sr2)
    solimp = mix * m.geom_solimp[g1] + (1 - mix) * m.geom_solimp[g2]
    return dict(
        condim=int(max(m.geom_condim[g1], m.geom_condim[g2])),
        friction=[fr[0], fr[0], fr[1], fr[2], fr[2]],
        solref=list(solref),
        solimp=list(solimp),
        margin=float(max(m.geom_margin[g1], m.geom_margin[g2])),
        gap=float(max(m.geom_gap[g1], m.geom_gap[g2])),
    )


def _collides_with(m: mujoco.MjModel, g: int, floor: int) -> bool:
    """Whether MuJoCo already generates contacts between geoms g and floor."""
    for i in range(m.npair):
        if {int(m.pair_geom1[i]), int(m.pair_geom2[i])} == {g, floor}:
            return True
    filt = (m.geom_contype[g] & m.geom_conaffinity[floor]) or (m.geom_contype[floor] & m.geom_conaffinity[g])
    return bool(filt)


def _subtree_bodies(m: mujoco.MjModel, root: int) -> list[int]:
    """Ids of ``root`` and all its descendants."""
    return [b for b in range(m.nbody) if root in _ancestors(m, b)]


def _ancestors(m: mujoco.MjModel, body: int) -> list[int]:
    """body, its parent, ..., up to (not including) the world."""
    out = []
    while body > 0:
        out.append(body)
        body = int(m.body_parentid[body])
    return out


def _compile(ctx: _Ctx, spec: mujoco.MjSpec) -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as e:  # mujoco raises ValueError with a multi-line message
        first = " ".join(str(e).split())
        raise RobotSpecError(f"{ctx.model}: MuJoCo cannot compile the model: {first}") from None


# --------------------------------------------------------------------------
# Stages


def parse(model_path: Optional[PathLike], spec_path: PathLike) -> Parsed:
    """Read and validate the spec TOML, then find, parse and compile its MJCF.

    Args:
      model_path: the MJCF file; None to use the spec's ``model`` field (a
        path relative to the spec file). ``pkg://package/relative/path``
        names a file inside an installed package.
      spec_path: the spec TOML.

    Returns:
      The :class:`Parsed` spec and model (``model`` compiled as read).

    Raises:
      RobotSpecError: the spec file is missing, not TOML or off-schema; the
        model file is missing or not given; MuJoCo cannot parse or compile it.
    """
    spec_path = pathlib.Path(spec_path)
    spec = _read_spec(spec_path)
    ctx = _Ctx(spec_path, None)
    if model_path is None:
        if spec.model is None:
            raise ctx.error("model", "missing field (and no model_path was given)")
        field = "model"
        text = spec.model
    else:
        field = "model_path"
        text = str(model_path)
    try:
        mpath = _resolve_model_path(text, spec_path if model_path is None else None)
    except ValueError as e:
        raise ctx.error(field, str(e)) from None
    ctx = _Ctx(spec_path, mpath)
    if not mpath.is_file():
        raise ctx.error(field, f"no such model file {_display(mpath)}")
    try:
        mspec = mujoco.MjSpec.from_file(str(mpath))
    except Exception as e:
        first = " ".join(str(e).split())
        raise RobotSpecError(f"{ctx.model}: MuJoCo cannot parse the model: {first}") from None
    m = _compile(ctx, mspec)
    return Parsed(spec=spec, spec_path=spec_path, model_path=mpath, mjspec=mspec, model=m, ctx=ctx)


def resolve_floor(parsed: Parsed) -> tuple[mujoco.MjModel, Floor]:
    """The floor plane: ``contacts.floor``, or a plane named "floor" added at z = 0.

    Takes the :class:`Parsed` model; an added floor goes into
    ``parsed.mjspec`` (with contype = conaffinity = 0: it collides through
    pairs only).

    Returns:
      The model (recompiled if a floor was added) and its :class:`Floor`.

    Raises:
      RobotSpecError: ``contacts.floor`` is left out though the model has a
        geom named "floor"; the named geom is missing, not a plane of the
        world body, or not horizontal.
    """
    spec, ctx, mspec, m = parsed.spec, parsed.ctx, parsed.mjspec, parsed.model
    edited = False
    if spec.contacts.floor is None:
        if _name_id(m, _OBJ_GEOM, "floor") >= 0:
            raise ctx.error("contacts.floor", f"missing; {ctx.model} has a geom named 'floor': set floor = \"floor\"")
        g = mspec.worldbody.add_geom()
        g.name = "floor"
        g.type = mujoco.mjtGeom.mjGEOM_PLANE
        g.size = [0.0, 0.0, 0.05]
        g.contype = 0
        g.conaffinity = 0
        floor_name = "floor"
        edited = True
    else:
        floor_name = spec.contacts.floor
        fid = _geom_id(ctx, m, floor_name, "contacts.floor")
        if m.geom_type[fid] != mujoco.mjtGeom.mjGEOM_PLANE or m.geom_bodyid[fid] != 0:
            raise ctx.error("contacts.floor", f"geom {floor_name!r} is not a plane of the world body")
    if edited:
        m = _compile(ctx, mspec)
    floor = _name_id(m, _OBJ_GEOM, floor_name)
    fmat = m.geom_quat[floor]
    normal = np.zeros(9)
    mujoco.mju_quat2Mat(normal, fmat)
    if normal[8] < 1.0 - 1e-9:
        raise ctx.error("contacts.floor", f"plane {floor_name!r} is not horizontal")
    return m, Floor(name=floor_name, geom=floor, z=float(m.geom_pos[floor][2]))


def resolve_trunk(parsed: Parsed, m: mujoco.MjModel) -> Trunk:
    """The spec's ``trunk`` body in model ``m``: its free joint and its subtree.

    Returns:
      The :class:`Trunk`.

    Raises:
      RobotSpecError: no such body, it has no (single) free joint, or it is
        not a child of the world body.
    """
    spec, ctx = parsed.spec, parsed.ctx
    trunk = _body_id(ctx, m, spec.trunk, "trunk")
    jadr, jnum = int(m.body_jntadr[trunk]), int(m.body_jntnum[trunk])
    if jnum != 1 or m.jnt_type[jadr] != mujoco.mjtJoint.mjJNT_FREE:
        raise ctx.error("trunk", f"body {spec.trunk!r} has no free joint (the trunk must be free-floating)")
    if m.body_parentid[trunk] != 0:
        raise ctx.error("trunk", f"body {spec.trunk!r} is not a child of the world body")
    return Trunk(body=trunk, root_joint=jadr, subtree=tuple(_subtree_bodies(m, trunk)))


#: Points this close above a foot's lowest point (m) belong to its footprint.
FOOTPRINT_TOL = 0.002
#: Rim samples of a cylinder's end caps.
_RIM_SAMPLES = 16


def _geom_rotation(m: mujoco.MjModel, g: int) -> np.ndarray:
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.geom_quat[g])
    return rot.reshape(3, 3)


def _geom_low_points(m: mujoco.MjModel, g: int) -> Optional[np.ndarray]:
    """Candidate lowest points (k, 3) of a geom in its body frame, towards the body's -z; None for a plane.

    The points of the geom's surface that can be lowest when the body stands
    level: a sphere's and an ellipsoid's support point, a capsule's two end
    spheres' support points (its bottom line when it lies flat), a box's
    corners, the rims of a cylinder's end caps, a mesh's vertices.
    """
    kind, size, pos, rot = m.geom_type[g], m.geom_size[g], m.geom_pos[g], _geom_rotation(m, g)
    down = np.array([0.0, 0.0, -1.0])
    local_down = rot.T @ down
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        local = size[0] * local_down[None]
    elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        ends = np.array([[0.0, 0.0, -size[1]], [0.0, 0.0, size[1]]])
        local = ends + size[0] * local_down[None]
    elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        scaled = size * local_down
        local = (size * scaled / max(np.linalg.norm(scaled), 1e-12))[None]
    elif kind == mujoco.mjtGeom.mjGEOM_BOX:
        local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size
    elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        a = np.linspace(0.0, 2 * np.pi, _RIM_SAMPLES, endpoint=False)
        rim = np.stack([size[0] * np.cos(a), size[0] * np.sin(a)], axis=1)
        local = np.concatenate([np.column_stack([rim, np.full(len(a), z)]) for z in (-size[1], size[1])])
    elif kind == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = m.geom_dataid[g]
        start, count = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
        local = np.asarray(m.mesh_vert[start:start + count], np.float64)
    else:  # planes and height fields have no footprint
        return None
    return pos[None] + local @ rot.T


def _collision_geoms(m: mujoco.MjModel, body: int) -> list[int]:
    """Geoms of ``body`` that take part in collisions (contype/conaffinity, or named in a ``<pair>``)."""
    paired = set(m.pair_geom1.tolist()) | set(m.pair_geom2.tolist())
    return [g for g in range(m.ngeom) if m.geom_bodyid[g] == body
            and (m.geom_contype[g] or m.geom_conaffinity[g] or g in paired)]


def footprint_sole(m: mujoco.MjModel, body: int) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """The sole rectangle of a foot from its collision geoms: ``(centre (3,), half extents (2,))``, body frame.

    The footprint is the set of the geoms' lowest points (within
    ``FOOTPRINT_TOL`` of the lowest one, towards the body's -z); the sole is
    the rectangle in the body's x-y axes that bounds the footprint's convex
    hull, on the plane of the lowest point. None when the foot has no
    collision geom with a footprint.
    """
    points = [p for g in _collision_geoms(m, body) if (p := _geom_low_points(m, g)) is not None]
    if not points:
        return None
    pts = np.concatenate(points)
    low = pts[:, 2].min()
    foot = pts[pts[:, 2] <= low + FOOTPRINT_TOL]
    lo, hi = foot[:, :2].min(axis=0), foot[:, :2].max(axis=0)
    return np.array([*(0.5 * (lo + hi)), low]), 0.5 * (hi - lo)


def resolve_soles(parsed: Parsed, m: mujoco.MjModel, trunk: Trunk) -> Soles:
    """The spec's ``feet``: foot bodies of the trunk's subtree and their sole rectangles.

    A ``sole_geom`` (a box of the foot body) gives its bottom face: centre
    at the box's -z face, the box's axes, its x-y half sizes. A ``sole``
    table gives the rectangle directly (``yaw`` about the foot body's z).
    With neither, the foot's collision geoms give it (``footprint_sole``:
    the rectangle bounding their lowest points, for capsule, sphere, mesh
    or any other feet).

    Returns:
      The :class:`Soles`, [left, right].

    Raises:
      RobotSpecError: a missing body or geom, a foot outside the trunk, both
        feet on one body, both ``sole_geom`` and ``sole``, a sole geom that
        is not a box of the foot body, non-positive half extents, a foot
        whose collision geoms give no footprint with an area.
    """
    spec, ctx = parsed.spec, parsed.ctx
    feet_specs = [("left", spec.feet.left), ("right", spec.feet.right)]
    foot_bodies = []
    for side, foot in feet_specs:
        b = _body_id(ctx, m, foot.body, f"feet.{side}.body")
        if b not in trunk.subtree:
            raise ctx.error(f"feet.{side}.body", f"body {foot.body!r} is not part of the trunk {spec.trunk!r}")
        foot_bodies.append(b)
    if foot_bodies[0] == foot_bodies[1]:
        raise ctx.error("feet.right.body", "the same body as feet.left.body")

    sole_geoms, sole_pos, sole_rot, sole_half = [], [], [], []
    for (side, foot), b in zip(feet_specs, foot_bodies):
        if foot.sole_geom is not None and foot.sole is not None:
            raise ctx.error(f"feet.{side}", "give at most one of sole_geom and sole")
        if foot.sole_geom is None and foot.sole is None:
            found = footprint_sole(m, b)
            if found is None:
                raise ctx.error(f"feet.{side}", f"body {foot.body!r} has no collision geom to take a sole from; "
                                                "give sole_geom or sole")
            centre, half = found
            if min(half) < 0.005:
                raise ctx.error(f"feet.{side}", f"the lowest points of body {foot.body!r} span "
                                                f"{2 * half[0]:.3f} x {2 * half[1]:.3f} m, no sole area; give sole_geom or sole")
            sole_geoms.append(-1)
            sole_pos.append(centre)
            sole_rot.append(np.eye(3))
            sole_half.append(list(half))
            continue
        if foot.sole_geom is not None:
            g = _geom_id(ctx, m, foot.sole_geom, f"feet.{side}.sole_geom")
            if m.geom_bodyid[g] != b:
                raise ctx.error(f"feet.{side}.sole_geom", f"geom {foot.sole_geom!r} is not in body {foot.body!r}")
            if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
                raise ctx.error(f"feet.{side}.sole_geom", f"geom {foot.sole_geom!r} is not a box")
            rot = _geom_rotation(m, g)
            hx, hy, hz = m.geom_size[g]
            sole_geoms.append(g)
            sole_pos.append(m.geom_pos[g] + rot @ np.array([0.0, 0.0, -hz]))
            sole_rot.append(rot)
            sole_half.append([hx, hy])
        else:
            rect = foot.sole
            if min(rect.half_extents) <= 0:
                raise ctx.error(f"feet.{side}.sole.half_extents", "must be positive")
            c, s = math.cos(rect.yaw), math.sin(rect.yaw)
            sole_geoms.append(-1)
            sole_pos.append(np.asarray(rect.center, dtype=np.float64))
            sole_rot.append(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))
            sole_half.append(list(rect.half_extents))
    return Soles(
        foot_bodies=(foot_bodies[0], foot_bodies[1]),
        sole_geoms=(sole_geoms[0], sole_geoms[1]),
        sole_pos=np.asarray(sole_pos),
        sole_rot=np.asarray(sole_rot),
        half_extents=np.asarray(sole_half, dtype=np.float64),
    )


def resolve_contacts(
    parsed: Parsed, m: mujoco.MjModel, floor: Floor, trunk: Trunk, soles: Soles
) -> tuple[mujoco.MjModel, Floor]:
    """Floor contact for the soles and the spec's ``contacts.bodies`` / ``contacts.geoms``.

    The sole geoms (all geoms of a foot body given a rectangle) and every
    listed geom get a floor ``<pair>`` in ``parsed.mjspec`` unless ``m``
    already collides them with the floor; pair parameters follow MuJoCo's
    mixing rules. An unnamed geom that needs a pair is named
    ``mjxfall_geom<id>``.

    Returns:
      The model (recompiled if pairs were added) and the floor in it.

    Raises:
      RobotSpecError: a foot body without geoms; a listed body or geom that
        is missing, outside the trunk, or (a body) without geoms.
    """
    spec, ctx, mspec = parsed.spec, parsed.ctx, parsed.mjspec
    feet_specs = [("left", spec.feet.left), ("right", spec.feet.right)]
    subtree = trunk.subtree
    want: list[tuple[int, str]] = []
    for (side, foot), b, g in zip(feet_specs, soles.foot_bodies, soles.sole_geoms):
        if g >= 0:
            want.append((g, f"feet.{side}.sole_geom"))
        else:
            body_geoms = [i for i in range(m.ngeom) if m.geom_bodyid[i] == b]
            if not body_geoms:
                raise ctx.error(f"feet.{side}.body", f"body {foot.body!r} has no geoms to touch the floor")
            want += [(i, f"feet.{side}.body") for i in body_geoms]
    for k, name in enumerate(spec.contacts.bodies):
        b = _body_id(ctx, m, name, f"contacts.bodies[{k}]")
        if b not in subtree:
            raise ctx.error(f"contacts.bodies[{k}]", f"body {name!r} is not part of the trunk {spec.trunk!r}")
        body_geoms = [i for i in range(m.ngeom) if m.geom_bodyid[i] == b]
        if not body_geoms:
            raise ctx.error(f"contacts.bodies[{k}]", f"body {name!r} has no geoms")
        want += [(i, f"contacts.bodies[{k}]") for i in body_geoms]
    for k, name in enumerate(spec.contacts.geoms):
        g = _geom_id(ctx, m, name, f"contacts.geoms[{k}]")
        if m.geom_bodyid[g] not in subtree:
            raise ctx.error(f"contacts.geoms[{k}]", f"geom {name!r} is not part of the trunk {spec.trunk!r}")
        want.append((g, f"contacts.geoms[{k}]"))
    added = set()
    for g, _field in want:
        if g in added or _collides_with(m, g, floor.geom):
            continue
        gname = mujoco.mj_id2name(m, _OBJ_GEOM, g)
        if not gname:  # unnamed geom: name it through its body so a pair can refer to it
            body = mspec.body(mujoco.mj_id2name(m, _OBJ_BODY, int(m.geom_bodyid[g])))
            local = [i for i in range(m.ngeom) if m.geom_bodyid[i] == m.geom_bodyid[g]].index(g)
            gname = f"mjxfall_geom{g}"
            body.geoms[local].name = gname
        pair = mspec.add_pair()
        pair.name = f"mjxfall_floor_{gname}"
        pair.geomname1 = floor.name
        pair.geomname2 = gname
        params = _mix_pair_params(m, floor.geom, g)
        pair.condim = params["condim"]
        pair.friction = params["friction"]
        pair.solref = params["solref"]
        pair.solimp = params["solimp"]
        pair.margin = params["margin"]
        pair.gap = params["gap"]
        added.add(g)
    if added:
        m = _compile(ctx, mspec)
        floor = dataclasses.replace(floor, geom=_name_id(m, _OBJ_GEOM, floor.name))
    return m, floor


def resolve_joints(parsed: Parsed, m: mujoco.MjModel, trunk: Trunk, soles: Soles) -> Joints:
    """The spec's ``legs`` and ``upper_body`` joints in model ``m``, in that order.

    Returns:
      The :class:`Joints`: left leg, right leg, upper body.

    Raises:
      RobotSpecError: legs of different lengths or shorter than 3 joints; a
        missing, repeated, non-hinge/slide or out-of-trunk joint; a leg joint
        off the chain from the trunk to its foot; a joint of the robot in
        neither list.
    """
    spec, ctx = parsed.spec, parsed.ctx
    subtree = trunk.subtree
    if len(spec.legs.left) != len(spec.legs.right):
        raise ctx.error(
            "legs.right", f"{len(spec.legs.right)} joints but legs.left has {len(spec.legs.left)}; both legs need the same count"
        )
    if len(spec.legs.left) < _MIN_LEG_JOINTS:
        raise ctx.error("legs.left", f"{len(spec.legs.left)} joints; a leg needs at least {_MIN_LEG_JOINTS}")
    groups = [("legs.left", spec.legs.left), ("legs.right", spec.legs.right), ("upper_body", spec.upper_body)]
    joint_names: list[str] = []
    joint_ids: list[int] = []
    seen: dict[str, str] = {}
    for gfield, names in groups:
        for k, name in enumerate(names):
            field = f"{gfield}[{k}]"
            j = _joint_id(ctx, m, name, field)
            if name in seen:
                raise ctx.error(field, f"joint {name!r} is already listed at {seen[name]}")
            seen[name] = field
            if int(m.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                raise ctx.error(field, f"joint {name!r} is not a hinge or slide joint")
            if int(m.jnt_bodyid[j]) not in subtree:
                raise ctx.error(field, f"joint {name!r} is not part of the trunk {spec.trunk!r}")
            joint_names.append(name)
            joint_ids.append(j)
    feet_bodies = [spec.feet.left.body, spec.feet.right.body]
    for side_i, (gfield, names) in enumerate(groups[:2]):
        chain = set(_ancestors(m, soles.foot_bodies[side_i])) - set(_ancestors(m, trunk.body))
        for k, name in enumerate(names):
            j = joint_ids[joint_names.index(name)]
            if int(m.jnt_bodyid[j]) not in chain:
                raise ctx.error(
                    f"{gfield}[{k}]",
                    f"joint {name!r} is not on the chain from {spec.trunk!r} to {feet_bodies[side_i]!r}",
                )
    for j in range(m.njnt):
        if j == trunk.root_joint or j in joint_ids or int(m.jnt_bodyid[j]) not in subtree:
            continue
        jname = mujoco.mj_id2name(m, _OBJ_JOINT, j) or f"#{j}"
        raise ctx.error("upper_body", f"joint {jname!r} of the robot is in neither legs nor upper_body")
    n = len(joint_ids)
    ids = np.asarray(joint_ids, dtype=np.int32)
    n_leg = len(spec.legs.left)
    joint_range = np.where(m.jnt_limited[ids][:, None].astype(bool), m.jnt_range[ids], np.array([-np.inf, np.inf]))
    return Joints(
        names=tuple(joint_names),
        fields=seen,
        ids=ids,
        qpos_adr=m.jnt_qposadr[ids].astype(np.int32),
        dof_adr=m.jnt_dofadr[ids].astype(np.int32),
        left_leg=np.arange(0, n_leg, dtype=np.int32),
        right_leg=np.arange(n_leg, 2 * n_leg, dtype=np.int32),
        upper_body=np.arange(2 * n_leg, n, dtype=np.int32),
        joint_range=joint_range,
    )


def resolve_actuators(parsed: Parsed, m: mujoco.MjModel, joints: Joints) -> Actuators:
    """The one plain torque motor of each controlled joint.

    Returns:
      The :class:`Actuators`, in joint order.

    Raises:
      RobotSpecError: an actuator that drives no controlled joint, a joint
        with no or several actuators, an actuator that is not a plain motor
        (fixed gain, no bias, no dynamics), zero gear or gain.
    """
    ctx = parsed.ctx
    joint_ids = [int(j) for j in joints.ids]
    seen = joints.fields
    act_of: dict[int, int] = {}
    for a in range(m.nu):
        aname = mujoco.mj_id2name(m, _OBJ_ACTUATOR, a) or f"#{a}"
        if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT or int(m.actuator_trnid[a, 0]) not in joint_ids:
            raise ctx.error("upper_body", f"actuator {aname!r} of {ctx.model} drives no joint of legs or upper_body")
        j = int(m.actuator_trnid[a, 0])
        jname = mujoco.mj_id2name(m, _OBJ_JOINT, j)
        if j in act_of:
            raise ctx.error(seen[jname], f"joint {jname!r} has more than one actuator")
        plain = (
            m.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
            and m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
            and m.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
        )
        if not plain:
            raise ctx.error(
                seen[jname], f"actuator {aname!r} of joint {jname!r} is not a plain torque motor (the PD lives in the controller)"
            )
        act_of[j] = a
    for name, j in zip(joints.names, joint_ids):
        if j not in act_of:
            raise ctx.error(seen[name], f"joint {name!r} has no actuator in {ctx.model}")
    actuator_ids = np.asarray([act_of[j] for j in joint_ids], dtype=np.int32)
    scale = m.actuator_gear[actuator_ids, 0] * m.actuator_gainprm[actuator_ids, 0]
    if np.any(np.abs(scale) < 1e-12):
        k = int(np.argmin(np.abs(scale)))
        raise ctx.error(seen[joints.names[k]], f"the actuator of joint {joints.names[k]!r} has zero gear or gain")
    return Actuators(ids=actuator_ids, scale=np.asarray(scale, dtype=np.float64))


def resolve_joint_tables(parsed: Parsed, m: mujoco.MjModel, joints: Joints, actuators: Actuators) -> JointTables:
    """The spec's ``nominal``, ``pd`` and ``limits`` tables over the controlled joints.

    Names and patterns resolve as the spec schema says; the torque limit is
    the spec's (at most the actuator's) or else the actuator's ctrlrange x
    gear x gain, capped by its forcerange x gear.

    Returns:
      The :class:`JointTables`, in joint order (``nominal`` only for the
      joints the spec sets).

    Raises:
      RobotSpecError: a key that names or matches no controlled joint, a
        missing gain or velocity limit, a negative gain, a non-positive
        velocity or torque limit, a torque above the actuator's, a ctrlrange
        without 0 inside, no torque limit at all.
    """
    spec, ctx = parsed.spec, parsed.ctx
    joint_names = list(joints.names)
    seen = joints.fields
    scale = actuators.scale
    all_joint_names = {mujoco.mj_id2name(m, _OBJ_JOINT, j) for j in range(m.njnt)}
    nominal_map = _per_joint(ctx, spec.nominal, "nominal", joint_names, all_joint_names, required=False)
    kp = _per_joint(ctx, spec.pd.kp, "pd.kp", joint_names, all_joint_names, required=True)
    kd = _per_joint(ctx, spec.pd.kd, "pd.kd", joint_names, all_joint_names, required=True)
    vel = _per_joint(ctx, spec.limits.velocity, "limits.velocity", joint_names, all_joint_names, required=True)
    tq = _per_joint(ctx, spec.limits.torque, "limits.torque", joint_names, all_joint_names, required=False)
    for field, table in (("pd.kp", kp), ("pd.kd", kd)):
        for name, v in table.items():
            if v < 0:
                raise ctx.error(field, f"joint {name!r}: negative gain {v}")
    for name, v in vel.items():
        if v <= 0:
            raise ctx.error("limits.velocity", f"joint {name!r}: {v} rad/s is not positive")

    torque_limit = np.empty(len(joint_names))
    for i, (name, a) in enumerate(zip(joint_names, actuators.ids)):
        cap = math.inf
        if m.actuator_ctrllimited[a]:
            lo, hi = m.actuator_ctrlrange[a]
            if not lo < 0 < hi:
                raise ctx.error(seen[name], f"the actuator of joint {name!r} has a ctrlrange [{lo}, {hi}] without 0 inside")
            cap = min(cap, min(-lo, hi) * abs(scale[i]))
        if m.actuator_forcelimited[a]:
            lo, hi = m.actuator_forcerange[a]
            cap = min(cap, min(-lo, hi) * abs(m.actuator_gear[a, 0]))
        if name in tq:
            if tq[name] <= 0:
                raise ctx.error("limits.torque", f"joint {name!r}: {tq[name]} N m is not positive")
            if tq[name] > cap * (1 + 1e-9):
                raise ctx.error("limits.torque", f"joint {name!r}: {tq[name]} N m exceeds the actuator's {cap:g} N m")
            cap = tq[name]
        if not math.isfinite(cap) or cap <= 0:
            raise ctx.error("limits.torque", f"joint {name!r}: no torque limit (give one here or a ctrlrange in the model)")
        torque_limit[i] = cap
    return JointTables(
        nominal=nominal_map,
        kp=np.asarray([kp[n_] for n_ in joint_names]),
        kd=np.asarray([kd[n_] for n_ in joint_names]),
        velocity_limit=np.asarray([vel[n_] for n_ in joint_names]),
        torque_limit=torque_limit,
    )


def check_planner(parsed: Parsed) -> None:
    """Check the spec's ``[planner]`` figures: all positive (``height`` if given).

    Raises:
      RobotSpecError: a figure that is not positive.
    """
    pl, ctx = parsed.spec.planner, parsed.ctx
    for field in ("leg_spread", "touchdown_height", "lift_time", "landing_time", "min_foot_gap"):
        if getattr(pl, field) is not None and getattr(pl, field) <= 0:
            raise ctx.error(f"planner.{field}", f"{getattr(pl, field)} is not positive")
    if pl.height is not None and pl.height <= 0:
        raise ctx.error("planner.height", f"{pl.height} is not positive")
    if pl.stance_sole_scale is not None:
        if len(pl.stance_sole_scale) != 2:
            raise ctx.error("planner.stance_sole_scale", f"needs 2 values [length, width] (got {len(pl.stance_sole_scale)})")
        for i, v in enumerate(pl.stance_sole_scale):
            if not 0 < v <= 1:
                raise ctx.error(f"planner.stance_sole_scale[{i}]", f"{v} is not in (0, 1]")
    if pl.lift_unload_time is not None and not 0 <= pl.lift_unload_time <= pl.lift_time:
        raise ctx.error("planner.lift_unload_time", f"{pl.lift_unload_time} s is not in [0, lift_time = {pl.lift_time}]")


def nominal_pose(
    parsed: Parsed,
    m: mujoco.MjModel,
    floor: Floor,
    trunk: Trunk,
    soles: Soles,
    joints: Joints,
    tables: JointTables,
) -> NominalPose:
    """The nominal qpos: the spec's joint angles (else qpos0), the trunk placed so
    that the soles rest on the floor and the CoM is above the world origin.

    Returns:
      The :class:`NominalPose` (qpos and an ``MjData`` at it after
      ``mj_forward``).

    Raises:
      RobotSpecError: an angle outside its joint range; a sole tilted more
        than 2 deg, soles more than 2 mm apart in height, or the left foot
        not left (+y) of the right one at the nominal pose.
    """
    ctx = parsed.ctx
    qpos = m.qpos0.copy()
    for i, name in enumerate(joints.names):
        if name in tables.nominal:
            v = tables.nominal[name]
            lo, hi = joints.joint_range[i]
            if not lo - 1e-9 <= v <= hi + 1e-9:
                raise ctx.error("nominal", f"joint {name!r}: {v} is outside its range [{lo:g}, {hi:g}]")
            qpos[joints.qpos_adr[i]] = v
    rq = int(m.jnt_qposadr[trunk.root_joint])
    data = mujoco.MjData(m)
    foot_b = np.asarray(soles.foot_bodies, dtype=np.int32)

    data.qpos[:] = qpos
    mujoco.mj_kinematics(m, data)
    rot_w = data.xmat[foot_b].reshape(2, 3, 3)
    centres = data.xpos[foot_b] + np.einsum("kij,kj->ki", rot_w, soles.sole_pos)
    axes = np.einsum("kij,kjl->kil", rot_w, soles.sole_rot)
    for k, side in enumerate(("left", "right")):
        tilt = math.acos(float(np.clip(axes[k][2, 2], -1.0, 1.0)))
        if tilt > _SOLE_TILT_TOL:
            raise ctx.error("nominal", f"the {side} sole is tilted {math.degrees(tilt):.1f} deg at the nominal pose")
    if abs(centres[0, 2] - centres[1, 2]) > _SOLE_HEIGHT_TOL:
        raise ctx.error(
            "nominal", f"the soles are {abs(centres[0, 2] - centres[1, 2]) * 1e3:.1f} mm apart in height at the nominal pose"
        )
    if centres[0, 1] <= centres[1, 1]:
        raise ctx.error("feet", "the left foot is not to the left (+y) of the right foot at the nominal pose")
    qpos[rq + 2] += floor.z - float(np.mean(centres[:, 2]))
    data.qpos[:] = qpos
    mujoco.mj_forward(m, data)
    qpos[rq : rq + 2] -= data.subtree_com[trunk.body][:2]
    data.qpos[:] = qpos
    mujoco.mj_forward(m, data)
    return NominalPose(qpos=qpos, data=data)


def geom_sets(m: mujoco.MjModel, floor: Floor, trunk: Trunk, soles: Soles) -> GeomSets:
    """The robot's geoms (the trunk's subtree), the foot bodies' geoms, and the
    robot geoms that collide with the floor in model ``m``. Raises nothing.
    """
    robot = np.asarray([g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in trunk.subtree], dtype=np.int32)
    foot = np.asarray([g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in soles.foot_bodies], dtype=np.int32)
    floor_contact = np.asarray([g for g in robot if _collides_with(m, int(g), floor.geom)], dtype=np.int32)
    return GeomSets(robot=robot, foot=foot, floor_contact=floor_contact)


#: Robot-derived defaults of the spec's [planner] figures (README, "The robot model").
LEG_SPREAD_PER_LEG_LENGTH = 0.9
TOUCHDOWN_PER_COM_HEIGHT = 0.5
FOOT_GAP_CLEARANCE = 0.01  # m beyond the wider sole's width


def _sole_centres(data: mujoco.MjData, soles: Soles) -> np.ndarray:
    """(2, 3) world sole centres at the pose of ``data``."""
    return np.stack([data.xpos[b] + data.xmat[b].reshape(3, 3) @ soles.sole_pos[k]
                     for k, b in enumerate(soles.foot_bodies)])


def leg_length(m: mujoco.MjModel, data: mujoco.MjData, soles: Soles) -> float:
    """The longer leg's length at the pose of ``data``, m: from the origin of the leg's first own
    body (the highest body above the foot that the other foot does not hang from: the thigh, at
    the hip) to its sole centre."""
    centres = _sole_centres(data, soles)
    chains = [_ancestors(m, int(b)) for b in soles.foot_bodies]
    lengths = []
    for k in range(2):
        own = [b for b in chains[k] if b not in chains[1 - k]]
        hip = own[-1] if own else int(soles.foot_bodies[k])
        lengths.append(float(np.linalg.norm(data.xpos[hip] - centres[k])))
    return max(lengths)


def planner_figures(
    parsed: Parsed, m: mujoco.MjModel, floor: Floor, trunk: Trunk, geoms: GeomSets, pose: NominalPose,
    soles: Optional[Soles] = None,
) -> PlannerFigures:
    """The spec's ``[planner]`` figures (checked by :func:`check_planner`), with
    ``height`` measured if not given: the top of the highest robot geom's
    bounding box above the floor at the nominal pose; and, where the spec
    leaves them out, ``leg_spread`` = 0.9 x the leg length (:func:`leg_length`,
    at the nominal pose), ``touchdown_height`` = half the nominal CoM height,
    ``min_foot_gap`` = the wider sole's width + 1 cm (these need ``soles``).

    Returns:
      The :class:`PlannerFigures`.

    Raises:
      RobotSpecError: ``touchdown_height`` not below the nominal CoM height.
    """
    pl, ctx = parsed.spec.planner, parsed.ctx
    data = pose.data
    if pl.height is not None:
        height = float(pl.height)
    else:
        tops = []
        for g in geoms.robot:
            rot = data.geom_xmat[g].reshape(3, 3)
            c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
            tops.append(data.geom_xpos[g][2] + (rot @ c)[2] + np.abs(rot[2]) @ h)
        height = float(max(tops)) - floor.z
    com_height = float(data.subtree_com[trunk.body][2] - floor.z)
    derived = {}
    for field in ("leg_spread", "min_foot_gap"):
        if getattr(pl, field) is None and soles is None:
            raise ctx.error(f"planner.{field}", "not given, and no soles to derive it from")
    if pl.leg_spread is None:
        derived["leg_spread"] = LEG_SPREAD_PER_LEG_LENGTH * leg_length(m, data, soles)
    if pl.min_foot_gap is None:
        derived["min_foot_gap"] = 2.0 * float(np.max(soles.half_extents[:, 1])) + FOOT_GAP_CLEARANCE
    touchdown = TOUCHDOWN_PER_COM_HEIGHT * com_height if pl.touchdown_height is None else float(pl.touchdown_height)
    if touchdown >= com_height:
        raise ctx.error("planner.touchdown_height", f"{touchdown:g} m is not below the nominal CoM height")
    leg_spread = derived.get("leg_spread", pl.leg_spread)
    min_gap = derived.get("min_foot_gap", pl.min_foot_gap)
    stance = 0.0
    if soles is not None:
        centres = _sole_centres(data, soles)
        stance = float(np.linalg.norm(centres[0, :2] - centres[1, :2]))
    if leg_spread <= stance:
        raise ctx.error("planner.leg_spread", f"{leg_spread:.3f} m is not wider than the nominal stance ({stance:.3f} m)")
    return PlannerFigures(
        leg_spread=float(leg_spread),
        touchdown_height=float(touchdown),
        height=height,
        lift_time=float(pl.lift_time),
        landing_time=float(pl.landing_time),
        min_foot_gap=float(min_gap),
        stance_sole_scale=(1.0, 1.0) if pl.stance_sole_scale is None else tuple(float(v) for v in pl.stance_sole_scale),
        lift_unload_time=None if pl.lift_unload_time is None else float(pl.lift_unload_time),
    )


# --------------------------------------------------------------------------
# The composition


def load_robot(model_path: Optional[PathLike], spec_path: PathLike) -> RobotModel:
    """Load an MJCF humanoid and its spec TOML and resolve them once.

    Args:
      model_path: the MJCF file; None to use the spec's ``model`` field. A
        ``pkg://package/relative/path`` string names a file inside an
        installed package.
      spec_path: the spec TOML (schema: :mod:`mjxfall.robot.spec`).

    Returns:
      The resolved :class:`RobotModel`.

    Raises:
      RobotSpecError: one line naming the file and the field (or name) that
        is wrong.
    """
    parsed = parse(model_path, spec_path)
    m, floor = resolve_floor(parsed)
    trunk = resolve_trunk(parsed, m)
    soles = resolve_soles(parsed, m, trunk)
    m, floor = resolve_contacts(parsed, m, floor, trunk, soles)
    joints = resolve_joints(parsed, m, trunk, soles)
    actuators = resolve_actuators(parsed, m, joints)
    tables = resolve_joint_tables(parsed, m, joints, actuators)
    check_planner(parsed)
    pose = nominal_pose(parsed, m, floor, trunk, soles, joints, tables)
    geoms = geom_sets(m, floor, trunk, soles)
    figures = planner_figures(parsed, m, floor, trunk, geoms, pose, soles)
    return RobotModel(
        name=parsed.spec.name,
        spec_path=parsed.spec_path,
        model_path=parsed.model_path,
        mj_model=m,
        trunk_body=trunk.body,
        root_qpos_adr=int(m.jnt_qposadr[trunk.root_joint]),
        root_dof_adr=int(m.jnt_dofadr[trunk.root_joint]),
        foot_bodies=np.asarray(soles.foot_bodies, dtype=np.int32),
        sole_geoms=np.asarray(soles.sole_geoms, dtype=np.int32),
        sole_pos=soles.sole_pos,
        sole_rot=soles.sole_rot,
        sole_half_extents=soles.half_extents,
        joint_names=joints.names,
        joint_ids=joints.ids,
        qpos_adr=joints.qpos_adr,
        dof_adr=joints.dof_adr,
        actuator_ids=actuators.ids,
        actuator_scale=actuators.scale,
        joint_range=joints.joint_range,
        left_leg=joints.left_leg,
        right_leg=joints.right_leg,
        leg_joints=np.concatenate([joints.left_leg, joints.right_leg]),
        upper_body=joints.upper_body,
        kp=tables.kp,
        kd=tables.kd,
        torque_limit=tables.torque_limit,
        velocity_limit=tables.velocity_limit,
        nominal_qpos=pose.qpos,
        floor_geom=int(floor.geom),
        floor_z=floor.z,
        foot_geoms=geoms.foot,
        floor_contact_geoms=geoms.floor_contact,
        robot_geoms=geoms.robot,
        leg_spread=figures.leg_spread,
        touchdown_height=figures.touchdown_height,
        height=figures.height,
        lift_time=figures.lift_time,
        landing_time=figures.landing_time,
        min_foot_gap=figures.min_foot_gap,
        stance_sole_scale=figures.stance_sole_scale,
        lift_unload_time=figures.lift_unload_time,
    )
