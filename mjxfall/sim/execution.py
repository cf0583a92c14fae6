"""Strategy execution after the control trigger (DESIGN 3.5, 3.6, 3.8).

From the fall trigger on, every controlled joint is *locked*: the joint PD
(``mjxfall.sim.pd``) holds ``locked_q``, the joint angles latched at the
trigger. At the control trigger the planner picks a strategy; this module
turns it into joint targets ``(q_target, qd_target)`` for that same PD, one
call per simulation step (``execution_targets``):

* **No Action**: ``q_target = locked_q`` (bit for bit), ``qd_target = 0``;
  done at once.
* **Lift a leg** (LL, LR): the lifted sole rises ``lift_height`` within
  ``lift_time`` (quintic profile) and is held level; only the lifted leg's
  joints move, found with *that leg's own* Jacobian (its sole w.r.t. its
  joints: the leg's block of J_RL plus its rotation rows) and the damped
  pseudo-inverse. The stance leg and the upper body stay locked. Done at
  ``lift_time``.
* **Take a step** (TS-L, TS-R), DESIGN 3.8: the swing sole follows a rise /
  move / set-down trajectory ending on the floor at the step target with
  zero velocity at ``step_duration``; the legs follow
  ``qdot_legs = J_RL# (Pdot_R - Pdot_L)`` with J_RL the 3 x 2 n_leg
  foot-to-foot Jacobian of the current MJX state; the joint targets are
  integrated from ``qdot`` every step and clipped to the joint ranges, and
  ``qd_target = qdot``. Done at ``step_duration``.
* **After done**: the targets hold (a lifted foot stays up, a stepped foot
  stays where it landed, the rest of the robot stays locked).

The step controller in detail (choices measured in tests/test_execution.py):

* Task. ``Pdot_R - Pdot_L = sigma (pdot_des + K e_p)`` (3 rows, J_RL),
  ``sigma = +1`` when the right foot moves, ``-1`` when the left one does
  (the left foot enters ``p_R - p_L`` with a minus sign). ``p_des(t)`` is
  laid out in the world frame (``swing_reference``), so ``sigma (p_des -
  p_stance)`` is the relative reference (``relative_reference``) and the
  correction ``K (r_des - r)`` reduces to ``K sigma (p_des - p_swing)``:
  the stance sole cancels, and drift from the stance foot rolling on its
  edge or the trunk swaying is corrected too. ``K = DEFAULT_GAIN``.
* Orientation rows. Three more rows, weighted by ``orientation_weight``
  (m/rad), hold the moving sole level at its start yaw through the
  relative rotation Jacobian: without them the minimum-norm solution of the
  3 position rows tilts the swing foot 5-19 deg by landing and it lands on
  an edge.
* Stance leg weight. ``stance_weight`` (default 0) weights the stance
  leg's columns in a column-weighted damped pseudo-inverse
  ``W^1/2 (J W^1/2)#``. With 1 this is the plain J_RL# over both legs of
  DESIGN 3.8, but then the stance leg carries half the relative motion by
  accelerating the whole trunk over the planted foot: the swing foot was
  still 2-4 cm up at ``step_duration`` and tilted 6-11 deg, and the stance
  foot slid 1-3 cm (0.25 m steps in 0.4 s from standing). With 0 only the
  swing leg moves and the rest of the robot stays the rigid body the
  planner's pendulum assumes (it tips about the stance foot).
* Lag-free correction. The error corrected is that of the *targets*: the
  measured error minus ``J (q_target - q)`` over the moving leg, the part
  the PD's tracking lag will still make up. Correcting the measured error
  winds the integrated targets up against the lag (tens of mm at the joint
  speed limits) and the foot overshoots the target by several cm.
* Timing. Quintic profiles (zero velocity and acceleration at the ends);
  the horizontal move overlaps the last ``move_overlap`` (default 0.5) of
  the rise and the first of the set-down, which lowers its peak
  acceleration (the hip torque limits bind otherwise).
* Joint speeds are scaled down uniformly (direction kept) where ``qdot``
  would exceed the spec's speed limits.

Partial inertia shaping hook (DESIGN 3.6 step 4, 3.7).
``execution_targets(..., extra_qd=...)`` adds joint velocities (n,) to the
foot placement's and integrates them into the same targets (clipped to the
joint ranges the same way); zero by default. Shaping fills only the joints
the placement leaves alone (``placement_joints``: the upper body for a
step, stance leg and upper body for a lift). It needs the placement's own
velocity ``qdot_FP``: call ``placement_velocity`` (this step's, the
Jacobian work done once), compute the shaping velocities, then
``integrate_targets(robot, state, qd_fp, extra_qd, dt)``;
``execution_targets`` is exactly those two calls. ``ExecutionState
.qd_placement`` keeps the last ``qdot_FP`` as well.

Cost per step: the two sole frames, a 6 x 2 n_leg Jacobian gathered from
``mjx_data.cdof`` (no tree scan), one 6 x 6 solve.

Requirements on ``mjx_data``: current kinematics (``xpos``, ``xmat``),
``cdof`` and ``subtree_com``, as any ``mjx.Data`` returned by ``mjx.step``
or ``mjx.forward`` has. After ``mjx.step`` (Euler) they belong to the
pre-step positions ``qpos - timestep * qvel``; ``after_step=True`` (the
default) says so, pass False for data straight from ``mjx.forward``. A fresh
``mjx.make_data(...).replace(qpos=...)`` needs ``mjx.forward`` first.

Everything here is a pure function of one environment; batch with
``jax.vmap`` outside. ``RobotModel`` (NumPy index arrays) is static, closed
over; ``step_target`` is a world point (the planner's ground frame is the
world frame at the nominal pose).
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from mjxfall import _struct
from mjxfall.kernels.strategies import Strategy, damped_pinv
from mjxfall.sim import mjx_state

#: Correction gain K on the swing-sole position error, 1/s (time constant 50 ms).
DEFAULT_GAIN = 20.0
#: Damping lambda of the J_RL pseudo-inverse, m (J_RL entries are 0.1-0.6 m/rad).
DEFAULT_DAMPING = 0.02
#: Column weight of the stance leg in a step (1 = plain J_RL# over both legs; 0 = swing leg only).
DEFAULT_STANCE_WEIGHT = 0.0
#: Gain of the moving sole's orientation correction, 1/s.
DEFAULT_ORIENTATION_GAIN = 20.0
#: Weight of the orientation rows against the position rows, m/rad.
DEFAULT_ORIENTATION_WEIGHT = 0.1
#: Share of the rise and of the set-down that the horizontal move overlaps.
DEFAULT_MOVE_OVERLAP = 0.5
#: Default swing-foot clearance, m.
DEFAULT_LIFT_HEIGHT = 0.05
#: Share of the step duration always left to the horizontal move when
#: ``lift_time + landing_time`` leaves less (both are then shortened).
MIN_MOVE_SHARE = 0.2

_EPS_T = 1e-6  # s, guards divisions by phase lengths


@_struct.dataclass
class ExecutionPlan:
    """What to execute, per environment.

    Attributes:
      strategy: int32 scalar, a ``Strategy`` value.
      step_target: (2,) world x-y of the swing sole centre after the step, m;
        ignored (may be NaN) unless the strategy is a step.
      step_duration: s, from the start of execution to landing (the planner's
        switch time: lift + move + landing); ignored unless a step.
      lift_time: s, time to raise the foot (a lift's whole duration).
      landing_time: s, time to set a swing foot down.
      lift_height: m, swing-foot clearance above its start height.
    """

    strategy: jax.Array
    step_target: jax.Array
    step_duration: jax.Array
    lift_time: jax.Array
    landing_time: jax.Array
    lift_height: jax.Array


def make_execution_plan(
    strategy,
    step_target=None,
    step_duration=0.0,
    lift_time=0.1,
    landing_time=0.1,
    lift_height=DEFAULT_LIFT_HEIGHT,
    dtype=jnp.float32,
) -> ExecutionPlan:
    """An ``ExecutionPlan`` from plain values (arrays of the given dtype).

    Args:
      strategy: int ``Strategy``. step_target: (2,) m or None (NaN).
      step_duration, lift_time, landing_time: s. lift_height: m.

    Returns:
      ExecutionPlan.
    """
    target = jnp.full((2,), jnp.nan, dtype) if step_target is None else jnp.asarray(step_target, dtype)
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return ExecutionPlan(
        strategy=jnp.asarray(strategy, jnp.int32),
        step_target=target,
        step_duration=f(step_duration),
        lift_time=f(lift_time),
        landing_time=f(landing_time),
        lift_height=f(lift_height),
    )


def execution_plan_from(plan, robot, lift_height=DEFAULT_LIFT_HEIGHT) -> ExecutionPlan:
    """The ``ExecutionPlan`` of a planner decision (``mjxfall.kernels.planner.Plan``).

    The step duration is the chosen candidate's switch time; lift and landing
    times come from the robot spec. The planner's ground frame is the world
    frame at the nominal pose (``mjxfall.robot``); a caller whose planner
    state is expressed elsewhere must move ``step_target`` to world x-y first.

    Args:
      plan: a ``Plan`` (one environment). robot: ``RobotModel``.
      lift_height: m.

    Returns:
      ExecutionPlan (dtype of ``plan.step_target``).
    """
    dtype = plan.step_target.dtype
    return ExecutionPlan(
        strategy=jnp.asarray(plan.strategy, jnp.int32),
        step_target=plan.step_target,
        step_duration=plan.candidates.switch_time[plan.chosen].astype(dtype),
        lift_time=jnp.asarray(robot.lift_time, dtype),
        landing_time=jnp.asarray(robot.landing_time, dtype),
        lift_height=jnp.asarray(lift_height, dtype),
    )


@_struct.dataclass
class ExecutionState:
    """What execution integrates and what it fixed at its start (one environment).

    Attributes:
      q_target: (n,) joint targets of the controlled joints, rad (starts at
        ``locked_q``).
      qd_placement: (n,) the foot placement's joint velocity of the last
        call, rad/s (zero outside the legs it moves); for inertia shaping.
      swing: int32, the moving foot (0 left, 1 right; 1 for No Action).
      sign: +1 when the right foot moves, -1 when the left one does, 0 for
        No Action.
      column_mask: (2 n_leg,) 1 for the leg joints the placement may move
        (both legs for a step, the lifted leg for a lift, none for NA).
      start: (3,) world position of the moving sole centre at the start, m.
      end: (3,) where its trajectory ends, m (the target on the floor for a
        step, ``lift_height`` above the start for a lift).
      top_z: m, the swing height of the move phase.
      level: (3, 3) the orientation the moving sole is held at: level, with
        its yaw at the start.
      stance_start: (3,) the other sole centre at the start, m.
      rel_start: (3,) measured ``p_R - p_L`` at the start, m.
      stepping: bool, the strategy is a step.
      t_lift: s, length of the rise, which starts at 0.
      move_start, move_length: s, the horizontal move (0 and 0 unless a step).
      land_start, land_length: s, the set-down (0 and 0 unless a step).
      t_end: s, when the strategy is done (0 for NA).
    """

    q_target: jax.Array
    qd_placement: jax.Array
    swing: jax.Array
    sign: jax.Array
    column_mask: jax.Array
    start: jax.Array
    end: jax.Array
    top_z: jax.Array
    level: jax.Array
    stance_start: jax.Array
    rel_start: jax.Array
    stepping: jax.Array
    t_lift: jax.Array
    move_start: jax.Array
    move_length: jax.Array
    land_start: jax.Array
    land_length: jax.Array
    t_end: jax.Array


# --------------------------------------------------------------------------
# Kinematics from the MJX state (static index arrays from the robot model)


def leg_sole_jacobians(robot, mjx_data, centres) -> tuple[jax.Array, jax.Array]:
    """Each sole's translation and rotation Jacobians w.r.t. its own leg joints.

    Gathered from ``cdof`` as MuJoCo's ``mj_jac`` does (translation
    ``cdof[3:] + cdof[:3] x (p - subtree_com[root])``, rotation
    ``cdof[:3]``); a leg's joints move only its own foot (``mjxfall.robot``
    checks the chains at load), so no tree scan is needed.

    Args:
      robot: RobotModel. mjx_data: mjx.Data with current ``cdof`` and
        ``subtree_com``. centres: (2, 3) world sole centres, m.

    Returns:
      jacp (2, 3, n_leg) m/rad and jacr (2, 3, n_leg) rad/rad, [left, right].
    """
    m = robot.mj_model
    dofs = np.stack([robot.dof_adr[robot.left_leg], robot.dof_adr[robot.right_leg]])  # (2, n_leg)
    roots = np.asarray(m.body_rootid[np.asarray(robot.foot_bodies)])  # (2,)
    cdof = mjx_data.cdof[dofs]  # (2, n_leg, 6)
    offset = centres - mjx_data.subtree_com[roots]  # (2, 3)
    jacp = cdof[..., 3:] + jnp.cross(cdof[..., :3], offset[:, None, :])  # (2, n_leg, 3)
    return jnp.swapaxes(jacp, 1, 2), jnp.swapaxes(cdof[..., :3], 1, 2)


def relative_foot_jacobian(robot, mjx_data, centres=None) -> jax.Array:
    """J_RL (3, 2 n_leg) = d(p_R - p_L)/d(q_legs) at the MJX state (DESIGN 3.5, 3.8).

    Columns: the leg joints in spec order (left leg, then right leg), as
    ``RobotModel.foot_jacobian`` (MuJoCo C) gives them.
    """
    if centres is None:
        centres = mjx_state.sole_frames(mjx_data, robot)[0]
    jacp, _ = leg_sole_jacobians(robot, mjx_data, centres)
    return jnp.concatenate([-jacp[0], jacp[1]], axis=1)


def placement_joints(robot, strategy) -> jax.Array:
    """(n,) bool: the controlled joints the strategy's foot placement moves.

    Both legs for a step, the lifted leg for a lift, none for No Action;
    partial inertia shaping may use the others.
    """
    n_leg = robot.n_leg
    mask = _column_mask(strategy, n_leg, jnp.float32) > 0
    return jnp.zeros(robot.n_joints, bool).at[np.asarray(robot.leg_joints)].set(mask)


def _column_mask(strategy, n_leg: int, dtype) -> jax.Array:
    is_step = (strategy == Strategy.STEP_LEFT) | (strategy == Strategy.STEP_RIGHT)
    left = is_step | (strategy == Strategy.LIFT_LEFT)
    right = is_step | (strategy == Strategy.LIFT_RIGHT)
    return jnp.concatenate([jnp.full(n_leg, left), jnp.full(n_leg, right)]).astype(dtype)


# --------------------------------------------------------------------------
# Trajectory


def _quintic(u):
    """Smooth 0 -> 1 on u in [0, 1] with zero slope and curvature at both ends; (s, ds/du)."""
    u = jnp.clip(u, 0.0, 1.0)
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u)), 30.0 * u**2 * (1.0 - u) ** 2


def _phase(t, t0, length):
    """(s, ds/dt) of the quintic over [t0, t0 + length]."""
    inv = 1.0 / jnp.maximum(length, _EPS_T)
    s, ds = _quintic((t - t0) * inv)
    return s, ds * inv


def swing_reference(state: ExecutionState, t) -> tuple[jax.Array, jax.Array]:
    """World reference of the moving sole centre at time ``t`` since the start.

    Rise over [0, t_lift]: height from ``start[2]`` to ``top_z``.
    Move over ``move_start + [0, move_length]``: x-y from the start to ``end``
    (it may overlap the end of the rise and the start of the set-down).
    Set down over ``land_start + [0, land_length]`` (the last part of the
    step): height from ``top_z`` to ``end[2]``.
    Each phase is a quintic, so position and velocity are continuous and the
    velocity is zero at the start and the end. Past ``t_end`` it holds ``end``.

    Args:
      state: ExecutionState. t: s, scalar.

    Returns:
      p_des (3,) m and pdot_des (3,) m/s.
    """
    s_up, ds_up = _phase(t, 0.0, state.t_lift)
    s_mv, ds_mv = _phase(t, state.move_start, state.move_length)
    s_dn, ds_dn = _phase(t, state.land_start, state.land_length)
    rise = state.top_z - state.start[2]
    fall = state.end[2] - state.top_z
    xy = state.start[:2] + s_mv * (state.end[:2] - state.start[:2])
    z = state.start[2] + s_up * rise + s_dn * fall
    vxy = ds_mv * (state.end[:2] - state.start[:2])
    vz = ds_up * rise + ds_dn * fall
    return jnp.concatenate([xy, z[None]]), jnp.concatenate([vxy, vz[None]])


def relative_reference(state: ExecutionState, t, stance_pos=None) -> tuple[jax.Array, jax.Array]:
    """Commanded ``p_R - p_L`` (3,) m and its rate (3,) m/s at ``t``.

    ``sigma (p_des(t) - p_stance)`` for the stance sole at ``stance_pos``
    (default: where it was at the start, the standing-still assumption the
    rate makes). At t = 0 it is the measured ``rel_start``; at ``t_end`` the
    target offset. For No Action it is ``rel_start`` throughout.
    """
    stance = state.stance_start if stance_pos is None else stance_pos
    p, v = swing_reference(state, t)
    sign = jnp.where(state.sign == 0, 1.0, state.sign).astype(p.dtype)
    rel = sign * (p - stance)
    rel = jnp.where(state.sign == 0, state.rel_start, rel)
    return rel, jnp.where(state.sign == 0, 0.0, sign) * v


# --------------------------------------------------------------------------
# Execution


def init_execution(robot, mjx_data, plan: ExecutionPlan, locked_q, move_overlap=DEFAULT_MOVE_OVERLAP) -> ExecutionState:
    """Fix the trajectory of a plan at the start of execution.

    Args:
      robot: RobotModel (static).
      mjx_data: mjx.Data at the start (current kinematics, see the module
        docstring).
      plan: ExecutionPlan.
      locked_q: (n,) the latched joint angles the PD holds, rad.
      move_overlap: in [0, 1], how much of the rise and of the set-down the
        horizontal move of a step overlaps (0: strictly lift, move, land).

    Returns:
      ExecutionState.
    """
    dtype = mjx_data.qpos.dtype
    strategy = plan.strategy
    is_step = (strategy == Strategy.STEP_LEFT) | (strategy == Strategy.STEP_RIGHT)
    is_lift = (strategy == Strategy.LIFT_LEFT) | (strategy == Strategy.LIFT_RIGHT)
    moves_left = (strategy == Strategy.STEP_LEFT) | (strategy == Strategy.LIFT_LEFT)
    swing = jnp.where(moves_left, 0, 1).astype(jnp.int32)
    sign = jnp.where(is_step | is_lift, jnp.where(moves_left, -1.0, 1.0), 0.0).astype(dtype)

    centres, axes = mjx_state.sole_frames(mjx_data, robot)
    start = centres[swing]
    stance = centres[1 - swing]
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    lift_time = jnp.maximum(f(plan.lift_time), 0.0)
    landing_time = jnp.maximum(f(plan.landing_time), 0.0)
    height = f(plan.lift_height)
    duration = jnp.maximum(f(plan.step_duration), 0.0)
    floor = f(robot.floor_z)

    # Step: lift, move, land within the duration (lift and landing shortened
    # together if they leave less than MIN_MOVE_SHARE of it to the move).
    squeeze = jnp.minimum(1.0, (1.0 - MIN_MOVE_SHARE) * duration / jnp.maximum(lift_time + landing_time, _EPS_T))
    step_lift, step_land = lift_time * squeeze, landing_time * squeeze
    # The horizontal move starts ``overlap`` of the way before the end of the
    # rise and ends as far into the set-down: the same clearance at the ends
    # (a flat floor), lower peak speed and acceleration than a strict sequence.
    overlap = jnp.clip(jnp.asarray(move_overlap, dtype), 0.0, 1.0)
    move_start = (1.0 - overlap) * step_lift
    move_length = jnp.maximum(duration - (1.0 - overlap) * step_land - move_start, 0.0)
    target = jnp.where(jnp.all(jnp.isfinite(plan.step_target)), plan.step_target.astype(dtype), start[:2])
    step_end = jnp.concatenate([target, floor[None]])
    top = jnp.maximum(start[2], floor) + height
    lift_end = start.at[2].add(height)

    end = jnp.where(is_step, step_end, jnp.where(is_lift, lift_end, start))
    top_z = jnp.where(is_step | is_lift, jnp.where(is_step, top, start[2] + height), start[2])
    zero = jnp.zeros((), dtype)
    t_lift = jnp.where(is_step, step_lift, jnp.where(is_lift, lift_time, zero))
    t_end = jnp.where(is_step, duration, jnp.where(is_lift, lift_time, zero))

    locked_q = jnp.asarray(locked_q, dtype)
    return ExecutionState(
        q_target=locked_q,
        qd_placement=jnp.zeros_like(locked_q),
        swing=swing,
        sign=sign,
        column_mask=_column_mask(strategy, robot.n_leg, dtype),
        start=start,
        end=end,
        top_z=top_z,
        level=_level_frame(axes[swing]),
        stance_start=stance,
        rel_start=centres[1] - centres[0],
        stepping=is_step,
        t_lift=t_lift,
        move_start=jnp.where(is_step, move_start, zero),
        move_length=jnp.where(is_step, move_length, zero),
        land_start=jnp.where(is_step, duration - step_land, zero),
        land_length=jnp.where(is_step, step_land, zero),
        t_end=t_end,
    )


def _level_frame(axes):
    """The level frame (3, 3) with the yaw of the sole frame ``axes`` (3, 3)."""
    yaw = jnp.arctan2(axes[1, 0], axes[0, 0])
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])])


def _rotation_error(axes, desired):
    """Small-angle rotation vector (3,) taking ``axes`` to ``desired`` (both (3, 3)), rad."""
    return 0.5 * jnp.sum(jnp.cross(axes.T, desired.T), axis=0)


def placement_velocity(
    robot,
    mjx_model,
    mjx_data,
    state: ExecutionState,
    t,
    after_step: bool = True,
    gain=DEFAULT_GAIN,
    damping=DEFAULT_DAMPING,
    stance_weight=DEFAULT_STANCE_WEIGHT,
    orientation_gain=DEFAULT_ORIENTATION_GAIN,
    orientation_weight=DEFAULT_ORIENTATION_WEIGHT,
) -> jax.Array:
    """The foot placement's joint velocity ``qdot_FP`` (n,) rad/s at time ``t``.

    Task: the relative sole velocity ``v = sigma (pdot_des + K e_p)`` (3 rows,
    J_RL) stacked with ``orientation_weight`` times the relative rotation rate
    ``sigma K_R e_R`` that levels the moving sole at its start yaw (3 rows),
    solved with a damped, column-weighted pseudo-inverse
    ``qd = W^1/2 (J W^1/2)# v``: weight 1 for the moving leg,
    ``stance_weight`` for the stance leg in a step, 0 for the stance leg in a
    lift. Then scaled down uniformly to the joint speed limits; zero outside
    the moving legs, before the start and once done.

    Args:
      robot: RobotModel (static). mjx_model: mjx.Model (its timestep).
      mjx_data: mjx.Data (current kinematics, see the module docstring).
      state: ExecutionState. t: s since the start of execution, scalar.
      after_step: ``mjx_data`` comes from ``mjx.step`` (its kinematics are
        those of ``qpos - timestep * qvel``); False for ``mjx.forward``.
      gain: K, 1/s. damping: lambda of the pseudo-inverse, m.
      stance_weight: column weight of the stance leg in a step (1: plain
        J_RL#, DESIGN 3.8; 0: the swing leg alone).
      orientation_gain: K_R, 1/s. orientation_weight: m/rad, scales the
        rotation rows against the position rows (0 switches them off).

    Returns:
      (n,) rad/s, in the controlled-joint order.
    """
    dtype = state.q_target.dtype
    n_leg = robot.n_leg
    legs = np.asarray(robot.leg_joints)
    centres, axes = mjx_state.sole_frames(mjx_data, robot)
    jacp, jacr = leg_sole_jacobians(robot, mjx_data, centres)
    j_pos = jnp.concatenate([-jacp[0], jacp[1]], axis=1)  # J_RL
    j_rot = jnp.concatenate([-jacr[0], jacr[1]], axis=1)  # d(w_R - w_L)/d(qd_legs)
    jac = jnp.concatenate([j_pos, orientation_weight * j_rot], axis=0)  # (6, 2 n_leg)

    stance_w = jnp.where(state.stepping, stance_weight, 0.0).astype(dtype)
    leg_w = jnp.where(jnp.arange(2) == state.swing, 1.0, stance_w).astype(dtype)
    w = jnp.repeat(leg_w, n_leg) * state.column_mask

    # Errors of the targets, not of the measured pose: the measured error
    # minus what the PD's tracking lag (q_target - q) already accounts for,
    # predicted with the same Jacobian. Correcting the measured error instead
    # would wind the integrated targets up against the lag and overshoot.
    q_kin = mjx_data.qpos[robot.qpos_adr[legs]]
    if after_step:
        q_kin = q_kin - mjx_data.qvel[robot.dof_adr[legs]] * jnp.asarray(mjx_model.opt.timestep, dtype)
    # Only the moving leg's lag: a loaded stance leg sags statically under
    # its PD, which the targets do not make up for.
    moving = jnp.repeat(jnp.arange(2) == state.swing, n_leg) & (state.column_mask > 0.0)
    lag = jnp.where(moving, state.q_target[legs] - q_kin, 0.0)
    p_des, v_des = swing_reference(state, t)
    swing = state.swing
    err_p = state.sign * (p_des - centres[swing])
    err_r = state.sign * _rotation_error(axes[swing], state.level)
    err = jnp.concatenate([err_p, orientation_weight * err_r]) - jac @ lag
    gains = jnp.concatenate([jnp.full(3, gain), jnp.full(3, orientation_gain)]).astype(dtype)
    v = jnp.concatenate([state.sign * v_des, jnp.zeros(3, dtype)]) + gains * err

    sw = jnp.sqrt(w)
    qd_legs = sw * (damped_pinv(jac * sw[None, :], jnp.asarray(damping, dtype)) @ v)
    limits = jnp.asarray(robot.velocity_limit[robot.leg_joints], dtype)
    ratio = jnp.max(jnp.abs(qd_legs) / limits)
    qd_legs = qd_legs / jnp.maximum(ratio, 1.0)
    active = (t >= 0.0) & (t < state.t_end) & (state.sign != 0) & jnp.all(jnp.isfinite(qd_legs))
    qd_legs = jnp.where(active, qd_legs, 0.0)
    return jnp.zeros(robot.n_joints, dtype).at[np.asarray(robot.leg_joints)].set(qd_legs)


def integrate_targets(robot, state: ExecutionState, qd_placement, extra_qd=None, dt=0.005):
    """Integrate joint velocities into the PD targets: ``q += dt (qd_placement + extra_qd)``.

    Clipped to the joint ranges; a target already outside its range (a
    latched angle a little past a soft limit) is not pulled in, so zero
    velocities return the targets bit for bit.

    Args:
      robot: RobotModel (static). state: ExecutionState.
      qd_placement: (n,) the foot placement's velocity (``placement_velocity``), rad/s.
      extra_qd: (n,) more joint velocities (partial inertia shaping), rad/s, or None.
      dt: s.

    Returns:
      q_target (n,) rad, qd_target (n,) rad/s (the velocity actually
      integrated: zero where a range stopped it) and the new state.
    """
    dtype = state.q_target.dtype
    step = jnp.asarray(dt, dtype)
    qd = qd_placement if extra_qd is None else qd_placement + jnp.asarray(extra_qd, dtype)
    q_old = state.q_target
    free = q_old + step * qd
    lo = jnp.minimum(jnp.asarray(robot.joint_range[:, 0], dtype), q_old)
    hi = jnp.maximum(jnp.asarray(robot.joint_range[:, 1], dtype), q_old)
    q_new = jnp.clip(free, lo, hi)
    qd_target = jnp.where(q_new == free, qd, (q_new - q_old) / step)
    return q_new, qd_target, state.replace(q_target=q_new, qd_placement=qd_placement)


def execution_targets(
    robot,
    mjx_model,
    mjx_data,
    plan: ExecutionPlan,
    state: ExecutionState,
    t_since_start,
    extra_qd: Optional[jax.Array] = None,
    dt: Optional[float] = None,
    **options,
):
    """Joint PD targets of one control step of strategy execution.

    ``placement_velocity`` then ``integrate_targets``.

    Args:
      robot: RobotModel (static).
      mjx_model: mjx.Model (its ``opt.timestep`` is the default ``dt``).
      mjx_data: mjx.Data now (current kinematics, see the module docstring).
      plan: ExecutionPlan (its values were fixed into ``state`` by
        ``init_execution``; unused here, kept for the interface).
      state: ExecutionState from ``init_execution`` or the previous call.
      t_since_start: s since the start of execution (0 on the first call),
        scalar.
      extra_qd: (n,) rad/s added to the placement's velocity and integrated
        into the same targets: the partial inertia shaping hook (zero if
        None).
      dt: integration step, s; default the model's timestep (one call per
        ``mjx.step``).
      **options: keyword arguments of ``placement_velocity`` (after_step,
        gain, damping, stance_weight, orientation_gain, orientation_weight).

    Returns:
      q_target (n,) rad: the targets after this step; qd_target (n,) rad/s:
      the velocity integrated (``q_target = previous + dt qd_target``); the
      new ExecutionState; done: bool scalar, the strategy has completed by
      ``t_since_start`` (from then on the placement's velocity is 0 and the
      targets hold).
    """
    del plan
    dtype = state.q_target.dtype
    step = mjx_model.opt.timestep if dt is None else dt
    t = jnp.asarray(t_since_start, dtype)
    qd_fp = placement_velocity(robot, mjx_model, mjx_data, state, t, **options)
    q_new, qd_target, new_state = integrate_targets(robot, state, qd_fp, extra_qd, step)
    return q_new, qd_target, new_state, t >= state.t_end


__all__ = [
    "DEFAULT_DAMPING",
    "DEFAULT_GAIN",
    "DEFAULT_LIFT_HEIGHT",
    "DEFAULT_MOVE_OVERLAP",
    "DEFAULT_ORIENTATION_GAIN",
    "DEFAULT_ORIENTATION_WEIGHT",
    "DEFAULT_STANCE_WEIGHT",
    "ExecutionPlan",
    "ExecutionState",
    "execution_plan_from",
    "execution_targets",
    "init_execution",
    "integrate_targets",
    "leg_sole_jacobians",
    "make_execution_plan",
    "placement_joints",
    "placement_velocity",
    "relative_foot_jacobian",
    "relative_reference",
    "swing_reference",
]
