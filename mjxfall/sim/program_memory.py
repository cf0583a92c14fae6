"""Compiled programs that cannot crash a long process: XLA:CPU's memory mappings kept under the kernel's limit.

Every compiled XLA:CPU program keeps memory mappings of its own for as long
as JAX's caches hold it (about 11 for a small program: ``/proc/self/maps``
grew from 509 to 1,381 lines over 80 of them on this project's CPU). The
kernel allows a process ``vm.max_map_count`` mappings (65,530 by default);
past that ``mmap`` fails, and XLA aborts or segfaults in its next compile or
persistent-cache write. A long-lived process that compiles many distinct
programs (a notebook over many batch shapes, a long test session, a service
planning for many robots) dies of it.

:func:`release_if_crowded` counts the process's mappings and, past
``share`` of the limit, drops JAX's in-memory compiled programs
(``jax.clear_caches()``, the executables of ``mjxfall.sim.executables``
and a garbage collection; the 80 programs above then hold none): later
calls trace again and load their programs from the persistent compilation
cache or the executables store, or compile them. The MJX passes
(``rollout.pass1``, ``pass2.pass2``) and every sweep shard call it before
they compile; where ``/proc`` is missing (not Linux) it does nothing.
"""

from __future__ import annotations

import gc
import pathlib
from typing import Optional

import jax

from mjxfall.sim import executables

#: Share of ``vm.max_map_count`` past which compiled programs are released.
DEFAULT_SHARE = 0.5
#: The kernel's default limit, used where /proc/sys/vm/max_map_count cannot be read.
DEFAULT_MAP_LIMIT = 65530

_MAPS = pathlib.Path("/proc/self/maps")
_LIMIT = pathlib.Path("/proc/sys/vm/max_map_count")


def map_count() -> Optional[int]:
    """Memory mappings of this process (lines of ``/proc/self/maps``), None where there is no /proc."""
    try:
        with _MAPS.open("rb") as maps:
            return sum(1 for _ in maps)
    except OSError:
        return None


def map_limit() -> int:
    """The kernel's ``vm.max_map_count`` (its default where it cannot be read)."""
    try:
        return int(_LIMIT.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return DEFAULT_MAP_LIMIT


def release_if_crowded(share: float = DEFAULT_SHARE, limit: Optional[int] = None) -> bool:
    """Drop JAX's in-memory compiled programs if this process holds more than ``share`` of its mapping limit.

    Args:
      share: the share of ``limit`` that triggers the release, in (0, 1].
      limit: mappings allowed (default the kernel's ``vm.max_map_count``).

    Returns:
      True if the programs were released (the next call of any jitted
      function traces and loads or compiles again), False if not needed or
      the mappings cannot be counted.
    """
    count = map_count()
    if count is None or count <= share * (map_limit() if limit is None else limit):
        return False
    jax.clear_caches()
    executables.release_all()
    gc.collect()
    return True
