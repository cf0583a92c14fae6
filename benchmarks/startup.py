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

Every run's rows are checked equal to the first run's, bit for bit. Prints a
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


def run_sweep(sweep: pathlib.Path, out: pathlib.Path, cache: pathlib.Path, executables: str, extra: list) -> dict:
    env = {**os.environ, "MJXFALL_CACHE_DIR": str(cache), "MJXFALL_EXECUTABLES": executables}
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
                executables_compiled=int(loaded.group(2)) if loaded else 0)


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
    print(f"{'run':>20} | {'process s':>9} | {'sweep s':>8} | {'loaded':>6} | {'compiled':>8} | rows equal")
    for r in rows:
        print(f"{r['run']:>20} | {r['process_wall_s']:9.1f} | {r['sweep_wall_s'] or float('nan'):8.1f} | "
              f"{r['executables_loaded']:6d} | {r['executables_compiled']:8d} | {r['rows_equal_first']}")
    result = dict(machine=machine_info("mujoco", "mujoco-mjx"), sweep=str(args.sweep.relative_to(ROOT)
                  if args.sweep.is_relative_to(ROOT) else args.sweep), tier=args.tier, pushes=len(first), runs=rows)
    print(f"wrote {write_result(result, 'startup', args.out)}")
    return result


if __name__ == "__main__":
    main()
