"""Validated TOML configs, and the typed resolved config of a sweep: the boundary where user input becomes data.

Two kinds of file are read here, both validated with one-line
``ConfigError``s naming the file and the field (e.g.
``sweeps/x.toml: scene.objects[2].radius: must be > 0``); inside the package
configs are trusted.

**Scene files** (:func:`load_scene`, :class:`SceneFile`; see
``sweeps/figure1_scene.toml``): ``[scene]`` with ``[[scene.objects]]``,
optional ``[robot]`` (the planner's robot circle and height) and
``[planner]`` (:class:`PlannerSettings`).

**Sweep files** (:func:`load_sweep`, :class:`SweepFile`; see
``sweeps/quick.toml``) have five tables:

``[sweep]``
  ``name`` (str), ``tier`` (``plan`` | ``validate`` | ``oracle``),
  ``chunk_size`` (pushes per shard, 1-65536, or ``"auto"``: sized from device
  memory; a multiple of the local device count), ``seed`` (int >= 0: draws
  the optional jitter of the push axes).
``[grid]``
  The push axes: ``directions_deg``, ``forces_n``, ``durations_s``,
  ``heights_m``, ``push_times_s`` (when each push begins, s; default
  ``[0]``), ``walk_speeds_mps`` (with ``controller.pre_fall = "walk"``)
  (each a list or ``{start, stop, step}`` with ``stop`` excluded;
  ``heights_m`` empty or absent = the model's CoM height),
  ``direction_jitter_deg`` and ``force_jitter_n`` (uniform noise of that
  half-width per push, from ``seed``); ``scenes`` (scene files, whose
  ``[scene]`` table is used, or inline ``{name, reach_factor, objects}``
  tables of the same schema); ``models`` (robot spec TOML files, default the
  bundled ``models/asimo_like.toml``); ``planner_variants`` (a list of
  ``{name, <any [planner] key>...}`` tables overriding ``[planner]``);
  ``controller_variants`` (an ablation of the MJX tiers' controller).
``[planner]``
  The planner settings of scene files (:class:`PlannerSettings`).
``[rollout]``
  MJX settings of the validate and oracle tiers: ``horizon_s`` (a fall is
  expected by then), ``max_time_s`` (the hard cap, default ``horizon_s +
  1.5``, counted from the push: every rollout runs on to rest or to the
  latest push time plus it), the rest test
  ``rest_radius_m``, ``rest_angle_deg``, ``rest_time_s``, the
  standing band ``standing_band`` and ``max_inclination_deg``.
``[controller]``
  ``variant``: ``placement`` | ``partial`` | ``all`` (the default: the
  paper's full controller), the controller of the validate and oracle
  tiers (``grid.controller_variants`` runs an ablation instead);
  ``pre_fall``: the control before the fall trigger, ``"stand"`` (the
  default: the joint PD holding the nominal pose), ``"walk"`` (the built-in
  gait, ``mjxfall.sim.walking``; ``pre_fall_params`` any of
  :data:`WALK_PARAMS`; validate and oracle tiers) or a function of one's
  own, ``"module:function"`` or ``"file.py:function"``
  (``mjxfall.sim.pre_fall``), with ``pre_fall_params`` (a table of numbers
  or lists of numbers) as its parameters.

Relative paths are looked up next to the sweep file, then in the current
folder, then in the project folder (where ``models/`` lives).

**The resolved config.** :func:`load_sweep` validates, loads every model and
scene, and returns a :class:`ResolvedSweep`: a :class:`ResolvedConfig` (frozen
pydantic models, every default filled in, every axis expanded, the content
hashes of the model files), its sha256 and the file it came from. The
runner, grid, replay, backends and report read it by attribute
(``config.rollout.horizon_s``, ``config.scenes[i].objects``). Its JSON
(:meth:`ResolvedSweep.json`: ``model_dump(mode="json")`` as canonical JSON)
is what the dataset's manifest and every shard file record and what the
sha256 hashes; :meth:`ResolvedSweep.from_manifest` parses it back into the
same typed model (the report, Ray workers) and checks the hash. Nothing is
written here.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import pathlib
import re
import tomllib
from typing import Annotated, Any, Literal, Optional, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_serializer, model_validator

from mjxfall.robot import asimo_like_params

PROJECT_ROOT = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_MODEL = "models/asimo_like.toml"
MAX_PUSHES = 20_000_000
TIERS = ("plan", "validate", "oracle")
#: ``[sim] impl`` values: ``mjxfall.sim.engine.IMPLS`` (not imported here: it loads MuJoCo; a test checks they agree).
SIM_IMPLS = ("jax", "warp")
_NAME = re.compile(r"^[A-Za-z0-9_.+-]{1,64}$")


class ConfigError(ValueError):
    """Bad user input; the message is one line naming the file and the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=False)


class _FieldError(ValueError):
    """Raised from validators to name a field precisely."""

    def __init__(self, loc: tuple, message: str):
        super().__init__(message)
        self.loc = loc
        self.message = message


# --------------------------------------------------------------------------
# Reading and validating files


def format_location(loc: tuple) -> str:
    """('scene', 'objects', 2, 'radius') -> 'scene.objects[2].radius'."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "<root>"


def _one_line(path: pathlib.Path | str, error: ValidationError) -> str:
    parts = []
    for item in error.errors():
        ctx_error = (item.get("ctx") or {}).get("error")
        if isinstance(ctx_error, _FieldError):
            parts.append(f"{format_location(ctx_error.loc)}: {ctx_error.message}")
            continue
        loc = format_location(tuple(item["loc"]))
        message = item["msg"]
        if item["type"] == "extra_forbidden":
            message = "unknown field"
        elif "input" in item and item["type"] != "missing" and not isinstance(item["input"], (dict, list)):
            message = f"{message} (got {item['input']!r})"
        parts.append(f"{loc}: {message}")
    return f"{path}: " + "; ".join(parts)


def read_toml(path: str | pathlib.Path) -> dict[str, Any]:
    """Parse a TOML file, turning every failure into a one-line ConfigError."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None


def validate(model: type[BaseModel], data: dict[str, Any], path: str | pathlib.Path):
    """Validate parsed TOML against a pydantic model; one-line ConfigError on failure."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_one_line(path, exc)) from None


# --------------------------------------------------------------------------
# Scene files


Metres = Annotated[float, Field(allow_inf_nan=False)]
PositiveMetres = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class SceneObject(_Strict):
    """A vertical cylinder standing near the robot (position relative to the CoM ground projection)."""

    name: str = ""
    x: Metres
    y: Metres
    radius: PositiveMetres
    height: PositiveMetres = 1.0


class RobotDims(_Strict):
    """Robot circle radius and height used for the safe regions, m."""

    radius: PositiveMetres = Field(default_factory=lambda: float(asimo_like_params().robot_radius))
    height: PositiveMetres = Field(default_factory=lambda: float(asimo_like_params().height))


class Scene(_Strict):
    """Objects around the robot and the reach rule of DESIGN 3.1."""

    name: str = "scene"
    reach_factor: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.5
    objects: list[SceneObject] = Field(default_factory=list)

    def object_array(self) -> np.ndarray:
        """(N, 3) float32 rows ``[x, y, r]``, the kernels' input."""
        return _object_array(self.objects)


def _object_array(objects) -> np.ndarray:
    rows = [[o.x, o.y, o.radius] for o in objects]
    return np.asarray(rows, dtype=np.float32).reshape(-1, 3)


def _default(name):
    from mjxfall.kernels.planner import PLANNER_DEFAULTS

    return PLANNER_DEFAULTS[name]


_ConeDeg = Annotated[float, Field(ge=0, le=60, allow_inf_nan=False)]


class PlannerSettings(_Strict):
    """The ``[planner]`` table: candidate grid, score weight, triggers, time grid.

    Units at this boundary are degrees, metres and seconds; the defaults are
    ``mjxfall.kernels.planner.PLANNER_DEFAULTS``, except ``step_radii``: left
    out, they come from the robot (``kernels.strategies.step_radii_for``: the
    midpoints of three equal bins between its stance width and leg spread).
    """

    step_radii: Optional[tuple[PositiveMetres, ...]] = Field(default=None, min_length=1)
    step_angles_deg: tuple[Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)], ...] = Field(
        default_factory=lambda: _default("step_angles_deg"), min_length=1
    )
    w1: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = _default("w1")
    fall_margin: Annotated[float, Field(ge=0, allow_inf_nan=False)] = _default("fall_margin")
    #: Added to fall_margin for a capture point leaving the polygon sideways (triggers.directional_margin).
    lateral_fall_margin: Annotated[float, Field(ge=0, le=0.5, allow_inf_nan=False)] = _default("lateral_fall_margin")
    inclination_limit_deg: Annotated[float, Field(gt=0, lt=90, allow_inf_nan=False)] = _default(
        "inclination_limit_deg"
    )
    collinear_window: Annotated[int, Field(ge=3, le=50)] = _default("collinear_window")
    collinear_tolerance: Annotated[float, Field(gt=0, allow_inf_nan=False)] = _default("collinear_tolerance")
    control_time_limit: Annotated[float, Field(gt=0, allow_inf_nan=False)] = _default("control_time_limit")
    control_period: Annotated[float, Field(gt=0, allow_inf_nan=False)] = _default("control_period")
    dt: Annotated[float, Field(gt=0, le=0.05, allow_inf_nan=False)] = _default("dt")
    horizon: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = _default("horizon")
    refine_steps: Annotated[int, Field(ge=0, le=64)] = _default("refine_steps")
    refine_step_size: Annotated[float, Field(gt=0, le=0.5, allow_inf_nan=False)] = _default("refine_step_size")
    refine_shaping_steps: Annotated[int, Field(ge=0, le=64)] = _default("refine_shaping_steps")
    shaping_turn_weight: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = _default("shaping_turn_weight")
    #: The error cones of No Action, lifts and steps, deg.
    score_margins_deg: tuple[_ConeDeg, _ConeDeg, _ConeDeg] = _default("score_margins_deg")
    pendulum: Literal["auto", "scan", "pallas"] = _default("pendulum")

    @model_serializer(mode="wrap")
    def _without_default_kernel(self, handler):
        # Which kernel solves the landing pendulums changes no plan beyond roundoff: left out of the
        # resolved JSON while "auto", so sweeps that do not set it keep their identity.
        data = handler(self)
        if self.pendulum == "auto":
            data.pop("pendulum", None)
        # The trigger's lateral margin at 0 (as before it was a setting): left out too.
        if self.lateral_fall_margin == 0.0:
            data.pop("lateral_fall_margin", None)
        return data

    @model_validator(mode="after")
    def _time_grid(self):
        stride = self.control_period / self.dt
        if abs(stride - round(stride)) > 1e-6 or round(stride) < 1:
            raise _FieldError(("planner", "control_period"), f"must be a whole multiple of planner.dt = {self.dt} s")
        return self

    def to_config(self, reach_factor: float = 1.5, robot=None):
        """The kernels' PlannerConfig (radians inside).

        ``robot``: the RobotParams whose stance width and leg spread give the
        step radii when the table leaves them out (None: ``PLANNER_DEFAULTS``).
        """
        from mjxfall.kernels.planner import make_planner_config
        from mjxfall.kernels.strategies import step_radii_for

        values = self.model_dump(include=set(PlannerSettings.model_fields))
        if values["step_radii"] is None:
            del values["step_radii"]
            if robot is not None:
                stance = float(np.linalg.norm(np.subtract(*np.asarray(robot.foot_positions, np.float64))))
                values["step_radii"] = step_radii_for(stance, float(robot.leg_spread))
        return make_planner_config(**values, reach_factor=reach_factor)


class SceneFile(_Strict):
    """A scene TOML file: ``[scene]`` with ``[[scene.objects]]``, optional ``[robot]`` and ``[planner]``."""

    scene: Scene
    robot: RobotDims = Field(default_factory=RobotDims)
    planner: PlannerSettings = Field(default_factory=PlannerSettings)

    def robot_params(self):
        """The ASIMO-like planner parameters with this file's robot circle and height."""
        import jax.numpy as jnp

        base = asimo_like_params()
        return base.replace(
            leg_spread=jnp.float32(2 * self.robot.radius), height=jnp.float32(self.robot.height)
        )

    @model_validator(mode="after")
    def _objects_clear_of_robot(self):
        for i, obj in enumerate(self.scene.objects):
            gap = math.hypot(obj.x, obj.y) - obj.radius
            if gap <= self.robot.radius:
                raise _FieldError(
                    ("scene", "objects", i),
                    f"object overlaps the robot's footprint (its edge is {gap:.3f} m from the CoM, "
                    f"the robot circle has radius {self.robot.radius:.3f} m)",
                )
        return self


def load_scene(path: str | pathlib.Path) -> SceneFile:
    """Read and validate a scene TOML file."""
    return validate(SceneFile, read_toml(path), path)


# --------------------------------------------------------------------------
# Sweep files


class Range(_Strict):
    """``{start, stop, step}``: start, start + step, ... below stop (stop excluded)."""

    start: float
    stop: float
    step: Annotated[float, Field(gt=0)]

    def values(self) -> list[float]:
        count = max(0, math.ceil((self.stop - self.start) / self.step - 1e-9))
        return [round(self.start + i * self.step, 12) for i in range(count)]


Axis = Union[list[float], Range]


class SweepTable(_Strict):
    """``[sweep]``: name, tier, chunk size (or ``"auto"``) and seed."""

    name: Annotated[str, Field(pattern=_NAME.pattern)] = "sweep"
    tier: Literal["plan", "validate", "oracle"] = "plan"
    chunk_size: Union[Annotated[int, Field(ge=1, le=65536)], Literal["auto"]] = 256
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0


class InlineScene(Scene):
    """A scene given inline: the ``[scene]`` table of a scene file."""

    name: Annotated[str, Field(pattern=_NAME.pattern)] = "scene"


class PlannerVariant(PlannerSettings):
    """A named set of ``[planner]`` settings (a grid axis): ``[planner]`` with one variant's overrides."""

    name: Annotated[str, Field(pattern=_NAME.pattern)]


def _axis_values(axis: Axis) -> list[float]:
    return axis.values() if isinstance(axis, Range) else [float(v) for v in axis]


class GridTable(_Strict):
    """``[grid]``: the push axes, scenes, models, planner and controller variants, as written."""

    directions_deg: Axis = Field(default_factory=lambda: Range(start=0, stop=360, step=30))
    forces_n: Axis = Field(default_factory=lambda: [300.0, 450.0])
    durations_s: Axis = Field(default_factory=lambda: [0.1])
    heights_m: Axis = Field(default_factory=list)
    push_times_s: Axis = Field(default_factory=lambda: [0.0])
    walk_speeds_mps: Axis = Field(default_factory=list)
    direction_jitter_deg: Annotated[float, Field(ge=0, le=180)] = 0.0
    force_jitter_n: Annotated[float, Field(ge=0)] = 0.0
    scenes: list[Union[str, InlineScene]] = Field(default_factory=lambda: [InlineScene(name="empty")])
    models: list[str] = Field(default_factory=lambda: [DEFAULT_MODEL])
    planner_variants: list[dict[str, Any]] = Field(default_factory=list)
    controller_variants: list[str] = Field(default_factory=list)

    @model_validator(mode="after")
    def _check_axes(self):
        if self.controller_variants:
            known = _controller_variants()
            for i, v in enumerate(self.controller_variants):
                if v not in known:
                    raise _FieldError(("grid", "controller_variants", i), f"must be one of {', '.join(known)} (got {v!r})")
            if len(set(self.controller_variants)) != len(self.controller_variants):
                raise _FieldError(("grid", "controller_variants"), "duplicate names")
        checks = {
            "directions_deg": (lambda v: True, "finite degrees"),
            "forces_n": (lambda v: v > 0, "forces must be > 0 N"),
            "durations_s": (lambda v: 0 < v <= 2.0, "durations must be in (0, 2] s"),
            "heights_m": (lambda v: 0 < v <= 5.0, "heights must be in (0, 5] m"),
            "push_times_s": (lambda v: 0 <= v <= 60.0, "push times must be in [0, 60] s"),
            "walk_speeds_mps": (lambda v: 0 < v <= 2.0, "walking speeds must be in (0, 2] m/s"),
        }
        for name, (ok, what) in checks.items():
            values = _axis_values(getattr(self, name))
            if not values and name not in ("heights_m", "walk_speeds_mps"):
                raise _FieldError(("grid", name), "empty: the grid needs at least one value")
            for i, v in enumerate(values):
                if not math.isfinite(v) or not ok(v):
                    raise _FieldError(("grid", name, i), f"{what} (got {v})")
        if self.force_jitter_n >= min(_axis_values(self.forces_n)):
            raise _FieldError(("grid", "force_jitter_n"), "must be below the smallest force, so forces stay > 0")
        if not self.scenes:
            raise _FieldError(("grid", "scenes"), "empty: the grid needs at least one scene")
        if not self.models:
            raise _FieldError(("grid", "models"), "empty: the grid needs at least one model")
        return self


def _controller_variants() -> tuple[str, ...]:
    from mjxfall.sim.controller import CONTROLLER_VARIANTS

    return tuple(CONTROLLER_VARIANTS)


class ResolvedRollout(_Strict):
    """The resolved ``[rollout]`` table: every MJX rollout runs to rest or to the cap ``max_time_s`` (DESIGN 3.9).

    Times in s, distances in m, angles in deg; ``standing_band`` a
    fraction of the nominal CoM height.
    """

    horizon_s: float
    max_time_s: float
    rest_radius_m: float
    rest_angle_deg: float
    rest_time_s: float
    standing_band: float
    max_inclination_deg: float


class RolloutTable(_Strict):
    """``[rollout]``, as written (``max_time_s`` optional: :meth:`resolved` fills it in)."""

    horizon_s: Annotated[float, Field(gt=0, le=10)] = 2.0
    max_time_s: Optional[Annotated[float, Field(gt=0, le=20)]] = None  # default horizon_s + 1.5
    rest_radius_m: Annotated[float, Field(gt=0, le=0.5)] = 0.01
    rest_angle_deg: Annotated[float, Field(gt=0, le=45)] = 2.0
    rest_time_s: Annotated[float, Field(gt=0, le=2)] = 0.2
    standing_band: Annotated[float, Field(gt=0, lt=1)] = 0.15
    max_inclination_deg: Annotated[float, Field(gt=0, lt=90)] = 60.0

    @model_validator(mode="before")
    @classmethod
    def _no_margin(cls, values):
        if isinstance(values, dict) and "touchdown_margin_s" in values:
            raise _FieldError(("rollout", "touchdown_margin_s"), "no longer used: rollouts run on to rest or to "
                              "rollout.max_time_s (default horizon_s + 1.5 s); remove it")
        return values

    @model_validator(mode="after")
    def _cap(self):
        if self.max_time_s is not None and self.max_time_s < self.horizon_s + 0.5:
            raise _FieldError(("rollout", "max_time_s"), f"must be at least horizon_s + 0.5 s = "
                              f"{self.horizon_s + 0.5:g} s, so falls are seen to rest (got {self.max_time_s:g})")
        return self

    def resolved(self) -> ResolvedRollout:
        """Every field set: ``max_time_s`` defaults to ``horizon_s + 1.5``."""
        out = self.model_dump()
        if out["max_time_s"] is None:
            out["max_time_s"] = round(self.horizon_s + 1.5, 9)
        return ResolvedRollout(**out)


class ControllerTable(_Strict):
    """``[controller]``: the controller variant of the validate and oracle tiers (``grid.controller_variants``
    overrides it with an ablation) and the pre-fall controller of pass 1 with its parameters."""

    variant: Literal["placement", "partial", "all"] = "all"
    pre_fall: Annotated[str, Field(min_length=1)] = "stand"
    pre_fall_params: dict[Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$")],
                          Union[float, list[float]]] = Field(default_factory=dict)


class ResolvedController(ControllerTable):
    """``[controller]`` resolved: with the sha256 of the pre-fall controller's source file (None for
    ``"stand"`` and for a module without one). The pre-fall fields are left out of the JSON while they
    hold their defaults, so sweeps that do not set them keep their identity."""

    pre_fall_sha256: Optional[str] = None

    @model_serializer(mode="wrap")
    def _without_defaults(self, handler):
        data = handler(self)
        if self.pre_fall == "stand" and not self.pre_fall_params and self.pre_fall_sha256 is None:
            for key in ("pre_fall", "pre_fall_params", "pre_fall_sha256"):
                data.pop(key, None)
        return data


class SimTable(_Strict):
    """``[sim]``: which MJX implementation runs the validate and oracle tiers' rollouts
    (``mjxfall.sim.engine``): ``"jax"`` (any device) or ``"warp"`` (MJX's Warp implementation, a CUDA GPU;
    needs ``pip install 'mjxfall[warp]'``). Left out of the resolved JSON while ``"jax"``, so sweeps that do
    not set it keep their identity; a Warp dataset is another dataset (its numbers differ by the solvers')."""

    impl: Literal[SIM_IMPLS] = "jax"


class SweepFile(_Strict):
    """A sweep TOML file, validated but not resolved (see :func:`load_sweep`)."""

    sweep: SweepTable = Field(default_factory=SweepTable)
    grid: GridTable = Field(default_factory=GridTable)
    planner: PlannerSettings = Field(default_factory=PlannerSettings)
    rollout: RolloutTable = Field(default_factory=RolloutTable)
    controller: ControllerTable = Field(default_factory=ControllerTable)
    sim: SimTable = Field(default_factory=SimTable)


# --------------------------------------------------------------------------
# The resolved config (typed; its JSON identifies the dataset)


class ResolvedSweepTable(_Strict):
    """``[sweep]`` resolved: ``chunk_size`` an int (``"auto"`` sized, a multiple of the device count)."""

    name: str
    tier: Literal["plan", "validate", "oracle"]
    chunk_size: int
    seed: int


class ResolvedGrid(_Strict):
    """The push axes expanded to values (deg, N, s, m; ``heights_m`` empty: each model's CoM height; push
    times s; walking speeds m/s, empty unless ``controller.pre_fall = "walk"``), the jitter half-widths
    (deg, N) and the controller variants (empty: ``controller.variant``, no column). The gait axes are left
    out of the JSON while they hold their defaults, so sweeps that do not set them keep their identity."""

    directions_deg: tuple[float, ...]
    forces_n: tuple[float, ...]
    durations_s: tuple[float, ...]
    heights_m: tuple[float, ...]
    direction_jitter_deg: float
    force_jitter_n: float
    controller_variants: tuple[str, ...]
    push_times_s: tuple[float, ...] = (0.0,)
    walk_speeds_mps: tuple[float, ...] = ()

    @model_serializer(mode="wrap")
    def _without_default_gait(self, handler):
        data = handler(self)
        if tuple(self.push_times_s) == (0.0,):
            data.pop("push_times_s", None)
        if not self.walk_speeds_mps:
            data.pop("walk_speeds_mps", None)
        return data

    @property
    def n_pushes(self) -> int:
        """Pushes per (model, scene, planner variant): directions x forces x durations x heights x push times
        x walking speeds."""
        return (len(self.directions_deg) * len(self.forces_n) * len(self.durations_s)
                * max(1, len(self.heights_m)) * len(self.push_times_s) * max(1, len(self.walk_speeds_mps)))


class ResolvedModel(_Strict):
    """A robot model of the grid: its spec file (as written in the sweep file), the content hashes of the
    spec and its MJCF, and the figures the grid and the report need (m, s)."""

    name: str
    spec: str
    spec_sha256: str
    mjcf_sha256: str
    com_height_m: float
    robot_radius_m: float
    height_m: float
    timestep_s: float


class ResolvedScene(_Strict):
    """A scene of the grid: ``file`` the scene file as written (None: inline), its objects (m)."""

    name: str
    file: Optional[str]
    reach_factor: float
    objects: tuple[SceneObject, ...]

    def object_array(self) -> np.ndarray:
        """(N, 3) float32 rows ``[x, y, r]``, the kernels' input."""
        return _object_array(self.objects)

    @property
    def object_names(self) -> list[str]:
        return [o.name for o in self.objects]


class ResolvedConfig(_Strict):
    """A sweep with every default filled in and every axis expanded: what a dataset records (its JSON)."""

    format: Literal[1]
    sweep: ResolvedSweepTable
    grid: ResolvedGrid
    models: tuple[ResolvedModel, ...]
    scenes: tuple[ResolvedScene, ...]
    planner_variants: tuple[PlannerVariant, ...]
    rollout: ResolvedRollout
    controller: ResolvedController
    sim: SimTable = Field(default_factory=SimTable)

    @model_serializer(mode="wrap")
    def _without_default_sim(self, handler):
        data = handler(self)
        if self.sim.impl == "jax":
            data.pop("sim", None)
        return data

    @property
    def n_scenarios(self) -> int:
        """Every scenario of the sweep: pushes x models x scenes x planner variants."""
        return self.grid.n_pushes * len(self.models) * len(self.scenes) * len(self.planner_variants)


def canonical_json(data) -> str:
    """The JSON that is hashed: sorted keys, no spaces, no NaN."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)


@dataclasses.dataclass(frozen=True)
class ResolvedSweep:
    """A validated sweep, self-contained (no file needs reading again but the models).

    Attributes:
      config: the typed resolved config (its tables are also reachable here:
        ``sweep``, ``grid``, ``models``, ``scenes``, ``planner_variants``,
        ``rollout``, ``controller``).
      sha256: the hash of :meth:`json`.
      source: the sweep file it came from.

    Pickled (Ray tasks) as its JSON, which is parsed and checked on the other side.
    """

    config: ResolvedConfig
    sha256: str
    source: str

    # The resolved tables, by attribute.
    sweep = property(lambda self: self.config.sweep)
    grid = property(lambda self: self.config.grid)
    models = property(lambda self: self.config.models)
    scenes = property(lambda self: self.config.scenes)
    planner_variants = property(lambda self: self.config.planner_variants)
    rollout = property(lambda self: self.config.rollout)
    controller = property(lambda self: self.config.controller)
    sim = property(lambda self: self.config.sim)

    @property
    def tier(self) -> str:
        return self.config.sweep.tier

    @property
    def chunk_size(self) -> int:
        return self.config.sweep.chunk_size

    @property
    def name(self) -> str:
        return self.config.sweep.name

    def json_data(self) -> dict:
        """The config as JSON-able dicts and lists (what the manifest and the shard files record)."""
        return self.config.model_dump(mode="json")

    def json(self) -> str:
        """The canonical JSON that :attr:`sha256` hashes."""
        return canonical_json(self.json_data())

    def with_tier(self, tier: str) -> "ResolvedSweep":
        if tier not in TIERS:
            raise ConfigError(f"--tier: must be one of {', '.join(TIERS)} (got {tier!r})")
        sweep = self.config.sweep.model_copy(update={"tier": tier})
        return make_resolved(self.config.model_copy(update={"sweep": sweep}), self.source)

    @classmethod
    def from_json(cls, data: dict | str, sha256: Optional[str] = None, source: str = "",
                  where: str = "config") -> "ResolvedSweep":
        """Parse a recorded config (a dict or its JSON text) into the typed model.

        Raises:
          ConfigError: it does not validate, or its canonical JSON does not
            hash to ``sha256`` (a config of another mjxfall version).
        """
        if isinstance(data, str):
            data = json.loads(data)
        try:
            config = ResolvedConfig.model_validate(data)
        except ValidationError as exc:
            raise ConfigError(_one_line(where, exc) + " (a config of another mjxfall version?)") from None
        resolved = make_resolved(config, source)
        if sha256 is not None and resolved.sha256 != sha256:
            raise ConfigError(f"{where}: does not hash to its sha256 {sha256[:12]} (got {resolved.sha256[:12]}; a "
                              f"config of another mjxfall version?)")
        return resolved

    @classmethod
    def from_manifest(cls, manifest: dict, where: str = "manifest") -> "ResolvedSweep":
        """The config a dataset's manifest (or a shard file's metadata) records, typed and hash-checked."""
        if not isinstance(manifest, dict) or "config" not in manifest or "config_sha256" not in manifest:
            raise ConfigError(f"{where}: no config and config_sha256")
        return cls.from_json(manifest["config"], manifest["config_sha256"], manifest.get("source") or "",
                             where=f"{where}: config")

    def __reduce__(self):
        return (_from_pickle, (self.json(), self.sha256, self.source))


def _from_pickle(text: str, sha256: str, source: str) -> ResolvedSweep:
    return ResolvedSweep.from_json(text, sha256, source)


def make_resolved(config: ResolvedConfig | dict, source: str) -> ResolvedSweep:
    """A :class:`ResolvedSweep` of a typed config (or its JSON dict), its sha256 computed."""
    if not isinstance(config, ResolvedConfig):
        config = ResolvedConfig.model_validate(config)
    text = canonical_json(config.model_dump(mode="json"))
    return ResolvedSweep(config=config, sha256=hashlib.sha256(text.encode()).hexdigest(), source=str(source))


def _find(path_text: str, base: pathlib.Path) -> Optional[pathlib.Path]:
    p = pathlib.Path(path_text).expanduser()
    if p.is_absolute():
        return p if p.is_file() else None
    for root in (base, pathlib.Path.cwd(), PROJECT_ROOT):
        if (root / p).is_file():
            return (root / p).resolve()
    return None


def _sha256_file(path: pathlib.Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _resolve_model(path: pathlib.Path, text: str, index: int, base: pathlib.Path) -> tuple[ResolvedModel, pathlib.Path]:
    """A model of ``grid.models`` and the spec file found for it (not part of the config: the hashes are)."""
    from mjxfall.robot import RobotSpecError, load_robot

    where = f"{path}: grid.models[{index}]"
    found = _find(text, base)
    if found is None:
        raise ConfigError(f"{where}: no such robot spec file {text!r} (looked next to the sweep file, in the current "
                          f"folder and in {PROJECT_ROOT})")
    try:
        robot = load_robot(None, found)
    except RobotSpecError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    params = robot.planner_params()
    name = robot.name
    if not _NAME.match(name):
        name = re.sub(r"[^A-Za-z0-9_.+-]", "_", name)[:64] or f"model{index}"
    model = ResolvedModel(
        name=name,
        spec=text,
        spec_sha256=_sha256_file(found),
        mjcf_sha256=_sha256_file(pathlib.Path(robot.model_path)),
        com_height_m=round(float(params.com_height), 6),
        robot_radius_m=round(float(params.robot_radius), 6),
        height_m=round(float(params.height), 6),
        timestep_s=float(robot.mj_model.opt.timestep),
    )
    return model, found


def _resolve_controller(path: pathlib.Path, table: ControllerTable, base: pathlib.Path) -> ResolvedController:
    """``[controller]`` with its pre-fall controller imported (a one-line ConfigError if it does not)."""
    from mjxfall.sim.pre_fall import STAND, PreFallError, load_pre_fall, source_sha256

    sha = None
    if table.pre_fall == WALK:
        unknown = sorted(set(table.pre_fall_params) - set(WALK_PARAMS))
        if unknown:
            raise ConfigError(f"{path}: controller.pre_fall_params.{unknown[0]}: 'walk' takes "
                              f"{', '.join(WALK_PARAMS)}")
        for key, value in table.pre_fall_params.items():
            if isinstance(value, list):
                raise ConfigError(f"{path}: controller.pre_fall_params.{key}: must be a number (got a list)")
    elif table.pre_fall != STAND:
        try:
            _, source = load_pre_fall(table.pre_fall, base)
        except PreFallError as exc:
            raise ConfigError(f"{path}: controller.pre_fall: {exc}") from None
        sha = source_sha256(source)
    elif table.pre_fall_params:
        raise ConfigError(f"{path}: controller.pre_fall_params: 'stand' takes no parameters")
    return ResolvedController(**table.model_dump(), pre_fall_sha256=sha)


def pre_fall_of(config: "ResolvedSweep", robot):
    """The ``PreFall`` of a resolved config for a robot (None for ``"stand"``; the gait's plans for
    ``"walk"``), a user's controller found again and sha256-checked."""
    from mjxfall.sim.pre_fall import STAND, PreFallError, load_pre_fall, make_pre_fall, source_sha256

    c = config.controller
    if c.pre_fall == STAND:
        return None
    if c.pre_fall == WALK:
        from mjxfall.sim.walking import walk_pre_fall

        return walk_pre_fall(robot, walk_plans(config, robot))
    base = pathlib.Path(config.source).resolve().parent if config.source else pathlib.Path.cwd()
    try:
        control, source = load_pre_fall(c.pre_fall, base)
    except PreFallError as exc:
        raise ConfigError(f"{config.source or 'config'}: controller.pre_fall: {exc}") from None
    if source_sha256(source) != c.pre_fall_sha256:
        raise ConfigError(f"{config.source or 'config'}: controller.pre_fall: {c.pre_fall!r} has changed since the "
                          f"dataset was made (sha256 {str(c.pre_fall_sha256)[:12]})")
    return make_pre_fall(control, c.pre_fall_params)


#: The built-in walking pre-fall controller (``mjxfall.sim.walking``) and the parameters it takes
#: (``plan_walk``'s keywords).
WALK = "walk"
WALK_PARAMS = ("step_length", "single_support_s", "double_support_s", "n_steps", "lift_height", "com_kp", "com_kd")
#: Walking: the cap must leave this long after the gait's end, s, for a walk that recovered to come to rest.
GAIT_REST_S = 1.0


def _walk_keywords(config) -> tuple[dict, float]:
    """``plan_walk``'s keywords of a ``"walk"`` sweep and its step period, s."""
    from mjxfall.sim.walking import plan_walk_keywords

    kw = plan_walk_keywords(config.controller.pre_fall_params)
    return kw, kw["single_support_s"] + kw["double_support_s"]


def walk_speeds(config) -> list[float]:
    """The walking speeds of a ``"walk"`` sweep (a ResolvedSweep or ResolvedConfig), m/s, one per plan:
    ``grid.walk_speeds_mps``, or the one that ``step_length`` and the phase times give."""
    kw, period = _walk_keywords(config)
    return list(config.grid.walk_speeds_mps) or [kw["step_length"] / period]


def walk_plans(config, robot) -> list:
    """The gait plans of a ``"walk"`` sweep for one robot, one per walking speed (step length = speed x step
    period), made once per process."""
    from mjxfall.sim.walking import cached_plan

    kw, period = _walk_keywords(config)
    return [cached_plan(robot, **{**kw, "step_length": round(v * period, 9)}) for v in walk_speeds(config)]


def _check_gait(path, config: ResolvedConfig, spec_paths) -> None:
    """The gait axes against the pre-fall controller and the rollout cap (one-line ConfigErrors)."""
    g, c = config.grid, config.controller
    if c.pre_fall != WALK:
        if g.walk_speeds_mps:
            raise ConfigError(f"{path}: grid.walk_speeds_mps: needs controller.pre_fall = 'walk' (got "
                              f"{c.pre_fall!r})")
        return
    if config.sweep.tier == "plan":
        raise ConfigError(f"{path}: controller.pre_fall: 'walk' needs the validate or oracle tier (the plan tier's "
                          f"push model is a standing robot)")
    if g.walk_speeds_mps and "step_length" in c.pre_fall_params:
        raise ConfigError(f"{path}: controller.pre_fall_params.step_length: set either it or grid.walk_speeds_mps "
                          f"(the step length is speed x step period)")
    from mjxfall.robot import load_robot

    for i, spec in enumerate(spec_paths):
        try:
            plans = walk_plans(config, load_robot(None, spec))
        except ValueError as exc:
            raise ConfigError(f"{path}: controller.pre_fall: model {config.models[i].name!r}: {exc}") from None
        end = float(plans[0].footsteps[-1, 0])
        cap = min(g.push_times_s) + config.rollout.max_time_s
        if cap < end + GAIT_REST_S:
            raise ConfigError(f"{path}: rollout.max_time_s: the gait's last step lands at {end:.2f} s, so a walk that "
                              f"recovers from the earliest push ({min(g.push_times_s):g} s) comes to rest after "
                              f"{end + GAIT_REST_S:.2f} s; make max_time_s at least "
                              f"{end + GAIT_REST_S - min(g.push_times_s):.2f} s (got {config.rollout.max_time_s:g})")


def _resolve_scene(path: pathlib.Path, item, index: int, base: pathlib.Path) -> ResolvedScene:
    where = f"{path}: grid.scenes[{index}]"
    if isinstance(item, str):
        found = _find(item, base)
        if found is None:
            raise ConfigError(f"{where}: no such scene file {item!r}")
        raw = read_toml(found)
        extra = sorted(set(raw) - {"scene"})
        if extra:
            raise ConfigError(f"{where}: {found.name}: [{extra[0]}] is not used by sweeps (use the sweep's "
                              f"[planner] and grid.models)")
        if "scene" not in raw:
            raise ConfigError(f"{where}: {found.name}: no [scene] table")
        scene = validate(_SceneOnly, raw, found).scene
        source = item
    else:
        scene, source = item, None
    if not _NAME.match(scene.name):
        raise ConfigError(f"{where}.name: must match {_NAME.pattern} (got {scene.name!r})")
    return ResolvedScene(name=scene.name, file=source, reach_factor=scene.reach_factor, objects=tuple(scene.objects))


class _SceneOnly(_Strict):
    scene: InlineScene


#: Device memory one environment needs, bytes, with a 2x margin over what XLA
#: reported on an H200 (validate tier: 240 KiB peak; planner: 135 KiB).
BYTES_PER_ENV = {"plan": 300e3, "validate": 600e3, "oracle": 600e3}


def _chunk_size(path, value, tier: str) -> int:
    """``chunk_size`` as an int: "auto" sized from device memory; a multiple of the local device count."""
    from mjxfall.sweep import devices

    if value == "auto":
        return devices.auto_chunk_size(BYTES_PER_ENV[tier], max_chunk=65536)
    n = devices.chunk_multiple()
    if value % n:
        raise ConfigError(f"{path}: sweep.chunk_size: {value} is not a multiple of the {n} local devices")
    return int(value)


def _check_impl(field: str, impl: str, tier: str) -> None:
    """``sim.impl = "warp"`` needs warp-lang (validate and oracle tiers) and runs on one device; ``field``
    prefixes the one-line error (the file and ``sim.impl``, or ``--impl``)."""
    if impl != "warp" or tier not in ("validate", "oracle"):
        return
    from mjxfall.sim.engine import ImplUnavailable, check_impl
    from mjxfall.sweep import devices

    try:
        check_impl(impl)
    except ImplUnavailable as exc:
        raise ConfigError(f"{field}: {exc}") from None
    if devices.chunk_multiple() > 1:
        raise ConfigError(f"{field}: 'warp' runs on one device and this process sees "
                          f"{devices.chunk_multiple()}; run one sweep per GPU (CUDA_VISIBLE_DEVICES)")


def load_sweep(path: str | pathlib.Path, tier: Optional[str] = None, impl: Optional[str] = None) -> ResolvedSweep:
    """Read, validate and resolve a sweep file (``tier`` overrides ``[sweep] tier``, ``impl`` ``[sim] impl``).

    Raises:
      ConfigError: one line naming the file and the field.
    """
    path = pathlib.Path(path)
    raw = read_toml(path)
    spec = validate(SweepFile, raw, path)
    if tier is not None and tier not in TIERS:
        raise ConfigError(f"--tier: must be one of {', '.join(TIERS)} (got {tier!r})")
    base = path.resolve().parent
    g = spec.grid

    variants = []
    base_planner = spec.planner.model_dump()
    for i, over in enumerate(g.planner_variants or [{"name": "default"}]):
        try:
            variants.append(PlannerVariant.model_validate({**base_planner, **over}))
        except ValidationError as exc:
            msg = _one_line(path, exc).split(": ", 1)[1]
            raise ConfigError(f"{path}: grid.planner_variants[{i}].{msg}") from None
    _unique(path, "grid.planner_variants", [v.name for v in variants])

    found = [_resolve_model(path, text, i, base) for i, text in enumerate(g.models)]
    models = [m for m, _ in found]
    _unique(path, "grid.models", [m.name for m in models])
    scenes = [_resolve_scene(path, item, i, base) for i, item in enumerate(g.scenes)]
    _unique(path, "grid.scenes", [s.name for s in scenes])
    for m in models:
        for i, s in enumerate(scenes):
            for j, o in enumerate(s.objects):
                gap = math.hypot(o.x, o.y) - o.radius
                if gap <= m.robot_radius_m:
                    raise ConfigError(
                        f"{path}: grid.scenes[{i}].objects[{j}]: object '{o.name}' overlaps the footprint of model "
                        f"'{m.name}' (its edge is {gap:.3f} m from the CoM, the robot circle has radius "
                        f"{m.robot_radius_m:.3f} m)"
                    )

    heights = _axis_values(g.heights_m)
    for m in models:
        for k, h in enumerate(heights):
            if h > m.height_m:
                raise ConfigError(
                    f"{path}: grid.heights_m[{k}]: a push at {h:g} m is above model '{m.name}' (standing height "
                    f"{m.height_m:.3f} m); push heights must be in (0, {m.height_m:.3f}] m"
                )

    tier = tier or spec.sweep.tier
    if impl is not None and impl not in SIM_IMPLS:
        raise ConfigError(f"--impl: must be one of {', '.join(SIM_IMPLS)} (got {impl!r})")
    sim = spec.sim if impl is None else SimTable(impl=impl)
    _check_impl(f"{path}: sim.impl" if impl is None else "--impl", sim.impl, tier)
    grid = ResolvedGrid(
        directions_deg=_axis_values(g.directions_deg),
        forces_n=_axis_values(g.forces_n),
        durations_s=_axis_values(g.durations_s),
        heights_m=heights,
        direction_jitter_deg=g.direction_jitter_deg,
        force_jitter_n=g.force_jitter_n,
        controller_variants=g.controller_variants,
        push_times_s=_axis_values(g.push_times_s),
        walk_speeds_mps=_axis_values(g.walk_speeds_mps),
    )
    config = ResolvedConfig(
        format=1,
        sweep=ResolvedSweepTable(name=spec.sweep.name, tier=tier, seed=spec.sweep.seed,
                                 chunk_size=_chunk_size(path, spec.sweep.chunk_size, tier)),
        grid=grid,
        models=models,
        scenes=scenes,
        planner_variants=variants,
        rollout=spec.rollout.resolved(),
        controller=_resolve_controller(path, spec.controller, base),
        sim=sim,
    )
    _check_gait(path, config, [p for _, p in found])
    if config.n_scenarios > MAX_PUSHES:
        raise ConfigError(f"{path}: grid: {config.n_scenarios} pushes is more than the limit of {MAX_PUSHES}; "
                          f"split the sweep")
    resolved = make_resolved(config, str(path))
    _SPEC_PATHS[resolved.sha256] = [str(p) for _, p in found]
    return resolved


#: sha256 -> resolved spec paths of the models (this process; other processes re-find them).
_SPEC_PATHS: dict[str, list[str]] = {}


def model_spec_path(config: ResolvedSweep, index: int, base: Optional[pathlib.Path] = None) -> pathlib.Path:
    """Where model ``index`` of a resolved config lives on this machine (its sha256 checked)."""
    known = _SPEC_PATHS.get(config.sha256)
    model = config.models[index]
    if known:
        return pathlib.Path(known[index])
    src = pathlib.Path(config.source).resolve().parent if config.source else pathlib.Path.cwd()
    found = _find(model.spec, base or src)
    if found is None or _sha256_file(found) != model.spec_sha256:
        raise ConfigError(f"model {model.name}: spec {model.spec!r} not found here with sha256 "
                          f"{model.spec_sha256[:12]}")
    return found


def _unique(path, field, names):
    seen = set()
    for i, n in enumerate(names):
        if n in seen:
            raise ConfigError(f"{path}: {field}[{i}].name: duplicate name {n!r}")
        seen.add(n)


__all__ = [
    "ConfigError",
    "ControllerTable",
    "PlannerSettings",
    "PlannerVariant",
    "ResolvedConfig",
    "ResolvedGrid",
    "ResolvedModel",
    "ResolvedRollout",
    "ResolvedScene",
    "ResolvedSweep",
    "ResolvedSweepTable",
    "Scene",
    "SceneFile",
    "SceneObject",
    "SweepFile",
    "TIERS",
    "WALK",
    "WALK_PARAMS",
    "load_scene",
    "load_sweep",
    "make_resolved",
    "model_spec_path",
    "walk_plans",
    "walk_speeds",
    "read_toml",
    "validate",
]
