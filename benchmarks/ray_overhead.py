"""The Ray backend's cost per shard on a local cluster, against the local backend on the same sweep (DESIGN 6).

A plan-tier sweep of ``--shards`` shards of ``--chunk`` pushes (the Figure 1
scene; the planner's work per shard is small, so what the backend adds
shows) runs three times into fresh folders, after a warm-up run that fills
the persistent compile cache:

- ``local``: this process, shard after shard;
- ``ray, 1 worker``: a local Ray cluster of one CPU: the same serial work,
  plus Ray's task dispatch, the worker's start-up (its imports, the robot,
  the compiled programs from the persistent cache: once per worker) and the
  results' return;
- ``ray, N workers``: ``--workers`` CPUs.

Each shard's own compute time (``runner.LAST_TIMING``) is recorded by both
backends, so the overhead per shard is (wall - worker start-up - compute) /
shards. Also recorded: the bytes per row of the Parquet datasets given with
``--dataset`` (validate or oracle tier), for the data volume of large
sweeps. Prints a table and writes JSON (``--out``, default
``benchmarks/results/ray-overhead-<platform>.json``).

    .venv/bin/python -m benchmarks.ray_overhead --dataset out/paper_scene out/paper_scene_oracle540
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks._machine import machine_info, write_result  # noqa: E402

SWEEP = """
[sweep]
name = "ray_overhead"
tier = "plan"
chunk_size = {chunk}

[grid]
directions_deg = {{start = 0, stop = 360, step = {step}}}
forces_n = {forces}
durations_s = [0.1]
scenes = ["{scene}"]
"""


def _sweep_file(folder: pathlib.Path, shards: int, chunk: int) -> pathlib.Path:
    pushes = shards * chunk
    directions = 72
    forces = [round(150 + 700 * i / (pushes // directions - 1), 3) for i in range(pushes // directions)]
    path = folder / "ray_overhead.toml"
    path.write_text(SWEEP.format(chunk=chunk, step=360 // directions, forces=forces,
                                 scene=ROOT / "sweeps" / "figure1_scene.toml"))
    return path


def _run(config_path, out, backend: str, workers: int | None) -> dict:
    from mjxfall import store
    from mjxfall.sweep.backends import run_sweep
    from mjxfall.sweep.config import load_sweep

    config = load_sweep(config_path)
    tick = time.perf_counter()
    stats = run_sweep(config, store.Dataset(out), backend=backend, progress=False, ray_num_cpus=workers,
                      stall_timeout_s=0)
    wall = time.perf_counter() - tick
    return dict(backend=backend, workers=workers, wall_s=wall, shards=stats.ran_shards, pushes=stats.ran_pushes,
                compute_s=stats.first_call_s + stats.steady_s, first_call_s=stats.first_call_s)


def _ray_start_s(workers: int) -> float:
    """ray.init + one trivial task + shutdown: the cluster's own start-up."""
    import ray

    tick = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
    ray.get(ray.remote(lambda: 0).remote())
    ray.shutdown()
    return time.perf_counter() - tick


def bytes_per_row(folder: str) -> dict:
    import pyarrow.parquet as pq

    files = sorted(pathlib.Path(folder).glob("**/*.parquet"))
    rows = sum(pq.ParquetFile(f).metadata.num_rows for f in files)
    size = sum(f.stat().st_size for f in files)
    return dict(dataset=folder, files=len(files), rows=rows, bytes=size, bytes_per_row=size / max(rows, 1))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--shards", type=int, default=24)
    parser.add_argument("--chunk", type=int, default=72, help="pushes per shard (a multiple of 72)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--dataset", nargs="*", default=[], help="Parquet datasets to measure bytes per row of")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.chunk % 72:
        parser.error("--chunk must be a multiple of 72 (the sweep's directions)")
    os.environ.setdefault("MJXFALL_CACHE_DIR", str(ROOT / ".cache" / "jax-ray-bench"))

    with tempfile.TemporaryDirectory() as tmp:
        folder = pathlib.Path(tmp)
        path = _sweep_file(folder, args.shards, args.chunk)
        warm = _run(path, folder / "warm", "local", None)  # fills the persistent cache
        runs = [_run(path, folder / "local", "local", None)]
        start_1 = _ray_start_s(1)
        runs.append(_run(path, folder / "ray1", "ray", 1))
        start_n = _ray_start_s(args.workers)
        runs.append(_run(path, folder / "rayN", "ray", args.workers))
    local = runs[0]
    per_shard_local = local["wall_s"] / local["shards"]
    for r, start in zip(runs[1:], (start_1, start_n)):
        r["cluster_start_s"] = start
        # The workers' start-up shows as the first shard's extra time on each worker (compute_s includes it).
        r["overhead_per_shard_s"] = (r["wall_s"] - start - r["compute_s"] / r["workers"]) / r["shards"]
    result = dict(machine=machine_info("mujoco", "mujoco-mjx", "ray"), shards=args.shards, chunk=args.chunk,
                  warmup=warm, runs=runs, local_wall_per_shard_s=per_shard_local,
                  datasets=[bytes_per_row(d) for d in args.dataset])
    print(f"\n{args.shards} plan-tier shards of {args.chunk} pushes (the compile cache warm)\n")
    print("| backend | workers | wall s | compute s (sum over shards) | cluster start s | overhead per shard s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for r in runs:
        print(f"| {r['backend']} | {r['workers'] or 1} | {r['wall_s']:.2f} | {r['compute_s']:.2f} | "
              f"{r.get('cluster_start_s', 0):.2f} | {r.get('overhead_per_shard_s', float('nan')):.3f} |")
    for d in result["datasets"]:
        print(f"{d['dataset']}: {d['rows']} rows in {d['files']} files, {d['bytes_per_row']:.0f} bytes per row")
    print(f"wrote {write_result(result, 'ray-overhead', args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
