"""Backends that run a sweep's pending shards: ``local`` (this process) and ``ray`` (Ray tasks).

Both call the same :func:`mjxfall.sweep.runner.run_shard`; the dataset does
not depend on the backend. :func:`run_sweep` is the whole command: check the
output folder, write the manifest, skip finished shards (resume), run the
rest with a progress bar (pushes/s and ETA over the shards that did not
compile; compile time reported apart) and summarise.

The dataset folder is a :class:`DatasetFolder` passed in (``mjxfall.store.Dataset``,
which the CLI makes): the sweep layer does not import the store.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import time
from typing import Callable, Optional, Protocol

from mjxfall.sweep.config import ResolvedSweep
from mjxfall.sweep.devices import CACHE_ENV
from mjxfall.sweep.grid import Shard, plan_shards
from mjxfall.sweep.runner import ShardSink
from mjxfall.sweep.watchdog import DEFAULT_STALL_TIMEOUT_S, StallWatchdog

BACKENDS = ("local", "ray")


@dataclasses.dataclass
class SweepStats:
    """What a sweep did. Times in seconds."""

    total_shards: int = 0
    skipped_shards: int = 0
    ran_shards: int = 0
    total_pushes: int = 0
    ran_pushes: int = 0
    first_call_s: float = 0.0
    first_call_pushes: int = 0
    steady_s: float = 0.0
    steady_pushes: int = 0
    wall_s: float = 0.0

    @property
    def rate(self) -> Optional[float]:
        """Pushes/s over the shards that did not compile."""
        return self.steady_pushes / self.steady_s if self.steady_s > 0 else None

    @property
    def compile_s(self) -> float:
        """First-call time minus what those pushes take once compiled (the whole first-call time if unknown)."""
        if self.rate is None:
            return self.first_call_s
        return max(0.0, self.first_call_s - self.first_call_pushes / self.rate)

    def add(self, seconds: float, pushes: int, first: bool) -> None:
        self.ran_shards += 1
        self.ran_pushes += pushes
        if first:
            self.first_call_s += seconds
            self.first_call_pushes += pushes
        else:
            self.steady_s += seconds
            self.steady_pushes += pushes


class DatasetFolder(ShardSink, Protocol):
    """The output folder of a sweep (``mjxfall.store.Dataset``): shards (:class:`~mjxfall.sweep.runner.ShardSink`)
    plus the folder checks and the manifest."""

    path: pathlib.Path

    def check(self, config: ResolvedSweep, force: bool = False) -> str:
        """Whether the folder is "new", to "resume" or to "replace" (writing nothing); raises where it cannot
        take this config."""

    def prepare(self, config: ResolvedSweep, force: bool = False) -> str:
        """Make the folder ready (old dataset removed with ``force``, stale temporaries) and write the manifest."""


def pending_shards(config: ResolvedSweep, dataset: ShardSink) -> tuple[list[Shard], list[Shard]]:
    """(all shards, the ones without a finished file of this config)."""
    shards = plan_shards(config)
    todo = [s for s in shards if not dataset.done(config, s)]
    return shards, todo


def run_local(config: ResolvedSweep, todo: list[Shard], dataset: ShardSink,
              on_done: Callable[[Shard, dict], None], watchdog: Optional[StallWatchdog] = None) -> None:
    """Run the shards one after another in this process, watched for stalls (``watchdog``, off when None)."""
    from mjxfall.sweep import runner

    # Testing hook: seconds to wait after each shard (the interruption test kills a sweep part-way).
    delay = float(os.environ.get("MJXFALL_SHARD_DELAY_S", "0") or 0)
    watchdog = watchdog or StallWatchdog(0)
    with watchdog:
        for shard in todo:
            watchdog.stage("compiling or loading its programs", shard=shard.id)
            runner.run_shard(config, shard, dataset, on_stage=watchdog.stage)
            watchdog.shard_done(shard.id)
            on_done(shard, dict(runner.LAST_TIMING))
            if delay > 0:
                time.sleep(delay)


def _ray_task(config: ResolvedSweep, shard: Shard, dataset: ShardSink):
    from mjxfall.sweep import runner

    path = runner.run_shard(config, shard, dataset)
    return str(path), dict(runner.LAST_TIMING)


def run_ray(config: ResolvedSweep, todo: list[Shard], dataset: ShardSink, on_done: Callable[[Shard, dict], None],
            address: Optional[str] = None, num_cpus: Optional[int] = None) -> None:
    """Run the shards as Ray tasks (one CPU each) on ``ray.init(address)`` (a local cluster by default)."""
    import ray

    import jax

    started = False
    if not ray.is_initialized():
        # Workers share this process's persistent compile cache (an absolute path) and find the models as here.
        cache = jax.config.jax_compilation_cache_dir
        env = {CACHE_ENV: str(pathlib.Path(cache).resolve()) if cache else ""}
        ray.init(address=address, num_cpus=num_cpus, include_dashboard=False, log_to_driver=False,
                 configure_logging=False, runtime_env={"env_vars": env})
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=2)(_ray_task)
        refs = {task.remote(config, shard, dataset): shard for shard in todo}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                _, timing = ray.get(ref)
                on_done(refs[ref], timing)
    finally:
        if started:
            ray.shutdown()


def run_sweep(config: ResolvedSweep, dataset: DatasetFolder, *, force: bool = False, backend: str = "local",
              progress: bool = True, console=None, ray_address: Optional[str] = None,
              ray_num_cpus: Optional[int] = None, stall_timeout_s: float = DEFAULT_STALL_TIMEOUT_S) -> SweepStats:
    """Run (or resume) a sweep into a dataset folder (``mjxfall.store.Dataset(out)``).

    The local backend ends the process with a one-line error (exit status
    :data:`~mjxfall.sweep.watchdog.EXIT_STALLED`) when a shard shows no
    progress for ``stall_timeout_s`` seconds (:mod:`mjxfall.sweep.watchdog`;
    0 turns it off); the finished shards stay, and the same command resumes.

    Raises:
      mjxfall.store.StoreError: the folder holds another config's dataset
        (without ``force``), or is not a dataset folder.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}")
    dataset.check(config, force)
    from mjxfall.sweep.runner import enable_compile_cache

    enable_compile_cache()
    dataset.prepare(config, force)
    shards, todo = pending_shards(config, dataset)
    stats = SweepStats(total_shards=len(shards), skipped_shards=len(shards) - len(todo),
                       total_pushes=config.config.n_scenarios)
    remaining = sum(s.size for s in todo)
    start = time.perf_counter()

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = [
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("pushes"),
        TextColumn("{task.fields[rate]}"),
        TextColumn("ETA {task.fields[eta]}"),
        TimeElapsedColumn(),
    ]
    with Progress(*columns, console=console, disable=not progress, transient=False) as bar:
        task = bar.add_task(f"{config.tier} tier", total=remaining, rate="compiling...", eta="?")

        def on_done(shard: Shard, timing: dict) -> None:
            stats.add(float(timing.get("seconds", 0.0)), shard.size, bool(timing.get("first_call", False)))
            rate = stats.rate
            left = remaining - stats.ran_pushes
            fields = {"rate": f"{rate:,.1f} pushes/s" if rate else "compiling...",
                      "eta": _fmt_time(left / rate) if rate else "?"}
            if backend == "ray":  # concurrent tasks: wall-clock rate
                elapsed = time.perf_counter() - start
                fields = {"rate": f"{stats.ran_pushes / elapsed:,.1f} pushes/s",
                          "eta": _fmt_time(left * elapsed / max(stats.ran_pushes, 1))}
            bar.update(task, advance=shard.size, **fields)

        if backend == "local":
            watchdog = StallWatchdog(stall_timeout_s)
            watchdog.kept_in = str(dataset.path)
            run_local(config, todo, dataset, on_done, watchdog)
        else:
            run_ray(config, todo, dataset, on_done, address=ray_address, num_cpus=ray_num_cpus)
    stats.wall_s = time.perf_counter() - start
    return stats


def _fmt_time(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


__all__ = ["BACKENDS", "DatasetFolder", "SweepStats", "pending_shards", "run_local", "run_ray", "run_sweep"]
