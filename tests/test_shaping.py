"""Inertia shaping in the closed loop (mjxfall.sim.shaping in pass 2) and the controller variants.

One batch of 4 pushes (0.1 s at the CoM height) on the ASIMO-like robot with
two posts (world ``[x, y, r, height]``: ``(0.80, 0.05, 0.15, 1.0)`` ahead
and ``(0.15, -0.85, 0.15, 1.0)`` to the right), horizon 1.5 s + 0.15 s:

  env 0: -90 deg, 450 N; env 1: -75 deg, 450 N: pushed right into the right
    post; no step is safe, the planner keeps No Action with partial
    (= whole-body) shaping towards the big safe region's bisector (144 deg);
  env 2: -105 deg, 450 N: a right step, flagged for partial shaping;
  env 3: 0 deg, 420 N: a left step towards the post ahead.

``validate_variants`` runs pass 1 and the planner once, pass 2 without
shaping (placement) and with the ``InertiaShaper`` (``partial`` and ``all``
share one compiled program), qpos recorded every step: ``batch_variants``
computes them once per process for this module and
tests/test_pass2_mujoco_c.py, which compares them with MuJoCo C.

Measured (CPU, float32 MJX; ``pytest -s`` prints them; the same pushes with
``scripts/inertia_ablation.py``):
  plans: No Action / No Action / step right / step left; partial shaping
    flagged in envs 0-2; desired directions 144.4 / 144.2 / 144.6 deg (the
    bisector of the big safe region nearest the placement-only direction);
  none: hits a post in all 4 pushes (directions -89.8 / -90.8 / -90.4 / 0);
  placement: -89.8 / -90.8 / -103.7 deg (env 3 leans on the post ahead and
    does not touch down within the horizon); safe: env 2 only;
  partial: -121.3 / -132.2 / -103.6 deg: turns towards the desired
    direction of +31.5 / +41.5 / -0.1 deg vs placement, mean +24.3 deg;
  all (defaults k = 3 /s, 0.3 of the speed limits; No Action shaped
    towards the desired direction from the trigger on, whole-body shaping
    only for a certain fall at least 15 deg inside a blocked arc): -121.3 /
    -132.2 / -100.9 / -50.1 deg: +31.5 / +41.5 / -2.8 / +6.6 deg, mean
    +19.2 deg over the 4 baseline-hit pushes; whole-body shaping started in
    envs 1-3 (0.09, 0.385, 0.435 s after the control trigger), never in env 0;
  partial and all make envs 0 and 1 safe (rescued) and env 2 unsafe (its
    arms now brush the post it missed): 2 made safe, 1 made unsafe, against
    foot placement alone.
The assertions: the mean turn of "all" is > 0 and at least one push is made
safe that placement alone leaves unsafe.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from mjxfall.kernels.planner import default_planner_config
from mjxfall.kernels.push import Push
from mjxfall.kernels.scoring import nearest_safe_bisector
from mjxfall.robot import load_robot, nominal_data
from mjxfall.sim import rollout, shaping as sh
from mjxfall.sim import validate as V
from mjxfall.sim.outcomes import Status, harmless

from tests.test_robot import ASIMO_SPEC

HORIZON_S = 1.5
MAX_TIME_S = 3.0
PUSH_S = 0.1
DIRECTIONS_DEG = np.array([-90.0, -75.0, -105.0, 0.0])
FORCES_N = np.array([450.0, 450.0, 450.0, 420.0])
B = 4
OBJECTS = np.array([[0.80, 0.05, 0.15, 1.0], [0.15, -0.85, 0.15, 1.0]], np.float32)


@functools.lru_cache(maxsize=None)
def make_robot():
    """One RobotModel per process: a jitted pass takes the robot as a static argument (compared by identity), so
    tests/test_pass2_mujoco_c.py's own pass 2 on this robot reuses ``batch_variants``' program."""
    return load_robot(None, ASIMO_SPEC)


def make_config(robot):
    """horizon 1.5 s, cap 3.0 s, qpos recorded every step (tests/test_pass2_mujoco_c.py compares the trajectories)."""
    return rollout.make_rollout_config(robot.mj_model.opt.timestep, horizon=HORIZON_S, max_time=MAX_TIME_S,
                                       record_qpos=True, record_every=1)


def make_pushes(robot):
    com_height = float(nominal_data(robot).subtree_com[robot.trunk_body][2] - robot.floor_z)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return Push(direction=f32(np.deg2rad(DIRECTIONS_DEG)), force=f32(FORCES_N), duration=f32(np.full(B, PUSH_S)),
                height=f32(np.full(B, com_height)))


def make_objects():
    return jnp.asarray(np.broadcast_to(OBJECTS, (B,) + OBJECTS.shape).copy())


@functools.lru_cache(maxsize=None)
def batch_variants() -> dict:
    """``validate_variants`` of this batch, every controller variant, as host arrays: computed once per process.

    tests/test_pass2_mujoco_c.py compares the same Validations with MuJoCo C; tests/conftest.py schedules the
    two modules on one test worker, so the MJX programs (pass 1, the planner, placement and the shaper's pass 2)
    are traced, compiled and run once for both.
    """
    robot = make_robot()
    mx = mjx.put_model(robot.mj_model)
    vals = V.validate_variants(mx, robot, make_pushes(robot), make_objects(), make_config(robot),
                               default_planner_config(), robot.planner_params())
    return {k: jax.tree.map(np.asarray, v) for k, v in vals.items()}


@pytest.fixture(scope="module")
def robot():
    return make_robot()


@pytest.fixture(scope="module")
def mx(robot):
    return mjx.put_model(robot.mj_model)


@pytest.fixture(scope="module")
def config(robot):
    return make_config(robot)


@pytest.fixture(scope="module")
def pushes(robot):
    return make_pushes(robot)


@pytest.fixture(scope="module")
def objects():
    return make_objects()


@pytest.fixture(scope="module")
def variants():
    return batch_variants()


def _turns(variants, name):
    ref = variants["placement"]
    hit_set = ref.control_triggered & ref.baseline.hit
    ref_dir = ref.controller.actual_direction
    desired = np.asarray(jax.vmap(nearest_safe_bisector)(jnp.asarray(np.nan_to_num(ref_dir)), ref.plan.regions))
    act = variants[name].controller.actual_direction
    ok = hit_set & np.isfinite(act) & np.isfinite(ref_dir)
    return np.degrees(np.asarray(sh.fall_turn(ref_dir, act, desired))), ok, desired


# --------------------------------------------------------------------------


def test_variant_names_are_validated(mx, robot, pushes, objects, config):
    with pytest.raises(ValueError, match=r"^controller: 'bogus' is not one of none, placement, partial, all$"):
        V.validate(mx, robot, pushes, objects, config, default_planner_config(), robot.planner_params(),
                   controller="bogus")
    with pytest.raises(ValueError, match="^variants: "):
        V.validate_variants(mx, robot, pushes, objects, config, default_planner_config(), robot.planner_params(),
                            variants=("all", "whole"))
    assert V.check_controller_variant("partial") == "partial"
    assert V.CONTROLLER_VARIANTS == ("none", "placement", "partial", "all")


def test_variants_share_pass1_and_plans(variants):
    assert list(variants) == list(V.CONTROLLER_VARIANTS)
    ref = variants["none"]
    for name, v in variants.items():
        np.testing.assert_array_equal(v.plan.strategy, ref.plan.strategy)
        np.testing.assert_array_equal(v.baseline.actual_direction, ref.baseline.actual_direction)
    # "none" is the baseline itself.
    np.testing.assert_array_equal(ref.controller.hit, ref.baseline.hit)
    np.testing.assert_array_equal(ref.controller.actual_direction, ref.baseline.actual_direction)
    assert not ref.rescued.any() and not ref.harmed.any() and not ref.pass2.executed.any()


def test_shaping_turns_the_fall_towards_the_desired_direction(variants):
    ref = variants["placement"]
    plan = ref.plan
    print("\nstrategy", plan.strategy, "partial shaping", plan.partial_shaping)
    for name, v in variants.items():
        c = v.controller
        print(f"{name:<10} actual {np.round(np.degrees(c.actual_direction), 1)} deg, hit {c.hit.astype(int)}, "
              f"safe {c.safe.astype(int)}, rescued {v.rescued.astype(int)}, harmed {v.harmed.astype(int)}")
    turn, ok, desired = _turns(variants, "all")
    print("desired", np.round(np.degrees(desired), 1), "deg; turn of 'all' vs placement", np.round(turn, 1),
          f"deg; mean over {ok.sum()} baseline-hit pushes: {turn[ok].mean():.1f} deg")
    pturn, pok, _ = _turns(variants, "partial")
    if pok.any():
        print(f"partial: turn {np.round(pturn, 1)}, mean {pturn[pok].mean():.1f} deg")
    assert variants["none"].baseline.hit.sum() >= 3
    assert ok.sum() >= 2
    assert turn[ok].mean() > 0.0
    made_safe = variants["all"].controller.safe & ~ref.controller.safe
    print("made safe vs placement:", int(made_safe.sum()), "made unsafe:",
          int((~variants["all"].controller.safe & ref.controller.safe).sum()))
    assert made_safe.sum() >= 1


def test_shaping_runs_when_and_only_when_asked(variants, robot):
    part, full = variants["partial"].pass2.shaping, variants["all"].pass2.shaping
    plan = variants["placement"].plan
    assert variants["placement"].pass2.shaping is None
    # "partial": never whole-body; shaping only where the plan asks for it.
    assert (part.whole_steps == 0).all()
    assert (part.partial_steps[~plan.partial_shaping] == 0).all()
    assert (part.partial_steps[plan.partial_shaping] > 0).all()
    # "all": whole-body shaping starts after the strategy wherever the fall went unsafe, and never after a plan
    # whose choice was safe over its error cone (pass2.whole_body_allowed).
    started = np.isfinite(full.whole_start)
    np.testing.assert_array_equal(started, full.whole_steps > 0)
    assert started.any()
    cone_safe = plan.predicted_score <= 1.0
    assert cone_safe.any() and not started[cone_safe].any()
    print("whole-body start (s after control)", full.whole_start, "steps", full.whole_steps,
          "partial steps", full.partial_steps, "max shaping speed", full.max_speed)
    assert (full.max_speed <= sh.DEFAULT_SPEED_FRACTION * robot.velocity_limit.max() + 1e-4).all()


def test_controller_outputs_are_finite(variants):
    for name, v in variants.items():
        c = v.controller
        assert (c.status != Status.DIVERGED).all(), name
        assert np.isfinite(v.pass2.final_qpos).all(), name
        assert np.isfinite(c.touchdown_time[c.fell]).all() and np.isfinite(c.actual_direction[c.fell]).all()
        if v.pass2.shaping is not None:
            s = v.pass2.shaping
            assert np.isfinite(s.max_speed).all()
            assert s.jacobian_finite.all(), name  # I_P, J_I and L finite at every step of every env
            assert (v.pass2.max_ctrl_after_off == 0.0).all()  # motors off is exact with shaping too
            np.testing.assert_array_equal(v.rescued, v.baseline.hit & harmless(c))


N_HOOK = 6  # one compiled shaper step (vmapped over N_HOOK states) serves both hook tests


@pytest.fixture(scope="module")
def hook(robot, mx):
    """The InertiaShaper's step, jitted and vmapped: ``(datas, strategies, partial, whole, desired, moved) -> (qd,
    state)``.

    Each env's ShapingContext has the module's two posts, and as the CoM at
    the control trigger its own CoM less ``moved`` ((N, 2) m, default 0: the
    monitored direction is then the CoM velocity's, else the displacement's
    where it is over 2 cm); the step is taken 0.05 s after the control trigger.
    """
    from mjxfall.sim import execution as ex

    shaper = sh.InertiaShaper(robot)
    rp = robot.planner_params()

    def step(d, strategy, partial, whole, desired, moved):
        plan = ex.make_execution_plan(strategy, jnp.array([0.3, 0.1]), 0.4)
        es = ex.init_execution(robot, d, plan, d.qpos[robot.qpos_adr])
        com = d.subtree_com[robot.trunk_body]
        ctx = sh.make_shaping_context(jnp.asarray(OBJECTS), com.at[:2].add(-moved), partial, rp, 1.5, True, whole)
        qd_fp = ex.placement_velocity(robot, mx, d, es, 0.05, after_step=False)
        return shaper(mx, d, es, jnp.float32(0.05), desired, ctx, shaper.init_state(ctx), qd_fp, 0.005)

    fn = jax.jit(jax.vmap(step))

    def run(datas, strategies, partial, whole, desired, moved=None):
        assert len(datas) == N_HOOK
        batch = jax.tree.map(lambda *x: jnp.stack(x), *[mjx.put_data(robot.mj_model, d) for d in datas])
        moved = np.zeros((N_HOOK, 2)) if moved is None else moved
        qd, hs = fn(batch, jnp.asarray(strategies, jnp.int32), jnp.asarray(partial, bool), jnp.asarray(whole, bool),
                    jnp.asarray(desired, jnp.float32), jnp.asarray(moved, jnp.float32))
        return np.asarray(qd), jax.tree.map(np.asarray, hs)

    return run


def test_no_whole_body_shaping_after_a_plan_safe_over_its_error_cone(robot, hook):
    """A robot leaning 20 deg towards the right post (the certain, unsafe fall whole-body shaping starts on) under
    plans of six predicted scores: where the plan's choice was safe over its error cone (<= 1; 0: caught) the
    shaper does not start (``pass2.whole_body_allowed``); where it was not (> 1; inf: no region), it does."""
    from mjxfall.kernels.strategies import Strategy
    from mjxfall.sim.pass2 import whole_body_allowed

    scores = np.array([0.0, 0.4, 1.0, 1.2, 1.9, np.inf], np.float32)
    whole = np.asarray(whole_body_allowed(jnp.asarray(scores)))
    np.testing.assert_array_equal(whole, [False, False, False, True, True, True])
    datas = [_moving_state(robot, -80.0, 0.6, tilt_deg=20.0)] * N_HOOK
    qd, hs = hook(datas, np.full(N_HOOK, Strategy.NO_ACTION), [False] * N_HOOK, whole, np.full(N_HOOK, np.nan))
    speed = np.abs(qd).max(axis=1)
    np.testing.assert_array_equal(hs.whole_active, whole)
    assert (speed[~whole] == 0.0).all() and (speed[whole] > 1e-3).all()


def test_hook_is_finite_on_random_states(robot, hook):
    """The InertiaShaper's step on a random batch of MJX states (random poses and speeds from MuJoCo C's
    ``mj_forward``, strategies, flags and desired directions): finite Jacobians, finite speeds within limits."""
    import mujoco

    from mjxfall.kernels.strategies import Strategy

    m = robot.mj_model
    rng = np.random.default_rng(0)
    datas = []
    for _ in range(N_HOOK):
        d = nominal_data(robot)
        q = d.qpos[robot.qpos_adr] + rng.normal(size=robot.n_joints) * 0.4
        d.qpos[robot.qpos_adr] = np.clip(q, robot.joint_range[:, 0], robot.joint_range[:, 1])
        quat = np.array([1.0, *rng.normal(size=3) * 0.3])
        d.qpos[robot.root_qpos_adr + 3 : robot.root_qpos_adr + 7] = quat / np.linalg.norm(quat)
        d.qvel[:] = rng.normal(size=m.nv) * 1.5
        mujoco.mj_forward(m, d)
        datas.append(d)
    strategies = np.array([Strategy.NO_ACTION, Strategy.LIFT_LEFT, Strategy.STEP_RIGHT] * 2, np.int32)
    qd, hs = hook(datas, strategies, rng.random(N_HOOK) < 0.5, rng.random(N_HOOK) < 0.5,
                  rng.uniform(-math.pi, math.pi, N_HOOK))
    assert hs.jacobian_finite.all()
    assert np.isfinite(qd).all()
    assert (np.abs(qd) <= sh.DEFAULT_SPEED_FRACTION * robot.velocity_limit[None, :] + 1e-4).all()


def _moving_state(robot, heading_deg, speed, tilt_deg=0.0):
    """MuJoCo C data of the nominal pose with the root moving at ``speed`` m/s towards ``heading_deg`` (world, from
    +x) and, with ``tilt_deg``, the trunk leaning that way (a robot past the point of recovery)."""
    import mujoco

    d = nominal_data(robot)
    h = math.radians(heading_deg)
    if tilt_deg:
        axis = np.array([-math.sin(h), math.cos(h), 0.0])  # leaning towards the heading
        half = math.radians(tilt_deg) / 2
        d.qpos[robot.root_qpos_adr + 3 : robot.root_qpos_adr + 7] = [math.cos(half), *(math.sin(half) * axis)]
    d.qvel[robot.root_dof_adr : robot.root_dof_adr + 3] = speed * np.array([math.cos(h), math.sin(h), 0.0])
    mujoco.mj_forward(robot.mj_model, d)
    return d


def test_shaping_waits_for_a_certain_fall_and_never_steers_into_an_object(robot, hook):
    """Constructed single steps of the shaper (the module's posts grown by the robot radius block about
    -30..38 deg ahead and -112..-49 deg right; safe: the big region 38..248 deg (bisector 143) and the gap
    -49..-30 deg (bisector -39)):

    0. upright, moving towards the right post, whole-body shaping on: the fall is not certain (trunk upright,
       a robot a step has caught looks so), so no shaping;
    1. the same robot leaning 20 deg that way: the fall is certain and unsafe, whole-body shaping starts;
    2. falling safely towards 60 deg (the CoM 5 cm that way since the control trigger, moving on), partial
       shaping towards -39 deg: the arc between crosses the post ahead, so no shaping;
    3. the same towards 143 deg (the arc stays safe): shaping runs;
    4. leaning 20 deg towards 60 deg (a certain fall, but safe): no whole-body shaping;
    5. case 2 during a lift: no partial shaping either.
    Each of 0, 2 would fail under the gate-free rule that shaped whenever the monitored direction was unsafe or
    the plan asked for it.
    """
    from mjxfall.kernels.strategies import Strategy

    na, lift = Strategy.NO_ACTION, Strategy.LIFT_LEFT
    datas = [
        _moving_state(robot, -80.0, 0.6),
        _moving_state(robot, -80.0, 0.6, tilt_deg=20.0),
        _moving_state(robot, 60.0, 0.6),
        _moving_state(robot, 60.0, 0.6),
        _moving_state(robot, 60.0, 0.6, tilt_deg=20.0),
        _moving_state(robot, 60.0, 0.6),
    ]
    strategies = [na, na, na, na, na, lift]
    partial = [False, False, True, True, False, True]
    whole = [True, True, False, False, True, False]
    desired = np.radians([np.nan, np.nan, -39.0, 143.0, np.nan, -39.0])
    h = math.radians(60.0)
    moved = np.zeros((N_HOOK, 2))
    moved[[2, 3, 5]] = 0.05 * np.array([math.cos(h), math.sin(h)])
    qd, hs = hook(datas, np.array(strategies), partial, whole, desired, moved)
    speed = np.abs(qd).max(axis=1)
    print("\nmax |qd| per case", np.round(speed, 4), "whole", hs.whole_active, "partial steps", hs.partial_steps)
    assert not hs.whole_active[0] and speed[0] == 0.0
    assert hs.whole_active[1] and speed[1] > 1e-3
    assert hs.partial_steps[2] == 0 and speed[2] == 0.0
    assert hs.partial_steps[3] == 1 and speed[3] > 1e-3
    assert not hs.whole_active[4] and speed[4] == 0.0
    assert hs.partial_steps[5] == 0 and speed[5] == 0.0
