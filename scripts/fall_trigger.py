"""The fall trigger's trade: false alarms against lead time, over trigger margins and inclination limits.

The fall trigger (DESIGN 3.4) ends balancing: from then on the joints are
locked and the robot tips as a rigid body. It fires when the capture point
is more than ``fall_margin`` (plus ``lateral_fall_margin`` for a sideways
exit) outside the support polygon or the trunk is inclined past
``inclination_limit``. This script runs MJX pass 1 (the
no-controller baseline) on the paper scene grid (36 directions x 15 forces,
100 ms pushes at the CoM height) once per trigger setting (the settings are
traced: one compiled program serves them all) and measures, per setting:

* false alarms: the trigger fired but the baseline did not fall (the locked
  robot was caught, came to rest standing, or fell only after the horizon),
  as a share of the triggers;
* missed falls: the baseline fell without a trigger;
* lead time: baseline touchdown minus fall-trigger time, over the triggers
  followed by a fall (median, p10), s;
* falls: pushes whose baseline fell (a later trigger leaves the balance
  controller running longer, so some falls it prevents).

The figures are ``mjxfall.report.tables.trigger_stats``'s. Prints a
table and writes JSON (default ``out/fall_trigger.json``).

    .venv/bin/python scripts/fall_trigger.py [--margins 0 0.01 0.02 0.04] [--limits 30] [--confirm-times 0 0.04]
        [--lateral-margins 0 0.06 0.09]

``--confirm-times`` asks the trigger's condition to hold that long (s) in a
row before it fires (``make_rollout_config(fall_confirm_time=...)``).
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
import pandas as pd

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mujoco import mjx  # noqa: E402

from mjxfall.kernels.planner import default_planner_config  # noqa: E402
from mjxfall.kernels.push import Push  # noqa: E402
from mjxfall.report.tables import trigger_stats  # noqa: E402
from mjxfall.robot import load_robot  # noqa: E402
from mjxfall.sim import rollout  # noqa: E402
from mjxfall.sim.outcomes import Status  # noqa: E402
from mjxfall.sweep.config import load_scene  # noqa: E402


def trigger_row(p1, fall_margin: float, limit_deg: float) -> dict:
    """The false-alarm / lead-time figures of one pass-1 result (host arrays): the report's ``trigger_stats``."""
    trig = np.asarray(p1.fall_triggered)
    status = np.asarray(p1.outcome.status)
    stats = trigger_stats(pd.DataFrame({
        "fall_triggered": trig,
        "baseline_fell": np.asarray(p1.outcome.fell),
        "baseline_touchdown_time_s": np.asarray(p1.outcome.touchdown_time),
        "fall_trigger_time_s": np.asarray(p1.fall_time),
    }))
    return {
        "fall_margin_m": fall_margin,
        "inclination_limit_deg": limit_deg,
        "pushes": stats["pushes"],
        "triggers": stats["fall triggers"],
        "false_alarms": stats["false alarms"],
        "false_alarm_pct": stats["false alarms (% of triggers)"],
        "false_caught": int((trig & (status == Status.CAUGHT)).sum()),
        "false_delayed": int((trig & (status == Status.DELAYED)).sum()),
        "missed_falls": stats["baseline falls missed (no trigger)"],
        "baseline_falls": int(np.asarray(p1.outcome.fell).sum()),
        "lead_median_s": stats["lead time median (s)"],
        "lead_p10_s": stats["lead time p10 (s)"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", default=str(ROOT / "models" / "asimo_like.toml"))
    ap.add_argument("--scene", default=str(ROOT / "sweeps" / "figure1_scene.toml"))
    ap.add_argument("--margins", type=float, nargs="+", default=[0.0, 0.01, 0.02, 0.03, 0.05, 0.06, 0.08], help="m")
    ap.add_argument("--confirm-times", type=float, nargs="+", default=[0.0],
                    help="s the trigger's condition must hold before it fires (each compiles its own pass 1)")
    ap.add_argument("--lateral-margins", type=float, nargs="+", default=[0.0],
                    help="extra margin for a sideways exit, m (PlannerConfig.lateral_fall_margin)")
    ap.add_argument("--limits", type=float, nargs="+", default=None,
                    help="inclination limits, deg (default: the planner's)")
    ap.add_argument("--directions", type=int, default=36)
    ap.add_argument("--forces", type=float, nargs="+", default=list(np.arange(150.0, 525.0, 25.0)), help="N")
    ap.add_argument("--horizon", type=float, default=2.0, help="s")
    ap.add_argument("--out", default=str(ROOT / "out" / "fall_trigger.json"))
    ap.add_argument("--cache", default=str(ROOT / ".cache" / "jax"), help="JAX persistent compilation cache")
    args = ap.parse_args(argv)
    if args.cache:
        jax.config.update("jax_compilation_cache_dir", args.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

    robot = load_robot(None, args.spec)
    params = robot.planner_params()
    mx = mjx.put_model(robot.mj_model)
    base = default_planner_config()
    limits = args.limits or [float(np.degrees(base.inclination_limit))]

    dirs = np.arange(args.directions) * 2 * math.pi / args.directions
    d_grid, f_grid = np.meshgrid(dirs, np.asarray(args.forces, float), indexing="ij")
    n = d_grid.size
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    pushes = Push(direction=f32(d_grid.ravel()), force=f32(f_grid.ravel()), duration=f32(np.full(n, 0.1)),
                  height=f32(np.full(n, float(params.com_height))))
    scene = load_scene(args.scene)
    planar = scene.scene.object_array()
    heights = np.asarray([o.height for o in scene.scene.objects], np.float32)
    objects = np.concatenate([planar, heights[:, None]], axis=1)

    rows = []
    print(f"{n} pushes; pass 1 per setting (the first includes the compile)")
    print(f"{'confirm s':>9} {'margin m':>9} {'lateral m':>9} {'incl deg':>9} {'triggers':>9} {'false':>6} "
          f"{'false %':>8} "
          f"{'caught':>7} {'delayed':>8} {'missed':>7} {'falls':>6} {'lead med s':>11} {'lead p10 s':>11} {'wall s':>7}")
    settings = ((c, lim, m, lat) for c in args.confirm_times for lim in limits for m in args.margins
                for lat in args.lateral_margins)
    for confirm, limit, margin, lateral in settings:
        planner = base.replace(fall_margin=jnp.float32(margin), inclination_limit=jnp.float32(math.radians(limit)),
                               lateral_fall_margin=jnp.float32(lateral))
        config = rollout.make_rollout_config(robot.mj_model.opt.timestep, horizon=args.horizon, planner=planner,
                                             fall_confirm_time=confirm)
        t0 = time.perf_counter()
        p1 = jax.tree.map(np.asarray, rollout.pass1(mx, robot, pushes, objects, config))
        wall = time.perf_counter() - t0
        row = trigger_row(p1, margin, limit)
        row["confirm_s"] = confirm
        row["lateral_margin_m"] = lateral
        row["wall_s"] = wall
        rows.append(row)
        print(f"{confirm:9.3f} {margin:9.3f} {lateral:9.3f} {limit:9.1f} {row['triggers']:9d} {row['false_alarms']:6d} "
              f"{row['false_alarm_pct']:8.1f} {row['false_caught']:7d} {row['false_delayed']:8d} "
              f"{row['missed_falls']:7d} {row['baseline_falls']:6d} {row['lead_median_s']:11.3f} "
              f"{row['lead_p10_s']:11.3f} {wall:7.1f}")
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()} for r in rows]
    tmp.write_text(json.dumps({"pushes": n, "rows": clean}, indent=2))
    tmp.replace(path)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
