"""Sweep TOML files: validated, then resolved to a self-contained config with a hash.

A sweep file (see ``sweeps/quick.toml``) has four tables:

``[sweep]``
  ``name`` (str), ``tier`` (``plan`` | ``validate`` | ``oracle``),
  ``chunk_size`` (pushes per shard, 1-65536, or ``"auto"``: sized from device memory; a multiple of the local device count), ``seed`` (int >= 0: draws the
  optional jitter of the push axes).
``[grid]``
  The push axes: ``directions_deg``, ``forces_n``, ``durations_s``,
  ``heights_m`` (each a list or ``{start, stop, step}`` with ``stop``
  excluded; ``heights_m`` empty or absent = the model's CoM height),
  ``direction_jitter_deg`` and ``force_jitter_n`` (uniform noise of that
  half-width per push, from ``seed``); ``scenes`` (scene files, whose
  ``[scene]`` table is used, or inline ``{name, reach_factor, objects}``
  tables of the same schema); ``models`` (robot spec TOML files, default the
  bundled ``models/asimo_like.toml``); ``planner_variants`` (a list of
  ``{name, <any [planner] key>...}`` tables overriding ``[planner]``).
``[planner]``
  The planner settings of scene files (``mjxfall.sweep.config.PlannerSettings``).
``[rollout]``
  MJX settings of the validate and oracle tiers: ``horizon_s`` (a fall is
  expected by then), ``max_time_s`` (the hard cap, default ``horizon_s +
  1.5``: every rollout runs on to rest or to it), the rest test
  ``rest_speed_mps``, ``rest_angular_speed_dps``, ``rest_time_s``, the
  standing band ``standing_band`` and ``max_inclination_deg``.
``[controller]``
  ``variant``: ``placement`` | ``partial`` | ``all``, the controller of the
  validate and oracle tiers (``grid.controller_variants`` runs an ablation instead).

Relative paths are looked up next to the sweep file, then in the current
folder, then in the project folder (where ``models/`` lives).

:func:`load_sweep` validates (one-line ``ConfigError``s naming the file and
the field), loads every model and scene, and returns a :class:`ResolvedSweep`:
plain JSON-able data with every default filled in, every axis expanded, and
the content hashes of the model files, so that its sha256 identifies the
dataset it produces. Nothing is written.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import pathlib
import re
from typing import Annotated, Any, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from mjxfall.sweep.config import (
    ConfigError,
    PlannerSettings,
    Scene,
    _FieldError,
    _one_line,
    read_toml,
    validate,
)

PROJECT_ROOT = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_MODEL = "models/asimo_like.toml"
MAX_PUSHES = 20_000_000
TIERS = ("plan", "validate", "oracle")
_NAME = re.compile(r"^[A-Za-z0-9_.+-]{1,64}$")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=False)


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
    name: Annotated[str, Field(pattern=_NAME.pattern)] = "sweep"
    tier: Literal["plan", "validate", "oracle"] = "plan"
    chunk_size: Union[Annotated[int, Field(ge=1, le=65536)], Literal["auto"]] = 256
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0


class InlineScene(Scene):
    """A scene given inline: the ``[scene]`` table of a scene file."""

    name: Annotated[str, Field(pattern=_NAME.pattern)] = "scene"


class PlannerVariant(PlannerSettings):
    """A named set of ``[planner]`` overrides (a grid axis)."""

    name: Annotated[str, Field(pattern=_NAME.pattern)]


def _axis_values(axis: Axis) -> list[float]:
    return axis.values() if isinstance(axis, Range) else [float(v) for v in axis]


class GridTable(_Strict):
    directions_deg: Axis = Field(default_factory=lambda: Range(start=0, stop=360, step=30))
    forces_n: Axis = Field(default_factory=lambda: [300.0, 450.0])
    durations_s: Axis = Field(default_factory=lambda: [0.1])
    heights_m: Axis = Field(default_factory=list)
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
        }
        for name, (ok, what) in checks.items():
            values = _axis_values(getattr(self, name))
            if not values and name != "heights_m":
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


class RolloutTable(_Strict):
    """``[rollout]``: every MJX rollout runs to rest or to the cap ``max_time_s`` (DESIGN 3.9)."""

    horizon_s: Annotated[float, Field(gt=0, le=10)] = 2.0
    max_time_s: Optional[Annotated[float, Field(gt=0, le=20)]] = None  # default horizon_s + 1.5
    rest_speed_mps: Annotated[float, Field(gt=0, le=1)] = 0.02
    rest_angular_speed_dps: Annotated[float, Field(gt=0, le=90)] = 5.0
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

    def resolved(self) -> dict:
        out = self.model_dump()
        if out["max_time_s"] is None:
            out["max_time_s"] = round(self.horizon_s + 1.5, 9)
        return out


class ControllerTable(_Strict):
    """``[controller]``: the controller variant of the validate and oracle tiers (``grid.controller_variants``
    overrides it with an ablation)."""

    variant: Literal["placement", "partial", "all"] = "placement"


class SweepFile(_Strict):
    sweep: SweepTable = Field(default_factory=SweepTable)
    grid: GridTable = Field(default_factory=GridTable)
    planner: PlannerSettings = Field(default_factory=PlannerSettings)
    rollout: RolloutTable = Field(default_factory=RolloutTable)
    controller: ControllerTable = Field(default_factory=ControllerTable)


# --------------------------------------------------------------------------
# The resolved config


@dataclasses.dataclass(frozen=True)
class ResolvedSweep:
    """A validated sweep, self-contained (no file needs reading again but the models).

    Attributes:
      data: the resolved config as JSON-able dicts (what the dataset records).
      sha256: the hash of ``json.dumps(data, sort_keys=True)``.
      source: the sweep file it came from.
    """

    data: dict
    sha256: str
    source: str

    @property
    def tier(self) -> str:
        return self.data["sweep"]["tier"]

    @property
    def chunk_size(self) -> int:
        return int(self.data["sweep"]["chunk_size"])

    @property
    def name(self) -> str:
        return self.data["sweep"]["name"]

    def json(self) -> str:
        return canonical_json(self.data)

    def with_tier(self, tier: str) -> "ResolvedSweep":
        data = json.loads(self.json())
        data["sweep"]["tier"] = tier
        return make_resolved(data, self.source)

    def push_grid(self):
        """The push axes as a flattened product (user units), jitter applied: a PushGrid."""
        from mjxfall.sweep.grid import push_grid

        return push_grid(self.data)


def canonical_json(data) -> str:
    return json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)


def make_resolved(data: dict, source: str) -> ResolvedSweep:
    text = canonical_json(data)
    return ResolvedSweep(data=json.loads(text), sha256=hashlib.sha256(text.encode()).hexdigest(), source=str(source))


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


def _resolve_model(path: pathlib.Path, text: str, index: int, base: pathlib.Path) -> dict:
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
    return {
        "name": name,
        "spec": text,
        "spec_path": str(found),
        "spec_sha256": _sha256_file(found),
        "mjcf_sha256": _sha256_file(pathlib.Path(robot.model_path)),
        "com_height_m": round(float(params.com_height), 6),
        "robot_radius_m": round(float(params.robot_radius), 6),
        "height_m": round(float(params.height), 6),
        "timestep_s": float(robot.mj_model.opt.timestep),
    }


def _resolve_scene(path: pathlib.Path, item, index: int, base: pathlib.Path) -> dict:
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
    return {
        "name": scene.name,
        "file": source,
        "reach_factor": scene.reach_factor,
        "objects": [o.model_dump() for o in scene.objects],
    }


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


def load_sweep(path: str | pathlib.Path, tier: Optional[str] = None) -> ResolvedSweep:
    """Read, validate and resolve a sweep file (``tier`` overrides ``[sweep] tier``).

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
            variant = PlannerVariant.model_validate({**base_planner, **over})
        except ValidationError as exc:
            msg = _one_line(path, exc).split(": ", 1)[1]
            raise ConfigError(f"{path}: grid.planner_variants[{i}].{msg}") from None
        variants.append(variant.model_dump())
    _unique(path, "grid.planner_variants", [v["name"] for v in variants])

    models = [_resolve_model(path, text, i, base) for i, text in enumerate(g.models)]
    _unique(path, "grid.models", [m["name"] for m in models])
    scenes = [_resolve_scene(path, item, i, base) for i, item in enumerate(g.scenes)]
    _unique(path, "grid.scenes", [s["name"] for s in scenes])
    for m in models:
        for i, s in enumerate(scenes):
            for j, o in enumerate(s["objects"]):
                gap = math.hypot(o["x"], o["y"]) - o["radius"]
                if gap <= m["robot_radius_m"]:
                    raise ConfigError(
                        f"{path}: grid.scenes[{i}].objects[{j}]: object '{o['name']}' overlaps the footprint of model "
                        f"'{m['name']}' (its edge is {gap:.3f} m from the CoM, the robot circle has radius "
                        f"{m['robot_radius_m']:.3f} m)"
                    )

    heights = _axis_values(g.heights_m)
    sweep_table = {**spec.sweep.model_dump(), **({"tier": tier} if tier else {})}
    sweep_table["chunk_size"] = _chunk_size(path, sweep_table["chunk_size"], sweep_table["tier"])
    data = {
        "format": 1,
        "sweep": sweep_table,
        "grid": {
            "directions_deg": _axis_values(g.directions_deg),
            "forces_n": _axis_values(g.forces_n),
            "durations_s": _axis_values(g.durations_s),
            "heights_m": heights,  # empty: each model's CoM height
            "direction_jitter_deg": g.direction_jitter_deg,
            "force_jitter_n": g.force_jitter_n,
            "controller_variants": list(g.controller_variants),  # empty: the default controller, no column
        },
        "models": models,
        "scenes": scenes,
        "planner_variants": variants,
        "rollout": spec.rollout.resolved(),
        "controller": spec.controller.model_dump(),
    }
    n = (len(data["grid"]["directions_deg"]) * len(data["grid"]["forces_n"]) * len(data["grid"]["durations_s"])
         * max(1, len(heights)) * len(models) * len(scenes) * len(variants))
    if n > MAX_PUSHES:
        raise ConfigError(f"{path}: grid: {n} pushes is more than the limit of {MAX_PUSHES}; split the sweep")
    # The project-local paths are not part of the identity of the config (the hashes are).
    for m in data["models"]:
        m.pop("spec_path")
    resolved = make_resolved(data, str(path))
    _SPEC_PATHS[resolved.sha256] = [str(_find(m["spec"], base)) for m in data["models"]]
    return resolved


#: sha256 -> resolved spec paths of the models (this process; other processes re-find them).
_SPEC_PATHS: dict[str, list[str]] = {}


def model_spec_path(config: ResolvedSweep, index: int, base: Optional[pathlib.Path] = None) -> pathlib.Path:
    """Where model ``index`` of a resolved config lives on this machine (its sha256 checked)."""
    known = _SPEC_PATHS.get(config.sha256)
    model = config.data["models"][index]
    if known:
        return pathlib.Path(known[index])
    src = pathlib.Path(config.source).resolve().parent if config.source else pathlib.Path.cwd()
    found = _find(model["spec"], base or src)
    if found is None or _sha256_file(found) != model["spec_sha256"]:
        raise ConfigError(f"model {model['name']}: spec {model['spec']!r} not found here with sha256 "
                          f"{model['spec_sha256'][:12]}")
    return found


def _unique(path, field, names):
    seen = set()
    for i, n in enumerate(names):
        if n in seen:
            raise ConfigError(f"{path}: {field}[{i}].name: duplicate name {n!r}")
        seen.add(n)


def grid_size(config: ResolvedSweep) -> int:
    g = config.data["grid"]
    return len(g["directions_deg"]) * len(g["forces_n"]) * len(g["durations_s"]) * max(1, len(g["heights_m"]))


__all__ = ["ResolvedSweep", "SweepFile", "load_sweep", "model_spec_path", "grid_size", "TIERS"]
