"""mjxfall check-model: the bundled robots pass; a pose that cannot stand and a model MJX cannot run fail with
the reason and a fix.

References: MuJoCo C (the stand test's own rollout, compared with MJX by
``tests/test_robot.py::test_stands_still_in_mjx_and_matches_c``, which runs
the same compiled scan), ``mjx.put_model`` (what MJX accepts), and the
robots' own figures (``RobotModel``, its planner parameters).
"""

from __future__ import annotations

import json
import pathlib

import jax.monitoring
import pytest

from mjxfall.cli import main
from mjxfall.robot import load_robot
from mjxfall.sim import model_check

ROOT = pathlib.Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"


def _run(args, capsys):
    rc = main(list(map(str, args)))
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_asimo_like_passes_with_mjx_and_reports_its_figures(capsys):
    rc, out, err = _run(["check-model", MODELS / "asimo_like.toml", "--json"], capsys)
    assert rc == 0, err
    report = json.loads(out)
    assert report["ok"] and [c["ok"] for c in report["checks"]] == [True] * 4
    names = [c["name"] for c in report["checks"]]
    assert names == ["CoM over the soles (nominal pose)", "MJX (mjx.put_model, one step)", "stand test (MuJoCo C)",
                     "stand test (MJX)"]
    robot = load_robot(None, MODELS / "asimo_like.toml")
    fig = report["figures"]
    assert fig["mass_kg"] == pytest.approx(float(robot.mj_model.body_subtreemass[robot.trunk_body]))
    assert fig["dof_per_leg"] == {"left": 6, "right": 6} and fig["nv"] == 25
    assert fig["com_height_m"] == pytest.approx(float(robot.planner_params().com_height), abs=1e-6)
    assert fig["height_m"] == pytest.approx(1.30, abs=0.01)


def test_the_mujoco_humanoid_passes_in_mujoco_c(capsys):
    rc, out, err = _run(["check-model", MODELS / "mjx_humanoid.toml", "--no-mjx"], capsys)
    assert rc == 0, err
    text = " ".join(out.split())
    assert "stand test (MuJoCo C)" in text and "problem" not in text


def test_a_pose_the_gains_cannot_hold_fails_naming_the_joint_and_a_gain(tmp_path, capsys):
    spec = (MODELS / "asimo_like.toml").read_text()
    assert '"*_knee" = 2500.0' in spec and 'model = "asimo_like.xml"' in spec
    weak = spec.replace('"*_knee" = 2500.0', '"*_knee" = 20.0').replace(
        'model = "asimo_like.xml"', f'model = "{MODELS / "asimo_like.xml"}"')
    path = tmp_path / "weak_knees.toml"
    path.write_text(weak)
    rc, _, err = _run(["check-model", path, "--no-mjx"], capsys)
    assert rc == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith("problem: asimo_like: stand test (MuJoCo C): ") and "; fix: joint " in line
    assert "_knee" in line.split("; fix:")[1] and "kp = 20 N m/rad is too low" in line


def test_a_model_mjx_cannot_run_fails_with_the_reason(tmp_path):
    xml = (MODELS / "asimo_like.xml").read_text()
    (tmp_path / "asimo_like.xml").write_text(xml.replace('solver="Newton"', 'solver="PGS"'))
    (tmp_path / "pgs.toml").write_text((MODELS / "asimo_like.toml").read_text())
    robot = load_robot(None, tmp_path / "pgs.toml")
    result = model_check.check_model(robot, stand_s=0.05)
    bad = [c for c in result.problems]
    assert [c.name for c in bad] == ["MJX (mjx.put_model, one step)"]
    assert "NotImplementedError" in bad[0].value and "PGS" in bad[0].value and "<option>" in bad[0].fix
    assert not any(c.name == "stand test (MJX)" for c in result.checks)


def test_a_com_outside_the_soles_is_a_problem():
    robot = load_robot(None, MODELS / "asimo_like.toml")
    params = robot.planner_params()
    far = params.replace(foot_positions=params.foot_positions + 0.5) if hasattr(params, "replace") else None
    assert far is not None
    check = model_check.support_check(far)
    assert not check.ok and "outside the support polygon" in check.value and "[pose]" in check.fix
    assert model_check.support_check(params).ok


def test_the_support_check_is_one_compiled_program():
    """Every sweep runs the support check before its first shard: as one jitted program (traced and lowered
    once, then the persistent cache's), not op by op (a few hundred eager programs compiled in every process,
    6 of a loaded sweep's 30 s on a 2-core CPU)."""
    params = load_robot(None, MODELS / "asimo_like.toml").planner_params()
    events = []

    def listen(event: str, seconds: float, **kwargs) -> None:
        stage = event.rsplit("/", 1)[-1]
        if stage in ("jaxpr_trace_duration", "jaxpr_to_mlir_module_duration"):
            events.append(stage)

    model_check._com_depth_in_soles.cache_clear()  # a new jit: its first call traces
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        assert model_check.support_check(params).ok
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert sorted(events) == ["jaxpr_to_mlir_module_duration", "jaxpr_trace_duration"]
