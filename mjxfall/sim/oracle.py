"""The oracle tier: every candidate strategy simulated in MJX (DESIGN 2).

The planner chooses one candidate from pendulum predictions. The oracle
executes *every* candidate of the planner's set (No Action, both lifts, every
step target) in pass 2 from the same latched control-trigger state, so the
truly best strategy, and whether any candidate was harmless at all, land
beside the planner's choice. It measures the planner against ground truth.

Candidates run one at a time over the whole batch: each call is pass 2 with
the same batch size B as the controller's own pass 2, so the oracle reuses
that compiled program (one compile for 39 candidates). Foot placement only:
no inertia shaping, so the comparison is between placements.

"Harmless" (``candidate_harmless``) is what a safety engineer wants of a
candidate: no object hit and no divergence, whether the robot fell (a safe
fall, DESIGN 3.9 ``safe``) or the step caught it (no fall). The best
candidate is the harmless one whose actual fall direction scores lowest on
the push's safe fall regions (a caught fall scores 0); if none is harmless,
the valid candidate with the lowest actual score (the least bad).
"""

from __future__ import annotations

from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjxfall import _struct
from mjxfall.kernels.planner import PlannerConfig
from mjxfall.kernels.scoring import score_directions
from mjxfall.kernels.strategies import Strategy
from mjxfall.sim import execution as ex
from mjxfall.sim import outcomes, rollout
from mjxfall.sim.outcomes import GeomTables, Status
from mjxfall.sim.rollout import RolloutConfig


@_struct.dataclass
class OracleResult:
    """Every candidate simulated (leading axes B pushes, C candidates).

    Attributes:
      candidate_valid: (B, C) bool, the planner allowed the candidate (and
        the control trigger fired).
      candidate_safe: (B, C) bool, fell and hit nothing (DESIGN 3.9 ``safe``).
      candidate_hit: (B, C) bool, some object was hit.
      candidate_no_fall: (B, C) bool, no touchdown within the horizon.
      candidate_harmless: (B, C) bool, valid, nothing hit, not diverged.
      candidate_direction: (B, C) actual MJX fall direction, rad (NaN
        without a fall).
      candidate_score: (B, C) score of the actual direction on the push's
        safe regions; 0 for a caught fall, +inf where invalid or diverged.
      best: (B,) int32 candidate index, -1 if no candidate is valid.
      best_strategy: (B,) int32 ``Strategy`` of the best (NA if none).
      best_step_target: (B, 2) world x-y, m (NaN unless a step).
      best_safe: (B,) bool, the best candidate is harmless.
      any_safe: (B,) bool, some candidate is harmless.
      planner_choice_safe: (B,) bool, the planner's chosen candidate, as
        simulated here, is harmless.
    """

    candidate_valid: jax.Array
    candidate_safe: jax.Array
    candidate_hit: jax.Array
    candidate_no_fall: jax.Array
    candidate_harmless: jax.Array
    candidate_direction: jax.Array
    candidate_score: jax.Array
    best: jax.Array
    best_strategy: jax.Array
    best_step_target: jax.Array
    best_safe: jax.Array
    any_safe: jax.Array
    planner_choice_safe: jax.Array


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


def _actual_scores(direction, no_fall, usable, regions, w1):
    scores = jax.vmap(lambda d, r: score_directions(d, r, w1))(jnp.nan_to_num(direction), regions)
    scores = jnp.where(no_fall, 0.0, scores)
    return jnp.where(usable, scores, jnp.inf)


def oracle(
    mjx_model: mjx.Model,
    robot,
    pushes,
    objects,
    validation,
    rollout_config: RolloutConfig,
    planner_config: PlannerConfig,
    tables: Optional[GeomTables] = None,
    progress=None,
    candidates: Optional[Sequence[int]] = None,
) -> OracleResult:
    """Simulate every candidate of every push's plan from its latched state.

    Args:
      mjx_model, robot, pushes, objects, rollout_config: as for
        ``validate.validate`` (the same ones).
      validation: the ``Validation`` of these pushes (its pass 1 and plans).
      planner_config: the PlannerConfig (its ``w1`` scores directions).
      tables: GeomTables. progress: optional callable ``(done, total)``
        called after each candidate.
      candidates: the candidate rows to simulate (default every one); the
        others count as not simulated (invalid). For tests and quick looks.

    Returns:
      OracleResult (host NumPy arrays).
    """
    from mjxfall.sim import validate as val

    tables = outcomes.geom_tables(robot) if tables is None else tables
    batch = rollout._batch_size(pushes)
    objects = rollout._broadcast_objects(objects, batch)
    plans = validation.plan
    n_cand = int(plans.candidates.strategy.shape[1])
    rows_run = list(range(n_cand)) if candidates is None else sorted({int(k) for k in candidates})
    triggered = np.asarray(validation.control_triggered, bool)
    stack = {k: np.zeros((batch, n_cand), bool) for k in ("safe", "hit", "no_fall", "diverged")}
    stack["direction"] = np.full((batch, n_cand), np.nan, np.float32)
    for i, k in enumerate(rows_run):
        p2 = val.pass2(mjx_model, robot, pushes, objects, validation.pass1, candidate_plans(plans, robot, k),
                       rollout_config, tables)
        out = jax.device_get(p2.outcome)
        stack["safe"][:, k] = out.safe
        stack["hit"][:, k] = out.hit
        stack["no_fall"][:, k] = out.status == Status.NO_FALL
        stack["diverged"][:, k] = out.status == Status.DIVERGED
        stack["direction"][:, k] = out.actual_direction
        if progress is not None:
            progress(i + 1, len(rows_run))
    simulated = np.zeros(n_cand, bool)
    simulated[rows_run] = True
    valid = np.asarray(plans.candidates.valid, bool) & triggered[:, None] & simulated[None, :]
    harmless = valid & ~stack["hit"] & ~stack["diverged"]
    usable = valid & ~stack["diverged"]
    scores = np.asarray(_actual_scores(jnp.asarray(stack["direction"]), jnp.asarray(stack["no_fall"]),
                                       jnp.asarray(usable), plans.regions, planner_config.w1))
    # Harmless candidates first, then by actual score; ties keep the candidate order (NA first).
    rank = np.where(harmless, scores, np.inf)
    rank = np.where(harmless.any(axis=1, keepdims=True), rank, scores)
    best = np.where(valid.any(axis=1), np.argmin(rank, axis=1), -1).astype(np.int32)
    rows = np.arange(batch)
    safe_best = np.where(best >= 0, harmless[rows, np.maximum(best, 0)], False)
    strategy = np.asarray(plans.candidates.strategy)[rows, np.maximum(best, 0)]
    target = np.asarray(plans.candidates.target, np.float32)[rows, np.maximum(best, 0)]
    chosen = np.asarray(plans.chosen)
    return OracleResult(
        candidate_valid=valid,
        candidate_safe=stack["safe"] & valid,
        candidate_hit=stack["hit"] & valid,
        candidate_no_fall=stack["no_fall"] & valid,
        candidate_harmless=harmless,
        candidate_direction=np.where(valid, stack["direction"], np.nan).astype(np.float32),
        candidate_score=scores.astype(np.float32),
        best=best,
        best_strategy=np.where(best >= 0, strategy, int(Strategy.NO_ACTION)).astype(np.int32),
        best_step_target=np.where((best >= 0)[:, None], target, np.nan).astype(np.float32),
        best_safe=safe_best,
        any_safe=harmless.any(axis=1),
        planner_choice_safe=triggered & harmless[rows, chosen],
    )


__all__ = ["OracleResult", "candidate_plans", "oracle"]
