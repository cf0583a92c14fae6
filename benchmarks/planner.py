"""Planner-tier benchmark: jit(vmap(plan_push)) against a plain NumPy loop (DESIGN 6).

Pushes planned per second with the full candidate set (default config: 39
candidates, 20 ms RK4 steps over 1.5 s) for the plan tier's kernel form,
``jax.jit(jax.vmap(lambda push: plan_push(push, objects, robot, config)))``
(the scene, robot and config closed over, as ``mjxfall.sweep.plan_tier``
does), at several batch sizes, side by side with ``benchmarks/numpy_planner.py``
(the same math as a per-push Python loop) on the first pushes of the same
batch. Prints a table and writes JSON.

Method:
- Throughput excludes compilation. Each batch is split into per-call chunks
  of at most ``--max-call-batch`` pushes (the last one padded, so one compile
  serves every chunk); all chunks are on the device before the clock starts.
  One untimed warm-up pass, then ``--repeats`` timed passes; each pass ends
  with ``jax.block_until_ready`` on the results, which stay on the device (no
  device-to-host copy in the figure). The headline is the median pass; the
  best is reported too.
- Compile time: trace + lower + XLA compile of the per-call shape, measured
  with ``jit(...).lower(...).compile()`` in this process with no persistent
  cache (cold). With ``--cache-dir``, two fresh child processes compile the
  largest per-call shape with JAX's persistent compilation cache in that
  folder: the first populates it (unless the entry is already there), the
  second is the warm-cache compile a later run pays.
- The NumPy loop plans the first ``--numpy-pushes`` pushes of the batch one
  at a time (float64), once in full (the same work as the kernel) and once
  "lazy" (no plan without a fall trigger, no landing pendulum for an invalid
  step); its results are checked against the kernel's on those pushes.
- Traffic (the JSON's ``traffic`` block, at the largest batch): the bytes
  the kernel must move per push (the Push in, every leaf of its result out;
  scene, robot and config are program constants), against the default
  device's streaming bandwidth measured in the same run (a jitted ``x + 1``
  over 1 GiB, 256 MiB on a CPU): how far the planner is from the
  memory-bandwidth limit, and the pendulum steps per second it runs.
- ``--profile`` (on by default) also times the pendulum alone
  (``predict_fall`` on as many (state, polygon) pairs as the planner solves)
  and counts the NumPy loop's pendulum steps, to show where the time goes.

The script needs neither mujoco nor pydantic: the scene TOML is read with
``tomllib`` and the ASIMO-like robot comes from ``mjxfall.robot.asimo_like``
(which imports neither; ``tests/test_numpy_planner.py`` checks both).

Run from the repository root:

    python -m benchmarks.planner                       # CPU defaults: 1024 4096 16384
    python -m benchmarks.planner --batch 65536 1048576 --cache-dir .cache/jax-bench
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time
import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # `python benchmarks/planner.py` as well as `python -m benchmarks.planner`
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks import numpy_planner  # noqa: E402
from benchmarks._machine import count_files, machine_info  # noqa: E402
from mjxfall.kernels import pendulum as pendulum_kernel  # noqa: E402
from mjxfall.kernels.pendulum import predict_fall  # noqa: E402
from mjxfall.kernels import pendulum_pallas  # noqa: E402
from mjxfall.kernels.pendulum_pallas import predict_fall_end  # noqa: E402
from mjxfall.kernels.planner import PENDULUM_KERNELS, PLANNER_DEFAULTS, make_planner_config  # noqa: E402
from mjxfall.kernels.push import Push, plan_push  # noqa: E402
from mjxfall.kernels.robot_params import RobotParams  # noqa: E402
from mjxfall.robot.asimo_like import asimo_like_params  # noqa: E402
from mjxfall.kernels.support import support_polygon  # noqa: E402

DEFAULT_SCENE = ROOT / "sweeps" / "figure1_scene.toml"

def asimo_like_robot() -> RobotParams:
    """``mjxfall.robot.asimo_like_params()``: ``mjxfall.robot.asimo_like`` needs neither mujoco nor pydantic."""
    return asimo_like_params()


# ---------------------------------------------------------------------------
# Scene TOML without pydantic


def load_scene_toml(path):
    """(objects (N, 3) float32 [x, y, r], RobotParams, PlannerConfig) from a scene TOML.

    The same reading as ``mjxfall.sweep.config.load_scene`` for valid files,
    without its validation: ``[robot]`` radius/height replace the robot
    circle and height, ``[planner]`` keys go to ``make_planner_config`` with
    the scene's ``reach_factor``.
    """
    data = tomllib.loads(pathlib.Path(path).read_text())
    scene = data.get("scene", {})
    rows = [[o["x"], o["y"], o["radius"]] for o in scene.get("objects", [])]
    objects = np.asarray(rows, dtype=np.float32).reshape(-1, 3)
    robot = asimo_like_robot()
    dims = data.get("robot", {})
    if "radius" in dims:
        robot = robot.replace(leg_spread=jnp.float32(2 * dims["radius"]))
    if "height" in dims:
        robot = robot.replace(height=jnp.float32(dims["height"]))
    planner = {k: v for k, v in data.get("planner", {}).items() if k in PLANNER_DEFAULTS}
    config = make_planner_config(**planner, reach_factor=float(scene.get("reach_factor", 1.5)))
    return objects, robot, config


# ---------------------------------------------------------------------------
# Pushes


def make_pushes(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random pushes (float32): direction uniform on the circle, 100-900 N, 50/100/200 ms, at 0.65 m.

    About 70 % of them trigger a fall on the ASIMO-like robot. One generator
    per field, so the first k pushes are the same whatever n is (the NumPy
    subset does not depend on the batch sizes asked for).
    """
    rng = [np.random.default_rng([seed, field]) for field in range(3)]
    return dict(
        direction=rng[0].uniform(-np.pi, np.pi, n).astype(np.float32),
        force=rng[1].uniform(100.0, 900.0, n).astype(np.float32),
        duration=rng[2].choice(np.array([0.05, 0.1, 0.2], np.float32), n),
        height=np.full(n, 0.65, np.float32),
    )


def _push(arrays, lo, hi, pad_to, sharding=None):
    """Push of rows lo:hi padded (with row lo) to pad_to rows, on the default device (or sharded)."""
    def part(x):
        x = x[lo:hi]
        if len(x) < pad_to:
            x = np.concatenate([x, np.repeat(x[:1], pad_to - len(x))])
        return jax.device_put(x, sharding)

    return Push(**{k: part(v) for k, v in arrays.items()})


def make_kernel(objects, robot, config):
    """The plan tier's kernel: jit(vmap(plan_push)) with scene, robot and config closed over."""
    objects = jnp.asarray(objects)
    return jax.jit(jax.vmap(lambda push: plan_push(push, objects, robot, config)))


# ---------------------------------------------------------------------------
# Compile-time probes


def _compile(kernel, sample) -> dict:
    t0 = time.perf_counter()
    lowered = kernel.lower(sample)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    return dict(trace_lower_s=t1 - t0, compile_s=t2 - t1, total_s=t2 - t0, compiled=compiled)


def _compile_probe(args) -> None:
    """Child process: compile one per-call shape with the persistent cache, print JSON."""
    jax.config.update("jax_compilation_cache_dir", args.cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    objects, robot, config = load_scene_toml(args.scene)
    pushes = make_pushes(args.call_batch, args.seed)
    sample = _push(pushes, 0, args.call_batch, args.call_batch, batch_sharding(args.shard))
    out = _compile(make_kernel(objects, robot, config), sample)
    out.pop("compiled")
    print("COMPILE_PROBE " + json.dumps(out), flush=True)


def cached_compile(args, call_batch: int) -> dict:
    """Two fresh processes compiling with the persistent cache in --cache-dir."""
    cache = pathlib.Path(args.cache_dir).resolve()
    cache.mkdir(parents=True, exist_ok=True)
    results = []
    for attempt in ("populate", "warm"):
        before = count_files(cache)
        cmd = [sys.executable, "-m", "benchmarks.planner", "--compile-probe", "--cache-dir", str(cache),
               "--call-batch", str(call_batch), "--scene", str(args.scene), "--seed", str(args.seed)]
        cmd += ["--shard"] if args.shard else []
        cmd += ["--materialize", args.materialize]
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env={**os.environ})
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("COMPILE_PROBE ")]
        if proc.returncode != 0 or not line:
            raise RuntimeError(f"compile probe failed ({proc.returncode}): {proc.stderr[-2000:]}")
        entry = json.loads(line[0].split(" ", 1)[1])
        entry.update(process=attempt, cache_files_before=before, cache_files_after=count_files(cache))
        results.append(entry)
    return dict(cache_dir=str(cache), call_batch=call_batch, method="two fresh child processes", runs=results)


# ---------------------------------------------------------------------------
# Timing


def batch_sharding(shard: bool):
    """None (default device), or the batch axis split over every local device."""
    if not shard:
        return None
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    return NamedSharding(Mesh(np.array(jax.local_devices()), ("batch",)), PartitionSpec("batch"))


def time_batch(kernels: dict, objects, robot, config, pushes, batch: int, max_call: int, repeats: int,
               sharding=None) -> dict:
    call = min(batch, max_call)
    if sharding is not None:  # every device gets an equal share
        n_dev = jax.local_device_count()
        call = -(-call // n_dev) * n_dev
    n_calls = -(-batch // call)
    chunks = [_push(pushes, i * call, min((i + 1) * call, batch), call, sharding) for i in range(n_calls)]
    compile_info = None
    key = (config.pendulum, call)
    if key not in kernels:
        info = _compile(make_kernel(objects, robot, config), chunks[0])
        kernels[key] = info.pop("compiled")
        compile_info = info
    compiled = kernels[key]

    def one_pass():
        t0, c0 = time.perf_counter(), time.process_time()
        previous = None
        for chunk in chunks:
            out = compiled(chunk)
            if previous is not None:  # at most two calls in flight: bounded device memory
                jax.block_until_ready(previous)
            previous = out
        jax.block_until_ready(previous)
        return time.perf_counter() - t0, time.process_time() - c0

    one_pass()  # warm-up
    passes = [one_pass() for _ in range(repeats)]
    times = [w for w, _ in passes]
    median, best = statistics.median(times), min(times)
    return dict(
        process_cpu_s=[c for _, c in passes],
        pushes_per_cpu_s_median=batch / statistics.median([c for _, c in passes]),
        pendulum=config.pendulum,
        batch=batch,
        call_batch=call,
        calls=n_calls,
        padded_pushes=n_calls * call - batch,
        pass_times_s=times,
        median_s=median,
        best_s=best,
        pushes_per_s_median=batch / median,
        pushes_per_s_best=batch / best,
        compile=compile_info,
    )


def stream_bandwidth(repeats: int = 5) -> dict:
    """The default device's streaming bandwidth: a jitted ``x + 1`` over one float32 array (read once, written
    once), 1 GiB on an accelerator and 256 MiB on a CPU; bytes/s of the median call."""
    device = jax.local_devices()[0]
    n = (1 << 28) if device.platform != "cpu" else (1 << 26)
    x = jax.device_put(jnp.zeros((n,), jnp.float32), device)
    add_one = jax.jit(lambda a: a + 1.0)
    jax.block_until_ready(add_one(x))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(add_one(x))
        times.append(time.perf_counter() - t0)
    moved = 2 * 4 * n
    return dict(array_bytes=4 * n, bytes_per_call=moved, median_s=statistics.median(times),
                bytes_per_s=moved / statistics.median(times))


def traffic(compiled, sample, row: dict, pendulum_steps_per_push: int, bandwidth: dict) -> dict:
    """What the kernel must move per push, against what the device can stream.

    ``io_bytes_per_push``: the kernel's inputs (the Push) and outputs (every
    leaf of its result) per push; the scene, robot and config are constants
    of the program. At the measured rate that is ``io_bytes_per_s``, a
    fraction ``bandwidth_fraction`` of the streaming bandwidth: the floor of
    device-memory traffic, since every intermediate of the pendulum steps can
    stay on chip. ``lane_steps_per_s``: pendulum RK4 steps (every candidate,
    masked or not) per second.
    """
    out = jax.block_until_ready(compiled(sample))
    call = row["call_batch"]
    in_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(sample)) / call
    out_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(out)) / call
    rate = row["pushes_per_s_median"]
    io = in_bytes + out_bytes
    return dict(batch=row["batch"], input_bytes_per_push=in_bytes, output_bytes_per_push=out_bytes,
                io_bytes_per_push=io, io_bytes_per_s=io * rate, stream_bytes_per_s=bandwidth["bytes_per_s"],
                bandwidth_fraction=io * rate / bandwidth["bytes_per_s"],
                pendulum_steps_per_push=pendulum_steps_per_push, lane_steps_per_s=pendulum_steps_per_push * rate,
                pushes_per_s_at_full_bandwidth=bandwidth["bytes_per_s"] / io)


def kernel_agreement(kernels: dict, names, pushes, sharding=None) -> dict:
    """Each pendulum kernel's plans against the first one's, on the largest call shape they share.

    Counts pushes whose chosen candidate or strategy differ and candidates
    whose ``caught``/``falls``/``valid`` flags differ; the largest and 99th
    percentile differences of the candidates' predicted directions (valid
    candidates, rad) and times (s).
    """
    call = max(set.intersection(*({c for p, c in kernels if p == name} for name in names)))
    sample = _push(pushes, 0, call, call, sharding)
    reference = jax.device_get(kernels[names[0], call](sample))
    result = {}
    for name in names[1:]:
        other = jax.device_get(kernels[name, call](sample))
        ref_c, new_c = reference.plan.candidates, other.plan.candidates
        falls = np.asarray(reference.trigger.falls)
        valid = np.asarray(ref_c.valid) & np.asarray(new_c.valid) & falls[:, None]
        turn = np.abs(np.angle(np.exp(1j * (np.asarray(new_c.direction, np.float64) - np.asarray(ref_c.direction)))))[valid]
        dt = np.abs(np.asarray(new_c.time, np.float64) - np.asarray(ref_c.time))[valid]
        result[name] = dict(
            against=names[0], pushes=call, falling_pushes=int(falls.sum()), candidates_compared=int(valid.sum()),
            chosen_mismatches=int((np.asarray(reference.plan.chosen) != np.asarray(other.plan.chosen))[falls].sum()),
            strategy_mismatches=int((np.asarray(reference.plan.strategy) != np.asarray(other.plan.strategy))[falls].sum()),
            **{f"{flag}_mismatches": int((np.asarray(getattr(ref_c, flag)) != np.asarray(getattr(new_c, flag)))[falls].sum())
               for flag in ("valid", "falls", "caught")},
            direction_diff_rad_max=float(turn.max(initial=0)), direction_diff_rad_p99=float(np.percentile(turn, 99)),
            time_diff_s_max=float(dt.max(initial=0)), time_diff_s_p99=float(np.percentile(dt, 99)),
        )
        print(f"pendulum {name} against {names[0]} on {call:,} pushes: {json.dumps(result[name])}", flush=True)
    return result


def numpy_baseline(objects, robot, config, pushes, count: int, lazy: bool):
    robot_np = numpy_planner.numpy_robot(robot, np.float64)
    config_np = numpy_planner.numpy_config(config, np.float64)
    results, times = [], []
    c0 = time.process_time()
    for i in range(count):
        t0 = time.perf_counter()
        out = numpy_planner.plan_push_numpy(
            pushes["direction"][i], pushes["force"][i], pushes["duration"][i], pushes["height"][i],
            objects, robot_np, config_np, lazy=lazy,
        )
        times.append(time.perf_counter() - t0)
        results.append(out)
    total = sum(times)
    cpu = time.process_time() - c0
    steps = [r["pendulum_steps"] for r in results]
    return results, dict(
        pushes=count,
        lazy=lazy,
        dtype="float64",
        total_s=total,
        per_push_s=total / count,
        per_push_median_s=statistics.median(times),
        pushes_per_s=count / total,
        process_cpu_s=cpu,
        pendulum_steps_per_push=float(np.mean(steps)),
        seconds_per_pendulum_step=total / max(sum(steps), 1),
    )


def check_agreement(results, jax_out) -> dict:
    """Compare NumPy-loop results with the kernel's on the same pushes."""
    plan, trig = jax_out.plan, jax_out.trigger
    mism = dict(falls=0, steady=0, valid=0, chosen=0, strategy=0)
    max_dir, max_score = 0.0, 0.0
    for i, r in enumerate(results):
        mism["falls"] += r["falls"] != bool(trig.falls[i])
        mism["steady"] += r["steady"] != bool(trig.steady[i])
        if not r.get("planned", True) or "chosen" not in r:
            continue
        cand = plan.candidates
        mism["valid"] += not np.array_equal(r["candidate_valid"], np.asarray(cand.valid[i]))
        mism["chosen"] += r["chosen"] != int(plan.chosen[i])
        mism["strategy"] += r["strategy"] != int(plan.strategy[i])
        both = r["candidate_falls"] & np.asarray(cand.falls[i]) & np.isfinite(r["candidate_direction"])
        if both.any():
            d = np.abs(numpy_planner.wrap_angle(r["candidate_direction"][both] - np.asarray(cand.direction[i])[both]))
            max_dir = max(max_dir, float(d.max()))
        finite = np.isfinite(np.asarray(cand.score[i])) & np.isfinite(r["candidate_score"])
        if finite.any():
            max_score = max(max_score, float(np.abs(r["candidate_score"][finite] - np.asarray(cand.score[i])[finite]).max()))
    return dict(pushes=len(results), mismatches={k: int(v) for k, v in mism.items()},
                max_direction_diff_rad=max_dir, max_score_diff=max_score)


def profile_pendulum(robot, config, pushes, count: int, repeats: int, kernels=("scan",)) -> dict:
    """Time predict_fall alone on the planner's workload: 42 pendulum solves per push.

    Per push the planner solves 1 (tipping to the control trigger) + 1 (NA) +
    2 (lifts) + 2 (stance-foot tipping) + 2 R A (landed steps) = 42 pendulums
    of n_steps RK4 steps each (the kernel always runs every step, masked after
    touchdown). Here those are 42 copies of each push's impulse state on the
    double-support polygon: same shapes, same step count. ``kernels``: the
    ``PlannerConfig.pendulum`` values whose kernel is also timed alone on those
    lanes (``pallas``: ``predict_fall_end``, the landing pendulums' kernel).
    """
    n_solves = 6 + 2 * config.step_radii.shape[0] * config.step_angles.shape[0]
    speed = pushes["force"][:count] * pushes["duration"][:count] * pushes["height"][:count] / float(robot.mass * robot.com_height)
    vel = np.stack([speed * np.cos(pushes["direction"][:count]), speed * np.sin(pushes["direction"][:count]),
                    np.zeros(count, np.float32)], -1)
    vel = np.repeat(vel, n_solves, axis=0).astype(np.float32)
    pos = np.tile(np.array([0.0, 0.0, float(robot.com_height)], np.float32), (len(vel), 1))
    contact = jnp.ones(2, bool)

    def fall_with_polygon(p, v):
        polygon, mask = support_polygon(robot.foot_positions, robot.foot_yaws, robot.sole_half_extents, contact)
        return predict_fall(p, v, polygon, mask, robot.touchdown_height, dt=config.dt, n_steps=config.n_steps)

    polygon, mask = support_polygon(robot.foot_positions, robot.foot_yaws, robot.sole_half_extents, contact)

    def fall_only(p, v):
        return predict_fall(p, v, polygon, mask, robot.touchdown_height, dt=config.dt, n_steps=config.n_steps)

    def end_only(p, v):
        return predict_fall_end(p, v, polygon, mask, robot.touchdown_height, dt=config.dt, n_steps=config.n_steps)

    programs = [("predict_fall_with_hull", fall_with_polygon, None), ("predict_fall_only", fall_only, None)]
    if any(k == "pallas" or (k == "auto" and jax.default_backend() == "gpu") for k in kernels):
        # The Pallas kernel at its default shape and a few others: lanes per program, warps per program.
        default = (pendulum_pallas.BLOCK, pendulum_pallas.NUM_WARPS)
        for shape in dict.fromkeys([default, (64, 2), (128, 2), (256, 4), (256, 8), (512, 8)]):
            programs.append((f"predict_fall_end_pallas_block{shape[0]}_warps{shape[1]}", end_only, shape))
    out = dict(pushes=count, pendulum_solves_per_push=n_solves, steps_per_solve=config.n_steps)
    args = (jax.device_put(pos), jax.device_put(vel))
    for name, fn, shape in programs:
        saved = (pendulum_pallas.BLOCK, pendulum_pallas.NUM_WARPS)
        if shape is not None:
            pendulum_pallas.BLOCK, pendulum_pallas.NUM_WARPS = shape
        try:
            f = jax.jit(jax.vmap(fn)).lower(*args).compile()
        finally:
            pendulum_pallas.BLOCK, pendulum_pallas.NUM_WARPS = saved
        jax.block_until_ready(f(*args))
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            times.append(time.perf_counter() - t0)
        t = statistics.median(times)
        out[name] = dict(median_s=t, equivalent_pushes_per_s=count / t,
                         ns_per_pendulum_step=1e9 * t / (len(vel) * config.n_steps))
    return out


# ---------------------------------------------------------------------------
# Output


def _fmt_rate(x):
    return f"{x:,.0f}" if x >= 100 else f"{x:,.2f}"


def print_report(report: dict) -> None:
    m = report["machine"]
    header = (f"device: {m['device_kind']} ({m['platform']}, {m['device_count']} device(s)); CPU: {m['cpu_model']}, "
              f"{m['cpus_usable']} usable of {m['cpu_count']} cores; jax {m['jax_version']}, numpy {m['numpy_version']}, "
              f"python {m['python_version']}; load average {report['load_average_start']} -> {report['load_average_end']}")
    np_full, np_lazy = report["numpy"]["full"], report["numpy"].get("lazy")
    cols = ["implementation", "batch", "per-call batch", "calls", "median s", "pushes/s (median)", "pushes/s (best)",
            "x NumPy loop", "x NumPy lazy", "compile s (cold)"]
    rows = []
    for r in report["jax"]:
        comp = r["compile"]["total_s"] if r["compile"] else None
        rows.append([f"jit(vmap(plan_push)), pendulum {r.get('pendulum', 'scan')}", f"{r['batch']:,}", f"{r['call_batch']:,}", str(r["calls"]),
                     f"{r['median_s']:.3f}", _fmt_rate(r["pushes_per_s_median"]), _fmt_rate(r["pushes_per_s_best"]),
                     f"{r['speedup_vs_numpy']:,.0f}x", f"{r['speedup_vs_numpy_lazy']:,.0f}x" if np_lazy else "-",
                     f"{comp:.1f}" if comp is not None else "(same shape)"])
    for label, b in (("NumPy loop (float64)", np_full), ("NumPy loop, lazy", np_lazy)):
        if b:
            rows.append([label, f"{b['pushes']}", "1", f"{b['pushes']}", f"{b['total_s']:.3f}",
                         _fmt_rate(b["pushes_per_s"]), "-", "1x" if not b["lazy"] else "-", "1x" if b["lazy"] else "-", "-"])
    try:
        from rich.console import Console
        from rich.table import Table

        table = Table(title="Planner tier: pushes planned per second (39 candidates)", caption=header)
        for c in cols:
            table.add_column(c, justify="left" if c == "implementation" else "right", no_wrap=c == "implementation")
        for row in rows:
            table.add_row(*row)
        Console(width=170).print(table)
    except ImportError:
        widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(cols)]
        print(header)
        print("  ".join(c.ljust(w) for c, w in zip(cols, widths)))
        for row in rows:
            print("  ".join(v.ljust(w) for v, w in zip(row, widths)))
    print(f"NumPy loop: {1e3 * np_full['per_push_s']:.1f} ms per push (full), "
          f"{1e6 * np_full['seconds_per_pendulum_step']:.1f} us per pendulum step incl. overheads, "
          f"{np_full['pendulum_steps_per_push']:.0f} pendulum steps per push (the kernel runs "
          f"{report['kernel_pendulum_steps_per_push']})")
    if np_lazy:
        print(f"NumPy loop, lazy: {1e3 * np_lazy['per_push_s']:.1f} ms per push")
    print("by process CPU time (less sensitive to other load): " + ", ".join(
        f"batch {r['batch']:,}: {r['pushes_per_cpu_s_median']:,.0f} pushes/CPU-s = {r['speedup_vs_numpy_cpu_time']:,.0f}x"
        for r in report["jax"]) + f"; NumPy loop {np_full['pushes'] / np_full['process_cpu_s']:.2f} pushes/CPU-s")
    for name, agree in report["numpy"]["agreement"].items():
        print(f"pendulum {name}: agreement on {agree['pushes']} pushes: mismatches {agree['mismatches']}, "
              f"max direction diff {agree['max_direction_diff_rad']:.2e} rad, max score diff {agree['max_score_diff']:.2e}")
    if report.get("cached_compile"):
        runs = report["cached_compile"]["runs"]
        print("persistent cache compile (fresh processes, call batch "
              f"{report['cached_compile']['call_batch']:,}): " + ", ".join(
                  f"{r['process']} {r['total_s']:.2f} s (files {r['cache_files_before']}->{r['cache_files_after']})"
                  for r in runs))
    for name, t in report["traffic"].items():
        print(f"pendulum {name}, traffic at batch {t['batch']:,}: {t['io_bytes_per_push']:,.0f} bytes in and out per push "
              f"({t['input_bytes_per_push']:.0f} in, {t['output_bytes_per_push']:,.0f} out) = {t['io_bytes_per_s'] / 1e9:.3f} GB/s, "
              f"{100 * t['bandwidth_fraction']:.3f} % of the {t['stream_bytes_per_s'] / 1e9:,.1f} GB/s the device streams "
              f"(that bandwidth alone would allow {t['pushes_per_s_at_full_bandwidth']:,.0f} pushes/s); "
              f"{t['lane_steps_per_s']:,.3g} pendulum steps/s")
    if report.get("profile"):
        p = report["profile"]
        print(f"profile ({p['pushes']} pushes x {p['pendulum_solves_per_push']} pendulums x {p['steps_per_solve']} steps): "
              + "; ".join(f"{k}: {v['equivalent_pushes_per_s']:,.0f} pushes/s-equivalent, {v['ns_per_pendulum_step']:.1f} ns/step"
                          for k, v in p.items() if isinstance(v, dict))
              + f"; whole planner at that batch: {p['planner_pushes_per_s']:,.0f} pushes/s")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, nargs="+", default=[1024, 4096, 16384], help="batch sizes (pushes)")
    parser.add_argument("--max-call-batch", type=int, default=65536, help="most pushes per kernel call (chunking)")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes per batch (median reported)")
    parser.add_argument("--numpy-pushes", type=int, default=30, help="pushes timed with the NumPy loop")
    parser.add_argument("--no-lazy", action="store_true", help="skip the lazy NumPy variant")
    parser.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene TOML")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache-dir", default=None, help="also measure compiles with this persistent cache")
    parser.add_argument("--no-profile", action="store_true", help="skip the pendulum-only timing")
    parser.add_argument("--profile-batch", type=int, default=1024, help="pushes in the pendulum-only timing")
    parser.add_argument("--shard", action="store_true",
                        help="split each call's batch over all local devices (on CPU with "
                             "XLA_FLAGS=--xla_force_host_platform_device_count=<cores>)")
    parser.add_argument("--materialize", choices=("auto", "on", "off"), default="auto",
                        help="mjxfall.kernels.pendulum.MATERIALIZE: store the step's shared values (on), let XLA "
                             "recompute them (off), or the package default (auto: on on the CPU only)")
    parser.add_argument("--pendulum", nargs="+", choices=PENDULUM_KERNELS, default=["auto"],
                        help="PlannerConfig.pendulum, the landing pendulums' kernel: each is timed side by side "
                             "(scan: XLA's; pallas: one on-chip kernel, interpreted off a GPU; auto: pallas on a GPU)")
    parser.add_argument("--pallas-shape", default=None, metavar="LANESxWARPS",
                        help="lanes and warps per program of the Pallas kernel for this run (default: "
                             "mjxfall.kernels.pendulum_pallas.BLOCK x NUM_WARPS, 128x4)")
    parser.add_argument("--score-margins-deg", type=float, nargs=3, default=None, metavar=("NA", "LIFT", "STEP"),
                        help="the candidates' error cones, deg (default: the scene's [planner] or PLANNER_DEFAULTS)")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/planner-<platform>.json)")
    parser.add_argument("--compile-probe", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--call-batch", type=int, default=1024, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    pendulum_kernel.MATERIALIZE = {"auto": None, "on": True, "off": False}[args.materialize]
    if args.pallas_shape:
        try:
            lanes, warps = (int(x) for x in args.pallas_shape.lower().split("x"))
        except ValueError:
            parser.error(f"--pallas-shape: expected LANESxWARPS such as 64x2, got {args.pallas_shape!r}")
        pendulum_pallas.BLOCK, pendulum_pallas.NUM_WARPS = lanes, warps
    if args.compile_probe:
        _compile_probe(args)
        return 0

    load_start = os.getloadavg()
    machine = machine_info()
    objects, robot, config = load_scene_toml(args.scene)
    if args.score_margins_deg is not None:
        config = config.replace(score_margins=jnp.deg2rad(jnp.asarray(args.score_margins_deg, jnp.float32)))
    n_total = max(max(args.batch), args.numpy_pushes, args.profile_batch)
    pushes = make_pushes(n_total, args.seed)

    kernels: dict = {}
    jax_rows = []
    sharding = batch_sharding(args.shard)
    configs = {name: config.replace(pendulum=name) for name in args.pendulum}
    for name, kernel_config in configs.items():
        for batch in sorted(args.batch):
            row = time_batch(kernels, objects, robot, kernel_config, pushes, batch, args.max_call_batch, args.repeats,
                             sharding)
            jax_rows.append(row)
            print(f"pendulum {name}, batch {batch:,}: {row['pushes_per_s_median']:,.0f} pushes/s "
                  f"(median of {args.repeats})", flush=True)
    config = configs[args.pendulum[0]]

    # Each kernel's results on the NumPy pushes, from its smallest compiled shape; the first one is checked.
    outs = {}
    for name in args.pendulum:
        call = min(c for p, c in kernels if p == name)
        outs[name] = jax.device_get(kernels[name, call](_push(pushes, 0, min(args.numpy_pushes, call), call, sharding)))
    jax_out = outs[args.pendulum[0]]
    falls = np.asarray(jax_out.trigger.falls[: args.numpy_pushes])
    strategies = np.asarray(jax_out.plan.strategy[: args.numpy_pushes])[falls]
    results, full = numpy_baseline(objects, robot, config, pushes, args.numpy_pushes, lazy=False)
    numpy_report = dict(full=full, agreement={name: check_agreement(results, out) for name, out in outs.items()})
    print(f"NumPy loop: {full['pushes_per_s']:.2f} pushes/s ({1e3 * full['per_push_s']:.0f} ms per push)", flush=True)
    if not args.no_lazy:
        _, lazy = numpy_baseline(objects, robot, config, pushes, args.numpy_pushes, lazy=True)
        numpy_report["lazy"] = lazy
    numpy_report["subset_mix"] = dict(
        fall_fraction=float(falls.mean()),
        strategies={numpy_planner.STRATEGY_LABELS[s]: int((strategies == s).sum()) for s in range(5)},
    )
    for row in jax_rows:
        row["speedup_vs_numpy"] = row["pushes_per_s_median"] / full["pushes_per_s"]
        row["speedup_vs_numpy_cpu_time"] = row["pushes_per_cpu_s_median"] / (full["pushes"] / full["process_cpu_s"])
        if "lazy" in numpy_report:
            row["speedup_vs_numpy_lazy"] = row["pushes_per_s_median"] / numpy_report["lazy"]["pushes_per_s"]

    report = dict(
        benchmark="planner",
        command=" ".join([os.path.basename(sys.executable), "-m", "benchmarks.planner", *(argv or sys.argv[1:])]),
        machine=machine,
        load_average_start=[round(x, 2) for x in load_start],
        config=dict(n_candidates=config.n_candidates, dt=config.dt, n_steps=config.n_steps,
                    scene=str(args.scene), objects=objects.tolist(), seed=args.seed,
                    materialize=pendulum_kernel._materialize_enabled(),
                    score_margins_deg=np.rad2deg(np.asarray(config.score_margins)).round(6).tolist(),
                    pallas_shape=f"{pendulum_pallas.BLOCK}x{pendulum_pallas.NUM_WARPS}",
                    pushes="direction U(-pi, pi), force U(100, 900) N, duration {50, 100, 200} ms, height 0.65 m"),
        kernel_pendulum_steps_per_push=(6 + 2 * config.step_radii.shape[0] * config.step_angles.shape[0]) * config.n_steps,
        timing=dict(headline="median of --repeats passes after one warm-up pass; best also given",
                    repeats=args.repeats, results_left_on_device=True, sharded_over_local_devices=args.shard,
                    compile="cold = trace + lower + compile in this process without a persistent cache"),
        jax=jax_rows,
        numpy=numpy_report,
    )
    if len(args.pendulum) > 1:
        report["kernel_agreement"] = kernel_agreement(kernels, args.pendulum, pushes, sharding)
    bandwidth = stream_bandwidth()
    report["traffic"] = {}
    for name in args.pendulum:
        largest = max((r for r in jax_rows if r["pendulum"] == name), key=lambda r: r["batch"])
        sample = _push(pushes, 0, largest["call_batch"], largest["call_batch"], sharding)
        report["traffic"][name] = traffic(kernels[name, largest["call_batch"]], sample, largest,
                                          report["kernel_pendulum_steps_per_push"], bandwidth)
    if not args.no_profile:
        prof = profile_pendulum(robot, config, pushes, args.profile_batch, args.repeats, args.pendulum)
        planner_row = next((r for r in jax_rows if r["batch"] == args.profile_batch), None)
        if planner_row is None:
            planner_row = time_batch(kernels, objects, robot, config, pushes, args.profile_batch,
                                     args.max_call_batch, args.repeats, sharding)
        prof["planner_pushes_per_s"] = planner_row["pushes_per_s_median"]
        report["profile"] = prof
    if args.cache_dir:
        report["cached_compile"] = cached_compile(args, max(r["call_batch"] for r in jax_rows))
    report["load_average_end"] = [round(x, 2) for x in os.getloadavg()]

    out = pathlib.Path(args.out or ROOT / "benchmarks" / "results" / f"planner-{machine['platform']}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2, default=float) + "\n")
    print_report(report)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
