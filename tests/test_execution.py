"""Strategy execution (mjxfall.sim.execution): joint targets for lifts and steps.

References: MuJoCo C kinematics for the MJX foot-to-foot Jacobian; closed
forms for the reference trajectory; real MJX simulation for the behaviour
(the robot is honest physics: joint PD on every joint toward the targets,
nothing holds the trunk). One jitted, vmapped ``lax.scan`` of 4 environments
x ``N_STEPS`` steps is compiled once by a module-scope fixture and reused by
every simulation test, the random-plan test included.

Measured with the defaults (ASIMO-like model, 5 ms steps, float32 MJX on the
CPU), which the tolerances below leave room around:
  lift 5 cm in 0.1 s from standing: the lifted sole is 46 mm up at
    lift_time, the stance sole within 0.7 mm of the floor;
  right foot forward-right by 0.22 m in 0.4 s while tipping forward (trunk
    at 0.2 m/s): lands 23 mm from the target, 0.6 mm into the floor, tilted
    1.4 deg, 55 mm peak clearance; the stance sole drifts 16 mm;
  left foot 0.26 m to the left in 0.4 s from standing: lands 18 mm from the
    target, 7 mm into the floor (the landing impact; 0.6 mm above it 0.1 s
    later), tilted 0.2 deg; the stance sole drifts 6 mm.
"""

from __future__ import annotations

import pathlib
import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxfall.kernels.strategies import Strategy, allowable_step
from mjxfall.robot import RobotModel, load_robot, nominal_data
from mjxfall.sim import execution as ex
from mjxfall.sim import mjx_state
from mjxfall.sim.pd import pd_ctrl


ASIMO_SPEC = pathlib.Path(__file__).resolve().parent.parent / "models" / "asimo_like.toml"
DT = 0.005  # s, the model's timestep
N_STEPS = 120  # 0.6 s
LIFT_TIME = 0.1  # s
LIFT_HEIGHT = 0.05  # m
STEP_DURATION = 0.4  # s
TARGET_RIGHT = (0.20, -0.20)  # forward-right of the right sole (0.006, -0.09): 0.22 m
TARGET_LEFT = (0.006, 0.35)  # left of the left sole (0.006, 0.09): 0.26 m
FORWARD_SPEED = 0.2  # m/s, trunk velocity of the gently falling start

LANDING_TOL = 0.05  # m, landed sole centre to the target (x-y)
FLOOR_TOL = 0.01  # m, sole height at landing, and of the stance sole during a lift
TILT_TOL = np.radians(5.0)  # landed sole tilt
STANCE_DRIFT_TOL = 0.03  # m, stance sole x-y drift during a step

ENV_LIFT, ENV_STEP_RIGHT, ENV_STEP_LEFT, ENV_NONE = range(4)


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_robot(None, ASIMO_SPEC)


def _plans(items) -> ex.ExecutionPlan:
    return jax.tree.map(lambda *a: jnp.stack(a), *items)


def _standard_plans():
    return _plans(
        [
            ex.make_execution_plan(Strategy.LIFT_LEFT, lift_time=LIFT_TIME, lift_height=LIFT_HEIGHT),
            ex.make_execution_plan(Strategy.STEP_RIGHT, TARGET_RIGHT, STEP_DURATION, lift_height=LIFT_HEIGHT),
            ex.make_execution_plan(Strategy.STEP_LEFT, TARGET_LEFT, STEP_DURATION, lift_height=LIFT_HEIGHT),
            ex.make_execution_plan(Strategy.NO_ACTION),
        ]
    )


@pytest.fixture(scope="module")
def simulate(robot):
    """(plans of 4 envs, qvel0 (4, nv)) -> traces; one compiled vmapped scan.

    Trace index k holds the sole frames at time k DT (the kinematics that
    ``mjx.step`` computed for the state it started from) and the targets
    returned at t = k DT.
    """
    mx = mjx.put_model(robot.mj_model)
    assert abs(float(mx.opt.timestep) - DT) < 1e-9
    locked = jnp.asarray(robot.nominal_joints, jnp.float32)
    qpos0 = jnp.asarray(robot.nominal_qpos, jnp.float32)

    def one(plan, qvel0):
        d0 = mjx.forward(mx, mjx.make_data(mx).replace(qpos=qpos0, qvel=qvel0))
        state = ex.init_execution(robot, d0, plan, locked)

        def step(carry, k):
            d, st = carry
            q, qd, st, done = ex.execution_targets(robot, mx, d, plan, st, k * DT)
            d = mjx.step(mx, d.replace(ctrl=pd_ctrl(robot, d.qpos, d.qvel, q, qd)))
            centres, axes = mjx_state.sole_frames(d, robot)
            finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
            return (d, st), dict(soles=centres, up=axes[:, 2, 2], q=q, qd=qd, done=done, finite=finite)

        _, trace = jax.lax.scan(step, (d0, state), jnp.arange(N_STEPS))
        return trace

    run = jax.jit(jax.vmap(one))

    def call(plans, qvel0):
        return jax.tree.map(np.asarray, run(plans, jnp.asarray(qvel0, jnp.float32)))

    return call


@pytest.fixture(scope="module")
def standard(robot, simulate):
    qvel0 = np.zeros((4, robot.mj_model.nv))
    dof = robot.root_dof_adr
    qvel0[ENV_STEP_RIGHT, dof] = FORWARD_SPEED  # gently falling forward
    qvel0[ENV_NONE, dof] = FORWARD_SPEED
    return simulate(_standard_plans(), qvel0)


def _index(t: float) -> int:
    return int(round(t / DT))


# --------------------------------------------------------------------------
# Kinematics and the reference, without simulation


@pytest.fixture(scope="module")
def nominal_mjx(robot):
    """mjx.Data at the nominal pose, kinematics from MuJoCo C (no compile)."""
    return mjx.put_data(robot.mj_model, nominal_data(robot))


def test_foot_jacobian_from_mjx_state_matches_mujoco_c(robot):
    rng = np.random.default_rng(1)
    m = robot.mj_model
    for _ in range(3):
        d = nominal_data(robot)
        d.qpos[robot.qpos_adr[robot.leg_joints]] += rng.uniform(-0.3, 0.3, 2 * robot.n_leg)
        quat = rng.normal(size=4)
        d.qpos[robot.root_qpos_adr + 3 : robot.root_qpos_adr + 7] = quat / np.linalg.norm(quat)
        mujoco.mj_forward(m, d)
        dx = mjx.put_data(m, d)
        centres_c, axes_c = robot.sole_frames(d)
        centres, axes = mjx_state.sole_frames(dx, robot)
        np.testing.assert_allclose(np.asarray(centres), centres_c, atol=1e-5)
        np.testing.assert_allclose(np.asarray(axes), axes_c, atol=1e-5)
        jac = np.asarray(ex.relative_foot_jacobian(robot, dx))
        np.testing.assert_allclose(jac, robot.foot_jacobian(d), atol=1e-5)
        # The rotation rows against mj_jac's rotational Jacobian of each foot.
        _, jacr = ex.leg_sole_jacobians(robot, dx, centres)
        for k, (leg, body) in enumerate(zip((robot.left_leg, robot.right_leg), robot.foot_bodies)):
            jr = np.zeros((3, m.nv))
            mujoco.mj_jacBody(m, d, None, jr, int(body))
            np.testing.assert_allclose(np.asarray(jacr[k]), jr[:, robot.dof_adr[leg]], atol=1e-5)


@pytest.mark.parametrize("strategy", [Strategy.STEP_RIGHT, Strategy.STEP_LEFT], ids=["right", "left"])
def test_relative_reference_starts_measured_and_ends_at_target_offset(robot, nominal_mjx, strategy):
    target = TARGET_RIGHT if strategy == Strategy.STEP_RIGHT else TARGET_LEFT
    plan = ex.make_execution_plan(strategy, target, STEP_DURATION, lift_height=LIFT_HEIGHT)
    st = ex.init_execution(robot, nominal_mjx, plan, robot.nominal_joints)
    centres = np.asarray(mjx_state.sole_frames(nominal_mjx, robot)[0], dtype=np.float64)
    rel = jax.jit(ex.relative_reference)
    r0, v0 = (np.asarray(a) for a in rel(st, 0.0))
    np.testing.assert_allclose(r0, centres[1] - centres[0], atol=1e-6)
    np.testing.assert_allclose(v0, 0.0, atol=1e-6)
    landed = np.array([*target, robot.floor_z])
    offset = landed - centres[0] if strategy == Strategy.STEP_RIGHT else centres[1] - landed
    for t in (STEP_DURATION, STEP_DURATION + 0.2):  # ends there and holds
        r1, v1 = (np.asarray(a) for a in rel(st, t))
        np.testing.assert_allclose(r1, offset, atol=1e-6)
        np.testing.assert_allclose(v1, 0.0, atol=1e-6)
    # Rate = derivative of the position (central differences), clearance reached.
    ts = np.linspace(0.0, STEP_DURATION, 161)
    rs, vs = (np.asarray(a) for a in jax.vmap(lambda t: rel(st, t))(jnp.asarray(ts, jnp.float32)))
    h = 1e-3
    fd = np.stack([(np.asarray(rel(st, t + h)[0]) - np.asarray(rel(st, t - h)[0])) / (2 * h) for t in ts[5:-5:10]])
    np.testing.assert_allclose(vs[5:-5:10], fd, atol=0.02)
    swing = 1 if strategy == Strategy.STEP_RIGHT else 0
    sign = 1.0 if swing == 1 else -1.0
    heights = sign * rs[:, 2] + centres[1 - swing, 2]
    assert heights.max() == pytest.approx(robot.floor_z + LIFT_HEIGHT, abs=1e-5)
    assert heights.min() >= robot.floor_z - 1e-6


def test_lift_and_no_action_references(robot, nominal_mjx):
    centres = np.asarray(mjx_state.sole_frames(nominal_mjx, robot)[0], dtype=np.float64)
    for strategy, sign in ((Strategy.LIFT_LEFT, -1.0), (Strategy.LIFT_RIGHT, 1.0)):
        plan = ex.make_execution_plan(strategy, lift_time=LIFT_TIME, lift_height=LIFT_HEIGHT)
        st = ex.init_execution(robot, nominal_mjx, plan, robot.nominal_joints)
        r, v = ex.relative_reference(st, LIFT_TIME)
        np.testing.assert_allclose(np.asarray(r), centres[1] - centres[0] + [0, 0, sign * LIFT_HEIGHT], atol=1e-6)
        np.testing.assert_allclose(np.asarray(v), 0.0, atol=1e-6)
        assert float(st.t_end) == pytest.approx(LIFT_TIME)
    plan = ex.make_execution_plan(Strategy.NO_ACTION)
    st = ex.init_execution(robot, nominal_mjx, plan, robot.nominal_joints)
    assert float(st.t_end) == 0.0
    np.testing.assert_allclose(np.asarray(ex.relative_reference(st, 0.2)[0]), centres[1] - centres[0], atol=1e-6)


def test_placement_moves_only_its_joints(robot, nominal_mjx):
    mx = mjx.put_model(robot.mj_model)
    n, legs = robot.n_joints, robot.leg_joints
    left, right = robot.left_leg, robot.right_leg
    cases = [
        (ex.make_execution_plan(Strategy.NO_ACTION), {}, []),
        (ex.make_execution_plan(Strategy.LIFT_LEFT), {}, [left]),
        (ex.make_execution_plan(Strategy.LIFT_RIGHT), {}, [right]),
        (ex.make_execution_plan(Strategy.STEP_RIGHT, TARGET_RIGHT, STEP_DURATION), {}, [right]),
        (ex.make_execution_plan(Strategy.STEP_LEFT, TARGET_LEFT, STEP_DURATION), {}, [left]),
        # The plain J_RL# over both legs (DESIGN 3.8) is one option away.
        (
            ex.make_execution_plan(Strategy.STEP_RIGHT, TARGET_RIGHT, STEP_DURATION),
            {"stance_weight": 1.0},
            [left, right],
        ),
    ]
    for plan, opts, moving in cases:
        st = ex.init_execution(robot, nominal_mjx, plan, robot.nominal_joints)
        qd = np.asarray(ex.placement_velocity(robot, mx, nominal_mjx, st, 0.05, after_step=False, **opts))
        moved = np.zeros(n, bool)
        for group in moving:
            moved[group] = True
        assert np.all(qd[~moved] == 0.0), (plan.strategy, qd)
        for group in moving:
            assert np.abs(qd[group]).max() > 0.1, (plan.strategy, qd)
        assert np.all(np.abs(qd[legs]) <= robot.velocity_limit[legs] * (1 + 1e-5))
        mask = np.asarray(ex.placement_joints(robot, plan.strategy))
        assert not mask[robot.upper_body].any()
        assert mask[left].all() == (int(plan.strategy) in (Strategy.LIFT_LEFT, Strategy.STEP_LEFT, Strategy.STEP_RIGHT))


def test_targets_are_clipped_to_joint_ranges_but_never_pulled_in(robot, nominal_mjx):
    plan = ex.make_execution_plan(Strategy.NO_ACTION)
    q0 = robot.nominal_joints.copy()
    knee = robot.joint_names.index("l_knee")
    q0[knee] = robot.joint_range[knee, 1] + 0.01  # a latched angle past its soft limit
    st = ex.init_execution(robot, nominal_mjx, plan, q0)
    push = np.zeros(robot.n_joints)
    push[knee] = 10.0  # further out: stopped
    push[robot.joint_names.index("torso_yaw")] = 1.0  # inside: moves
    q, qd, st2 = ex.integrate_targets(robot, st, jnp.zeros(robot.n_joints, jnp.float32), push, DT)
    q, qd = np.asarray(q), np.asarray(qd)
    assert q[knee] == np.float32(q0[knee]) and qd[knee] == 0.0
    yaw = robot.joint_names.index("torso_yaw")
    assert q[yaw] == pytest.approx(q0[yaw] + DT, abs=1e-6) and qd[yaw] == pytest.approx(1.0)
    np.testing.assert_array_equal(np.asarray(st2.q_target), q)


def test_execution_plan_from_planner_plan(robot):
    switch = jnp.asarray([0.0, 0.1, 0.1, 0.33, 0.41], jnp.float32)
    plan = types.SimpleNamespace(
        strategy=jnp.int32(Strategy.STEP_LEFT),
        chosen=jnp.int32(3),
        step_target=jnp.asarray([0.1, 0.4], jnp.float32),
        candidates=types.SimpleNamespace(switch_time=switch),
    )
    ep = ex.execution_plan_from(plan, robot, lift_height=0.04)
    assert int(ep.strategy) == Strategy.STEP_LEFT
    assert float(ep.step_duration) == pytest.approx(0.33)
    assert float(ep.lift_time) == pytest.approx(robot.lift_time)
    assert float(ep.landing_time) == pytest.approx(robot.landing_time)
    assert float(ep.lift_height) == pytest.approx(0.04)


# --------------------------------------------------------------------------
# Simulation


def test_standard_runs_are_finite(standard):
    assert standard["finite"].all()
    for key in ("q", "qd", "soles"):
        assert np.isfinite(standard[key]).all(), key


def test_no_action_keeps_locked_targets_exactly(robot, standard):
    q = standard["q"][ENV_NONE]
    locked = np.asarray(jnp.asarray(robot.nominal_joints, jnp.float32))
    np.testing.assert_array_equal(q, np.broadcast_to(locked, q.shape))
    assert np.all(standard["qd"][ENV_NONE] == 0.0)
    assert standard["done"][ENV_NONE].all()


def test_lifted_foot_leaves_the_ground(robot, standard):
    soles = standard["soles"][ENV_LIFT]
    window = slice(0, _index(LIFT_TIME + 0.1) + 1)
    lifted = soles[window, 0, 2] - robot.floor_z
    stance = soles[window, 1, 2] - robot.floor_z
    assert lifted.max() > LIFT_HEIGHT / 2, lifted.max()
    at_lift_time = soles[_index(LIFT_TIME), 0, 2] - robot.floor_z
    assert 0.7 * LIFT_HEIGHT < at_lift_time < 1.3 * LIFT_HEIGHT, at_lift_time  # measured 4.6 cm
    assert np.abs(stance).max() < FLOOR_TOL, np.abs(stance).max()
    # Only the lifted leg's targets move; the stance leg and upper body stay locked exactly.
    q = standard["q"][ENV_LIFT]
    locked = np.float32(robot.nominal_joints)
    still = np.setdiff1d(np.arange(robot.n_joints), robot.left_leg)
    np.testing.assert_array_equal(q[:, still], np.broadcast_to(locked[still], (len(q), len(still))))
    assert np.abs(q[:, robot.left_leg] - locked[robot.left_leg]).max() > 0.1
    # Done at lift_time, then the targets hold.
    done = standard["done"][ENV_LIFT]
    k_done = _index(LIFT_TIME)
    assert not done[: k_done - 1].any() and done[k_done + 1 :].all()
    np.testing.assert_array_equal(q[k_done + 1 :], np.broadcast_to(q[k_done + 1], q[k_done + 1 :].shape))


@pytest.mark.parametrize(
    "env, swing, target", [(ENV_STEP_RIGHT, 1, TARGET_RIGHT), (ENV_STEP_LEFT, 0, TARGET_LEFT)], ids=["right", "left"]
)
def test_stepping_foot_lands_on_its_target(robot, standard, env, swing, target):
    soles, up = standard["soles"][env], standard["up"][env]
    k_land = _index(STEP_DURATION)
    landed = soles[k_land, swing]
    error = np.linalg.norm(landed[:2] - np.asarray(target))
    assert error < LANDING_TOL, f"landed {error * 100:.1f} cm from the target"  # measured 1.8-2.3 cm
    assert abs(landed[2] - robot.floor_z) < FLOOR_TOL, landed[2]
    assert np.arccos(np.clip(up[k_land, swing], -1, 1)) < TILT_TOL
    # It cleared the floor on the way, and it stays put after landing.
    assert soles[:k_land, swing, 2].max() > robot.floor_z + LIFT_HEIGHT / 2
    later = soles[k_land + 20, swing]
    assert np.linalg.norm(later[:2] - np.asarray(target)) < LANDING_TOL
    assert abs(later[2] - robot.floor_z) < FLOOR_TOL
    # The stance foot stayed where it was.
    drift = np.linalg.norm(soles[: k_land + 1, 1 - swing, :2] - soles[0, 1 - swing, :2], axis=1).max()
    assert drift < STANCE_DRIFT_TOL, drift
    # Only the swing leg moved (default stance_weight 0); done at step_duration, then hold.
    q = standard["q"][env]
    locked = np.float32(robot.nominal_joints)
    swing_leg = robot.right_leg if swing == 1 else robot.left_leg
    still = np.setdiff1d(np.arange(robot.n_joints), swing_leg)
    np.testing.assert_array_equal(q[:, still], np.broadcast_to(locked[still], (len(q), len(still))))
    done = standard["done"][env]
    assert not done[: k_land - 1].any() and done[k_land + 1 :].all()
    np.testing.assert_array_equal(q[k_land + 1 :], np.broadcast_to(q[k_land + 1], q[k_land + 1 :].shape))
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    assert np.all(q >= np.float32(lo) - 1e-6) and np.all(q <= np.float32(hi) + 1e-6)


def _random_plans(robot: RobotModel, rng: np.random.Generator, n: int) -> ex.ExecutionPlan:
    """Random strategies; step targets drawn from the allowable stepping region."""
    soles = robot.sole_frames(nominal_data(robot))[0][:, :2]
    items = []
    for _ in range(n):
        strategy = Strategy(int(rng.integers(0, 5)))
        target = None
        if strategy in (Strategy.STEP_LEFT, Strategy.STEP_RIGHT):
            swing = 0 if strategy == Strategy.STEP_LEFT else 1
            stance = soles[1 - swing]
            side = 1.0 if swing == 0 else -1.0
            while True:
                radius = rng.uniform(0.2, robot.leg_spread)
                angle = side * np.radians(rng.uniform(10.0, 170.0))
                target = stance + radius * np.array([np.cos(angle), np.sin(angle)])
                ok = allowable_step(
                    jnp.asarray(target), jnp.asarray(stance), 0.0, swing, robot.leg_spread, robot.min_foot_gap
                )
                if bool(ok):
                    break
        items.append(
            ex.make_execution_plan(
                strategy,
                target,
                step_duration=rng.uniform(0.2, 0.6),
                lift_time=rng.uniform(0.05, 0.15),
                landing_time=rng.uniform(0.05, 0.15),
                lift_height=rng.uniform(0.02, 0.08),
            )
        )
    return _plans(items)


def test_random_plans_stay_finite(robot, simulate):
    rng = np.random.default_rng(7)
    for _ in range(2):
        plans = _random_plans(robot, rng, 4)
        qvel0 = np.zeros((4, robot.mj_model.nv))
        qvel0[:, robot.root_dof_adr : robot.root_dof_adr + 2] = rng.uniform(-0.3, 0.3, (4, 2))
        trace = simulate(plans, qvel0)
        assert trace["finite"].all()
        for key in ("q", "qd", "soles"):
            assert np.isfinite(trace[key]).all(), key
        q = trace["q"]
        assert np.all(q >= np.float32(robot.joint_range[:, 0]) - 1e-6)
        assert np.all(q <= np.float32(robot.joint_range[:, 1]) + 1e-6)
        # Non-steps carry NaN targets: they never leak into the targets.
        assert np.isnan(np.asarray(plans.step_target)[np.asarray(plans.strategy) < Strategy.STEP_LEFT]).all()
