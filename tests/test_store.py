"""mjxfall.store without simulation: schema, atomic shard files, manifest, resume, refusal."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from mjxfall import store
from mjxfall.sweep.grid import plan_shards
from mjxfall.sweep.sweep_config import make_resolved


def _config(name="s", forces=(300.0, 450.0), chunk=3):
    data = {
        "format": 1,
        "sweep": {"name": name, "tier": "plan", "chunk_size": chunk, "seed": 0},
        "grid": {"directions_deg": [0.0, 90.0], "forces_n": list(forces), "durations_s": [0.1], "heights_m": [],
                 "direction_jitter_deg": 0.0, "force_jitter_n": 0.0},
        "models": [{"name": "asimo_like", "spec": "models/asimo_like.toml", "com_height_m": 0.68}],
        "scenes": [{"name": "empty", "file": None, "reach_factor": 1.5, "objects": []}],
        "planner_variants": [{"name": "default"}],
        "rollout": {},
    }
    return make_resolved(data, "test.toml")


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
    assert manifest["config_sha256"] == cfg.sha256 and manifest["config"] == cfg.data
    shards = plan_shards(cfg)
    meta = {"config_sha256": cfg.sha256, "config": cfg.data, "shard": shards[0].id}
    path = store.write_shard(out, shards[0].relpath, _frame(shards[0]), "plan", meta)
    assert not [p for p in out.rglob(".*")], "a temporary file remains"
    schema = pq.read_schema(path)
    assert schema.field("push_force_n").metadata[b"unit"] == b"N"
    assert schema.field("candidate_direction_deg").metadata[b"unit"] == b"deg"
    assert store.shard_metadata(path)["config_sha256"] == cfg.sha256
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
    for c in list(store.COLUMNS) + list(store.PARTITION_COLUMNS):
        assert f"| `{c.name}` |" in readme, c.name
