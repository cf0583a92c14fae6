"""A sweep's start-up: the persistent compilation cache against executables kept whole (mjxfall.sim.executables).

Runs ``mjxfall sweep <file>`` four times, each a new process, into one fresh
cache folder (``MJXFALL_CACHE_DIR``), and times each whole process:

1. ``cold``: an empty cache, executables off (``MJXFALL_EXECUTABLES=0``):
   every program traced, lowered and compiled;
2. ``compilation cache``: executables off again: every program traced and
   lowered, then loaded from JAX's persistent cache;
3. ``executables, first``: executables on: the MJX passes compiled afresh
   and written whole (the rest as in 2);
4. ``executables``: executables on again: the MJX passes loaded whole, with
   no trace.

Every run's rows are checked equal to the first run's, bit for bit, and each
run's compile log (``MJXFALL_COMPILE_LOG``) gives its seconds of tracing,
lowering and XLA compiling and how many programs XLA compiled. Prints a
table and writes ``benchmarks/results/startup-<platform>.json``.

    .venv/bin/python benchmarks/startup.py                         # sweeps/quick.toml (16 pushes, 4 shards)
    .venv/bin/python benchmarks/startup.py benchmarks/sweep_10k.toml --tier validate
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._machine import count_files, machine_info, write_result  # noqa: E402

RUNS = (("cold", "0"), ("compilation cache", "0"), ("executables, first", "1"), ("executables", "1"))


def compile_log_totals(path: pathlib.Path) -> dict:
    """Seconds per stage (trace, lower, compile, cache load) and programs XLA compiled, from a compile log
    (``mjxfall.sweep.devices.log_compiles``)."""
    totals = {"trace_s": 0.0, "lower_s": 0.0, "compile_s": 0.0, "cache_load_s": 0.0, "programs_compiled": 0}
    names = {"trace": "trace_s", "lower": "lower_s", "compile": "compile_s", "cache load": "cache_load_s"}
    if path.exists():
        for line in path.read_text().splitlines():
            fields = line.split("\t")
            if len(fields) >= 3 and fields[2] in names:
                totals[names[fields[2]]] += float(fields[1])
                totals["programs_compiled"] += fields[2] == "compile"
    return {k: round(v, 2) if isinstance(v, float) else v for k, v in totals.items()}


def run_sweep(sweep: pathlib.Path, out: pathlib.Path, cache: pathlib.Path, executables: str, extra: list) -> dict:
    log = out.parent / f"{out.name}-compile.tsv"
    env = {**os.environ, "MJXFALL_CACHE_DIR": str(cache), "MJXFALL_EXECUTABLES": executables,
           "MJXFALL_COMPILE_LOG": str(log)}
    tick = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "mjxfall.cli", "sweep", str(sweep), "--out", str(out), *extra],
                          env=env, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - tick
    if done.returncode != 0:
        raise SystemExit(f"mjxfall sweep failed ({done.returncode}): {done.stderr.strip()[-800:]}")
    text = " ".join(done.stdout.split())
    sweep_wall = re.search(r"wall ([0-9.]+) s", text)
    loaded = re.search(r"MJX passes: (\d+) executables loaded from \S+, (\d+) compiled and kept", text)
    return dict(process_wall_s=round(wall, 2), sweep_wall_s=float(sweep_wall.group(1)) if sweep_wall else None,
                executables_loaded=int(loaded.group(1)) if loaded else 0,
                executables_compiled=int(loaded.group(2)) if loaded else 0, **compile_log_totals(log))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", nargs="?", type=pathlib.Path, default=ROOT / "sweeps" / "quick.toml")
    parser.add_argument("--tier", default=None, help="--tier of mjxfall sweep (default: the file's)")
    parser.add_argument("--out", type=pathlib.Path, default=None, help="JSON path")
    args = parser.parse_args(argv)

    from mjxfall import store

    extra = ["--quiet"] + (["--tier", args.tier] if args.tier else [])
    work = pathlib.Path(tempfile.mkdtemp(prefix="mjxfall-startup-"))
    cache = work / "cache"
    rows, first = [], None
    try:
        for i, (name, executables) in enumerate(RUNS):
            out = work / f"run{i}"
            row = dict(run=name, **run_sweep(args.sweep, out, cache, executables, extra),
                       cache_files=count_files(cache))
            frame = store.read_dataset(out)
            if first is None:
                first = frame
            row["rows_equal_first"] = bool(frame.equals(first))
            rows.append(row)
            print(f"{name:>20}: process {row['process_wall_s']:7.1f} s, sweep {row['sweep_wall_s']} s, "
                  f"executables loaded {row['executables_loaded']}, compiled {row['executables_compiled']}, "
                  f"rows equal {row['rows_equal_first']}", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    print()
    print(f"{'run':>20} | {'process s':>9} | {'sweep s':>8} | {'loaded':>6} | {'compiled':>8} | "
          f"{'trace s':>7} | {'lower s':>7} | {'XLA s (programs)':>16} | rows equal")
    for r in rows:
        print(f"{r['run']:>20} | {r['process_wall_s']:9.1f} | {r['sweep_wall_s'] or float('nan'):8.1f} | "
              f"{r['executables_loaded']:6d} | {r['executables_compiled']:8d} | {r['trace_s']:7.1f} | "
              f"{r['lower_s']:7.1f} | {r['compile_s']:8.1f} ({r['programs_compiled']:4d}) | {r['rows_equal_first']}")
    result = dict(machine=machine_info("mujoco", "mujoco-mjx"), sweep=str(args.sweep.relative_to(ROOT)
                  if args.sweep.is_relative_to(ROOT) else args.sweep), tier=args.tier, pushes=len(first), runs=rows)
    print(f"wrote {write_result(result, 'startup', args.out)}")
    return result


if __name__ == "__main__":
    main()
