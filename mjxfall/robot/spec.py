"""The robot spec file: its schema, how it is read, and its one-line errors.

A spec TOML *names* the parts of an MJCF humanoid (trunk, feet and soles, leg
and upper-body joints, gains, limits, nominal pose, planner figures);
:func:`mjxfall.robot.load_robot` resolves those names against the model.
Bad input raises :class:`RobotSpecError` with a one-line message naming the
file and the field, e.g. ``models/x.toml: legs.left[2]: no joint named
'l_hip_pitchX' in models/x.xml``.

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
    #                            # sole plane (the lowest point of the foot);
    #                            # with neither, the rectangle (foot body axes)
    #                            # bounding the lowest points of the foot body's
    #                            # collision geoms: capsules, spheres, meshes...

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
    leg_spread = 0.6             # m, maximum distance between sole centres;
                                 # optional, default 0.9 x the leg length (hip
                                 # body origin to sole centre at the nominal pose)
    touchdown_height = 0.35      # m, CoM height counted as landed; optional,
                                 # default half the nominal CoM height
    lift_time = 0.15             # s
    landing_time = 0.15          # s
    min_foot_gap = 0.16          # m, optional, default the wider sole's width + 1 cm
    height = 1.3                 # m, optional: default measured from the model
    stance_sole_scale = [0.9, 0.1]   # optional, default [1, 1]: shares of a sole's
                                 # length and width the pendulum tips about while
                                 # that sole alone carries the robot (a robot on
                                 # PD joints rolls about its ankle before the
                                 # pressure reaches the sole's edge; measured with
                                 # scripts/calibrate_single_support.py)
    lift_unload_time = 0.10      # s, optional, default lift_time: when a lifted
                                 # foot stops bearing weight (<= lift_time)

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

The schema is validated with pydantic in strict mode (no silent coercion);
this module checks the file's shape only, the names are resolved by
:mod:`mjxfall.robot.loader`.
"""

from __future__ import annotations

import difflib
import importlib.util
import pathlib
import tomllib
from typing import Annotated, Any, Optional, Union

import pydantic
from pydantic import BaseModel, ConfigDict, Field

PathLike = Union[str, "pathlib.Path"]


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


class _Ctx:
    """Error helper: knows the spec and model files for messages."""

    def __init__(self, spec_path: pathlib.Path, model_path: Optional[pathlib.Path]):
        self.spec = _display(spec_path)
        self.model = _display(model_path) if model_path is not None else "?"

    def error(self, field: str, msg: str) -> RobotSpecError:
        return RobotSpecError(f"{self.spec}: {field}: {msg}")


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
    leg_spread: Optional[float] = None
    touchdown_height: Optional[float] = None
    lift_time: float
    landing_time: float
    min_foot_gap: Optional[float] = None
    height: Optional[float] = None
    stance_sole_scale: Optional[list[float]] = None
    lift_unload_time: Optional[float] = None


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
    """The validated spec of a TOML file; RobotSpecError if absent, not TOML or off-schema."""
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
