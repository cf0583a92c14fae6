"""The grid of a resolved sweep, cut into independent, idempotent shards (DESIGN 8).

The scenarios are the product model x scene x planner variant x pushes,
pushes being direction x force x duration x height x push time (x walking
speed, with ``controller.pre_fall = "walk"``), in that order, the last
fastest. ``push_id`` numbers the scenarios in this order. A shard is one
(model, scene, variant) and a run of at most ``chunk_size`` consecutive
pushes; its id and file name follow from the config alone, so any process
can run any shard and the dataset does not depend on who ran what.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjxfall.sweep.config import WALK, ResolvedSweep, walk_speeds
from mjxfall.sweep.plan_tier import PushGrid


@dataclasses.dataclass(frozen=True)
class Shard:
    """One unit of work: pushes ``[lo, hi)`` of one (model, scene, planner variant).

    Attributes:
      model, scene, variant: indices into the resolved config's lists.
      chunk: the chunk number within that combination.
      lo, hi: push indices (within the push grid).
      model_name, scene_name, variant_name: their names (the hive partitions).
    """

    model: int
    scene: int
    variant: int
    chunk: int
    lo: int
    hi: int
    model_name: str
    scene_name: str
    variant_name: str

    @property
    def id(self) -> str:
        return f"{self.model_name}/{self.scene_name}/{self.variant_name}/{self.chunk:05d}"

    @property
    def partitions(self) -> dict[str, str]:
        return {"model": self.model_name, "scene": self.scene_name, "planner_variant": self.variant_name}

    @property
    def relpath(self) -> str:
        """Hive-partitioned file path inside the dataset folder."""
        parts = "/".join(f"{k}={v}" for k, v in self.partitions.items())
        return f"{parts}/part-{self.chunk:05d}.parquet"

    @property
    def size(self) -> int:
        return self.hi - self.lo


def push_grid(config: ResolvedSweep, model: int = 0) -> PushGrid:
    """The push axes of a resolved config for one model (heights default to its CoM height), jittered; with
    ``"walk"`` each push's ``variant`` is its walking speed's index (``config.walk_speeds``)."""
    g = config.grid
    heights = g.heights_m or [config.models[model].com_height_m]
    n_variants = len(walk_speeds(config)) if config.controller.pre_fall == WALK else None
    grid = PushGrid.product(g.directions_deg, g.forces_n, g.durations_s, heights, g.push_times_s, n_variants)
    jd, jf = float(g.direction_jitter_deg), float(g.force_jitter_n)
    if jd > 0 or jf > 0:
        rng = np.random.default_rng(int(config.sweep.seed))
        n = len(grid)
        d_noise = rng.uniform(-jd, jd, n) if jd > 0 else np.zeros(n)
        f_noise = rng.uniform(-jf, jf, n) if jf > 0 else np.zeros(n)
        grid = dataclasses.replace(grid, direction_deg=grid.direction_deg + d_noise, force_n=grid.force_n + f_noise)
    return grid


def plan_shards(config: ResolvedSweep) -> list[Shard]:
    """Every shard of the sweep, in push_id order (deterministic)."""
    n = config.grid.n_pushes
    size = config.chunk_size
    out = []
    for mi, m in enumerate(config.models):
        for si, s in enumerate(config.scenes):
            for vi, v in enumerate(config.planner_variants):
                for chunk, lo in enumerate(range(0, n, size)):
                    out.append(Shard(mi, si, vi, chunk, lo, min(lo + size, n), m.name, s.name, v.name))
    return out


def first_push_id(config: ResolvedSweep, shard: Shard) -> int:
    """push_id of the shard's first push."""
    n_s = len(config.scenes)
    n_v = len(config.planner_variants)
    return ((shard.model * n_s + shard.scene) * n_v + shard.variant) * config.grid.n_pushes + shard.lo


__all__ = ["Shard", "first_push_id", "plan_shards", "push_grid"]
