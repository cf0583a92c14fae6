"""MJX's Warp implementation as the rollouts' physics (``mjxfall.sim.engine``, ``[sim] impl``, ``--impl``).

Warp runs on the CPU too (slowly), so the Warp path is checked here against
the JAX implementation, which ``tests/test_rollout.py`` checks against
MuJoCo C: pass 1 of that module's batch (same pushes, shapes and config; its
JAX program comes from the persistent cache, this file runs on its worker)
with each implementation, then a validate-tier sweep through the CLI with
``--impl warp``.

Figures measured here (CPU, float32, 5 ms Euler, Newton 4 iterations; the
two implementations' solvers differ in their details), on test_rollout's 10
pushes: the same statuses (the runaway and NaN pushes diverge on both),
fall and control triggers on the same step; CoM paths over the push and
0.3 s after it within 0.77 mm (tolerance 2 mm); touchdown times within
15 ms (tolerance 20 ms); fall directions within 0.6 deg (tolerance 1.5 deg).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from mjxfall import store
from mjxfall.robot import load_robot
from mjxfall.sim import engine, rollout
from mjxfall.sim.outcomes import Status
from mjxfall.sweep import config as sweep_config

from tests.test_robot import ASIMO_SPEC
from tests.test_rollout import B, COMPARE_S, N_OBJ, make_config, make_pushes
from tests.test_sweep_cli import ROOT, _run, _write

COM_TOL = 0.002  # m, CoM path, Warp vs JAX, first COMPARE_S
TD_TOL = 0.02  # s, touchdown time
DIR_TOL = math.radians(1.5)  # fall direction


@pytest.fixture(scope="module")
def robot():
    return load_robot(None, ASIMO_SPEC)


@pytest.fixture(scope="module")
def mx(robot):
    return mjx.put_model(robot.mj_model)


@pytest.fixture(scope="module")
def config(robot):
    return make_config(robot)


@pytest.fixture(scope="module")
def pushes(robot):
    return make_pushes(robot)


def _pass1_empty(mx, robot, pushes, config):
    res = rollout.pass1(mx, robot, pushes, jnp.zeros((B, N_OBJ, 4), jnp.float32), config)
    return jax.tree.map(np.asarray, res)


@pytest.fixture(scope="module")
def empty(mx, robot, pushes, config):
    """Pass 1 of test_rollout's batch with padding objects only, on the JAX implementation (its program)."""
    return _pass1_empty(mx, robot, pushes, config)


@pytest.fixture(scope="module")
def warp_empty(mx, robot, pushes, config):
    """The same on MJX's Warp implementation."""
    return _pass1_empty(mx, robot, pushes, config.replace(impl="warp"))


def test_the_config_and_the_engine_know_the_same_implementations():
    assert sweep_config.SIM_IMPLS == engine.IMPLS
    with pytest.raises(ValueError, match="impl: must be one of jax, warp"):
        engine.check_impl("cuda")
    with pytest.raises(ValueError, match="impl: must be one of"):
        rollout.make_rollout_config(0.005, impl="cuda")


def test_warp_pass1_matches_jax(empty, warp_empty, robot):
    jx, wp = empty, warp_empty
    np.testing.assert_array_equal(wp.fall_triggered, jx.fall_triggered)
    np.testing.assert_array_equal(wp.control_triggered, jx.control_triggered)
    dt = float(robot.mj_model.opt.timestep)
    trig = jx.control_triggered
    assert trig.sum() >= 6, "the batch should hold falls"
    np.testing.assert_allclose(wp.fall_time[trig], jx.fall_time[trig], atol=0.5 * dt)
    np.testing.assert_allclose(wp.control_time[trig], jx.control_time[trig], atol=0.5 * dt)
    np.testing.assert_array_equal(wp.outcome.status, jx.outcome.status)
    fell = jx.outcome.fell
    np.testing.assert_allclose(wp.outcome.touchdown_time[fell], jx.outcome.touchdown_time[fell], atol=TD_TOL)
    turn = np.angle(np.exp(1j * (wp.outcome.actual_direction[fell] - jx.outcome.actual_direction[fell])))
    assert np.max(np.abs(turn)) <= DIR_TOL, np.degrees(turn)
    n = int(round(COMPARE_S / dt))
    finite = np.all(np.isfinite(jx.com_path[:, :n]), axis=(1, 2))
    assert finite.sum() >= B - 2
    com = np.max(np.abs(wp.com_path[finite, :n] - jx.com_path[finite, :n]))
    assert com <= COM_TOL, com
    # The runaway and NaN pushes end diverged on both.
    assert set(np.nonzero(jx.outcome.status == int(Status.DIVERGED))[0]) == set(
        np.nonzero(wp.outcome.status == int(Status.DIVERGED))[0])


def test_warp_no_action_restart_reproduces_warp_pass1(mx, robot, pushes, config, warp_empty):
    """pass2_no_action from the latched states through the same Warp program gives pass 1's outcome."""
    p1 = jax.tree.map(jnp.asarray, warp_empty)
    out = jax.tree.map(np.asarray, rollout.pass2_no_action(mx, robot, pushes, jnp.zeros((B, N_OBJ, 4), jnp.float32),
                                                           p1, config.replace(impl="warp")))
    np.testing.assert_array_equal(out.status, warp_empty.outcome.status)
    fell = warp_empty.outcome.fell
    np.testing.assert_allclose(out.touchdown_time[fell], warp_empty.outcome.touchdown_time[fell], atol=0.011)


WARP_SWEEP = f"""
[sweep]
name = "warp"
tier = "validate"
chunk_size = 4

[grid]
directions_deg = [0, 135, 250, 90]
forces_n = [450]
durations_s = [0.1]
scenes = ["{ROOT / 'sweeps' / 'figure1_scene.toml'}"]

[rollout]
horizon_s = 1.5
max_time_s = 3.0

[controller]
variant = "placement"
"""


def test_warp_sweep_through_the_cli(tmp_path, capsys):
    """``--impl warp`` runs the validate tier end to end: the same Parquet schema, a dataset of its own, a report
    that says which implementation ran."""
    cfg = _write(tmp_path, "warp.toml", WARP_SWEEP)
    out = tmp_path / "warp"
    rc, _, err = _run(["sweep", cfg, "--out", out, "--impl", "warp", "--quiet"], capsys)
    assert rc == 0, err
    frame = store.read_dataset(out)
    assert len(frame) == 4
    schema = store.schema_for("validate", {})
    assert [n for n in frame.columns if n in schema.names] == list(schema.names)
    manifest = json.loads((out / store.MANIFEST).read_text())
    assert manifest["config"]["sim"] == {"impl": "warp"}
    assert (frame["baseline_status"] == "fell").all()
    assert frame["controller_touchdown_time_s"].notna().all()
    rc, _, err = _run(["report", out, "--out", tmp_path / "report", "--no-filmstrip"], capsys)
    assert rc == 0, err
    assert "MJX's Warp implementation (sim.impl = warp)" in (tmp_path / "report" / "report.md").read_text()
    # The JAX implementation's dataset of the same file is another dataset: not mixed into this folder.
    rc, _, err = _run(["sweep", cfg, "--out", out, "--quiet"], capsys)
    assert rc != 0 and "config" in err, err


#: A child that cannot import warp-lang (as where it is not installed).
NO_WARP_CHILD = ("import sys; sys.modules['warp'] = None; from mjxfall.cli import main; "
                 "raise SystemExit(main(sys.argv[1:]))")


@pytest.mark.parametrize("where", ["flag", "file"])
def test_warp_without_warp_lang_is_one_line_and_writes_nothing(where, tmp_path):
    text = WARP_SWEEP if where == "flag" else WARP_SWEEP + '\n[sim]\nimpl = "warp"\n'
    cfg = _write(tmp_path, "warp.toml", text)
    out = tmp_path / "out"
    args = ["sweep", str(cfg), "--out", str(out), "--quiet"] + (["--impl", "warp"] if where == "flag" else [])
    proc = subprocess.run([sys.executable, "-c", NO_WARP_CHILD, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    prefix = "error: --impl: " if where == "flag" else f"error: {cfg}: sim.impl: "
    assert lines[0].startswith(prefix) and "warp-lang" in lines[0], lines[0]
    assert not out.exists()


def test_an_unknown_implementation_names_the_field(tmp_path, capsys):
    cfg = _write(tmp_path, "bad.toml", WARP_SWEEP + '\n[sim]\nimpl = "cuda"\n')
    rc, _, err = _run(["sweep", cfg, "--out", tmp_path / "out"], capsys)
    assert rc == 2 and err.startswith(f"error: {cfg}: sim.impl") and len(err.strip().splitlines()) == 1, err
    ok = _write(tmp_path, "ok.toml", WARP_SWEEP)
    rc, _, err = _run(["sweep", ok, "--out", tmp_path / "out", "--impl", "cuda"], capsys)
    assert rc == 2 and err.startswith("error: --impl: must be one of jax, warp"), err
    assert not (tmp_path / "out").exists()


def test_warp_on_several_devices_is_one_line_and_writes_nothing(tmp_path):
    """Warp runs on one device: a process that sees four (CPU host devices here) is told so before anything runs."""
    cfg = _write(tmp_path, "warp.toml", WARP_SWEEP.replace("chunk_size = 4", "chunk_size = 8"))
    out = tmp_path / "out"
    env = dict(os.environ,
               XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip())
    proc = subprocess.run([sys.executable, "-m", "mjxfall.cli", "sweep", str(cfg), "--out", str(out), "--impl", "warp",
                           "--quiet"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --impl: 'warp' runs on one device"), proc.stderr
    assert "sees 4" in lines[0]
    assert not out.exists()
