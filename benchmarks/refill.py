"""Finished rollouts stop costing time: a sweep chunk side by side against refill (``RolloutConfig.slots``).

The validate tier of one chunk of a sweep file (default
``sweeps/paper_scene.toml``: the 540-push paper grid, the full controller),
run with each slot count of ``--slot-shares`` (a share of the chunk; 0 is the
whole chunk side by side) in one process, on the same pushes:

- env-steps simulated: pass 1 ``slots x steps_run``, pass 2 the same
  (``steps_run``: segments simulated x 20 steps, ``mjxfall.sim.segments``),
  against the fixed-length scan's chunk x n_steps per pass, and the ideal
  (every push's own steps to its end, no segment rounding);
- wall time of ``validate_variants`` (pass 1, the planner, pass 2), the
  first call (compile + run) and the median of ``--repeats`` timed calls
  after it (``jax.block_until_ready``);
- agreement with the side-by-side run: statuses, hits, and the largest
  touchdown-time and direction differences (refill moves pushes between
  batch lanes, and XLA:CPU's float32 results depend on the lane at
  round-off).

Prints a table and writes JSON (``--out``, default
``benchmarks/results/refill-<platform>.json``). Run from the repository root:

    .venv/bin/python benchmarks/refill.py                       # the paper grid, slots 0 and 1/4 of the chunk
    .venv/bin/python benchmarks/refill.py --slot-shares 0 0.5 0.25 0.125
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import sys
import time

import jax
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks._machine import machine_info, write_result  # noqa: E402
from mjxfall.sweep import runner  # noqa: E402
from mjxfall.sweep.config import load_sweep  # noqa: E402
from mjxfall.sweep.grid import push_grid  # noqa: E402
from mjxfall.sim.validate import validate_variants  # noqa: E402


def _run(ctx, pushes, objects, rcfg, planner, variants):
    out = validate_variants(ctx.mx, ctx.robot, pushes, objects, rcfg, planner, ctx.params, variants=variants)
    return jax.block_until_ready(out)


def measure(config_path: str, shares: list[float], repeats: int) -> dict:
    config = load_sweep(config_path)
    ctx = runner.context(config, 0, 0)
    grid = push_grid(config, 0)
    size = min(config.chunk_size, config.grid.n_pushes)
    pushes = grid.pushes(0, size, size)
    rows = runner.scene_objects(config, 0)
    objects = np.broadcast_to(rows, (size,) + rows.shape)
    planner = ctx.planner_configs[0]
    base = ctx.rollout_configs[0]
    variants = tuple(runner.controller_variants(config)[0])
    dt = float(ctx.robot.mj_model.opt.timestep)
    n_steps = int(base.n_steps)
    rows, reference = [], None
    for share in shares:
        slots = 0 if share <= 0 else max(1, int(round(size * share)))
        rcfg = base.replace(slots=slots)
        t0 = time.perf_counter()
        out = _run(ctx, pushes, objects, rcfg, planner, variants)
        first = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = _run(ctx, pushes, objects, rcfg, planner, variants)
            times.append(time.perf_counter() - t0)
        val = jax.device_get(out[variants[0]])
        width = slots or size
        p1_steps = int(val.pass1.steps_run[0])
        p2_steps = int(val.pass2.steps_run[0])
        ran = np.asarray(val.pass2.executed)
        ideal1 = float(np.sum(np.rint(np.asarray(val.baseline.end_time) / dt) + 1))
        t_control = np.asarray(val.pass1.latched.time)
        ideal2 = float(np.sum(np.rint((np.asarray(val.pass2.outcome.end_time)[ran] - t_control[ran]) / dt) + 1))
        row = dict(share=share, slots=slots, pushes=size, n_steps=n_steps,
                   pass1_steps_run=p1_steps, pass2_steps_run=p2_steps,
                   pass1_env_steps=width * p1_steps, pass2_env_steps=width * p2_steps,
                   fixed_env_steps_per_pass=size * n_steps, ideal_pass1=ideal1, ideal_pass2=ideal2,
                   first_call_s=first, median_s=statistics.median(times), pass_times_s=times)
        if reference is None:
            reference = val
        else:
            a, b = val.controller, reference.controller
            both = np.isfinite(a.actual_direction) & np.isfinite(b.actual_direction)
            diff = np.abs(np.angle(np.exp(1j * (a.actual_direction[both] - b.actual_direction[both]))))
            td = np.abs(a.touchdown_time - b.touchdown_time)
            row.update(status_agrees=float(np.mean(a.status == b.status)), hit_agrees=float(np.mean(a.hit == b.hit)),
                       baseline_status_agrees=float(np.mean(val.baseline.status == reference.baseline.status)),
                       max_direction_diff_deg=float(np.degrees(diff.max(initial=0.0))),
                       median_direction_diff_deg=float(np.degrees(np.median(diff))) if diff.size else 0.0,
                       max_touchdown_diff_s=float(np.nanmax(td, initial=0.0)))
        rows.append(row)
        print(f"slots {slots or size:5d}: pass 1 {row['pass1_env_steps'] / row['fixed_env_steps_per_pass']:.2f} and "
              f"pass 2 {row['pass2_env_steps'] / row['fixed_env_steps_per_pass']:.2f} of the fixed env-steps; "
              f"median {row['median_s']:.1f} s (first call {first:.1f} s)", flush=True)
    return dict(config=str(config_path), variants=list(variants), rows=rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config", nargs="?", default=str(ROOT / "sweeps" / "paper_scene.toml"))
    parser.add_argument("--slot-shares", type=float, nargs="+", default=[0.0, 0.25],
                        help="slots as shares of the chunk; 0 = side by side (the reference, first)")
    parser.add_argument("--repeats", type=int, default=1, help="timed calls after the first")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    shares = [0.0] + [s for s in args.slot_shares if s > 0]
    result = dict(machine=machine_info("mujoco", "mujoco-mjx"), **measure(args.config, shares, args.repeats))
    print()
    print("| slots | pass 1 env-steps (of fixed, ideal) | pass 2 env-steps (of fixed, ideal) | median s | first call s "
          "| statuses agree | max direction diff |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in result["rows"]:
        fixed = r["fixed_env_steps_per_pass"]
        agree = f"{r['status_agrees']:.3f}" if "status_agrees" in r else "(reference)"
        ddir = f"{r['max_direction_diff_deg']:.2f} deg" if "max_direction_diff_deg" in r else "-"
        print(f"| {r['slots'] or r['pushes']} | {r['pass1_env_steps']:,} ({r['pass1_env_steps'] / fixed:.2f}, "
              f"{r['ideal_pass1'] / fixed:.2f}) | {r['pass2_env_steps']:,} ({r['pass2_env_steps'] / fixed:.2f}, "
              f"{r['ideal_pass2'] / fixed:.2f}) | {r['median_s']:.1f} | {r['first_call_s']:.1f} | {agree} | {ddir} |")
    print(f"\nwrote {write_result(result, 'refill', args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
