"""The validate tier end to end and mjxfall report: schema, diverged rows, HTML (headless Chromium), Markdown.

One small validate-tier sweep (4 pushes in one chunk, 2 objects, a 3.0 s
cap: the shapes of tests/test_validate.py, so the
compiled MJX programs are shared through the persistent cache; the placement
controller, so the oracle tier's 39 candidates run unshaped). Two of the
pushes are absurd (1e7 N) and diverge.
"""

from __future__ import annotations

import pathlib
import re
import shutil
import subprocess
import sys

import jax.monitoring
import numpy as np
import pandas as pd
import pytest

from mjxfall import store
from mjxfall.cli import main
from mjxfall.report import tables

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENE = ROOT / "sweeps" / "figure1_scene.toml"

VALIDATE_TOML = """
[sweep]
name = "report_validate"
tier = "validate"
chunk_size = 4

[grid]
directions_deg = [0.0, 135.0]
forces_n = [400.0, 1.0e7]
durations_s = [0.1]

[[grid.scenes]]
name = "two_objects"
objects = [
  {name = "box", x = 0.8, y = 0.0, radius = 0.15, height = 1.0},
  {name = "post", x = -1.0, y = 1.0, radius = 0.2, height = 1.0},
]

[rollout]
horizon_s = 1.5
max_time_s = 3.0

[controller]
variant = "placement"   # foot placement only: the oracle tier below runs 39 candidates, unshaped on a CPU
"""

PLAN_TOML = f"""
[sweep]
name = "report_plan"
tier = "plan"
chunk_size = 8

[grid]
directions_deg = {{start = 0, stop = 360, step = 90}}
forces_n = [300.0, 450.0]
scenes = ["{SCENE}"]
"""


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("report")


@pytest.fixture(scope="module")
def validate_dataset(workdir):
    cfg = workdir / "validate.toml"
    cfg.write_text(VALIDATE_TOML)
    out = workdir / "validate_ds"
    assert main(["sweep", str(cfg), "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def validate_report(workdir, validate_dataset):
    out = workdir / "validate_report"
    assert main(["report", str(validate_dataset), "--out", str(out)]) == 0
    return out


def test_validate_dataset_schema(validate_dataset):
    frame = store.read_dataset(validate_dataset)
    assert list(frame.columns) == [c.name for c in store.columns_for("validate")] + list(store.PARTITIONS)
    assert len(frame) == 4
    units = store.units(validate_dataset)
    assert units["controller_touchdown_time_s"] == "s" and units["prediction_error_deg"] == "deg"
    assert units["baseline_hit_time_s"] == "s"
    assert set(frame["baseline_status"]) <= set(store.STATUS_LABELS)
    assert set(frame["controller_status"]) <= set(store.STATUS_LABELS)


def test_diverged_rows_are_kept_and_never_safe(validate_dataset):
    frame = store.read_dataset(validate_dataset)
    absurd = frame["push_force_n"] == 1.0e7
    assert absurd.sum() == 2  # every diverged simulation is a row
    for who in ("baseline", "controller"):
        assert (frame.loc[absurd, f"{who}_status"] == "diverged").all()
        assert not frame.loc[absurd, f"{who}_safe"].any()
    assert not frame.loc[absurd, "rescued"].any()
    counts = tables.outcome_counts(frame)
    assert counts["controller_diverged"] == 2 and counts["baseline_diverged"] == 2
    for who in ("baseline", "controller"):
        assert sum(counts[f"{who}_{s}"] for s in tables.STATUSES) == counts["pushes"]
    assert counts["controller_safe"] == int((frame["controller_safe"] & ~absurd).sum())
    # Every rollout ran to rest or to the cap.
    for who in ("baseline", "controller"):
        sane = frame[~absurd]
        assert (sane[f"{who}_at_rest"] | (sane[f"{who}_end_time_s"] >= 2.99)).all()
    # The sane pushes: the box ahead of the robot is hit by the forward baseline fall.
    fwd = frame[(frame["push_force_n"] == 400.0) & (frame["push_direction_deg"] == 0.0)].iloc[0]
    assert fwd["baseline_status"] != "diverged" and fwd["fall_triggered"]
    if fwd["baseline_hit"]:
        assert fwd["baseline_hit_object_name"] == "box" and np.isfinite(fwd["baseline_hit_time_s"])


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def test_report_html_is_self_contained_and_opens_in_chromium(validate_report, tmp_path):
    html = (validate_report / "report.html").read_text()
    srcs = re.findall(r'<img[^>]*\ssrc="([^"]*)"', html)
    assert len(srcs) >= 5
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    assert not re.search(r'(src|href)="(?!data:)[^"#]', html), "the report references an external file"
    assert "<script" not in html and "<link" not in html
    for heading in ("Outcome counts", "Fidelity", "Polar success maps", "Strategy map", "Prediction error",
                    "Filmstrip", "Chosen pushes"):
        assert heading in html
    for label in ("rescued", "harmed", "unavoidable", "no_fall", "delayed", "caught", "diverged"):
        assert label in html
    # The filmstrip is the MJX trajectory of the push, re-run and checked against its row.
    assert "re-run in MJX" in html and "does not reproduce its row" not in html
    assert (validate_report / "filmstrip.png").is_file()
    md = (validate_report / "report.md").read_text()
    pngs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert pngs and all((validate_report / p).is_file() for p in pngs)
    assert "filmstrip" in md.lower()

    chromium = _chromium()
    if chromium is None:
        pytest.skip("headless Chromium is not installed (Debian package: chromium)")
    flags = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars"]
    url = (validate_report / "report.html").resolve().as_uri()
    shot = tmp_path / "report.png"
    proc = subprocess.run(flags + [f"--user-data-dir={tmp_path / 'profile1'}", "--window-size=1280,2400",
                                   "--enable-logging=stderr", "--v=0", f"--screenshot={shot}", url],
                          capture_output=True, text=True, timeout=180)
    assert shot.is_file() and shot.stat().st_size > 10_000, proc.stderr[-2000:]
    console_errors = [line for line in proc.stderr.splitlines() if "CONSOLE" in line and "rror" in line]
    assert not console_errors, console_errors
    dom = subprocess.run(flags + [f"--user-data-dir={tmp_path / 'profile2'}", "--dump-dom", url],
                         capture_output=True, text=True, timeout=180)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert "Polar success maps" in dom.stdout and dom.stdout.count("<img") == len(srcs)


@pytest.fixture(scope="module")
def plan_dataset(workdir):
    cfg = workdir / "plan.toml"
    cfg.write_text(PLAN_TOML)
    out = workdir / "plan_ds"
    assert main(["sweep", str(cfg), "--out", str(out), "--quiet"]) == 0
    return out


def test_plan_only_dataset_gives_a_report(plan_dataset, workdir):
    out = workdir / "plan_report"
    assert main(["report", str(plan_dataset), "--out", str(out), "--no-filmstrip"]) == 0
    html = (out / "report.html").read_text()
    assert "plan tier only" in html and "Polar success maps" in html and "Strategy map" in html
    assert "predicted by the planner" in (out / "report.md").read_text() or list(out.glob("success_*.png"))
    assert len(list(out.glob("*.png"))) >= 3


def test_ablation_table_over_controller_variant(validate_dataset):
    from mjxfall.report.build import counts_section

    frame = store.read_dataset(validate_dataset)
    both = pd.concat([frame.assign(controller_variant="none"), frame.assign(controller_variant="all")],
                     ignore_index=True)
    sec = counts_section(both, "validate")
    titles = [t.title for t in sec.tables]
    assert "by controller_variant (ablation)" in titles
    table = sec.tables[titles.index("by controller_variant (ablation)")].frame
    assert table["controller_variant"].tolist() == ["all", "none"]
    assert (table["pushes"] == 4).all() and (table["controller_diverged"] == 2).all()


def test_report_bad_input(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nothing"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such dataset folder" in err[0]
    assert not (tmp_path / "r").exists()


def test_oracle_tier_beside_the_planner(workdir, validate_dataset):
    """The oracle tier (every candidate simulated) on the same 4 pushes: validate columns unchanged, oracle beside."""
    from mjxfall.report.build import oracle_section

    cfg = workdir / "validate.toml"
    out = workdir / "oracle_ds"
    assert main(["sweep", str(cfg), "--out", str(out), "--quiet", "--tier", "oracle"]) == 0
    frame = store.read_dataset(out)
    assert list(frame.columns) == [c.name for c in store.columns_for("oracle")] + list(store.PARTITIONS)
    base = store.read_dataset(validate_dataset)
    for col in ("strategy", "chosen_candidate", "baseline_status", "controller_status", "controller_safe"):
        assert frame[col].tolist() == base[col].tolist(), col
    trig = frame["control_triggered"].to_numpy(bool)
    assert (frame.loc[~trig, "oracle_n_simulated"] == 0).all() and (frame.loc[trig, "oracle_n_simulated"] == 39).all()
    assert (frame["oracle_n_planner_valid"] <= frame["oracle_n_simulated"]).all()
    assert (frame.loc[trig, "oracle_best_candidate"] >= 0).all()
    assert not frame.loc[~trig, "oracle_any_harmless"].any()
    assert (frame["oracle_n_harmless"] <= frame["oracle_n_simulated"]).all()
    assert (frame["oracle_best_harmless"] == frame["oracle_any_harmless"]).all()  # the best is harmless whenever one is
    assert not (frame["planner_choice_harmless"] & ~frame["oracle_any_harmless"]).any()
    np.testing.assert_array_equal(frame["planner_regret"], frame["oracle_any_harmless"] & ~frame["planner_choice_harmless"])
    np.testing.assert_array_equal(frame["rescuable"], frame["baseline_hit"] & frame["oracle_any_harmless"] & trig)
    assert all(len(v) == 39 for v in frame["oracle_candidate_harmless"])
    # Every candidate ran, the planner's rejected ones included, each with the reason it was rejected.
    for t, valid, rejected, status in zip(trig, frame["candidate_valid"], frame["oracle_candidate_rejected"],
                                          frame["oracle_candidate_status"]):
        if t:
            assert [r == "" for r in rejected] == list(valid)
            assert all(s in store.STATUS_LABELS for s in status)
        else:
            assert all(s == "" for s in status)
    assert oracle_section(frame) is not None and tables.tier_of(frame) == "oracle"


def test_controller_variants_axis(workdir, validate_dataset):
    """grid.controller_variants: a row per (push, variant), 'placement' the same as [controller] variant =
    "placement"; without a [controller] table the sweep runs the paper's full controller ("all")."""
    from mjxfall.sweep.config import load_sweep

    bare = workdir / "bare.toml"
    bare.write_text(VALIDATE_TOML.split("[controller]")[0])
    assert load_sweep(bare).controller.variant == "all"
    cfg = workdir / "variants.toml"
    cfg.write_text(VALIDATE_TOML.replace("durations_s = [0.1]", 'durations_s = [0.1]\ncontroller_variants = '
                                                                 '["none", "placement"]'))
    out = workdir / "variants_ds"
    assert main(["sweep", str(cfg), "--out", str(out), "--quiet"]) == 0
    frame = store.read_dataset(out)
    assert len(frame) == 8 and frame["controller_variant"].tolist() == ["none", "placement"] * 4
    assert frame["push_id"].tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    base = store.read_dataset(validate_dataset)
    placement = frame[frame["controller_variant"] == "placement"].reset_index(drop=True)
    none = frame[frame["controller_variant"] == "none"].reset_index(drop=True)
    for col in ("controller_status", "controller_safe", "strategy"):
        assert placement[col].tolist() == base[col].tolist(), col
    assert none["controller_status"].tolist() == none["baseline_status"].tolist()
    table = tables.group_table(frame, "controller_variant")
    assert table["controller_variant"].tolist() == ["none", "placement"] and (table["pushes"] == 4).all()


def test_a_second_process_loads_the_sweeps_executables_and_writes_the_same_rows(workdir, validate_dataset):
    """``mjxfall sweep`` keeps its MJX passes' executables (mjxfall.sim.executables) beside the compilation cache:
    a new process runs pass 1, the planner and pass 2 without tracing them, and its rows equal the first run's
    bit for bit."""
    out = workdir / "validate_again"
    done = subprocess.run([sys.executable, "-m", "mjxfall.cli", "sweep", str(workdir / "validate.toml"),
                           "--out", str(out), "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert re.search(r"MJX passes: 3 executables loaded from .*, 0 compiled", " ".join(done.stdout.split())), \
        done.stdout
    pd.testing.assert_frame_equal(store.read_dataset(out), store.read_dataset(validate_dataset))


def test_a_second_sweep_in_the_same_process_traces_and_compiles_nothing(workdir, validate_dataset):
    """A process kept warm across sweeps (a notebook, a service, benchmarks/warm_process.py) pays its start-up
    once: a second ``mjxfall sweep`` of the same shapes in the same process traces, lowers and compiles nothing
    (a program built afresh per call, such as a new closure under jit, would), and its rows equal the first's
    bit for bit."""
    stages = ("jaxpr_trace_duration", "jaxpr_to_mlir_module_duration", "backend_compile_duration")
    events = []

    def listen(event: str, seconds: float, **kwargs) -> None:
        if event.rsplit("/", 1)[-1] in stages:
            events.append((event.rsplit("/", 1)[-1], kwargs.get("fun_name", "")))

    out = workdir / "validate_same_process"
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        assert main(["sweep", str(workdir / "validate.toml"), "--out", str(out), "--quiet"]) == 0
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert events == []
    pd.testing.assert_frame_equal(store.read_dataset(out), store.read_dataset(validate_dataset))
