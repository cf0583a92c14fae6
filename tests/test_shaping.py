"""Inertia shaping in the closed loop (mjxfall.sim.shaping in pass 2) and the controller variants.

One batch of 4 pushes (0.1 s at the CoM height) on the ASIMO-like robot with
two posts (world ``[x, y, r, height]``: ``(0.80, 0.05, 0.15, 1.0)`` ahead
and ``(0.15, -0.85, 0.15, 1.0)`` to the right), horizon 1.5 s + 0.15 s:

  env 0: -90 deg, 450 N; env 1: -75 deg, 450 N: pushed right into the right
    post; no step is safe, the planner keeps No Action with partial
    (= whole-body) shaping towards the big safe region's bisector (144 deg);
  env 2: -105 deg, 450 N: a right step, flagged for partial shaping;
  env 3: 0 deg, 420 N: a left step towards the post ahead.

``validate_variants`` runs pass 1 and the planner once (the shapes and the
config are test_validate.py's, so the persistent cache shares them), pass 2
without shaping (placement; test_validate.py's program) and with the
``InertiaShaper`` (``partial`` and ``all`` share one compiled program).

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
  all (defaults k = 3 /s, 0.3 of the speed limits): -121.3 / -132.2 /
    -100.9 deg: +31.5 / +41.5 / -2.8 deg, mean +23.4 deg over the 3
    baseline-hit pushes that fell under both;
  partial and all make envs 0 and 1 safe (rescued) and env 2 unsafe (its
    arms now brush the post it missed): 2 made safe, 1 made unsafe, against
    foot placement alone.
The assertions: the mean turn of "all" is > 0 and at least one push is made
safe that placement alone leaves unsafe.
"""

from __future__ import annotations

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


@pytest.fixture(scope="module")
def robot():
    return load_robot(None, ASIMO_SPEC)


@pytest.fixture(scope="module")
def mx(robot):
    return mjx.put_model(robot.mj_model)


@pytest.fixture(scope="module")
def config(robot):
    return rollout.make_rollout_config(robot.mj_model.opt.timestep, horizon=HORIZON_S, max_time=MAX_TIME_S)


@pytest.fixture(scope="module")
def pushes(robot):
    com_height = float(nominal_data(robot).subtree_com[robot.trunk_body][2] - robot.floor_z)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return Push(direction=f32(np.deg2rad(DIRECTIONS_DEG)), force=f32(FORCES_N), duration=f32(np.full(B, PUSH_S)),
                height=f32(np.full(B, com_height)))


@pytest.fixture(scope="module")
def objects():
    return jnp.asarray(np.broadcast_to(OBJECTS, (B,) + OBJECTS.shape).copy())


@pytest.fixture(scope="module")
def variants(mx, robot, pushes, objects, config):
    vals = V.validate_variants(mx, robot, pushes, objects, config, default_planner_config(), robot.planner_params())
    return {k: jax.tree.map(np.asarray, v) for k, v in vals.items()}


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
    # "all": whole-body shaping starts after the strategy wherever the fall went unsafe.
    started = np.isfinite(full.whole_start)
    np.testing.assert_array_equal(started, full.whole_steps > 0)
    assert started.any()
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


def test_hook_is_finite_on_random_states(robot, mx):
    """The InertiaShaper's step on a random batch of MJX states (random poses and speeds from MuJoCo C's
    ``mj_forward``, strategies, flags and desired directions): finite Jacobians, finite speeds within limits."""
    import mujoco

    from mjxfall.kernels.strategies import Strategy
    from mjxfall.sim import execution as ex

    shaper = sh.InertiaShaper(robot)
    rp = robot.planner_params()
    m = robot.mj_model
    rng = np.random.default_rng(0)
    n = 6
    datas = []
    for _ in range(n):
        d = nominal_data(robot)
        q = d.qpos[robot.qpos_adr] + rng.normal(size=robot.n_joints) * 0.4
        d.qpos[robot.qpos_adr] = np.clip(q, robot.joint_range[:, 0], robot.joint_range[:, 1])
        quat = np.array([1.0, *rng.normal(size=3) * 0.3])
        d.qpos[robot.root_qpos_adr + 3 : robot.root_qpos_adr + 7] = quat / np.linalg.norm(quat)
        d.qvel[:] = rng.normal(size=m.nv) * 1.5
        mujoco.mj_forward(m, d)
        datas.append(mjx.put_data(m, d))
    batch = jax.tree.map(lambda *x: jnp.stack(x), *datas)

    def step(d, strategy, partial, whole, desired):
        plan = ex.make_execution_plan(strategy, jnp.array([0.3, 0.1]), 0.4)
        es = ex.init_execution(robot, d, plan, d.qpos[robot.qpos_adr])
        ctx = sh.make_shaping_context(jnp.asarray(OBJECTS), d.subtree_com[robot.trunk_body], partial, rp, 1.5, True,
                                      whole)
        qd_fp = ex.placement_velocity(robot, mx, d, es, 0.05, after_step=False)
        return shaper(mx, d, es, jnp.float32(0.05), desired, ctx, shaper.init_state(ctx), qd_fp, 0.005)

    strategies = np.array([Strategy.NO_ACTION, Strategy.LIFT_LEFT, Strategy.STEP_RIGHT] * 2, np.int32)
    qd, hs = jax.jit(jax.vmap(step))(batch, jnp.asarray(strategies), jnp.asarray(rng.random(n) < 0.5),
                                     jnp.asarray(rng.random(n) < 0.5),
                                     jnp.asarray(rng.uniform(-math.pi, math.pi, n), jnp.float32))
    qd = np.asarray(qd)
    assert np.asarray(hs.jacobian_finite).all()
    assert np.isfinite(qd).all()
    assert (np.abs(qd) <= sh.DEFAULT_SPEED_FRACTION * robot.velocity_limit[None, :] + 1e-4).all()
