"""The oracle tier: every candidate strategy simulated in MJX (DESIGN 2, 3.9).

The planner chooses one candidate from pendulum predictions. The oracle
executes *every* candidate the executor can run (No Action, both lifts,
every step target of the grid), including those the planner rejected
(flagged with why), each under the sweep's controller variant, in pass 2
from the same latched control-trigger state, and runs each to rest like any
other rollout. So it is an upper bound on what the planner could have
chosen, and measures the planner against ground truth.

Candidates run one at a time over the whole batch: each call is pass 2 with
the same batch size B and controller as the controller's own pass 2, so the
oracle reuses that compiled program (one compile for every candidate).

A candidate is *harmless* when its rollout hit nothing and is neither
delayed nor diverged (a safe fall, a caught one). The best candidate is the
harmless one whose actual fall direction scores lowest on the push's safe
fall regions (a caught fall scores 0); if none is harmless, the simulated
candidate with the lowest actual score (the least bad). Per push:
``rescuable`` (the baseline hit and some candidate is harmless) and the
planner's ``regret`` (its choice harmful while some candidate was harmless).
"""

from __future__ import annotations

from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjxfall import _struct
from mjxfall.kernels.planner import PlannerConfig
from mjxfall.kernels.robot_params import LEFT, RIGHT
from mjxfall.kernels.scoring import nearest_safe_bisector, score_directions
from mjxfall.kernels.strategies import Strategy
from mjxfall.sim import controller as ctl
from mjxfall.sim import execution as ex
from mjxfall.sim import outcomes, rollout
from mjxfall.sim.outcomes import GeomTables, Status
from mjxfall.sim.pass2 import pass2, whole_body_allowed
from mjxfall.sim.rollout import RolloutConfig

#: Why the planner rejected a candidate (bit flags of ``OracleResult.rejected``).
REJECT_SINGLE_SUPPORT = 1  #: a lift needs both feet down
REJECT_STANCE_OFF_FLOOR = 2  #: a step's stance foot is not on the floor
REJECT_NOT_ALLOWABLE = 4  #: the target is unreachable or crosses the feet
REJECT_INCOMPLETE = 8  #: the lift or step cannot finish before the predicted touchdown
REJECT_NAMES = {
    REJECT_SINGLE_SUPPORT: "single_support",
    REJECT_STANCE_OFF_FLOOR: "stance_off_floor",
    REJECT_NOT_ALLOWABLE: "not_allowable",
    REJECT_INCOMPLETE: "incomplete",
}


def rejection_label(flags: int) -> str:
    """``"a+b"`` of the reasons in ``flags`` (``REJECT_*``), ``""`` for none."""
    return "+".join(name for bit, name in REJECT_NAMES.items() if int(flags) & bit)


@_struct.dataclass
class OracleResult:
    """Every candidate simulated (leading axes B pushes, C candidates); host NumPy arrays.

    Attributes:
      simulated: (B, C) bool, the candidate was simulated (control trigger
        fired, and the row was asked for).
      planner_valid: (B, C) bool, the planner allowed the candidate.
      rejected: (B, C) int32, why the planner rejected it (``REJECT_*`` bits, 0 if allowed).
      status: (B, C) int32 ``Status`` of the candidate's rollout (-1 if not simulated).
      hit: (B, C) bool, some object was hit.
      harmless: (B, C) bool, simulated, nothing hit, neither delayed nor diverged.
      direction: (B, C) actual MJX fall direction, rad (NaN without a fall).
      score: (B, C) score of the actual direction on the push's safe
        regions; 0 for a caught fall, +inf where not simulated, delayed or diverged.
      best: (B,) int32 candidate index, -1 if none simulated.
      best_strategy: (B,) int32 ``Strategy`` of the best (NA if none).
      best_step_target: (B, 2) world x-y, m (NaN unless a step).
      best_harmless: (B,) bool, the best candidate is harmless.
      any_harmless: (B,) bool, some candidate is harmless.
      planner_choice_harmless: (B,) bool, the planner's chosen candidate,
        simulated here, is harmless.
      rescuable: (B,) bool, the baseline hit an object and some candidate is harmless.
      regret: (B,) bool, the planner's choice is harmful while some
        candidate is harmless.
    """

    simulated: np.ndarray
    planner_valid: np.ndarray
    rejected: np.ndarray
    status: np.ndarray
    hit: np.ndarray
    harmless: np.ndarray
    direction: np.ndarray
    score: np.ndarray
    best: np.ndarray
    best_strategy: np.ndarray
    best_step_target: np.ndarray
    best_harmless: np.ndarray
    any_harmless: np.ndarray
    planner_choice_harmless: np.ndarray
    rescuable: np.ndarray
    regret: np.ndarray


def candidate_plans(plans, robot, index: int, lift_height=ex.DEFAULT_LIFT_HEIGHT) -> ex.ExecutionPlan:
    """The batched ExecutionPlan of candidate ``index`` of every push's plan.

    Args:
      plans: batched ``Plan`` (B,). robot: RobotModel. index: candidate row
        (0 = NA, 1, 2 = lifts, then steps; ``Candidates`` order).

    Returns:
      ExecutionPlan with leading axis B.
    """
    c = plans.candidates
    batch = c.strategy.shape[0]
    f32 = lambda x: jnp.full((batch,), x, jnp.float32)  # noqa: E731
    return ex.ExecutionPlan(
        strategy=c.strategy[:, index].astype(jnp.int32),
        step_target=c.target[:, index].astype(jnp.float32),
        step_duration=c.switch_time[:, index].astype(jnp.float32),
        lift_time=f32(robot.lift_time),
        landing_time=f32(robot.landing_time),
        lift_height=f32(lift_height),
    )


def rejection_flags(strategy: np.ndarray, valid: np.ndarray, complete: np.ndarray, in_contact: np.ndarray) -> np.ndarray:
    """Why the planner rejected each candidate (``REJECT_*`` bits), (B, C) int32.

    Args:
      strategy, valid, complete: (B, C) the planner's ``Candidates`` fields.
      in_contact: (B, 2) [left, right] soles on the floor at the control trigger.
    """
    strategy = np.asarray(strategy)
    valid, complete = np.asarray(valid, bool), np.asarray(complete, bool)
    contact = np.asarray(in_contact, bool)
    lift = (strategy == Strategy.LIFT_LEFT) | (strategy == Strategy.LIFT_RIGHT)
    step = (strategy == Strategy.STEP_LEFT) | (strategy == Strategy.STEP_RIGHT)
    stance_down = np.where(strategy == Strategy.STEP_LEFT, contact[:, RIGHT:RIGHT + 1], contact[:, LEFT:LEFT + 1])
    both_down = (contact[:, LEFT] & contact[:, RIGHT])[:, None]
    flags = np.zeros(strategy.shape, np.int32)
    flags |= np.where(lift & ~both_down, REJECT_SINGLE_SUPPORT, 0)
    flags |= np.where(step & ~stance_down, REJECT_STANCE_OFF_FLOOR, 0)
    flags |= np.where(~complete, REJECT_INCOMPLETE, 0)
    # A step rejected with its stance down and complete was outside the allowable region.
    flags |= np.where(step & ~valid & stance_down & complete, REJECT_NOT_ALLOWABLE, 0)
    return np.where(valid, 0, flags).astype(np.int32)


@jax.jit
def _candidate_desired(plans, w1):
    """(B, C) rad: where a candidate's predicted direction is unsafe and a safe region exists, the bisector
    that partial inertia shaping steers towards (as ``plan_fall`` sets it for its choice); NaN elsewhere.
    Rejected candidates are judged by their predicted direction's score too."""
    def one(plan):
        c = plan.candidates
        bisector = jax.vmap(lambda d: nearest_safe_bisector(d, plan.regions))(c.direction)
        raw = score_directions(c.direction, plan.regions, w1)
        caught = ~c.falls & jnp.isfinite(raw)
        unsafe = (raw > 1.0) & ~caught & jnp.any(plan.regions.valid)
        return jnp.where(unsafe, bisector, jnp.nan)

    return jax.vmap(one)(plans)


def _actual_scores(direction, caught, usable, regions, w1):
    scores = jax.vmap(lambda d, r: score_directions(d, r, w1))(jnp.nan_to_num(direction), regions)
    scores = jnp.where(caught, 0.0, scores)
    return jnp.where(usable, scores, jnp.inf)


def oracle(
    mjx_model: mjx.Model,
    robot,
    pushes,
    objects,
    validation,
    rollout_config: RolloutConfig,
    planner_config: PlannerConfig,
    controller: Optional[ctl.Controller] = None,
    *,
    tables: Optional[GeomTables] = None,
    robot_params=None,
    progress=None,
    candidates: Optional[Sequence[int]] = None,
) -> OracleResult:
    """Simulate every candidate of every push's plan from its latched state.

    Args:
      mjx_model, robot, pushes, objects, rollout_config: as for
        ``validate.validate`` (the same ones).
      validation: the ``Validation`` of these pushes (its pass 1 and plans).
      planner_config: the PlannerConfig (its ``w1`` scores directions).
      controller: the Controller every candidate runs under (the sweep's
        variant; default placement only).
      tables: GeomTables. robot_params: for the shaping contexts.
      progress: optional callable ``(done, total)`` called after each candidate.
      candidates: the candidate rows to simulate (default every one); the
        others count as not simulated. For tests and quick looks.

    Returns:
      OracleResult (host NumPy arrays).
    """
    tables = outcomes.geom_tables(robot) if tables is None else tables
    batch = rollout._batch_size(pushes)
    objects = rollout._broadcast_objects(objects, batch)
    plans = validation.plan
    n_cand = int(plans.candidates.strategy.shape[1])
    rows_run = list(range(n_cand)) if candidates is None else sorted({int(k) for k in candidates})
    triggered = np.asarray(validation.control_triggered, bool)
    status = np.full((batch, n_cand), -1, np.int32)
    hit = np.zeros((batch, n_cand), bool)
    harmless = np.zeros((batch, n_cand), bool)
    direction = np.full((batch, n_cand), np.nan, np.float32)
    desired = _candidate_desired(plans, planner_config.w1)
    for i, k in enumerate(rows_run):
        p2 = pass2(mjx_model, robot, pushes, objects, validation.pass1, candidate_plans(plans, robot, k),
                   rollout_config, controller, tables=tables, robot_params=robot_params,
                   desired_direction=desired[:, k],
                   whole_body=whole_body_allowed(plans.candidates.score[:, k]))
        out = jax.device_get(p2.outcome)
        status[:, k] = out.status
        hit[:, k] = out.hit
        harmless[:, k] = out.harmless
        direction[:, k] = out.actual_direction
        if progress is not None:
            progress(i + 1, len(rows_run))
    asked = np.zeros(n_cand, bool)
    asked[rows_run] = True
    simulated = triggered[:, None] & asked[None, :]
    cands = jax.device_get(plans.candidates)
    valid = np.asarray(cands.valid, bool) & triggered[:, None]
    rejected = np.where(triggered[:, None], rejection_flags(cands.strategy, cands.valid, cands.complete,
                                                           jax.device_get(validation.pass1.planner_state.in_contact)),
                        0).astype(np.int32)
    status = np.where(simulated, status, -1)
    hit &= simulated
    harmless &= simulated
    usable = simulated & (status != Status.DELAYED) & (status != Status.DIVERGED)
    scores = np.asarray(_actual_scores(jnp.asarray(direction), jnp.asarray(status == Status.CAUGHT),
                                       jnp.asarray(usable), plans.regions, planner_config.w1))
    # Harmless candidates first, then by actual score; ties keep the candidate order (NA first).
    rank = np.where(harmless, scores, np.inf)
    any_harmless = harmless.any(axis=1)
    rank = np.where(any_harmless[:, None], rank, np.where(simulated, scores, np.inf))
    rank = np.where(simulated, np.nan_to_num(rank, posinf=1e30), np.inf)
    best = np.where(simulated.any(axis=1), np.argmin(rank, axis=1), -1).astype(np.int32)
    rows = np.arange(batch)
    at = np.maximum(best, 0)
    strategy = np.asarray(cands.strategy)[rows, at]
    target = np.asarray(cands.target, np.float32)[rows, at]
    chosen_harmless = triggered & harmless[rows, np.asarray(plans.chosen)]
    base_hit = np.asarray(validation.baseline.hit, bool)
    return OracleResult(
        simulated=simulated,
        planner_valid=valid,
        rejected=rejected,
        status=status,
        hit=hit,
        harmless=harmless,
        direction=np.where(simulated, direction, np.nan).astype(np.float32),
        score=scores.astype(np.float32),
        best=best,
        best_strategy=np.where(best >= 0, strategy, int(Strategy.NO_ACTION)).astype(np.int32),
        best_step_target=np.where((best >= 0)[:, None], target, np.nan).astype(np.float32),
        best_harmless=np.where(best >= 0, harmless[rows, at], False),
        any_harmless=any_harmless,
        planner_choice_harmless=chosen_harmless,
        rescuable=triggered & base_hit & any_harmless,
        regret=triggered & any_harmless & ~chosen_harmless,
    )


__all__ = ["OracleResult", "REJECT_NAMES", "candidate_plans", "oracle", "rejection_flags", "rejection_label"]
