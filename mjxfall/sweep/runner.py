"""Running shards: ``run_shard(config, shard, out_dir) -> path``, a pure function of its inputs.

Each shard rebuilds (once per process, cached) the robot, the MJX model and
the parameters of its (model, planner variant), runs one fixed-size batch
(the last chunk padded by repeating its last push, so one compiled program
serves every chunk), turns the results into one row per push and writes its
Parquet file atomically. Running a shard twice writes the same rows.

Tiers (cumulative): ``plan`` runs the pendulum planner on the impulse-push
state (``mjxfall.kernels.push.plan_push``); ``validate`` runs
``mjxfall.sim.validate.validate`` (MJX pass 1 = the no-controller baseline,
the planner on the latched control-trigger states, MJX pass 2 = the plan
executed); ``oracle`` adds ``mjxfall.sim.oracle.oracle`` (every candidate
simulated) beside the planner's choice.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib
import time
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from mjxfall import store
from mjxfall.kernels.push import plan_push
from mjxfall.kernels.strategies import Strategy
from mjxfall.sweep.devices import enable_compilation_cache, shard_batch
from mjxfall.sweep.grid import Shard, first_push_id, push_grid
from mjxfall.sweep.sweep_config import ResolvedSweep, model_spec_path

LABELS = np.array([s.label for s in Strategy])
STATUS = np.array(store.STATUS_LABELS)

#: Timing of the last run_shard call in this process: {"seconds", "first_call"} (for progress reports).
LAST_TIMING: dict = {}


def enable_compile_cache(path: Optional[str] = None) -> Optional[str]:
    """JAX's persistent compilation cache, on (``mjxfall.sweep.devices.enable_compilation_cache``)."""
    target = enable_compilation_cache(path)
    return None if target is None else str(target)


# --------------------------------------------------------------------------
# Per-process context


@dataclasses.dataclass
class _Context:
    robot: object
    mx: object
    params: object
    planner_configs: list
    rollout_configs: list
    seen: set


_CONTEXTS: dict = {}


def _planner_config(variant: dict, reach_factor: float):
    from mjxfall.sweep.config import PlannerSettings

    fields = {k: v for k, v in variant.items() if k != "name"}
    return PlannerSettings(**fields).to_config(reach_factor)


@functools.lru_cache(maxsize=None)
def _load_robot(spec_path: str, mtime_ns: int):
    """The robot of a spec file, loaded once per file version in a process.

    The robot is a static argument of the compiled MJX passes, compared by
    identity: sweeps of different configs in one process (a notebook, a Ray
    worker, the tests) reuse the compiled programs only if they share it.
    """
    from mjxfall.robot import load_robot

    return load_robot(None, spec_path)


@functools.lru_cache(maxsize=None)
def _mjx_model(robot):
    from mujoco import mjx

    return mjx.put_model(robot.mj_model)


def context(config: ResolvedSweep, model: int, scene: int) -> _Context:
    key = (config.sha256, model, scene)
    ctx = _CONTEXTS.get(key)
    if ctx is not None:
        return ctx
    spec = model_spec_path(config, model).resolve()
    robot = _load_robot(str(spec), spec.stat().st_mtime_ns)
    mx = _mjx_model(robot) if config.tier in ("validate", "oracle") else None
    reach = float(config.data["scenes"][scene]["reach_factor"])
    planners = [_planner_config(v, reach) for v in config.data["planner_variants"]]
    rollouts = []
    if mx is not None:
        from mjxfall.sim.rollout import make_rollout_config

        r = config.data["rollout"]
        rollouts = [
            make_rollout_config(
                robot.mj_model.opt.timestep,
                horizon=r["horizon_s"],
                touchdown_margin=r["touchdown_margin_s"],
                max_inclination_deg=r["max_inclination_deg"],
                planner=p,
            )
            for p in planners
        ]
    ctx = _Context(robot, mx, robot.planner_params(), planners, rollouts, set())
    _CONTEXTS[key] = ctx
    return ctx


def scene_objects(config: ResolvedSweep, scene: int) -> np.ndarray:
    """(N, 4) world rows [x, y, r, height] (N >= 1: an empty scene gets one padding row r = 0)."""
    objs = config.data["scenes"][scene]["objects"]
    rows = [[o["x"], o["y"], o["radius"], o["height"]] for o in objs] or [[0.0, 0.0, 0.0, 0.0]]
    return np.asarray(rows, np.float32)


def _place(tree):
    """A chunk's inputs over every local device (``shard_batch``; untouched on one device)."""
    return shard_batch(tree)


_plan_kernel = jax.jit(jax.vmap(plan_push, in_axes=(0, None, None, None)))


# --------------------------------------------------------------------------
# Rows


def _deg(x):
    return np.degrees(np.asarray(x, np.float64))


def _plan_columns(plan, active, control_time) -> dict:
    """The planner's columns of a batch (host arrays), masked where there is no plan."""
    cands = plan.candidates
    score = np.asarray(plan.predicted_score, np.float64)
    na_score = np.asarray(cands.score[:, 0], np.float64)
    nan = np.nan
    return {
        "n_safe_regions": np.where(active, plan.regions.valid.sum(axis=-1), 0).astype(np.int32),
        "unavoidable": plan.unavoidable.astype(bool) & active,
        "strategy": np.where(active, LABELS[plan.strategy], ""),
        "chosen_candidate": np.where(active, plan.chosen, -1).astype(np.int32),
        "step_target_x_m": np.where(active, plan.step_target[:, 0], nan),
        "step_target_y_m": np.where(active, plan.step_target[:, 1], nan),
        "predicted_direction_deg": np.where(active, _deg(plan.predicted_direction), nan),
        "predicted_time_s": np.where(active, control_time + plan.predicted_time, nan),
        "predicted_score": np.where(active, score, nan),
        "predicted_safe": active & (score <= 1.0),
        "na_direction_deg": np.where(active, _deg(cands.direction[:, 0]), nan),
        "na_score": np.where(active, na_score, nan),
        "na_predicted_safe": active & (na_score <= 1.0),
        "partial_shaping": plan.partial_shaping.astype(bool) & active,
        "desired_direction_deg": np.where(active, _deg(plan.desired_direction), nan),
        "candidate_direction_deg": list(_deg(cands.direction).astype(np.float32)),
        "candidate_score": list(np.asarray(cands.score, np.float32)),
        "candidate_valid": list(np.asarray(cands.valid, bool) & active[:, None]),
    }


def _outcome_columns(prefix: str, o, names: list[str]) -> dict:
    hit_obj = np.asarray(o.hit_object, np.int32)
    named = np.array(list(names) + [""], dtype=object)
    return {
        f"{prefix}_status": STATUS[np.asarray(o.status)],
        f"{prefix}_fell": np.asarray(o.fell, bool),
        f"{prefix}_safe": np.asarray(o.safe, bool) & (np.asarray(o.status) != 2),
        f"{prefix}_hit": np.asarray(o.hit, bool),
        f"{prefix}_hit_object": hit_obj,
        f"{prefix}_hit_object_name": named[np.where(hit_obj >= 0, np.minimum(hit_obj, len(names)), len(names))].astype(str),
        f"{prefix}_hit_time_s": np.asarray(o.hit_time, np.float64),
        f"{prefix}_touchdown_time_s": np.asarray(o.touchdown_time, np.float64),
        f"{prefix}_direction_deg": _deg(o.actual_direction),
    }


def _push_columns(grid, lo, hi) -> dict:
    return {
        "push_direction_deg": grid.direction_deg[lo:hi].astype(np.float64),
        "push_force_n": grid.force_n[lo:hi].astype(np.float64),
        "push_duration_s": grid.duration_s[lo:hi].astype(np.float64),
        "push_height_m": grid.height_m[lo:hi].astype(np.float64),
    }


def plan_tier_rows(result, count: int) -> dict:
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
    cols.update(_plan_columns(host.plan, falls, np.asarray(trig.control_time, np.float64)))
    return cols


def validate_rows(val, count: int, names: list[str]) -> dict:
    host = jax.tree.map(lambda a: np.asarray(a)[:count], (val.baseline, val.controller, val.plan, val.control_triggered,
                                                          val.rescued, val.harmed, val.prediction_error,
                                                          val.pass1.fall_triggered, val.pass1.fall_time,
                                                          val.pass1.control_time, val.pass1.steady))
    base, ctrl, plan, trig, rescued, harmed, err, fall, fall_t, ctrl_t, steady = host
    trig = trig.astype(bool)
    control_time = np.asarray(ctrl_t, np.float64)
    cols = {
        "fall_triggered": fall.astype(bool),
        "fall_trigger_time_s": np.where(fall, fall_t, np.nan).astype(np.float64),
        "control_triggered": trig,
        "control_trigger_time_s": np.where(trig, control_time, np.nan),
        "steady": steady.astype(bool) & trig,
    }
    cols.update(_plan_columns(plan, trig, control_time))
    cols.update(_outcome_columns("baseline", base, names))
    cols.update(_outcome_columns("controller", ctrl, names))
    # mjxfall.sim.validate's definitions (a caught fall is harmless), never for a diverged rollout.
    ok = (cols["controller_status"] != "diverged") & (cols["baseline_status"] != "diverged")
    cols["rescued"] = rescued.astype(bool) & ok
    cols["harmed"] = harmed.astype(bool) & ok
    cols["prediction_error_deg"] = _deg(err)
    return cols


def oracle_rows(res, count: int, active: np.ndarray) -> dict:
    """The oracle's columns (``mjxfall.sim.oracle.OracleResult``, host arrays)."""
    host = jax.tree.map(lambda a: np.asarray(a)[:count], res)
    valid = np.asarray(host.candidate_valid, bool)
    harmless = np.asarray(host.candidate_harmless, bool) & valid
    best = np.asarray(host.best, np.int32)
    has = best >= 0
    target = np.asarray(host.best_step_target, np.float64)
    return {
        "oracle_n_valid": valid.sum(axis=1).astype(np.int32),
        "oracle_n_safe": harmless.sum(axis=1).astype(np.int32),
        "oracle_any_safe": np.asarray(host.any_safe, bool),
        "oracle_best_candidate": best,
        "oracle_best_strategy": np.where(has, LABELS[np.clip(np.asarray(host.best_strategy), 0, len(LABELS) - 1)], ""),
        "oracle_step_target_x_m": np.where(has, target[:, 0], np.nan),
        "oracle_step_target_y_m": np.where(has, target[:, 1], np.nan),
        "oracle_best_safe": np.asarray(host.best_safe, bool),
        "planner_choice_safe": np.asarray(host.planner_choice_safe, bool) & active,
        "oracle_candidate_direction_deg": list(_deg(host.candidate_direction).astype(np.float32)),
        "oracle_candidate_score": list(np.asarray(host.candidate_score, np.float32)),
        "oracle_candidate_safe": list(harmless),
        "oracle_candidate_hit": list(np.asarray(host.candidate_hit, bool) & valid),
    }


# --------------------------------------------------------------------------
# One shard


def shard_metadata(config: ResolvedSweep, shard: Shard) -> dict:
    return {
        "format": 1,
        "config": config.data,
        "config_sha256": config.sha256,
        "tier": config.tier,
        "shard": shard.id,
        "versions": store.versions(),
        "device": store.device_info(),
    }


def compute_shard(config: ResolvedSweep, shard: Shard) -> pd.DataFrame:
    """The rows of one shard (no I/O)."""
    ctx = context(config, shard.model, shard.scene)
    grid = push_grid(config.data, shard.model)
    size = config.chunk_size
    pushes = _place(grid.pushes(shard.lo, shard.hi, size))
    objects = scene_objects(config, shard.scene)
    names = [o["name"] for o in config.data["scenes"][shard.scene]["objects"]]
    planner = ctx.planner_configs[shard.variant]
    n = shard.size
    if config.tier == "plan":
        rows = jnp.asarray(objects[:, :3])
        result = jax.block_until_ready(_plan_kernel(pushes, rows, ctx.params, planner))
        cols = plan_tier_rows(result, n)
    else:
        from mjxfall.sim.validate import validate

        batched = _place(jnp.broadcast_to(jnp.asarray(objects), (size,) + objects.shape))
        rollout_config = ctx.rollout_configs[shard.variant]
        variants = config.data["grid"].get("controller_variants") or []
        if variants:
            from mjxfall.sim.validate import validate_variants

            vals = validate_variants(ctx.mx, ctx.robot, pushes, batched, rollout_config, planner, ctx.params,
                                     variants=tuple(variants))
            vals = [jax.block_until_ready(vals[v]) for v in variants]
        else:
            vals = [jax.block_until_ready(validate(ctx.mx, ctx.robot, pushes, batched, rollout_config, planner,
                                                   ctx.params))]
        per_variant = []
        for val in vals:
            cols = validate_rows(val, n, names)
            if config.tier == "oracle":
                from mjxfall.sim.oracle import oracle

                res = oracle(ctx.mx, ctx.robot, pushes, batched, val, rollout_config, planner)
                cols.update(oracle_rows(res, n, cols["control_triggered"]))
            per_variant.append(cols)
        if variants:  # rows (push, variant), the variant fastest; push_id is the push's
            cols = {k: _interleave([c[k] for c in per_variant]) for k in per_variant[0]}
            cols["controller_variant"] = np.tile(np.asarray(variants, dtype=object), n)
            start_id = first_push_id(config, shard)
            ids = np.repeat(np.arange(start_id, start_id + n, dtype=np.int64), len(variants))
            push_cols = {k: np.repeat(v, len(variants)) for k, v in _push_columns(grid, shard.lo, shard.hi).items()}
            return pd.DataFrame({"push_id": ids, "shard": np.full(len(ids), shard.id, dtype=object), **push_cols,
                                 **cols})
        cols = per_variant[0]
    start_id = first_push_id(config, shard)
    frame = pd.DataFrame(
        {
            "push_id": np.arange(start_id, start_id + n, dtype=np.int64),
            "shard": np.full(n, shard.id, dtype=object),
            **_push_columns(grid, shard.lo, shard.hi),
            **cols,
        }
    )
    return frame


def _interleave(arrays: list):
    """[a (n,), b (n,)] -> (a0, b0, a1, b1, ...); lists of arrays stay lists."""
    if isinstance(arrays[0], list):
        return [x for group in zip(*arrays) for x in group]
    return np.stack([np.asarray(a) for a in arrays], axis=1).reshape((-1,) + np.asarray(arrays[0]).shape[1:])


def extra_columns(config: ResolvedSweep) -> list:
    if config.data["grid"].get("controller_variants") and config.tier != "plan":
        return [store.Column("controller_variant", store.pa.string(), "",
                             "controller variant (mjxfall.sim.validate.CONTROLLER_VARIANTS): none, placement, "
                             "partial, all; rows (push_id, controller_variant)")]
    return []


def run_shard(config: ResolvedSweep, shard: Shard, out_dir) -> pathlib.Path:
    """Compute one shard and write its Parquet file atomically; returns the file's path."""
    enable_compile_cache()
    ctx = context(config, shard.model, shard.scene)
    key = (shard.variant, config.tier)
    first = key not in ctx.seen
    tick = time.perf_counter()
    frame = compute_shard(config, shard)
    seconds = time.perf_counter() - tick
    ctx.seen.add(key)
    LAST_TIMING.clear()
    LAST_TIMING.update(seconds=seconds, first_call=first, pushes=shard.size)
    return store.write_shard(out_dir, shard.relpath, frame, config.tier, shard_metadata(config, shard),
                             extra=extra_columns(config))


def oracle_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("mjxfall.sim.oracle") is not None


__all__ = ["compute_shard", "enable_compile_cache", "run_shard", "scene_objects"]
