"""The MJX validation tier: pass 2 (execution from the latched state) and validate().

One batch of 4 pushes. Compiled programs are shared by module fixtures:
pass 1 and the batched planner once (inside ``validate``), pass 2 once
(``validate``'s pass 2 and the hand-built plans of ``hand`` run the same
compiled program: a Plan is converted to an ExecutionPlan outside the jit).

Measured (CPU, float32 MJX, 5 ms Euler; ``pytest -s`` prints them):
  No Action from the latched state (envs 0 and 3): touchdown 1.045 / 1.460 s
    in both passes (0 ms apart), directions 0.00 / 169.95 deg vs -0.00 /
    169.96 deg; the object hit is kept.
  Hand-built lift of the left leg (5 cm in lift_time 0.15 s) while tipping
    forward: the sole centre peaks 5.3 cm above the floor.
  Hand-built step of the right foot 0.25 m forward in 0.4 s while tipping
    forward: lands 2.1 cm from the target (x-y), 4.6 mm into the floor, peak
    clearance 6.1 cm, stance sole drift 1.2 cm.
  The planner's own step (env 0, object ahead: STEP_LEFT, switch time
    0.358 s when timed with J_RL# over both legs: lift 0.15 + move at the
    quintic's peak joint speed + landing 0.15): at 0.358 s the sole was down
    (2 mm up), 6.3 cm from its target; the fall was caught, nothing hit:
    rescued. Timed for the swing leg alone the step lands later and this
    fall is no longer caught: it reaches the object. (With the move timed at
    the mean joint speed, 0.219 s, it was 13 cm off and 2.7 cm up.)
  Motors off before touchdown in every fall; max |ctrl| after off = 0.
"""

from __future__ import annotations

import math

import jax
import jax.monitoring
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from mjxfall.kernels.planner import default_planner_config
from mjxfall.kernels.push import Push
from mjxfall.kernels.strategies import Strategy
from mjxfall.robot import load_robot, nominal_data
from mjxfall.sim import execution as ex
from mjxfall.sim import rollout
from mjxfall.sim import pass2 as P2
from mjxfall.sim import validate as V
from mjxfall.sim.outcomes import Status

from tests.test_robot import ASIMO_SPEC
from tests.test_shaping import MAX_TIME_S, make_config  # the cap: 3.0 s, 600 steps

PUSH_S = 0.1
# env 0: forward, an object on its path; 1: forward-left (both soles down at the
# control trigger); 2: forward, harder; 3: back-left.
DIRECTIONS_DEG = np.array([0.0, 20.0, 0.0, 135.0])
FORCES_N = np.array([400.0, 420.0, 450.0, 400.0])
B = 4
N_OBJ = 2
ENV_OBJECT, ENV_LIFT, ENV_STEP, ENV_OTHER = range(B)

LIFT_HEIGHT = 0.05  # m, the hand-built lift
STEP_DURATION = 0.4  # s, the hand-built step
STEP_RADIUS = 0.25  # m, forward of the swing sole's latched position
LIFT_CLEAR = 0.02  # m, the lifted sole centre must rise at least this far above the floor
LANDING_TOL = 0.05  # m, landed sole centre (x-y) to the target
PLANNER_LANDING_TOL = 0.10  # m, the same for the planner's own step, at its switch time
FLOOR_TOL = 0.012  # m, landed sole centre height
TD_TOL = 0.020  # s, No Action pass 2 vs pass 1
DIR_TOL = math.radians(2.0)


_PASS2_TRACES = []
_PASS2_EXECUTABLES = []  # one entry per executable of pass 2 XLA made (compiled, or loaded from the persistent cache)


@pytest.fixture(scope="module", autouse=True)
def _count_pass2_traces():
    """Count this module's traces of pass 2 (its per-environment start runs once per trace) and the executables
    made from them (autouse: set up before the other fixtures)."""
    original = P2._env_start

    def counted(*args, **kwargs):
        _PASS2_TRACES.append(1)  # runs at trace time only
        return original(*args, **kwargs)

    def executable(event: str, seconds: float, **kwargs) -> None:
        if event.endswith("backend_compile_duration") and kwargs.get("fun_name") == "jit(_pass2_run)":
            _PASS2_EXECUTABLES.append(seconds)

    P2._env_start = counted
    jax.monitoring.register_event_duration_secs_listener(executable)
    yield
    jax.monitoring.unregister_event_duration_listener(executable)
    P2._env_start = original


@pytest.fixture(scope="module")
def robot():
    return load_robot(None, ASIMO_SPEC)


@pytest.fixture(scope="module")
def mx(robot):
    return mjx.put_model(robot.mj_model)


@pytest.fixture(scope="module")
def config(robot):
    """tests/test_shaping.py's config (horizon 1.5 s, cap 3.0 s, qpos recorded): the same shapes and statics, so
    pass 1, the planner and pass 2 here are the programs that module compiled (conftest.SHARED_SCOPES runs the
    two on one worker; the persistent cache hands them over)."""
    return make_config(robot)


@pytest.fixture(scope="module")
def pushes(robot):
    com_height = float(nominal_data(robot).subtree_com[robot.trunk_body][2] - robot.floor_z)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return Push(
        direction=f32(np.deg2rad(DIRECTIONS_DEG)),
        force=f32(FORCES_N),
        duration=f32(np.full(B, PUSH_S)),
        height=f32(np.full(B, com_height)),
    )


@pytest.fixture(scope="module")
def objects():
    obj = np.zeros((B, N_OBJ, 4), np.float32)
    obj[ENV_OBJECT, 0] = [0.8, 0.0, 0.15, 1.0]  # on the forward fall path: the baseline hits it
    obj[ENV_OTHER, 1] = [0.0, 0.0, 0.0, 1.0]  # padding
    return jnp.asarray(obj)


@pytest.fixture(scope="module")
def validation(mx, robot, pushes, objects, config):
    val = V.validate(mx, robot, pushes, objects, config, default_planner_config(), robot.planner_params(),
                     controller="placement")
    return jax.tree.map(np.asarray, val)


def _hand_plans(p1, robot):
    """NA, lift the left leg, step the right foot STEP_RADIUS forward, NA."""
    soles = np.asarray(p1.planner_state.sole_centers)  # world x-y at the control trigger
    target = soles[ENV_STEP, 1] + np.array([STEP_RADIUS, 0.0])
    items = [
        ex.make_execution_plan(Strategy.NO_ACTION),
        ex.make_execution_plan(Strategy.LIFT_LEFT, lift_time=robot.lift_time, lift_height=LIFT_HEIGHT),
        ex.make_execution_plan(
            Strategy.STEP_RIGHT, target, STEP_DURATION, robot.lift_time, robot.landing_time, LIFT_HEIGHT
        ),
        ex.make_execution_plan(Strategy.NO_ACTION),
    ]
    return jax.tree.map(lambda *a: jnp.stack(a), *items), target


@pytest.fixture(scope="module")
def hand(mx, robot, pushes, objects, config, validation):
    p1 = jax.tree.map(jnp.asarray, validation.pass1)
    plans, target = _hand_plans(validation.pass1, robot)
    res = P2.pass2(mx, robot, pushes, objects, p1, plans, config)
    return jax.tree.map(np.asarray, res), target


# --------------------------------------------------------------------------


def test_all_pushes_reach_the_control_trigger(validation):
    assert validation.control_triggered.all()
    assert validation.pass2.executed.all()


def test_no_action_reproduces_pass1(validation, hand):
    res, _ = hand
    o1 = validation.baseline
    for e in (ENV_OBJECT, ENV_OTHER):
        o2 = jax.tree.map(lambda x: x[e], res.outcome)
        print(f"env {e}: touchdown p1 {o1.touchdown_time[e]:.3f} p2 {o2.touchdown_time:.3f} s; direction p1 "
              f"{math.degrees(o1.actual_direction[e]):.2f} p2 {math.degrees(o2.actual_direction):.2f} deg")
        assert o2.status == o1.status[e] and o2.fell == o1.fell[e] and o2.hit == o1.hit[e]
        np.testing.assert_array_equal(o2.hit_objects, o1.hit_objects[e])
        assert abs(o2.touchdown_time - o1.touchdown_time[e]) <= TD_TOL
        diff = (o2.actual_direction - o1.actual_direction[e] + math.pi) % (2 * math.pi) - math.pi
        assert abs(diff) <= DIR_TOL
    # The object on the forward path is hit by the baseline and by No Action alike.
    assert o1.hit[ENV_OBJECT] and res.outcome.hit[ENV_OBJECT]


def test_lifted_sole_rises_clear_of_the_floor(validation, hand, robot):
    res, _ = hand
    # The lifted (left) sole was on the floor at the control trigger.
    assert validation.pass1.planner_state.in_contact[ENV_LIFT, 0]
    h = res.swing_max_height[ENV_LIFT]
    top = res.landing_pos[ENV_LIFT, 2] - robot.floor_z
    print(f"lift: max sole centre height {h * 100:.1f} cm, at lift_time {top * 100:.1f} cm")
    assert h > LIFT_CLEAR
    assert res.done_executing[ENV_LIFT]


def test_stepping_sole_lands_near_its_target(hand, robot):
    res, target = hand
    landed = res.landing_pos[ENV_STEP]
    err = float(np.linalg.norm(landed[:2] - target))
    print(f"step: landed {err * 100:.1f} cm from the target, {(landed[2] - robot.floor_z) * 1000:.1f} mm above the floor, "
          f"peak clearance {res.swing_max_height[ENV_STEP] * 100:.1f} cm, stance drift {res.stance_drift[ENV_STEP] * 100:.1f} cm")
    assert res.done_executing[ENV_STEP]
    assert err < LANDING_TOL
    assert abs(landed[2] - robot.floor_z) < FLOOR_TOL
    assert res.swing_max_height[ENV_STEP] > LIFT_CLEAR


def test_torques_are_zero_after_motors_off(validation, hand):
    for res in (validation.pass2, hand[0]):
        print("motors off at", res.motors_off_time, "max |ctrl| after", res.max_ctrl_after_off)
        fell = res.outcome.fell
        assert res.motors_off[fell].all()  # every fall passes the inclination limit
        assert np.isfinite(res.motors_off_time[res.motors_off]).all()
        assert np.isnan(res.motors_off_time[~res.motors_off]).all()
        assert (res.max_ctrl_after_off == 0.0).all()
        assert (res.motors_off_time[fell] <= res.outcome.end_time[fell]).all()


def test_planner_plans_are_executed(validation, robot):
    plan, res = validation.plan, validation.pass2
    np.testing.assert_array_equal(res.plan.strategy, plan.strategy)
    for e in range(B):
        s = int(plan.strategy[e])
        print(f"env {e}: {Strategy(s).name}, step target {plan.step_target[e]}, switch "
              f"{plan.candidates.switch_time[e, plan.chosen[e]]:.3f} s, swing max {res.swing_max_height[e] * 100:.1f} cm, "
              f"at t_end {res.landing_pos[e]}")
        if s in (Strategy.LIFT_LEFT, Strategy.LIFT_RIGHT):
            assert res.swing_max_height[e] > LIFT_CLEAR
        if s in (Strategy.STEP_LEFT, Strategy.STEP_RIGHT):
            # It leaves the floor and, at the planner's switch time, is down near its target.
            assert res.swing_max_height[e] > LIFT_CLEAR
            miss = np.linalg.norm(res.landing_pos[e, :2] - plan.step_target[e])
            assert miss < PLANNER_LANDING_TOL and abs(res.landing_pos[e, 2] - robot.floor_z) < FLOOR_TOL
            print(f"  planner step: at its switch time {miss * 100:.1f} cm from the target (x-y), "
                  f"{(res.landing_pos[e, 2] - robot.floor_z) * 100:.1f} cm above the floor")


def test_validate_outputs_are_finite_and_flags_consistent(validation):
    v = validation
    b, c = v.baseline, v.controller
    for o in (b, c):
        assert (o.status != Status.DIVERGED).all()
        assert np.isfinite(o.touchdown_time[o.fell]).all()
    assert np.isfinite(v.plan.predicted_direction).all() and np.isfinite(v.plan.predicted_time).all()
    assert np.isfinite(v.pass2.final_qpos).all()
    harmless = lambda o: ~o.hit & ~np.isin(o.status, [Status.DELAYED, Status.DIVERGED])  # noqa: E731
    np.testing.assert_array_equal(c.harmless, harmless(c))
    np.testing.assert_array_equal(v.rescued, b.hit & harmless(c))
    np.testing.assert_array_equal(v.harmed, ~b.hit & c.hit)
    # Every rollout ran to rest or to the cap, and a fall is a fall whenever it happened.
    assert (b.at_rest | (b.end_time >= MAX_TIME_S - 0.01)).all() and (c.at_rest | (c.end_time >= MAX_TIME_S - 0.01)).all()
    np.testing.assert_array_equal(c.fell, np.isfinite(c.touchdown_time))
    # The object ahead: the baseline hits it and the planner steps. (Its step, predicted caught, no longer
    # catches this fall in MJX since steps are timed for the swing leg alone: the pendulum's catch test is
    # too optimistic for a step landed this late; README, "Planner predictions against MJX". A caught
    # fall counts as harmless in tests/test_outcomes.py; rescued = baseline hit & harmless just above.)
    assert b.hit[ENV_OBJECT] and int(v.plan.strategy[ENV_OBJECT]) in (Strategy.STEP_LEFT, Strategy.STEP_RIGHT)
    np.testing.assert_array_equal(v.unavoidable, v.plan.unavoidable & v.control_triggered)
    both = np.isfinite(v.plan.predicted_direction) & np.isfinite(c.actual_direction)
    assert np.isfinite(v.prediction_error[both]).all() and np.isnan(v.prediction_error[~both]).all()
    expect = (v.plan.predicted_direction - c.actual_direction + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(v.prediction_error[both], expect[both], atol=1e-5)
    assert (np.abs(v.prediction_error[both]) <= np.pi).all()
    for e in range(B):
        print(f"env {e}: {Strategy(int(v.plan.strategy[e])).name}, baseline hit {b.hit[e]} safe {b.safe[e]}, "
              f"controller hit {c.hit[e]} safe {c.safe[e]}, rescued {v.rescued[e]}, harmed {v.harmed[e]}, "
              f"prediction error {math.degrees(v.prediction_error[e]):.1f} deg")


def test_pass2_stops_once_every_environment_is_finished(validation, config, robot):
    """Pass 2 simulates the steps of its slowest environment from the control trigger, rounded up to a segment
    (``mjxfall.sim.segments``), not ``n_steps``: the cap is absolute time and pass 2 starts at the trigger."""
    p1, p2 = validation.pass1, validation.pass2
    dt = robot.mj_model.opt.timestep
    size = rollout.segment_length(config)
    ran = p2.executed
    last = np.rint((p2.outcome.end_time[ran] - p1.latched.time[ran]) / dt).astype(int)  # last monitored step
    assert (p2.steps_run == p2.steps_run[0]).all()
    assert p2.steps_run[0] == -(-(int(last.max()) + 1) // size) * size
    assert p2.steps_run[0] < config.n_steps


def test_pass2_compiled_once(validation, hand):
    """validate()'s pass 2 (a planner Plan on pass 1's device arrays) and the hand-built ExecutionPlans (on pass 1's
    results round-tripped through NumPy, as ``hand`` does) share one executable: traced and compiled once here, or
    loaded whole from the executables store (tests/conftest.py keeps it on) where another module kept it."""
    assert len(P2._pass2_jit._loaded) == 1  # one executable held, under one key
    assert len(_PASS2_TRACES) == len(_PASS2_EXECUTABLES) <= 1, (_PASS2_TRACES, _PASS2_EXECUTABLES)


# -------------------------------------------------------------------- oracle


@pytest.fixture(scope="module")
def oracle_result(mx, robot, pushes, objects, config, validation):
    from mjxfall.sim.oracle import oracle

    chosen = sorted({int(c) for c in validation.plan.chosen})
    rows = sorted({0, 1, 2, *chosen})
    val = jax.tree.map(jnp.asarray, validation)
    return oracle(mx, robot, pushes, objects, val, config, default_planner_config(), candidates=rows), rows


def test_oracle_no_action_is_the_baseline_and_best_is_consistent(oracle_result, validation):
    """The oracle's No Action row is pass 1; rejected candidates are simulated too; the best is harmless whenever
    any candidate is, and scores lowest; regret and rescuable follow their definitions."""
    o, rows = oracle_result
    v = validation
    trig = v.control_triggered
    np.testing.assert_array_equal(o.hit[trig, 0], v.baseline.hit[trig])
    d = o.direction[trig, 0] - v.baseline.actual_direction[trig]
    assert np.all(np.abs((d + np.pi) % (2 * np.pi) - np.pi) < DIR_TOL)
    assert o.hit[ENV_OBJECT, 0]  # the object ahead is hit without a controller
    not_run = np.setdiff1d(np.arange(o.simulated.shape[1]), rows)
    assert not o.simulated[:, not_run].any() and (o.status[:, not_run] == -1).all()
    # Simulated whatever the planner said: the rows asked for run in every triggered push.
    assert o.simulated[np.ix_(trig, rows)].all()
    np.testing.assert_array_equal(o.rejected == 0, o.planner_valid | ~trig[:, None])
    for e in np.flatnonzero(trig):
        k = int(o.best[e])
        assert o.simulated[e, k]
        assert o.best_harmless[e] == o.any_harmless[e] == o.harmless[e].any()
        pool = o.harmless[e] if o.any_harmless[e] else o.simulated[e]
        assert o.score[e, k] <= o.score[e, pool].min()
        assert o.best_strategy[e] == v.plan.candidates.strategy[e, k]
        chosen_ok = o.harmless[e, int(v.plan.chosen[e])]
        assert o.planner_choice_harmless[e] == chosen_ok
        assert o.regret[e] == (o.any_harmless[e] and not chosen_ok)
        assert o.rescuable[e] == (v.baseline.hit[e] and o.any_harmless[e])
        print(f"env {e}: best {Strategy(int(o.best_strategy[e])).name} (row {k}), any harmless {o.any_harmless[e]}, "
              f"planner's choice harmless {chosen_ok}")


def test_rejection_reasons():
    """Why a candidate was rejected, from the planner's own fields (hand-computed rows)."""
    from mjxfall.sim.oracle import REJECT_INCOMPLETE, REJECT_NOT_ALLOWABLE, REJECT_SINGLE_SUPPORT, \
        REJECT_STANCE_OFF_FLOOR, rejection_flags, rejection_label

    S = Strategy
    strategy = np.array([[S.NO_ACTION, S.LIFT_LEFT, S.LIFT_RIGHT, S.STEP_LEFT, S.STEP_RIGHT, S.STEP_RIGHT]])
    valid = np.array([[True, False, False, False, False, True]])
    complete = np.array([[True, True, False, True, False, True]])
    contact = np.array([[True, False]])  # only the left sole down
    flags = rejection_flags(strategy, valid, complete, contact)
    assert flags.tolist() == [[0, REJECT_SINGLE_SUPPORT, REJECT_SINGLE_SUPPORT | REJECT_INCOMPLETE,
                               REJECT_STANCE_OFF_FLOOR, REJECT_INCOMPLETE, 0]]
    both = rejection_flags(strategy[:, 3:4], np.array([[False]]), np.array([[True]]), np.array([[True, True]]))
    assert both.tolist() == [[REJECT_NOT_ALLOWABLE]]
    assert rejection_label(REJECT_NOT_ALLOWABLE | REJECT_INCOMPLETE) == "not_allowable+incomplete"
    assert rejection_label(0) == ""


def test_a_fall_margin_spares_pushes_the_locked_robot_catches(mx, robot, config):
    """The fall trigger's margin (``PlannerConfig.fall_margin``): a false alarm spared, a fall kept.

    A 300 N sideways push (env 0, and its mirror image, env 2) takes the
    capture point just past the sole's edge: at the default margin (0 m)
    the trigger fires, the joints lock, and the locked robot is caught all
    the same (a false alarm: balancing stopped for nothing); with a 0.06 m
    margin it never fires and the balance PD keeps the robot standing. A
    forward push (env 1, 350 N; env 3, 300 N) falls under both, triggered
    later with the margin but still well before touchdown. Runs pass 1 with
    the module's compiled program (same shapes and static settings; the
    margin is traced). Measured: envs 0 / 2 trigger at 0.545 s and are
    caught at 0 m; env 1 triggers at 0.09 s at 0 m and 0.315 s at 0.06 m,
    env 3 at 0.16 s and 0.755 s (touchdown 1.67 s). A 0.06 m lateral margin
    (``PlannerConfig.lateral_fall_margin``: only for a sideways exit) spares
    the sideways pushes as well and triggers the forward ones at the very
    instant the 0 m margin does. The README's "Fall trigger" has the trade
    over the paper grid, and why 0 m stays the default.
    """
    from mjxfall.kernels.planner import make_planner_config

    margin = 0.06
    assert float(config.planner.fall_margin) == 0.0
    com_height = float(nominal_data(robot).subtree_com[robot.trunk_body][2] - robot.floor_z)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    pushes = Push(direction=f32(np.deg2rad([90.0, 0.0, -90.0, 0.0])), force=f32([300.0, 350.0, 300.0, 300.0]),
                  duration=f32(np.full(B, PUSH_S)), height=f32(np.full(B, com_height)))
    empty = jnp.zeros((B, N_OBJ, 4), jnp.float32)
    edge, spared, lateral = (jax.tree.map(np.asarray, rollout.pass1(
        mx, robot, pushes, empty, config.replace(planner=make_planner_config(**settings))))
        for settings in ({}, {"fall_margin": margin}, {"lateral_fall_margin": margin}))
    for name, r in (("0 m", edge), (f"{margin} m", spared), (f"{margin} m lateral", lateral)):
        print(f"{name}: triggered {r.fall_triggered.tolist()} at {np.round(r.fall_time, 3).tolist()} s, "
              f"status {[Status(int(s)).name for s in r.outcome.status]}, "
              f"touchdown {np.round(r.outcome.touchdown_time, 3).tolist()} s")
    for e in (0, 2):  # a false alarm at the edge; balancing goes on under the margin
        assert edge.fall_triggered[e] and edge.outcome.status[e] == Status.CAUGHT, e
        for r in (spared, lateral):
            assert not r.fall_triggered[e] and r.outcome.status[e] == Status.NO_FALL, e
    for e in (1, 3):  # a real fall under all three
        for r in (edge, spared, lateral):
            assert r.fall_triggered[e] and r.outcome.status[e] == Status.FELL, e
        assert spared.fall_time[e] > edge.fall_time[e], e
        assert spared.outcome.touchdown_time[e] - spared.fall_time[e] > 0.5, e
        assert lateral.fall_time[e] == edge.fall_time[e], e  # a sagittal exit keeps its lead time


# -------------------------------------------------------------------- refill


# Refill against side by side: XLA:CPU's results depend at float32 round-off on the lane an environment takes in
# the batch (the same four pushes batched with four others end their falls centimetres apart), and refill moves
# pushes between lanes, so the comparison has tolerances. Measured here (pytest -s prints them): pass 1's CoM at
# the control trigger 7e-9 m apart, touchdown and hit times equal, directions 0.011 deg, rest 15 ms; pass 2's
# times equal, directions 0.0003 deg. Tolerances: trigger times 1e-6 s, positions at the control trigger 1e-5 m,
# event times 10 ms, directions 0.5 deg, statuses and hits equal.
_TIME_TOL = 0.010  # s
_POS_TOL = 1e-5  # m, rad (latched state)
_DIR_TOL = math.radians(0.5)


def _outcome_close(a, b, what):
    np.testing.assert_array_equal(a.status, b.status, err_msg=f"{what} status")
    np.testing.assert_array_equal(a.hit, b.hit, err_msg=f"{what} hit")
    np.testing.assert_array_equal(a.hit_object, b.hit_object, err_msg=f"{what} hit_object")
    for name in ("touchdown_time", "hit_time"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=_TIME_TOL, err_msg=f"{what} {name}")
    diff = np.abs(np.angle(np.exp(1j * (a.actual_direction - b.actual_direction))))
    np.testing.assert_array_equal(np.isnan(a.actual_direction), np.isnan(b.actual_direction))
    assert np.nanmax(diff, initial=0.0) <= _DIR_TOL, f"{what} direction {np.degrees(np.nanmax(diff))} deg"
    return {name: float(np.nanmax(np.abs(getattr(a, name) - getattr(b, name)), initial=0.0))
            for name in ("touchdown_time", "hit_time", "end_time")} | {"direction_deg": float(np.degrees(
                np.nanmax(diff, initial=0.0)))}


def test_refill_slots_give_the_side_by_side_results(mx, robot, pushes, objects, config, validation):
    """Two environments taking the four pushes in turn (``RolloutConfig.slots``, as a CPU sweep runs its chunks:
    ``sweep.devices.rollout_slots``) give the side-by-side batch's pass 1 and pass 2 (the placement controller; a
    pass-2 push starts its own controller clock in whichever slot it lands), in no more environment-steps."""
    refill = config.replace(slots=2, record_qpos=False)  # a refilled batch records no paths
    traced = len(_PASS2_TRACES)
    p1 = jax.tree.map(np.asarray, rollout.pass1(mx, robot, pushes, objects, refill))
    side = validation.pass1
    for name in ("fall_triggered", "control_triggered", "steady"):
        np.testing.assert_array_equal(getattr(p1, name), getattr(side, name), err_msg=name)
    for name in ("fall_time", "control_time"):
        np.testing.assert_allclose(getattr(p1, name), getattr(side, name), atol=1e-6, err_msg=name)
    np.testing.assert_allclose(p1.com_at_control, side.com_at_control, atol=_POS_TOL)
    np.testing.assert_allclose(p1.latched.qpos, side.latched.qpos, atol=_POS_TOL)
    d1 = _outcome_close(p1.outcome, side.outcome, "pass 1")
    p2 = jax.tree.map(np.asarray, P2.pass2(mx, robot, pushes, objects, side, validation.plan, refill))
    del _PASS2_TRACES[traced:]  # test_pass2_compiled_once counts the side-by-side program only
    d2 = _outcome_close(p2.outcome, validation.pass2.outcome, "pass 2")
    np.testing.assert_allclose(p2.motors_off_time, validation.pass2.motors_off_time, atol=_TIME_TOL)
    print(f"refill vs side by side: pass 1 {d1}, com at control "
          f"{np.abs(p1.com_at_control - side.com_at_control).max():.2e} m; pass 2 {d2}")
    print(f"env-steps: pass 1 {2 * p1.steps_run[0]} (refill) vs {B * side.steps_run[0]}, pass 2 "
          f"{2 * p2.steps_run[0]} vs {B * validation.pass2.steps_run[0]}")
    assert 2 * p1.steps_run[0] <= B * side.steps_run[0]
    assert 2 * p2.steps_run[0] <= B * validation.pass2.steps_run[0]


def test_refill_refuses_records(mx, robot, pushes, objects, config):
    with pytest.raises(ValueError, match="slots"):
        rollout.pass1(mx, robot, pushes, objects, config.replace(slots=2, record_com=True))
