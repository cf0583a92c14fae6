"""The walking gait (``mjxfall.sim.walking``): unpushed, 12 steps without a fall in MJX and in MuJoCo C.

The ASIMO-like robot walks 12 steps of 0.15 m (the first a half step), 0.6 s
single and 0.2 s double support each, from a standing start, and stops. In
both engines: the trunk never sinks (no fall), the CoM height stays within
1 cm of its nominal height, every step lands within 2.5 cm of where the plan
puts it from the stance foot, the CoM advances as planned within 6 cm and
drifts sideways less than 6 cm, at the planned speed within 10 %; MJX
(float32) and C (float64) stay within 3.5 cm (x-y) and 8 mm (height) of
each other. Measured (``pytest -s`` prints them): CoM height 0.6794-0.6906 m
(MJX) and 0.6821-0.6915 m (C), nominal 0.6845; steps from the stance foot
within 0.9-1.4 cm (median 0.5-0.6 cm); the CoM 1.695 m (MJX) and 1.685 m (C)
forward against 1.656 m planned, 0.18 m/s over the steps (0.1875 planned);
MJX - C at most 1.3 cm (x), 2.2 cm (y), 5.3 mm (height).
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxfall.robot import load_robot
from mjxfall.sim.rollout import controlled_step
from mjxfall.sim.walking import _foot_bodies, _leg_ik, plan_walk, walk_control, walk_ctrl_numpy

ROOT = pathlib.Path(__file__).resolve().parents[1]
STEP, N_STEPS = 0.15, 12


@pytest.fixture(scope="module")
def robot():
    return load_robot(None, ROOT / "models" / "asimo_like.toml")


@pytest.fixture(scope="module")
def plan(robot):
    return plan_walk(robot, step_length=STEP, single_support_s=0.6, double_support_s=0.2, n_steps=N_STEPS)


@pytest.fixture(scope="module")
def c_run(robot, plan):
    """MuJoCo C: (CoM (T, 3), ankles (T, 2, 3), trunk height (T,))."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.nominal_qpos
    mujoco.mj_forward(m, d)
    feet = _foot_bodies(robot)
    com, ankles, trunk = [], [], []
    for _ in plan.times:
        d.ctrl[:] = walk_ctrl_numpy(plan, robot, d)
        mujoco.mj_step(m, d)
        com.append(d.subtree_com[0].copy())
        ankles.append(d.xpos[feet].copy())
        trunk.append(d.xpos[robot.trunk_body, 2])
    return np.asarray(com), np.asarray(ankles), np.asarray(trunk)


@pytest.fixture(scope="module")
def mjx_run(robot, plan):
    """MJX, one jitted scan: (CoM (T, 3), ankles (T, 2, 3), trunk height (T,)) of the state each control saw."""
    mx = mjx.put_model(robot.mj_model)
    control = walk_control(plan, robot)
    zero = jnp.zeros((robot.mj_model.nbody, 6), jnp.float32)
    feet = np.asarray(_foot_bodies(robot))

    def body(dx, _):
        def ctrl(dk):
            return control(mx, dk, dk.time, {}, None)[0], zero, (dk.subtree_com[0], dk.xpos[feet],
                                                                 dk.xpos[robot.trunk_body, 2])
        return controlled_step(mx, dx, ctrl)

    dx = mjx.make_data(mx).replace(qpos=jnp.asarray(robot.nominal_qpos, jnp.float32))
    _, out = jax.jit(lambda d: jax.lax.scan(body, d, None, len(plan.times)))(dx)
    return tuple(np.asarray(x, np.float64) for x in out)


def test_the_leg_ik_puts_the_ankle_where_asked(robot):
    m = robot.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    leg = robot.left_leg
    adr = np.asarray(robot.qpos_adr)[leg]
    hip = m.body_pos[m.body("l_thigh").id]
    foot = _foot_bodies(robot)[0]
    for _ in range(20):
        rel = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1), -rng.uniform(0.45, 0.57)])
        d.qpos[:] = robot.nominal_qpos
        d.qpos[:3] = 0.0
        d.qpos[3:7] = (1, 0, 0, 0)
        d.qpos[adr] = _leg_ik(rel, 0.3, 0.3)
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.xpos[foot] - hip, rel, atol=1e-9)
        np.testing.assert_allclose(d.xmat[foot].reshape(3, 3), np.eye(3), atol=1e-9)  # the foot stays level


def test_the_plan_steps_left_first_by_the_step_length(plan, robot):
    steps = plan.footsteps
    assert len(steps) == N_STEPS
    assert np.all(np.diff(steps[:, 0]) == pytest.approx(0.8))
    np.testing.assert_allclose(steps[:, 2], np.where(np.arange(N_STEPS) % 2 == 0, 0.09, -0.09), atol=1e-9)
    np.testing.assert_allclose(np.diff(steps[1:, 1]), STEP, atol=1e-9)
    assert set(np.unique(plan.phase)) == {0, 1, 2}


@pytest.mark.parametrize("engine", ["mjx", "c"])
def test_walks_twelve_steps_without_falling(engine, plan, robot, mjx_run, c_run):
    com, ankles, trunk = mjx_run if engine == "mjx" else c_run
    nominal = plan.com[0]
    com0 = float(com[0, 2])
    assert trunk.min() > 0.7, "the trunk sank: a fall"
    band = (com[:, 2].min(), com[:, 2].max())
    assert com0 - 0.01 < band[0] and band[1] < com0 + 0.01, band
    # Every foot lands on its planned footstep (0.1 s after the planned landing).
    # Every step lands where the plan puts it from the stance foot (0.1 s after the planned landing): the
    # controller places steps from the foot it stands on.
    errors = []
    for k, (t_land, x, y) in enumerate(plan.footsteps):
        i = int(round((t_land + 0.1) / plan.dt))
        swing = 0 if y > 0 else 1
        planned = np.array([x, y]) - plan.ankles[i, 1 - swing, :2]
        errors.append(np.abs(ankles[i, swing, :2] - ankles[i, 1 - swing, :2] - planned))
    errors = np.asarray(errors)
    print(f"{engine}: step error from the stance foot x median {np.median(errors[:, 0]):.4f} max "
          f"{errors[:, 0].max():.4f}, y median {np.median(errors[:, 1]):.4f} max {errors[:, 1].max():.4f} m")
    assert errors.max() < 0.025
    advance = com[-1, :2] - com[0, :2]
    planned_advance = plan.com[-1] - plan.com[0]
    print(f"{engine}: CoM moved {advance.round(3)} m, planned {planned_advance.round(3)}")
    assert abs(advance[0] - planned_advance[0]) < 0.06 and abs(advance[1]) < 0.06
    first, last = plan.footsteps[0, 0], plan.footsteps[-1, 0]
    speed = (com[int(last / plan.dt), 0] - com[int(first / plan.dt), 0]) / (last - first)
    print(f"{engine}: CoM height {band[0]:.4f}-{band[1]:.4f} m (nominal {com0:.4f}), final CoM x "
          f"{com[-1, 0] - nominal[0]:.3f} m, {speed:.3f} m/s over the steps")
    assert speed == pytest.approx(STEP / 0.8, rel=0.1)


def test_mjx_and_c_walk_the_same_way(mjx_run, c_run):
    gap = np.abs(mjx_run[0] - c_run[0])
    print(f"MJX - C CoM: max {gap.max(axis=0).round(4)} m, at the end {gap[-1].round(4)} m")
    assert gap[:, 2].max() < 0.008 and gap[:, :2].max() < 0.035


def test_robots_whose_legs_do_not_fit_are_refused():
    humanoid = load_robot(None, ROOT / "models" / "mjx_humanoid.toml")
    with pytest.raises(ValueError, match="^walk: "):
        plan_walk(humanoid)
    with pytest.raises(ValueError, match="walk: step_length must be a positive number"):
        plan_walk(load_robot(None, ROOT / "models" / "asimo_like.toml"), step_length=-0.1)


# --------------------------------------------------------------------------
# Pushed while walking: ``[controller] pre_fall = "walk"``, push time as a sweep axis

#: A 4-step walk (steps land at 1.8, 2.6, 3.4, 4.2 s), pushed at 2.7 s (double support: the right foot has just
#: landed) and at 3.1 s (the left foot swinging); 1 N pushes are the unpushed gait, 250 N ones fall.
WALK_SWEEP = f"""
[sweep]
name = "walking"
tier = "validate"
chunk_size = 4

[grid]
directions_deg = [0.0, 90.0]
forces_n = [1.0, 250.0]
push_times_s = [2.7, 3.1]
scenes = ["{ROOT / 'sweeps' / 'figure1_scene.toml'}"]

[rollout]
horizon_s = 1.5
max_time_s = 3.0

[controller]
variant = "placement"
pre_fall = "walk"
pre_fall_params = {{n_steps = 4}}
"""
#: ``support_at_push`` of the plan's phases (0 both feet down, 1 the left foot swinging, 2 the right).
PHASE_SUPPORT = {0: "double", 1: "right", 2: "left"}


@pytest.fixture(scope="module")
def walk_sweep(tmp_path_factory):
    """(the sweep file, its dataset folder, its rows by push_id)."""
    from mjxfall import store
    from mjxfall.cli import main

    folder = tmp_path_factory.mktemp("walking")
    path = folder / "walking.toml"
    path.write_text(WALK_SWEEP)
    out = folder / "out"
    assert main(["sweep", str(path), "--out", str(out), "--quiet"]) == 0
    return path, out, store.read_dataset(out).sort_values("push_id").reset_index(drop=True)


@pytest.fixture(scope="module")
def walk_context(walk_sweep):
    """The sweep's resolved config, its per-process context (robot, MJX model, rollout config) and gait plan."""
    from mjxfall.sweep import runner
    from mjxfall.sweep.config import load_sweep, walk_plans

    config = load_sweep(walk_sweep[0])
    ctx = runner.context(config, 0, 0)
    return config, ctx, walk_plans(config, ctx.robot)[0]


def test_walking_rows_carry_the_gait_phase_and_the_next_footstep(walk_sweep, walk_context):
    _, _, rows = walk_sweep
    config, ctx, plan = walk_context
    assert list(rows["push_time_s"]) == [2.7, 3.1] * 4
    np.testing.assert_allclose(rows["walk_speed_mps"], 0.15 / 0.8, rtol=1e-9)
    sole = np.asarray(ctx.robot.sole_pos)[:, :2]
    for _, row in rows.iterrows():
        t = row["push_time_s"]
        assert row["support_at_push"] == PHASE_SUPPORT[int(plan.phase[int(round(t / plan.dt))])]
        k = int(np.flatnonzero(plan.footsteps[:, 0] > t)[0])
        assert row["gait_next_step_foot"] == ("left", "right")[k % 2]
        np.testing.assert_allclose([row["gait_next_step_x_m"], row["gait_next_step_y_m"]],
                                   plan.footsteps[k, 1:3] + sole[k % 2], atol=1e-6)
    assert set(rows["support_at_push"]) == {"double", "right"}


def test_walking_on_is_no_fall_and_a_hard_push_is(walk_sweep):
    """The fall trigger counts the gait's next foothold as support: walking through every step after a 1 N push
    never triggers it (the capture point leaves the stance sole each step), and the walk ends standing at rest;
    250 N pushes trigger it within a second."""
    _, _, rows = walk_sweep
    gentle, hard = rows[rows["push_force_n"] == 1.0], rows[rows["push_force_n"] == 250.0]
    assert not gentle["fall_triggered"].any()
    assert (gentle["baseline_status"] == "no_fall").all() and (gentle["controller_status"] == "no_fall").all()
    assert gentle["baseline_at_rest"].all()
    assert (gentle["baseline_end_time_s"] > 4.2).all()  # at rest only once the gait has ended
    forward = hard[hard["push_direction_deg"] == 0.0]
    assert forward["fall_triggered"].all()
    lead = forward["fall_trigger_time_s"] - forward["push_time_s"]
    assert ((lead > 0.05) & (lead < 1.0)).all(), lead


def test_single_support_has_no_lifts_and_steps_only_the_swinging_foot(walk_sweep):
    _, _, rows = walk_sweep
    planned = rows[rows["control_triggered"]]
    assert len(planned)
    single = planned[planned["support_at_control"].isin(["left", "right"])]
    assert len(single), "no control trigger in single support"
    for _, row in single.iterrows():
        valid = np.asarray(row["candidate_valid"], bool)
        n_grid = (len(valid) - 3) // 2
        left_steps, right_steps = valid[3:3 + n_grid], valid[3 + n_grid:]
        assert not valid[1] and not valid[2], "a lift in single support"
        swinging_left = row["support_at_control"] == "right"
        assert not (right_steps if swinging_left else left_steps).any(), "a step of the stance foot"
        assert row["strategy"] in ("NA", "TS-L" if swinging_left else "TS-R")


def test_the_report_splits_walking_pushes_by_gait_phase(walk_sweep, tmp_path):
    from mjxfall.report.build import build_report, gait_section

    _, out, rows = walk_sweep
    section = gait_section(rows, "validate")
    by_phase = section.tables[0].frame.set_index("support_at_push")
    counts = rows.groupby("support_at_push").agg(pushes=("push_id", "size"), rescued=("rescued", "sum"),
                                                 harmed=("harmed", "sum"), falls=("fall_triggered", "sum"))
    for col in ("pushes", "rescued", "harmed", "falls"):
        assert by_phase[col].to_dict() == counts[col].to_dict(), col
    assert [i.name for i in section.images] == ["success_support_double.png", "success_support_right.png"]
    forward = section.tables[-1].frame
    assert len(forward) == 4 and {"gait_next_step_x_m", "step_target_x_m"} <= set(forward.columns)
    paths = build_report(out, tmp_path / "report", filmstrip=False)
    text = paths["report.md"].read_text()
    assert "## By gait phase" in text and "success_support_right.png" in text


def test_a_pushed_walk_in_mjx_follows_mujoco_c(walk_context):
    """The forward 250 N push at 3.1 s (the left foot swinging): MuJoCo C, stepping the same walk controller
    (float64) with the same push and locking the joints at MJX's fall trigger, is at MJX's control trigger
    within 3 cm (CoM) of MJX's latched state, as close as the unpushed walks are to each other after as many
    steps (test_mjx_and_c_walk_the_same_way). Measured: 2.0 cm."""
    from mjxfall.sim.pd import pd_ctrl
    from mjxfall.sim.rollout import pass1
    from mjxfall.sweep.grid import push_grid
    from mjxfall.sweep.runner import scene_objects

    config, ctx, plan = walk_context
    robot = ctx.robot
    pushes = push_grid(config).pushes(0, 4, 4)  # the sweep's first chunk: its compiled pass 1
    p1 = jax.device_get(pass1(ctx.mx, robot, pushes, scene_objects(config, 0), ctx.rollout_configs[0]))
    i = 3  # 0 deg, 250 N, 3.1 s
    assert float(pushes.force[i]) == 250.0 and float(pushes.start[i]) == pytest.approx(3.1)
    fall_t, control_t = float(p1.fall_time[i]), float(p1.control_time[i])
    assert np.isfinite(fall_t) and np.isfinite(control_t)

    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = robot.nominal_qpos
    dt = float(m.opt.timestep)
    q_lock = None
    while d.time < control_t - 0.5 * dt:
        mujoco.mj_step1(m, d)
        if d.time >= fall_t - 0.5 * dt and q_lock is None:
            q_lock = d.qpos[robot.qpos_adr].copy()
        d.ctrl[:] = walk_ctrl_numpy(plan, robot, d) if q_lock is None else pd_ctrl(robot, d.qpos, d.qvel, q_lock)
        d.xfrc_applied[:] = 0.0
        if 3.1 - 0.5 * dt <= d.time < 3.2 - 0.5 * dt:
            d.xfrc_applied[robot.trunk_body, 0] = 250.0
        mujoco.mj_step2(m, d)
    mujoco.mj_forward(m, d)
    diff = d.subtree_com[robot.trunk_body] - np.asarray(p1.com_at_control[i])
    gap = np.linalg.norm(diff)
    print(f"pushed walk: fall trigger {fall_t:.3f} s, control trigger {control_t:.3f} s, MJX - C CoM {gap:.4f} m "
          f"({diff.round(4)})")
    assert abs(d.time - float(p1.latched.time[i])) < 1e-4  # MJX sums float32 time steps
    assert gap < 0.03
