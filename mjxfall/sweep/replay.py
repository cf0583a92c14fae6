"""Replaying one push of a dataset in MJX with its trajectory recorded (for the report's filmstrip).

A dataset keeps outcomes, not trajectories. :func:`replay_push` runs the
shard that holds a push again, through the same code as the sweep (same
robot, config, controller variant and batch shape), with ``qpos`` recorded,
and returns that push's baseline and controller trajectories beside the
outcome of the re-run, so the caller can check that the re-run is the row it
replays (same status, hit and touchdown) before showing it.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from mjxfall.sweep.config import ResolvedSweep
from mjxfall.sweep.grid import Shard, first_push_id, plan_shards, push_grid


class ReplayError(ValueError):
    """The push cannot be replayed (one line)."""


@dataclasses.dataclass(frozen=True)
class Replay:
    """One push's recorded MJX trajectories.

    Attributes:
      push_id: the row replayed. variant: the controller variant of the controller run.
      times: (F,) s, the frame times from the start of the rollout.
      baseline_qpos: (F, nq) pass 1 (no controller), every frame.
      controller_qpos: (F, nq) pass 1 up to the control trigger, then pass 2
        (the controller), on the same frame times (the last state repeated
        once a rollout stopped).
      baseline_status, controller_status: the re-run's status labels.
      baseline_hit, controller_hit: the re-run's hit flags.
      baseline_touchdown_s, controller_touchdown_s: the re-run's touchdown times (NaN without).
      control_time_s: the control trigger time (NaN without).
    """

    push_id: int
    variant: str
    times: np.ndarray
    baseline_qpos: np.ndarray
    controller_qpos: np.ndarray
    baseline_status: str
    controller_status: str
    baseline_hit: bool
    controller_hit: bool
    baseline_touchdown_s: float
    controller_touchdown_s: float
    control_time_s: float


def _locate(config: ResolvedSweep, push_id: int) -> tuple[Shard, int]:
    for shard in plan_shards(config):
        start = first_push_id(config, shard)
        if start <= push_id < start + shard.size:
            return shard, push_id - start
    raise ReplayError(f"push_id {push_id}: not in this sweep")


def replay_push(config: ResolvedSweep, push_id: int, variant: Optional[str] = None, frame_every: int = 10) -> Replay:
    """Re-run the shard of ``push_id`` in MJX with ``qpos`` recorded, and take a frame every ``frame_every`` steps.

    Args:
      config: the dataset's resolved config (``load_sweep``, or ``ResolvedSweep.from_manifest``).
      push_id: the row's push_id. variant: the controller variant (default the
        sweep's own, or the first of ``grid.controller_variants``; ``"none"``
        shows the baseline on both sides).
      frame_every: MJX steps between frames.

    Raises:
      ReplayError: the push is not in the sweep, or the tier is not simulated.
    """
    from mjxfall.sim.outcomes import STATUS_LABELS
    from mjxfall.sim.validate import validate_variants
    from mjxfall.sweep import runner

    if config.tier not in ("validate", "oracle"):
        raise ReplayError(f"tier {config.tier!r}: only simulated tiers (validate, oracle) can be replayed")
    shard, row = _locate(config, int(push_id))
    names, _ = runner.controller_variants(config)
    variant = variant or names[0]
    ctx = runner.context(config, shard.model, shard.scene)
    grid = push_grid(config, shard.model)
    size = config.chunk_size
    pushes = grid.pushes(shard.lo, shard.hi, size)
    objects = runner.scene_objects(config, shard.scene)
    batched = jnp.broadcast_to(jnp.asarray(objects), (size,) + objects.shape)
    planner = ctx.planner_configs[shard.variant]
    # Every step recorded (frames taken below): the compiled programs are then the same for any frame rate.
    rcfg = runner.rollout_config(config, ctx.robot, planner, record_qpos=True, record_every=1)
    val = validate_variants(ctx.mx, ctx.robot, pushes, batched, rcfg, planner, ctx.params, variants=(variant,))[variant]
    val = jax.device_get(val)
    dt = float(ctx.robot.mj_model.opt.timestep)
    step = dt * frame_every
    base_path = np.asarray(val.pass1.qpos_path[row])[::frame_every]
    n_frames = base_path.shape[0]
    times = np.arange(n_frames) * step
    base_frames = base_path.copy()  # a stopped rollout keeps its last state: the frames after it repeat it
    control_time = float(val.pass1.control_time[row]) if bool(val.control_triggered[row]) else float("nan")
    ctrl_frames = base_frames.copy()
    if variant != "none" and np.isfinite(control_time) and val.pass2.qpos_path is not None:
        p2 = np.asarray(val.pass2.qpos_path[row])[::frame_every]
        start = int(np.ceil(control_time / step - 1e-6))
        # pass 2's frame j is at control_time + j * step; take the one nearest each frame time after the trigger.
        for f in range(start, n_frames):
            j = int(round((times[f] - control_time) / step))
            ctrl_frames[f] = p2[min(max(j, 0), p2.shape[0] - 1)]
    label = lambda s: STATUS_LABELS[int(s)]  # noqa: E731
    return Replay(
        push_id=int(push_id),
        variant=variant,
        times=times,
        baseline_qpos=base_frames,
        controller_qpos=ctrl_frames,
        baseline_status=label(val.baseline.status[row]),
        controller_status=label(val.controller.status[row]),
        baseline_hit=bool(val.baseline.hit[row]),
        controller_hit=bool(val.controller.hit[row]),
        baseline_touchdown_s=float(val.baseline.touchdown_time[row]),
        controller_touchdown_s=float(val.controller.touchdown_time[row]),
        control_time_s=control_time,
    )


def matches_row(replay: Replay, row) -> bool:
    """The replay is the row it replays: same statuses and hits, touchdowns within one step (5 ms)."""
    def close(a, b):
        a, b = float(a), float(b)
        return (np.isnan(a) and np.isnan(b)) or abs(a - b) <= 0.0051

    ok = (replay.baseline_status == row["baseline_status"] and replay.baseline_hit == bool(row["baseline_hit"])
          and close(replay.baseline_touchdown_s, row["baseline_touchdown_time_s"]))
    if replay.variant != "none":
        ok = ok and (replay.controller_status == row["controller_status"]
                     and replay.controller_hit == bool(row["controller_hit"])
                     and close(replay.controller_touchdown_s, row["controller_touchdown_time_s"]))
    return ok


__all__ = ["Replay", "ReplayError", "matches_row", "replay_push"]
