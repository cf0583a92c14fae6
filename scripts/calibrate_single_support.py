"""Measure a robot's single-support figures from an oracle dataset: ``stance_sole_scale`` and ``lift_unload_time``.

The planner's pendulum tips a robot on one foot about that sole's rectangle
(``mjxfall.kernels.planner.robot_polygon``). A robot whose joints are held by
PD is not rigid: on one foot its stance ankle and hip give, and it rolls
about the ankle line before the centre of pressure reaches the sole's side
edge; a lifted foot stops bearing weight before its lift is done. Both make
MJX lifts and steps turn the fall further than a rigid sole predicts.

An oracle-tier dataset holds, for every push, the MJX fall direction of
every candidate (``oracle_candidate_direction_deg``). This script reruns MJX
pass 1 of the dataset's pushes (the latched control-trigger states are the
same, deterministic), evaluates every candidate with the planner over a grid
of the two figures, and prints |predicted - MJX| by strategy kind (median,
p90) for each, with the best setting fitted on the even push directions and
scored on the odd ones (held out) and on all. Only the planner's model
changes, so the dataset's MJX directions stay the ground truth, with one
caveat: the steps' MJX directions are those of the step durations the
dataset's planner gave the executor, so score steps only on a dataset of
the same planner timing (the lifts do not depend on it).

    .venv/bin/python scripts/calibrate_single_support.py sweeps/paper_scene.toml out/paper_scene_oracle

Writes ``out/calibrate_single_support.json``. Put the chosen figures in the
robot spec's ``[planner]`` table.
"""

from __future__ import annotations

import argparse
import itertools
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mjxfall.kernels.angles import wrap_angle  # noqa: E402
from mjxfall.kernels.planner import evaluate_candidates  # noqa: E402
from mjxfall.store import read_dataset, read_manifest  # noqa: E402
from mjxfall.sweep import runner  # noqa: E402
from mjxfall.sweep.config import load_sweep  # noqa: E402
from mjxfall.sweep.grid import push_grid  # noqa: E402

KINDS = {"lifts": slice(1, 3), "steps": slice(3, None)}
FELL = ("fell", "unavoidable")
#: The prediction targets of a strategy kind (|error| median and 90th percentile, deg).
TARGET_MEDIAN_DEG, TARGET_P90_DEG = 5.0, 15.0


def oracle_parser(doc: str, out_name: str) -> argparse.ArgumentParser:
    """The oracle scripts' command line: the sweep TOML, its oracle dataset, ``--out`` (default out/``out_name``)."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("sweep", help="the sweep TOML the oracle dataset was made with")
    ap.add_argument("dataset", help="its oracle-tier dataset folder")
    ap.add_argument("--out", default=str(ROOT / "out" / out_name))
    return ap


def load_oracle(sweep: str, dataset: str, column: str):
    """The sweep's resolved config and its oracle dataset's rows in push order (model 0, scene 0).

    Raises SystemExit(2) after a one-line error where the dataset lacks ``column`` (not the oracle tier) or
    holds another number of pushes than the sweep's grid.
    """
    config = load_sweep(sweep)
    frame = read_dataset(dataset)
    if column not in frame.columns:
        print(f"error: {dataset}: not an oracle-tier dataset (no {column} column)", file=sys.stderr)
        raise SystemExit(2)
    frame = frame.sort_values("push_id").reset_index(drop=True)
    pushes = len(push_grid(config, 0))
    if len(frame) != pushes:
        print(f"error: {dataset}: {len(frame)} rows, but {sweep} has {pushes} pushes", file=sys.stderr)
        raise SystemExit(2)
    return config, frame


def latched_states(config, chunk: int):
    """Pass 1 of the sweep's model 0, scene 0 over its whole grid: (planner states, control triggered, steady)."""
    from mjxfall.sim import rollout

    ctx = runner.context(config, 0, 0)
    grid = push_grid(config, 0)
    objects = runner.scene_objects(config, 0)
    states, triggered, steady = [], [], []
    for lo in range(0, len(grid), chunk):
        hi = min(lo + chunk, len(grid))
        pushes = grid.pushes(lo, hi, chunk)
        batch = jnp.broadcast_to(jnp.asarray(objects), (chunk,) + objects.shape)
        p1 = rollout.pass1(ctx.mx, ctx.robot, pushes, batch, ctx.rollout_configs[0])
        states.append(jax.tree.map(lambda a: np.asarray(a)[: hi - lo], p1.planner_state))
        triggered.append(np.asarray(p1.control_triggered)[: hi - lo])
        steady.append(np.asarray(p1.steady)[: hi - lo])
        print(f"pass 1: {hi} of {len(grid)} pushes", flush=True)
    return jax.tree.map(lambda *a: np.concatenate(a), *states), np.concatenate(triggered), np.concatenate(steady)


_directions = jax.jit(jax.vmap(lambda s, params, planner: evaluate_candidates(s, params, planner).direction,
                              in_axes=(0, None, None)))


def errors(states, params, planner, mjx_direction_deg, usable):
    """|wrap(predicted - MJX)| deg per candidate (NaN where not usable), (B, C)."""
    directions = _directions(states, params, planner)
    err = np.degrees(np.abs(np.asarray(wrap_angle(jnp.asarray(directions) - jnp.deg2rad(mjx_direction_deg)))))
    return np.where(usable, err, np.nan)


def summary(err, rows) -> dict:
    out = {}
    for kind, cols in KINDS.items():
        e = err[rows][:, cols]
        e = e[np.isfinite(e)]
        out[kind] = {"n": int(e.size), "median_deg": float(np.median(e)) if e.size else None,
                     "p90_deg": float(np.percentile(e, 90)) if e.size else None}
    return out


def main(argv=None) -> int:
    ap = oracle_parser(__doc__, "calibrate_single_support.json")
    ap.add_argument("--lengths", type=float, nargs="+", default=[0.6, 0.75, 0.9, 1.0])
    ap.add_argument("--widths", type=float, nargs="+", default=[0.1, 0.2, 0.35, 0.5, 1.0])
    ap.add_argument("--unload", type=float, nargs="+", default=[0.05, 0.075, 0.1, 0.125, 0.15], help="s")
    args = ap.parse_args(argv)
    runner.enable_compile_cache()

    config, frame = load_oracle(args.sweep, args.dataset, "oracle_candidate_direction_deg")
    states, triggered, _ = latched_states(config, config.chunk_size)
    mjx_dir = np.stack(frame["oracle_candidate_direction_deg"].to_numpy())
    status = np.stack(frame["oracle_candidate_status"].to_numpy())
    valid = np.stack(frame["candidate_valid"].to_numpy())
    usable = triggered[:, None] & valid & np.isin(status, FELL) & np.isfinite(mjx_dir)
    even = (np.round(frame["push_direction_deg"].to_numpy() / 10.0).astype(int) % 2) == 0
    rows_all = np.ones(len(frame), bool)

    ctx = runner.context(config, 0, 0)
    base_params, planner = ctx.params, ctx.planner_configs[0]
    # The candidates the dataset simulated: its own step radii (robot-derived ones may differ).
    recorded = (read_manifest(args.dataset) or {}).get("config", {}).get("planner_variants", [{}])[0].get("step_radii")
    if recorded:
        planner = planner.replace(step_radii=jnp.asarray(recorded, jnp.float32))
    rigid = base_params.replace(stance_sole_scale=jnp.ones(2, jnp.float32),
                                lift_unload_time=jnp.asarray(ctx.robot.lift_time, jnp.float32))
    results = []
    for length, width, unload in itertools.product(args.lengths, args.widths, args.unload):
        params = rigid.replace(stance_sole_scale=jnp.asarray([length, width], jnp.float32),
                               lift_unload_time=jnp.float32(min(unload, ctx.robot.lift_time)))
        err = errors(states, params, planner, mjx_dir, usable)
        results.append({"stance_sole_scale": [length, width], "lift_unload_time": unload,
                        "fit": summary(err, even), "held_out": summary(err, ~even), "all": summary(err, rows_all)})

    def cost(r):  # fewest missed targets (median <= 5 deg, p90 <= 15 deg per kind), then the smallest errors
        f = r["fit"]
        missed = sum((f[k]["median_deg"] > TARGET_MEDIAN_DEG) + (f[k]["p90_deg"] > TARGET_P90_DEG) for k in KINDS)
        return missed, sum(f[k]["p90_deg"] + 2 * f[k]["median_deg"] for k in KINDS)

    best = min(results, key=cost)
    rigid_err = errors(states, rigid, planner, mjx_dir, usable)
    rigid_row = {"all": summary(rigid_err, rows_all), "held_out": summary(rigid_err, ~even)}
    print()
    print("| figures | rows | lifts median | lifts p90 | steps median | steps p90 |")
    print("| --- | --- | --- | --- | --- | --- |")
    for label, r in (("rigid sole [1, 1], unload = lift_time", rigid_row),
                     (f"best {best['stance_sole_scale']}, unload {best['lift_unload_time']} s", best)):
        for part in ("held_out", "all"):
            s = r[part]
            print(f"| {label} | {part} | {s['lifts']['median_deg']:.1f} | {s['lifts']['p90_deg']:.1f} | "
                  f"{s['steps']['median_deg']:.1f} | {s['steps']['p90_deg']:.1f} |")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"sweep": args.sweep, "dataset": args.dataset, "rigid": rigid_row, "best": best,
                               "grid": results}, indent=1))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
