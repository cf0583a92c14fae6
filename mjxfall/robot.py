"""Robot layer: an MJCF humanoid plus its spec file, resolved once.

``load_robot(model_path, spec_path)`` reads a spec TOML that *names* the parts
of a humanoid (trunk, feet and soles, leg and upper-body joints, gains,
limits, nominal pose, planner figures), loads the MJCF with ``mujoco.MjSpec``
(adding a floor and floor contact pairs where the spec asks), resolves every
name to indices once and returns a frozen :class:`RobotModel`. Any MJCF
humanoid with such a spec works without code changes (DESIGN 4). Bad input
raises :class:`RobotSpecError` with a one-line message naming the file and
the field, e.g. ``models/x.toml: legs.left[2]: no joint named 'l_hip_pitchX'
in models/x.xml``.

Spec schema (TOML; units m, s, rad, rad/s, N m)::

    name = "asimo_like"          # str
    model = "asimo_like.xml"     # str, optional: MJCF path relative to the spec
                                 # file, absolute, or "pkg://package/rel/path"
                                 # (a file inside an installed package); the
                                 # model_path argument of load_robot wins
    trunk = "pelvis"             # body with the robot's free joint
    upper_body = ["torso_yaw", ...]   # torso and arm joints (may be empty)

    [feet.left]                  # and [feet.right]
    body = "l_foot"              # foot body
    sole_geom = "l_sole"         # a box geom of the foot body: the sole is its
                                 # bottom face (x-y half sizes), or instead:
    # sole = { center = [x, y, z], half_extents = [hx, hy], yaw = 0.0 }
    #                            # a rectangle in the foot body frame, z = the
    #                            # sole plane (the lowest point of the foot)

    [legs]                       # per leg, hip to ankle; the planner's order is
    left = [...]                 # hip yaw, hip roll, hip pitch, knee, ankle
    right = [...]                # pitch, ankle roll; any n >= 3 per side, the
                                 # same n on both sides (J_RL is then 3 x 2n)

    [nominal]                    # joint -> angle (rad); unlisted: qpos0
    [pd.kp]  [pd.kd]             # joint -> gain, every leg and upper-body joint
    [limits.velocity]            # joint -> rad/s, every leg and upper-body joint
    [limits.torque]              # optional joint -> N m; default (and ceiling):
                                 # the actuator's ctrlrange x gear / forcerange

    [planner]
    leg_spread = 0.6             # m, maximum distance between sole centres
    touchdown_height = 0.35      # m, CoM height counted as landed
    lift_time = 0.15             # s
    landing_time = 0.15          # s
    min_foot_gap = 0.16          # m
    height = 1.3                 # m, optional: default measured from the model

    [contacts]                   # optional table
    floor = "floor"              # floor plane geom; left out: a plane named
                                 # "floor" is added at z = 0
    bodies = [...]               # bodies whose geoms must collide with the floor
    geoms = [...]                # single geoms that must collide with the floor

Per-joint tables take joint names or shell-style patterns (``"*_knee"``); an
exact name beats a pattern, among patterns the last match wins, and a key that
matches no joint is an error. The sole geoms (or, for explicit rectangles, all
geoms of the foot bodies) always get floor contact. Floor pairs are added only
where the model does not already collide the geom with the floor (an explicit
``<pair>`` or matching contype/conaffinity); their parameters follow MuJoCo's
geom mixing rules (priority, else maximum friction and condim,
solmix-weighted solref/solimp).

Conventions the model must follow: z up; the robot faces +x and its left is
+y at the root's reference orientation; every leg and upper-body joint is a
hinge or slide joint driven by exactly one plain ``<motor>`` (gain fixed, no
bias, no dynamics: the PD lives in the controller), and every actuator drives
one of them.

The nominal pose puts both soles flat on the floor and the CoM ground
projection at the world origin, so the planner's ground frame (origin at the
CoM projection at rest, x forward, y left) is the world frame at the nominal
pose.
"""

from __future__ import annotations

import dataclasses
import difflib
import fnmatch
import importlib.util
import math
import pathlib
import tomllib
from typing import Annotated, Any, Optional, Union

import jax.numpy as jnp
import mujoco
import numpy as np
import pydantic
from pydantic import BaseModel, ConfigDict, Field

from mjxfall.kernels.robot_params import RobotParams

PathLike = Union[str, "pathlib.Path"]

#: The models shipped with the repository (``models/`` next to the package).
MODELS_DIR = pathlib.Path(__file__).resolve().parent.parent / "models"

# Leg joint order, per leg: hip yaw, hip roll, hip pitch, knee, ankle pitch, ankle roll.
_LEG_LENGTH = 0.60  # m, hip to sole
_SHANK_LENGTH = 0.30  # m, knee to sole

_SOLE_HEIGHT_TOL = 2e-3  # m, largest height difference of the two soles at rest
_SOLE_TILT_TOL = math.radians(2.0)  # rad, largest sole tilt at the nominal pose
_MIN_LEG_JOINTS = 3


def _default_foot_jacobian() -> np.ndarray:
    """J_RL (3, 12) of the right-minus-left sole centre at a slightly bent stance.

    Columns 0-5 are the left leg, 6-11 the right leg. A hip pitch swings the
    sole forward by about the leg length per radian, the knee by the shank
    length, a hip roll sideways by the leg length; the hip yaw moves the sole
    centre little. The left block is the mirror image of the right one
    (y flipped, roll and yaw joints flipped, and a minus sign because the
    left foot enters p_R - p_L negatively), so that mirrored steps take
    equally long, as they do for the MJCF model.
    """
    right = np.zeros((3, 6))
    right[:, 0] = [0.0, 0.02, 0.0]  # hip yaw
    right[:, 1] = [0.0, _LEG_LENGTH, 0.0]  # hip roll
    right[:, 2] = [_LEG_LENGTH, 0.0, 0.02]  # hip pitch
    right[:, 3] = [_SHANK_LENGTH, 0.0, -0.07]  # knee
    right[:, 4] = [0.10, 0.0, 0.02]  # ankle pitch
    right[:, 5] = [0.0, 0.10, 0.0]  # ankle roll
    mirror_y = np.diag([1.0, -1.0, 1.0])
    flip_roll_yaw = np.diag([-1.0, -1.0, 1.0, 1.0, 1.0, -1.0])
    left = -mirror_y @ right @ flip_roll_yaw
    return np.concatenate([left, right], axis=1)


def asimo_like_params() -> RobotParams:
    """Hand-written planner parameters of an ASIMO-like robot (1.3 m, 50 kg).

    Figures follow ../shared/NOTES.md: CoM 0.65 m up, soles 0.22 x 0.15 m,
    feet 0.18 m apart, touchdown when the CoM is below 0.35 m.
    """
    f32 = lambda x: jnp.asarray(x, dtype=jnp.float32)  # noqa: E731
    return RobotParams(
        mass=f32(50.0),
        com_height=f32(0.65),
        height=f32(1.30),
        leg_spread=f32(0.60),
        touchdown_height=f32(0.35),
        sole_half_extents=f32([[0.11, 0.075], [0.11, 0.075]]),
        foot_positions=f32([[0.0, 0.09], [0.0, -0.09]]),
        foot_yaws=f32([0.0, 0.0]),
        foot_jacobian=f32(_default_foot_jacobian()),
        leg_velocity_limits=f32(np.full(12, 5.0)),
        lift_time=f32(0.15),
        landing_time=f32(0.15),
        min_foot_gap=f32(0.16),
    )


# --------------------------------------------------------------------------
# Errors


class RobotSpecError(ValueError):
    """Bad robot model or spec: a one-line message naming the file and field."""


def _display(path: PathLike) -> str:
    """A path as the user would recognise it: relative to the cwd if inside."""
    p = pathlib.Path(path)
    try:
        return str(p.resolve().relative_to(pathlib.Path.cwd().resolve()))
    except ValueError:
        return str(p)


def _loc(parts: tuple[Any, ...]) -> str:
    """('legs', 'left', 2) -> 'legs.left[2]'."""
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            key = str(part)
            if not key.replace("_", "").isalnum():
                key = repr(key)
            out += f".{key}" if out else key
    return out or "(top level)"


# --------------------------------------------------------------------------
# Spec schema (validated with pydantic in strict mode: no silent coercion)


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)


class _SoleRect(_Strict):
    center: Annotated[list[float], Field(min_length=3, max_length=3)]
    half_extents: Annotated[list[float], Field(min_length=2, max_length=2)]
    yaw: float = 0.0


class _Foot(_Strict):
    body: str
    sole_geom: Optional[str] = None
    sole: Optional[_SoleRect] = None


class _Feet(_Strict):
    left: _Foot
    right: _Foot


class _Legs(_Strict):
    left: list[str]
    right: list[str]


class _Pd(_Strict):
    kp: dict[str, float]
    kd: dict[str, float]


class _Limits(_Strict):
    velocity: dict[str, float]
    torque: dict[str, float] = {}


class _Planner(_Strict):
    leg_spread: float
    touchdown_height: float
    lift_time: float
    landing_time: float
    min_foot_gap: float
    height: Optional[float] = None


class _Contacts(_Strict):
    floor: Optional[str] = None
    bodies: list[str] = []
    geoms: list[str] = []


class _Spec(_Strict):
    name: str
    model: Optional[str] = None
    trunk: str
    upper_body: list[str]
    feet: _Feet
    legs: _Legs
    nominal: dict[str, float] = {}
    pd: _Pd
    limits: _Limits
    planner: _Planner
    contacts: _Contacts = _Contacts()


def _model_at(loc: tuple[Any, ...]) -> Optional[type[BaseModel]]:
    """The schema class that holds the field at ``loc`` (for suggestions)."""
    cls: Any = _Spec
    for part in loc[:-1]:
        field = cls.model_fields.get(part) if isinstance(part, str) else None
        if field is None:
            return None
        ann = field.annotation
        candidates = [ann, *getattr(ann, "__args__", ())]
        nxt = [c for c in candidates if isinstance(c, type) and issubclass(c, BaseModel)]
        if not nxt:
            return None
        cls = nxt[0]
    return cls


def _describe_pydantic_error(err: dict[str, Any]) -> str:
    loc = _loc(tuple(err["loc"]))
    kind = err["type"]
    if kind == "missing":
        return f"{loc}: missing field"
    if kind == "extra_forbidden":
        cls = _model_at(tuple(err["loc"]))
        hint = ""
        if cls is not None and isinstance(err["loc"][-1], str):
            close = difflib.get_close_matches(err["loc"][-1], list(cls.model_fields), n=1)
            if close:
                hint = f" (did you mean {close[0]!r}?)"
        return f"{loc}: unknown field{hint}"
    value = err.get("input")
    shown = repr(value)
    if len(shown) > 40:
        shown = shown[:37] + "..."
    msg = err["msg"][0].lower() + err["msg"][1:]
    return f"{loc}: {msg} (got {type(value).__name__} {shown})"


def _read_spec(spec_path: pathlib.Path) -> _Spec:
    where = _display(spec_path)
    if not spec_path.is_file():
        raise RobotSpecError(f"{where}: no such spec file")
    try:
        with spec_path.open("rb") as f:
            raw = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise RobotSpecError(f"{where}: not valid TOML: {e}") from None
    try:
        return _Spec.model_validate(raw)
    except pydantic.ValidationError as e:
        # A misspelt key shows up as an unknown field plus a missing one: name the typo first.
        errors = sorted(e.errors(), key=lambda err: err["type"] != "extra_forbidden")
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise RobotSpecError(f"{where}: {_describe_pydantic_error(errors[0])}{more}") from None


def _resolve_model_path(text: str, spec_path: Optional[pathlib.Path]) -> pathlib.Path:
    """A model path from a spec or an argument; ``pkg://pkg.mod/rel`` is a package file."""
    if text.startswith("pkg://"):
        rest = text[len("pkg://") :]
        package, _, rel = rest.partition("/")
        if not package or not rel:
            raise ValueError(f"{text!r} is not of the form pkg://package/relative/path")
        try:
            found = importlib.util.find_spec(package)
        except (ImportError, ValueError):
            found = None
        if found is None or not found.submodule_search_locations:
            raise ValueError(f"{text!r}: no installed package {package!r}")
        for base in found.submodule_search_locations:
            candidate = pathlib.Path(base) / rel
            if candidate.exists():
                return candidate
        return pathlib.Path(list(found.submodule_search_locations)[0]) / rel
    path = pathlib.Path(text).expanduser()
    if not path.is_absolute() and spec_path is not None:
        path = spec_path.parent / path
    return path


# --------------------------------------------------------------------------
# The resolved robot


@dataclasses.dataclass(frozen=True, eq=False)
class RobotModel:
    """An MJCF humanoid with its spec, every name resolved to indices.

    Joint order: the *controlled joints* are the left leg, the right leg, then
    the upper body, as listed in the spec; every per-joint array below
    (``qpos_adr``, ``kp``, ``torque_limit``, ...) is in this order, and
    ``leg_joints``, ``left_leg``, ``right_leg``, ``upper_body`` index into it.
    Feet and soles are ordered [left, right]. Index arrays are numpy int32;
    the sole geometry is in the foot body frames.

    Attributes:
      name: the spec's name.
      spec_path, model_path: the files it came from.
      mj_model: the compiled MuJoCo model (with any floor and floor pairs the
        spec asked for).
      trunk_body: body id of the free-floating trunk.
      root_qpos_adr, root_dof_adr: qpos (7) and qvel (6) addresses of its free
        joint.
      foot_bodies: (2,) body ids.
      sole_geoms: (2,) the sole box geoms, -1 where the spec gave a rectangle.
      sole_pos: (2, 3) sole centre in the foot body frame (on the sole plane).
      sole_rot: (2, 3, 3) sole frame axes (columns) in the foot body frame.
      sole_half_extents: (2, 2) half length (x) and half width (y), m.
      joint_names: (n,) names of the controlled joints.
      joint_ids, qpos_adr, dof_adr: (n,) MuJoCo joint ids and addresses.
      actuator_ids: (n,) the motor of each joint.
      actuator_scale: (n,) joint torque per unit ctrl (gear x gain).
      joint_range: (n, 2) joint limits, rad (-inf, inf where unlimited).
      left_leg, right_leg, leg_joints, upper_body: positions in joint order.
      kp, kd: (n,) PD gains.
      torque_limit: (n,) N m.
      velocity_limit: (n,) rad/s.
      nominal_qpos: (nq,) the nominal pose, soles on the floor, CoM above the
        origin.
      floor_geom: geom id of the floor plane.
      floor_z: height of the floor, m.
      foot_geoms: geom ids of the foot bodies.
      floor_contact_geoms: robot geoms that collide with the floor.
      robot_geoms: all geoms of the trunk's subtree.
      leg_spread, touchdown_height, height, lift_time, landing_time,
        min_foot_gap: planner figures (m, s).
    """

    name: str
    spec_path: pathlib.Path
    model_path: pathlib.Path
    mj_model: mujoco.MjModel
    trunk_body: int
    root_qpos_adr: int
    root_dof_adr: int
    foot_bodies: np.ndarray
    sole_geoms: np.ndarray
    sole_pos: np.ndarray
    sole_rot: np.ndarray
    sole_half_extents: np.ndarray
    joint_names: tuple[str, ...]
    joint_ids: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuator_ids: np.ndarray
    actuator_scale: np.ndarray
    joint_range: np.ndarray
    left_leg: np.ndarray
    right_leg: np.ndarray
    leg_joints: np.ndarray
    upper_body: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    torque_limit: np.ndarray
    velocity_limit: np.ndarray
    nominal_qpos: np.ndarray
    floor_geom: int
    floor_z: float
    foot_geoms: np.ndarray
    floor_contact_geoms: np.ndarray
    robot_geoms: np.ndarray
    leg_spread: float
    touchdown_height: float
    height: float
    lift_time: float
    landing_time: float
    min_foot_gap: float

    # ---- sizes and views
    @property
    def n_joints(self) -> int:
        """Number of controlled joints (legs + upper body)."""
        return len(self.joint_names)

    @property
    def n_leg(self) -> int:
        """Joints per leg."""
        return len(self.left_leg)

    @property
    def nominal_joints(self) -> np.ndarray:
        """(n,) nominal angles of the controlled joints."""
        return self.nominal_qpos[self.qpos_adr]

    def joint_positions(self, qpos):
        """Controlled-joint angles (..., n) from a qpos (..., nq); numpy or JAX."""
        return qpos[..., self.qpos_adr]

    def joint_velocities(self, qvel):
        """Controlled-joint speeds (..., n) from a qvel (..., nv); numpy or JAX."""
        return qvel[..., self.dof_adr]

    # ---- geometry at a given MjData
    def sole_frames(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """World sole centres (2, 3) and sole axes (2, 3, 3) of ``data`` (after kinematics)."""
        rot_w = data.xmat[self.foot_bodies].reshape(2, 3, 3)
        centres = data.xpos[self.foot_bodies] + np.einsum("kij,kj->ki", rot_w, self.sole_pos)
        axes = np.einsum("kij,kjl->kil", rot_w, self.sole_rot)
        return centres, axes

    def foot_jacobian(self, data: mujoco.MjData) -> np.ndarray:
        """J_RL (3, 2n) = d(p_right_sole - p_left_sole)/d(q_legs) at ``data``.

        Columns: the leg joints in spec order (left leg, then right leg).
        ``data`` needs kinematics and ``mj_comPos`` (e.g. after ``mj_forward``).
        """
        m = self.mj_model
        centres, _ = self.sole_frames(data)
        jacs = []
        for k in range(2):
            jacp = np.zeros((3, m.nv))
            mujoco.mj_jac(m, data, jacp, None, centres[k], int(self.foot_bodies[k]))
            jacs.append(jacp)
        cols = self.dof_adr[self.leg_joints]
        return jacs[1][:, cols] - jacs[0][:, cols]

    def planner_params(self) -> RobotParams:
        """The planner's robot parameters at the nominal pose (float32 JAX arrays)."""
        m = self.mj_model
        data = nominal_data(self)
        com = data.subtree_com[self.trunk_body]
        centres, axes = self.sole_frames(data)
        yaws = np.arctan2(axes[:, 1, 0], axes[:, 0, 0])
        f32 = lambda x: jnp.asarray(np.asarray(x, dtype=np.float64), dtype=jnp.float32)  # noqa: E731
        return RobotParams(
            mass=f32(m.body_subtreemass[self.trunk_body]),
            com_height=f32(com[2] - self.floor_z),
            height=f32(self.height),
            leg_spread=f32(self.leg_spread),
            touchdown_height=f32(self.touchdown_height),
            sole_half_extents=f32(self.sole_half_extents),
            foot_positions=f32(centres[:, :2] - com[None, :2]),
            foot_yaws=f32(yaws),
            foot_jacobian=f32(self.foot_jacobian(data)),
            leg_velocity_limits=f32(self.velocity_limit[self.leg_joints]),
            lift_time=f32(self.lift_time),
            landing_time=f32(self.landing_time),
            min_foot_gap=f32(self.min_foot_gap),
        )


def nominal_data(robot: RobotModel) -> mujoco.MjData:
    """A fresh ``MjData`` at the robot's nominal pose, at rest, after ``mj_forward``."""
    data = mujoco.MjData(robot.mj_model)
    data.qpos[:] = robot.nominal_qpos
    mujoco.mj_forward(robot.mj_model, data)
    return data


# --------------------------------------------------------------------------
# Loading


_OBJ_BODY = mujoco.mjtObj.mjOBJ_BODY
_OBJ_JOINT = mujoco.mjtObj.mjOBJ_JOINT
_OBJ_GEOM = mujoco.mjtObj.mjOBJ_GEOM
_OBJ_ACTUATOR = mujoco.mjtObj.mjOBJ_ACTUATOR


class _Ctx:
    """Error helper: knows the spec and model files for messages."""

    def __init__(self, spec_path: pathlib.Path, model_path: Optional[pathlib.Path]):
        self.spec = _display(spec_path)
        self.model = _display(model_path) if model_path is not None else "?"

    def error(self, field: str, msg: str) -> RobotSpecError:
        return RobotSpecError(f"{self.spec}: {field}: {msg}")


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


def load_robot(model_path: Optional[PathLike], spec_path: PathLike) -> RobotModel:
    """Load an MJCF humanoid and its spec TOML and resolve them once.

    Args:
      model_path: the MJCF file; None to use the spec's ``model`` field. A
        ``pkg://package/relative/path`` string names a file inside an
        installed package.
      spec_path: the spec TOML (schema in this module's docstring).

    Returns:
      The resolved :class:`RobotModel`.

    Raises:
      RobotSpecError: one line naming the file and the field (or name) that
        is wrong.
    """
    spec_path = pathlib.Path(spec_path)
    spec = _read_spec(spec_path)
    ctx = _Ctx(spec_path, None)

    # ---- the MJCF file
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

    # ---- floor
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
    floor_z = float(m.geom_pos[floor][2])

    # ---- trunk, feet, soles (names)
    trunk = _body_id(ctx, m, spec.trunk, "trunk")
    jadr, jnum = int(m.body_jntadr[trunk]), int(m.body_jntnum[trunk])
    if jnum != 1 or m.jnt_type[jadr] != mujoco.mjtJoint.mjJNT_FREE:
        raise ctx.error("trunk", f"body {spec.trunk!r} has no free joint (the trunk must be free-floating)")
    if m.body_parentid[trunk] != 0:
        raise ctx.error("trunk", f"body {spec.trunk!r} is not a child of the world body")
    root_joint = jadr
    subtree = _subtree_bodies(m, trunk)

    feet_specs = [("left", spec.feet.left), ("right", spec.feet.right)]
    foot_bodies = []
    for side, foot in feet_specs:
        b = _body_id(ctx, m, foot.body, f"feet.{side}.body")
        if b not in subtree:
            raise ctx.error(f"feet.{side}.body", f"body {foot.body!r} is not part of the trunk {spec.trunk!r}")
        foot_bodies.append(b)
    if foot_bodies[0] == foot_bodies[1]:
        raise ctx.error("feet.right.body", "the same body as feet.left.body")

    sole_geoms, sole_pos, sole_rot, sole_half = [], [], [], []
    for (side, foot), b in zip(feet_specs, foot_bodies):
        if (foot.sole_geom is None) == (foot.sole is None):
            raise ctx.error(f"feet.{side}", "give exactly one of sole_geom and sole")
        if foot.sole_geom is not None:
            g = _geom_id(ctx, m, foot.sole_geom, f"feet.{side}.sole_geom")
            if m.geom_bodyid[g] != b:
                raise ctx.error(f"feet.{side}.sole_geom", f"geom {foot.sole_geom!r} is not in body {foot.body!r}")
            if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
                raise ctx.error(f"feet.{side}.sole_geom", f"geom {foot.sole_geom!r} is not a box")
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, m.geom_quat[g])
            rot = rot.reshape(3, 3)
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

    # ---- floor contacts: soles or foot geoms always, plus what the spec lists
    want: list[tuple[int, str]] = []
    for (side, foot), b, g in zip(feet_specs, foot_bodies, sole_geoms):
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
        if g in added or _collides_with(m, g, floor):
            continue
        gname = mujoco.mj_id2name(m, _OBJ_GEOM, g)
        if not gname:  # unnamed geom: name it through its body so a pair can refer to it
            body = mspec.body(mujoco.mj_id2name(m, _OBJ_BODY, int(m.geom_bodyid[g])))
            local = [i for i in range(m.ngeom) if m.geom_bodyid[i] == m.geom_bodyid[g]].index(g)
            gname = f"mjxfall_geom{g}"
            body.geoms[local].name = gname
        pair = mspec.add_pair()
        pair.name = f"mjxfall_floor_{gname}"
        pair.geomname1 = floor_name
        pair.geomname2 = gname
        params = _mix_pair_params(m, floor, g)
        pair.condim = params["condim"]
        pair.friction = params["friction"]
        pair.solref = params["solref"]
        pair.solimp = params["solimp"]
        pair.margin = params["margin"]
        pair.gap = params["gap"]
        added.add(g)
    if added:
        m = _compile(ctx, mspec)
        floor = _name_id(m, _OBJ_GEOM, floor_name)

    # ---- joints
    all_joint_names = {mujoco.mj_id2name(m, _OBJ_JOINT, j) for j in range(m.njnt)}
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
    for side_i, (gfield, names) in enumerate(groups[:2]):
        chain = set(_ancestors(m, foot_bodies[side_i])) - set(_ancestors(m, trunk))
        for k, name in enumerate(names):
            j = joint_ids[joint_names.index(name)]
            if int(m.jnt_bodyid[j]) not in chain:
                raise ctx.error(
                    f"{gfield}[{k}]",
                    f"joint {name!r} is not on the chain from {spec.trunk!r} to {feet_specs[side_i][1].body!r}",
                )
    for j in range(m.njnt):
        if j == root_joint or j in joint_ids or int(m.jnt_bodyid[j]) not in subtree:
            continue
        jname = mujoco.mj_id2name(m, _OBJ_JOINT, j) or f"#{j}"
        raise ctx.error("upper_body", f"joint {jname!r} of the robot is in neither legs nor upper_body")
    n = len(joint_ids)
    joint_ids_a = np.asarray(joint_ids, dtype=np.int32)
    qpos_adr = m.jnt_qposadr[joint_ids_a].astype(np.int32)
    dof_adr = m.jnt_dofadr[joint_ids_a].astype(np.int32)
    n_leg = len(spec.legs.left)
    left_leg = np.arange(0, n_leg, dtype=np.int32)
    right_leg = np.arange(n_leg, 2 * n_leg, dtype=np.int32)
    upper = np.arange(2 * n_leg, n, dtype=np.int32)

    # ---- actuators: exactly one plain motor per controlled joint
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
    for name, j in zip(joint_names, joint_ids):
        if j not in act_of:
            raise ctx.error(seen[name], f"joint {name!r} has no actuator in {ctx.model}")
    actuator_ids = np.asarray([act_of[j] for j in joint_ids], dtype=np.int32)
    scale = m.actuator_gear[actuator_ids, 0] * m.actuator_gainprm[actuator_ids, 0]
    if np.any(np.abs(scale) < 1e-12):
        k = int(np.argmin(np.abs(scale)))
        raise ctx.error(seen[joint_names[k]], f"the actuator of joint {joint_names[k]!r} has zero gear or gain")

    # ---- per-joint tables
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

    torque_limit = np.empty(n)
    for i, (name, a) in enumerate(zip(joint_names, actuator_ids)):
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

    joint_range = np.where(
        m.jnt_limited[joint_ids_a][:, None].astype(bool), m.jnt_range[joint_ids_a], np.array([-np.inf, np.inf])
    )

    # ---- planner figures
    pl = spec.planner
    for field in ("leg_spread", "touchdown_height", "lift_time", "landing_time", "min_foot_gap"):
        if getattr(pl, field) <= 0:
            raise ctx.error(f"planner.{field}", f"{getattr(pl, field)} is not positive")
    if pl.height is not None and pl.height <= 0:
        raise ctx.error("planner.height", f"{pl.height} is not positive")

    # ---- nominal pose: joints, then trunk placed on the floor
    qpos = m.qpos0.copy()
    for i, name in enumerate(joint_names):
        if name in nominal_map:
            v = nominal_map[name]
            lo, hi = joint_range[i]
            if not lo - 1e-9 <= v <= hi + 1e-9:
                raise ctx.error("nominal", f"joint {name!r}: {v} is outside its range [{lo:g}, {hi:g}]")
            qpos[qpos_adr[i]] = v
    rq = int(m.jnt_qposadr[root_joint])
    data = mujoco.MjData(m)
    foot_b = np.asarray(foot_bodies, dtype=np.int32)
    sole_pos_a = np.asarray(sole_pos)
    sole_rot_a = np.asarray(sole_rot)

    def soles(d):
        rot_w = d.xmat[foot_b].reshape(2, 3, 3)
        centres = d.xpos[foot_b] + np.einsum("kij,kj->ki", rot_w, sole_pos_a)
        return centres, np.einsum("kij,kjl->kil", rot_w, sole_rot_a)

    data.qpos[:] = qpos
    mujoco.mj_kinematics(m, data)
    centres, axes = soles(data)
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
    qpos[rq + 2] += floor_z - float(np.mean(centres[:, 2]))
    data.qpos[:] = qpos
    mujoco.mj_forward(m, data)
    qpos[rq : rq + 2] -= data.subtree_com[trunk][:2]
    data.qpos[:] = qpos
    mujoco.mj_forward(m, data)

    # ---- geom sets and height
    robot_geoms = np.asarray([g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in subtree], dtype=np.int32)
    foot_geoms = np.asarray([g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in foot_bodies], dtype=np.int32)
    floor_contact = np.asarray([g for g in robot_geoms if _collides_with(m, int(g), floor)], dtype=np.int32)
    if pl.height is not None:
        height = float(pl.height)
    else:
        tops = []
        for g in robot_geoms:
            rot = data.geom_xmat[g].reshape(3, 3)
            c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
            tops.append(data.geom_xpos[g][2] + (rot @ c)[2] + np.abs(rot[2]) @ h)
        height = float(max(tops)) - floor_z
    if pl.touchdown_height >= data.subtree_com[trunk][2] - floor_z:
        raise ctx.error("planner.touchdown_height", f"{pl.touchdown_height} m is not below the nominal CoM height")

    return RobotModel(
        name=spec.name,
        spec_path=spec_path,
        model_path=mpath,
        mj_model=m,
        trunk_body=trunk,
        root_qpos_adr=rq,
        root_dof_adr=int(m.jnt_dofadr[root_joint]),
        foot_bodies=foot_b,
        sole_geoms=np.asarray(sole_geoms, dtype=np.int32),
        sole_pos=sole_pos_a,
        sole_rot=sole_rot_a,
        sole_half_extents=np.asarray(sole_half, dtype=np.float64),
        joint_names=tuple(joint_names),
        joint_ids=joint_ids_a,
        qpos_adr=qpos_adr,
        dof_adr=dof_adr,
        actuator_ids=actuator_ids,
        actuator_scale=np.asarray(scale, dtype=np.float64),
        joint_range=joint_range,
        left_leg=left_leg,
        right_leg=right_leg,
        leg_joints=np.concatenate([left_leg, right_leg]),
        upper_body=upper,
        kp=np.asarray([kp[n_] for n_ in joint_names]),
        kd=np.asarray([kd[n_] for n_ in joint_names]),
        torque_limit=torque_limit,
        velocity_limit=np.asarray([vel[n_] for n_ in joint_names]),
        nominal_qpos=qpos,
        floor_geom=int(floor),
        floor_z=floor_z,
        foot_geoms=foot_geoms,
        floor_contact_geoms=floor_contact,
        robot_geoms=robot_geoms,
        leg_spread=float(pl.leg_spread),
        touchdown_height=float(pl.touchdown_height),
        height=height,
        lift_time=float(pl.lift_time),
        landing_time=float(pl.landing_time),
        min_foot_gap=float(pl.min_foot_gap),
    )
