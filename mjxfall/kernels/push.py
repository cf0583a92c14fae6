"""The plan tier's push model: an impulse on the rigid robot, then tipping to the control trigger.

A short push (about 100 ms) on a robot that falls in about a second is
treated as an impulse: at the end of the push the robot stands at its
nominal pose with the CoM velocity the impulse gave it. If the capture
point is then outside the support polygon by the fall-trigger margin, the
joints lock and the robot tips as a rigid pendulum (DESIGN 3.3); the control
trigger fires when the capture points sampled at the control rate line up,
or at the time limit. The MJX tier replaces all of this by simulation.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp

from mjxfall import _struct
from mjxfall.kernels.planner import Plan, PlannerConfig, RobotState, plan_fall, state_at
from mjxfall.kernels.robot_params import RobotParams
from mjxfall.kernels.pendulum import predict_fall
from mjxfall.kernels.support import capture_point, support_polygon
from mjxfall.kernels.triggers import fall_trigger, first_control_trigger


@_struct.dataclass
class Push:
    """A horizontal push on the trunk.

    Attributes:
      direction: rad, counter-clockwise from the robot's forward axis.
      force: N. duration: s.
      height: height of the point of application above the ground, m.
      start: when the push begins, s from the start of the rollout (None:
        at 0). The MJX tiers run the pre-fall controller (standing, or a
        gait) until then; the plan tier's standing impulse model does not
        depend on it.
      pre_fall_variant: int32, which of the pre-fall controller's parameter
        sets runs before this push (``mjxfall.sim.pre_fall``: a walking
        speed); None: the first.
    """

    direction: jax.Array
    force: jax.Array
    duration: jax.Array
    height: jax.Array
    start: Optional[jax.Array] = None
    pre_fall_variant: Optional[jax.Array] = None


def push_start(push: Push):
    """When the push begins, s (0 where ``push.start`` is None)."""
    return jnp.zeros_like(push.duration) if push.start is None else push.start


@_struct.dataclass
class TriggerState:
    """The plan tier's account of one push up to the control trigger.

    Attributes:
      falls: bool, the fall trigger fired (else the robot recovers).
      fall_time: time of the fall trigger, s from the start of the rollout
        (the push starts at ``push.start``).
      control_time: time of the control trigger, s, likewise.
      steady: bool, the control trigger fired on collinear capture points.
      late: bool, the robot would land before the control trigger.
      state: the robot at the control trigger.
    """

    falls: jax.Array
    fall_time: jax.Array
    control_time: jax.Array
    steady: jax.Array
    late: jax.Array
    state: RobotState


@_struct.dataclass
class PushPlan:
    """A push, what it leads to, and the plan."""

    push: Push
    trigger: TriggerState
    plan: Plan


def impulse_push_state(push: Push, robot: RobotParams):
    """CoM state just after a push, as an impulse on a rigid inverted pendulum.

    An impulse J = F T at height h about a ground pivot gives the body an
    angular impulse J h = m L^2 omega, so the CoM (at height L) moves at
    v = J h / (m L); at h = L this is the plain J / m.

    Returns:
      (com_pos (3,), com_vel (3,)), ground frame, m and m/s.
    """
    dtype = robot.com_height.dtype
    speed = push.force * push.duration * push.height / (robot.mass * robot.com_height)
    direction = jnp.stack([jnp.cos(push.direction), jnp.sin(push.direction), jnp.zeros_like(push.direction)])
    com_pos = jnp.stack([jnp.zeros((), dtype), jnp.zeros((), dtype), robot.com_height])
    return com_pos, (speed * direction).astype(dtype)


def to_control_trigger(push: Push, robot: RobotParams, config: PlannerConfig) -> TriggerState:
    """Run a push on the rigid robot at its nominal pose up to the control trigger."""
    com_pos, com_vel = impulse_push_state(push, robot)
    contact = jnp.ones(2, bool)
    polygon, mask = support_polygon(robot.foot_positions, robot.foot_yaws, robot.sole_half_extents, contact)
    falls = fall_trigger(capture_point(com_pos, com_vel), polygon, mask, config.fall_margin, jnp.zeros_like(com_pos[0]),
                         config.inclination_limit, config.lateral_fall_margin, robot.foot_yaws)
    tipping = predict_fall(com_pos, com_vel, polygon, mask, robot.touchdown_height, dt=config.dt, n_steps=config.n_steps)
    stride = config.control_stride
    samples_pos = tipping.path_pos[::stride]
    samples_vel = tipping.path_vel[::stride]
    sample_times = jnp.arange(samples_pos.shape[0], dtype=com_pos.dtype) * (stride * config.dt)
    cps = jax.vmap(capture_point)(samples_pos, samples_vel)
    index, steady = first_control_trigger(
        cps, sample_times, config.collinear_tolerance, config.control_time_limit, config.collinear_window
    )
    elapsed = sample_times[index]
    late = tipping.falls & (tipping.time <= elapsed)
    elapsed = jnp.where(late, jnp.maximum(tipping.time - config.dt, 0.0), elapsed)
    pos, vel = state_at(tipping.path_pos, tipping.path_vel, elapsed, config.dt)
    state = RobotState(
        com_pos=pos, com_vel=vel, sole_centers=robot.foot_positions, sole_yaws=robot.foot_yaws, in_contact=contact
    )
    return TriggerState(
        falls=falls,
        fall_time=push_start(push) + push.duration,
        control_time=push_start(push) + push.duration + elapsed,
        steady=steady & ~late,
        late=late,
        state=state,
    )


def plan_push(push: Push, objects, robot: RobotParams, config: PlannerConfig) -> PushPlan:
    """The plan tier for one push: impulse, tipping to the control trigger, plan.

    Args:
      push: the push. objects: (N, 3) ``[x, y, r]`` in the ground frame
        (origin at the CoM ground projection at rest), m.
      robot, config: parameters.

    Returns:
      PushPlan; when ``trigger.falls`` is False the plan is computed all the
      same (from the untriggered state) but means nothing.
    """
    trigger = to_control_trigger(push, robot, config)
    plan = plan_fall(trigger.state, objects, trigger.steady, robot, config)
    return PushPlan(push=push, trigger=trigger, plan=plan)
