"""MuJoCo's own humanoid, as shipped in mujoco-mjx, through the same validation tier.

No code in mjxfall knows this model: ``models/mjx_humanoid.toml`` names its
bodies and joints and points at the XML inside the installed package. One
batch of 2 pushes, one compile of each pass:

  env 0: a 20 N push: no fall trigger, so no control trigger, no plan
    executed; both passes report NO_FALL and pass 2 keeps pass 1's outcome.
  env 1: 400 N forward with a post 0.9 m ahead: the baseline falls into it;
    the planner steps (STEP_LEFT); the step is executed in MJX.

Measured (CPU, 5 ms Euler): env 1 baseline direction 0.0 deg, hit; the
planner's step lifts the sole 11.5 cm and sets it down 14 cm from its target
(this humanoid's legs track the foot-to-foot Jacobian less well than the
ASIMO-like model's: 2 cm there); the fall turns by about 9 deg and the
prediction error is 2 deg. A 300 N sideways push in the same build falls
95.3 deg against a prediction of 89.8 deg.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from mjxfall.kernels.planner import make_planner_config
from mjxfall.kernels.push import Push
from mjxfall.kernels.strategies import Strategy
from mjxfall.robot import load_robot, nominal_data
from mjxfall.sim import rollout
from mjxfall.sim import validate as V
from mjxfall.sim.outcomes import Status

from tests.test_robot import HUMANOID_SPEC

B = 2
LANDING_TOL = 0.20  # m, x-y, landed sole centre to the planner's target
PREDICTION_TOL = math.radians(10.0)


@pytest.fixture(scope="module")
def humanoid_validation():
    robot = load_robot(None, HUMANOID_SPEC)
    mx = mjx.put_model(robot.mj_model)
    config = rollout.make_rollout_config(robot.mj_model.opt.timestep, horizon=1.5, max_time=3.0)
    com_height = float(nominal_data(robot).subtree_com[robot.trunk_body][2] - robot.floor_z)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    pushes = Push(direction=f32([0.0, 0.0]), force=f32([20.0, 400.0]), duration=f32([0.1, 0.1]),
                  height=f32([com_height, com_height]))
    objects = np.zeros((B, 1, 4), np.float32)
    objects[1, 0] = [0.9, 0.0, 0.15, 1.0]
    # Steps ahead of the stance foot only: against this post every candidate scores alike (1.11-1.13), and
    # a near-tie may pick a step behind the robot, which the swing leg cannot set down while the body
    # tips forward away from it (the README's planner limitations).
    planner = make_planner_config(step_angles_deg=(10.0, 40.0, 70.0))
    val = V.validate(mx, robot, pushes, jnp.asarray(objects), config, planner, robot.planner_params(),
                     controller="placement")
    return robot, jax.tree.map(np.asarray, val)


def test_gentle_push_is_no_fall_in_both_passes(humanoid_validation):
    _, v = humanoid_validation
    assert not v.control_triggered[0]
    assert v.baseline.status[0] == Status.NO_FALL and v.controller.status[0] == Status.NO_FALL
    assert not v.pass2.executed[0]
    assert not v.rescued[0] and not v.harmed[0] and np.isnan(v.prediction_error[0])


def test_hard_push_hits_the_post_and_the_planned_step_is_executed(humanoid_validation):
    robot, v = humanoid_validation
    assert v.control_triggered[1] and v.baseline.fell[1] and v.baseline.hit[1]
    assert abs(v.baseline.actual_direction[1]) < math.radians(3.0)
    assert int(v.plan.strategy[1]) in (Strategy.STEP_LEFT, Strategy.STEP_RIGHT)
    assert v.pass2.executed[1] and v.pass2.done_executing[1]
    assert v.pass2.swing_max_height[1] > 0.03
    miss = float(np.linalg.norm(v.pass2.landing_pos[1, :2] - v.plan.step_target[1]))
    assert miss < LANDING_TOL, miss
    assert abs(v.pass2.landing_pos[1, 2] - robot.floor_z) < 0.02
    assert v.controller.fell[1] and v.controller.status[1] != Status.DIVERGED
    assert abs(v.prediction_error[1]) < PREDICTION_TOL
    print(f"step lands {miss * 100:.1f} cm from its target; controller direction "
          f"{math.degrees(v.controller.actual_direction[1]):.1f} deg, prediction error "
          f"{math.degrees(v.prediction_error[1]):.1f} deg")


def test_outputs_are_finite(humanoid_validation):
    _, v = humanoid_validation
    assert np.isfinite(v.pass2.final_qpos).all() and np.isfinite(v.pass1.final_qpos).all()
    assert (v.controller.status != Status.DIVERGED).all()
