"""The XLA:CPU deadlock behind stalled sweeps, reduced to jnp.linalg.cholesky, with and without mjxfall's guard.

A jitted loop whose body holds four independent vmapped Cholesky
factorisations of (B, n, n) float32 matrices, as an MJX step holds two (the
mass matrix and the solver's Hessian). jaxlib splits a batched ``potrf``
over XLA's intra-op pool once B * n^3 / 3 exceeds 200,000 FLOP and blocks
its pool thread until the parts finish; with as many such calls running as
the pool has threads (one per core), none is left to run the parts. Each case
runs in a fresh process with a time limit, so a hang reads as ``deadlocked``.
``mjxfall.sim.lapack_guard`` (installed by ``import mjxfall.sim``) maps the
batch in chunks that jaxlib runs inline.

    python benchmarks/lapack_pool_deadlock.py                # table + benchmarks/results/lapack_pool_deadlock.json
    python benchmarks/lapack_pool_deadlock.py --limit-s 30

The deadlock needs a pool of fewer threads than calls at once: on a machine
with four or more cores, run it under ``taskset -c 0,1`` to see it.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

CHILD = r"""
import sys, time
import jax, jax.numpy as jnp
if sys.argv[4] == "guard":
    import mjxfall.sim  # installs mjxfall.sim.lapack_guard
B, n, steps = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
chol = jax.vmap(jnp.linalg.cholesky)

def body(i, c):
    a, b = c
    return (a + 1e-9 * (chol(a) + chol(3.0 * a)), b + 1e-9 * (chol(b) + chol(3.0 * b)))

a0 = jnp.broadcast_to(jnp.eye(n) * n + jnp.ones((n, n)), (B, n, n))
run = jax.jit(lambda a, b: jax.lax.fori_loop(0, steps, body, (a, b)))
jax.block_until_ready(run(a0, 2.0 * a0))  # compile
t = time.perf_counter()
jax.block_until_ready(run(a0, 2.0 * a0))
print(time.perf_counter() - t)
"""


def run_case(batch: int, n: int, steps: int, guard: bool, limit_s: float) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    tick = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-c", CHILD, str(batch), str(n), str(steps),
                               "guard" if guard else "plain"], capture_output=True, text=True, timeout=limit_s,
                              env=env)
    except subprocess.TimeoutExpired:
        return {"batch": batch, "n": n, "guard": guard, "result": "deadlocked", "run_s": None,
                "wall_s": round(time.perf_counter() - tick, 1)}
    if proc.returncode != 0:
        return {"batch": batch, "n": n, "guard": guard, "result": f"failed: {proc.stderr.strip()[-200:]}",
                "run_s": None, "wall_s": round(time.perf_counter() - tick, 1)}
    return {"batch": batch, "n": n, "guard": guard, "result": "completed",
            "run_s": round(float(proc.stdout.strip().splitlines()[-1]), 3),
            "wall_s": round(time.perf_counter() - tick, 1)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=32, help="matrix size (an MJX model's nv)")
    parser.add_argument("--steps", type=int, default=2000, help="loop iterations")
    parser.add_argument("--batches", type=int, nargs="+", default=[8, 64, 256])
    parser.add_argument("--limit-s", type=float, default=60.0, help="seconds before a case counts as deadlocked")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("benchmarks/results/lapack_pool_deadlock.json"))
    args = parser.parse_args(argv)

    from mjxfall.sim.lapack_guard import LAPACK_INLINE_FLOP, chunk_size, pool_threads

    threads = pool_threads()
    flop = args.n ** 3 // 3
    rows = []
    print(f"XLA:CPU intra-op pool: {threads} threads; potrf of {args.n}x{args.n}: {flop} FLOP, split by jaxlib "
          f"above a batch of {(LAPACK_INLINE_FLOP - 1) // flop}; the guard's chunk: {chunk_size(flop)}")
    print(f"{'batch':>6} {'guard':>6} {'result':>11} {'loop s':>8}")
    for batch in args.batches:
        for guard in (False, True):
            row = run_case(batch, args.n, args.steps, guard, args.limit_s)
            rows.append(row)
            loop = "-" if row["run_s"] is None else f"{row['run_s']:.2f}"
            print(f"{batch:>6} {'on' if guard else 'off':>6} {row['result'][:11]:>11} {loop:>8}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"pool_threads": threads, "n": args.n, "steps": args.steps,
                                    "limit_s": args.limit_s, "cases": rows}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
