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

from typing import Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "batch"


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
      The same pytree on the devices; unchanged placement on a single device.

    Raises:
      ValueError: B is not a multiple of the device count.
    """
    devices = local_devices() if devices is None else list(devices)
    if len(devices) == 1:
        return jax.device_put(tree, devices[0])
    sizes = {np.shape(leaf)[0] for leaf in jax.tree_util.tree_leaves(tree)}
    for size in sizes:
        if size % len(devices):
            raise ValueError(f"chunk size: {size} is not a multiple of the {len(devices)} devices")
    return jax.device_put(tree, batch_sharding(devices))


__all__ = ["batch_sharding", "chunk_multiple", "local_devices", "shard_batch"]
