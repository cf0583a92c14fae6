"""Validated TOML configs: the boundary where user input becomes arrays.

Every error is a ``ConfigError`` whose message is one line naming the file
and the field, e.g. ``sweeps/x.toml: scene.objects[2].radius: must be > 0``.
Inside the package, configs are trusted.
"""

from __future__ import annotations

import math
import pathlib
import tomllib
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from mjxfall.robot import asimo_like_params


class ConfigError(ValueError):
    """Bad user input; the message is one line naming the file and the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=False)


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
        rows = [[o.x, o.y, o.radius] for o in self.objects]
        return np.asarray(rows, dtype=np.float32).reshape(-1, 3)


def _default(name):
    from mjxfall.kernels.planner import PLANNER_DEFAULTS

    value = PLANNER_DEFAULTS[name]
    return list(value) if isinstance(value, tuple) else value


class PlannerSettings(_Strict):
    """The ``[planner]`` table: candidate grid, score weight, triggers, time grid.

    Units at this boundary are degrees, metres and seconds; the defaults are
    ``mjxfall.kernels.planner.PLANNER_DEFAULTS``.
    """

    step_radii: list[PositiveMetres] = Field(default_factory=lambda: _default("step_radii"), min_length=1)
    step_angles_deg: list[Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)]] = Field(
        default_factory=lambda: _default("step_angles_deg"), min_length=1
    )
    w1: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = _default("w1")
    fall_margin: Annotated[float, Field(ge=0, allow_inf_nan=False)] = _default("fall_margin")
    inclination_limit_deg: Annotated[float, Field(gt=0, lt=90, allow_inf_nan=False)] = _default(
        "inclination_limit_deg"
    )
    collinear_window: Annotated[int, Field(ge=3, le=50)] = _default("collinear_window")
    collinear_tolerance: Annotated[float, Field(gt=0, allow_inf_nan=False)] = _default("collinear_tolerance")
    control_time_limit: Annotated[float, Field(gt=0, allow_inf_nan=False)] = _default("control_time_limit")
    control_period: Annotated[float, Field(gt=0, allow_inf_nan=False)] = _default("control_period")
    dt: Annotated[float, Field(gt=0, le=0.05, allow_inf_nan=False)] = _default("dt")
    horizon: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = _default("horizon")

    @model_validator(mode="after")
    def _time_grid(self):
        stride = self.control_period / self.dt
        if abs(stride - round(stride)) > 1e-6 or round(stride) < 1:
            raise _FieldError(("planner", "control_period"), f"must be a whole multiple of planner.dt = {self.dt} s")
        return self

    def to_config(self, reach_factor: float = 1.5):
        """The kernels' PlannerConfig (radians inside)."""
        from mjxfall.kernels.planner import make_planner_config

        return make_planner_config(**self.model_dump(), reach_factor=reach_factor)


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


class _FieldError(ValueError):
    """Raised from validators to name a field precisely."""

    def __init__(self, loc: tuple, message: str):
        super().__init__(message)
        self.loc = loc
        self.message = message


def format_location(loc: tuple) -> str:
    """('scene', 'objects', 2, 'radius') -> 'scene.objects[2].radius'."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "<root>"


def _one_line(path: pathlib.Path, error: ValidationError) -> str:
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
        raise ConfigError(_one_line(pathlib.Path(path), exc)) from None


def load_scene(path: str | pathlib.Path) -> SceneFile:
    """Read and validate a scene TOML file."""
    return validate(SceneFile, read_toml(path), path)
