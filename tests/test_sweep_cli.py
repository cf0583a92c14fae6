"""mjxfall sweep: config validation, plan-tier datasets, resume, reruns, interruption (SIGKILL).

Every plan-tier sweep here uses the Figure 1 scene (4 objects) and 8 pushes
per chunk, so one compiled planner program serves the whole module (and the
subprocess of the interruption test finds it in the persistent cache).
"""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

from mjxfall import store
from mjxfall.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENE = ROOT / "sweeps" / "figure1_scene.toml"
CHUNK = 8

PLAN_TOML = f"""
[sweep]
name = "cli_plan"
tier = "plan"
chunk_size = {CHUNK}

[grid]
directions_deg = {{start = 0, stop = 360, step = 90}}
forces_n = [300.0, 450.0, 1.0e7]
durations_s = [0.1]
scenes = ["{SCENE}"]
"""

#: A validate-tier sweep of a walking robot (only resolved here: its bad variants never run).
WALK_TOML = PLAN_TOML.replace('tier = "plan"', 'tier = "validate"').replace("durations_s = [0.1]", (
    "durations_s = [0.1]\npush_times_s = [2.2]")) + """
[rollout]
horizon_s = 1.5
max_time_s = 3.0

[controller]
pre_fall = "walk"
pre_fall_params = {n_steps = 4}
"""


def _write(tmp: pathlib.Path, name: str, text: str) -> pathlib.Path:
    path = tmp / name
    path.write_text(text)
    return path


def _run(args, capsys):
    rc = main(list(map(str, args)))
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("sweep_cli")


@pytest.fixture(scope="module")
def plan_config(workdir):
    return _write(workdir, "plan.toml", PLAN_TOML)


@pytest.fixture(scope="module")
def plan_dataset(workdir, plan_config):
    out = workdir / "plan_a"
    rc = main(["sweep", str(plan_config), "--out", str(out), "--quiet"])
    assert rc == 0
    return out


def test_plan_dataset_schema_and_units(plan_dataset):
    frame = store.read_dataset(plan_dataset)
    assert len(frame) == 12
    expected = [c.name for c in store.columns_for("plan")] + list(store.PARTITIONS)
    assert list(frame.columns) == expected
    assert frame["push_id"].tolist() == list(range(12))
    assert set(frame["scene"]) == {"figure1"} and set(frame["model"]) == {"asimo_like"}
    # Field metadata: units as documented.
    units = store.units(plan_dataset)
    doc = {c.name: c.unit for c in store.COLUMNS}
    for name, unit in units.items():
        assert unit == doc[name], name
    assert units["push_direction_deg"] == "deg" and units["push_force_n"] == "N" and units["push_duration_s"] == "s"
    # Schema metadata: config and hash, versions, device.
    files = store.shard_files(plan_dataset)
    assert [p.name for p in files] == ["part-00000.parquet", "part-00001.parquet"]
    meta = store.shard_metadata(files[0])
    manifest = store.read_manifest(plan_dataset)
    assert meta["config_sha256"] == manifest["config_sha256"] and len(meta["config_sha256"]) == 64
    assert meta["config"]["grid"]["forces_n"] == [300.0, 450.0, 1.0e7]
    assert meta["versions"]["mjxfall"] and meta["versions"]["jax"] and meta["device"]["platform"]
    assert meta["shard"] == "asimo_like/figure1/default/00000"
    # The plan tier's values: pushes in grid order (direction slowest), falls planned.
    assert frame["push_direction_deg"].tolist()[:3] == [0.0, 0.0, 0.0]
    assert frame["push_force_n"].tolist()[:3] == [300.0, 450.0, 1.0e7]
    assert frame["fall_triggered"].any()
    falls = frame[frame["fall_triggered"]]
    assert (falls["strategy"] != "").all() and (falls["chosen_candidate"] >= 0).all()
    assert all(len(v) == 39 for v in frame["candidate_score"])


def test_readable_by_duckdb_and_polars(plan_dataset):
    duckdb = pytest.importorskip("duckdb")
    pl = pytest.importorskip("polars")
    pattern = str(plan_dataset / "**" / "*.parquet")
    reference = store.read_dataset(plan_dataset)
    con = duckdb.connect()
    db = con.execute(
        f"SELECT push_id, push_force_n, strategy, scene, model FROM read_parquet('{pattern}', hive_partitioning = true) "
        "ORDER BY push_id"
    ).df()
    assert db["push_id"].tolist() == reference["push_id"].tolist()
    assert db["strategy"].tolist() == reference["strategy"].tolist()
    assert set(db["scene"]) == {"figure1"}
    lf = pl.read_parquet(pattern, hive_partitioning=True).sort("push_id")
    assert lf["push_id"].to_list() == reference["push_id"].to_list()
    assert lf["push_force_n"].to_list() == reference["push_force_n"].tolist()
    assert set(lf["planner_variant"].to_list()) == {"default"}
    assert lf.height == 12 and "candidate_score" in lf.columns


def test_resume_skips_finished_shards(plan_dataset, plan_config, capsys):
    before = {p: p.stat().st_mtime_ns for p in store.shard_files(plan_dataset)}
    rc, out, err = _run(["sweep", plan_config, "--out", plan_dataset, "--quiet"], capsys)
    assert rc == 0, err
    assert "0 run, 2 already done" in " ".join(out.split())
    assert {p: p.stat().st_mtime_ns for p in store.shard_files(plan_dataset)} == before


def test_rerun_gives_identical_data(plan_dataset, plan_config, workdir):
    again = workdir / "plan_b"
    assert main(["sweep", str(plan_config), "--out", str(again), "--quiet"]) == 0
    pd.testing.assert_frame_equal(store.read_dataset(plan_dataset), store.read_dataset(again))
    # --force starts over and gives the same rows again.
    assert main(["sweep", str(plan_config), "--out", str(again), "--quiet", "--force"]) == 0
    pd.testing.assert_frame_equal(store.read_dataset(plan_dataset), store.read_dataset(again))


# --------------------------------------------------------------------------
# The resolved config: its sha256 identifies the dataset

#: ``load_sweep(path, tier).sha256`` of the bundled sweeps (the typed config module reproduced the untyped
#: one's JSON byte for byte; recorded again when the rest test became a displacement test, when the full
#: controller became the default, when the ASIMO-like spec gained its single-support figures, and when
#: benchmarks/sweep_10k.toml took the default controller, and when the planner gained its error cones,
#: ``[planner] score_margins_deg``): datasets resume
#: only while these hold, so they change only on purpose, with the config schema or the model files.
BUNDLED_SHA256 = {
    ("sweeps/quick.toml", None): "c151b9b16ce3644259ea0cebc03fcfe1f315114422533e4f358625d4f83901f7",
    ("sweeps/quick.toml", 'plan'): "a2d5442db266ab6aa235911226da9ddb37879bfd5f4fc6cdde1b93dfb1c2d793",
    ("sweeps/quick.toml", 'oracle'): "fbd95d091569ea7c9b493ef9c3ed2c791c08ea0f6f4d334a5a9c5b4b3f1ce15e",
    ("sweeps/paper_scene.toml", None): "441e44775e53aa36e320b9763df23a32ff66e6c0283bf0f86a7f11a75564d507",
    ("sweeps/paper_scene.toml", 'plan'): "f5011c7edb4f74c98852f3b8f32e232e6c428ffe9f02bbf7cf4716048403f4b3",
    ("sweeps/paper_scene.toml", 'oracle'): "f0a17c115d21bc9747c0dce5d7cedb6824f23ffb1fc060a6a0565ebe3599fc2f",
    ("benchmarks/sweep_10k.toml", None): "f9ccf6d189f87d31d0244e7e2a2b94facdeed475b9a669a5052f63d3e42d872e",
    ("benchmarks/sweep_10k.toml", 'plan'): "cdeb418f388e3c941b259a2cc66ccbf5223450a0933985bff38945ce6d2d884e",
    ("benchmarks/sweep_10k.toml", 'oracle'): "18325a662d54bd2fb9ffc8b0b5edfab138ac8d06ab0f42dd3d9e4462daeb45c5",
}


@pytest.mark.parametrize("path, tier", sorted(BUNDLED_SHA256, key=str))
def test_bundled_sweeps_keep_their_sha256(path, tier):
    from mjxfall.sweep.config import ResolvedSweep, load_sweep

    config = load_sweep(ROOT / path, tier)
    assert config.sha256 == BUNDLED_SHA256[path, tier], f"{path}: the resolved config's JSON changed"
    again = ResolvedSweep.from_json(config.json(), config.sha256, config.source)  # what a report reads back
    assert again == config and again.json() == config.json()


def test_resolved_config_by_attribute(plan_config):
    from mjxfall.sweep.config import load_sweep

    config = load_sweep(plan_config)
    assert config.tier == "plan" and config.chunk_size == CHUNK and config.sweep.seed == 0
    assert config.grid.forces_n == (300.0, 450.0, 1.0e7) and config.grid.n_pushes == 12
    assert config.config.n_scenarios == 12 and [m.name for m in config.models] == ["asimo_like"]
    assert config.scenes[0].name == "figure1" and config.scenes[0].object_array().shape == (4, 3)
    assert config.planner_variants[0].name == "default" and config.rollout.max_time_s == 3.5
    with pytest.raises(Exception, match="frozen"):
        config.grid.forces_n = (1.0,)


def test_planner_pendulum_kernel_enters_the_config_only_when_set(workdir):
    """``[planner] pendulum``: "auto" (the default) leaves the resolved JSON as it was; a named kernel enters it
    and reaches the kernels' PlannerConfig."""
    from mjxfall.sweep.config import load_sweep

    default = load_sweep(_write(workdir, "kernel_auto.toml", PLAN_TOML + '\n[planner]\npendulum = "auto"\n'))
    assert '"pendulum"' not in default.json() and default.planner_variants[0].to_config().pendulum == "auto"
    named = load_sweep(_write(workdir, "kernel_pallas.toml", PLAN_TOML + '\n[planner]\npendulum = "pallas"\n'))
    assert '"pendulum":"pallas"' in named.json() and named.sha256 != default.sha256
    assert named.planner_variants[0].to_config().pendulum == "pallas"


def test_lateral_fall_margin_enters_the_config_only_when_set(workdir):
    """``[planner] lateral_fall_margin``: 0 (the default) leaves the resolved JSON, and so the bundled datasets'
    identity, as it was; a margin enters it and reaches the kernels' PlannerConfig."""
    from mjxfall.sweep.config import load_sweep

    plain = load_sweep(_write(workdir, "lateral_none.toml", PLAN_TOML))
    zero = load_sweep(_write(workdir, "lateral_zero.toml", PLAN_TOML + '\n[planner]\nlateral_fall_margin = 0.0\n'))
    assert '"lateral_fall_margin"' not in zero.json() and zero.sha256 == plain.sha256
    set_ = load_sweep(_write(workdir, "lateral_set.toml", PLAN_TOML + '\n[planner]\nlateral_fall_margin = 0.06\n'))
    assert '"lateral_fall_margin":0.06' in set_.json() and set_.sha256 != plain.sha256
    assert float(set_.planner_variants[0].to_config().lateral_fall_margin) == pytest.approx(0.06)


# --------------------------------------------------------------------------
# Bad input: one line, exit 2, nothing written.

BAD = {
    "unknown_key": (PLAN_TOML.replace("chunk_size", "chunk_sise"), "sweep.chunk_sise: unknown field"),
    "wrong_type": (PLAN_TOML.replace(f"chunk_size = {CHUNK}", 'chunk_size = "eight"'), "sweep.chunk_size"),
    "negative_force": (PLAN_TOML.replace("forces_n = [300.0,", "forces_n = [-300.0,"), "grid.forces_n[0]"),
    "empty_grid": (PLAN_TOML.replace("durations_s = [0.1]", "durations_s = []"), "grid.durations_s: empty"),
    "empty_range": (PLAN_TOML.replace("stop = 360", "stop = 0"), "grid.directions_deg: empty"),
    "unknown_model": (PLAN_TOML.replace("[grid]", '[grid]\nmodels = ["models/no_such_robot.toml"]'),
                      "grid.models[0]: no such robot spec file"),
    "bad_tier": (PLAN_TOML.replace('tier = "plan"', 'tier = "fast"'), "sweep.tier"),
    "zero_duration": (PLAN_TOML.replace("durations_s = [0.1]", "durations_s = [0.0]"), "grid.durations_s[0]"),
    "object_on_robot": (PLAN_TOML.replace(f'scenes = ["{SCENE}"]', 'scenes = [{name = "x", objects = [{x = 0.1, '
                                          'y = 0.0, radius = 0.2}]}]'), "grid.scenes[0].objects[0]"),
    "push_above_robot": (PLAN_TOML.replace("durations_s = [0.1]", "durations_s = [0.1]\nheights_m = [0.9, 4.0]"),
                         "grid.heights_m[1]: a push at 4 m is above model 'asimo_like'"),
    "negative_push_time": (PLAN_TOML.replace("durations_s = [0.1]", "durations_s = [0.1]\npush_times_s = [1.0, -2.0]"),
                           "grid.push_times_s[1]: push times must be in [0, 60] s"),
    "speeds_without_walk": (PLAN_TOML.replace("durations_s = [0.1]", "durations_s = [0.1]\nwalk_speeds_mps = [0.2]"),
                            "grid.walk_speeds_mps: needs controller.pre_fall = 'walk'"),
    "walk_in_plan_tier": (PLAN_TOML + '\n[controller]\npre_fall = "walk"\n',
                          "controller.pre_fall: 'walk' needs the validate or oracle tier"),
    "unknown_walk_param": (WALK_TOML.replace("n_steps = 4", "n_steps = 4, stride = 0.3"),
                           "controller.pre_fall_params.stride: 'walk' takes step_length,"),
    "walk_cap_before_rest": (WALK_TOML.replace("max_time_s = 3.0", "max_time_s = 2.0"),
                             "rollout.max_time_s: the gait's last step lands at 4.20 s"),
    "speed_and_step_length": (WALK_TOML.replace("n_steps = 4", "n_steps = 4, step_length = 0.1").replace(
        "durations_s = [0.1]", "durations_s = [0.1]\nwalk_speeds_mps = [0.1, 0.2]"),
        "controller.pre_fall_params.step_length: set either it or grid.walk_speeds_mps"),
    "bad_pendulum_kernel": (PLAN_TOML + '\n[planner]\npendulum = "triton"\n', "planner.pendulum"),
    "negative_lateral_margin": (PLAN_TOML + '\n[planner]\nlateral_fall_margin = -0.01\n',
                                "planner.lateral_fall_margin"),
    "score_margins_two": (PLAN_TOML + '\n[planner]\nscore_margins_deg = [10, 15]\n', "planner.score_margins_deg"),
    "score_margin_too_wide": (PLAN_TOML + '\n[planner]\nscore_margins_deg = [10, 15, 90]\n',
                              "planner.score_margins_deg[2]"),
    "bad_walk_value": (WALK_TOML.replace("n_steps = 4", "n_steps = 4, single_support_s = -0.6"),
                       "controller.pre_fall: model 'asimo_like': walk: single_support_s must be a positive number"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_config_one_line_no_output(case, tmp_path, capsys):
    text, field = BAD[case]
    cfg = _write(tmp_path, f"{case}.toml", text)
    out = tmp_path / "out"
    rc, _, err = _run(["sweep", cfg, "--out", out], capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"error: {cfg}: ") and field in lines[0], lines[0]
    assert not out.exists()


def test_folder_of_another_config_is_refused(plan_dataset, plan_config, tmp_path, capsys):
    other = _write(tmp_path, "other.toml", PLAN_TOML.replace("1.0e7", "600.0"))
    before = sorted((p, p.stat().st_mtime_ns) for p in plan_dataset.rglob("*"))
    rc, _, err = _run(["sweep", other, "--out", plan_dataset], capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "holds the dataset of another config" in lines[0] and "--force" in lines[0]
    assert sorted((p, p.stat().st_mtime_ns) for p in plan_dataset.rglob("*")) == before


def test_bad_cli_arguments(plan_config, tmp_path, capsys):
    rc, _, err = _run(["sweep", plan_config, "--out", tmp_path / "o", "--tier", "nope"], capsys)
    assert rc == 2 and "--tier" in err and len(err.strip().splitlines()) == 1
    rc, _, err = _run(["sweep", tmp_path / "missing.toml", "--out", tmp_path / "o"], capsys)
    assert rc == 2 and "no such file" in err
    (tmp_path / "afile").write_text("x")
    rc, _, err = _run(["sweep", plan_config, "--out", tmp_path / "afile"], capsys)
    assert rc == 2 and "is a file" in err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------
# Interruption


KILL_TOML = PLAN_TOML.replace('name = "cli_plan"', 'name = "cli_kill"').replace("step = 90", "step = 30").replace(
    "forces_n = [300.0, 450.0, 1.0e7]", "forces_n = [250.0, 300.0, 400.0, 500.0]")  # 48 pushes, 6 shards


def test_sigkill_then_resume_equals_uninterrupted(workdir, capsys):
    cfg = _write(workdir, "kill.toml", KILL_TOML)
    out = workdir / "killed"
    env = {**os.environ, "MJXFALL_SHARD_DELAY_S": "1.5",
           "MJXFALL_CACHE_DIR": os.environ["MJXFALL_CACHE_DIR"]}
    proc = subprocess.Popen([sys.executable, "-m", "mjxfall.cli", "sweep", str(cfg), "--out", str(out), "--quiet"],
                            env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 400
        while time.monotonic() < deadline and proc.poll() is None:
            if out.is_dir() and store.shard_files(out):
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the sweep ended before it could be interrupted"
        assert store.shard_files(out), "no shard file appeared"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    done = len(store.shard_files(out))
    assert 1 <= done < 6
    rc, text, err = _run(["sweep", cfg, "--out", out, "--quiet"], capsys)
    assert rc == 0, err
    assert "resuming" in err and f"{done} already done" in " ".join(text.split())
    assert not [p for p in out.rglob("*") if p.name.startswith(".")], "temporary files remain"
    whole = workdir / "whole"
    assert main(["sweep", str(cfg), "--out", str(whole), "--quiet"]) == 0
    pd.testing.assert_frame_equal(store.read_dataset(out), store.read_dataset(whole))


def test_ray_backend_gives_the_local_dataset(plan_dataset, plan_config, workdir):
    """--backend ray on a local ray.init(num_cpus=2): the same dataset as the local backend.

    Ray is in the dev extra, so this runs wherever ``make test`` does; the
    workers load the planner from the tests' compile cache (conftest exports
    it as MJXFALL_CACHE_DIR).
    """
    out = workdir / "plan_ray"
    rc = main(["sweep", str(plan_config), "--out", str(out), "--quiet", "--backend", "ray", "--ray-cpus", "2"])
    assert rc == 0
    pd.testing.assert_frame_equal(store.read_dataset(plan_dataset), store.read_dataset(out))


def test_sweeps_of_different_configs_share_the_robot_and_mjx_model(plan_config, workdir):
    """The robot is a static argument of the MJX passes (compared by identity): two configs of one model
    share it, and its MJX model, so that a second sweep in a process reuses the first one's compiled passes."""
    from mjxfall.sweep import runner
    from mjxfall.sweep.config import load_sweep

    plan, validate = load_sweep(plan_config), load_sweep(plan_config, tier="validate")
    other = load_sweep(_write(workdir, "plan_other.toml", PLAN_TOML.replace("1.0e7", "600.0")), tier="oracle")
    assert len({plan.sha256, validate.sha256, other.sha256}) == 3
    a, b, c = (runner.context(cfg, 0, 0) for cfg in (plan, validate, other))
    assert a.robot is b.robot is c.robot
    assert a.mx is None and b.mx is not None and b.mx is c.mx


# --------------------------------------------------------------------------
# Stalls

STUCK_CHILD = r"""
import sys, threading
from mjxfall.cli import main
from mjxfall.sweep import runner

real = runner.compute_shard
calls = []

def second_shard_blocks(config, shard, on_stage=None):
    calls.append(shard.id)
    if len(calls) == 2:
        if on_stage is not None:
            on_stage("a deliberately stuck shard")
        threading.Event().wait()  # blocks with the CPU idle, as a deadlocked XLA call does
    return real(config, shard, on_stage)

runner.compute_shard = second_shard_blocks
sys.exit(main(sys.argv[1:]))
"""


def test_stuck_shard_ends_the_sweep_keeping_finished_shards(workdir, capsys):
    from mjxfall.sweep.watchdog import EXIT_STALLED

    cfg = _write(workdir, "stuck.toml", KILL_TOML.replace('name = "cli_kill"', 'name = "cli_stuck"'))
    out = workdir / "stuck"
    proc = subprocess.run([sys.executable, "-c", STUCK_CHILD, "sweep", str(cfg), "--out", str(out), "--quiet",
                           "--stall-timeout", "3"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == EXIT_STALLED, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert lines[-1].startswith("error: shard ") and "stalled: no progress for" in lines[-1], proc.stderr
    assert "waiting on a deliberately stuck shard" in lines[-1] and "1 finished shard kept" in lines[-1]
    assert sum(line.startswith("error:") for line in lines) == 1
    files = store.shard_files(out)
    assert len(files) == 1
    assert len(pd.read_parquet(files[0])) == CHUNK
    assert not [p for p in out.rglob("*") if p.name.startswith(".")], "temporary files remain"
    rc, text, err = _run(["sweep", cfg, "--out", out, "--quiet"], capsys)  # the same command resumes
    assert rc == 0, err
    assert "1 already done" in " ".join(text.split())
    assert len(store.read_dataset(out)) == 48


def test_a_pose_with_the_com_outside_the_soles_is_refused_by_sweep_and_plan(tmp_path, capsys):
    """Soles declared 0.4 m ahead of the feet put the nominal CoM outside them: a sweep (any tier) and
    mjxfall plan --model refuse the model in one line with the fix, exit 2, nothing written."""
    models = ROOT / "models"
    spec = (models / "asimo_like.toml").read_text().replace('model = "asimo_like.xml"', f'model = "{models / "asimo_like.xml"}"')
    for side in ("l", "r"):
        line = f'sole_geom = "{side}_sole"       # a box: its x-y half sizes are the sole rectangle' if side == "l" else \
            f'sole_geom = "{side}_sole"'
        assert line in spec, line
        spec = spec.replace(line, "sole = { center = [0.4, 0.0, -0.1], half_extents = [0.05, 0.05] }", 1)
    (tmp_path / "ahead.toml").write_text(spec)
    cfg = _write(tmp_path, "ahead_sweep.toml", PLAN_TOML.replace("[grid]", f'[grid]\nmodels = ["{tmp_path / "ahead.toml"}"]'))
    out = tmp_path / "out"
    rc, _, err = _run(["sweep", cfg, "--out", out], capsys)
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"error: {cfg}: grid.models[0]: model 'asimo_like': CoM over the soles")
    assert "outside the support polygon" in lines[0] and "; fix: " in lines[0]
    assert not out.exists()
    picture = tmp_path / "plan.png"
    rc, _, err = _run(["plan", "--model", tmp_path / "ahead.toml", "--out", picture], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "--model" in err and "outside the support polygon" in err and not picture.exists()

def test_stall_timeout_must_be_a_number_of_seconds(plan_config, tmp_path, capsys):
    rc, _, err = _run(["sweep", plan_config, "--out", tmp_path / "o", "--stall-timeout", "-1"], capsys)
    assert rc == 2 and "--stall-timeout" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_a_model_mjx_cannot_run_gives_one_line_and_nothing_written(tmp_path, capsys):
    """The ASIMO-like model with the PGS solver, which MuJoCo C runs and MJX does not implement."""
    models = ROOT / "models"
    xml = (models / "asimo_like.xml").read_text()
    assert 'solver="Newton"' in xml
    (tmp_path / "asimo_like.xml").write_text(xml.replace('solver="Newton"', 'solver="PGS"'))
    (tmp_path / "pgs.toml").write_text((models / "asimo_like.toml").read_text())
    cfg = _write(tmp_path, "pgs_sweep.toml", PLAN_TOML.replace('tier = "plan"', 'tier = "validate"').replace(
        "[grid]", f'[grid]\nmodels = ["{tmp_path / "pgs.toml"}"]'))
    out = tmp_path / "out"
    rc, _, err = _run(["sweep", cfg, "--out", out], capsys)
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"error: {cfg}: grid.models[0]: model ") and "cannot run in MJX" in lines[0]
    assert "PGS" in lines[0]
    assert not out.exists()
    rc, _, err = _run(["sweep", cfg, "--out", out, "--tier", "plan", "--quiet"], capsys)  # no MJX at this tier
    assert rc == 0, err
