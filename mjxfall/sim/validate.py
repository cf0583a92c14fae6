"""The MJX validation tier (DESIGN 2, 3.6, 3.9): pass 1, the planner, pass 2, the verdicts.

``validate`` = pass 1 (``mjxfall.sim.rollout.pass1``: the no-controller
baseline, run to rest); ``plan_fall`` on every latched planner state in one
``jax.vmap``-ed, jitted call (objects in the world frame, which is the
planner's ground frame; ``steady`` from pass 1); pass 2 of the chosen plans
(``mjxfall.sim.pass2``) under a controller variant
(``mjxfall.sim.controller``); and the verdicts of DESIGN 3.9:

* ``rescued``: the baseline hit an object and the controller is harmless
  (fell without a hit, or caught);
* ``harmed``: the baseline hit nothing and the controller hit something;
* ``delayed`` and ``diverged`` rollouts are never harmless.

:func:`validate_variants` runs pass 1 and the planner once and pass 2 for
every variant on the same pushes (the paper's Figure 10 ablation):
``{variant: Validation}``.
"""

from __future__ import annotations

from typing import Optional, Sequence

import jax
import jax.numpy as jnp
from mujoco import mjx

from mjxfall import _struct
from mjxfall.kernels.angles import wrap_angle
from mjxfall.kernels.planner import Plan, PlannerConfig, plan_fall
from mjxfall.kernels.push import Push
from mjxfall.kernels.robot_params import RobotParams
from mjxfall.sim import executables, outcomes, rollout
from mjxfall.sim import shaping as sh
from mjxfall.sim.controller import CONTROLLER_VARIANTS, check_controller_variant, controller_for
from mjxfall.sim.outcomes import GeomTables, Outcome
from mjxfall.sim.pass2 import Pass2Result, execution_plans, pass2
from mjxfall.sim.rollout import Pass1Result, RolloutConfig


@_struct.dataclass
class Validation:
    """The validation tier of a batch (leading axis B).

    Attributes:
      baseline: pass 1's (No Action, no controller) Outcome.
      controller: pass 2's Outcome (the plan executed).
      plan: the planner's Plan (meaningless where ``control_triggered`` is
        False; the flags below mask it).
      control_triggered: bool, from pass 1.
      rescued: the baseline hit an object and the controller is harmless
        (fell without a hit, or caught; never delayed or diverged).
      harmed: the baseline hit nothing, the controller hit an object.
      unavoidable: the planner found no safe fall region (control trigger only).
      prediction_error: wrap(plan.predicted_direction -
        controller.actual_direction) rad, NaN unless both exist.
      na_prediction_error: wrap(No Action's predicted direction -
        baseline.actual_direction) rad, NaN unless both exist.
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
    na_prediction_error: jax.Array
    pass1: Pass1Result
    pass2: Pass2Result


def _plan_batch(states, objects, steady, robot_params, planner_config):
    return jax.vmap(plan_fall, in_axes=(0, 0, 0, None, None))(states, objects, steady, robot_params, planner_config)


_plan_batch_jit = executables.Program(_plan_batch)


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
    controller: str = "all",
    shaper: Optional[sh.InertiaShaper] = None,
) -> Validation:
    """The validation tier of a batch: pass 1, the planner on the latched states, pass 2.

    Args:
      mjx_model: ``mjx.put_model(robot.mj_model)``. robot: RobotModel.
      pushes: batched Push (B,). objects: (N, 4) or (B, N, 4) world rows.
      rollout_config: RolloutConfig (its ``planner`` gives the trigger
        settings of pass 1). planner_config: the PlannerConfig of
        ``plan_fall``. robot_params: ``robot.planner_params()``.
      tables: GeomTables.
      controller: one of :data:`CONTROLLER_VARIANTS`: ``"none"``,
        ``"placement"``, ``"partial"``, ``"all"`` (the default: the paper's
        full controller; ``mjxfall.sim.controller``).
      shaper: the ``InertiaShaper`` of ``"partial"`` / ``"all"`` (default
        ``InertiaShaper(robot)``).

    Returns:
      Validation (batch axis B).
    """
    check_controller_variant(controller)
    return validate_variants(mjx_model, robot, pushes, objects, rollout_config, planner_config, robot_params,
                             tables, variants=(controller,), shaper=shaper)[controller]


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
    out: dict[str, Validation] = {}
    for name in names:
        if name == "none":
            out[name] = _flags_none(p1, plans, robot)
            continue
        p2 = pass2(mjx_model, robot, pushes, objects, p1, plans, rollout_config, controller_for(name, robot, shaper),
                   tables=tables, robot_params=robot_params)
        out[name] = verdicts(p1, p2, plans)
    return out


def _direction_error(predicted, actual):
    err = wrap_angle(predicted - actual)
    return jnp.where(jnp.isfinite(predicted) & jnp.isfinite(actual), err, jnp.nan)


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
        steps_run=jnp.zeros((batch,), jnp.int32),
    )
    unavoidable = trig & plans.unavoidable
    ctrl = outcomes.mark_unavoidable(base, unavoidable)
    err = _direction_error(jnp.where(trig, plans.candidates.direction[:, 0], jnp.nan), base.actual_direction)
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
        na_prediction_error=err,
        pass1=p1,
        pass2=p2,
    )


def verdicts(p1: Pass1Result, p2: Pass2Result, plans: Plan) -> Validation:
    """The Validation of pass 1 and pass 2: rescued, harmed, unavoidable, prediction errors (DESIGN 3.9)."""
    trig = jnp.asarray(p1.control_triggered, bool)
    base, ctrl = p1.outcome, p2.outcome
    unavoidable = trig & plans.unavoidable
    ctrl = outcomes.mark_unavoidable(ctrl, unavoidable)
    return Validation(
        baseline=base,
        controller=ctrl,
        plan=plans,
        control_triggered=trig,
        rescued=base.hit & ctrl.harmless,
        harmed=~base.hit & ctrl.hit,
        unavoidable=unavoidable,
        prediction_error=_direction_error(jnp.where(trig, plans.predicted_direction, jnp.nan), ctrl.actual_direction),
        na_prediction_error=_direction_error(jnp.where(trig, plans.candidates.direction[:, 0], jnp.nan),
                                             base.actual_direction),
        pass1=p1,
        pass2=p2,
    )


__all__ = [
    "CONTROLLER_VARIANTS",
    "Pass2Result",
    "Validation",
    "check_controller_variant",
    "execution_plans",
    "pass2",
    "plan_batch",
    "validate",
    "validate_variants",
    "verdicts",
]
