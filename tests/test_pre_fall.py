"""A pre-fall controller of one's own, named by path in a sweep file, through ``mjxfall sweep`` unchanged.

``examples/soft_stand.py`` scales the standing PD's torques by its ``gain``
parameter and counts its steps in its state. With gain 0 the joints are limp
until the fall trigger, so gentle pushes that the standing robot rides out
(tests/test_validate.py) end in falls; the count stops at the fall trigger,
where pass 1 locks the joints whatever ran before.
"""

from __future__ import annotations

import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

from mjxfall import store
from mjxfall.cli import main
from mjxfall.sim.pd import pd_ctrl
from mjxfall.sim.pre_fall import PreFallError, load_pre_fall, stand_control

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "soft_stand.py"

# The batch shape, scene and rollout settings of tests/test_report.py's validate sweep: pass 2 and the planner
# (which the pre-fall controller does not enter) share its compiled programs.
SWEEP = f"""
[sweep]
name = "limp"
tier = "validate"
chunk_size = 4

[grid]
directions_deg = [0.0, 135.0]
forces_n = [40.0, 60.0]
durations_s = [0.1]

[[grid.scenes]]
name = "two_objects"
objects = [
  {{name = "box", x = 0.8, y = 0.0, radius = 0.15, height = 1.0}},
  {{name = "post", x = -1.0, y = 1.0, radius = 0.2, height = 1.0}},
]

[rollout]
horizon_s = 1.5
max_time_s = 3.0

[controller]
variant = "placement"
pre_fall = "{EXAMPLE}:soft_stand"
pre_fall_params = {{gain = 0.0}}
"""


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("pre_fall") / "limp.toml"
    path.write_text(SWEEP)
    return path


@pytest.fixture(scope="module")
def limp_rows(sweep_file):
    out = sweep_file.parent / "limp_out"
    assert main(["sweep", str(sweep_file), "--out", str(out), "--quiet"]) == 0
    return store.read_dataset(out).sort_values("push_id")


def test_stand_control_is_the_builtin_pd(robot_and_model):
    from mujoco import mjx

    robot, mx = robot_and_model
    rng = np.random.default_rng(0)
    control = stand_control(robot)
    for _ in range(3):
        qpos = np.asarray(robot.nominal_qpos, np.float32) + 0.05 * rng.standard_normal(robot.mj_model.nq)
        d = mjx.make_data(mx).replace(qpos=jnp.asarray(qpos, jnp.float32),
                                      qvel=jnp.asarray(0.3 * rng.standard_normal(robot.mj_model.nv), jnp.float32))
        ctrl, state = control(mx, d, 0.0, {}, None)
        reference = pd_ctrl(robot, np.asarray(d.qpos, np.float64), np.asarray(d.qvel, np.float64),
                            np.asarray(robot.nominal_joints, np.float64))
        np.testing.assert_allclose(np.asarray(ctrl), reference, rtol=1e-5, atol=1e-4)  # float32 against float64
        assert state is None


@pytest.fixture(scope="module")
def robot_and_model():
    from mujoco import mjx

    from mjxfall.robot import load_robot

    robot = load_robot(None, ROOT / "models" / "asimo_like.toml")
    return robot, mjx.put_model(robot.mj_model)


def test_a_limp_robot_falls_from_pushes_it_would_stand(limp_rows):
    assert len(limp_rows) == 4
    assert limp_rows["fall_triggered"].all()
    assert limp_rows["baseline_fell"].all()
    assert (limp_rows["fall_trigger_time_s"] < 1.0).all()


def test_the_controller_state_stops_at_the_fall_trigger(sweep_file, limp_rows):
    from mjxfall.sim import rollout
    from mjxfall.sweep import runner
    from mjxfall.sweep.config import load_sweep
    from mjxfall.sweep.grid import push_grid

    config = load_sweep(sweep_file)
    ctx = runner.context(config, 0, 0)
    pushes = runner._place(push_grid(config, 0).pushes(0, 4, 4))
    rows = runner.scene_objects(config, 0)
    objects = np.broadcast_to(rows, (4,) + rows.shape)
    p1 = rollout.pass1(ctx.mx, ctx.robot, pushes, objects, ctx.rollout_configs[0])
    dt = float(ctx.robot.mj_model.opt.timestep)
    count = np.asarray(p1.latched.controller.pre_fall_state)
    np.testing.assert_array_equal(count, np.rint(limp_rows["fall_trigger_time_s"].to_numpy() / dt).astype(int))
    np.testing.assert_allclose(np.asarray(p1.fall_time), limp_rows["fall_trigger_time_s"], atol=1e-6)


def test_the_controller_is_part_of_the_sweep_identity(sweep_file, tmp_path):
    from mjxfall.sweep.config import ConfigError, load_sweep, pre_fall_of

    limp = load_sweep(sweep_file)
    assert limp.controller.pre_fall_sha256 is not None and "pre_fall" in limp.json()
    stand_text = SWEEP.split("[controller]")[0] + '[controller]\nvariant = "placement"\n'
    (tmp_path / "stand.toml").write_text(stand_text)
    stand = load_sweep(tmp_path / "stand.toml")
    assert "pre_fall" not in stand.json() and stand.sha256 != limp.sha256
    assert pre_fall_of(stand, None) is None
    assert float(pre_fall_of(limp, None).params["gain"]) == 0.0

    # A copy of the controller that is edited after the sweep was resolved no longer matches its dataset.
    copy = tmp_path / "soft_stand_copy.py"
    source = EXAMPLE.read_text().replace("pathlib.Path(__file__).resolve().parent.parent", f"pathlib.Path({str(ROOT)!r})")
    copy.write_text(source)
    (tmp_path / "copy.toml").write_text(SWEEP.replace(str(EXAMPLE), "soft_stand_copy.py"))
    resolved = load_sweep(tmp_path / "copy.toml")
    copy.write_text(source + "\n# edited\n")
    with pytest.raises(ConfigError, match="controller.pre_fall: .* has changed"):
        pre_fall_of(resolved, None)


@pytest.mark.parametrize("value, message", [
    ("no_colon", "must be 'stand', 'module:function' or 'file.py:function'"),
    ("missing.py:f", "no such file 'missing.py'"),
    (f"{EXAMPLE}:nothing", "has no attribute 'nothing'"),
    ("no_such_module_xyz:f", "does not import: ModuleNotFoundError"),
])
def test_a_bad_pre_fall_is_one_line_naming_the_field_and_file(tmp_path, capsys, value, message):
    path = tmp_path / "bad.toml"
    path.write_text(SWEEP.replace(f'pre_fall = "{EXAMPLE}:soft_stand"', f'pre_fall = "{value}"'))
    out = tmp_path / "out"
    rc = main(["sweep", str(path), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and not out.exists()
    assert len(err.splitlines()) == 1 and f"{path}: controller.pre_fall:" in err and message in err


def test_params_need_a_controller_and_numbers(tmp_path):
    from mjxfall.sweep.config import ConfigError, load_sweep

    path = tmp_path / "p.toml"
    path.write_text(SWEEP.replace(f'pre_fall = "{EXAMPLE}:soft_stand"\n', ""))
    with pytest.raises(ConfigError, match="controller.pre_fall_params: 'stand' takes no parameters"):
        load_sweep(path)
    path.write_text(SWEEP.replace("{gain = 0.0}", '{gain = "high"}'))
    with pytest.raises(ConfigError, match=r"controller.pre_fall_params"):
        load_sweep(path)


def test_load_pre_fall_reports_what_is_not_callable():
    with pytest.raises(PreFallError, match="is not callable"):
        load_pre_fall(f"{EXAMPLE}:_SPEC")
    control, source = load_pre_fall(f"{EXAMPLE}:soft_stand")
    assert source == EXAMPLE and int(control.init_state(None, {})) == 0
