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
