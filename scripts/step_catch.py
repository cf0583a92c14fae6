"""Steps the planner's pendulum calls caught, against MJX's verdict, from an oracle dataset.

A step candidate scores 0 when the pendulum's capture point comes back
inside the two-foot polygon after landing (``kernels.planner``). An oracle
dataset simulates every candidate in MJX (``oracle_candidate_status``). This
script reruns MJX pass 1 of the dataset's pushes (deterministic: the same
latched control-trigger states), evaluates every step candidate with the
planner, and prints, over the valid simulated steps:

* how many the pendulum calls caught, and how many of them MJX caught or saw fall;
* the same share for a stricter rule, the capture point at least ``d`` inside the polygon at landing;
* the share by step radius and by step angle;
* the quartiles of the CoM speed, step duration and CoM height at landing, MJX-caught against fallen.

    .venv/bin/python scripts/step_catch.py sweeps/paper_scene_oracle.toml out/paper_scene_oracle

Writes ``out/step_catch.json``. Only model 0, scene 0 and planner variant 0
of the sweep are read; the sweep's trigger settings are used for pass 1.
"""

from __future__ import annotations

import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mjxfall.kernels.planner import evaluate_candidates, stance_tipping, step_landing  # noqa: E402
from mjxfall.kernels.robot_params import LEFT, RIGHT  # noqa: E402
from mjxfall.kernels.strategies import step_targets  # noqa: E402
from mjxfall.kernels.support import capture_point, polygon_signed_distance  # noqa: E402
from mjxfall.sweep import runner  # noqa: E402
from scripts.calibrate_single_support import latched_states, load_oracle, oracle_parser  # noqa: E402

DEPTHS_M = (0.0, 0.02, 0.04, 0.06, 0.08, 0.10)


def landing_features(state, params, planner):
    """Per candidate: (caught, valid) from the planner, and per step the capture point's signed distance
    to the landing polygon (m, negative inside), the CoM speed (m/s), the step's duration (s) and the CoM
    height (m) at landing."""
    cands = evaluate_candidates(state, params, planner)

    def per_swing(swing):
        tip = stance_tipping(state, swing, params, planner)
        stance = 1 - swing
        side = jnp.where(swing == LEFT, 1.0, -1.0)
        targets = step_targets(state.sole_centers[stance], state.sole_yaws[stance], planner.step_radii,
                               side * planner.step_angles)
        path = (tip.path_pos, tip.path_vel, tip.falls, tip.time)
        land = jax.vmap(lambda t: step_landing(state, swing, t, path, params, planner))(targets)
        cp = jax.vmap(capture_point)(land.land_pos, land.land_vel)
        depth = jax.vmap(polygon_signed_distance)(cp, land.land_polygon, land.land_mask)
        return depth, jnp.linalg.norm(land.land_vel[:, :2], axis=-1), land.duration, land.land_pos[:, 2]

    feats = jax.vmap(per_swing)(jnp.array([LEFT, RIGHT]))
    return (cands.caught, cands.valid) + tuple(f.reshape(-1) for f in feats)


def share(n: int, d: int) -> float:
    return round(100.0 * n / d, 1) if d else float("nan")


def main(argv=None) -> int:
    args = oracle_parser(__doc__, "step_catch.json").parse_args(argv)
    runner.enable_compile_cache()

    config, frame = load_oracle(args.sweep, args.dataset, "oracle_candidate_status")
    ctx = runner.context(config, 0, 0)
    states, triggered, _ = latched_states(config, config.chunk_size)
    planner = ctx.planner_configs[0]
    caught, valid, depth, speed, duration, height = jax.tree.map(np.asarray, jax.jit(jax.vmap(
        lambda s: landing_features(s, ctx.params, planner)))(states))

    status = np.stack(frame["oracle_candidate_status"].to_numpy())[:, 3:]
    use = triggered[:, None] & valid[:, 3:] & (status != "")
    pendulum = caught[:, 3:][use]
    mjx_caught = (status == "caught")[use]
    mjx_fell = np.isin(status, ["fell", "unavoidable"])[use]
    depth, speed, duration, height = depth[use], speed[use], duration[use], height[use]
    n_radii, n_angles = planner.step_radii.shape[0], planner.step_angles.shape[0]
    index = np.broadcast_to(np.arange(status.shape[1]), status.shape)[use]
    radius, angle = (index % (n_radii * n_angles)) // n_angles, index % n_angles

    out = {"valid_steps": int(use.sum()), "mjx_caught": int(mjx_caught.sum()),
           "pendulum_caught": int(pendulum.sum()), "of_them_mjx_caught": int((pendulum & mjx_caught).sum()),
           "of_them_mjx_fell": int((pendulum & mjx_fell).sum())}
    print(f"{out['valid_steps']} valid steps simulated, {out['mjx_caught']} caught in MJX; the pendulum calls "
          f"{out['pendulum_caught']} caught: MJX caught {out['of_them_mjx_caught']} "
          f"({share(out['of_them_mjx_caught'], out['pendulum_caught'])} %), {out['of_them_mjx_fell']} fell")
    out["by_depth"] = []
    for d in DEPTHS_M:
        rule = depth < -d
        row = {"inside_m": d, "called_caught": int(rule.sum()), "mjx_caught": int((rule & mjx_caught).sum()),
               "mjx_catches_missed": int((~rule & mjx_caught).sum())}
        out["by_depth"].append(row)
        print(f"  capture point >= {d:.2f} m inside: {row['called_caught']} called caught, MJX caught "
              f"{row['mjx_caught']} ({share(row['mjx_caught'], row['called_caught'])} %), "
              f"{row['mjx_catches_missed']} MJX catches missed")
    for name, axis, values in (("radius_m", radius, planner.step_radii), ("angle_deg", angle,
                                                                           jnp.rad2deg(planner.step_angles))):
        out["by_" + name] = []
        for k, value in enumerate(np.asarray(values)):
            sel = pendulum & (axis == k)
            row = {name: round(float(value), 3), "pendulum_caught": int(sel.sum()),
                   "mjx_caught": int((sel & mjx_caught).sum())}
            out["by_" + name].append(row)
            print(f"  {name} {row[name]}: {row['pendulum_caught']} pendulum catches, MJX caught "
                  f"{row['mjx_caught']} ({share(row['mjx_caught'], row['pendulum_caught'])} %)")
    for name, values in (("speed_m_s", speed), ("duration_s", duration), ("com_height_m", height)):
        quart = lambda sel: np.quantile(values[sel], [0.25, 0.5, 0.75]).round(3).tolist() if sel.any() else []  # noqa: E731
        out[name] = {"mjx_caught": quart(pendulum & mjx_caught), "mjx_fell": quart(pendulum & mjx_fell)}
        print(f"  at landing, {name} quartiles: MJX caught {out[name]['mjx_caught']}, fell {out[name]['mjx_fell']}")
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
