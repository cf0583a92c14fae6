"""The plan tier over a push grid, and `mjxfall plan` end to end."""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxfall.cli import main
from mjxfall.kernels.push import Push, plan_push
from mjxfall.sweep.config import load_scene
from mjxfall.sweep.plan_tier import PushGrid, run_plan_tier

ROOT = pathlib.Path(__file__).resolve().parent.parent
SCENE = ROOT / "sweeps" / "figure1_scene.toml"


@pytest.fixture(scope="module")
def tier():
    spec = load_scene(SCENE)
    grid = PushGrid.product([0.0, 90.0, 180.0, 270.0], [150.0, 300.0, 450.0], [0.1], [0.65])
    robot = spec.robot_params()
    config = spec.planner.to_config(spec.scene.reach_factor)
    objects = spec.scene.object_array()
    chunks = []
    frame, timings = run_plan_tier(grid, objects, robot, config, chunk_size=8, on_chunk=lambda d, t, s: chunks.append(d))
    return spec, grid, robot, config, objects, frame, timings, chunks


def test_one_row_per_push_in_grid_order(tier):
    spec, grid, robot, config, objects, frame, timings, chunks = tier
    assert len(frame) == 12 and chunks == [8, 12]
    np.testing.assert_allclose(frame.push_direction_deg, np.repeat([0.0, 90.0, 180.0, 270.0], 3), atol=1e-4)
    np.testing.assert_allclose(frame.push_force_n, np.tile([150.0, 300.0, 450.0], 4))
    assert timings["compile_s"] > 0 and timings["run_s"] > 0


def test_rows_equal_the_kernel_run_push_by_push(tier):
    spec, grid, robot, config, objects, frame, *_ = tier
    single = jax.jit(lambda p: plan_push(p, jnp.asarray(objects), robot, config))
    for i in range(len(grid)):
        push = Push(
            direction=jnp.float32(np.deg2rad(grid.direction_deg[i])), force=jnp.float32(grid.force_n[i]),
            duration=jnp.float32(grid.duration_s[i]), height=jnp.float32(grid.height_m[i]),
        )
        out = single(push)
        row = frame.iloc[i]
        assert row.fall_triggered == bool(out.trigger.falls)
        if not row.fall_triggered:
            assert row.strategy == "" and np.isnan(row.predicted_direction_deg)
            continue
        assert row.chosen_candidate == int(out.plan.chosen)
        assert row.predicted_direction_deg == pytest.approx(np.degrees(float(out.plan.predicted_direction)), abs=0.05)
        np.testing.assert_allclose(row.candidate_score, np.asarray(out.plan.candidates.score), rtol=1e-4, atol=1e-4)


def test_weak_pushes_do_not_fall_and_strong_ones_do(tier):
    frame = tier[5]
    assert not frame[frame.push_force_n == 150.0].fall_triggered.any()
    assert frame[frame.push_force_n == 450.0].fall_triggered.all()
    strong = frame[frame.fall_triggered]
    assert set(strong.strategy) <= {"NA", "LL", "LR", "TS-L", "TS-R"}
    assert strong.predicted_time_s.gt(strong.control_trigger_time_s).all()


def test_plan_command_json_and_picture(tmp_path, capsys):
    out = tmp_path / "plan.png"
    code = main(["plan", "--scene", str(SCENE), "--direction", "0", "--force", "450", "--out", str(out), "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["fall_triggered"] and report["plan"]["strategy"] in {"NA", "LL", "LR", "TS-L", "TS-R"}
    assert len(report["candidates"]) == 39 and report["n_safe_regions"] == 4
    chosen = report["candidates"][report["plan"]["chosen_candidate"]]
    assert chosen["valid"] and chosen["strategy"] == report["plan"]["strategy"]
    valid_scores = [c["score"] for c in report["candidates"] if c["valid"] and c["score"] is not None]
    if report["plan"]["partial_shaping"]:
        assert min(valid_scores) > 1
    assert out.read_bytes()[:4] == b"\x89PNG"


#: Eight tall objects in a ring 0.9 m out: every fall direction is blocked (the paper's unavoidable case).
RING_SCENE = "[scene]\nname = \"ring\"\n" + "".join(
    f"[[scene.objects]]\nname = \"post{k}\"\nx = {0.9 * np.cos(k * np.pi / 4):.4f}\ny = {0.9 * np.sin(k * np.pi / 4):.4f}\n"
    f"radius = 0.35\nheight = 1.8\n" for k in range(8))


def test_plan_command_prints_the_unavoidable_case_in_text_and_json(tmp_path, capsys):
    scene = tmp_path / "ring.toml"
    scene.write_text(RING_SCENE)
    args = ["plan", "--scene", str(scene), "--direction", "0", "--force", "450", "--out", str(tmp_path / "p.png")]
    assert main(args + ["--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n_safe_regions"] == 0 and report["plan"]["unavoidable"]
    assert report["plan"]["strategy"] == "NA" and report["plan"]["predicted_score"] is None
    assert all(c["score"] is None for c in report["candidates"] if c["valid"])
    assert main(args) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "0 safe region(s)" in text and "chosen: NA" in text
    assert "score inf" in text and "(unavoidable: no safe region)" in text


@pytest.mark.parametrize(
    "args, message",
    [
        (["--height", "2.5"], "--height: a push at 2.5 m is above the robot (standing height 1.300 m)"),
        (["--scene", "nowhere.toml"], "nowhere.toml: no such file"),
        (["--force", "-5"], "--force: must be a positive number"),
        (["--direction", "left"], "--direction"),
        (["--duration", "0"], "--duration"),
        (["--force", "nan"], "--force"),
        (["--model", "nowhere.toml"], "nowhere.toml: no such spec file"),
    ],
)
def test_plan_command_bad_arguments(tmp_path, capsys, args, message):
    out = tmp_path / "plan.png"
    assert main(["plan", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("error: ") and message in err
    assert not out.exists()
