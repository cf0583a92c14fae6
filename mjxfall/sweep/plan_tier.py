"""The plan tier: the pendulum planner over a grid of pushes, and the planner's columns of every tier.

Host side: :class:`PushGrid` (the flattened product of the push axes),
:func:`run_plan_tier` (one jitted, vmapped kernel over fixed-size chunks, the
last one padded so that one compile serves every chunk, turned into one row
per push), and the one place that turns a batch of plans into dataset
columns: :func:`planner_columns` (every tier: the validate tier calls it on
the plans of its latched states) and :func:`plan_tier_columns` (the plan
tier's triggers and plans).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from mjxfall.kernels.planner import PlannerConfig
from mjxfall.kernels.push import Push, PushPlan, plan_push
from mjxfall.kernels.robot_params import RobotParams
from mjxfall.kernels.strategies import Strategy


@dataclasses.dataclass(frozen=True)
class PushGrid:
    """The full product of push axes, flattened (user units).

    Attributes:
      direction_deg, force_n, duration_s, height_m: (P,) float arrays.
      start_s: (P,) when each push begins, s (all 0: from standing at rest).
      variant: (P,) int, the pre-fall controller's parameter set of each
        push (a walking speed), or None when the controller has one.
    """

    direction_deg: np.ndarray
    force_n: np.ndarray
    duration_s: np.ndarray
    height_m: np.ndarray
    start_s: Optional[np.ndarray] = None
    variant: Optional[np.ndarray] = None

    @classmethod
    def product(cls, directions_deg, forces_n, durations_s, heights_m, start_s=(0.0,),
                n_variants: Optional[int] = None) -> "PushGrid":
        """Directions x forces x durations x heights x push times (x variants), the last fastest."""
        axes = [np.asarray(directions_deg, float), np.asarray(forces_n, float), np.asarray(durations_s, float),
                np.asarray(heights_m, float), np.asarray(start_s, float)]
        if n_variants is not None:
            axes.append(np.arange(int(n_variants)))
        mesh = [a.ravel() for a in np.meshgrid(*axes, indexing="ij")]
        variant = mesh[5].astype(np.int32) if n_variants is not None else None
        return cls(*mesh[:5], variant=variant)

    def __len__(self) -> int:
        return int(self.direction_deg.shape[0])

    @property
    def timed(self) -> bool:
        """The pushes carry start times and variants (a push during a gait, or after standing a while)."""
        return self.variant is not None or (self.start_s is not None and bool(np.any(self.start_s != 0)))

    def pushes(self, lo: int, hi: int, pad_to: int) -> Push:
        """Rows [lo, hi) as a batched Push, padded by repeating the last row to ``pad_to``.

        ``start`` and ``pre_fall_variant`` are set only when the grid has them (:attr:`timed`): pushes from
        standing at rest keep the pytree, and so the compiled programs, they always had.
        """
        index = np.arange(lo, lo + pad_to).clip(max=hi - 1)
        f32 = lambda a: jnp.asarray(a[index], jnp.float32)  # noqa: E731
        timed = self.timed
        start = self.start_s if self.start_s is not None else np.zeros(len(self))
        variant = self.variant if self.variant is not None else np.zeros(len(self), np.int32)
        return Push(
            direction=f32(np.deg2rad(self.direction_deg)),
            force=f32(self.force_n),
            duration=f32(self.duration_s),
            height=f32(self.height_m),
            start=f32(start) if timed else None,
            pre_fall_variant=jnp.asarray(variant[index], jnp.int32) if timed else None,
        )


def make_plan_kernel(objects, robot: RobotParams, config: PlannerConfig) -> Callable[[Push], PushPlan]:
    """jit(vmap(plan_push)) over pushes, with the scene and robot closed over."""
    objects = jnp.asarray(objects, jnp.float32).reshape(-1, 3)
    return jax.jit(jax.vmap(lambda push: plan_push(push, objects, robot, config)))


#: Strategy labels by ``Strategy`` value (the ``strategy`` column).
STRATEGY_LABELS = np.array([s.label for s in Strategy])


def _degrees(x):
    return np.degrees(np.asarray(x, dtype=np.float64))


def planner_columns(plan, active, control_time) -> dict:
    """The planner's columns of a batch of plans (host arrays), masked where there is no plan.

    Args:
      plan: a batched ``Plan`` (host arrays). active: (B,) bool, the rows
        with a plan (a fall or control trigger). control_time: (B,) s, the
        control trigger time from the rollout start (predicted times are
        relative to it).
    """
    cands = plan.candidates
    score = np.asarray(plan.predicted_score, np.float64)
    na_score = np.asarray(cands.score[:, 0], np.float64)
    nan = np.nan
    return {
        "n_safe_regions": np.where(active, plan.regions.valid.sum(axis=-1), 0).astype(np.int32),
        "unavoidable": plan.unavoidable.astype(bool) & active,
        "strategy": np.where(active, STRATEGY_LABELS[plan.strategy], ""),
        "chosen_candidate": np.where(active, plan.chosen, -1).astype(np.int32),
        "step_target_x_m": np.where(active, plan.step_target[:, 0], nan),
        "step_target_y_m": np.where(active, plan.step_target[:, 1], nan),
        "predicted_direction_deg": np.where(active, _degrees(plan.predicted_direction), nan),
        "predicted_time_s": np.where(active, control_time + plan.predicted_time, nan),
        "predicted_score": np.where(active, score, nan),
        "predicted_safe": active & (score <= 1.0),
        "na_direction_deg": np.where(active, _degrees(cands.direction[:, 0]), nan),
        "na_score": np.where(active, na_score, nan),
        "na_predicted_safe": active & (na_score <= 1.0),
        "partial_shaping": plan.partial_shaping.astype(bool) & active,
        "desired_direction_deg": np.where(active, _degrees(plan.desired_direction), nan),
        "step_refined": plan.refined.astype(bool) & active,
        "candidate_direction_deg": list(_degrees(cands.direction).astype(np.float32)),
        "candidate_score": list(np.asarray(cands.score, np.float32)),
        "candidate_valid": list(np.asarray(cands.valid, bool) & active[:, None]),
    }


def plan_tier_columns(result: PushPlan, count: int) -> dict:
    """The plan tier's trigger and planner columns of a batched PushPlan (its first ``count`` rows)."""
    host = jax.tree.map(lambda a: np.asarray(a)[:count], result)
    trig = host.trigger
    falls = trig.falls.astype(bool)
    cols = {
        "fall_triggered": falls,
        "fall_trigger_time_s": np.where(falls, trig.fall_time, np.nan).astype(np.float64),
        "control_trigger_time_s": np.where(falls, trig.control_time, np.nan).astype(np.float64),
        "steady": trig.steady.astype(bool) & falls,
        "late": trig.late.astype(bool) & falls,
    }
    cols.update(planner_columns(host.plan, falls, np.asarray(trig.control_time, np.float64)))
    return cols


def plans_to_frame(result: PushPlan, count: int) -> pd.DataFrame:
    """One row per push from a batched PushPlan (the first ``count`` rows): the push, then the plan tier's
    columns (:func:`plan_tier_columns`, as in a plan-tier dataset)."""
    push = jax.tree.map(lambda a: np.asarray(a)[:count], result.push)
    return pd.DataFrame(
        {
            "push_direction_deg": _degrees(push.direction),
            "push_force_n": push.force.astype(np.float64),
            "push_duration_s": push.duration.astype(np.float64),
            "push_height_m": push.height.astype(np.float64),
            "push_time_s": (np.zeros(count) if push.start is None else push.start).astype(np.float64),
            **plan_tier_columns(result, count),
        }
    )


def run_plan_tier(
    grid: PushGrid,
    objects,
    robot: RobotParams,
    config: PlannerConfig,
    chunk_size: int = 4096,
    on_chunk: Optional[Callable[[int, int, float], None]] = None,
) -> tuple[pd.DataFrame, dict]:
    """Plan every push of the grid.

    Args:
      grid: the pushes. objects: (N, 3) scene objects, ground frame, m.
      robot, config: parameters.
      chunk_size: pushes per kernel call (fixed; the last chunk is padded).
      on_chunk: called as ``on_chunk(done, total, seconds)`` after each chunk.

    Returns:
      (DataFrame with one row per push, timings {"compile_s", "run_s"}).
    """
    kernel = make_plan_kernel(objects, robot, config)
    total = len(grid)
    size = max(1, min(chunk_size, total))
    start = time.perf_counter()
    compiled = kernel.lower(grid.pushes(0, min(size, total), size)).compile()
    compile_s = time.perf_counter() - start
    frames = []
    run_s = 0.0
    for lo in range(0, total, size):
        hi = min(lo + size, total)
        tick = time.perf_counter()
        result = jax.block_until_ready(compiled(grid.pushes(lo, hi, size)))
        run_s += time.perf_counter() - tick
        frames.append(plans_to_frame(result, hi - lo))
        if on_chunk is not None:
            on_chunk(hi, total, run_s)
    return pd.concat(frames, ignore_index=True), {"compile_s": compile_s, "run_s": run_s}
