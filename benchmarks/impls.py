"""MJX's JAX and Warp implementations side by side: bare step, pass 1, pass 2, validate(), and MuJoCo C.

For each batch size and each implementation (``[sim] impl``,
``mjxfall.sim.engine``), on the same card, model, pushes and number of steps:

- ``bare``: ``jit(vmap(lax.scan(mjx.step)))`` from pushed starts (each trunk at
  its push's impulse velocity, zero ctrl), the implementation's own step. For
  Warp the data of each step is the engine's template with the state put in,
  as pass 1 and pass 2 do.
- ``pass1``, ``pass2`` (the paper's full controller, ``"all"``) and
  ``validate()`` (pass 1 + planner + pass 2), each as a sweep calls it, with
  ``RolloutConfig.impl`` set. Env-steps are batch x n_steps per pass (2 x for
  validate()), the work of the same rollouts to the cap, so rates compare with
  the bare step and with C on the same pushes; the passes stop once every
  environment is finished, and ``simulated`` is the share of the cap they ran.
- ``c``: MuJoCo C ``mujoco.rollout`` on all host cores (``--c-threads``), zero
  control, the same number of steps (``benchmarks.validate.CRollout``), timed
  on min(batch, ``--c-max-batch``) environments.

The first call of each program (compile + one run) is the warm-up; the
headline is the median of up to ``--repeats`` timed passes, each ending with
``jax.block_until_ready``. "x jax" is a program's rate over the same
program on the JAX implementation; "x bare" over its implementation's bare
step; "x C" over MuJoCo C. Prints a table and writes JSON (rewritten after
every batch).

Warp needs ``warp-lang`` (``pip install 'mjxfall[warp]'``) and is meant for
a CUDA GPU; on the CPU it runs, slowly (use a tiny batch there):

    python -m benchmarks.impls --batch 8192 32768 65536 --out $OUT/impls-gpu.json   # GPU
    python -m benchmarks.impls --batch 4 --max-time 0.25 --repeats 1                # CPU smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from benchmarks import validate as VB  # noqa: E402
from benchmarks._machine import machine_info  # noqa: E402
from mjxfall.sim import engine  # noqa: E402
from mjxfall.sim import pass2 as P2  # noqa: E402
from mjxfall.sim import validate as V  # noqa: E402
from mjxfall.sim.controller import controller_for  # noqa: E402

PROGRAMS = ("bare", "bare_template", "pass1", "pass2", "validate")
LABELS = {"bare": "bare mjx.step scan (pushed, zero ctrl)",
          "bare_template": "bare, data from the template each step", "pass1": "pass1 (controller in loop)",
          "pass2": "pass2 (full controller)", "validate": "validate() = p1+plan+p2", "c": "MuJoCo C rollout"}
CONTROLLER = "all"


def make_bare_warp_rollout(n_steps: int, per_step_template: bool):
    """``jit(vmap(lax.scan(mjx.step)))`` of the Warp implementation: (WarpEngine, qpos (B, nq), qvel (B, nv)) -> qpos.

    ``per_step_template``: each step's data is the engine's template with the
    state put in (as pass 1 and pass 2 step), else the Warp data is carried
    through the scan (the bare step).
    """
    def run(eng, qpos, qvel):
        def one(q, v):
            d = eng.template.replace(qpos=q, qvel=v)

            def body(dk, _):
                if per_step_template:
                    dk = eng.template.replace(**{f: getattr(dk, f) for f in engine.STATE_FIELDS})
                return mjx.step(eng.model, dk), None

            return jax.lax.scan(body, d, None, length=n_steps)[0].qpos

        return jax.vmap(one)(qpos, qvel)

    return jax.jit(run)


def bench_impl(impl: str, batch: int, args, pushes_all: dict, bare_jax) -> dict:
    """Every program of one implementation at one batch size (one call per program)."""
    setup = VB.Setup(args.spec, args.max_time, args.scene, rollout_overrides={"impl": impl})
    T = setup.n_steps
    pushes = VB.push_chunk(pushes_all, 0, batch, batch)
    objects = VB.batch_objects(setup, batch)
    env_steps = batch * T
    row = dict(impl=impl, batch=batch, n_steps=T, programs={})

    def finish(name, timing, steps, **extra):
        timing.update(env_steps=steps, env_steps_per_s=steps / timing["median_s"], **extra)
        row["programs"][name] = timing
        print(f"  {impl:4s} batch {batch:,} {name:8s}: {timing['env_steps_per_s']:,.0f} env-steps/s (median "
              f"{timing['median_s']:.3f} s; first call {timing['first_call_s']:.1f} s)", flush=True)

    d0 = VB.pushed_initial_data(setup, pushes, VB.bare_initial_data(setup, batch))
    if impl == "jax":
        t = VB.time_program(lambda i: bare_jax(setup.mx, d0), 1, args.repeats, args.max_timing_s)
    else:
        eng = engine.warp_engine(setup.robot, batch)
        bare_warp = make_bare_warp_rollout(T, per_step_template=False)
        t = VB.time_program(lambda i: bare_warp(eng, d0.qpos, d0.qvel), 1, args.repeats, args.max_timing_s)
    finish("bare", t, env_steps)
    if impl == "warp":
        bare_template = make_bare_warp_rollout(T, per_step_template=True)
        t = VB.time_program(lambda i: bare_template(eng, d0.qpos, d0.qvel), 1, args.repeats, args.max_timing_s)
        finish("bare_template", t, env_steps)

    p1 = {}

    def run_p1(i):
        p1["r"] = VB.run_pass1(setup, pushes, objects)
        return p1["r"]

    t = VB.time_program(run_p1, 1, args.repeats, args.max_timing_s)
    finish("pass1", t, env_steps, simulated=VB._simulated_fraction([p1["r"]], T),
           control_triggered=float(np.mean(np.asarray(p1["r"].control_triggered))))
    plans = jax.block_until_ready(VB.run_plan(setup, p1["r"], objects))
    controller = controller_for(CONTROLLER, setup.robot)
    p2 = {}

    def run_p2(i):
        p2["r"] = P2.pass2(setup.mx, setup.robot, pushes, objects, p1["r"], plans, setup.config, controller,
                           tables=setup.tables)
        return p2["r"]

    t = VB.time_program(run_p2, 1, args.repeats, args.max_timing_s)
    finish("pass2", t, env_steps, simulated=VB._simulated_fraction([p2["r"]], T))
    t = VB.time_program(lambda i: V.validate(setup.mx, setup.robot, pushes, objects, setup.config,
                                             setup.planner_config, setup.robot_params, setup.tables,
                                             controller=CONTROLLER), 1, args.repeats, args.max_timing_s)
    finish("validate", t, 2 * env_steps)
    out = jax.tree.map(np.asarray, (p1["r"].outcome, p2["r"].outcome))
    row["outcomes"] = dict(
        baseline_fell=float(out[0].fell.mean()), baseline_hit=float(out[0].hit.mean()),
        controller_fell=float(out[1].fell.mean()), controller_hit=float(out[1].hit.mean()),
    )
    return row


def c_row(args, batch: int, n_steps: int, cache: dict) -> dict | None:
    if args.no_c:
        return None
    n = min(batch, args.c_max_batch)
    if n in cache:
        return cache[n]
    setup = VB.Setup(args.spec, args.max_time, args.scene)
    roll = VB.CRollout(setup, args.c_threads, args.c_chunk)
    try:
        roll.run(min(n, roll.nthread * 4), n_steps)
        times = []
        for _ in range(max(args.c_repeats, 1)):
            t0 = time.perf_counter()
            roll.run(n, n_steps)
            times.append(time.perf_counter() - t0)
    finally:
        roll.close()
    med = float(np.median(times))
    cache[n] = dict(envs_timed=n, nthread=roll.nthread, pass_times_s=times, median_s=med,
                    env_steps_per_s=n * n_steps / med)
    print(f"  C    batch {batch:,}: {cache[n]['env_steps_per_s']:,.0f} env-steps/s on {n:,} envs "
          f"({roll.nthread} threads)", flush=True)
    return cache[n]


def ratios(report: dict) -> None:
    """x jax (same program and batch), x bare (same implementation and batch), x C (same batch)."""
    rows = {(r["impl"], r["batch"]): r for r in report["rows"]}
    for r in report["rows"]:
        c = report["c"].get(str(r["batch"]))
        for name, p in r["programs"].items():
            ref = rows.get(("jax", r["batch"]))
            if ref and name in ref["programs"]:
                p["x_jax"] = p["env_steps_per_s"] / ref["programs"][name]["env_steps_per_s"]
            p["x_bare"] = p["env_steps_per_s"] / r["programs"]["bare"]["env_steps_per_s"]
            if c:
                p["x_c"] = p["env_steps_per_s"] / c["env_steps_per_s"]


def print_table(report: dict) -> None:
    cols = ["program", "impl", "batch", "median s", "env-steps/s", "x jax", "x bare", "x C", "compile s", "simulated"]
    lines = []
    for r in report["rows"]:
        for name in PROGRAMS:
            p = r["programs"].get(name)
            if p is None:
                continue
            f = lambda k, fmt="{:.2f}": fmt.format(p[k]) if p.get(k) is not None else "-"  # noqa: E731
            lines.append([LABELS[name], r["impl"], f"{r['batch']:,}", f"{p['median_s']:.3f}",
                          f"{p['env_steps_per_s']:,.0f}", f("x_jax"), f("x_bare"), f("x_c"), f("compile_s", "{:.1f}"),
                          f("simulated")])
    for batch, c in report["c"].items():
        lines.append([f"{LABELS['c']} ({c['nthread']} thr)", "C", f"{int(batch):,}", f"{c['median_s']:.3f}",
                      f"{c['env_steps_per_s']:,.0f}", "-", "-", "1.00", "-", f"{c['envs_timed']:,} timed"])
    widths = [max(len(c), *(len(x[i]) for x in lines)) if lines else len(c) for i, c in enumerate(cols)]
    m = report["machine"]
    print(f"device: {m['device_kind']} ({m['platform']}); {m['cpu_count']} host cores; jax {m['jax_version']}, "
          f"mujoco {m['mujoco_version']}, mjx {m['mujoco_mjx_version']}, warp {report.get('warp_version')}")
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths)))
    for x in lines:
        print("  ".join(v.ljust(w) for v, w in zip(x, widths)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, nargs="+", default=[8192])
    parser.add_argument("--impl", nargs="+", default=list(engine.IMPLS), choices=engine.IMPLS)
    parser.add_argument("--spec", default=str(VB.DEFAULT_SPEC))
    parser.add_argument("--scene", default=str(VB.DEFAULT_SCENE))
    parser.add_argument("--max-time", type=float, default=1.0, help="rollout cap, s")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--max-timing-s", type=float, default=10.0)
    parser.add_argument("--c-threads", type=int, default=os.cpu_count())
    parser.add_argument("--c-max-batch", type=int, default=16384)
    parser.add_argument("--c-chunk", type=int, default=2048)
    parser.add_argument("--c-repeats", type=int, default=2)
    parser.add_argument("--no-c", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/impls-<platform>.json)")
    args = parser.parse_args(argv)
    for impl in args.impl:
        engine.check_impl(impl)

    machine = machine_info("mujoco", "mujoco-mjx", "warp-lang")
    report = dict(benchmark="impls", command=" ".join(["python", "-m", "benchmarks.impls", *(argv or sys.argv[1:])]),
                  machine=machine, controller=CONTROLLER, rows=[], c={})
    try:
        import warp

        report["warp_version"] = warp.config.version
    except ImportError:
        report["warp_version"] = None
    out = pathlib.Path(args.out or ROOT / "benchmarks" / "results" / f"impls-{machine['platform']}.json")
    setup = VB.Setup(args.spec, args.max_time, args.scene)
    pushes_all = VB.make_pushes(max(args.batch), setup.com_height, args.seed)
    report["config"] = dict(n_steps=setup.n_steps, max_time_s=args.max_time, scene=str(args.scene),
                            objects=setup.objects.tolist(), seed=args.seed, repeats=args.repeats)
    bare_jax = VB.make_bare_rollout(setup.n_steps)
    c_cache: dict = {}
    out.parent.mkdir(parents=True, exist_ok=True)
    for batch in sorted(args.batch):
        for impl in args.impl:
            report["rows"].append(bench_impl(impl, batch, args, pushes_all, bare_jax))
            jax.clear_caches()
            ratios(report)
            out.write_text(json.dumps(report, indent=2, default=float) + "\n")
        c = c_row(args, batch, setup.n_steps, c_cache)
        if c:
            report["c"][str(batch)] = c
        ratios(report)
        out.write_text(json.dumps(report, indent=2, default=float) + "\n")
    print_table(report)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

