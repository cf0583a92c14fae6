"""Running shards: ``compute_shard(config, shard) -> rows`` and ``run_shard(config, shard, sink) -> path``.

Each shard rebuilds (once per process, cached) the robot, the MJX model and
the parameters of its (model, planner variant), runs one fixed-size batch
(the last chunk padded by repeating its last push, so one compiled program
serves every chunk) and turns the results into one row per push
(:func:`compute_shard`, a pure function of the resolved config and the
shard: running a shard twice gives the same rows). :func:`run_shard` hands
the rows to a :class:`ShardSink`, which writes the shard's file atomically:
``mjxfall.store.Dataset`` (the sweep layer does not import the store; the
CLI passes it in).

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
import os
import pathlib
import time
from typing import Callable, Optional, Protocol

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from mjxfall.kernels.push import plan_push
from mjxfall.sim import executables, program_memory
from mjxfall.sim.outcomes import STATUS_LABELS
from mjxfall.sweep.config import WALK, ConfigError, ResolvedSweep, model_spec_path
from mjxfall.sweep.devices import enable_compilation_cache, log_compiles_from_env, rollout_slots, shard_batch
from mjxfall.sweep.grid import Shard, first_push_id, push_grid
from mjxfall.sweep.plan_tier import STRATEGY_LABELS as LABELS
from mjxfall.sweep.plan_tier import plan_tier_columns, planner_columns

STATUS = np.array(STATUS_LABELS)
#: The folder of the compilation cache that keeps the MJX passes' whole executables.
EXECUTABLES_FOLDER = "executables"
#: ``MJXFALL_EXECUTABLES=0`` keeps them out (the compilation cache stays on).
EXECUTABLES_ENV = "MJXFALL_EXECUTABLES"

#: Timing of the last run_shard call in this process: {"seconds", "first_call"} (for progress reports).
LAST_TIMING: dict = {}


def enable_compile_cache(path: Optional[str] = None) -> Optional[str]:
    """JAX's persistent compilation cache, on (``mjxfall.sweep.devices.enable_compilation_cache``), the
    MJX passes' executables kept in its ``executables`` folder (``mjxfall.sim.executables``), and, where
    ``$MJXFALL_COMPILE_LOG`` names a file, a line there per trace, lowering, compile and cache load."""
    log_compiles_from_env(lambda: "sweep")
    target = enable_compilation_cache(path)
    if target is not None and executables.folder() is None and os.environ.get(EXECUTABLES_ENV, "1") != "0":
        executables.enable(target / EXECUTABLES_FOLDER)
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
    bodies: list


_CONTEXTS: dict = {}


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


def check_models_run_in_mjx(config: ResolvedSweep) -> None:
    """The cheap model checks, before anything is written: every model's nominal pose has its CoM over
    its soles (every tier), and goes into MJX (validate and oracle tiers).

    Raises:
      ConfigError: one line naming the sweep file, the model and the
        problem: the CoM outside the soles and how to fix it, or what MJX
        does not implement (for example a solver, or a pair of geom types
        that collide).
    """
    from mjxfall.sim.model_check import MJX_REFUSALS, refusal_text, support_check

    for i, model in enumerate(config.models):
        spec = model_spec_path(config, i).resolve()
        robot = _load_robot(str(spec), spec.stat().st_mtime_ns)
        support = support_check(robot.planner_params())
        if not support.ok:
            raise ConfigError(f"{config.source}: grid.models[{i}]: model '{model.name}': {support.name}: "
                              f"{support.value}; fix: {support.fix}")
        if config.tier not in ("validate", "oracle"):
            continue
        try:
            _mjx_model(robot)
        except MJX_REFUSALS as exc:
            raise ConfigError(f"{config.source}: grid.models[{i}]: model '{model.name}' cannot run in MJX "
                              f"(mujoco.mjx.put_model: {refusal_text(exc)}); the {config.tier} tier needs "
                              f"it, the plan tier does not") from None
        if config.sim.impl == "warp":
            from mjxfall.sim.engine import warp_engine

            try:
                warp_engine(robot, 1)  # put_model(impl="warp") and a one-world Data
            except MJX_REFUSALS as exc:
                raise ConfigError(f"{config.source}: sim.impl: model '{model.name}' cannot run in MJX's Warp "
                                  f"implementation (mujoco.mjx.put_model(impl='warp'): {refusal_text(exc)}); "
                                  f"use impl = 'jax'") from None


def context(config: ResolvedSweep, model: int, scene: int) -> _Context:
    key = (config.sha256, model, scene)
    ctx = _CONTEXTS.get(key)
    if ctx is not None:
        return ctx
    spec = model_spec_path(config, model).resolve()
    robot = _load_robot(str(spec), spec.stat().st_mtime_ns)
    mx = _mjx_model(robot) if config.tier in ("validate", "oracle") else None
    reach = float(config.scenes[scene].reach_factor)
    params = robot.planner_params()
    planners = [v.to_config(reach, params) for v in config.planner_variants]
    rollouts = []
    if mx is not None:
        rollouts = [rollout_config(config, robot, p) for p in planners]
    ctx = _Context(robot, mx, params, planners, rollouts, set(), body_names(robot))
    _CONTEXTS[key] = ctx
    return ctx


def rollout_config(config: ResolvedSweep, robot, planner, **record):
    """The RolloutConfig of a resolved sweep's ``[rollout]`` table for one robot and planner variant.

    Its ``slots`` are ``devices.rollout_slots`` of the chunk (no refill where ``record`` asks for paths); its
    ``pre_fall`` the sweep's ``[controller] pre_fall`` (``config.pre_fall_of``); its ``impl`` ``[sim] impl``.
    ``max_time_s`` counts from the push: the cap is the latest push time plus it.
    """
    from mjxfall.sim.rollout import make_rollout_config
    from mjxfall.sweep.config import pre_fall_of

    r = config.rollout
    return make_rollout_config(
        robot.mj_model.opt.timestep,
        horizon=r.horizon_s,
        max_time=r.max_time_s + max(config.grid.push_times_s),
        rest_radius=r.rest_radius_m,
        rest_angle_deg=r.rest_angle_deg,
        rest_time=r.rest_time_s,
        standing_band=r.standing_band,
        max_inclination_deg=r.max_inclination_deg,
        planner=planner,
        slots=0 if record else rollout_slots(config.chunk_size),
        pre_fall=pre_fall_of(config, robot),
        impl=config.sim.impl,
        **record,
    )


def controller_variants(config: ResolvedSweep) -> tuple[list[str], bool]:
    """The controller variants a validate/oracle shard runs, and whether rows carry a ``controller_variant`` column."""
    if config.grid.controller_variants:
        return list(config.grid.controller_variants), True
    return [config.controller.variant], False


def scene_objects(config: ResolvedSweep, scene: int) -> np.ndarray:
    """(N, 4) world rows [x, y, r, height] (N >= 1: an empty scene gets one padding row r = 0)."""
    objs = config.scenes[scene].objects
    rows = [[o.x, o.y, o.radius, o.height] for o in objs] or [[0.0, 0.0, 0.0, 0.0]]
    return np.asarray(rows, np.float32)


def _place(tree):
    """A chunk's inputs over every local device (``shard_batch``; untouched on one device)."""
    return shard_batch(tree)


_plan_kernel = jax.jit(jax.vmap(plan_push, in_axes=(0, None, None, None)))


# --------------------------------------------------------------------------
# Rows


def _deg(x):
    return np.degrees(np.asarray(x, np.float64))


def _names(labels: list[str], index: np.ndarray) -> np.ndarray:
    """``labels[index]`` where ``index`` >= 0, else ""."""
    named = np.array(list(labels) + [""], dtype=object)
    index = np.asarray(index, np.int64)
    return named[np.where((index >= 0) & (index < len(labels)), index, len(labels))].astype(str)


def _outcome_columns(prefix: str, o, names: list[str], bodies: list[str]) -> dict:
    status = np.asarray(o.status)
    return {
        f"{prefix}_status": STATUS[status],
        f"{prefix}_fell": np.asarray(o.fell, bool),
        f"{prefix}_caught": np.asarray(o.caught, bool),
        f"{prefix}_safe": np.asarray(o.safe, bool),
        f"{prefix}_harmless": np.asarray(o.harmless, bool),
        f"{prefix}_hit": np.asarray(o.hit, bool),
        f"{prefix}_hit_object": np.asarray(o.hit_object, np.int32),
        f"{prefix}_hit_object_name": _names(names, o.hit_object),
        f"{prefix}_hit_body_name": _names(bodies, o.hit_body),
        f"{prefix}_hit_time_s": np.asarray(o.hit_time, np.float64),
        f"{prefix}_hit_speed_mps": np.asarray(o.hit_speed, np.float64),
        f"{prefix}_hit_energy_j": np.asarray(o.hit_energy, np.float64),
        f"{prefix}_touchdown_time_s": np.asarray(o.touchdown_time, np.float64),
        f"{prefix}_direction_deg": _deg(o.actual_direction),
        f"{prefix}_end_time_s": np.asarray(o.end_time, np.float64),
        f"{prefix}_at_rest": np.asarray(o.at_rest, bool),
    }


def body_names(robot) -> list[str]:
    """The MuJoCo body names of a robot's model, by body id."""
    import mujoco

    m = robot.mj_model
    return [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}" for b in range(m.nbody)]


def _push_columns(grid, lo, hi) -> dict:
    return {
        "push_direction_deg": grid.direction_deg[lo:hi].astype(np.float64),
        "push_force_n": grid.force_n[lo:hi].astype(np.float64),
        "push_duration_s": grid.duration_s[lo:hi].astype(np.float64),
        "push_height_m": grid.height_m[lo:hi].astype(np.float64),
        "push_time_s": (np.zeros(hi - lo) if grid.start_s is None else grid.start_s[lo:hi]).astype(np.float64),
    }


#: ``support_at_push`` labels by [left, right] contact.
SUPPORT_LABELS = {(True, True): "double", (True, False): "left", (False, True): "right", (False, False): "none"}


def support_labels(contact) -> np.ndarray:
    """(B,) "double" | "left" | "right" | "none" of (B, 2) [left, right] soles on the floor."""
    contact = np.asarray(contact, bool).reshape(-1, 2)
    return np.array([SUPPORT_LABELS[(bool(a), bool(b))] for a, b in contact], dtype=object)


def gait_columns(config: ResolvedSweep, robot, grid, lo: int, hi: int) -> dict:
    """The ``"walk"`` sweep's columns of pushes [lo, hi): the walking speed and where the gait's next footstep
    would have been (the plan's first step landing after the push begins: foot, sole centre, world x-y)."""
    from mjxfall.sim.walking import planned_next_footstep
    from mjxfall.sweep.config import walk_plans, walk_speeds

    speeds = np.asarray(walk_speeds(config), np.float64)
    plans = walk_plans(config, robot)
    variant = grid.variant[lo:hi]
    x, y, foot = np.full(hi - lo, np.nan), np.full(hi - lo, np.nan), np.full(hi - lo, "", dtype=object)
    for i, (v, t) in enumerate(zip(variant, grid.start_s[lo:hi])):
        step = planned_next_footstep(plans[int(v)], robot, float(t))
        if step is not None:
            foot[i] = ("left", "right")[step[0]]
            x[i], y[i] = step[1]
    return {"walk_speed_mps": speeds[variant], "gait_next_step_foot": foot, "gait_next_step_x_m": x,
            "gait_next_step_y_m": y}


def validate_rows(val, count: int, names: list[str], bodies: list[str]) -> dict:
    host = jax.tree.map(lambda a: np.asarray(a)[:count], (val.baseline, val.controller, val.plan, val.control_triggered,
                                                          val.rescued, val.harmed, val.prediction_error,
                                                          val.na_prediction_error, val.pass1.fall_triggered,
                                                          val.pass1.fall_time, val.pass1.control_time, val.pass1.steady))
    base, ctrl, plan, trig, rescued, harmed, err, na_err, fall, fall_t, ctrl_t, steady = host
    trig = trig.astype(bool)
    control_time = np.asarray(ctrl_t, np.float64)
    cols = {
        "fall_triggered": fall.astype(bool),
        "fall_trigger_time_s": np.where(fall, fall_t, np.nan).astype(np.float64),
        "control_triggered": trig,
        "control_trigger_time_s": np.where(trig, control_time, np.nan),
        "steady": steady.astype(bool) & trig,
        "support_at_push": support_labels(np.asarray(val.pass1.contact_at_push)[:count]),
        "support_at_control": np.where(trig, support_labels(np.asarray(val.pass1.planner_state.in_contact)[:count]),
                                       ""),
    }
    cols.update(planner_columns(plan, trig, control_time))
    cols.update(_outcome_columns("baseline", base, names, bodies))
    cols.update(_outcome_columns("controller", ctrl, names, bodies))
    cols["rescued"] = rescued.astype(bool)
    cols["harmed"] = harmed.astype(bool)
    cols["prediction_error_deg"] = _deg(err)
    cols["na_prediction_error_deg"] = _deg(na_err)
    return cols


def oracle_rows(res, count: int) -> dict:
    """The oracle's columns (``mjxfall.sim.oracle.OracleResult``, host arrays)."""
    from mjxfall.sim.oracle import rejection_label

    host = jax.tree.map(lambda a: np.asarray(a)[:count], res)
    simulated = np.asarray(host.simulated, bool)
    best = np.asarray(host.best, np.int32)
    has = best >= 0
    rows = np.arange(len(best))
    target = np.asarray(host.best_step_target, np.float64)
    status = np.asarray(host.status)
    status_text = np.where(status >= 0, STATUS[np.clip(status, 0, len(STATUS) - 1)], "")
    rejected = np.vectorize(rejection_label, otypes=[object])(host.rejected) if host.rejected.size else \
        np.zeros(host.rejected.shape, object)
    return {
        "oracle_n_simulated": simulated.sum(axis=1).astype(np.int32),
        "oracle_n_planner_valid": np.asarray(host.planner_valid, bool).sum(axis=1).astype(np.int32),
        "oracle_n_harmless": np.asarray(host.harmless, bool).sum(axis=1).astype(np.int32),
        "oracle_any_harmless": np.asarray(host.any_harmless, bool),
        "rescuable": np.asarray(host.rescuable, bool),
        "oracle_best_candidate": best,
        "oracle_best_strategy": np.where(has, LABELS[np.clip(np.asarray(host.best_strategy), 0, len(LABELS) - 1)], ""),
        "oracle_step_target_x_m": np.where(has, target[:, 0], np.nan),
        "oracle_step_target_y_m": np.where(has, target[:, 1], np.nan),
        "oracle_best_harmless": np.asarray(host.best_harmless, bool),
        "oracle_best_rejected": np.where(has, rejected[rows, np.maximum(best, 0)], "").astype(str),
        "planner_choice_harmless": np.asarray(host.planner_choice_harmless, bool),
        "planner_regret": np.asarray(host.regret, bool),
        "oracle_candidate_status": [list(map(str, r)) for r in status_text],
        "oracle_candidate_direction_deg": list(_deg(host.direction).astype(np.float32)),
        "oracle_candidate_score": list(np.asarray(host.score, np.float32)),
        "oracle_candidate_harmless": list(np.asarray(host.harmless, bool)),
        "oracle_candidate_hit": list(np.asarray(host.hit, bool)),
        "oracle_candidate_rejected": [list(map(str, r)) for r in rejected],
    }


# --------------------------------------------------------------------------
# One shard


def compute_shard(config: ResolvedSweep, shard: Shard,
                  on_stage: Optional[Callable[[str], None]] = None) -> pd.DataFrame:
    """The rows of one shard (no I/O).

    ``on_stage`` hears what the shard waits on next (the stall watchdog's
    progress, :mod:`mjxfall.sweep.watchdog`).
    """
    on_stage = on_stage or (lambda stage: None)
    program_memory.release_if_crowded()
    ctx = context(config, shard.model, shard.scene)
    grid = push_grid(config, shard.model)
    size = config.chunk_size
    pushes = _place(grid.pushes(shard.lo, shard.hi, size))
    objects = scene_objects(config, shard.scene)
    names = config.scenes[shard.scene].object_names
    planner = ctx.planner_configs[shard.variant]
    n = shard.size
    if config.tier == "plan":
        on_stage(f"the planner ({n} pushes)")
        rows = jnp.asarray(objects[:, :3])
        result = jax.block_until_ready(_plan_kernel(pushes, rows, ctx.params, planner))
        cols = plan_tier_columns(result, n)
    else:
        from mjxfall.sim.controller import controller_for
        from mjxfall.sim.oracle import oracle
        from mjxfall.sim.validate import validate_variants

        batched = _place(jnp.broadcast_to(jnp.asarray(objects), (size,) + objects.shape))
        rollout_config = ctx.rollout_configs[shard.variant]
        variants, as_column = controller_variants(config)
        gait = gait_columns(config, ctx.robot, grid, shard.lo, shard.hi) if config.controller.pre_fall == WALK else {}
        on_stage(f"MJX validation ({n} pushes: pass 1, the planner, pass 2 of {', '.join(variants)})")
        vals = validate_variants(ctx.mx, ctx.robot, pushes, batched, rollout_config, planner, ctx.params,
                                 variants=tuple(variants))
        per_variant = []
        for name in variants:
            val = jax.block_until_ready(vals[name])
            cols = validate_rows(val, n, names, ctx.bodies)
            if config.tier == "oracle":
                def candidate_done(done, total, name=name):
                    left = f"candidate {done + 1} of {total}" if done < total else "its summary"
                    on_stage(f"the oracle ({n} pushes, controller {name}): {left}")

                on_stage(f"the oracle ({n} pushes, controller {name}): its first candidate")
                res = oracle(ctx.mx, ctx.robot, pushes, batched, val, rollout_config, planner,
                             None if name == "none" else controller_for(name, ctx.robot), robot_params=ctx.params,
                             progress=candidate_done)
                cols.update(oracle_rows(res, n))
            per_variant.append(cols)
        if as_column:  # rows (push, variant), the variant fastest; push_id is the push's
            cols = {k: _interleave([c[k] for c in per_variant]) for k in per_variant[0]}
            cols["controller_variant"] = np.tile(np.asarray(variants, dtype=object), n)
            start_id = first_push_id(config, shard)
            ids = np.repeat(np.arange(start_id, start_id + n, dtype=np.int64), len(variants))
            push_cols = {k: np.repeat(v, len(variants)) for k, v in _push_columns(grid, shard.lo, shard.hi).items()}
            push_cols.update({k: np.repeat(v, len(variants)) for k, v in gait.items()})
            return pd.DataFrame({"push_id": ids, "shard": np.full(len(ids), shard.id, dtype=object), **push_cols,
                                 **cols})
        cols = {**per_variant[0], **gait}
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


class ShardSink(Protocol):
    """Where finished shards go (``mjxfall.store.Dataset`` implements it; picklable, for Ray tasks)."""

    def done(self, config: ResolvedSweep, shard: Shard) -> bool:
        """The shard's file of this config exists and is complete."""

    def write(self, config: ResolvedSweep, shard: Shard, frame: pd.DataFrame) -> pathlib.Path:
        """Write the shard's rows atomically; returns the file."""


def run_shard(config: ResolvedSweep, shard: Shard, sink: ShardSink,
              on_stage: Optional[Callable[[str], None]] = None) -> pathlib.Path:
    """Compute one shard and hand its rows to ``sink`` (which writes its file atomically); returns the file.

    ``on_stage`` as in :func:`compute_shard`; it also hears the write.
    """
    enable_compile_cache()
    ctx = context(config, shard.model, shard.scene)
    key = (shard.variant, config.tier)
    first = key not in ctx.seen
    tick = time.perf_counter()
    frame = compute_shard(config, shard, on_stage)
    seconds = time.perf_counter() - tick
    ctx.seen.add(key)
    LAST_TIMING.clear()
    LAST_TIMING.update(seconds=seconds, first_call=first, pushes=shard.size)
    if on_stage is not None:
        on_stage("writing its Parquet file")
    return sink.write(config, shard, frame)


def oracle_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("mjxfall.sim.oracle") is not None


__all__ = ["ShardSink", "check_models_run_in_mjx", "compute_shard", "controller_variants", "enable_compile_cache", "oracle_rows",
           "rollout_config", "run_shard", "scene_objects", "validate_rows"]
