"""Where the bare MJX step's time goes: the same scan on variants of the model, beside MuJoCo C.

``benchmarks/validate.py`` measures the validation tier against bare
``mjx.step`` and against MuJoCo C (``mujoco.rollout``). This script asks why
the ratio to C is what it is: it times the bare scan
``jit(vmap(scan(mjx.step)))`` of ``benchmarks.validate.make_bare_rollout``
on variants of the robot's model that take one cost away at a time, and runs
MuJoCo C on the same variant from the same starts, so each row gives MJX,
C, and their ratio:

- ``full``: the model as shipped (13 floor pairs, Newton 4 / line search 6);
- ``soles_only``: only the two sole pairs (8 contacts instead of 31): what
  the contacts of the body's other geoms cost while it stands;
- ``newton_1x1``: all pairs, ``iterations=1, ls_iterations=1``: what the
  solver's iterations cost;
- ``no_contact``: ``mjDSBL_CONTACT`` (joint limits remain): collision plus
  the contact rows of the solver;
- ``no_constraint``: ``mjDSBL_CONSTRAINT``: the smooth dynamics alone
  (kinematics, CRB, factorisation, integration).

Variants change the physics (a robot without contacts falls through the
floor); they are a profile, not a model to use. How much each changes it is
measured too: the distance between the root's final position under the
variant and under the full model, both in C from the same starts, beside
the distance between MJX's and C's final root on the same variant (the
float32 and chaos floor under it). Every environment starts at
the nominal pose with its trunk at a push's impulse velocity (the pushed
start of ``benchmarks/validate.py``), zero control, in MJX and in C alike.
Compilation is excluded (all variants are compiled first, in parallel
threads); each figure is the median of ``--repeats`` timed passes after a
warm-up, ``block_until_ready`` before the clock is read. Prints a table and
writes JSON.

    python -m benchmarks.contact_profile --batch 8192 --out $OUT/contact-profile-gpu.json   # GPU
    .venv/bin/python -m benchmarks.contact_profile --batch 64              # this CPU
    .venv/bin/python -m benchmarks.contact_profile --no-mjx --batch 1024   # C only: rates, deviations
"""

from __future__ import annotations

import argparse
import concurrent.futures
import copy
import json
import os
import pathlib
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import mujoco  # noqa: E402
import mujoco.rollout  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from benchmarks import validate as VB  # noqa: E402
from benchmarks._machine import machine_info  # noqa: E402
from mjxfall.robot import nominal_data  # noqa: E402

VARIANTS = ("full", "soles_only", "newton_1x1", "no_contact", "no_constraint")


def variant_model(setup: VB.Setup, name: str) -> mujoco.MjModel:
    """The robot's MjModel with one cost removed (see the module docstring)."""
    if name == "soles_only":
        spec = mujoco.MjSpec.from_file(str(setup.robot.model_path))
        for pair in list(spec.pairs):
            if "sole" not in pair.name:
                spec.delete(pair)
        model = spec.compile()
        if model.npair == setup.mj_model.npair or model.nq != setup.mj_model.nq:
            raise SystemExit(f"soles_only: could not keep only the sole pairs of {setup.robot.model_path}")
        return model
    model = copy.deepcopy(setup.mj_model)
    if name == "newton_1x1":
        model.opt.iterations, model.opt.ls_iterations = 1, 1
    elif name == "no_contact":
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    elif name == "no_constraint":
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    elif name != "full":
        raise SystemExit(f"--variants: unknown variant {name!r} (one of {', '.join(VARIANTS)})")
    return model


def pushed_states(setup: VB.Setup, model: mujoco.MjModel, qvel: np.ndarray) -> np.ndarray:
    """``mjSTATE_FULLPHYSICS`` rows (n, nstate): the nominal pose, each with its own qvel (n, nv)."""
    data = nominal_data(setup.robot)
    kind = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = np.empty((qvel.shape[0], mujoco.mj_stateSize(model, kind)))
    for i, v in enumerate(qvel):
        data.qvel[:] = v
        mujoco.mj_getState(model, data, states[i], kind)
    return states


def time_c(model: mujoco.MjModel, states: np.ndarray, n_steps: int, nthread: int, chunk: int,
           repeats: int) -> tuple[dict, np.ndarray]:
    """``mujoco.rollout`` of every start (n, nstate), zero control.

    Returns the median wall seconds of ``repeats`` passes (after a warm-up
    pass) and the final states (n, nstate).
    """
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    final = np.empty_like(states)
    with mujoco.rollout.Rollout(nthread=nthread if nthread > 1 else 0) as pool:
        def one_pass():
            t0 = time.perf_counter()
            for lo in range(0, states.shape[0], chunk):
                init = states[lo:lo + chunk]
                out, _ = pool.rollout(model, datas, init, np.zeros((init.shape[0], 1, model.nu)), nstep=n_steps,
                                      initial_warmstart=np.zeros((init.shape[0], model.nv)))
                final[lo:lo + chunk] = out[:, -1]
            return time.perf_counter() - t0

        one_pass()  # warm-up (thread start, first-touch allocations)
        times = [one_pass() for _ in range(max(repeats, 1))]
    return dict(median_s=statistics.median(times), pass_times_s=times), final


def time_mjx(compiled, mx, d0, repeats: int) -> tuple[dict, np.ndarray]:
    """Median wall seconds of ``repeats`` calls (after a warm-up call) and the final qpos (batch, nq)."""
    final = jax.block_until_ready(compiled(mx, d0))  # warm-up
    times = []
    for _ in range(max(repeats, 1)):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(mx, d0))
        times.append(time.perf_counter() - t0)
    return dict(median_s=statistics.median(times), pass_times_s=times), np.asarray(final.qpos, np.float64)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=None, help="environments (default 8192 on GPU, 64 on CPU)")
    parser.add_argument("--horizon", type=float, default=1.0, help="rollout horizon, s")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), help=f"any of {', '.join(VARIANTS)}")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes (median reported)")
    parser.add_argument("--c-threads", type=int, default=os.cpu_count(), help="MuJoCo C rollout threads")
    parser.add_argument("--c-max-batch", type=int, default=8192, help="most environments the C rollout is timed on")
    parser.add_argument("--c-chunk", type=int, default=2048, help="environments per mujoco.rollout call")
    parser.add_argument("--no-mjx", action="store_true",
                        help="MuJoCo C only (its rates and deviations; no MJX compile)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None,
                        help="JSON path (default benchmarks/results/contact-profile-<platform>.json)")
    args = parser.parse_args(argv)
    for name in args.variants:
        if name not in VARIANTS:
            parser.error(f"--variants: unknown variant {name!r} (one of {', '.join(VARIANTS)})")

    t_start = time.perf_counter()
    machine = machine_info("mujoco", "mujoco-mjx")
    batch = args.batch or (8192 if machine["platform"] == "gpu" else 64)
    setup = VB.Setup(max_time=args.horizon)
    n_steps = setup.n_steps
    pushes = VB.push_chunk(VB.make_pushes(batch, setup.com_height, args.seed), 0, batch, batch)
    out = pathlib.Path(args.out or ROOT / "benchmarks" / "results" / f"contact-profile-{machine['platform']}.json")

    models = {name: variant_model(setup, name) for name in args.variants}
    bare = VB.make_bare_rollout(n_steps)
    starts = {}
    for name, model in models.items():
        mx = mjx.put_model(model)
        starts[name] = (mx, VB.pushed_initial_data(setup, pushes, VB.bare_initial_data(setup, batch, mx)))

    print(f"{setup.robot.name}: {n_steps} steps, batch {batch:,}, variants {', '.join(models)}"
          + ("" if args.no_mjx else f"; compiling in {len(models)} threads"), flush=True)

    def compile_one(name):
        t0 = time.perf_counter()
        mx, d0 = starts[name]
        compiled = bare.lower(mx, d0).compile()
        return name, compiled, time.perf_counter() - t0

    compiled = {}
    if not args.no_mjx:
        with concurrent.futures.ThreadPoolExecutor(len(models)) as pool:
            for name, fn, seconds in pool.map(compile_one, models):
                compiled[name] = (fn, seconds)

    rows = []
    n_c = min(batch, args.c_max_batch)
    root = 1 + setup.robot.root_qpos_adr  # the root position in a FULLPHYSICS row (time first)
    c_final_full = None
    for name, model in models.items():
        mx, d0 = starts[name]
        qvel = np.asarray(d0.qvel[:n_c], np.float64)
        t_c, c_final = time_c(model, pushed_states(setup, model, qvel), n_steps, args.c_threads, args.c_chunk,
                              args.repeats)
        if name == "full":
            c_final_full = c_final
        ncon, nefc = VB.mjx_sizes(mjx.make_data(mx))
        row = dict(
            variant=name, npair=int(model.npair), iterations=int(model.opt.iterations),
            ls_iterations=int(model.opt.ls_iterations), disableflags=int(model.opt.disableflags),
            ncon=ncon, nefc=nefc,
            c=dict(t_c, envs_timed=n_c), c_env_steps_per_s=n_c * n_steps / t_c["median_s"],
        )
        if c_final_full is not None:
            # how far the variant's robot ends up from the full model's, in C: the physics each lever gives up
            dev = np.linalg.norm(c_final[:, root:root + 3] - c_final_full[:, root:root + 3], axis=1)
            row.update(c_root_deviation_m=dict(median=float(np.median(dev)), p95=float(np.percentile(dev, 95)),
                                               max=float(dev.max())))
        if not args.no_mjx:
            t_mjx, qpos = time_mjx(compiled[name][0], mx, d0, args.repeats)
            row.update(compile_s=compiled[name][1], mjx=t_mjx, mjx_env_steps_per_s=batch * n_steps / t_mjx["median_s"])
            # MJX (float32) against C (float64) on the same variant: the floor under the deviations above
            adr = setup.robot.root_qpos_adr
            dev = np.linalg.norm(qpos[:n_c, adr:adr + 3] - c_final[:, root:root + 3], axis=1)
            row.update(mjx_vs_c_root_deviation_m=dict(median=float(np.median(dev)), p95=float(np.percentile(dev, 95)),
                                                      max=float(dev.max())))
            row["mjx_over_c"] = row["mjx_env_steps_per_s"] / row["c_env_steps_per_s"]
        rows.append(row)
        mjx_part = "" if args.no_mjx else f"MJX {row['mjx_env_steps_per_s']:>12,.0f}  "
        ratio = "" if args.no_mjx else f"  MJX/C {row['mjx_over_c']:5.2f}"
        print(f"  {name:14s} {mjx_part}C {row['c_env_steps_per_s']:>12,.0f}{ratio}", flush=True)

    full = next((r for r in rows if r["variant"] == "full"), rows[0])

    def cell(r, key, fmt):
        return format(r[key], fmt) if key in r else "-"

    print(f"\nbare MJX scan, {batch:,} envs x {n_steps} steps, pushed starts; C: {args.c_threads} threads on "
          f"{n_c:,} envs; device {machine['device_kind']}; root dev = C final root position vs full's, "
          f"MJX-C dev = MJX's vs C's on the same variant (m, median / max)")
    print(f"{'variant':14s} {'pairs':>5s} {'ncon':>5s} {'nefc':>5s} {'iter/ls':>7s} {'MJX env-steps/s':>16s} "
          f"{'x full':>7s} {'C env-steps/s':>14s} {'MJX/C':>6s} {'compile s':>9s} {'root dev m':>13s} "
          f"{'MJX-C dev m':>13s}")
    for r in rows:
        speedup = (f"{r['mjx_env_steps_per_s'] / full['mjx_env_steps_per_s']:7.2f}"
                   if "mjx_env_steps_per_s" in r and "mjx_env_steps_per_s" in full else f"{'-':>7s}")
        dev = r.get("c_root_deviation_m")
        dev_text = f"{dev['median']:.3f} / {dev['max']:.3f}" if dev else "-"
        floor = r.get("mjx_vs_c_root_deviation_m")
        floor_text = f"{floor['median']:.3f} / {floor['max']:.3f}" if floor else "-"
        print(f"{r['variant']:14s} {r['npair']:5d} {r['ncon'] or 0:5d} {r['nefc'] or 0:5d} "
              f"{r['iterations']:>3d}/{r['ls_iterations']:<3d} {cell(r, 'mjx_env_steps_per_s', '16,.0f'):>16s} "
              f"{speedup} {r['c_env_steps_per_s']:14,.0f} {cell(r, 'mjx_over_c', '6.2f'):>6s} "
              f"{cell(r, 'compile_s', '9.1f'):>9s} {dev_text:>13s} {floor_text:>13s}")
    report = dict(benchmark="contact_profile", command=" ".join(sys.argv), machine=machine, batch=batch,
                  n_steps=n_steps, c_threads=args.c_threads, seed=args.seed, rows=rows,
                  elapsed_s=time.perf_counter() - t_start)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(report, indent=2, default=float) + "\n")
    tmp.replace(out)
    print(f"wrote {out} ({report['elapsed_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
