"""One process kept warm across sweeps: the same sweep run again and again by ``mjxfall.cli.main`` in one process.

A new process pays its start-up on every sweep (tracing, lowering, loading
compiled programs: ``benchmarks/startup.py``); a user's long-lived process
(a notebook, a service, a script that sweeps many files) pays it once, and
every later sweep of the same shapes runs its compiled programs directly.
This benchmark measures that: for each MJX implementation named (``--impl``),
a fresh child process runs ``mjxfall sweep <file>`` ``--runs`` times through
``mjxfall.cli.main`` into new output folders, on one fresh cache folder, and
times each call. Every run's rows are compared with the first run's, whole
and in their verdicts (strategy, statuses, hits, rescued, harmed): bit for bit
on a CPU; on a GPU, whose scatter-adds use atomics, rows differ at round-off
and a few verdicts with them, both counted here. Prints a table and writes
``benchmarks/results/warm-process-<platform>.json``.

    .venv/bin/python benchmarks/warm_process.py                                    # sweeps/quick.toml, jax
    python benchmarks/warm_process.py benchmarks/sweep_10k.toml --impl jax warp    # GPU
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import pathlib
import pickle
import re
import shutil
import subprocess
import sys
import tempfile
import time

import pandas as pd

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def rows_differing(frame, first) -> int:
    """Rows of ``frame`` not bit for bit equal to ``first``'s (NaN equals NaN; list cells compared whole)."""
    import numpy as np

    if len(frame) != len(first) or list(frame.columns) != list(first.columns):
        return max(len(frame), len(first))
    differing = np.zeros(len(frame), bool)
    for column in frame.columns:
        a, b = frame[column].to_numpy(), first[column].to_numpy()
        if a.dtype == object or b.dtype == object:
            differing |= np.array([pickle.dumps(x) != pickle.dumps(y) for x, y in zip(a, b)], bool)
        else:
            differing |= ~((a == b) | (pd.isna(a) & pd.isna(b)))
    return int(differing.sum())


VERDICTS = ("strategy", "baseline_status", "controller_status", "baseline_hit", "controller_hit", "rescued", "harmed")


def child(sweep: str, impl: str, runs: int, work: pathlib.Path) -> list[dict]:
    """Run the sweep ``runs`` times in this process; one record per run."""
    from mjxfall import store
    from mjxfall.cli import main

    records, first = [], None
    for i in range(runs):
        out = work / f"{impl}-run{i}"
        printed = io.StringIO()
        tick = time.perf_counter()
        with contextlib.redirect_stdout(printed):
            code = main(["sweep", sweep, "--out", str(out), "--impl", impl, "--quiet"])
        wall = time.perf_counter() - tick
        if code:
            raise SystemExit(f"mjxfall sweep failed ({code}) on run {i}")
        text = " ".join(printed.getvalue().split())
        sweep_wall = re.search(r"wall ([0-9.]+) s", text)
        frame = store.read_dataset(out)
        if first is None:
            first = frame
        records.append(dict(run=i + 1, impl=impl, call_wall_s=round(wall, 2),
                            sweep_wall_s=float(sweep_wall.group(1)) if sweep_wall else None,
                            rows=len(frame), rows_differing_from_first=rows_differing(frame, first),
                            verdicts_differing_from_first=rows_differing(frame[list(VERDICTS)],
                                                                         first[list(VERDICTS)])))
        print(json.dumps(records[-1]), file=sys.stderr, flush=True)
        shutil.rmtree(out, ignore_errors=True)
    return records


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", nargs="?", type=pathlib.Path, default=ROOT / "sweeps" / "quick.toml")
    parser.add_argument("--impl", nargs="+", default=["jax"], help="MJX implementations, a child process each")
    parser.add_argument("--runs", type=int, default=3, help="sweeps per process (the first one starts it up)")
    parser.add_argument("--executables", choices=("0", "1"), default="0",
                        help="MJXFALL_EXECUTABLES of the children (default off: a cold process)")
    parser.add_argument("--out", type=pathlib.Path, default=None, help="JSON path")
    parser.add_argument("--child", nargs=2, metavar=("IMPL", "WORK"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.child:
        impl, work = args.child
        print("RECORDS " + json.dumps(child(str(args.sweep), impl, args.runs, pathlib.Path(work))), flush=True)
        return {}

    from benchmarks._machine import machine_info, write_result

    rows = []
    for impl in args.impl:
        work = pathlib.Path(tempfile.mkdtemp(prefix=f"mjxfall-warm-{impl}-"))
        env = {**os.environ, "MJXFALL_CACHE_DIR": str(work / "cache"), "MJXFALL_EXECUTABLES": args.executables}
        try:
            tick = time.perf_counter()
            done = subprocess.run([sys.executable, __file__, str(args.sweep), "--runs", str(args.runs),
                                   "--child", impl, str(work)], env=env, stdout=subprocess.PIPE, text=True, cwd=ROOT)
            process_wall = time.perf_counter() - tick
        finally:
            shutil.rmtree(work, ignore_errors=True)
        lines = [line for line in done.stdout.splitlines() if line.startswith("RECORDS ")]
        if done.returncode != 0 or not lines:
            raise SystemExit(f"{impl}: the child failed ({done.returncode}); its error is printed above")
        records = json.loads(lines[-1][len("RECORDS "):])
        for record in records:
            record["process_wall_s"] = round(process_wall, 2)
        rows += records

    print(f"{'impl':>5} | {'run':>3} | {'call s':>8} | {'sweep s':>8} | {'rows':>6} | rows differing from run 1 (in a verdict)")
    for r in rows:
        print(f"{r['impl']:>5} | {r['run']:3d} | {r['call_wall_s']:8.2f} | {r['sweep_wall_s'] or float('nan'):8.2f} | "
              f"{r['rows']:6d} | {r['rows_differing_from_first']} ({r['verdicts_differing_from_first']})")
    result = dict(machine=machine_info("mujoco", "mujoco-mjx", "warp-lang"),
                  sweep=str(args.sweep.relative_to(ROOT) if args.sweep.is_relative_to(ROOT) else args.sweep),
                  executables=args.executables, runs=rows)
    print(f"wrote {write_result(result, 'warm-process', args.out)}")
    return result


if __name__ == "__main__":
    main()
