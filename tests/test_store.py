"""mjxfall.store without simulation: schema, atomic shard files, manifest (typed, hash-checked), resume, refusal."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from mjxfall import store
from mjxfall.sweep.config import ConfigError, PlannerVariant, ResolvedSweep, RolloutTable, make_resolved
from mjxfall.sweep.grid import plan_shards


def synthetic_config(name="s", forces=(300.0, 450.0), chunk=3, tier="plan", objects=(), controller="placement",
                     directions=(0.0, 90.0), scene="empty") -> ResolvedSweep:
    """A resolved config without loading a model (its file hashes are made up): one model, one scene."""
    data = {
        "format": 1,
        "sweep": {"name": name, "tier": tier, "chunk_size": chunk, "seed": 0},
        "grid": {"directions_deg": list(directions), "forces_n": list(forces), "durations_s": [0.1], "heights_m": [],
                 "direction_jitter_deg": 0.0, "force_jitter_n": 0.0, "controller_variants": []},
        "models": [{"name": "asimo_like", "spec": "models/asimo_like.toml", "spec_sha256": "0" * 64,
                    "mjcf_sha256": "1" * 64, "com_height_m": 0.68, "robot_radius_m": 0.3, "height_m": 1.3,
                    "timestep_s": 0.005}],
        "scenes": [{"name": scene, "file": None, "reach_factor": 1.5, "objects": list(objects)}],
        "planner_variants": [PlannerVariant(name="default").model_dump(mode="json")],
        "rollout": RolloutTable().resolved().model_dump(mode="json"),
        "controller": {"variant": controller},
    }
    return make_resolved(data, "test.toml")


_config = synthetic_config


def _frame(shard, n_candidates=3):
    n = shard.size
    cols = {}
    for c in store.columns_for("plan"):
        if c.name == "push_id":
            cols[c.name] = np.arange(shard.lo, shard.hi, dtype=np.int64)
        elif c.name == "shard":
            cols[c.name] = [shard.id] * n
        elif str(c.type).startswith("list"):
            inner = str(c.type)
            cols[c.name] = [np.zeros(n_candidates, bool if "bool" in inner else np.float32)] * n
        elif str(c.type) == "string":
            cols[c.name] = ["NA"] * n
        elif str(c.type) == "bool":
            cols[c.name] = np.zeros(n, bool)
        elif str(c.type).startswith("int"):
            cols[c.name] = np.zeros(n, np.int32)
        else:
            cols[c.name] = np.linspace(0, 1, n)
    return pd.DataFrame(cols)


def test_shards_are_deterministic_and_cover_the_grid():
    cfg = _config()
    shards = plan_shards(cfg)
    assert [(s.lo, s.hi) for s in shards] == [(0, 3), (3, 4)]
    assert [s.relpath for s in shards] == [
        "model=asimo_like/scene=empty/planner_variant=default/part-00000.parquet",
        "model=asimo_like/scene=empty/planner_variant=default/part-00001.parquet",
    ]
    assert plan_shards(_config()) == shards
    assert _config().sha256 == cfg.sha256 and _config(forces=(300.0, 451.0)).sha256 != cfg.sha256


def test_write_read_metadata_resume_and_refusal(tmp_path):
    cfg = _config()
    out = tmp_path / "ds"
    assert store.check_out_dir(out, cfg) == "new" and not out.exists()
    assert store.prepare(out, cfg) == "new"
    manifest = json.loads((out / store.MANIFEST).read_text())
    assert manifest["config_sha256"] == cfg.sha256 and manifest["config"] == cfg.json_data()
    assert store.load_manifest(out).config == cfg  # parsed back into the same typed config
    shards = plan_shards(cfg)
    path = store.Dataset(out).write(cfg, shards[0], _frame(shards[0]))
    assert not [p for p in out.rglob(".*")], "a temporary file remains"
    schema = pq.read_schema(path)
    assert schema.field("push_force_n").metadata[b"unit"] == b"N"
    assert schema.field("candidate_direction_deg").metadata[b"unit"] == b"deg"
    meta = store.shard_metadata(path)
    assert meta["config_sha256"] == cfg.sha256 and meta["shard"] == shards[0].id and meta["tier"] == "plan"
    assert ResolvedSweep.from_manifest(meta).config == cfg.config  # (a shard file does not record the source)
    assert store.Dataset(out).done(cfg, shards[0]) and not store.Dataset(out).done(cfg, shards[1])
    assert store.shard_done(out, shards[0].relpath, cfg.sha256)
    assert not store.shard_done(out, shards[1].relpath, cfg.sha256)
    assert not store.shard_done(out, shards[0].relpath, "0" * 64)
    frame = store.read_dataset(out)
    assert frame["push_id"].tolist() == [0, 1, 2] and set(frame["scene"]) == {"empty"}
    # A leftover temporary file of a killed write is removed on resume; the finished shard stays.
    stale = path.parent / ".part-00001.parquet.abc.tmp.parquet"
    stale.write_bytes(b"partial")
    assert store.prepare(out, cfg) == "resume"
    assert not stale.exists() and path.is_file()
    # Another config: refused, nothing touched; --force replaces.
    other = _config(forces=(300.0, 600.0))
    with pytest.raises(store.StoreError, match="another config"):
        store.prepare(out, other)
    assert path.is_file()
    assert store.prepare(out, other, force=True) == "replace"
    assert not path.exists() and store.read_manifest(out)["config_sha256"] == other.sha256


def test_refuses_a_folder_that_is_not_a_dataset(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(store.StoreError, match="holds no mjxfall dataset"):
        store.prepare(tmp_path, _config(), force=True)
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_missing_columns_are_an_error(tmp_path):
    cfg = _config()
    shard = plan_shards(cfg)[0]
    with pytest.raises(ValueError, match="missing columns"):
        store.write_shard(tmp_path, shard.relpath, _frame(shard).drop(columns=["strategy"]), "plan", {})
    assert not list(tmp_path.rglob("*.parquet"))


def test_readme_documents_every_column():
    import pathlib

    readme = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    for c in list(store.COLUMNS) + list(store.OPTIONAL_COLUMNS) + list(store.PARTITION_COLUMNS):
        assert f"| `{c.name}` |" in readme, c.name


def test_the_config_json_round_trips_and_its_hash_is_checked(tmp_path):
    """The recorded JSON parses back into the same typed config, byte for byte; a changed config is refused."""
    cfg = _config()
    again = ResolvedSweep.from_json(cfg.json(), cfg.sha256, cfg.source)
    assert again == cfg and again.json() == cfg.json()
    assert pickle.loads(pickle.dumps(cfg)) == cfg  # Ray tasks: pickled as its JSON
    assert cfg.with_tier("validate").tier == "validate" and cfg.with_tier("validate").sha256 != cfg.sha256
    data = cfg.json_data()
    data["grid"]["forces_n"] = [300.0, 451.0]
    with pytest.raises(ConfigError, match="does not hash to its sha256"):
        ResolvedSweep.from_json(data, cfg.sha256)
    data["grid"]["touchdown_margin_s"] = 0.1
    with pytest.raises(ConfigError, match=r"grid.touchdown_margin_s: unknown field"):
        ResolvedSweep.from_json(data, cfg.sha256)
    # A manifest edited by hand (same sha256, another config) is refused on resume.
    out = tmp_path / "ds"
    store.prepare(out, cfg)
    manifest = json.loads((out / store.MANIFEST).read_text())
    manifest["config"]["sweep"]["seed"] = 1
    (out / store.MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(store.StoreError, match="does not hash"):
        store.check_out_dir(out, cfg)
    with pytest.raises(store.StoreError, match="does not hash"):
        store.load_manifest(out)


def test_dataset_pickles_with_its_absolute_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    dataset = store.Dataset("out/x")
    assert str(dataset.path) == "out/x"  # messages keep the user's spelling
    assert pickle.loads(pickle.dumps(dataset)).path == tmp_path / "out" / "x"  # a Ray worker's cwd may differ


def test_status_descriptions_name_every_status():
    text = next(c.description for c in store.COLUMNS if c.name == "controller_status")
    for label in store.STATUS_LABELS:
        assert label in text
