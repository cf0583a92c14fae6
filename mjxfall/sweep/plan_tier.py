"""The plan tier: the pendulum planner over a grid of pushes, as a DataFrame.

Host side: builds the push grid, runs one jitted, vmapped kernel over
fixed-size chunks (the last one padded, so one compile serves every chunk),
and turns the results into one row per push.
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
    """

    direction_deg: np.ndarray
    force_n: np.ndarray
    duration_s: np.ndarray
    height_m: np.ndarray

    @classmethod
    def product(cls, directions_deg, forces_n, durations_s, heights_m) -> "PushGrid":
        axes = np.meshgrid(
            np.asarray(directions_deg, float),
            np.asarray(forces_n, float),
            np.asarray(durations_s, float),
            np.asarray(heights_m, float),
            indexing="ij",
        )
        return cls(*(a.ravel() for a in axes))

    def __len__(self) -> int:
        return int(self.direction_deg.shape[0])

    def pushes(self, lo: int, hi: int, pad_to: int) -> Push:
        """Rows [lo, hi) as a batched Push, padded by repeating the last row to ``pad_to``."""
        index = np.arange(lo, lo + pad_to).clip(max=hi - 1)
        f32 = lambda a: jnp.asarray(a[index], jnp.float32)  # noqa: E731
        return Push(
            direction=f32(np.deg2rad(self.direction_deg)),
            force=f32(self.force_n),
            duration=f32(self.duration_s),
            height=f32(self.height_m),
        )


def make_plan_kernel(objects, robot: RobotParams, config: PlannerConfig) -> Callable[[Push], PushPlan]:
    """jit(vmap(plan_push)) over pushes, with the scene and robot closed over."""
    objects = jnp.asarray(objects, jnp.float32).reshape(-1, 3)
    return jax.jit(jax.vmap(lambda push: plan_push(push, objects, robot, config)))


def _degrees(x):
    return np.degrees(np.asarray(x, dtype=np.float64))


def plans_to_frame(result: PushPlan, count: int) -> pd.DataFrame:
    """One row per push from a batched PushPlan (the first ``count`` rows)."""
    host = jax.tree.map(lambda a: np.asarray(a)[:count], result)
    push, trig, plan = host.push, host.trigger, host.plan
    cands = plan.candidates
    labels = np.array([s.label for s in Strategy])
    falls = trig.falls.astype(bool)
    strategy = np.where(falls, labels[plan.strategy], "")
    frame = pd.DataFrame(
        {
            "push_direction_deg": _degrees(push.direction),
            "push_force_n": push.force.astype(np.float64),
            "push_duration_s": push.duration.astype(np.float64),
            "push_height_m": push.height.astype(np.float64),
            "fall_triggered": falls,
            "fall_trigger_time_s": np.where(falls, trig.fall_time, np.nan),
            "control_trigger_time_s": np.where(falls, trig.control_time, np.nan),
            "steady": trig.steady.astype(bool) & falls,
            "late": trig.late.astype(bool) & falls,
            "n_safe_regions": plan.regions.valid.sum(axis=-1).astype(np.int32),
            "unavoidable": plan.unavoidable.astype(bool) & falls,
            "strategy": strategy,
            "chosen_candidate": np.where(falls, plan.chosen, -1).astype(np.int32),
            "step_target_x_m": np.where(falls, plan.step_target[:, 0], np.nan),
            "step_target_y_m": np.where(falls, plan.step_target[:, 1], np.nan),
            "predicted_direction_deg": np.where(falls, _degrees(plan.predicted_direction), np.nan),
            "predicted_time_s": np.where(falls, trig.control_time + plan.predicted_time, np.nan),
            "predicted_score": np.where(falls, plan.predicted_score, np.nan),
            "na_direction_deg": np.where(falls, _degrees(cands.direction[:, 0]), np.nan),
            "na_score": np.where(falls, cands.score[:, 0], np.nan),
            "partial_shaping": plan.partial_shaping.astype(bool) & falls,
            "desired_direction_deg": np.where(falls, _degrees(plan.desired_direction), np.nan),
            "candidate_direction_deg": list(_degrees(cands.direction).astype(np.float32)),
            "candidate_score": list(cands.score.astype(np.float32)),
            "candidate_valid": list(cands.valid.astype(bool)),
        }
    )
    return frame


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
