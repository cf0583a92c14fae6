"""The MJX validation tier, pass 1: the no-controller baseline (DESIGN 2, 3.4, 3.9).

``pass1`` simulates a batch of pushes on the whole-body robot in MJX, from the
nominal pose at rest (the pre-fall controller, standing or a gait, runs
until each push begins at ``Push.start``), in one jitted scan of 5 ms steps
vmapped over environments, run in segments that stop once every environment
is finished (``mjxfall.sim.segments``):

1. **Push**: a horizontal force (``Push.direction`` rad, ``Push.force`` N)
   on the trunk body through ``xfrc_applied`` during the steps that start
   in ``[start - dt/2, start + duration - dt/2)`` (``round(duration / dt)``
   steps; ``start`` 0 unless ``Push.start`` says otherwise). ``Push.height``
   is used: the force acts at the point ``height`` above the floor on the
   vertical through the trunk body's CoM (``xfrc_applied`` gets the force
   plus the moment about the trunk CoM of that offset; no yaw moment). A
   NaN height applies it at the trunk body's CoM.
2. **Balance** before the fall trigger: the joint PD (``mjxfall.sim.pd``)
   holding the nominal pose, clipped to the torque limits, or the sweep's
   pre-fall controller (``RolloutConfig.pre_fall``, e.g. a gait). The soles
   on the floor at the push's first step are recorded (the support phase).
3. **Fall trigger** (latches once): ``fall_trigger`` on the capture point of
   the MJX CoM state and the support polygon of the soles in contact
   (``mjxfall.sim.mjx_state``; with a pre-fall controller that steps, the
   hull of those and its next foothold), or the trunk inclination past
   ``PlannerConfig.inclination_limit``; the capture point must be
   ``fall_margin`` outside, plus ``lateral_fall_margin`` for a sideways exit
   (``triggers.directional_margin``). From then on the joints are
   **locked**: the same PD targets the joint angles of the trigger instant,
   with zero speed targets.
4. **Motors off** (latches once): zero torques once the trunk inclination
   exceeds ``RolloutConfig.max_inclination``.
5. **Control trigger** (latches once): from the fall trigger on, the capture
   point is sampled every ``control_every`` steps (the planner's control
   period) into a ring of the last K = ``collinear_window``; when K samples
   are collinear (``collinearity_residual < collinear_tolerance``) or
   ``control_time_limit`` has passed since the fall trigger, the full restart
   state (:class:`Latched`) and the planner's ``RobotState`` are latched.
6. **Monitor** (``mjxfall.sim.outcomes.monitor_step``, shared with pass 2):
   object hits, touchdown, the hit's severity and the rest test every step.
   A rollout **runs to rest**: it goes on after touchdown until the robot
   is at rest (the CoM within ``rest_radius`` and the trunk within
   ``rest_angle`` of where they were, for ``rest_steps`` steps in a row,
   after the push) or the hard cap ``n_steps``, with hits checked every
   step until then.
   An environment is frozen (its state kept, nothing more recorded) from
   then on, or when it diverges: a non-finite ``qpos``/``qvel`` or any speed
   above ``max_speed``; the last finite state is kept with ``jnp.where``, so
   nothing downstream sees a NaN.

Each step is split as MuJoCo's ``mj_step1``/``mj_step2``
(:func:`controlled_step`): position and velocity stages first, so the
controller and the monitor read the kinematics *of the current state*, then
actuation, constraint solve and Euler integration with the new ``ctrl``. The
MuJoCo C twin is ``mj_step1``; controller; ``mj_step2``.

Restart: a :class:`Latched` holds the MJX integration state (``qpos``,
``qvel``, ``act``, ``qacc_warmstart``, ``time``) *before* the step at which
the control trigger fired, the controller state after that step's update
(fall-triggered, locked angles, motors-off flag) and the monitor before it.
:func:`restart_data` rebuilds an ``mjx.Data`` from it; stepping that data with
the same control reproduces pass 1 from there (the warm start makes the
Newton solve the same). :func:`pass2_no_action` does exactly that with the
joints kept locked (the No Action strategy), reusing pass 1's compiled scan.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
from mujoco import mjx

from mjxfall import _struct
from mjxfall.kernels.planner import PlannerConfig, RobotState, default_planner_config
from mjxfall.kernels.push import Push, push_start
from mjxfall.kernels.support import capture_point, support_polygon
from mjxfall.kernels.triggers import collinearity_residual, fall_trigger
from mjxfall.sim import engine, executables, mjx_state, outcomes, program_memory, segments
from mjxfall.sim.outcomes import GeomTables, Monitor, Outcome
from mjxfall.sim.pd import joint_pd_torques, torques_to_ctrl
from mjxfall.sim.pre_fall import PreFall


# --------------------------------------------------------------------------
# Configuration


#: Default scan segment, steps (0.1 s at 5 ms): the run stops within this of its slowest environment's end.
SEGMENT_STEPS = 20


@_struct.dataclass
class RolloutConfig:
    """Settings of the MJX rollout. Step counts are static; values are traced.

    Attributes:
      planner: the PlannerConfig whose trigger fields are used
        (``fall_margin``, ``lateral_fall_margin``, ``inclination_limit``, ``collinear_tolerance``,
        ``control_time_limit``, ``collinear_window``; the control period is
        ``control_stride * dt``).
      max_inclination: trunk inclination past which the motors go off, rad.
      contact_height_tol, contact_tilt_tol: the geometric sole contact test
        (m, rad; ``mjxfall.sim.mjx_state``).
      floor_tol: a non-foot geom this close to the floor (m) is a touchdown.
      max_speed: any |qvel| entry above this (m/s or rad/s) counts as diverged.
      rest_radius: m; at rest: the CoM stays within this distance ...
      rest_angle: rad; ... and the trunk within this rotation of where they
        were, for ``rest_steps`` steps in a row, after the push.
      standing_band: standing: a sole on the floor and the CoM height within
        this fraction of its nominal height.
      n_steps: scan length: the hard cap ``max_time / dt`` (static). A
        rollout runs until at rest or this cap, whichever comes first.
      rest_steps: steps of rest that end a rollout (static).
      control_every: MJX steps per control-trigger sample (static).
      record_com: also return the CoM of every step, (T, 3) (static; for
        tests and pictures, off in sweeps).
      record_qpos: also return ``qpos`` every ``record_every`` steps (static;
        the report's filmstrip replays them).
      record_every: steps between recorded ``qpos`` frames (static).
      segment_steps: the scan runs in segments of this many steps and stops
        after the first segment that leaves every environment finished
        (``mjxfall.sim.segments``; static).
      slots: 0 simulates the whole batch side by side; 0 < slots < B runs
        the B pushes through this many environments, a finished push's
        environment taking the next one at the end of a segment
        (``segments.run_refill``; static; no records).
      pre_fall: the controller before the fall trigger
        (``mjxfall.sim.pre_fall.PreFall``); None is the built-in ``"stand"``,
        the joint PD holding the nominal pose.
      fall_confirm_steps: the fall trigger fires once its condition has held
        this many steps in a row (static; 1: at once, the default).
      impl: the MJX implementation that advances the physics, ``"jax"`` or
        ``"warp"`` (static; ``mjxfall.sim.engine``).
    """

    planner: PlannerConfig
    max_inclination: jax.Array
    contact_height_tol: jax.Array
    contact_tilt_tol: jax.Array
    floor_tol: jax.Array
    max_speed: jax.Array
    rest_radius: jax.Array
    rest_angle: jax.Array
    standing_band: jax.Array
    n_steps: int = _struct.static_field(default=700)
    rest_steps: int = _struct.static_field(default=40)
    control_every: int = _struct.static_field(default=4)
    record_com: bool = _struct.static_field(default=False)
    record_qpos: bool = _struct.static_field(default=False)
    record_every: int = _struct.static_field(default=10)
    segment_steps: int = _struct.static_field(default=SEGMENT_STEPS)
    slots: int = _struct.static_field(default=0)
    pre_fall: Optional[PreFall] = None
    fall_confirm_steps: int = _struct.static_field(default=1)
    impl: str = _struct.static_field(default="jax")


def refill_slots(config: RolloutConfig, batch: int) -> int:
    """The environments a batch of ``batch`` pushes runs through: ``config.slots`` if it is set and smaller, else
    ``batch`` (all side by side). Raises ValueError for refill with records (a slot holds several pushes)."""
    slots = int(config.slots)
    if slots <= 0 or slots >= batch:
        return batch
    if config.record_com or config.record_qpos:
        raise ValueError(f"slots: {slots} < batch {batch} runs pushes one after another in an environment, which "
                         "records no paths; record_com / record_qpos need slots = 0")
    return slots


def segment_length(config: RolloutConfig) -> int:
    """Steps per segment of the rollout scan: ``segment_steps`` clipped to [1, ``n_steps``]."""
    return max(1, min(int(config.segment_steps), int(config.n_steps)))


#: Default hard cap beyond the horizon, s (DESIGN 3.9: at least horizon + 1.5 s).
CAP_BEYOND_HORIZON = 1.5
#: Default rest test: the CoM within this radius (m) and the trunk within this rotation (deg), this long (s).
REST_RADIUS = 0.01
REST_ANGLE_DEG = 2.0
REST_TIME = 0.2
#: Default standing band: the CoM height within this fraction of nominal.
STANDING_BAND = 0.15


def make_rollout_config(
    timestep: float,
    *,
    horizon: float = 2.0,
    max_time: Optional[float] = None,
    max_inclination_deg: float = 60.0,
    contact_height_tol: float = mjx_state.CONTACT_HEIGHT_TOL,
    contact_tilt_deg: float = math.degrees(mjx_state.CONTACT_TILT_TOL),
    floor_tol: float = outcomes.FLOOR_TOL,
    max_speed: float = 1.0e3,
    rest_radius: float = REST_RADIUS,
    rest_angle_deg: float = REST_ANGLE_DEG,
    rest_time: float = REST_TIME,
    standing_band: float = STANDING_BAND,
    planner: Optional[PlannerConfig] = None,
    record_com: bool = False,
    record_qpos: bool = False,
    record_every: int = 10,
    segment_steps: int = SEGMENT_STEPS,
    slots: int = 0,
    pre_fall: Optional[PreFall] = None,
    fall_confirm_time: float = 0.0,
    impl: str = "jax",
) -> RolloutConfig:
    """A RolloutConfig in user units (s, deg, m) for a model of the given time step (s).

    ``horizon`` is the time by which a fall is expected; rollouts run on to
    rest or to the hard cap ``max_time`` (default ``horizon + 1.5`` s).
    ``segment_steps`` >= ``max_time / timestep`` runs the whole cap as one
    scan, with no early stop; ``slots`` (0: the whole batch) is how many
    environments a batch runs through side by side (``refill_slots``);
    ``pre_fall`` the controller before the fall trigger (None: ``"stand"``);
    ``fall_confirm_time`` (s) how long the fall trigger's condition must hold
    before it fires (0: at once); ``impl`` the MJX implementation that steps
    the physics (``mjxfall.sim.engine``).
    """
    planner = default_planner_config() if planner is None else planner
    max_time = horizon + CAP_BEYOND_HORIZON if max_time is None else max_time
    if not max_time > 0:
        raise ValueError(f"max_time: must be > 0 s (got {max_time})")
    period = planner.control_stride * planner.dt
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return RolloutConfig(
        planner=planner,
        max_inclination=f32(math.radians(max_inclination_deg)),
        contact_height_tol=f32(contact_height_tol),
        contact_tilt_tol=f32(math.radians(contact_tilt_deg)),
        floor_tol=f32(floor_tol),
        max_speed=f32(max_speed),
        rest_radius=f32(rest_radius),
        rest_angle=f32(math.radians(rest_angle_deg)),
        standing_band=f32(standing_band),
        n_steps=int(math.ceil(max_time / timestep - 1e-6)),
        rest_steps=max(1, int(round(rest_time / timestep))),
        control_every=max(1, int(round(period / timestep))),
        record_com=bool(record_com),
        record_qpos=bool(record_qpos),
        record_every=max(1, int(record_every)),
        segment_steps=max(1, int(segment_steps)),
        slots=max(0, int(slots)),
        pre_fall=pre_fall,
        fall_confirm_steps=1 + max(0, int(round(fall_confirm_time / timestep))),
        impl=engine.check_impl(impl),
    )


# --------------------------------------------------------------------------
# State carried through the scan


@_struct.dataclass
class ControllerState:
    """The fall controller's latched flags and memory (one environment).

    Attributes:
      fall_triggered: bool. fall_time: s (NaN before).
      steps_since_fall: int32 steps since the fall trigger (0 before).
      q_lock: (n,) locked joint angles, rad (the nominal ones before).
      motors_off: bool.
      ring: (K, 2) the last K capture points sampled, oldest first, m.
      n_samples: int32 samples taken.
      control_triggered: bool. control_time: s (NaN before).
      steady: bool, the control trigger fired on collinear samples.
      pre_fall_state: the pre-fall controller's own state (None for
        ``"stand"``), frozen from the fall trigger on.
      pushed: bool, the push has begun.
      contact_at_push: (2,) bool, [left, right] soles on the floor at the
        first step of the push (the gait's support phase then).
      trigger_run: int32, steps in a row the fall trigger's condition has
        held (``RolloutConfig.fall_confirm_steps``).
    """

    fall_triggered: jax.Array
    fall_time: jax.Array
    steps_since_fall: jax.Array
    q_lock: jax.Array
    motors_off: jax.Array
    ring: jax.Array
    n_samples: jax.Array
    control_triggered: jax.Array
    control_time: jax.Array
    steady: jax.Array
    pre_fall_state: Any = None
    pushed: Optional[jax.Array] = None
    contact_at_push: Optional[jax.Array] = None
    trigger_run: Optional[jax.Array] = None


@_struct.dataclass
class Latched:
    """Everything needed to restart the simulation at the control trigger exactly.

    Attributes:
      qpos (nq,), qvel (nv,), act (na,), qacc_warmstart (nv,), time (s): the
        MJX integration state before the step at which the trigger fired.
      controller: the ControllerState after that step's update (its
        ``q_lock`` are the locked joint angles, ``motors_off`` the flag).
      monitor: the outcome Monitor before that step (hits so far).
    """

    qpos: jax.Array
    qvel: jax.Array
    act: jax.Array
    qacc_warmstart: jax.Array
    time: jax.Array
    controller: ControllerState
    monitor: Monitor


@_struct.dataclass
class _Carry:
    dx: mjx.Data
    ctl: ControllerState
    mon: Monitor
    latched: Latched
    robot_state: RobotState
    com_at_control: jax.Array
    done: jax.Array


@_struct.dataclass
class Pass1Result:
    """Pass 1 (the baseline) of a batch; every field has a leading batch axis B.

    Attributes:
      fall_triggered: bool. fall_time: s (NaN without).
      control_triggered: bool. control_time: s (NaN without).
      steady: bool, the control trigger fired on collinear capture points.
      latched: the restart state at the control trigger (the initial state
        where it never fired).
      planner_state: the planner's RobotState at the control trigger.
      com_at_control: (B, 3) world CoM at the control trigger, m.
      outcome: the baseline (No Action) Outcome.
      final_qpos: (B, nq), final_time: (B,) s, the state the run ended in.
      com_path: (B, T, 3) world CoM before every step when
        ``config.record_com``, else None.
      qpos_path: (B, F, nq) ``qpos`` every ``config.record_every`` steps from
        t = 0 when ``config.record_qpos``, else None.
      steps_run: (B,) int32, MJX steps the batch simulated (the same in
        every row): until every environment was finished, rounded up to a
        segment (``mjxfall.sim.segments``), at most the cap; with refill
        (``config.slots``), the steps the slots took side by side.
      contact_at_push: (B, 2) bool, [left, right] soles on the floor when
        the push began (both False where it never began).
    """

    fall_triggered: jax.Array
    fall_time: jax.Array
    control_triggered: jax.Array
    control_time: jax.Array
    steady: jax.Array
    latched: Latched
    planner_state: RobotState
    com_at_control: jax.Array
    outcome: Outcome
    final_qpos: jax.Array
    final_time: jax.Array
    com_path: Optional[jax.Array]
    qpos_path: Optional[jax.Array] = None
    steps_run: Optional[jax.Array] = None
    contact_at_push: Optional[jax.Array] = None


# --------------------------------------------------------------------------
# One step


def controlled_step(m: mjx.Model, dx: mjx.Data, control: Callable[[mjx.Data], tuple],
                    warp: Optional[engine.WarpEngine] = None) -> tuple[mjx.Data, object]:
    """One MJX step with the control computed from the current state's kinematics.

    As MuJoCo's ``mj_step1``; controller; ``mj_step2``: position and
    velocity stages, then ``ctrl, xfrc_applied, aux = control(dx)`` on that
    data, then actuation, acceleration, constraint solve and the integrator.
    The returned data holds the next ``qpos``/``qvel``/``time`` and the
    derived fields (``xpos``, ``geom_xpos``, ``subtree_com``, ...) of the state
    the control saw. Euler, RK4-free models only (RK4 would re-evaluate the
    kinematics): the integrator is the model's Euler or implicitfast.

    With ``warp`` (a :class:`mjxfall.sim.engine.WarpEngine`) the control sees
    ``engine.kinematics_view`` and one step of MJX's Warp implementation
    advances the state; the returned data has the same layout.

    Args:
      m: the MJX model (JAX implementation). dx: one environment's data.
      control: data -> (ctrl (nu,), xfrc_applied (nbody, 6), aux pytree).
      warp: None (JAX implementation) or the WarpEngine of the batch.

    Returns:
      (next data, aux).
    """
    if warp is not None:
        dk = engine.kinematics_view(m, dx)
        ctrl, xfrc, aux = control(dk)
        return engine.warp_step(warp, dk, ctrl, xfrc), aux
    dx = mjx.fwd_position(m, dx)
    dx = mjx.sensor_pos(m, dx)
    dx = mjx.fwd_velocity(m, dx)
    dx = mjx.sensor_vel(m, dx)
    ctrl, xfrc, aux = control(dx)
    dx = dx.replace(ctrl=ctrl.astype(dx.ctrl.dtype), xfrc_applied=xfrc.astype(dx.xfrc_applied.dtype))
    dx = mjx.fwd_actuation(m, dx)
    dx = mjx.fwd_acceleration(m, dx)
    if dx._impl.efc_J.size == 0:
        dx = dx.replace(qacc=dx.qacc_smooth)
    else:
        dx = mjx.solve(m, dx)
        dx = mjx.sensor_acc(m, dx)
    if m.opt.integrator == mjx.IntegratorType.EULER:
        dx = mjx.euler(m, dx)
    elif m.opt.integrator == mjx.IntegratorType.IMPLICITFAST:
        dx = mjx.implicit(m, dx)
    else:
        raise NotImplementedError(f"controlled_step: integrator {m.opt.integrator} (use Euler or implicitfast)")
    return dx, aux


def push_wrench(dx: mjx.Data, robot, push: Push, floor_z: float, dt: float) -> jax.Array:
    """``xfrc_applied`` (nbody, 6) of a push at the current time (zero once it is over).

    The horizontal force acts at ``push.height`` above the floor on the
    vertical through the trunk body's CoM (``xipos``), so the wrench about
    the trunk CoM is the force plus ``(0, 0, dz) x F``; a NaN height gives
    dz = 0.
    """
    dtype = dx.xipos.dtype
    start = push_start(push)
    active = (dx.time >= start - 0.5 * dt) & (dx.time < start + push.duration - 0.5 * dt)
    force = push.force * jnp.stack([jnp.cos(push.direction), jnp.sin(push.direction), jnp.zeros_like(push.direction)])
    force = jnp.where(active, force, 0.0).astype(dtype)
    dz = jnp.where(jnp.isfinite(push.height), floor_z + push.height - dx.xipos[robot.trunk_body, 2], 0.0)
    torque = jnp.cross(jnp.stack([jnp.zeros_like(dz), jnp.zeros_like(dz), dz]), force)
    wrench = jnp.concatenate([force, torque.astype(dtype)])
    return jnp.zeros((robot.mj_model.nbody, 6), dtype).at[robot.trunk_body].set(wrench)


def _fall_support(m, dx, ctl: ControllerState, robot, config: RolloutConfig, params, centres, yaws, contact):
    """The polygon (vertices (M, 2), mask (M,)) the fall trigger tests the capture point against.

    The hull of the soles in contact; with a pre-fall controller that steps (``next_foothold``), the hull of
    those and the sole it puts down next (``mjxfall.sim.pre_fall``).
    """
    half = jnp.asarray(robot.sole_half_extents, centres.dtype)
    foothold = None if config.pre_fall is None else config.pre_fall.next_foothold(m, dx, dx.time, params,
                                                                                 ctl.pre_fall_state)
    if foothold is None:
        return support_polygon(centres[:, :2], yaws, half, contact)
    foot, centre, present = foothold
    soles = jnp.concatenate([centres[:, :2], jnp.asarray(centre, centres.dtype)[None]])
    soles_yaw = jnp.concatenate([yaws, jnp.zeros((1,), yaws.dtype)])
    soles_half = jnp.concatenate([half, half[foot][None]])
    return support_polygon(soles, soles_yaw, soles_half, jnp.concatenate([contact, jnp.asarray(present)[None]]))


def _controller(m: mjx.Model, dx: mjx.Data, ctl: ControllerState, robot, config: RolloutConfig, dt: float,
                push: Push):
    """The pass-1 controller at one state: triggers, the pre-fall control, locking, motors off, torques.

    Returns (new ControllerState, ctrl (nu,), fired bool (control trigger now),
    world CoM (3,), the planner's RobotState of this state).
    """
    pc = config.planner
    dtype = dx.qpos.dtype
    t = dx.time
    com = mjx_state.com_position(dx, robot)
    vel = mjx_state.com_velocity(dx, robot)
    incl = mjx_state.trunk_inclination(dx, robot)
    centres, axes = mjx_state.sole_frames(dx, robot)
    contact = mjx_state.contact_from_frames(centres, axes, robot, config.contact_height_tol, config.contact_tilt_tol)
    ground_com = com.at[2].add(-robot.floor_z)
    yaws = mjx_state.sole_yaws(axes)
    state = RobotState(com_pos=ground_com, com_vel=vel, sole_centers=centres[:, :2], sole_yaws=yaws, in_contact=contact)
    cp = capture_point(ground_com, vel)
    params = None if config.pre_fall is None else config.pre_fall.params_for(push.pre_fall_variant)
    polygon, mask = _fall_support(m, dx, ctl, robot, config, params, centres, yaws, contact)
    trig = fall_trigger(cp, polygon, mask, pc.fall_margin, incl, pc.inclination_limit, pc.lateral_fall_margin, yaws)
    trigger_run = jnp.where(trig, ctl.trigger_run + 1, 0).astype(jnp.int32)
    if config.fall_confirm_steps > 1:
        trig = trigger_run >= config.fall_confirm_steps
    push_now = ~ctl.pushed & (t >= push_start(push) - 0.5 * dt)
    contact_at_push = jnp.where(push_now, contact, ctl.contact_at_push)
    q = dx.qpos[robot.qpos_adr]
    qd = dx.qvel[robot.dof_adr]

    fall_now = ~ctl.fall_triggered & trig
    fell = ctl.fall_triggered | trig
    q_lock = jnp.where(fall_now, q, ctl.q_lock)
    fall_time = jnp.where(fall_now, t, ctl.fall_time)
    steps = jnp.where(fall_now, 0, ctl.steps_since_fall)
    motors_off = ctl.motors_off | (incl > config.max_inclination)

    gains = (jnp.asarray(robot.kp, dtype), jnp.asarray(robot.kd, dtype), jnp.asarray(robot.torque_limit, dtype))
    scale = jnp.asarray(robot.actuator_scale, dtype)
    pre_fall_state = ctl.pre_fall_state
    if config.pre_fall is None:  # "stand": one PD, towards the nominal pose before the trigger, q_lock after
        target = jnp.where(fell, q_lock, jnp.asarray(robot.nominal_joints, dtype))
        tau = jnp.where(motors_off, 0.0, joint_pd_torques(q, qd, target, 0.0, *gains))
        ctrl = torques_to_ctrl(tau, robot.actuator_ids, scale, robot.mj_model.nu)
    else:
        pre_ctrl, pre_state = config.pre_fall.control(m, dx, t, params, ctl.pre_fall_state)
        pre_ctrl = jnp.asarray(pre_ctrl, dtype).reshape(robot.mj_model.nu)
        locked = torques_to_ctrl(joint_pd_torques(q, qd, q_lock, 0.0, *gains), robot.actuator_ids, scale,
                                 robot.mj_model.nu)
        ctrl = jnp.where(motors_off, 0.0, jnp.where(fell, locked, pre_ctrl))
        pre_fall_state = _select(fell, ctl.pre_fall_state, pre_state)

    window = pc.collinear_window
    sample = fell & ~ctl.control_triggered & (steps % config.control_every == 0)
    ring = jnp.where(sample, jnp.concatenate([ctl.ring[1:], cp[None].astype(ctl.ring.dtype)]), ctl.ring)
    n_samples = ctl.n_samples + sample.astype(jnp.int32)
    steady_now = sample & (n_samples >= window) & (collinearity_residual(ring) < pc.collinear_tolerance)
    timeout = sample & (steps.astype(dtype) * dt >= pc.control_time_limit - 0.5 * dt)
    fired = steady_now | timeout

    new = ControllerState(
        fall_triggered=fell,
        fall_time=fall_time,
        steps_since_fall=jnp.where(fell, steps + 1, 0).astype(jnp.int32),
        q_lock=q_lock,
        motors_off=motors_off,
        ring=ring,
        n_samples=n_samples,
        control_triggered=ctl.control_triggered | fired,
        control_time=jnp.where(fired, t, ctl.control_time),
        steady=jnp.where(fired, steady_now, ctl.steady),
        pre_fall_state=pre_fall_state,
        pushed=ctl.pushed | push_now,
        contact_at_push=contact_at_push,
        trigger_run=trigger_run,
    )
    return new, ctrl, fired, com, state


def _keep_state(advance, new: mjx.Data, old: mjx.Data) -> mjx.Data:
    """``new`` where ``advance``, else ``new`` with ``old``'s integration state.

    Only the state fields are selected (not every leaf of ``mjx.Data``): the
    next step recomputes everything else from them, so a frozen environment
    re-runs the same step from the same finite state (its derived fields,
    ``qacc`` included, are never read by the monitor or the controller).
    """
    return new.replace(**{f: jnp.where(advance, getattr(new, f), getattr(old, f)) for f in engine.STATE_FIELDS})


def _select(pred, a, b):
    """``a`` where pred else ``b``, leaf by leaf over two like pytrees."""
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)


def _env_step(m: mjx.Model, push: Push, objects: jax.Array, c: _Carry, k, robot, tables: GeomTables,
              config: RolloutConfig, warp: Optional[engine.WarpEngine] = None):
    """Step ``k`` of one environment; returns (carry, this step's record or None)."""
    dt = float(robot.mj_model.opt.timestep)
    floor_z = float(robot.floor_z)
    objects = jnp.asarray(objects, jnp.float32)
    settle_from = push_start(push) + push.duration
    dx0 = c.dx
    t = dx0.time

    def control(dk):
        ctl, ctrl, fired, com, state = _controller(m, dk, c.ctl, robot, config, dt, push)
        return ctrl, push_wrench(dk, robot, push, floor_z, dt), (ctl, fired, com, state, dk)

    dx1, (ctl, fired, com, state, dk) = controlled_step(m, dx0, control, warp)
    active = ~c.done
    # Monitor: the state the controller saw (dk's kinematics, time t).
    mon, advance, finished = outcomes.monitor_step(m, dk, dx1, c.mon, active, robot, tables, objects, config,
                                                   settle_from)

    # Latch at the control trigger: the state before this step.
    latch_now = active & fired
    latched = _select(
        latch_now,
        Latched(
            qpos=dx0.qpos, qvel=dx0.qvel, act=dx0.act, qacc_warmstart=dx0.qacc_warmstart, time=t,
            controller=ctl, monitor=c.mon,
        ),
        c.latched,
    )
    robot_state = _select(latch_now, state, c.robot_state)
    com_at_control = jnp.where(latch_now, com, c.com_at_control)

    dx_next = _keep_state(advance, dx1, dx0)  # a diverged environment keeps its last finite state
    ctl = _select(active, ctl, c.ctl)
    done = c.done | finished
    return _Carry(dx_next, ctl, mon, latched, robot_state, com_at_control, done), _record(config, com, dx0, k)


def _record(config: RolloutConfig, com, dx0: mjx.Data, k):
    """The per-step outputs of a scan: the CoM and/or ``qpos`` (every ``record_every`` steps), as asked."""
    out = {}
    if config.record_com:
        out["com"] = com
    if config.record_qpos:
        out["qpos"] = dx0.qpos
    return out or None


def recorded_qpos(path, config: RolloutConfig):
    """The ``qpos`` frames (B, F, nq) of a recorded path, every ``record_every`` steps from the scan start."""
    return None if path is None or "qpos" not in path else path["qpos"][:, :: config.record_every]


def _run(m, pushes, objects, carry, robot, tables, config, warp=None):
    """The batch's scan, segment by segment until every environment is finished; (final, path, steps run).

    With ``refill_slots(config, B) < B`` the pushes run through that many environments
    (``segments.run_refill``); ``steps run`` is then the steps those environments took side by side.
    ``warp``: the WarpEngine for those environments when ``config.impl`` is ``"warp"``.
    """

    def step(push, objs, cc, k):
        return _env_step(m, push, objs, cc, k, robot, tables, config, warp)

    return segments.run_batch(step, carry, (pushes, objects), slots=refill_slots(config, int(carry.done.shape[0])),
                              n_steps=config.n_steps, segment_steps=config.segment_steps, done=lambda c: c.done)


_run_jit = executables.Program(_run, static_argnames=("robot", "tables"))


# --------------------------------------------------------------------------
# Initial and restart states


def _initial_controller(robot, window: int, dtype=jnp.float32, pre_fall_state=None) -> ControllerState:
    nan = jnp.full((), jnp.nan, dtype)
    return ControllerState(
        fall_triggered=jnp.zeros((), bool),
        fall_time=nan,
        steps_since_fall=jnp.zeros((), jnp.int32),
        q_lock=jnp.asarray(robot.nominal_joints, dtype),
        motors_off=jnp.zeros((), bool),
        ring=jnp.zeros((window, 2), dtype),
        n_samples=jnp.zeros((), jnp.int32),
        control_triggered=jnp.zeros((), bool),
        control_time=nan,
        steady=jnp.zeros((), bool),
        pre_fall_state=pre_fall_state,
        pushed=jnp.zeros((), bool),
        contact_at_push=jnp.zeros((2,), bool),
        trigger_run=jnp.zeros((), jnp.int32),
    )


def _initial_carry(m: mjx.Model, robot, n_objects: int, config: RolloutConfig) -> _Carry:
    """One environment at the nominal pose at rest, nothing triggered."""
    dx = mjx.make_data(m)
    dx = dx.replace(qpos=jnp.asarray(robot.nominal_qpos, dx.qpos.dtype))
    pre_state = None if config.pre_fall is None else config.pre_fall.init_state(m)
    ctl = _initial_controller(robot, config.planner.collinear_window, dx.qpos.dtype, pre_state)
    mon = outcomes.init_monitor(n_objects, dx.qpos.dtype)
    latched = Latched(
        qpos=dx.qpos, qvel=dx.qvel, act=dx.act, qacc_warmstart=dx.qacc_warmstart, time=dx.time, controller=ctl, monitor=mon
    )
    nan3 = jnp.full((3,), jnp.nan, dx.qpos.dtype)
    state = RobotState(
        com_pos=nan3,
        com_vel=nan3,
        sole_centers=jnp.full((2, 2), jnp.nan, dx.qpos.dtype),
        sole_yaws=jnp.full((2,), jnp.nan, dx.qpos.dtype),
        in_contact=jnp.zeros((2,), bool),
    )
    return _Carry(dx, ctl, mon, latched, state, nan3, jnp.zeros((), bool))


def restart_data(m: mjx.Model, latched: Latched) -> mjx.Data:
    """An ``mjx.Data`` at the latched control-trigger state (one environment; vmap outside).

    A fresh ``make_data`` with the latched ``qpos``, ``qvel``, ``act``,
    ``qacc_warmstart`` and ``time``; every derived field is recomputed by the
    next step's position and velocity stages. Controllers take the locked
    joint angles and the motors-off flag from ``latched.controller``.
    """
    dx = mjx.make_data(m)
    return dx.replace(
        qpos=latched.qpos.astype(dx.qpos.dtype),
        qvel=latched.qvel.astype(dx.qvel.dtype),
        act=latched.act.astype(dx.act.dtype),
        qacc_warmstart=latched.qacc_warmstart.astype(dx.qacc_warmstart.dtype),
        time=jnp.asarray(latched.time, dx.time.dtype),
    )


def _broadcast_objects(objects, batch: int) -> jax.Array:
    objects = jnp.asarray(objects, jnp.float32)
    if objects.ndim == 2:
        objects = jnp.broadcast_to(objects, (batch,) + objects.shape)
    if objects.ndim != 3 or objects.shape[0] != batch or objects.shape[2] != 4:
        raise ValueError(f"objects must be (N, 4) or (B, N, 4) with B = {batch}, got {tuple(objects.shape)}")
    return objects


def _batch_size(pushes: Push) -> int:
    return int(jnp.shape(pushes.force)[0])


def _initial_batch(m: mjx.Model, robot, batch: int, n_objects: int, config: RolloutConfig) -> _Carry:
    return _broadcast_jit(_initial_carry_jit(m, robot, n_objects, config), batch)


_initial_carry_jit = jax.jit(_initial_carry, static_argnames=("robot", "n_objects"))


@functools.partial(jax.jit, static_argnums=1)
def _broadcast_jit(tree, batch: int):
    """Every leaf of ``tree`` broadcast to a leading ``batch`` axis, in one program: leaf by leaf, each of the
    carry's ~80 leaves was an eager program of its own, compiled again in every process."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), tree)


# The pass's outcomes in one program (op by op under vmap, a few dozen eager programs per process).
_finish_outcomes_jit = jax.jit(jax.vmap(outcomes.finish_outcome))


def _result(final: _Carry, path, config: RolloutConfig, steps_run) -> Pass1Result:
    ctl = final.ctl
    outcome = _finish_outcomes_jit(final.mon, final.com_at_control, ctl.control_triggered, ctl.fall_triggered)
    return Pass1Result(
        fall_triggered=ctl.fall_triggered,
        fall_time=ctl.fall_time,
        control_triggered=ctl.control_triggered,
        control_time=ctl.control_time,
        steady=ctl.steady,
        latched=final.latched,
        planner_state=final.robot_state,
        com_at_control=final.com_at_control,
        outcome=outcome,
        final_qpos=final.dx.qpos,
        final_time=final.dx.time,
        com_path=None if path is None else path.get("com"),
        qpos_path=recorded_qpos(path, config),
        steps_run=jnp.full(final.done.shape, steps_run, jnp.int32),
        contact_at_push=ctl.contact_at_push,
    )


# --------------------------------------------------------------------------
# Public entry points


def placed_like_model(tree, m: mjx.Model):
    """``tree``'s leaves as JAX arrays, the uncommitted ones committed to the model's device when that is one.

    ``mjx.put_model`` commits the model to a device, so a pass's results are committed arrays, while
    arrays made on the host (``jnp.asarray`` of NumPy) are not. A jitted pass compiles a separate
    program for each, whose persistent-cache key differs too: pass 2 from pass 1's results and pass 2
    from the same results round-tripped through NumPy compiled twice. Placing the host's arrays where
    the model is gives both one program. Sharded models and leaves are left as they are.
    """
    tree = jax.tree.map(jnp.asarray, tree)
    device = engine.model_device(m)
    if device is None:
        return tree
    return jax.tree.map(lambda x: x if x.committed else jax.device_put(x, device), tree)


def pass1(m: mjx.Model, robot, pushes: Push, objects, config: RolloutConfig, tables: Optional[GeomTables] = None) -> Pass1Result:
    """Pass 1 (the no-controller baseline) of a batch of pushes in MJX.

    Args:
      m: ``mjx.put_model(robot.mj_model)``.
      robot: the RobotModel (static: its arrays are compiled in).
      pushes: a batched :class:`mjxfall.kernels.push.Push`, fields (B,):
        direction rad, force N, duration s, height m (NaN: trunk CoM).
      objects: (N, 4) or (B, N, 4) ``[x, y, r, height]`` rows, world frame,
        m; r <= 0 rows are padding.
      config: the RolloutConfig (``make_rollout_config``).
      tables: the robot's GeomTables (default ``outcomes.geom_tables(robot)``).

    Returns:
      Pass1Result with a leading batch axis B. One compiled program per
      (robot, B, N, static config); the run is a single jitted scan.
    """
    program_memory.release_if_crowded()
    tables = outcomes.geom_tables(robot) if tables is None else tables
    batch = _batch_size(pushes)
    objects = _broadcast_objects(objects, batch)
    carry = _initial_batch(m, robot, batch, int(objects.shape[1]), config)
    if config.pre_fall is not None and config.pre_fall.variants and pushes.pre_fall_variant is not None:
        states = jax.vmap(lambda v: config.pre_fall.init_state(m, v))(jnp.asarray(pushes.pre_fall_variant))
        carry = carry.replace(ctl=carry.ctl.replace(pre_fall_state=states))
    pushes, objects, carry = placed_like_model((pushes, objects, carry), m)
    warp = engine.engine_for(config.impl, robot, refill_slots(config, batch), m)
    final, path, steps_run = _run_jit(m, pushes, objects, carry, robot=robot, tables=tables, config=config, warp=warp)
    return _result(final, path, config, steps_run)


def _carry_from_latched(m: mjx.Model, p1: Pass1Result) -> _Carry:
    lat = p1.latched
    dx = jax.vmap(lambda l: restart_data(m, l))(lat)
    # Environments that never reached the control trigger do not run (done).
    return _Carry(
        dx=dx,
        ctl=lat.controller,
        mon=lat.monitor,
        latched=lat,
        robot_state=p1.planner_state,
        com_at_control=p1.com_at_control,
        done=~p1.control_triggered,
    )


_carry_from_latched_jit = jax.jit(_carry_from_latched)


def pass2_no_action(
    m: mjx.Model, robot, pushes: Push, objects, p1: Pass1Result, config: RolloutConfig, tables: Optional[GeomTables] = None
) -> Outcome:
    """Pass 2 with the No Action strategy: from the latched state, joints locked, to touchdown.

    Restarts every environment at its latched control-trigger state
    (:func:`restart_data`) with pass 1's controller state (joints locked at
    the fall trigger's angles, motors off past the inclination limit) and
    monitor (hits so far), and runs the same compiled scan as pass 1 until
    rest or the cap. Environments
    without a control trigger keep pass 1's outcome.

    Args: as :func:`pass1`, plus ``p1``, the pass-1 result of the same
    pushes, objects and config.

    Returns:
      the Outcome (batched), which equals pass 1's up to float32 round-off.
    """
    tables = outcomes.geom_tables(robot) if tables is None else tables
    batch = _batch_size(pushes)
    objects = _broadcast_objects(objects, batch)
    carry = _carry_from_latched_jit(m, placed_like_model(p1, m))
    pushes, objects = placed_like_model((pushes, objects), m)
    warp = engine.engine_for(config.impl, robot, refill_slots(config, batch), m)
    final, _, steps_run = _run_jit(m, pushes, objects, carry, robot=robot, tables=tables, config=config, warp=warp)
    res = _result(final, None, config, steps_run)
    keep = p1.control_triggered
    return jax.tree.map(
        lambda new, old: jnp.where(keep.reshape(keep.shape + (1,) * (new.ndim - 1)), new, old), res.outcome, p1.outcome
    )
