"""The MJX validation tier, pass 2 and the whole tier (DESIGN 2, 3.6, 3.9).

``pass2`` restarts every environment at its latched control-trigger state
(``rollout.Latched``, rebuilt with ``rollout.restart_data``) and executes a
plan in one jitted ``lax.scan`` of MJX steps vmapped over environments:

1. **Execution**: ``mjxfall.sim.execution``. ``init_execution`` once, from the
   kinematics of the latched state (``mjx.fwd_position``) and the latched
   joint angles ``latched.controller.q_lock``; then ``execution_targets`` once
   per MJX step, with ``t = k * dt`` since the control trigger, on the data the
   controller sees in ``rollout.controlled_step`` (current kinematics, so
   ``after_step=False``). The targets ``(q_target, qd_target)`` feed the same
   joint PD as pass 1, clipped to the torque limits. No Action keeps the
   locked targets bit for bit, so it reproduces pass 1.
2. **Inertia shaping hook** (DESIGN 3.6 step 4, 3.7): the static argument
   ``inertia_shaping`` of :func:`pass2` / :func:`validate` is a function
   ``(mjx_data, execution_state, t_since_control, desired_direction) ->
   extra_qd (n,)`` rad/s, called every step and passed as
   ``execution_targets(..., extra_qd=...)``. ``None`` (the default) is zero:
   no shaping yet. ``desired_direction`` is ``Plan.desired_direction``
   (NaN for a hand-built ExecutionPlan).

   **Context hooks.** A hook with a true attribute ``uses_context`` (such as
   :class:`mjxfall.sim.shaping.InertiaShaper`) is called instead as
   ``hook(mjx_model, mjx_data, execution_state, t_since_control,
   desired_direction, context, hook_state, qd_placement, dt) -> (extra_qd,
   hook_state)``, with ``hook.init_state(context)`` at the start, the
   per-environment ``context`` (a ``ShapingContext``: safe regions about the
   control-trigger CoM, the plan's partial-shaping flag, the variant's
   switches; built by :func:`shaping_contexts` unless given) and this step's
   foot placement velocity ``qd_placement`` (``execution.placement_velocity``,
   then ``execution.integrate_targets``: the same as ``execution_targets``).
   The final hook state is ``Pass2Result.shaping``.
3. **Motors off** (latches; starts from ``latched.controller.motors_off``):
   zero torques once the trunk inclination exceeds
   ``RolloutConfig.max_inclination``.
4. **Monitor**: object hits and touchdown every step, continuing from
   ``latched.monitor``; frozen at touchdown + margin, at the horizon's end
   (absolute time, as pass 1) or on divergence, exactly as pass 1. The
   Outcome is ``outcomes.finish_outcome`` as pass 1's.

Environments without a control trigger are not simulated (done from the
start) and keep pass 1's outcome.

``validate`` = pass 1; ``plan_fall`` on every latched planner state in one
``jax.vmap``-ed, jitted call (objects in the world frame, which is the
planner's ground frame; ``steady`` from pass 1); pass 2 of the chosen plans;
the flags of DESIGN 3.9.

**Controller variants** (the ablation of the paper's Figure 10):
``validate(..., controller=...)`` with one of :data:`CONTROLLER_VARIANTS`:

* ``"none"``: no controller; pass 1's No Action baseline is the outcome
  (pass 2 is not run; ``prediction_error`` is the No Action candidate's).
* ``"placement"``: foot placement only (pass 2 without shaping).
* ``"partial"``: foot placement plus partial inertia shaping while the lift
  or step executes, when the plan asks for it (for No Action: whole-body
  shaping towards the plan's desired direction).
* ``"all"``: ``"partial"`` plus whole-body shaping once the strategy is done
  and the monitored fall direction is unsafe.

``controller=None`` (the default) keeps the older behaviour: the
``inertia_shaping`` hook given (None: ``"placement"``). ``"partial"`` and
``"all"`` share one compiled pass 2 (the switches are traced).
:func:`validate_variants` runs pass 1 and the planner once and pass 2 for
every variant, on the same pushes, and returns ``{variant: Validation}``.

``rollout.py`` is not changed: besides its public functions this module
uses its private helpers ``_broadcast_objects``, ``_batch_size``,
``_keep_state`` and ``_select`` (imported, not copied).
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence, Union

import jax
import jax.numpy as jnp
from mujoco import mjx

from mjxfall import _struct
from mjxfall.kernels.angles import wrap_angle
from mjxfall.kernels.planner import Plan, PlannerConfig, plan_fall
from mjxfall.kernels.push import Push
from mjxfall.kernels.robot_params import RobotParams
from mjxfall.sim import execution as ex
from mjxfall.sim import mjx_state, outcomes, rollout
from mjxfall.sim import shaping as sh
from mjxfall.sim.outcomes import GeomTables, Monitor, Outcome
from mjxfall.sim.pd import joint_pd_torques, torques_to_ctrl
from mjxfall.sim.rollout import Pass1Result, RolloutConfig

#: Signature of the inertia shaping hook: (mjx_data, ExecutionState, t since control s, desired direction rad) -> extra_qd (n,) rad/s.
InertiaShaping = Callable[[mjx.Data, ex.ExecutionState, jax.Array, jax.Array], jax.Array]

#: The controller variants of ``validate(..., controller=...)``, in ablation order.
CONTROLLER_VARIANTS = ("none", "placement", "partial", "all")


def check_controller_variant(controller: str, field: str = "controller") -> str:
    """``controller`` if it names a variant of :data:`CONTROLLER_VARIANTS`, else a one-line ValueError naming ``field``."""
    if not isinstance(controller, str) or controller not in CONTROLLER_VARIANTS:
        raise ValueError(f"{field}: {controller!r} is not one of {', '.join(CONTROLLER_VARIANTS)}")
    return controller


def _uses_context(hook) -> bool:
    return bool(getattr(hook, "uses_context", False))


@_struct.dataclass
class Pass2Result:
    """Pass 2 (the controller) of a batch; every field has a leading batch axis B.

    Attributes:
      outcome: the controller's Outcome (pass 1's where no control trigger).
      executed: bool, pass 2 ran (the control trigger fired).
      plan: the ExecutionPlan executed.
      motors_off: bool, the motors were off at the end.
      motors_off_time: s when they went off (NaN if never; the latched time
        if they were already off at the control trigger).
      max_ctrl_after_off: max |ctrl| over the steps with the motors off
        (0 if never off); must be exactly 0.
      swing_max_height: m, highest centre of the moving sole above the floor
        from the control trigger to the end of execution (``t_end``) (the
        right sole for No Action; NaN where not executed).
      landing_pos: (B, 3) world position of the moving sole centre at
        ``t_end`` after the control trigger (landing for a step, the top of
        a lift), m; NaN if the run was frozen before.
      stance_drift: m, x-y drift of the other sole from the start to ``t_end``.
      done_executing: bool, execution reached ``t_end`` while simulated.
      final_qpos: (B, nq), final_time: (B,) s.
      shaping: the context hook's final state (``shaping.ShapingState`` for an
        ``InertiaShaper``), None for plain hooks and no shaping.
    """

    outcome: Outcome
    executed: jax.Array
    plan: ex.ExecutionPlan
    motors_off: jax.Array
    motors_off_time: jax.Array
    max_ctrl_after_off: jax.Array
    swing_max_height: jax.Array
    landing_pos: jax.Array
    stance_drift: jax.Array
    done_executing: jax.Array
    final_qpos: jax.Array
    final_time: jax.Array
    shaping: Optional[object] = None


@_struct.dataclass
class Validation:
    """The validation tier of a batch (leading axis B).

    Attributes:
      baseline: pass 1's (No Action, no controller) Outcome.
      controller: pass 2's Outcome (the plan executed).
      plan: the planner's Plan (meaningless where ``control_triggered`` is
        False; the flags below mask it).
      control_triggered: bool, from pass 1.
      rescued: the baseline hit an object, the controller hit none and did
        not diverge: a safe fall, or a fall the step caught (no fall). DESIGN
        3.9 says "controller safe"; a caught fall is no less a rescue.
      harmed: the baseline hit nothing (a safe fall or no fall), the
        controller hit an object.
      unavoidable: the planner found no safe fall region (control trigger only).
      prediction_error: wrap(plan.predicted_direction -
        controller.actual_direction) rad, NaN unless both exist.
      pass1, pass2: the full results.
    """

    baseline: Outcome
    controller: Outcome
    plan: Plan
    control_triggered: jax.Array
    rescued: jax.Array
    harmed: jax.Array
    unavoidable: jax.Array
    prediction_error: jax.Array
    pass1: Pass1Result
    pass2: Pass2Result


@_struct.dataclass
class _Carry2:
    dx: mjx.Data
    motors_off: jax.Array
    motors_off_time: jax.Array
    es: ex.ExecutionState
    mon: Monitor
    done: jax.Array
    max_ctrl_off: jax.Array
    swing_max: jax.Array
    landing: jax.Array
    drift: jax.Array
    reached_end: jax.Array
    hs: Optional[object] = None


def _env_pass2(m, push: Push, objects, latched, eplan: ex.ExecutionPlan, desired, com_at_control, start_done,
               robot, tables: GeomTables, config: RolloutConfig, inertia_shaping, ctx=None):
    """Pass 2 of one environment from its latched state; returns the final carry."""
    dt = float(robot.mj_model.opt.timestep)
    t_end_run = config.n_steps * dt
    floor_z = float(robot.floor_z)
    objects = jnp.asarray(objects, jnp.float32)
    dx = rollout.restart_data(m, latched)
    dtype = dx.qpos.dtype
    t0 = jnp.asarray(latched.time, dtype)
    d_start = mjx.fwd_position(m, dx)
    es = ex.init_execution(robot, d_start, eplan, latched.controller.q_lock)
    nan = jnp.full((), jnp.nan, dtype)
    motors_off0 = latched.controller.motors_off
    carry = _Carry2(
        dx=dx,
        motors_off=motors_off0,
        motors_off_time=jnp.where(motors_off0, t0, nan),
        es=es,
        mon=latched.monitor,
        done=start_done,
        max_ctrl_off=jnp.zeros((), dtype),
        swing_max=jnp.full((), -jnp.inf, dtype),
        landing=jnp.full((3,), jnp.nan, dtype),
        drift=nan,
        reached_end=jnp.zeros((), bool),
        hs=inertia_shaping.init_state(ctx, dtype) if _uses_context(inertia_shaping) else None,
    )
    kp, kd = jnp.asarray(robot.kp, dtype), jnp.asarray(robot.kd, dtype)
    tau_lim = jnp.asarray(robot.torque_limit, dtype)
    scale = jnp.asarray(robot.actuator_scale, dtype)

    def body(c: _Carry2, k):
        dx0 = c.dx
        t = dx0.time
        t_exec = k.astype(dtype) * dt  # = t - t0 while active (frozen envs are masked)

        def control(dk):
            hs_new = c.hs
            if _uses_context(inertia_shaping):
                qd_fp = ex.placement_velocity(robot, m, dk, c.es, t_exec, after_step=False)
                extra, hs_new = inertia_shaping(m, dk, c.es, t_exec, desired, ctx, c.hs, qd_fp, dt)
                q_t, qd_t, es_new = ex.integrate_targets(robot, c.es, qd_fp, extra, dt)
            else:
                if inertia_shaping is None:
                    extra = None  # no shaping
                else:
                    extra = inertia_shaping(dk, c.es, t_exec, desired)
                q_t, qd_t, es_new, _ = ex.execution_targets(
                    robot, m, dk, eplan, c.es, t_exec, extra_qd=extra, dt=dt, after_step=False
                )
            incl = mjx_state.trunk_inclination(dk, robot)
            off = c.motors_off | (incl > config.max_inclination)
            q = dk.qpos[robot.qpos_adr]
            qd = dk.qvel[robot.dof_adr]
            tau = joint_pd_torques(q, qd, q_t, qd_t, kp, kd, tau_lim)
            tau = jnp.where(off, 0.0, tau)
            ctrl = torques_to_ctrl(tau, robot.actuator_ids, scale, robot.mj_model.nu)
            return ctrl, rollout.push_wrench(dk, robot, push, floor_z, dt), (es_new, off, ctrl, dk, hs_new)

        dx1, (es_new, off, ctrl, dk, hs_new) = rollout.controlled_step(m, dx0, control)
        active = ~c.done

        com = mjx_state.com_position(dk, robot)
        low_com = com[2] - floor_z < robot.touchdown_height
        on_floor = outcomes.non_foot_on_floor(dk.geom_xpos, dk.geom_xmat, tables, floor_z, config.floor_tol)
        hits = outcomes.object_hits(dk.geom_xpos, dk.geom_xmat, objects, tables, floor_z)
        mon = outcomes.update_monitor(c.mon, t, com, low_com | on_floor, hits, active)

        # Execution records (of the state the controller saw, time t = t0 + t_exec).
        centres, _ = mjx_state.sole_frames(dk, robot)
        swing_c = centres[c.es.swing]
        stance_c = centres[1 - c.es.swing]
        in_exec = active & (t_exec <= c.es.t_end + 0.5 * dt)
        swing_max = jnp.where(in_exec, jnp.maximum(c.swing_max, swing_c[2] - floor_z), c.swing_max)
        at_end = active & (jnp.abs(t_exec - c.es.t_end) < 0.5 * dt)
        landing = jnp.where(at_end, swing_c, c.landing)
        drift = jnp.where(at_end, jnp.linalg.norm(stance_c[:2] - c.es.stance_start[:2]), c.drift)
        reached_end = c.reached_end | at_end

        off_now = active & off & ~c.motors_off
        motors_off = jnp.where(active, off, c.motors_off)
        motors_off_time = jnp.where(off_now, t, c.motors_off_time)
        max_ctrl_off = jnp.where(active & off, jnp.maximum(c.max_ctrl_off, jnp.max(jnp.abs(ctrl))), c.max_ctrl_off)

        finite = jnp.all(jnp.isfinite(dx1.qpos)) & jnp.all(jnp.isfinite(dx1.qvel))
        bounded = jnp.all(jnp.abs(jnp.where(jnp.isfinite(dx1.qvel), dx1.qvel, 0.0)) <= config.max_speed)
        diverged_now = active & ~(finite & bounded)
        mon = mon.replace(diverged=mon.diverged | diverged_now)
        advance = active & ~diverged_now
        dx_next = rollout._keep_state(advance, dx1, dx0)
        es = rollout._select(active, es_new, c.es)
        hs = None if c.hs is None else rollout._select(active, hs_new, c.hs)

        finished = (mon.touched & (t >= mon.touchdown_time + config.touchdown_margin - 0.5 * dt)) | (
            t + dt >= t_end_run - 0.5 * dt
        )
        done = c.done | diverged_now | (active & finished)
        return _Carry2(dx_next, motors_off, motors_off_time, es, mon, done, max_ctrl_off, swing_max, landing,
                       drift, reached_end, hs), None

    final, _ = jax.lax.scan(body, carry, jnp.arange(config.n_steps))
    outcome = outcomes.finish_outcome(final.mon, com_at_control, ~start_done, config.horizon)
    return final, outcome



#: How many times pass 2 has been traced (each trace is a compile); for tests.
TRACE_COUNT = 0


def _pass2_run(m, pushes, objects, latched, eplans, desired, com_at_control, start_done, robot, tables, config,
               inertia_shaping, ctx=None):
    global TRACE_COUNT
    TRACE_COUNT += 1  # runs at trace time only
    def one(push, objs, lat, ep, des, com, sd, cx):
        return _env_pass2(m, push, objs, lat, ep, des, com, sd, robot, tables, config, inertia_shaping, cx)

    return jax.vmap(one)(pushes, objects, latched, eplans, desired, com_at_control, start_done, ctx)


_pass2_jit = jax.jit(_pass2_run, static_argnames=("robot", "tables", "inertia_shaping"))


def _strong(tree):
    """The same arrays without weak types, so that results fresh from a jit and arrays
    round-tripped through NumPy hit the same compiled program."""
    return jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.asarray(x).dtype), tree)


def execution_plans(plans: Plan, robot, lift_height=ex.DEFAULT_LIFT_HEIGHT) -> ex.ExecutionPlan:
    """Batched ``execution_plan_from`` (the step target is already world x-y)."""
    return jax.vmap(lambda p: ex.execution_plan_from(p, robot, lift_height))(plans)


def pass2(
    mjx_model: mjx.Model,
    robot,
    pushes: Push,
    objects,
    p1: Pass1Result,
    plans: Union[Plan, ex.ExecutionPlan],
    config: RolloutConfig,
    tables: Optional[GeomTables] = None,
    inertia_shaping: Optional[InertiaShaping] = None,
    desired_direction=None,
    shaping_context: Optional[sh.ShapingContext] = None,
    robot_params: Optional[RobotParams] = None,
    enable_partial=True,
    enable_whole=True,
) -> Pass2Result:
    """Pass 2 of a batch: execute the plans from the latched control-trigger states.

    Args:
      mjx_model, robot, pushes, objects, config: as ``rollout.pass1`` (the
        same ones as for ``p1``).
      p1: the pass-1 result.
      plans: a batched planner ``Plan`` (converted with
        ``execution_plan_from``) or a batched ``ExecutionPlan`` (hand-built).
      tables: GeomTables (default ``outcomes.geom_tables(robot)``).
      inertia_shaping: the shaping hook (module docstring), static; None = zero.
      desired_direction: (B,) rad for the hook; default
        ``plans.desired_direction`` for a Plan, NaN otherwise.
      shaping_context: batched ``ShapingContext`` for a context hook
        (module docstring); default :func:`shaping_contexts` from the
        objects, ``p1.com_at_control``, the plan's ``partial_shaping``
        (for an ExecutionPlan: a finite ``desired_direction``) and the
        switches below. Ignored for plain hooks.
      robot_params: RobotParams for the default context's safe regions
        (default ``robot.planner_params()``); the reach factor is
        ``config.planner.reach_factor``.
      enable_partial, enable_whole: bool or (B,) switches of the default
        context (traced: every setting shares one compiled program).

    Returns:
      Pass2Result (batch axis B). Compiled once per (robot, B, N, static
      config, hook); a Plan and an ExecutionPlan share the compiled program.
    """
    tables = outcomes.geom_tables(robot) if tables is None else tables
    batch = rollout._batch_size(pushes)
    objects = rollout._broadcast_objects(objects, batch)
    if isinstance(plans, Plan):
        eplans = execution_plans(plans, robot)
        desired = plans.desired_direction if desired_direction is None else desired_direction
    else:
        eplans = plans
        desired = jnp.full((batch,), jnp.nan, jnp.float32) if desired_direction is None else desired_direction
    eplans = jax.tree.map(lambda x: jnp.asarray(x), eplans)
    eplans = eplans.replace(
        strategy=eplans.strategy.astype(jnp.int32),
        step_target=eplans.step_target.astype(jnp.float32),
        step_duration=eplans.step_duration.astype(jnp.float32),
        lift_time=eplans.lift_time.astype(jnp.float32),
        landing_time=eplans.landing_time.astype(jnp.float32),
        lift_height=eplans.lift_height.astype(jnp.float32),
    )
    desired = jnp.asarray(desired, jnp.float32)
    executed = jnp.asarray(p1.control_triggered, bool)
    ctx = None
    if _uses_context(inertia_shaping):
        if shaping_context is None:
            partial = plans.partial_shaping if isinstance(plans, Plan) else jnp.isfinite(desired)
            rp = robot.planner_params() if robot_params is None else robot_params
            shaping_context = shaping_contexts(objects, p1.com_at_control, partial, rp, config.planner.reach_factor,
                                               enable_partial, enable_whole)
        ctx = _strong(shaping_context)
    args = _strong((pushes, objects, p1.latched, eplans, desired, jnp.asarray(p1.com_at_control), ~executed))
    final, outcome = _pass2_jit(
        mjx_model, *args, robot=robot, tables=tables, config=config, inertia_shaping=inertia_shaping, ctx=ctx
    )
    keep = executed
    outcome = jax.tree.map(
        lambda new, old: jnp.where(keep.reshape(keep.shape + (1,) * (new.ndim - 1)), new, old), outcome, p1.outcome
    )
    return Pass2Result(
        outcome=outcome,
        executed=executed,
        plan=eplans,
        motors_off=final.motors_off,
        motors_off_time=final.motors_off_time,
        max_ctrl_after_off=final.max_ctrl_off,
        swing_max_height=jnp.where(executed, final.swing_max, jnp.nan),
        landing_pos=final.landing,
        stance_drift=final.drift,
        done_executing=final.reached_end,
        final_qpos=final.dx.qpos,
        final_time=final.dx.time,
        shaping=final.hs,
    )


def shaping_contexts(objects, com_at_control, partial, robot_params: RobotParams, reach_factor, enable_partial=True,
                     enable_whole=True) -> sh.ShapingContext:
    """Batched ``shaping.make_shaping_context``: the safe regions of every env, once.

    Args:
      objects: (B, N, 4) world rows. com_at_control: (B, 3) m.
      partial: (B,) bool, the plans' partial-shaping flags.
      robot_params: RobotParams. reach_factor: the planner's.
      enable_partial, enable_whole: bool or (B,) bool.
    """
    batch = jnp.asarray(com_at_control).shape[0]
    on_p = jnp.broadcast_to(jnp.asarray(enable_partial, bool), (batch,))
    on_w = jnp.broadcast_to(jnp.asarray(enable_whole, bool), (batch,))
    return _contexts_jit(jnp.asarray(objects, jnp.float32), jnp.asarray(com_at_control, jnp.float32),
                         jnp.asarray(partial, bool), robot_params, jnp.asarray(reach_factor, jnp.float32), on_p, on_w)


@jax.jit
def _contexts_jit(objects, com, partial, robot_params, reach, on_p, on_w):
    return jax.vmap(sh.make_shaping_context, in_axes=(0, 0, 0, None, None, 0, 0))(
        objects, com, partial, robot_params, reach, on_p, on_w
    )


def _plan_batch(states, objects, steady, robot_params, planner_config):
    return jax.vmap(plan_fall, in_axes=(0, 0, 0, None, None))(states, objects, steady, robot_params, planner_config)


_plan_batch_jit = jax.jit(_plan_batch)


def plan_batch(p1: Pass1Result, objects, robot_params: RobotParams, planner_config: PlannerConfig) -> Plan:
    """``plan_fall`` on every latched planner state, one vmapped, jitted call.

    Objects (B, N, 4) world ``[x, y, r, height]`` become the planner's
    (B, N, 3) ``[x, y, r]`` (the world frame is its ground frame); rows that
    are padding for the outcome test (r <= 0 or height <= 0) get r = 0.
    Environments without a control trigger carry a NaN planner state; their
    plans are meaningless and callers mask them with ``p1.control_triggered``.
    """
    objects = jnp.asarray(objects, jnp.float32)
    rows = objects[..., :3]
    rows = rows.at[..., 2].set(jnp.where(outcomes.valid_objects(objects.reshape(-1, 4)).reshape(objects.shape[:-1]),
                                         rows[..., 2], 0.0))
    return _plan_batch_jit(p1.planner_state, rows, jnp.asarray(p1.steady, bool), robot_params, planner_config)


def validate(
    mjx_model: mjx.Model,
    robot,
    pushes: Push,
    objects,
    rollout_config: RolloutConfig,
    planner_config: PlannerConfig,
    robot_params: RobotParams,
    tables: Optional[GeomTables] = None,
    inertia_shaping: Optional[InertiaShaping] = None,
    controller: Optional[str] = None,
    shaper: Optional[sh.InertiaShaper] = None,
) -> Validation:
    """The validation tier of a batch: pass 1, the planner on the latched states, pass 2.

    Args:
      mjx_model: ``mjx.put_model(robot.mj_model)``. robot: RobotModel.
      pushes: batched Push (B,). objects: (N, 4) or (B, N, 4) world rows.
      rollout_config: RolloutConfig (its ``planner`` gives the trigger
        settings of pass 1). planner_config: the PlannerConfig of
        ``plan_fall``. robot_params: ``robot.planner_params()``.
      tables: GeomTables. inertia_shaping: the pass-2 hook (None: zero);
        only with ``controller=None``.
      controller: None (the hook given, the older interface) or one of
        :data:`CONTROLLER_VARIANTS` (module docstring): ``"none"``,
        ``"placement"``, ``"partial"``, ``"all"``.
      shaper: the ``InertiaShaper`` of ``"partial"`` / ``"all"`` (default
        ``InertiaShaper(robot)``).

    Returns:
      Validation (batch axis B).
    """
    if controller is not None:
        check_controller_variant(controller)
        if inertia_shaping is not None:
            raise ValueError("inertia_shaping: give either a hook or a controller variant, not both")
        return validate_variants(mjx_model, robot, pushes, objects, rollout_config, planner_config, robot_params,
                                 tables, variants=(controller,), shaper=shaper)[controller]
    tables = outcomes.geom_tables(robot) if tables is None else tables
    batch = rollout._batch_size(pushes)
    objects = rollout._broadcast_objects(objects, batch)
    p1 = rollout.pass1(mjx_model, robot, pushes, objects, rollout_config, tables)
    plans = plan_batch(p1, objects, robot_params, planner_config)
    p2 = pass2(mjx_model, robot, pushes, objects, p1, plans, rollout_config, tables, inertia_shaping)
    return _flags(p1, p2, plans)


def validate_variants(
    mjx_model: mjx.Model,
    robot,
    pushes: Push,
    objects,
    rollout_config: RolloutConfig,
    planner_config: PlannerConfig,
    robot_params: RobotParams,
    tables: Optional[GeomTables] = None,
    variants: Sequence[str] = CONTROLLER_VARIANTS,
    shaper: Optional[sh.InertiaShaper] = None,
) -> dict[str, Validation]:
    """Every controller variant on the same pushes: ``{variant: Validation}``.

    Pass 1 and the planner run once; pass 2 once per variant other than
    ``"none"`` (``"partial"`` and ``"all"`` share one compiled program).
    The variant names are the strings of :data:`CONTROLLER_VARIANTS`, ready
    to go into a ``controller_variant`` column.

    Args:
      as :func:`validate`; variants: names (validated; duplicates dropped,
      order kept); shaper: the ``InertiaShaper`` (default
      ``InertiaShaper(robot)``).

    Returns:
      dict in the order of ``variants``.
    """
    names = list(dict.fromkeys(check_controller_variant(v, "variants") for v in variants))
    tables = outcomes.geom_tables(robot) if tables is None else tables
    batch = rollout._batch_size(pushes)
    objects = rollout._broadcast_objects(objects, batch)
    p1 = rollout.pass1(mjx_model, robot, pushes, objects, rollout_config, tables)
    plans = plan_batch(p1, objects, robot_params, planner_config)
    shaper = sh.InertiaShaper(robot) if shaper is None else shaper
    out: dict[str, Validation] = {}
    for name in names:
        if name == "none":
            out[name] = _flags_none(p1, plans, robot)
            continue
        if name == "placement":
            p2 = pass2(mjx_model, robot, pushes, objects, p1, plans, rollout_config, tables)
        else:
            p2 = pass2(mjx_model, robot, pushes, objects, p1, plans, rollout_config, tables, inertia_shaping=shaper,
                       robot_params=robot_params, enable_partial=True, enable_whole=(name == "all"))
        out[name] = _flags(p1, p2, plans)
    return out


def _flags_none(p1: Pass1Result, plans: Plan, robot) -> Validation:
    """The Validation of the no-controller variant: pass 1's outcome for both sides."""
    trig = jnp.asarray(p1.control_triggered, bool)
    base = p1.outcome
    eplans = execution_plans(plans, robot)
    batch = trig.shape[0]
    nan = jnp.full((batch,), jnp.nan, jnp.float32)
    p2 = Pass2Result(
        outcome=base,
        executed=jnp.zeros((batch,), bool),
        plan=eplans,
        motors_off=jnp.zeros((batch,), bool),
        motors_off_time=nan,
        max_ctrl_after_off=jnp.zeros((batch,), jnp.float32),
        swing_max_height=nan,
        landing_pos=jnp.full((batch, 3), jnp.nan, jnp.float32),
        stance_drift=nan,
        done_executing=jnp.zeros((batch,), bool),
        final_qpos=p1.final_qpos,
        final_time=p1.final_time,
    )
    unavoidable = trig & plans.unavoidable
    ctrl = outcomes.mark_unavoidable(base, unavoidable)
    pred = jnp.where(trig, plans.candidates.direction[:, 0], jnp.nan)  # the No Action candidate
    err = wrap_angle(pred - ctrl.actual_direction)
    err = jnp.where(jnp.isfinite(pred) & jnp.isfinite(ctrl.actual_direction), err, jnp.nan)
    false = jnp.zeros((batch,), bool)
    return Validation(
        baseline=base,
        controller=ctrl,
        plan=plans,
        control_triggered=trig,
        rescued=false,
        harmed=false,
        unavoidable=unavoidable,
        prediction_error=err,
        pass1=p1,
        pass2=p2,
    )


def _flags(p1: Pass1Result, p2: Pass2Result, plans: Plan) -> Validation:
    trig = jnp.asarray(p1.control_triggered, bool)
    base, ctrl = p1.outcome, p2.outcome
    unavoidable = trig & plans.unavoidable
    ctrl = outcomes.mark_unavoidable(ctrl, unavoidable)
    pred = jnp.where(trig, plans.predicted_direction, jnp.nan)
    err = wrap_angle(pred - ctrl.actual_direction)
    err = jnp.where(jnp.isfinite(pred) & jnp.isfinite(ctrl.actual_direction), err, jnp.nan)
    return Validation(
        baseline=base,
        controller=ctrl,
        plan=plans,
        control_triggered=trig,
        rescued=base.hit & outcomes.harmless(ctrl),
        harmed=outcomes.harmless(base) & ctrl.hit,
        unavoidable=unavoidable,
        prediction_error=err,
        pass1=p1,
        pass2=p2,
    )


__all__ = [
    "CONTROLLER_VARIANTS",
    "InertiaShaping",
    "Pass2Result",
    "Validation",
    "check_controller_variant",
    "execution_plans",
    "pass2",
    "plan_batch",
    "shaping_contexts",
    "validate",
    "validate_variants",
]
