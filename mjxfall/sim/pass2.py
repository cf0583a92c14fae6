"""MJX pass 2: the plan executed from the latched control-trigger state (DESIGN 2, 3.6-3.9).

``pass2`` restarts every environment at its latched state
(``rollout.Latched``, rebuilt with ``rollout.restart_data``) and runs the fall
controller (``mjxfall.sim.controller.control``: foot placement, optional
inertia shaping, motors off past the maximum inclination) in one jitted
scan of MJX steps vmapped over environments (``segments.run_segments``: it
stops once every environment is finished; ``segments.run_refill`` with
``config.slots``), with the monitor of
pass 1 (``outcomes.monitor_step``) continued from ``latched.monitor``: the
rollout runs on to rest or the cap, hits checked every step.

``t_exec = k * dt`` since the control trigger is the controller's clock;
the controller sees the data of ``rollout.controlled_step`` (current
kinematics). No Action keeps the locked targets bit for bit, so it
reproduces pass 1. Environments without a control trigger are not simulated
(done from the start) and keep pass 1's outcome.
"""

from __future__ import annotations

from typing import Optional, Union

import jax
import jax.numpy as jnp
from mujoco import mjx

from mjxfall import _struct
from mjxfall.kernels.planner import CONE_SAFE, Plan
from mjxfall.kernels.push import Push, push_start
from mjxfall.kernels.robot_params import RobotParams
from mjxfall.sim import controller as ctl
from mjxfall.sim import execution as ex
from mjxfall.sim import engine, executables, mjx_state, outcomes, program_memory, rollout, segments
from mjxfall.sim import shaping as sh
from mjxfall.sim.outcomes import GeomTables, Monitor, Outcome
from mjxfall.sim.rollout import Pass1Result, RolloutConfig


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
      shaping: the shaper's final ``ShapingState``, None without a shaper.
      qpos_path: (B, F, nq) ``qpos`` every ``config.record_every`` steps from
        the control trigger when ``config.record_qpos``, else None.
      steps_run: (B,) int32, MJX steps the batch simulated (the same in
        every row): until every environment was finished, rounded up to a
        segment (``segments.run_segments``), at most the cap; with refill
        (``config.slots``), the steps the slots took side by side.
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
    qpos_path: Optional[jax.Array] = None
    steps_run: Optional[jax.Array] = None


@_struct.dataclass
class _Carry:
    dx: mjx.Data
    cs: ctl.ControlState
    mon: Monitor
    done: jax.Array
    motors_off_time: jax.Array
    max_ctrl_off: jax.Array
    swing_max: jax.Array
    landing: jax.Array
    drift: jax.Array
    reached_end: jax.Array


def _env_start(m, latched, eplan: ex.ExecutionPlan, start_done, context, robot, controller: ctl.Controller) -> _Carry:
    """The pass-2 carry of one environment at its latched state (done from the start where ``start_done``)."""
    dx = rollout.restart_data(m, latched)
    dtype = dx.qpos.dtype
    t0 = jnp.asarray(latched.time, dtype)
    cs = ctl.init_control(m, robot, mjx.fwd_position(m, dx), eplan, latched.controller.q_lock,
                          latched.controller.motors_off, controller, context)
    nan = jnp.full((), jnp.nan, dtype)
    return _Carry(
        dx=dx,
        cs=cs,
        mon=latched.monitor,
        done=start_done,
        motors_off_time=jnp.where(cs.motors_off, t0, nan),
        max_ctrl_off=jnp.zeros((), dtype),
        swing_max=jnp.full((), -jnp.inf, dtype),
        landing=jnp.full((3,), jnp.nan, dtype),
        drift=nan,
        reached_end=jnp.zeros((), bool),
    )


def _env_pass2(m, push: Push, objects, c: _Carry, k, desired, context, robot, tables: GeomTables,
               config: RolloutConfig, controller: ctl.Controller, warp=None):
    """Step ``k`` (since the control trigger) of pass 2 of one environment; returns (carry, its record or None)."""
    dt = float(robot.mj_model.opt.timestep)
    floor_z = float(robot.floor_z)
    objects = jnp.asarray(objects, jnp.float32)
    dtype = c.dx.qpos.dtype
    dx0 = c.dx
    t = dx0.time
    t_exec = k.astype(dtype) * dt  # = t - t0 while active (frozen envs are masked)

    def step_control(dk):
        ctrl, cs_new = ctl.control(m, dk, c.cs, t_exec, desired, context, robot, config, controller, dt)
        return ctrl, rollout.push_wrench(dk, robot, push, floor_z, dt), (cs_new, ctrl, dk)

    dx1, (cs_new, ctrl, dk) = rollout.controlled_step(m, dx0, step_control, warp)
    active = ~c.done
    mon, advance, finished = outcomes.monitor_step(m, dk, dx1, c.mon, active, robot, tables, objects, config,
                                                   push_start(push) + push.duration)

    # Execution records (of the state the controller saw, time t = t0 + t_exec).
    es = c.cs.execution
    centres, _ = mjx_state.sole_frames(dk, robot)
    swing_c = centres[es.swing]
    stance_c = centres[1 - es.swing]
    in_exec = active & (t_exec <= es.t_end + 0.5 * dt)
    swing_max = jnp.where(in_exec, jnp.maximum(c.swing_max, swing_c[2] - floor_z), c.swing_max)
    at_end = active & (jnp.abs(t_exec - es.t_end) < 0.5 * dt)
    landing = jnp.where(at_end, swing_c, c.landing)
    drift = jnp.where(at_end, jnp.linalg.norm(stance_c[:2] - es.stance_start[:2]), c.drift)
    off = cs_new.motors_off
    off_now = active & off & ~c.cs.motors_off
    motors_off_time = jnp.where(off_now, t, c.motors_off_time)
    max_ctrl_off = jnp.where(active & off, jnp.maximum(c.max_ctrl_off, jnp.max(jnp.abs(ctrl))), c.max_ctrl_off)

    new = _Carry(
        dx=rollout._keep_state(advance, dx1, dx0),
        cs=rollout._select(active, cs_new, c.cs),
        mon=mon,
        done=c.done | finished,
        motors_off_time=motors_off_time,
        max_ctrl_off=max_ctrl_off,
        swing_max=swing_max,
        landing=landing,
        drift=drift,
        reached_end=c.reached_end | at_end,
    )
    return new, rollout._record(config, None, dx0, k)


def _pass2_run(m, pushes, objects, latched, eplans, desired, com_at_control, start_done, contexts, robot, tables,
               config, controller, warp=None):
    """Pass 2 of the batch, segment by segment until every environment is finished (``segments.run_segments``),
    or through ``rollout.refill_slots`` environments (``segments.run_refill``); ``warp``: the WarpEngine of
    those environments when ``config.impl`` is ``"warp"``.

    Returns (final carry, Outcome, recorded path or None, steps simulated).
    """
    start = jax.vmap(lambda lat, ep, sd, cx: _env_start(m, lat, ep, sd, cx, robot, controller))
    carry = start(latched, eplans, start_done, contexts)
    slots = rollout.refill_slots(config, int(start_done.shape[0]))

    def step(push, objs, des, cx, cc, k):
        return _env_pass2(m, push, objs, cc, k, des, cx, robot, tables, config, controller, warp)

    final, path, steps_run = segments.run_batch(step, carry, (pushes, objects, desired, contexts), slots=slots,
                                                n_steps=config.n_steps, segment_steps=config.segment_steps,
                                                done=lambda c: c.done)
    outcome = jax.vmap(lambda mon, com, sd: outcomes.finish_outcome(mon, com, ~sd, jnp.ones((), bool)))(
        final.mon, com_at_control, start_done)
    return final, outcome, path, steps_run


_pass2_jit = executables.Program(_pass2_run, static_argnames=("robot", "tables"))


def _strong(tree):
    """The same arrays without weak types, so that results fresh from a jit and arrays
    round-tripped through NumPy hit the same compiled program."""
    return jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.asarray(x).dtype), tree)


def execution_plans(plans: Plan, robot, lift_height=ex.DEFAULT_LIFT_HEIGHT) -> ex.ExecutionPlan:
    """Batched ``execution_plan_from`` (the step target is already world x-y)."""
    return jax.vmap(lambda p: ex.execution_plan_from(p, robot, lift_height))(plans)


def _f32_plan(eplans: ex.ExecutionPlan) -> ex.ExecutionPlan:
    eplans = jax.tree.map(jnp.asarray, eplans)
    return eplans.replace(
        strategy=eplans.strategy.astype(jnp.int32),
        step_target=eplans.step_target.astype(jnp.float32),
        step_duration=eplans.step_duration.astype(jnp.float32),
        lift_time=eplans.lift_time.astype(jnp.float32),
        landing_time=eplans.landing_time.astype(jnp.float32),
        lift_height=eplans.lift_height.astype(jnp.float32),
    )


def whole_body_allowed(predicted_score):
    """Whether whole-body shaping may start after the strategy: only where the plan's choice is not safe over its
    error cone (``planner.candidate_scores``), (B,) bool.

    A choice safe over its cone is trusted over the fall direction the
    shaper monitors later: on the ring of posts every push whole-body
    shaping harmed (6) had such a plan, and none of the 10 it helped did
    (README "Error cones in the score").
    """
    return ~(jnp.asarray(predicted_score) <= CONE_SAFE)


def shaping_contexts(objects, com_at_control, partial, robot_params: RobotParams, reach_factor,
                     whole=None) -> sh.ShapingContext:
    """Batched ``shaping.make_shaping_context``: the safe regions of every env, once.

    Args:
      objects: (B, N, 4) world rows. com_at_control: (B, 3) m.
      partial: (B,) bool, the plans' partial-shaping flags.
      robot_params: RobotParams. reach_factor: the planner's.
      whole: (B,) bool, whole-body shaping allowed (``whole_body_allowed``); None: everywhere.
    """
    partial = jnp.asarray(partial, bool)
    whole = jnp.ones(partial.shape, bool) if whole is None else jnp.asarray(whole, bool)
    return _contexts_jit(jnp.asarray(objects, jnp.float32), jnp.asarray(com_at_control, jnp.float32),
                         partial, whole, robot_params, jnp.asarray(reach_factor, jnp.float32))


@jax.jit
def _contexts_jit(objects, com, partial, whole, robot_params, reach):
    def one(o, c, p, w):
        return sh.make_shaping_context(o, c, p, robot_params, reach, enable_whole=w)

    return jax.vmap(one)(objects, com, partial, whole)


@jax.jit
def _where_executed(executed, new, old):
    """Pass 2's outcome where a plan was executed, pass 1's elsewhere, leaf by leaf in one program (op by op,
    each leaf's ``where`` was an eager program compiled again in every process)."""
    return jax.tree.map(lambda a, b: jnp.where(executed.reshape(executed.shape + (1,) * (a.ndim - 1)), a, b),
                        new, old)


def pass2(
    mjx_model: mjx.Model,
    robot,
    pushes: Push,
    objects,
    p1: Pass1Result,
    plans: Union[Plan, ex.ExecutionPlan],
    config: RolloutConfig,
    controller: Optional[ctl.Controller] = None,
    *,
    tables: Optional[GeomTables] = None,
    robot_params: Optional[RobotParams] = None,
    desired_direction=None,
    whole_body=None,
) -> Pass2Result:
    """Pass 2 of a batch: execute the plans from the latched control-trigger states.

    Args:
      mjx_model, robot, pushes, objects, config: as ``rollout.pass1`` (the
        same ones as for ``p1``).
      p1: the pass-1 result.
      plans: a batched planner ``Plan`` (converted with
        ``execution_plan_from``) or a batched ``ExecutionPlan`` (hand-built:
        no desired direction, so no partial shaping).
      controller: the Controller (default placement only).
      tables: GeomTables (default ``outcomes.geom_tables(robot)``).
      robot_params: RobotParams for the shaping contexts' safe regions
        (default ``robot.planner_params()``); the reach factor is
        ``config.planner.reach_factor``.
      desired_direction: (B,) rad, overrides the plan's desired direction.
      whole_body: (B,) bool, overrides where whole-body shaping may start
        (a Plan's own: ``whole_body_allowed`` of its predicted score; an
        ExecutionPlan's: everywhere).

    Returns:
      Pass2Result (batch axis B). Compiled once per (robot, B, N, static
      config, shaper); a Plan and an ExecutionPlan share the compiled program.
    """
    program_memory.release_if_crowded()
    tables = outcomes.geom_tables(robot) if tables is None else tables
    controller = ctl.controller_for("placement", robot) if controller is None else controller
    # Pass 2 starts after the fall trigger: the pre-fall controller never runs in it, so every one shares its program.
    config = config.replace(pre_fall=None)
    latched = p1.latched.replace(controller=p1.latched.controller.replace(pre_fall_state=None))
    batch = rollout._batch_size(pushes)
    objects = rollout._broadcast_objects(objects, batch)
    if isinstance(plans, Plan):
        eplans = execution_plans(plans, robot)
        desired = plans.desired_direction
        partial = plans.partial_shaping
        whole = whole_body_allowed(plans.predicted_score)
    else:
        eplans = plans
        desired = jnp.full((batch,), jnp.nan, jnp.float32)
        partial = jnp.zeros((batch,), bool)
        whole = jnp.ones((batch,), bool)
    if desired_direction is not None:
        desired = desired_direction
        partial = jnp.isfinite(jnp.asarray(desired))
    if whole_body is not None:
        whole = jnp.asarray(whole_body, bool)
    desired = jnp.asarray(desired, jnp.float32)
    executed = jnp.asarray(p1.control_triggered, bool)
    contexts = None
    if controller.shaper is not None:
        rp = robot.planner_params() if robot_params is None else robot_params
        contexts = shaping_contexts(objects, p1.com_at_control, partial, rp, config.planner.reach_factor, whole)
    args = rollout.placed_like_model(_strong((pushes, objects, latched, _f32_plan(eplans), desired,
                                              jnp.asarray(p1.com_at_control), ~executed, contexts)), mjx_model)
    warp = engine.engine_for(config.impl, robot, rollout.refill_slots(config, batch), mjx_model)
    final, outcome, path, steps_run = _pass2_jit(mjx_model, *args, robot=robot, tables=tables, config=config,
                                                 controller=rollout.placed_like_model(_strong(controller), mjx_model),
                                                 warp=warp)
    outcome = _where_executed(executed, outcome, p1.outcome)
    return Pass2Result(
        outcome=outcome,
        executed=executed,
        plan=eplans,
        motors_off=final.cs.motors_off,
        motors_off_time=final.motors_off_time,
        max_ctrl_after_off=final.max_ctrl_off,
        swing_max_height=jnp.where(executed, final.swing_max, jnp.nan),
        landing_pos=final.landing,
        stance_drift=final.drift,
        done_executing=final.reached_end,
        final_qpos=final.dx.qpos,
        final_time=final.dx.time,
        shaping=final.cs.shaping,
        qpos_path=rollout.recorded_qpos(path, config),
        steps_run=jnp.full((batch,), steps_run, jnp.int32),
    )


__all__ = ["Pass2Result", "execution_plans", "pass2", "shaping_contexts", "whole_body_allowed"]
