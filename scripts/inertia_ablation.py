"""Controller ablation in MJX (the paper's Figure 10 as a table): none / placement / partial / all.

Runs the validation tier (pass 1, the planner, pass 2) once per controller
variant on the same pushes (``mjxfall.sim.validate.validate_variants``):

* ``none``: no controller (pass 1's No Action baseline);
* ``placement``: foot placement only (lift a leg / take a step);
* ``partial``: foot placement + partial inertia shaping when no placement is safe;
* ``all``: + whole-body inertia shaping once the strategy is done and the
  monitored fall direction is unsafe.

Prints, per variant: pushes that fell, hit an object, were safe, rescued
(baseline hit, variant safe) and harmed; and against foot placement alone,
on the pushes whose baseline fell into an object: the mean turn of the
actual fall direction towards the desired one (``shaping.fall_turn``: the
bisector of the safe region nearest the placement-only direction; degrees,
positive = nearer), and how many pushes each variant made safe / unsafe
compared with placement alone. Writes everything to JSON (default
``out/inertia_ablation.json``).

The default push set (``--set small``) is the one ``tests/test_shaping.py``
runs; ``--set ring`` pushes from every direction of a ring of objects.

    .venv/bin/python scripts/inertia_ablation.py [--set small|ring] [--forces 400 450] [--directions 12]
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

from mjxfall.kernels.planner import default_planner_config  # noqa: E402
from mjxfall.kernels.push import Push  # noqa: E402
from mjxfall.kernels.scoring import nearest_safe_bisector  # noqa: E402
from mjxfall.robot import load_robot, nominal_data  # noqa: E402
from mjxfall.sim import rollout  # noqa: E402
from mjxfall.sim import validate as V  # noqa: E402
from mjxfall.sim.shaping import fall_turn  # noqa: E402

#: The small fixed push set (tests/test_shaping.py): (direction deg, force N), 0.1 s at CoM height.
SMALL_PUSHES = ((-90.0, 450.0), (-75.0, 450.0), (-105.0, 450.0), (0.0, 420.0))
#: Its scene: world rows [x, y, r, height] (m); the robot stands at the origin (two posts, ahead and right).
SMALL_OBJECTS = ((0.80, 0.05, 0.15, 1.0), (0.15, -0.85, 0.15, 1.0))
#: The ring scene: six thin posts 0.85 m away.
RING_OBJECTS = tuple(
    (0.85 * math.cos(math.radians(a)), 0.85 * math.sin(math.radians(a)), 0.12, 1.2) for a in range(0, 360, 60)
)


def push_batch(robot, pushes, duration=0.1) -> Push:
    """A batched Push of (direction deg, force N) pairs at the nominal CoM height."""
    com_height = float(nominal_data(robot).subtree_com[robot.trunk_body][2] - robot.floor_z)
    arr = np.asarray(pushes, np.float64).reshape(-1, 2)
    b = arr.shape[0]
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return Push(direction=f32(np.deg2rad(arr[:, 0])), force=f32(arr[:, 1]), duration=f32(np.full(b, duration)),
                height=f32(np.full(b, com_height)))


def summarise(vals: dict, reference: str = "placement") -> dict:
    """The ablation table (a dict of rows, one per variant) from ``validate_variants``' output (NumPy leaves)."""
    ref = vals[reference]
    base = ref.baseline
    trig = np.asarray(ref.control_triggered, bool)
    hit_set = trig & np.asarray(base.hit, bool) & np.asarray(base.fell, bool)
    regions = ref.plan.regions
    ref_dir = np.asarray(ref.controller.actual_direction)
    desired = np.asarray(jax.vmap(nearest_safe_bisector)(jnp.asarray(np.nan_to_num(ref_dir)), regions))
    rows = {}
    for name, v in vals.items():
        c = v.controller
        act = np.asarray(c.actual_direction)
        ok = hit_set & np.isfinite(act) & np.isfinite(ref_dir)
        turn = np.degrees(np.asarray(fall_turn(ref_dir, act, desired)))
        safe, ref_safe = np.asarray(c.safe, bool), np.asarray(ref.controller.safe, bool)
        rows[name] = dict(
            pushes=int(trig.size),
            fell=int(np.asarray(c.fell).sum()),
            hit=int(np.asarray(c.hit).sum()),
            safe=int(safe.sum()),
            rescued=int(np.asarray(v.rescued).sum()),
            harmed=int(np.asarray(v.harmed).sum()),
            baseline_hit_pushes=int(hit_set.sum()),
            mean_turn_deg=float(np.mean(turn[ok])) if ok.any() else float("nan"),
            turns_deg=[float(x) for x in turn[hit_set]],
            made_safe_vs_placement=int((safe & ~ref_safe & trig).sum()),
            made_unsafe_vs_placement=int((~safe & ref_safe & trig).sum()),
            actual_direction_deg=[float(x) for x in np.degrees(act)],
        )
    rows["_desired_deg"] = [float(x) for x in np.degrees(desired)]
    rows["_strategy"] = [int(x) for x in np.asarray(ref.plan.strategy)]
    rows["_partial"] = [bool(x) for x in np.asarray(ref.plan.partial_shaping)]
    return rows


def print_table(rows: dict) -> None:
    head = f"{'variant':<10} {'pushes':>6} {'fell':>5} {'hit':>4} {'safe':>5} {'rescued':>8} {'harmed':>7} " \
           f"{'turn vs placement (deg)':>24} {'made safe':>10} {'made unsafe':>12}"
    print(head)
    print("-" * len(head))
    for name, r in rows.items():
        if name.startswith("_"):
            continue
        print(f"{name:<10} {r['pushes']:>6} {r['fell']:>5} {r['hit']:>4} {r['safe']:>5} {r['rescued']:>8} "
              f"{r['harmed']:>7} {r['mean_turn_deg']:>24.2f} {r['made_safe_vs_placement']:>10} "
              f"{r['made_unsafe_vs_placement']:>12}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", default=str(ROOT / "models" / "asimo_like.toml"))
    ap.add_argument("--set", choices=("small", "ring"), default="small")
    ap.add_argument("--directions", type=int, default=12, help="ring set: push directions, evenly spaced")
    ap.add_argument("--forces", type=float, nargs="+", default=[420.0], help="ring set: N")
    ap.add_argument("--horizon", type=float, default=1.5, help="s")
    ap.add_argument("--max-time", type=float, default=None, help="the rollout cap, s (default horizon + 1.5)")
    ap.add_argument("--out", default=str(ROOT / "out" / "inertia_ablation.json"))
    ap.add_argument("--cache", default=str(ROOT / ".cache" / "jax"), help="JAX persistent compilation cache")
    args = ap.parse_args(argv)
    if args.cache:
        jax.config.update("jax_compilation_cache_dir", args.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)

    robot = load_robot(None, args.spec)
    mx = mjx.put_model(robot.mj_model)
    if args.set == "small":
        push_list, objs = SMALL_PUSHES, SMALL_OBJECTS
    else:
        push_list = [(d, f) for f in args.forces for d in np.linspace(-180.0, 180.0, args.directions, endpoint=False)]
        objs = RING_OBJECTS
    pushes = push_batch(robot, push_list)
    objects = jnp.asarray(np.asarray(objs, np.float32))
    config = rollout.make_rollout_config(robot.mj_model.opt.timestep, horizon=args.horizon, max_time=args.max_time)
    t0 = time.time()
    vals = V.validate_variants(mx, robot, pushes, objects, config, default_planner_config(), robot.planner_params())
    vals = {k: jax.tree.map(np.asarray, v) for k, v in vals.items()}  # (tree.map would sort the keys)
    wall = time.time() - t0
    rows = summarise(vals)
    print(f"push set {args.set!r}: {len(push_list)} pushes (direction deg, force N) {list(push_list)}")
    print(f"objects [x, y, r, height] m: {[list(o) for o in objs]}")
    print(f"horizon {args.horizon} s, CPU wall {wall:.0f} s (compiles included)\n")
    print_table(rows)
    print("\nper push (baseline hit set): desired deg", [round(x, 1) for x in rows["_desired_deg"]])
    for name in V.CONTROLLER_VARIANTS:
        print(f"  {name:<10} actual deg", [round(x, 1) for x in rows[name]["actual_direction_deg"]],
              "turn deg", [round(x, 1) for x in rows[name]["turns_deg"]])
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(dict(set=args.set, pushes=[list(map(float, p)) for p in push_list],
                                   objects=[list(map(float, o)) for o in objs], rows=rows), indent=1))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
