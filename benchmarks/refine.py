"""Grid-only against grid + gradient refinement against denser grids, on the paper scene grid (beyond DESIGN 3.6).

For the 540 pushes of ``sweeps/paper_scene.toml`` (36 directions x 15
forces, 100 ms at the CoM height, the four objects of
``sweeps/figure1_scene.toml``) the plan tier's kernel
(``jit(vmap(plan_push))``) runs with

- ``grid``: the paper's grid, the robot's three step radii x six angles per foot;
- ``refined``: the same grid, then ``refine_steps`` projected gradient steps
  from the best grid step (``planner.refine_best_step``);
- ``dense-*``: denser grids of radii x angles per foot, one with about as
  many pendulum solves per push as the refinement, and larger ones.

For each: candidates and pendulum solves per push (a refinement step is one
forward and one backward solve, counted as 1 + 1), the predicted outcome
over the pushes whose fall trigger fired (pushes planned safe, mean score of
the chosen candidate where finite, pushes whose score improved over the
grid's), and pushes/s (median of ``--repeats`` timed passes after a warm-up,
compile excluded; results left on the device). Prints a table and writes JSON.

Run from the repository root:

    python -m benchmarks.refine                 # CPU
    python -m benchmarks.refine --out benchmarks/results/refine-gpu.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks._machine import machine_info  # noqa: E402
from benchmarks.planner import DEFAULT_SCENE, load_scene_toml  # noqa: E402
from mjxfall.kernels.planner import PLANNER_DEFAULTS, make_planner_config  # noqa: E402
from mjxfall.kernels.push import Push, plan_push  # noqa: E402
from mjxfall.kernels.strategies import step_radii_for  # noqa: E402


def paper_pushes(robot) -> Push:
    """The paper grid: 36 directions x 15 forces (150 ... 500 N), 100 ms at the CoM height."""
    d, f = np.meshgrid(np.arange(0.0, 360.0, 10.0), np.arange(150.0, 525.0, 25.0), indexing="ij")
    n = d.size
    return Push(direction=jnp.asarray(np.deg2rad(d.ravel()), jnp.float32), force=jnp.asarray(f.ravel(), jnp.float32),
                duration=jnp.full(n, 0.1, jnp.float32), height=jnp.full(n, float(robot.com_height), jnp.float32))


def variants(robot, refine_steps: int) -> dict:
    """name -> planner settings (user units)."""
    stance = float(np.linalg.norm(np.subtract(*np.asarray(robot.foot_positions, np.float64))))
    spread = float(robot.leg_spread)
    angles = lambda n: tuple(np.linspace(10.0, 160.0, n).round(3))  # noqa: E731
    radii = lambda n: step_radii_for(stance, spread, n)  # noqa: E731
    grid = dict(step_radii=radii(3), step_angles_deg=PLANNER_DEFAULTS["step_angles_deg"])
    return {
        "grid": grid,
        "refined": dict(grid, refine_steps=refine_steps),
        "dense-4x6": dict(step_radii=radii(4), step_angles_deg=angles(6)),
        "dense-6x12": dict(step_radii=radii(6), step_angles_deg=angles(12)),
        "dense-9x18": dict(step_radii=radii(9), step_angles_deg=angles(18)),
    }


def solves_per_push(settings: dict) -> int:
    """Pendulum solves of one plan: the trigger's, NA and two stance tippings, two lifts, each step, refinement."""
    steps = 2 * len(settings["step_radii"]) * len(settings["step_angles_deg"])
    refine = settings.get("refine_steps", 0)
    return 1 + 3 + 2 + steps + (1 + 2 * refine if refine else 0)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default=str(DEFAULT_SCENE))
    parser.add_argument("--refine-steps", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "refine-cpu.json"))
    args = parser.parse_args(argv)

    objects, robot, base = load_scene_toml(args.scene)
    objects = jnp.asarray(objects, jnp.float32)
    pushes = paper_pushes(robot)
    rows, grid_score = [], None
    for name, settings in variants(robot, args.refine_steps).items():
        config = make_planner_config(**settings, reach_factor=float(base.reach_factor))
        kernel = jax.jit(jax.vmap(lambda push: plan_push(push, objects, robot, config)))
        start = time.perf_counter()
        compiled = kernel.lower(pushes).compile()
        compile_s = time.perf_counter() - start
        out = jax.block_until_ready(compiled(pushes))  # warm-up
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            jax.block_until_ready(compiled(pushes))
            times.append(time.perf_counter() - start)
        fired = np.asarray(out.trigger.falls)
        score = np.asarray(out.plan.predicted_score, np.float64)[fired]
        finite = np.isfinite(score)
        if grid_score is None:
            grid_score = score
        improved = int(np.sum(score < grid_score - 1e-6))
        worse = int(np.sum(score > grid_score + 1e-6))
        run_s = statistics.median(times)
        rows.append(dict(
            variant=name, candidates=int(config.n_candidates), solves_per_push=solves_per_push(settings),
            pushes=int(fired.size), triggered=int(fired.sum()), planned_safe=int(np.sum(score <= 1.0)),
            mean_score=float(np.mean(score[finite])), improved_vs_grid=improved, worse_vs_grid=worse,
            refined_steps_chosen=int(np.sum(np.asarray(out.plan.refined)[fired])),
            pushes_per_s=float(fired.size / run_s), run_s=run_s, best_run_s=min(times), compile_s=compile_s,
        ))

    header = ("variant", "candidates", "solves/push", "planned safe", "mean score", "better", "worse", "pushes/s",
              "compile s")
    print(" | ".join(header))
    print(" | ".join("---" for _ in header))
    for r in rows:
        print(f"{r['variant']} | {r['candidates']} | {r['solves_per_push']} | {r['planned_safe']}/{r['triggered']} | "
              f"{r['mean_score']:.3f} | {r['improved_vs_grid']} | {r['worse_vs_grid']} | {r['pushes_per_s']:,.0f} | "
              f"{r['compile_s']:.1f}")
    report = dict(benchmark="refine", machine=machine_info(), scene=str(args.scene), refine_steps=args.refine_steps,
                  repeats=args.repeats, rows=rows)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2, default=float) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
