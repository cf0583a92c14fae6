"""Validation-tier benchmark: MJX pass 1 / pass 2 / validate() against bare mjx.step and MuJoCo C (DESIGN 6).

Environment steps per second of the validation tier with the fall controller
in the loop (``mjxfall.sim.rollout.pass1``, ``mjxfall.sim.validate.pass2``,
and ``validate()`` end to end = pass 1 + one batched planner call + pass 2),
side by side, on the same model, batch and number of steps, with

(a) bare MJX: ``jax.jit(jax.vmap(lambda d: lax.scan(mjx.step, d, None, T)))``
    from the nominal pose at rest with zero ``ctrl`` (the controller-overhead
    baseline; the ratio ours / bare is reported, target >= 0.8). The same
    scan is also timed from pushed starts (each trunk at its push's impulse
    velocity, F x duration / mass): from rest every lane is identical, which
    may flatter MJX's batched solver (a vmapped while loop runs until its
    slowest lane is done); and
(b) MuJoCo's C engine, ``mujoco.rollout.Rollout(nthread=os.cpu_count())``
    with one ``MjData`` per thread, same initial state, zero control (target
    on the GPU machine: ours >= 10x at batch >= 8192).

Prints a table and writes JSON.

Method:
- Model: the robot of ``--spec`` (default ``models/asimo_like.toml``) through
  ``mjxfall.robot.load_robot``; MJX model ``mjx.put_model(robot.mj_model)``.
- Steps: ``make_rollout_config(dt, max_time=--max-time)``'s ``n_steps``
  (default 1.0 s = 200 steps of the model's 5 ms). Bare MJX and C run exactly
  that many steps. Pass 1 and pass 2 each scan that many steps for every
  environment (an environment that is at rest or diverged is frozen but its
  step is still computed under ``vmap``), so env-steps =
  batch x n_steps per pass; the share of steps that advanced a live
  environment is reported as "active %". validate() counts 2 x n_steps per
  push (pass 1 + pass 2). The passes stop once every environment of a call
  is finished (``mjxfall.sim.segments``): the JSON's "simulated_fraction" is
  the share of the n_steps a call actually simulated (1.0 where some push
  is still moving at the cap); env-steps stay batch x n_steps, the work of
  the same rollouts to the cap, so rates compare with bare MJX and C on the
  same pushes.
- Pushes: direction U(-pi, pi), force U(200, 600) N, 0.1 s, at the nominal
  CoM height (seed ``--seed``); objects: the scene of ``--scene`` (default
  ``sweeps/figure1_scene.toml``, 4 objects), the same for every push.
- Throughput excludes compilation. Inputs are on the device before the
  clock starts. For each program the first call (compile + one run) is the
  warm-up; then up to ``--repeats`` timed passes (stopping early once
  ``--max-timing-s`` of timed passes are done, at least one), each ending with
  ``jax.block_until_ready`` on the results, which stay on the device. The
  headline is the median pass. Each public entry point is timed as a sweep
  calls it (``pass1(...)``, ``pass2(...)``, ``validate(...)``), so their
  small eager pre/post-processing is included. A batch larger than
  ``--max-call-batch`` runs as equal padded chunks (one compile).
- Compile time: (first call) - (median timed pass), and, from
  ``jax.monitoring``'s compile events during the first call, the time spent
  tracing, lowering to MLIR and in XLA's backend compile (summed over every
  jit the first call compiled) with the persistent-cache hits. Without
  ``--cache-dir`` this process has no persistent cache: all cold. With
  ``--cache-dir`` this process compiles into that cache (cold if the folder
  held no entry for these programs: the JSON records the file count before
  and the cache hits), and after the first (smallest) batch a fresh child
  process (``--compile-probe``) compiles the same programs of that batch again
  with the cache: the warm-cache compile a later run pays.
- Parallel compile (``--parallel-compile``, on by default unless the device
  is the CPU): the first (smallest) batch compiles serially, which gives the
  clean cold figures; then every main program of the other batch sizes is
  compiled ahead of time (``jit.lower(abstract args).compile()``, the
  arguments recorded at the first batch with the batch dimension changed) in
  parallel threads, whose XLA compiles overlap on a many-core host. Their
  contended wall times are shown as "par"; the first calls that follow find
  the programs compiled. This keeps four batch sizes inside a 10-minute run.
- GPU memory per environment: ``compiled.memory_analysis()`` of each main
  program (arguments + outputs + temporaries - aliased, / per-call batch),
  and, where the device reports it, ``memory_stats()['peak_bytes_in_use']``
  growth over the batch / batch (a process-wide peak: the largest program of
  the batch).
- MuJoCo C: ``Rollout(nthread=os.cpu_count())`` (``--c-threads``), one
  ``MjData`` per thread, initial state ``mjSTATE_FULLPHYSICS`` of the nominal
  pose, zero warm start, zero control, ``nstep`` = n_steps, in calls of at
  most ``--c-chunk`` environments into one reused state buffer. Timed on
  min(batch, ``--c-max-batch``) environments (C throughput does not depend
  on the batch once it is many times the thread count; the table says how
  many were timed, and a timing of the same number of environments is
  reused, not re-run); ``--c-repeats`` timed calls after a warm-up on a slice.
- Time budget: before each batch the cost is predicted from the previous one
  and the batch is skipped (recorded in the JSON) if the run would pass
  ``--time-budget-s``; the JSON is rewritten after every batch.

Run from the repository root:

    python -m benchmarks.validate --batch 16 64 --max-time 0.25                    # CPU, tiny
    python -m benchmarks.validate --batch 1024 4096 16384 65536 --cache-dir .cache/jax-bench --out $OUT/validate-gpu.json
    python benchmarks/validate.py ...                                              # the same

Needs mujoco, mujoco-mjx and pydantic (``mjxfall.robot``), besides JAX.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import pathlib
import statistics
import subprocess
import sys
import threading
import time
import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # `python benchmarks/validate.py` as well as `python -m benchmarks.validate`
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import mujoco.rollout  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from benchmarks._machine import count_files, machine_info  # noqa: E402
from mjxfall.kernels.planner import default_planner_config  # noqa: E402
from mjxfall.kernels.push import Push  # noqa: E402
from mjxfall.robot import load_robot, nominal_data  # noqa: E402
from mjxfall.sim import outcomes, rollout  # noqa: E402
from mjxfall.sim import pass2 as P2  # noqa: E402
from mjxfall.sim import validate as V  # noqa: E402

DEFAULT_SPEC = ROOT / "models" / "asimo_like.toml"
DEFAULT_SCENE = ROOT / "sweeps" / "figure1_scene.toml"
GPU_BATCHES = [1024, 4096, 16384, 65536]
CPU_BATCHES = [16, 64]

FORCE_RANGE_N = (200.0, 600.0)
PUSH_DURATION_S = 0.1

PROGRAMS = ("bare", "bare_pushed", "pass1", "planner", "pass2", "validate")
LABELS = {
    "bare": "bare mjx.step scan (zero ctrl)",
    "bare_pushed": "bare, pushed start (zero ctrl)",
    "pass1": "pass1 (controller in loop)",
    "planner": "planner (plan_batch)",
    "pass2": "pass2 (execute plan)",
    "validate": "validate() = p1+plan+p2",
    "c": "MuJoCo C rollout",
}


# ---------------------------------------------------------------------------
# Set-up


class Setup:
    """Robot, MJX model, rollout/planner configs, scene objects and pushes for one benchmark."""

    def __init__(self, spec=DEFAULT_SPEC, max_time: float = 1.0,
                 scene=DEFAULT_SCENE, rollout_overrides: dict | None = None, objects=None):
        self.spec = pathlib.Path(spec)
        self.robot = load_robot(None, self.spec)
        self.mj_model = self.robot.mj_model
        self.mx = mjx.put_model(self.mj_model)
        self.tables = outcomes.geom_tables(self.robot)
        self.dt = float(self.mj_model.opt.timestep)
        self.config = rollout.make_rollout_config(self.dt, horizon=max_time, max_time=max_time,
                                                  **(rollout_overrides or {}))
        self.n_steps = int(self.config.n_steps)
        self.planner_config = default_planner_config()
        self.robot_params = self.robot.planner_params()
        self.com_height = float(nominal_data(self.robot).subtree_com[self.robot.trunk_body][2] - self.robot.floor_z)
        if objects is not None:  # (N, 4) [x, y, r, height] rows in place of the scene's
            self.objects, self.scene = np.asarray(objects, np.float32).reshape(-1, 4), None
        else:
            self.objects = load_scene_objects(scene) if scene is not None else np.zeros((0, 4), np.float32)
            self.scene = None if scene is None else str(scene)

    def model_info(self) -> dict:
        m = self.mj_model
        d0 = mjx.make_data(self.mx)
        info = dict(
            name=self.robot.name, spec=str(self.spec), model=str(self.robot.model_path),
            nq=m.nq, nv=m.nv, nu=m.nu, nbody=m.nbody, ngeom=m.ngeom, npair=m.npair,
            timestep=self.dt, integrator=str(mujoco.mjtIntegrator(m.opt.integrator).name),
            solver=str(mujoco.mjtSolver(m.opt.solver).name), iterations=int(m.opt.iterations),
            ls_iterations=int(m.opt.ls_iterations), cone=str(mujoco.mjtCone(m.opt.cone).name),
            nstate=int(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)),
        )
        info["mjx_ncon"], info["mjx_nefc"] = mjx_sizes(d0)
        info["bare_carry_bytes_per_env"] = _tree_bytes(d0)
        info["pass1_carry_bytes_per_env"] = _tree_bytes(
            rollout._initial_carry_jit(self.mx, self.robot, int(self.objects.shape[0]), self.config))
        info["pass1_carry_leaves"] = len(jax.tree.leaves(
            rollout._initial_carry_jit(self.mx, self.robot, int(self.objects.shape[0]), self.config)))
        info["bare_carry_leaves"] = len(jax.tree.leaves(d0))
        return info


def mjx_sizes(d) -> tuple[int | None, int | None]:
    """(contacts, constraint rows) that MJX allocates per step for ``d``'s model; None where unknown."""
    impl = getattr(d, "_impl", None)
    sizes = []
    for attr in ("contact", "efc_J"):
        try:
            x = getattr(impl, attr)
            sizes.append(int((x.dist if attr == "contact" else x).shape[0]))
        except Exception:  # pragma: no cover - MJX internals differ between versions
            sizes.append(None)
    return sizes[0], sizes[1]


def _tree_bytes(tree) -> int:
    return int(sum(np.asarray(x).nbytes for x in jax.tree.leaves(tree)))


def load_scene_objects(path) -> np.ndarray:
    """(N, 4) float32 ``[x, y, r, height]`` rows of a scene TOML's ``[[scene.objects]]``."""
    data = tomllib.loads(pathlib.Path(path).read_text())
    rows = [[o["x"], o["y"], o["radius"], o.get("height", 1.0)] for o in data.get("scene", {}).get("objects", [])]
    return np.asarray(rows, np.float32).reshape(-1, 4)


def make_pushes(n: int, com_height: float, seed: int = 0) -> dict[str, np.ndarray]:
    """Random pushes (float32 arrays): direction U(-pi, pi), force U(200, 600) N, 0.1 s, at the CoM height.

    One generator per field, so the first k pushes do not depend on n.
    """
    rng = [np.random.default_rng([seed, field]) for field in range(2)]
    return dict(
        direction=rng[0].uniform(-np.pi, np.pi, n).astype(np.float32),
        force=rng[1].uniform(*FORCE_RANGE_N, n).astype(np.float32),
        duration=np.full(n, PUSH_DURATION_S, np.float32),
        height=np.full(n, com_height, np.float32),
    )


def push_chunk(arrays: dict, lo: int, hi: int, pad_to: int) -> Push:
    """Push of rows lo:hi, padded with row lo to pad_to rows, on the default device."""
    def part(x):
        x = x[lo:hi]
        if len(x) < pad_to:
            x = np.concatenate([x, np.repeat(x[:1], pad_to - len(x))])
        return jax.device_put(x)

    return Push(**{k: part(v) for k, v in arrays.items()})


def batch_objects(setup: Setup, batch: int) -> jax.Array:
    return jax.device_put(np.broadcast_to(setup.objects, (batch,) + setup.objects.shape).copy())


# ---------------------------------------------------------------------------
# The three simulators


def make_bare_rollout(n_steps: int):
    """``jit(vmap(lambda d: lax.scan(mjx.step, d, None, n_steps)))``: (mjx.Model, batched mjx.Data) -> final Data."""

    def run(m, d):
        def one(d):
            def body(dk, _):
                return mjx.step(m, dk), None

            return jax.lax.scan(body, d, None, length=n_steps)[0]

        return jax.vmap(one)(d)

    return jax.jit(run)


def bare_initial_data(setup: Setup, batch: int, mx=None):
    """A batch of ``mjx.Data`` at the nominal pose, at rest, zero ctrl (the same start as pass 1).

    ``mx``: the MJX model to make the data for (default ``setup.mx``; another
    model of the same robot, e.g. a variant with fewer contact pairs).
    """
    d0 = mjx.make_data(setup.mx if mx is None else mx).replace(
        qpos=jnp.asarray(setup.robot.nominal_qpos, jnp.float32))
    return jax.tree.map(lambda x: jnp.array(jnp.broadcast_to(x, (batch,) + x.shape)), d0)


def pushed_initial_data(setup: Setup, pushes: Push, d0):
    """``d0`` with each environment's trunk moving at its push's impulse velocity (F duration / mass).

    The bare baseline at rest starts every environment in the same state, so
    under ``vmap`` MJX's iterative solver and collision code see identical
    lanes; this start makes the lanes differ as pass 1's pushed ones do,
    with the same compiled program.
    """
    robot = setup.robot
    mass = float(setup.mj_model.body_subtreemass[robot.trunk_body])
    speed = pushes.force * pushes.duration / mass
    vel = jnp.stack([speed * jnp.cos(pushes.direction), speed * jnp.sin(pushes.direction), jnp.zeros_like(speed)], -1)
    adr = int(robot.root_dof_adr)
    return d0.replace(qvel=d0.qvel.at[:, adr:adr + 3].set(vel.astype(d0.qvel.dtype)))


def c_initial_state(setup: Setup) -> np.ndarray:
    """``mjSTATE_FULLPHYSICS`` (nstate,) of the nominal pose at rest."""
    data = nominal_data(setup.robot)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(setup.mj_model, spec))
    mujoco.mj_getState(setup.mj_model, data, state, spec)
    return state


class CRollout:
    """MuJoCo C ``mujoco.rollout`` on a thread pool, one MjData per thread, zero control."""

    def __init__(self, setup: Setup, nthread: int, chunk: int):
        self.model = setup.mj_model
        self.nthread = max(int(nthread), 1)
        self.chunk = max(int(chunk), 1)
        self.datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        self.state0 = c_initial_state(setup)
        self.pool = mujoco.rollout.Rollout(nthread=self.nthread if self.nthread > 1 else 0)
        self._buffers: dict = {}

    def close(self):
        self.pool.close()

    def run(self, n: int, n_steps: int) -> np.ndarray:
        """Roll n environments n_steps steps; returns the final states (n, nstate)."""
        final = np.empty((n, self.state0.shape[0]))
        for lo in range(0, n, self.chunk):
            k = min(self.chunk, n - lo)
            key = (k, n_steps)
            if key not in self._buffers:
                self._buffers = {key: (
                    np.repeat(self.state0[None], k, axis=0),
                    np.zeros((k, 1, self.model.nu)),
                    np.zeros((k, self.model.nv)),
                    np.empty((k, n_steps, self.state0.shape[0])),
                )}
            init, ctrl, warm, out = self._buffers[key]
            self.pool.rollout(self.model, self.datas, init, ctrl, nstep=n_steps, initial_warmstart=warm, state=out)
            final[lo:lo + k] = out[:, -1]
        return final

    def qpos(self, states: np.ndarray) -> np.ndarray:
        """qpos (n, nq) of ``mjSTATE_FULLPHYSICS`` rows (time, qpos, qvel, ...)."""
        return states[:, 1:1 + self.model.nq]


def run_pass1(setup: Setup, pushes: Push, objects):
    return rollout.pass1(setup.mx, setup.robot, pushes, objects, setup.config, setup.tables)


def run_plan(setup: Setup, p1, objects):
    return V.plan_batch(p1, objects, setup.robot_params, setup.planner_config)


def run_pass2(setup: Setup, pushes: Push, objects, p1, plans):
    return P2.pass2(setup.mx, setup.robot, pushes, objects, p1, plans, setup.config, tables=setup.tables)


def run_validate(setup: Setup, pushes: Push, objects):
    return V.validate(setup.mx, setup.robot, pushes, objects, setup.config, setup.planner_config,
                      setup.robot_params, setup.tables, controller="placement")  # the figures in benchmarks/README.md


# ---------------------------------------------------------------------------
# Compile accounting (jax.monitoring) and recorded jit arguments


_EVENTS = dict(
    trace="/jax/core/compile/jaxpr_trace_duration",
    lower="/jax/core/compile/jaxpr_to_mlir_module_duration",
    backend="/jax/core/compile/backend_compile_duration",
)
_LOCK = threading.Lock()
_WINDOW: list | None = None
_LISTENING = False


def _on_duration(event, duration, **kwargs):
    with _LOCK:
        if _WINDOW is not None:
            _WINDOW.append((event, float(duration), kwargs.get("fun_name")))


def _on_event(event, **kwargs):
    with _LOCK:
        if _WINDOW is not None:
            _WINDOW.append((event, None, kwargs.get("fun_name")))


def _listen():
    global _LISTENING
    if not _LISTENING:
        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        jax.monitoring.register_event_listener(_on_event)
        _LISTENING = True


@contextlib.contextmanager
def compile_events():
    """Collect jax.monitoring compile events; yields a dict filled on exit."""
    global _WINDOW
    _listen()
    out: dict = {}
    with _LOCK:
        _WINDOW = []
    try:
        yield out
    finally:
        with _LOCK:
            events, _WINDOW = _WINDOW, None
        for key, name in _EVENTS.items():
            out[f"{key}_s"] = sum(d for e, d, _ in events if e == name and d is not None)
        out["jits_compiled"] = sum(1 for e, _, _ in events if e == _EVENTS["backend"])
        out["persistent_cache_hits"] = sum(1 for e, _, _ in events if e == "/jax/compilation_cache/cache_hits")
        out["persistent_cache_misses"] = sum(1 for e, _, _ in events if e == "/jax/compilation_cache/cache_misses")
        out["cache_retrieval_s"] = sum(d for e, d, _ in events
                                       if e == "/jax/compilation_cache/cache_retrieval_time_sec" and d is not None)
        slow = sorted(((d, f) for e, d, f in events if e == _EVENTS["backend"] and d is not None), reverse=True)[:4]
        out["largest_backend_compiles"] = [dict(fun=f, s=round(d, 3)) for d, f in slow]


class _Recorder:
    """Forwards calls to a jitted function and keeps the last arguments (for lower().memory_analysis())."""

    def __init__(self, fn):
        self.fn = fn
        self.args = None
        self.kwargs = None

    def __call__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs
        return self.fn(*args, **kwargs)

    def memory(self) -> dict | None:
        if self.args is None:
            return None
        return memory_analysis(self.fn, *self.args, **self.kwargs)


@contextlib.contextmanager
def recording():
    """Record the arguments of the sim's main jits (pass 1's scan, the planner, pass 2's scan)."""
    targets = [(rollout, "_run_jit", "pass1"), (V, "_plan_batch_jit", "planner"), (P2, "_pass2_jit", "pass2")]
    recs = {}
    for mod, attr, key in targets:
        recs[key] = _Recorder(getattr(mod, attr))
        setattr(mod, attr, recs[key])
    try:
        yield recs
    finally:
        for mod, attr, key in targets:
            setattr(mod, attr, recs[key].fn)


def memory_analysis(jitted, *args, **kwargs) -> dict | None:
    """Sizes from ``jitted.lower(...).compile().memory_analysis()`` (in-memory compile cache: no recompile)."""
    try:
        stats = jitted.lower(*args, **kwargs).compile().memory_analysis()
    except Exception as err:  # pragma: no cover - backend without memory analysis
        return dict(error=str(err)[:200])
    if stats is None:
        return None
    fields = ("argument_size_in_bytes", "output_size_in_bytes", "alias_size_in_bytes", "temp_size_in_bytes",
              "generated_code_size_in_bytes")
    out = {f: int(getattr(stats, f, 0) or 0) for f in fields}
    out["total_bytes"] = (out["argument_size_in_bytes"] + out["output_size_in_bytes"]
                          - out["alias_size_in_bytes"] + out["temp_size_in_bytes"])
    return out


def device_memory() -> dict | None:
    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # pragma: no cover
        return None
    if not stats:
        return None
    return dict(bytes_in_use=int(stats.get("bytes_in_use", 0)), peak_bytes_in_use=int(stats.get("peak_bytes_in_use", 0)))


# ---------------------------------------------------------------------------
# Timing


def _block(x):
    return jax.block_until_ready(x)


def time_program(run_chunk, n_chunks: int, repeats: int, max_timing_s: float, warm: bool = True) -> dict:
    """First call (compile + warm-up pass), then timed passes over all chunks.

    ``run_chunk(i)`` runs chunk i and returns its (device) result. At most two
    chunks are in flight. Returns the timings and the compile accounting of
    the first pass.
    """
    def one_pass():
        t0, c0 = time.perf_counter(), time.process_time()
        previous = None
        for i in range(n_chunks):
            out = run_chunk(i)
            if previous is not None:
                _block(previous)
            previous = out
        _block(previous)
        return time.perf_counter() - t0, time.process_time() - c0

    with compile_events() as events:
        first, _ = one_pass()
    passes = []
    while len(passes) < max(repeats, 1):
        passes.append(one_pass())
        if sum(w for w, _ in passes) >= max_timing_s:
            break
    times = [w for w, _ in passes]
    median = statistics.median(times)
    return dict(
        first_call_s=first,
        compile_s=max(first - median, 0.0) if warm else None,
        compile_events=events,
        pass_times_s=times,
        process_cpu_s=[c for _, c in passes],
        median_s=median,
        best_s=min(times),
    )


def _steps_active_pass1(p1, n_steps: int, dt: float) -> float:
    steps = np.rint(np.asarray(p1.final_time) / dt)
    return float(np.clip(steps, 0, n_steps).sum())


def _steps_active_pass2(p1, p2, n_steps: int, dt: float) -> float:
    t0 = np.asarray(p1.latched.time)
    steps = np.where(np.asarray(p2.executed), np.rint((np.asarray(p2.final_time) - t0) / dt), 0.0)
    return float(np.clip(steps, 0, n_steps).sum())


def _simulated_fraction(results, n_steps: int) -> float:
    """Steps the calls simulated (``steps_run``: the scan stops once every environment is finished) / the cap."""
    return float(np.mean([min(int(np.asarray(r.steps_run)[0]), n_steps) for r in results]) / n_steps)


def bench_batch(setup: Setup, pushes_all: dict, batch: int, args, c_roll: CRollout | None, bare_fn,
                templates: dict | None = None, c_cache: dict | None = None) -> dict:
    """Every program at one batch size; returns the batch's row dict.

    ``templates``, if given, receives each main jit with abstract arguments
    (for :func:`precompile` at other batch sizes); ``c_cache`` holds C
    rollout timings by the number of environments timed (reused, not re-run).
    """
    T = setup.n_steps
    call = min(batch, args.max_call_batch)
    n_calls = -(-batch // call)
    chunks = [push_chunk(pushes_all, i * call, min((i + 1) * call, batch), call) for i in range(n_calls)]
    objects = batch_objects(setup, call)
    env_steps = batch * T  # counted on the real batch; padding is extra work
    mem0 = device_memory()
    row = dict(batch=batch, call_batch=call, calls=n_calls, padded=n_calls * call - batch, n_steps=T, programs={})

    def finish(name, timing, steps, memory=None):
        timing.update(env_steps=steps, env_steps_per_s=steps / timing["median_s"] if steps else None,
                      env_steps_per_s_best=steps / timing["best_s"] if steps else None,
                      pushes_per_s=batch / timing["median_s"], memory=memory)
        if memory and "total_bytes" in memory:
            timing["memory_bytes_per_env"] = memory["total_bytes"] / call
        row["programs"][name] = timing
        rate = f"{timing['env_steps_per_s']:,.0f} env-steps/s" if steps else f"{timing['pushes_per_s']:,.0f} pushes/s"
        print(f"  batch {batch:,} {name:9s}: {rate} (median {timing['median_s']:.3f} s of {len(timing['pass_times_s'])}; "
              f"first call {timing['first_call_s']:.1f} s)", flush=True)

    # (a) bare mjx.step
    d0 = bare_initial_data(setup, call)
    t = time_program(lambda i: bare_fn(setup.mx, d0), n_calls, args.repeats, args.max_timing_s)
    finish("bare", t, env_steps, memory_analysis(bare_fn, setup.mx, d0))
    if templates is not None:
        templates["bare"] = (bare_fn, abstract_args((setup.mx, d0)), {}, call)
    # the same program from pushed, differing starts (one per chunk)
    d0s = [pushed_initial_data(setup, chunks[i], d0) for i in range(n_calls)]
    t = time_program(lambda i: bare_fn(setup.mx, d0s[i]), n_calls, args.repeats, args.max_timing_s)
    finish("bare_pushed", t, env_steps)
    del d0, d0s

    with recording() as recs:
        # pass 1
        p1s: list = [None] * n_calls

        def p1_chunk(i):
            p1s[i] = run_pass1(setup, chunks[i], objects)
            return p1s[i]

        t = time_program(p1_chunk, n_calls, args.repeats, args.max_timing_s)
        active = sum(_steps_active_pass1(p, T, setup.dt) for p in p1s)
        t["active_fraction"] = active / (n_calls * call * T)
        t["simulated_fraction"] = _simulated_fraction(p1s, T)
        fell = np.asarray(p1s[0].fall_triggered)
        ctl = np.asarray(p1s[0].control_triggered)
        t["fall_triggered_fraction"] = float(fell.mean())
        t["control_triggered_fraction"] = float(ctl.mean())
        finish("pass1", t, env_steps, recs["pass1"].memory())

        # planner on the latched states
        plans: list = [None] * n_calls

        def plan_chunk(i):
            plans[i] = run_plan(setup, p1s[i], objects)
            return plans[i]

        t = time_program(plan_chunk, n_calls, args.repeats, args.max_timing_s)
        finish("planner", t, None, recs["planner"].memory())

        # pass 2
        p2s: list = [None] * n_calls

        def p2_chunk(i):
            p2s[i] = run_pass2(setup, chunks[i], objects, p1s[i], plans[i])
            return p2s[i]

        t = time_program(p2_chunk, n_calls, args.repeats, args.max_timing_s)
        active = sum(_steps_active_pass2(a, b, T, setup.dt) for a, b in zip(p1s, p2s))
        t["active_fraction"] = active / (n_calls * call * T)
        t["simulated_fraction"] = _simulated_fraction(p2s, T)
        finish("pass2", t, env_steps, recs["pass2"].memory())
        del p2s, plans

        # validate() end to end (same compiled programs)
        t = time_program(lambda i: run_validate(setup, chunks[i], objects), n_calls, args.repeats,
                         args.max_timing_s)
        finish("validate", t, 2 * env_steps)
        del p1s
        if templates is not None:
            for name, rec in recs.items():
                if rec.args is not None:
                    templates[name] = (rec.fn, abstract_args(rec.args), abstract_args(rec.kwargs), call)
    mem1 = device_memory()
    if mem0 and mem1:
        row["device_peak_bytes_per_env"] = (mem1["peak_bytes_in_use"] - mem0["bytes_in_use"]) / call
        row["device_memory"] = dict(before=mem0, after=mem1)

    # (b) MuJoCo C
    if c_roll is not None and c_cache is not None and min(batch, args.c_max_batch) in c_cache:
        row["c"] = dict(c_cache[min(batch, args.c_max_batch)], extrapolated=True, reused=True)
        print(f"  batch {batch:,} C rollout: {row['c']['env_steps_per_s']:,.0f} env-steps/s "
              f"(the {row['c']['envs_timed']:,}-env timing, reused)", flush=True)
    elif c_roll is not None:
        n_c = min(batch, args.c_max_batch)
        c_roll.run(min(n_c, c_roll.nthread * 4), T)  # warm-up (thread pool, buffers)
        times, cpu = [], []
        for _ in range(max(args.c_repeats, 1)):
            t0, c0 = time.perf_counter(), time.process_time()
            c_roll.run(n_c, T)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        med = statistics.median(times)
        rate = n_c * T / med
        row["c"] = dict(envs_timed=n_c, nthread=c_roll.nthread, chunk=c_roll.chunk, pass_times_s=times,
                        process_cpu_s=cpu, median_s=med, env_steps_per_s=rate,
                        extrapolated=n_c < batch)
        if c_cache is not None:
            c_cache[n_c] = row["c"]
        print(f"  batch {batch:,} C rollout: {rate:,.0f} env-steps/s on {n_c:,} envs x {T} steps "
              f"({c_roll.nthread} threads, median {med:.3f} s)", flush=True)

    bare = row["programs"]["bare"]["env_steps_per_s"]
    bare_pushed = row["programs"]["bare_pushed"]["env_steps_per_s"]
    for name, p in row["programs"].items():
        if p["env_steps_per_s"]:
            p["x_bare"] = p["env_steps_per_s"] / bare
            p["x_bare_pushed"] = p["env_steps_per_s"] / bare_pushed
            if "c" in row:
                p["x_c"] = p["env_steps_per_s"] / row["c"]["env_steps_per_s"]
    return row


# ---------------------------------------------------------------------------
# Parallel ahead-of-time compiles of the other batch sizes


def abstract_args(tree):
    """``tree`` with every jax.Array leaf as a ShapeDtypeStruct; an ``mjx.Model`` and non-arrays are kept."""
    def leaf(x):
        if isinstance(x, jax.Array):
            return jax.ShapeDtypeStruct(x.shape, x.dtype, weak_type=bool(getattr(x, "weak_type", False)))
        return x

    return jax.tree.map(leaf, tree, is_leaf=lambda x: isinstance(x, mjx.Model))


def _rebatch(tree, old: int, new: int):
    """ShapeDtypeStructs with leading dimension ``old`` get leading dimension ``new``."""
    def leaf(x):
        if isinstance(x, jax.ShapeDtypeStruct) and x.shape[:1] == (old,):
            return jax.ShapeDtypeStruct((new,) + tuple(x.shape[1:]), x.dtype, weak_type=x.weak_type)
        return x

    return jax.tree.map(leaf, tree, is_leaf=lambda x: isinstance(x, mjx.Model))


def precompile(templates: dict, call_batches: list[int], workers: int) -> dict:
    """``jit.lower(...).compile()`` of every main program at each per-call batch, compiles in parallel threads.

    Tracing and lowering run one after the other in this thread; the XLA
    compiles, which release the GIL, run in a thread pool and overlap on a
    many-core host. The compiled programs land in JAX's in-memory cache (and
    the persistent cache, if on), so the first calls that follow do not
    compile them again. Returns the lowering time and the (contended, so not
    a clean compile time) compile wall time of each job, and the phase's wall.
    """
    import concurrent.futures as cf

    t0 = time.perf_counter()
    jobs = []
    for call in call_batches:
        for name, (fn, a, kw, old) in templates.items():
            t1 = time.perf_counter()
            try:
                lowered, err = fn.lower(*_rebatch(a, old, call), **_rebatch(kw, old, call)), None
            except Exception as e:  # the first call then compiles it instead
                lowered, err = None, f"{type(e).__name__}: {str(e)[:200]}"
            jobs.append(dict(program=name, call_batch=call, lower_s=time.perf_counter() - t1, lowered=lowered,
                             error=err))
    lower_wall = time.perf_counter() - t0

    def compile_job(job):
        t1 = time.perf_counter()
        if job["lowered"] is not None:
            try:
                job["lowered"].compile()
            except Exception as e:
                job["error"] = f"{type(e).__name__}: {str(e)[:200]}"
        job["compile_wall_s"] = time.perf_counter() - t1
        job["wall_s"] = job["lower_s"] + job["compile_wall_s"]
        job.pop("lowered")
        return job

    n_workers = max(1, min(workers, len(jobs)))
    with cf.ThreadPoolExecutor(max_workers=n_workers) as pool:
        done = list(pool.map(compile_job, jobs))
    wall = time.perf_counter() - t0
    errors = [f"{j['program']}@{j['call_batch']}: {j['error']}" for j in done if j["error"]]
    print(f"precompiled {len(done)} programs for per-call batches {call_batches} in {wall:.0f} s "
          f"({lower_wall:.0f} s tracing + lowering, then {n_workers} compile threads)"
          + ("; errors: " + "; ".join(errors) if errors else ""), flush=True)
    return dict(wall_s=wall, lower_wall_s=lower_wall, workers=n_workers, jobs=done)


# ---------------------------------------------------------------------------
# Persistent-cache compile probe (child process)


def _enable_cache(cache_dir: str):
    jax.config.update("jax_compilation_cache_dir", str(cache_dir))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


def _compile_probe(args) -> None:
    """Child: first calls of every program at one batch with the persistent cache; prints JSON."""
    t_start = time.perf_counter()
    _enable_cache(args.cache_dir)
    setup = Setup(args.spec, args.max_time, args.scene)
    t_setup = time.perf_counter() - t_start
    pushes = push_chunk(make_pushes(args.call_batch, setup.com_height, args.seed), 0, args.call_batch, args.call_batch)
    objects = batch_objects(setup, args.call_batch)
    bare_fn = make_bare_rollout(setup.n_steps)
    out = dict(setup_s=t_setup, programs={})
    d0 = bare_initial_data(setup, args.call_batch)
    p1 = plans = None

    d0p = pushed_initial_data(setup, pushes, d0)

    def run(name):
        nonlocal p1, plans
        if name == "bare":
            return bare_fn(setup.mx, d0)
        if name == "bare_pushed":
            return bare_fn(setup.mx, d0p)
        if name == "pass1":
            p1 = run_pass1(setup, pushes, objects)
            return p1
        if name == "planner":
            plans = run_plan(setup, p1, objects)
            return plans
        if name == "pass2":
            return run_pass2(setup, pushes, objects, p1, plans)
        return run_validate(setup, pushes, objects)

    for name in PROGRAMS:
        t = time_program(lambda i: run(name), 1, 1, 0.0)
        out["programs"][name] = dict(first_call_s=t["first_call_s"], run_s=t["median_s"], compile_s=t["compile_s"],
                                     compile_events=t["compile_events"])
    print("COMPILE_PROBE " + json.dumps(out), flush=True)


def cached_compile(args, call_batch: int, files_before_main: int) -> dict:
    cache = pathlib.Path(args.cache_dir).resolve()
    before = count_files(cache)
    cmd = [sys.executable, str(pathlib.Path(__file__).resolve()), "--compile-probe", "--cache-dir", str(cache),
           "--call-batch", str(call_batch), "--spec", str(args.spec), "--max-time", str(args.max_time),
           "--scene", str(args.scene), "--seed", str(args.seed)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env={**os.environ})
    wall = time.perf_counter() - t0
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("COMPILE_PROBE ")]
    if proc.returncode != 0 or not line:
        return dict(error=f"compile probe failed ({proc.returncode}): {proc.stderr[-1500:]}")
    entry = json.loads(line[0].split(" ", 1)[1])
    entry.update(process="warm (fresh child process)", process_wall_s=wall, call_batch=call_batch,
                 cache_dir=str(cache), cache_files_before_main=files_before_main,
                 cache_files_before_probe=before, cache_files_after_probe=count_files(cache))
    return entry


# ---------------------------------------------------------------------------
# Machine and output


def _rate(x):
    if x is None:
        return "-"
    return f"{x:,.0f}" if x >= 100 else f"{x:,.2f}"


def _compile_cell(report: dict, r: dict, name: str, p: dict) -> str:
    if r.get("precompiled"):
        jobs = [j for j in report.get("precompile", {}).get("jobs", [])
                if j["program"] == name and j["call_batch"] == r["call_batch"]]
        if jobs:
            return f"{jobs[0]['wall_s']:.1f} par"
    return f"{p['compile_s']:.1f}" if p["compile_s"] is not None else "-"


def table_rows(report: dict) -> tuple[list[str], list[list[str]]]:
    cols = ["implementation", "batch", "per call", "median s", "env-steps/s", "pushes/s", "x bare", "x bare(p)", "x C",
            "active %", "compile s", "trace+lower s", "XLA s", "cache hits", "KiB/env"]
    rows = []
    for r in report["batches"]:
        if r.get("skipped"):
            rows.append([f"(batch skipped: {r['skipped']})", f"{r['batch']:,}"] + ["-"] * (len(cols) - 2))
            continue
        for name in PROGRAMS:
            p = r["programs"][name]
            ev = p["compile_events"]
            mem = p.get("memory_bytes_per_env")
            rows.append([
                LABELS[name], f"{r['batch']:,}", f"{r['call_batch']:,}", f"{p['median_s']:.3f}",
                _rate(p["env_steps_per_s"]), _rate(p["pushes_per_s"]),
                f"{p['x_bare']:.2f}" if p.get("x_bare") else "-",
                f"{p['x_bare_pushed']:.2f}" if p.get("x_bare_pushed") else "-",
                f"{p['x_c']:.2f}" if p.get("x_c") else "-",
                f"{100 * p['active_fraction']:.0f}" if "active_fraction" in p else "-",
                _compile_cell(report, r, name, p),
                f"{ev['trace_s'] + ev['lower_s']:.1f}", f"{ev['backend_s']:.1f}",
                f"{ev['persistent_cache_hits']}/{ev['jits_compiled']}",
                f"{mem / 1024:,.0f}" if mem else "-",
            ])
        if "c" in r:
            c = r["c"]
            rows.append([f"{LABELS['c']} ({c['nthread']} thr)", f"{r['batch']:,}",
                         f"{c['envs_timed']:,} timed" + (" *" if c["extrapolated"] else ""), f"{c['median_s']:.3f}",
                         _rate(c["env_steps_per_s"]), _rate(c["envs_timed"] / c["median_s"]), "-", "-", "1", "100",
                         "-", "-", "-", "-", "-"])
    return cols, rows


def print_report(report: dict) -> None:
    m = report["machine"]
    mi = report["model"]
    header = (f"device: {m['device_kind']} ({m['platform']}); CPU: {m['cpu_model']}, {m['cpus_usable']} usable of "
              f"{m['cpu_count']} cores; jax {m['jax_version']}, mujoco {m['mujoco_version']}, mjx "
              f"{m['mujoco_mjx_version']}; model {mi['name']} (nv {mi['nv']}, {mi['npair']} pairs, "
              f"{mi.get('mjx_ncon')} contacts, {mi.get('mjx_nefc')} efc rows, {mi['solver']} "
              f"{mi['iterations']}/{mi['ls_iterations']} it), {report['config']['n_steps']} steps of "
              f"{mi['timestep'] * 1e3:g} ms; load average {report['load_average_start']} -> "
              f"{report.get('load_average_end')}")
    cols, rows = table_rows(report)
    try:
        from rich.console import Console
        from rich.table import Table

        table = Table(title="Validation tier: environment steps per second", caption=header)
        for c in cols:
            table.add_column(c, justify="left" if c == "implementation" else "right", no_wrap=c == "implementation")
        for row in rows:
            table.add_row(*row)
        Console(width=200).print(table)
    except ImportError:
        widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(cols)]
        print(header)
        print("  ".join(c.ljust(w) for c, w in zip(cols, widths)))
        for row in rows:
            print("  ".join(v.ljust(w) for v, w in zip(row, widths)))
    print("x bare = env-steps/s over the bare mjx.step scan's from rest (target >= 0.8 for pass 1 and pass 2); "
          "x bare(p) = over the same scan from pushed starts (trunk at the push's impulse velocity: lanes differ, "
          "as in pass 1); x C = over "
          "MuJoCo C on all threads (target >= 10 at batch >= 8192 on the GPU). * = C timed on fewer envs than the "
          "batch. compile s = first call - median pass; trace+lower / XLA = jax.monitoring sums over the jits "
          "compiled by the first call; KiB/env = compiled.memory_analysis() (args + outputs + temps) / per-call batch.")
    for r in report["batches"]:
        if r.get("device_peak_bytes_per_env") is not None:
            print(f"batch {r['batch']:,}: device peak memory growth {r['device_peak_bytes_per_env'] / 1024:,.0f} KiB/env")
    cc = report.get("cached_compile")
    if cc:
        if "error" in cc:
            print("persistent-cache probe:", cc["error"])
        else:
            main_row = next(r for r in report["batches"] if r.get("call_batch") == cc["call_batch"] and "programs" in r)
            parts = []
            for name in PROGRAMS:
                cold = main_row["programs"][name]["compile_s"]
                warm = cc["programs"][name]["compile_s"]
                hits = cc["programs"][name]["compile_events"]["persistent_cache_hits"]
                parts.append(f"{name} {cold:.1f} -> {warm:.1f} s ({hits} hits)")
            print(f"compile at batch {cc['call_batch']:,}, this process (cache files before: "
                  f"{cc['cache_files_before_main']}) -> fresh process with the cache: " + ", ".join(parts))


def write_report(report: dict, out: pathlib.Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(report, indent=2, default=float) + "\n")
    tmp.replace(out)


def _predict_batch_s(prev: dict, batch: int, args, precompiled: bool = False) -> float:
    """Seconds the next batch will take, from the previous batch's figures (same env-steps/s)."""
    scale = batch / prev["batch"]
    same_shape = precompiled or min(batch, args.max_call_batch) == prev["call_batch"]  # no new compile
    s = 0.0
    for p in prev["programs"].values():
        run = scale * p["median_s"]
        timed = min(max(args.repeats, 1), max(1, math.ceil(args.max_timing_s / max(run, 1e-9))))
        s += (0.0 if same_shape else (p["compile_s"] or 0.0)) + run * (1 + timed)
    if "c" in prev and min(batch, args.c_max_batch) != prev["c"]["envs_timed"]:
        n_prev, n_next = prev["c"]["envs_timed"], min(batch, args.c_max_batch)
        s += prev["c"]["median_s"] * n_next / n_prev * (1 + max(args.c_repeats, 1))
    return s


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, nargs="+", default=None,
                        help=f"batch sizes (default {GPU_BATCHES} on GPU, {CPU_BATCHES} on CPU)")
    parser.add_argument("--spec", default=str(DEFAULT_SPEC), help="robot spec TOML")
    parser.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene TOML (objects)")
    parser.add_argument("--max-time", type=float, default=1.0, help="rollout length (the cap), s")
    parser.add_argument("--max-call-batch", type=int, default=65536, help="most environments per call (chunking)")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes per program (median reported)")
    parser.add_argument("--max-timing-s", type=float, default=10.0,
                        help="stop adding timed passes of a program once they sum to this (at least one)")
    parser.add_argument("--c-threads", type=int, default=os.cpu_count(), help="MuJoCo C rollout threads")
    parser.add_argument("--c-max-batch", type=int, default=16384, help="most environments the C rollout is timed on")
    parser.add_argument("--c-chunk", type=int, default=2048, help="environments per mujoco.rollout call")
    parser.add_argument("--c-repeats", type=int, default=2, help="timed C rollout passes")
    parser.add_argument("--no-c", action="store_true", help="skip the MuJoCo C rollout")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache-dir", default=None,
                        help="JAX persistent compilation cache: this process compiles into it; a fresh child "
                             "process then measures the warm-cache compile")
    parser.add_argument("--parallel-compile", choices=("auto", "on", "off"), default="auto",
                        help="after the first batch, compile the other batch sizes' programs ahead of time in "
                             "parallel threads (auto: on unless the device is the CPU)")
    parser.add_argument("--compile-workers", type=int, default=os.cpu_count(), help="threads of --parallel-compile")
    parser.add_argument("--time-budget-s", type=float, default=540.0,
                        help="skip a batch predicted to end the run later than this")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/validate-<platform>.json)")
    parser.add_argument("--compile-probe", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--call-batch", type=int, default=16, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.compile_probe:
        _compile_probe(args)
        return 0

    t_start = time.perf_counter()
    load_start = os.getloadavg()
    files_before = 0
    if args.cache_dir:
        cache = pathlib.Path(args.cache_dir).resolve()
        cache.mkdir(parents=True, exist_ok=True)
        files_before = count_files(cache)
        _enable_cache(str(cache))
    machine = machine_info("mujoco", "mujoco-mjx")
    batches = sorted(args.batch or (GPU_BATCHES if machine["platform"] == "gpu" else CPU_BATCHES))
    setup = Setup(args.spec, args.max_time, args.scene)
    print(f"{setup.robot.name}: {setup.n_steps} steps of {setup.dt * 1e3:g} ms, batches {batches}, "
          f"device {machine['device_kind']}", flush=True)
    pushes_all = make_pushes(max(batches), setup.com_height, args.seed)
    out = pathlib.Path(args.out or ROOT / "benchmarks" / "results" / f"validate-{machine['platform']}.json")

    report = dict(
        benchmark="validate",
        command=" ".join([os.path.basename(sys.executable), "-m", "benchmarks.validate",
                          *(sys.argv[1:] if argv is None else argv)]),
        machine=machine,
        load_average_start=[round(x, 2) for x in load_start],
        model=setup.model_info(),
        config=dict(
            n_steps=setup.n_steps, max_time_s=args.max_time,
            control_every=setup.config.control_every, scene=setup.scene, objects=setup.objects.tolist(),
            seed=args.seed, max_call_batch=args.max_call_batch, repeats=args.repeats, max_timing_s=args.max_timing_s,
            c_threads=args.c_threads, c_max_batch=args.c_max_batch, c_chunk=args.c_chunk, c_repeats=args.c_repeats,
            pushes=f"direction U(-pi, pi), force U{FORCE_RANGE_N} N, {PUSH_DURATION_S} s, at the CoM height "
                   f"{setup.com_height:.3f} m",
        ),
        timing=dict(
            headline="median of the timed passes after the first (compile + warm-up) call; results left on device",
            env_steps="batch x n_steps per pass (computed under vmap, frozen environments included); "
                      "validate() = 2 x batch x n_steps",
            compile="first call - median pass; trace/lower/XLA from jax.monitoring events of the first call; "
                    + ("this process compiled into --cache-dir, a fresh child process measured the warm-cache compile"
                       if args.cache_dir else "no persistent cache (cold)"),
        ),
        batches=[],
    )
    c_roll = None if args.no_c else CRollout(setup, args.c_threads, args.c_chunk)
    bare_fn = make_bare_rollout(setup.n_steps)
    parallel = args.parallel_compile == "on" or (args.parallel_compile == "auto" and machine["platform"] != "cpu")
    report["config"]["parallel_compile"] = parallel
    templates: dict = {}
    c_cache: dict = {}
    precompiled: set = set()
    prev = None
    try:
        for batch in batches:
            elapsed = time.perf_counter() - t_start
            call = min(batch, args.max_call_batch)
            if prev is not None:
                predicted = _predict_batch_s(prev, batch, args, call in precompiled)
                if elapsed + predicted > args.time_budget_s:
                    print(f"batch {batch:,}: skipped, predicted {predicted:.0f} s with {elapsed:.0f} s spent "
                          f"(--time-budget-s {args.time_budget_s:g})", flush=True)
                    report["batches"].append(dict(batch=batch, skipped=f"time budget ({predicted:.0f} s predicted)"))
                    continue
            print(f"batch {batch:,}:", flush=True)
            row = bench_batch(setup, pushes_all, batch, args, c_roll, bare_fn,
                              templates if prev is None else None, c_cache)
            row["precompiled"] = call in precompiled
            row["wall_s"] = time.perf_counter() - t_start - elapsed
            report["batches"].append(row)
            if prev is None and args.cache_dir:
                report["cached_compile"] = cached_compile(args, row["call_batch"], files_before)
                print(f"persistent-cache probe done ({report['cached_compile'].get('process_wall_s', 0):.0f} s)",
                      flush=True)
            if prev is None and parallel:
                rest = sorted({min(b, args.max_call_batch) for b in batches} - {row["call_batch"]})
                if rest and time.perf_counter() - t_start < 0.5 * args.time_budget_s:
                    try:
                        report["precompile"] = precompile(templates, rest, args.compile_workers)
                        precompiled.update(c for c in rest if not any(
                            j["error"] for j in report["precompile"]["jobs"] if j["call_batch"] == c))
                    except Exception as err:  # the first calls compile instead
                        report["precompile"] = dict(error=f"{type(err).__name__}: {str(err)[:300]}")
                        print("precompile failed:", report["precompile"]["error"], flush=True)
            prev = row
            report["elapsed_s"] = time.perf_counter() - t_start
            write_report(report, out)
    finally:
        if c_roll is not None:
            c_roll.close()
    report["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    report["elapsed_s"] = time.perf_counter() - t_start
    write_report(report, out)
    print_report(report)
    print(f"wrote {out} ({report['elapsed_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
