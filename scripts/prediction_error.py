"""Planner vs MJX: the No Action fall-direction prediction error of pass 1.

Runs MJX pass 1 (push, balance, fall trigger, joints locked, control
trigger, run on to touchdown) on a small grid of pushes, plans on the
latched control-trigger states with ``plan_fall`` (one batched call), and
compares the planner's predicted No Action direction with the direction the
whole-body simulation actually fell in (CoM ground projection from the
control trigger to touchdown):

    error = wrap(predicted NA direction - actual pass-1 direction)

Prints the distribution of |error| (mean, median, p90, max, degrees) and of
the touchdown-time error, and writes everything to JSON (default
``out/prediction_error.json``).

    .venv/bin/python scripts/prediction_error.py [--directions 12] [--forces 350 450 550]
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mujoco import mjx  # noqa: E402

from mjxfall.kernels.planner import default_planner_config, plan_fall  # noqa: E402
from mjxfall.kernels.push import Push  # noqa: E402
from mjxfall.robot import load_robot  # noqa: E402
from mjxfall.sim import rollout  # noqa: E402
from mjxfall.sim.outcomes import Status  # noqa: E402
from mjxfall.sweep.config import load_scene  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", default=str(ROOT / "models" / "asimo_like.toml"))
    ap.add_argument("--scene", default=str(ROOT / "sweeps" / "figure1_scene.toml"))
    ap.add_argument("--directions", type=int, default=12, help="push directions, evenly spaced")
    ap.add_argument("--forces", type=float, nargs="+", default=[350.0, 450.0, 550.0], help="N")
    ap.add_argument("--duration", type=float, default=0.1, help="s")
    ap.add_argument("--horizon", type=float, default=2.0, help="s")
    ap.add_argument("--out", default=str(ROOT / "out" / "prediction_error.json"))
    ap.add_argument("--cache", default=str(ROOT / ".cache" / "jax"), help="JAX persistent compilation cache")
    args = ap.parse_args(argv)

    if args.cache:
        jax.config.update("jax_compilation_cache_dir", args.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

    robot = load_robot(None, args.spec)
    params = robot.planner_params()
    planner = default_planner_config()
    mx = mjx.put_model(robot.mj_model)
    config = rollout.make_rollout_config(robot.mj_model.opt.timestep, horizon=args.horizon, planner=planner)

    dirs = np.arange(args.directions) * 2 * math.pi / args.directions
    d_grid, f_grid = np.meshgrid(dirs, np.asarray(args.forces, float), indexing="ij")
    n = d_grid.size
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    pushes = Push(
        direction=f32(d_grid.ravel()),
        force=f32(f_grid.ravel()),
        duration=f32(np.full(n, args.duration)),
        height=f32(np.full(n, float(params.com_height))),
    )
    scene = load_scene(args.scene)
    planar = scene.scene.object_array()  # (N, 3) [x, y, r]
    heights = np.asarray([o.height for o in scene.scene.objects], np.float32)
    objects = np.concatenate([planar, heights[:, None]], axis=1)

    t0 = time.perf_counter()
    p1 = rollout.pass1(mx, robot, pushes, objects, config)
    jax.block_until_ready(p1)
    t_pass1 = time.perf_counter() - t0

    plan = jax.jit(jax.vmap(lambda s, st: plan_fall(s, jnp.asarray(planar), st, params, planner)))
    t0 = time.perf_counter()
    plans = plan(p1.planner_state, p1.steady)
    jax.block_until_ready(plans)
    t_plan = time.perf_counter() - t0

    out = jax.tree.map(np.asarray, p1.outcome)
    ctrl = np.asarray(p1.control_triggered)
    ok = ctrl & out.fell & (out.status == Status.FELL)
    pred = np.asarray(plans.candidates.direction[:, 0])
    pred_time = np.asarray(plans.candidates.time[:, 0])
    pred_falls = np.asarray(plans.candidates.falls[:, 0])
    err = (pred - out.actual_direction + math.pi) % (2 * math.pi) - math.pi
    abs_deg = np.degrees(np.abs(err[ok]))
    actual_time = out.touchdown_time - np.asarray(p1.control_time)
    t_err = (pred_time - actual_time)[ok & pred_falls]

    def stats(x):
        if len(x) == 0:
            return {"n": 0}
        return {
            "n": int(len(x)),
            "mean": float(np.mean(x)),
            "median": float(np.median(x)),
            "p90": float(np.percentile(x, 90)),
            "max": float(np.max(x)),
        }

    def num(x):
        """A float for JSON; None for NaN (strict JSON has no NaN)."""
        x = float(x)
        return x if math.isfinite(x) else None

    rows = []
    for i in range(n):
        rows.append(
            {
                "push_direction_deg": float(np.degrees(d_grid.ravel()[i])),
                "push_force_n": float(f_grid.ravel()[i]),
                "status": Status(int(out.status[i])).name,
                "steady": bool(np.asarray(p1.steady)[i]),
                "fall_time_s": num(np.asarray(p1.fall_time)[i]),
                "control_time_s": num(np.asarray(p1.control_time)[i]),
                "touchdown_time_s": num(out.touchdown_time[i]),
                "actual_direction_deg": num(np.degrees(out.actual_direction[i])),
                "predicted_na_direction_deg": num(np.degrees(pred[i])),
                "error_deg": num(np.degrees(err[i])) if ok[i] else None,
                "predicted_na_time_s": num(pred_time[i]),
                "in_contact": [bool(c) for c in np.asarray(p1.planner_state.in_contact)[i]],
            }
        )
    summary = {
        "pushes": n,
        "evaluated": int(ok.sum()),
        "no_fall": int(np.sum(out.status == Status.NO_FALL)),
        "diverged": int(np.sum(out.status == Status.DIVERGED)),
        "abs_direction_error_deg": stats(abs_deg),
        "abs_direction_error_deg_steady": stats(np.degrees(np.abs(err[ok & np.asarray(p1.steady)]))),
        "abs_direction_error_deg_unsteady": stats(np.degrees(np.abs(err[ok & ~np.asarray(p1.steady)]))),
        "touchdown_time_error_s": stats(np.abs(t_err)),
        "touchdown_time_bias_s": float(np.mean(t_err)) if len(t_err) else None,
        "pass1_s_incl_compile": t_pass1,
        "plan_s_incl_compile": t_plan,
        "steps": int(config.n_steps),
    }
    print(f"{n} pushes ({args.directions} directions x forces {args.forces} N, {args.duration} s); "
          f"{summary['evaluated']} fell and were compared, {summary['no_fall']} did not fall, "
          f"{summary['diverged']} diverged")
    for key in ("abs_direction_error_deg", "abs_direction_error_deg_steady", "abs_direction_error_deg_unsteady"):
        s = summary[key]
        if s["n"]:
            print(f"  |NA direction error| {key[24:] or 'all':9s} n={s['n']:3d}  mean {s['mean']:6.2f}  "
                  f"median {s['median']:6.2f}  p90 {s['p90']:6.2f}  max {s['max']:6.2f} deg")
    s = summary["touchdown_time_error_s"]
    if s["n"]:
        print(f"  |NA touchdown time error| mean {s['mean']:.3f}  median {s['median']:.3f}  p90 {s['p90']:.3f} s "
              f"(bias predicted - actual {summary['touchdown_time_bias_s']:+.3f} s)")
    print(f"  pass 1 {t_pass1:.1f} s, plan {t_plan:.1f} s (both including compile)")
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"summary": summary, "rows": rows}, indent=2))
    tmp.replace(path)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
