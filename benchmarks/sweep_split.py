"""Where a validated sweep's time goes: one chunk of a sweep file, stage by stage (DESIGN 6).

The validate tier of the first chunk of a sweep file (default
``benchmarks/sweep_10k.toml``: 10,080 pushes in one chunk, the full
controller, outcomes run to rest), composed from the same library calls as
``mjxfall.sweep.runner.compute_shard`` but blocked and timed after each stage:

- ``setup``: read and resolve the sweep file, load the robot, ``mjx.put_model``;
- ``transfer``: the chunk's pushes and object rows onto the device;
- ``pass1``: ``rollout.pass1`` (the baseline, to its triggers and to rest);
- ``planner``: ``validate.plan_batch`` on the latched states;
- ``pass2``: ``pass2.pass2`` under the sweep's controller;
- ``outcomes``: ``validate.verdicts`` (rescued, harmed, errors);
- ``rows``: ``runner.validate_rows`` (device to host, the Parquet columns);
- ``parquet``: the DataFrame written with pyarrow to a temporary file.

The chunk runs twice in one process. The first run pays tracing, lowering
and the XLA compile, or the load of the compiled program from JAX's
persistent cache where it holds one (``MJXFALL_CACHE_DIR``, else
``--cache-dir``): ``jax.monitoring``'s events give, per stage, the seconds
spent tracing, lowering, compiling, and the cache hits and retrieval time.
The second run is the warm figure. Run the script twice with the same cache
folder for a cold and then a warm-cache process (``benchmarks/gpu.sh split``).

Prints a table and writes JSON (``--out``, default
``benchmarks/results/sweep-split-<platform>.json``, a list: one record per
process is appended).

    .venv/bin/python -m benchmarks.sweep_split sweeps/paper_scene.toml --cache-dir /tmp/jax-split
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from benchmarks._machine import machine_info  # noqa: E402
from benchmarks.validate import compile_events  # noqa: E402
from mjxfall.sim import engine  # noqa: E402

STAGES = ("setup", "transfer", "pass1", "planner", "pass2", "outcomes", "rows", "parquet")


def run_chunk(config_path: str, size_limit: int | None, impl: str | None = None) -> tuple[dict, dict, int, dict]:
    """One chunk, stage by stage: ({stage: seconds}, {stage: compile events}, pushes, summary)."""
    from mjxfall.sim import outcomes, rollout
    from mjxfall.sim.controller import controller_for
    from mjxfall.sim.pass2 import pass2
    from mjxfall.sim.validate import plan_batch, verdicts
    from mjxfall.sweep import runner
    from mjxfall.sweep.config import load_sweep
    from mjxfall.sweep.grid import push_grid

    seconds, events = {}, {}
    state: dict = {}

    def stage(name, fn):
        with compile_events() as ev:
            tick = time.perf_counter()
            out = jax.block_until_ready(fn())
            seconds[name] = time.perf_counter() - tick
        events[name] = {k: v for k, v in ev.items() if k != "largest_backend_compiles" or v}
        return out

    def setup():
        config = load_sweep(config_path, impl=impl)
        ctx = runner.context(config, 0, 0)
        state.update(config=config, ctx=ctx)
        return ctx.mx

    stage("setup", setup)
    config, ctx = state["config"], state["ctx"]
    size = min(config.chunk_size, config.grid.n_pushes, size_limit or config.chunk_size)
    variant = runner.controller_variants(config)[0][0]
    rcfg = ctx.rollout_configs[0]
    planner = ctx.planner_configs[0]
    tables = outcomes.geom_tables(ctx.robot)
    names = config.scenes[0].object_names

    def transfer():
        grid = push_grid(config, 0)
        objects = runner.scene_objects(config, 0)
        pushes = runner._place(grid.pushes(0, size, size))
        batched = runner._place(jax.numpy.broadcast_to(jax.numpy.asarray(objects), (size,) + objects.shape))
        state.update(pushes=pushes, objects=batched)
        return pushes, batched

    pushes, objects = stage("transfer", transfer)
    p1 = stage("pass1", lambda: rollout.pass1(ctx.mx, ctx.robot, pushes, objects, rcfg, tables))
    plans = stage("planner", lambda: plan_batch(p1, objects, ctx.params, planner))
    controller = None if variant == "none" else controller_for(variant, ctx.robot)
    p2 = stage("pass2", lambda: pass2(ctx.mx, ctx.robot, pushes, objects, p1, plans, rcfg, controller,
                                      tables=tables, robot_params=ctx.params))
    val = stage("outcomes", lambda: verdicts(p1, p2, plans))
    cols = stage("rows", lambda: runner.validate_rows(val, size, names, ctx.bodies))

    def parquet():
        frame = pd.DataFrame({"push_id": np.arange(size, dtype=np.int64), **cols})
        with tempfile.TemporaryDirectory() as folder:
            path = pathlib.Path(folder) / "shard.parquet"
            frame.to_parquet(path, engine="pyarrow", index=False)
            state["parquet_bytes"] = path.stat().st_size
        return 0

    stage("parquet", parquet)
    state["summary"] = dict(variant=variant, n_steps=int(rcfg.n_steps), pass1_steps_run=int(p1.steps_run[0]),
                            pass2_steps_run=int(p2.steps_run[0]), slots=int(rcfg.slots),
                            rescued=int(np.sum(cols["rescued"])), harmed=int(np.sum(cols["harmed"])),
                            parquet_bytes=int(state["parquet_bytes"]))
    return seconds, events, size, state["summary"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config", nargs="?", default=str(ROOT / "benchmarks" / "sweep_10k.toml"))
    parser.add_argument("--pushes", type=int, default=None, help="at most this many pushes of the first chunk")
    parser.add_argument("--cache-dir", default=None, help="persistent compile cache (default: MJXFALL_CACHE_DIR)")
    parser.add_argument("--label", default="", help="a name for this process's record (cold, warm)")
    parser.add_argument("--impl", default=None, choices=engine.IMPLS,
                        help="the MJX implementation (default: the file's [sim] impl)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    cache = args.cache_dir or os.environ.get("MJXFALL_CACHE_DIR")
    if cache:
        os.environ["MJXFALL_CACHE_DIR"] = cache
        from mjxfall.sweep.runner import enable_compile_cache

        enable_compile_cache(cache)
    files_before = sum(1 for _ in pathlib.Path(cache).rglob("*")) if cache and pathlib.Path(cache).exists() else 0
    first, first_events, size, summary = run_chunk(args.config, args.pushes, args.impl)
    second, _, _, _ = run_chunk(args.config, args.pushes, args.impl)
    record = dict(label=args.label, config=args.config, impl=args.impl or "file", pushes=size, cache_dir=cache,
                  cache_files_before=files_before,
                  machine=machine_info("mujoco", "mujoco-mjx"), first_run_s=first, second_run_s=second,
                  first_run_compile_events=first_events, **summary)
    print(f"\n{size:,} pushes, controller {summary['variant']}, pass 1 ran {summary['pass1_steps_run']} and pass 2 "
          f"{summary['pass2_steps_run']} of {summary['n_steps']} steps ({args.label or 'this process'})")
    print("| stage | first run s | of which trace + lower + compile s | cache hits (retrieval s) | second run s |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for name in STAGES:
        ev = first_events[name]
        compile_s = ev.get("trace_s", 0.0) + ev.get("lower_s", 0.0) + ev.get("backend_s", 0.0)
        print(f"| {name} | {first[name]:.2f} | {compile_s:.2f} | {ev.get('persistent_cache_hits', 0)} "
              f"({ev.get('cache_retrieval_s', 0.0):.2f}) | {second[name]:.2f} |")
    print(f"| total | {sum(first.values()):.2f} | | | {sum(second.values()):.2f} |")
    out = pathlib.Path(args.out or ROOT / "benchmarks" / "results" / f"sweep-split-{jax.devices()[0].platform}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    records = json.loads(out.read_text()) if out.exists() else []
    records.append(record)
    out.write_text(json.dumps(records, indent=2, default=float))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
