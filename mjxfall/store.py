"""The results store: a hive-partitioned Parquet dataset, one shard file at a time (DESIGN 5, 7).

Layout of a dataset folder ``OUT``::

    OUT/_mjxfall.json                                   manifest: resolved config, its sha256, versions, device
    OUT/model=<m>/scene=<s>/planner_variant=<v>/part-00000.parquet
    OUT/model=<m>/scene=<s>/planner_variant=<v>/part-00001.parquet ...

Every shard file is written to a hidden temporary sibling and renamed into
place, so a file that exists is complete. Its schema metadata (key
``mjxfall``) holds the resolved config JSON and its sha256, the package
versions, the device and the shard id; every field's metadata holds its
``unit`` and a ``description`` (:data:`COLUMNS`). The partition columns
(``model``, ``scene``, ``planner_variant``) live in the paths only.

Resume: a shard whose file exists with the same config sha256 is done. A
folder holding a dataset of another config is refused (:class:`StoreError`)
unless ``force``, which deletes it first. Names starting with ``_`` or ``.``
are skipped by pyarrow, DuckDB and Polars readers.

:class:`Dataset` is a dataset folder as the sweep layer writes it (it
implements ``mjxfall.sweep.backends.DatasetFolder``: the CLI makes one and
passes it to ``run_sweep``). :func:`load_manifest` reads a manifest back as a
typed :class:`Manifest`, its config a ``ResolvedSweep`` (hash-checked).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shutil
from typing import Optional

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mjxfall._io import atomic_path, write_text_atomic
from mjxfall.sim.outcomes import STATUS_LABELS  # re-exported: the labels of *_status
from mjxfall.sweep.config import ConfigError, ResolvedSweep

MANIFEST = "_mjxfall.json"
META_KEY = b"mjxfall"
PARTITIONS = ("model", "scene", "planner_variant")


class StoreError(ValueError):
    """A dataset folder that cannot be used as asked; one line."""


@dataclasses.dataclass(frozen=True)
class Column:
    name: str
    type: pa.DataType
    unit: str
    description: str
    tiers: tuple[str, ...] = ("plan", "validate", "oracle")


_F64, _F32, _I32, _I64, _B, _S = pa.float64(), pa.float32(), pa.int32(), pa.int64(), pa.bool_(), pa.string()
_ALL = ("plan", "validate", "oracle")
_SIM = ("validate", "oracle")
_PLAN_ONLY = ("plan",)


#: What each status label means, in the column descriptions (every label of mjxfall.sim.outcomes.Status).
_STATUS_MEANING = {"fell": "touchdown", "caught": "fall trigger, then standing at rest",
                   "no_fall": "no fall trigger, standing at rest",
                   "delayed": "neither fallen nor standing at rest by the cap", "diverged": "",
                   "unavoidable": "fell; no safe fall region"}
assert set(_STATUS_MEANING) == set(STATUS_LABELS), "every status needs its meaning here"
_STATUS_TEXT = ", ".join(f"{s} ({_STATUS_MEANING[s]})" if _STATUS_MEANING[s] else s for s in STATUS_LABELS)


def _outcome_columns(prefix: str, who: str) -> list[Column]:
    return [
        Column(f"{prefix}_status", _S, "", f"{who}: {_STATUS_TEXT}", _SIM),
        Column(f"{prefix}_fell", _B, "", f"{who}: touchdown before the end of the rollout", _SIM),
        Column(f"{prefix}_caught", _B, "", f"{who}: status caught", _SIM),
        Column(f"{prefix}_safe", _B, "", f"{who}: fell, hit nothing, did not diverge", _SIM),
        Column(f"{prefix}_harmless", _B, "", f"{who}: hit nothing, and neither delayed nor diverged", _SIM),
        Column(f"{prefix}_hit", _B, "", f"{who}: some object was hit (checked every step to the end)", _SIM),
        Column(f"{prefix}_hit_object", _I32, "", f"{who}: index of the first object hit in the scene, -1 if none", _SIM),
        Column(f"{prefix}_hit_object_name", _S, "", f"{who}: name of the first object hit, empty if none", _SIM),
        Column(f"{prefix}_hit_body_name", _S, "", f"{who}: robot body that hit it first, empty if none", _SIM),
        Column(f"{prefix}_hit_time_s", _F64, "s", f"{who}: time of the first hit, NaN if none", _SIM),
        Column(f"{prefix}_hit_speed_mps", _F64, "m/s", f"{who}: speed of the hitting body towards the object at the "
               "first hit, NaN if none", _SIM),
        Column(f"{prefix}_hit_energy_j", _F64, "J", f"{who}: the robot's kinetic energy at the first hit, NaN if none",
               _SIM),
        Column(f"{prefix}_touchdown_time_s", _F64, "s", f"{who}: touchdown time, NaN without", _SIM),
        Column(f"{prefix}_direction_deg", _F64, "deg",
               f"{who}: actual fall direction (CoM ground projection, control trigger to touchdown), NaN without", _SIM),
        Column(f"{prefix}_end_time_s", _F64, "s", f"{who}: when the rollout stopped (at rest, diverged or the cap)", _SIM),
        Column(f"{prefix}_at_rest", _B, "", f"{who}: the rollout ended at rest (not at the cap)", _SIM),
    ]


_ORACLE = ("oracle",)


#: Every column a dataset may hold, in order (partition columns excluded).
COLUMNS: tuple[Column, ...] = tuple(
    [
        Column("push_id", _I64, "", "scenario number: (model, scene, planner variant, push) in grid order"),
        Column("shard", _S, "", "id of the shard file that holds the row"),
        Column("push_direction_deg", _F64, "deg", "push direction, counter-clockwise from the robot's forward axis"),
        Column("push_force_n", _F64, "N", "push force (horizontal)"),
        Column("push_duration_s", _F64, "s", "push duration"),
        Column("push_height_m", _F64, "m", "height of the point of application above the floor"),
        Column("push_time_s", _F64, "s", "when the push began, from the start of the rollout (0: standing at rest; "
               "times below count from the rollout start too)"),
        Column("fall_triggered", _B, "", "the fall trigger fired"),
        Column("fall_trigger_time_s", _F64, "s", "fall trigger time, NaN without"),
        Column("control_triggered", _B, "", "the control trigger fired (MJX pass 1)", _SIM),
        Column("control_trigger_time_s", _F64, "s", "control trigger time, NaN without"),
        Column("steady", _B, "", "the control trigger fired on collinear capture points (steady fall)"),
        Column("support_at_push", _S, "", "soles on the floor when the push began (MJX pass 1): double, left, right, "
               "none (the gait's support phase)", _SIM),
        Column("support_at_control", _S, "", "soles on the floor at the control trigger, the support the planner "
               "plans from: double, left, right, none; empty without a control trigger", _SIM),
        Column("late", _B, "", "plan tier: the robot would land before the control trigger", _PLAN_ONLY),
        Column("n_safe_regions", _I32, "", "number of safe fall regions at the control trigger"),
        Column("unavoidable", _B, "", "no safe fall region (planner)"),
        Column("strategy", _S, "", "chosen strategy: NA, LL, LR, TS-L, TS-R; empty without a plan"),
        Column("chosen_candidate", _I32, "", "index of the chosen candidate, -1 without a plan"),
        Column("step_target_x_m", _F64, "m", "chosen step target (sole centre) x, world frame; NaN unless a step"),
        Column("step_target_y_m", _F64, "m", "chosen step target (sole centre) y, world frame; NaN unless a step"),
        Column("predicted_direction_deg", _F64, "deg", "planner's predicted fall direction of the chosen candidate"),
        Column("predicted_time_s", _F64, "s", "planner's predicted touchdown time"),
        Column("predicted_score", _F64, "", "score of the chosen candidate (<= 1: safe over its error cone; "
               "above: 1 + its direction's own score; inf: no safe region)"),
        Column("predicted_safe", _B, "", "the chosen candidate's score is <= 1 (safe over its error cone)"),
        Column("na_direction_deg", _F64, "deg", "predicted fall direction under No Action"),
        Column("na_score", _F64, "", "score of No Action"),
        Column("na_predicted_safe", _B, "", "No Action's score is <= 1"),
        Column("partial_shaping", _B, "", "the chosen candidate's predicted direction unsafe but a safe region "
               "exists: partial inertia shaping"),
        Column("desired_direction_deg", _F64, "deg", "direction inertia shaping steers towards"),
        Column("step_refined", _B, "", "the chosen step's target was refined off the grid (planner refine_steps)"),
        Column("candidate_direction_deg", pa.list_(_F32), "deg", "every candidate's predicted fall direction"),
        Column("candidate_score", pa.list_(_F32), "", "every candidate's score (inf where invalid)"),
        Column("candidate_valid", pa.list_(_B), "", "every candidate's validity"),
        *_outcome_columns("baseline", "MJX pass 1, no controller (No Action)"),
        *_outcome_columns("controller", "MJX pass 2, the plan executed"),
        Column("rescued", _B, "", "baseline hit an object, the controller is harmless (fell without a hit, or "
               "caught)", _SIM),
        Column("harmed", _B, "", "baseline hit no object, the controller hit one", _SIM),
        Column("prediction_error_deg", _F64, "deg", "wrap(predicted - controller actual direction) of the chosen "
               "strategy, NaN unless both", _SIM),
        Column("na_prediction_error_deg", _F64, "deg", "wrap(No Action predicted - baseline actual direction), NaN "
               "unless both", _SIM),
        Column("oracle_n_simulated", _I32, "", "oracle: candidates simulated in MJX (every one the executor can "
               "run, the planner's rejected ones included)", _ORACLE),
        Column("oracle_n_planner_valid", _I32, "", "oracle: candidates the planner allowed", _ORACLE),
        Column("oracle_n_harmless", _I32, "", "oracle: harmless candidates (no hit, neither delayed nor diverged)",
               _ORACLE),
        Column("oracle_any_harmless", _B, "", "oracle: some candidate is harmless", _ORACLE),
        Column("rescuable", _B, "", "oracle: the baseline hit an object and some candidate is harmless", _ORACLE),
        Column("oracle_best_candidate", _I32, "", "oracle: best candidate (harmless, lowest actual score), -1 if none "
               "simulated", _ORACLE),
        Column("oracle_best_strategy", _S, "", "oracle: strategy of the best candidate, empty if none", _ORACLE),
        Column("oracle_step_target_x_m", _F64, "m", "oracle: best candidate's step target x, NaN unless a step", _ORACLE),
        Column("oracle_step_target_y_m", _F64, "m", "oracle: best candidate's step target y, NaN unless a step", _ORACLE),
        Column("oracle_best_harmless", _B, "", "oracle: the best candidate is harmless", _ORACLE),
        Column("oracle_best_rejected", _S, "", "oracle: why the planner rejected the best candidate, empty if it "
               "allowed it", _ORACLE),
        Column("planner_choice_harmless", _B, "", "oracle: the planner's chosen candidate, simulated, is harmless",
               _ORACLE),
        Column("planner_regret", _B, "", "oracle: the planner's choice is harmful while some candidate is harmless",
               _ORACLE),
        Column("oracle_candidate_status", pa.list_(_S), "", "oracle: every candidate's status (empty: not simulated)",
               _ORACLE),
        Column("oracle_candidate_direction_deg", pa.list_(_F32), "deg", "oracle: every candidate's MJX fall "
               "direction (NaN without a fall)", _ORACLE),
        Column("oracle_candidate_score", pa.list_(_F32), "", "oracle: score of every candidate's actual direction "
               "(0 caught, inf not simulated, delayed or diverged)", _ORACLE),
        Column("oracle_candidate_harmless", pa.list_(_B), "", "oracle: every candidate's harmlessness in MJX", _ORACLE),
        Column("oracle_candidate_hit", pa.list_(_B), "", "oracle: every candidate hit an object in MJX", _ORACLE),
        Column("oracle_candidate_rejected", pa.list_(_S), "", "oracle: why the planner rejected each candidate "
               "(single_support, stance_off_floor, not_allowable, incomplete; empty if allowed)", _ORACLE),
    ]
)

#: Columns a shard holds only when its rows carry them (appended after COLUMNS).
OPTIONAL_COLUMNS: tuple[Column, ...] = (
    Column("controller_variant", _S, "", "controller variant (mjxfall.sim.validate.CONTROLLER_VARIANTS): none, "
           "placement, partial, all; rows (push_id, controller_variant)", _SIM),
    Column("walk_speed_mps", _F64, "m/s", "walking speed of the gait the push interrupted (controller.pre_fall = "
           "'walk')", _SIM),
    Column("gait_next_step_foot", _S, "", "the foot the gait would have put down next after the push began: left, "
           "right; empty after its last step", _SIM),
    Column("gait_next_step_x_m", _F64, "m", "where the gait's next footstep would have been (sole centre, as planned, "
           "world frame) x; NaN after its last step", _SIM),
    Column("gait_next_step_y_m", _F64, "m", "... y", _SIM),
)

PARTITION_COLUMNS: tuple[Column, ...] = (
    Column("model", _S, "", "robot model name (hive partition)"),
    Column("scene", _S, "", "scene name (hive partition)"),
    Column("planner_variant", _S, "", "planner variant name (hive partition)"),
)


def columns_for(tier: str, extra: Optional[list[Column]] = None) -> list[Column]:
    return [c for c in COLUMNS if tier in c.tiers] + list(extra or [])


def schema_for(tier: str, metadata: dict, extra: Optional[list[Column]] = None) -> pa.Schema:
    fields = [
        pa.field(c.name, c.type, metadata={b"unit": c.unit.encode(), b"description": c.description.encode()})
        for c in columns_for(tier, extra)
    ]
    return pa.schema(fields, metadata={META_KEY: json.dumps(metadata, sort_keys=True).encode()})


# --------------------------------------------------------------------------
# Versions and device


def versions() -> dict[str, str]:
    from importlib import metadata as md

    out = {}
    for dist in ("mjxfall", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "pyarrow", "pandas"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = ""
    return out


def device_info() -> dict:
    import jax

    devices = jax.local_devices()
    return {"platform": devices[0].platform, "kind": devices[0].device_kind, "count": len(devices)}


# --------------------------------------------------------------------------
# Dataset folder


def read_manifest(out: str | pathlib.Path) -> Optional[dict]:
    path = pathlib.Path(out) / MANIFEST
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        raise StoreError(f"{path}: unreadable manifest; remove the folder or pass --force") from None


def check_out_dir(out: str | pathlib.Path, config: ResolvedSweep, force: bool = False) -> str:
    """Check that ``out`` can take this config's dataset, writing nothing.

    Returns:
      "new" (absent or empty), "resume" (same config) or "replace" (another
      config, ``force``).

    Raises:
      StoreError: ``out`` is a file, a non-dataset folder with files, or a
        dataset of another config without ``force``.
    """
    out = pathlib.Path(out)
    if out.exists() and not out.is_dir():
        raise StoreError(f"--out: {out} is a file, not a folder")
    if not out.exists() or not any(out.iterdir()):
        return "new"
    manifest = read_manifest(out)
    if manifest is None:
        raise StoreError(f"--out: {out} is not empty and holds no mjxfall dataset ({MANIFEST}); choose another folder")
    if manifest.get("config_sha256") == config.sha256:
        try:  # the recorded config parses back into the same typed config
            same = ResolvedSweep.from_manifest(manifest, where=str(out / MANIFEST)).config == config.config
        except ConfigError as exc:
            raise StoreError(f"--out: {exc}; remove the folder or pass --force") from None
        if not same:
            raise StoreError(f"--out: {out / MANIFEST}: its config differs from this one with the same sha256; "
                             f"remove the folder or pass --force")
        return "resume"
    if force:
        return "replace"
    raise StoreError(
        f"--out: {out} holds the dataset of another config (sha256 {str(manifest.get('config_sha256'))[:12]}, "
        f"from {manifest.get('source', '?')}; this one is {config.sha256[:12]}): pass --force to replace it, or "
        f"choose another --out"
    )


def prepare(out: str | pathlib.Path, config: ResolvedSweep, force: bool = False, *,
            extra: Optional[dict] = None) -> str:
    """Make ``out`` ready for this config's dataset (see :func:`check_out_dir`) and write the manifest.

    Removes stale temporary files of an interrupted run; with ``force``
    removes the whole old dataset first.
    """
    out = pathlib.Path(out)
    state = check_out_dir(out, config, force)
    if state == "resume" and force:
        state = "replace"
    if state == "replace":
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    remove_temporaries(out)
    if state != "resume" or read_manifest(out) is None:
        write_text_atomic(out / MANIFEST, json.dumps(manifest_for(config, extra), indent=1, sort_keys=True) + "\n")
        os.chmod(out / MANIFEST, 0o644)
    return state


def manifest_for(config: ResolvedSweep, extra: Optional[dict] = None) -> dict:
    """The manifest of a config's dataset: its JSON (from the typed config), sha256, source, versions, device."""
    return {
        "format": 1,
        "config_sha256": config.sha256,
        "config": config.json_data(),
        "source": config.source,
        "tier": config.tier,
        "versions": versions(),
        "device": device_info(),
        **(extra or {}),
    }


def metadata_for_shard(config: ResolvedSweep, shard_id: str) -> dict:
    """A shard file's schema metadata (key ``mjxfall``): the config JSON, its sha256, tier, shard id, versions,
    device."""
    return {
        "format": 1,
        "config": config.json_data(),
        "config_sha256": config.sha256,
        "tier": config.tier,
        "shard": shard_id,
        "versions": versions(),
        "device": device_info(),
    }


@dataclasses.dataclass(frozen=True)
class Manifest:
    """A dataset's manifest, typed: its config (parsed back and hash-checked), versions and device."""

    config: ResolvedSweep
    versions: dict
    device: dict

    @classmethod
    def from_json(cls, manifest: dict, where: str = MANIFEST) -> "Manifest":
        """Raises ConfigError: the recorded config does not parse or does not hash to its sha256."""
        return cls(ResolvedSweep.from_manifest(manifest, where=where), dict(manifest.get("versions") or {}),
                   dict(manifest.get("device") or {}))


def load_manifest(out: str | pathlib.Path) -> Optional[Manifest]:
    """The typed manifest of the dataset in ``out`` (None without one).

    Raises:
      StoreError: unreadable, or its config does not parse back (another mjxfall version).
    """
    manifest = read_manifest(out)
    if manifest is None:
        return None
    try:
        return Manifest.from_json(manifest, where=str(pathlib.Path(out) / MANIFEST))
    except ConfigError as exc:
        raise StoreError(str(exc)) from None


@dataclasses.dataclass(frozen=True)
class Dataset:
    """A dataset folder, as a sweep writes it (``mjxfall.sweep.backends.DatasetFolder``).

    Picklable (Ray tasks): it travels with its absolute path.
    """

    path: pathlib.Path

    def __post_init__(self):
        object.__setattr__(self, "path", pathlib.Path(self.path))

    def check(self, config: ResolvedSweep, force: bool = False) -> str:
        return check_out_dir(self.path, config, force)

    def prepare(self, config: ResolvedSweep, force: bool = False) -> str:
        return prepare(self.path, config, force)

    def done(self, config: ResolvedSweep, shard) -> bool:
        return shard_done(self.path, shard.relpath, config.sha256)

    def write(self, config: ResolvedSweep, shard, frame: pd.DataFrame) -> pathlib.Path:
        """The shard's rows (``mjxfall.sweep.grid.Shard``), with the optional columns they carry."""
        extra = [c for c in OPTIONAL_COLUMNS if c.name in frame.columns]
        return write_shard(self.path, shard.relpath, frame, config.tier, metadata_for_shard(config, shard.id),
                           extra=extra)

    def __reduce__(self):
        return (Dataset, (self.path.resolve(),))


def remove_temporaries(out: str | pathlib.Path) -> int:
    """Delete leftover temporary shard files (``.*.tmp*``) of an interrupted run."""
    n = 0
    for p in pathlib.Path(out).rglob(".*.tmp*"):
        if p.is_file():
            p.unlink(missing_ok=True)
            n += 1
    return n


def shard_done(out: str | pathlib.Path, relpath: str, config_sha256: str) -> bool:
    """The shard file exists, is readable and belongs to this config."""
    path = pathlib.Path(out) / relpath
    if not path.is_file():
        return False
    try:
        meta = pq.read_schema(path).metadata or {}
        return json.loads(meta.get(META_KEY, b"{}")).get("config_sha256") == config_sha256
    except Exception:  # a corrupt file is redone
        return False


def write_shard(out: str | pathlib.Path, relpath: str, frame: pd.DataFrame, tier: str, metadata: dict,
                extra: Optional[list[Column]] = None) -> pathlib.Path:
    """Write one shard's rows atomically (temporary sibling, then rename)."""
    schema = schema_for(tier, metadata, extra)
    missing = [n for n in schema.names if n not in frame.columns]
    if missing:
        raise ValueError(f"shard {relpath}: missing columns {missing}")
    table = pa.Table.from_pandas(frame[schema.names], schema=schema, preserve_index=False)
    path = pathlib.Path(out) / relpath
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")
        os.chmod(tmp, 0o644)  # mkstemp makes it private
    return path


# --------------------------------------------------------------------------
# Reading


def shard_files(out: str | pathlib.Path) -> list[pathlib.Path]:
    return sorted(p for p in pathlib.Path(out).rglob("*.parquet") if not any(part.startswith((".", "_")) for part in p.relative_to(out).parts))


def read_dataset(out: str | pathlib.Path) -> pd.DataFrame:
    """The whole dataset as one DataFrame, rows in push_id order, partition columns as strings."""
    out = pathlib.Path(out)
    files = shard_files(out)
    if not files:
        raise StoreError(f"{out}: no shard files (*.parquet) here")
    import pyarrow.dataset as ds

    dataset = ds.dataset(out, format="parquet", partitioning="hive")
    frame = dataset.to_table().to_pandas()
    for c in PARTITIONS:
        if c in frame.columns:
            frame[c] = frame[c].astype(str)
    return frame.sort_values("push_id", kind="stable").reset_index(drop=True)


def units(out: str | pathlib.Path) -> dict[str, str]:
    """Column -> unit, from the first shard's field metadata."""
    schema = pq.read_schema(shard_files(out)[0])
    return {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in schema}


def shard_metadata(path: str | pathlib.Path) -> dict:
    return json.loads((pq.read_schema(path).metadata or {})[META_KEY])


__all__ = [
    "COLUMNS",
    "Column",
    "Dataset",
    "MANIFEST",
    "Manifest",
    "OPTIONAL_COLUMNS",
    "PARTITION_COLUMNS",
    "STATUS_LABELS",
    "StoreError",
    "check_out_dir",
    "load_manifest",
    "metadata_for_shard",
    "prepare",
    "read_dataset",
    "read_manifest",
    "shard_done",
    "write_shard",
]
