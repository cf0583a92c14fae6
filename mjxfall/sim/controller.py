"""The fall controller of pass 2, one step at a time (DESIGN 3.6-3.8).

After the control trigger the controller executes the planner's strategy
(lift a leg or step: ``mjxfall.sim.execution``), optionally shapes the
composite inertia (``mjxfall.sim.shaping.InertiaShaper``: partial shaping
while the foot moves, whole-body shaping once it is done and the monitored
fall direction is unsafe), and switches the motors off past the maximum
trunk inclination. :func:`control` is that step as a pure function of the
MJX model, one environment's data (its kinematics current) and the
controller's own state, so the same function drives MJX inside pass 2's
``lax.scan`` and MuJoCo C step by step in the tests (``mjx.put_data`` of
the C state after ``mj_step1``).

:class:`Controller` names what runs; :func:`controller_for` builds it from
the variant names of the ablation (:data:`CONTROLLER_VARIANTS`):

* ``"none"``: no controller at all (pass 2 is not run: the baseline is the outcome).
* ``"placement"``: foot placement only.
* ``"partial"``: placement plus partial inertia shaping while the foot
  moves, when the plan found no safe placement.
* ``"all"``: ``"partial"`` plus whole-body shaping after the strategy,
  once the fall is certain and surely unsafe: the paper's full controller,
  the default of ``validate`` and of the sweep's MJX tiers.

``"partial"`` and ``"all"`` share one compiled program (their switches are
traced); ``"placement"`` compiles without the shaper.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
from mujoco import mjx

from mjxfall import _struct
from mjxfall.sim import execution as ex
from mjxfall.sim import mjx_state
from mjxfall.sim import shaping as sh
from mjxfall.sim.pd import joint_pd_torques, torques_to_ctrl

#: The controller variants, in ablation order.
CONTROLLER_VARIANTS = ("none", "placement", "partial", "all")


def check_controller_variant(controller: str, field: str = "controller") -> str:
    """``controller`` if it names a variant of :data:`CONTROLLER_VARIANTS`, else a one-line ValueError naming ``field``."""
    if not isinstance(controller, str) or controller not in CONTROLLER_VARIANTS:
        raise ValueError(f"{field}: {controller!r} is not one of {', '.join(CONTROLLER_VARIANTS)}")
    return controller


@_struct.dataclass
class Controller:
    """What pass 2 runs after the control trigger.

    Attributes:
      enable_partial: bool, partial inertia shaping while the foot moves.
      enable_whole: bool, whole-body shaping after the strategy.
      shaper: the ``InertiaShaper`` (static), None for placement only.
    """

    enable_partial: jax.Array
    enable_whole: jax.Array
    shaper: Optional[sh.InertiaShaper] = _struct.static_field(default=None)


def controller_for(variant: str, robot, shaper: Optional[sh.InertiaShaper] = None) -> Controller:
    """The Controller of a variant other than ``"none"`` (module docstring).

    Args:
      variant: ``"placement"``, ``"partial"`` or ``"all"``.
      robot: RobotModel. shaper: the InertiaShaper of the shaping variants
        (default ``InertiaShaper(robot)``).
    """
    check_controller_variant(variant)
    if variant == "none":
        raise ValueError("controller: 'none' runs no pass 2 (the baseline is its outcome)")
    if variant == "placement":
        return Controller(jnp.zeros((), bool), jnp.zeros((), bool), None)
    shaper = sh.InertiaShaper(robot) if shaper is None else shaper
    return Controller(jnp.ones((), bool), jnp.asarray(variant == "all"), shaper)


@_struct.dataclass
class ControlState:
    """The controller's memory (one environment).

    Attributes:
      execution: the strategy's ``ExecutionState``.
      motors_off: bool, latched once the trunk passed the maximum inclination.
      shaping: the shaper's ``ShapingState`` (None without a shaper).
    """

    execution: ex.ExecutionState
    motors_off: jax.Array
    shaping: Optional[sh.ShapingState] = None


def init_control(m: mjx.Model, robot, dx_start: mjx.Data, plan: ex.ExecutionPlan, locked_q, motors_off,
                 controller: Controller, context: Optional[sh.ShapingContext]) -> ControlState:
    """The ControlState at the control trigger.

    Args:
      m: MJX model. robot: RobotModel (static).
      dx_start: the latched data after ``mjx.fwd_position`` (kinematics of
        the latched state).
      plan: the ExecutionPlan. locked_q: (n,) the locked joint angles, rad.
      motors_off: bool, already off at the control trigger.
      controller: the Controller. context: its ShapingContext (None without a shaper).
    """
    del m
    dtype = dx_start.qpos.dtype
    es = ex.init_execution(robot, dx_start, plan, locked_q)
    hs = None if controller.shaper is None else controller.shaper.init_state(context, dtype)
    return ControlState(execution=es, motors_off=jnp.asarray(motors_off, bool), shaping=hs)


def control(m: mjx.Model, dk: mjx.Data, state: ControlState, t_exec, desired, context, robot, config,
            controller: Controller, dt: float):
    """One controller step: ``(ctrl (nu,), new ControlState)``.

    Args:
      m: MJX model. dk: one environment's data with the kinematics and
        velocities of its own state (after ``fwd_position``/``fwd_velocity``).
      state: the ControlState. t_exec: s since the control trigger.
      desired: rad, the plan's desired direction for shaping (NaN: none).
      context: the ShapingContext (None without a shaper).
      robot: RobotModel (static). config: RolloutConfig (``max_inclination``).
      controller: the Controller. dt: the time step, s.
    """
    dtype = dk.qpos.dtype
    es = state.execution
    qd_fp = ex.placement_velocity(robot, m, dk, es, t_exec, after_step=False)
    hs = state.shaping
    extra = None
    if controller.shaper is not None:
        ctx = context.replace(enable_partial=context.enable_partial & controller.enable_partial,
                              enable_whole=context.enable_whole & controller.enable_whole)
        extra, hs = controller.shaper(m, dk, es, t_exec, desired, ctx, hs, qd_fp, dt)
    q_t, qd_t, es_new = ex.integrate_targets(robot, es, qd_fp, extra, dt)
    incl = mjx_state.trunk_inclination(dk, robot)
    off = state.motors_off | (incl > config.max_inclination)
    q = dk.qpos[robot.qpos_adr]
    qd = dk.qvel[robot.dof_adr]
    tau = joint_pd_torques(q, qd, q_t, qd_t, jnp.asarray(robot.kp, dtype), jnp.asarray(robot.kd, dtype),
                           jnp.asarray(robot.torque_limit, dtype))
    tau = jnp.where(off, 0.0, tau)
    ctrl = torques_to_ctrl(tau, robot.actuator_ids, jnp.asarray(robot.actuator_scale, dtype), robot.mj_model.nu)
    return ctrl, ControlState(execution=es_new, motors_off=off, shaping=hs)


__all__ = [
    "CONTROLLER_VARIANTS",
    "ControlState",
    "Controller",
    "check_controller_variant",
    "control",
    "controller_for",
    "init_control",
]
