"""Device placement of one chunk: the batch axis split over every local device (DESIGN 8).

A sweep chunk is a pytree of arrays with a leading batch axis. On one device
nothing changes. On several (GPUs, or CPU host devices under
``XLA_FLAGS=--xla_force_host_platform_device_count=N``), the leading axis is
sharded with a ``NamedSharding`` over a 1-D mesh of all local devices, so a
jitted, vmapped kernel runs each slice on its own device with no code change:
XLA partitions the batch axis because every environment is independent.

The chunk size must be a multiple of the device count (:func:`chunk_multiple`);
the sweep pads its last chunk to the full size anyway, to keep one compiled
program.
"""

from __future__ import annotations

import os
import pathlib
from typing import Callable, Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "batch"
#: Share of a device's memory a chunk may plan to use; XLA needs headroom.
MEMORY_FRACTION = 0.5
#: Environment variable that moves the persistent compilation cache.
CACHE_ENV = "MJXFALL_CACHE_DIR"


def local_devices(count: Optional[int] = None) -> list:
    """The first ``count`` local devices of the default backend (all if None)."""
    devices = jax.local_devices()
    if count is None:
        return devices
    if not 1 <= count <= len(devices):
        raise ValueError(f"devices: asked for {count}, this host has {len(devices)} ({devices[0].platform})")
    return devices[:count]


def chunk_multiple(devices: Optional[Sequence] = None) -> int:
    """The number a chunk's batch size must be a multiple of: the device count."""
    return len(local_devices() if devices is None else devices)


#: On one CPU device, a chunk's rollouts run through this share of its size in environments (``rollout_slots``).
CPU_SLOT_SHARE = 0.25
#: Chunks smaller than this run side by side whatever the device.
MIN_REFILL_BATCH = 64


def rollout_slots(batch: int, devices: Optional[Sequence] = None) -> int:
    """``RolloutConfig.slots`` for a chunk of ``batch`` pushes on ``devices`` (default: all local devices).

    A CPU's cost is proportional to the environments it steps, so on one CPU
    device a chunk of at least ``MIN_REFILL_BATCH`` pushes runs through a
    quarter as many environments, each taking the next push once its own is
    finished (``mjxfall.sim.segments.run_refill``): on the paper grid that
    steps 59 % (pass 1) and 40 % (pass 2) of the environment-steps of a batch
    side by side. An accelerator steps a batch below its saturation in the
    same time as fewer environments, so there (and over several devices,
    whose shards would exchange pushes) the batch runs side by side: 0.
    """
    devices = local_devices() if devices is None else list(devices)
    if len(devices) != 1 or devices[0].platform != "cpu" or batch < MIN_REFILL_BATCH:
        return 0
    return max(1, int(round(batch * CPU_SLOT_SHARE)))


def batch_sharding(devices: Sequence) -> NamedSharding:
    """Leading axis split over ``devices``, every other axis replicated."""
    mesh = Mesh(np.asarray(devices), (BATCH_AXIS,))
    return NamedSharding(mesh, PartitionSpec(BATCH_AXIS))


def shard_batch(tree, devices: Optional[Sequence] = None):
    """Place every array leaf of ``tree`` with its leading axis split over ``devices``.

    Args:
      tree: pytree of arrays, each with the same leading batch size B.
      devices: the devices (default: all local devices).

    Returns:
      The same pytree on the devices; on a single device the tree itself,
      untouched (an explicit placement would put a sharding annotation into
      the compiled program and miss persistent-cache entries compiled from
      plain arrays).

    Raises:
      ValueError: B is not a multiple of the device count.
    """
    devices = local_devices() if devices is None else list(devices)
    if len(devices) == 1:
        return tree
    sizes = {np.shape(leaf)[0] for leaf in jax.tree_util.tree_leaves(tree)}
    for size in sizes:
        if size % len(devices):
            raise ValueError(f"chunk size: {size} is not a multiple of the {len(devices)} devices")
    return jax.device_put(tree, batch_sharding(devices))


def device_memory_bytes(device=None) -> int:
    """Memory one device offers a chunk, bytes.

    An accelerator's ``bytes_limit`` from ``memory_stats()``; on the CPU
    (which has no such stats) the host's physical memory divided among the
    local CPU devices.
    """
    device = jax.local_devices()[0] if device is None else device
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if stats and stats.get("bytes_limit"):
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    return int(physical // max(1, len(jax.local_devices())))


def bytes_per_env(make_compiled: Callable[[int], object], probe_batch: int = 8) -> float:
    """Device memory one environment of a jitted, vmapped kernel needs, bytes.

    Compiles the kernel at ``probe_batch`` and at twice that (no run) and
    takes the slope of XLA's own memory analysis (arguments, outputs and
    temporaries), so what does not scale with the batch (the model) is left
    out.

    Args:
      make_compiled: batch size -> ``jax.jit(f).lower(...).compile()``.
      probe_batch: the smaller probe size.
    """

    def total(batch):
        m = make_compiled(batch).memory_analysis()
        return m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes

    small, large = total(probe_batch), total(2 * probe_batch)
    return max(float(large - small) / probe_batch, 1.0)


def auto_chunk_size(per_env_bytes: float, devices: Optional[Sequence] = None, max_chunk: int = 1 << 20,
                    fraction: float = MEMORY_FRACTION) -> int:
    """The largest chunk that fits every device: a power of two times the device count.

    Args:
      per_env_bytes: from :func:`bytes_per_env`.
      devices: the devices the chunk is split over (default all local).
      max_chunk: upper bound, environments.
      fraction: share of each device's free memory to use.

    Returns:
      Chunk size in environments, at least the device count.
    """
    devices = local_devices() if devices is None else list(devices)
    per_device = min(device_memory_bytes(d) for d in devices) * fraction / per_env_bytes
    per_device = max(1, min(int(per_device), max(1, max_chunk // len(devices))))
    return (1 << (per_device.bit_length() - 1)) * len(devices)


def cache_home() -> pathlib.Path:
    """``$XDG_CACHE_HOME/mjxfall``, else ``~/.cache/mjxfall``: the folder of mjxfall's caches."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "mjxfall"


def default_cache_dir() -> Optional[pathlib.Path]:
    """``$MJXFALL_CACHE_DIR`` (the empty string: no cache, None), else ``cache_home() / "jax"``."""
    if CACHE_ENV in os.environ:
        return pathlib.Path(os.environ[CACHE_ENV]) if os.environ[CACHE_ENV] else None
    return cache_home() / "jax"


def enable_compilation_cache(path: Optional[os.PathLike] = None) -> Optional[pathlib.Path]:
    """Turn on JAX's persistent compilation cache (every program, however fast it compiled).

    A second sweep of the same shapes then loads its programs instead of
    compiling them: seconds instead of minutes for the MJX passes. A cache
    folder already configured (``JAX_COMPILATION_CACHE_DIR``, or by the
    tests) is kept. Returns the folder, or None where ``$MJXFALL_CACHE_DIR``
    is the empty string (cache off).
    """
    configured = jax.config.jax_compilation_cache_dir
    if configured and path is None:
        return pathlib.Path(configured)
    target = pathlib.Path(path) if path is not None else default_cache_dir()
    if target is None:
        return None
    target.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(target))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return target


COMPILE_LOG_ENV = "MJXFALL_COMPILE_LOG"
"""A file path: every trace, lowering, XLA compile and cache load of the process appended to it, a line each."""

_COMPILE_STAGES = {"jaxpr_trace_duration": "trace", "jaxpr_to_mlir_module_duration": "lower",
                   "backend_compile_duration": "compile", "cache_retrieval_time_sec": "cache load",
                   "compile_time_saved_sec": "compile saved by the cache"}
_COMPILE_LOGS: set = set()


def log_compiles(path: os.PathLike, label: Callable[[], str] = lambda: "") -> None:
    """Append one tab-separated line per trace, lowering, XLA compile and cache load to ``path``:
    ``label()`` (what the process is doing: a test's id, ``sweep``), seconds, the stage, the function's name.

    This is how a start-up's seconds are found by program (``jax.monitoring``'s events); a process that
    calls it twice for one path logs once.
    """
    import jax.monitoring

    key = str(path)
    if key in _COMPILE_LOGS:
        return
    _COMPILE_LOGS.add(key)

    def write(event: str, seconds: float, **kwargs) -> None:
        stage = _COMPILE_STAGES.get(event.rsplit("/", 1)[-1])
        if stage:
            with open(key, "a") as log:
                log.write(f"{label()}\t{seconds:.3f}\t{stage}\t{kwargs.get('fun_name', '')}\n")

    jax.monitoring.register_event_duration_secs_listener(write)


def log_compiles_from_env(label: Callable[[], str] = lambda: "") -> Optional[str]:
    """:func:`log_compiles` to ``$MJXFALL_COMPILE_LOG`` where it is set; returns the path or None."""
    path = os.environ.get(COMPILE_LOG_ENV)
    if path:
        log_compiles(path, label)
    return path or None


__all__ = [
    "COMPILE_LOG_ENV",
    "auto_chunk_size",
    "batch_sharding",
    "bytes_per_env",
    "cache_home",
    "chunk_multiple",
    "default_cache_dir",
    "device_memory_bytes",
    "enable_compilation_cache",
    "local_devices",
    "log_compiles",
    "log_compiles_from_env",
    "shard_batch",
]
