"""A stall watchdog for the shards a sweep runs in this process.

A compiled MJX pass is one call into XLA that Python cannot interrupt, so a
shard that deadlocks inside it (see ``benchmarks/lapack_pool_deadlock.py``)
would leave the sweep waiting forever with a progress bar that looks fine.
:class:`StallWatchdog` runs in a daemon thread beside the shards and ends the
process with a one-line error once nothing has moved for ``timeout_s``:

* progress is a new stage reported by the runner (:meth:`StallWatchdog.stage`:
  a shard starting, pass 1, the oracle, writing), or this process using the
  CPU: at least ``MIN_CPU_FRACTION`` of one core between two polls. Compiling
  and simulating keep the CPU busy, so the timeout need not cover the
  compile time; a deadlocked XLA runtime sits at 0 % (every thread on a futex).
* a stall prints ``error: shard ... stalled ...`` naming the shard, the stage
  it was waiting on and the finished shards kept (each shard's file is written
  atomically, so they are whole), and exits with :data:`EXIT_STALLED` at once:
  the stuck thread cannot be joined.

A GPU run keeps a host thread busy driving the device's loops; one compiled
call that waits on the device longer than the timeout with the host idle
would read as a stall, which is why the timeout is minutes, not seconds.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import Callable, Optional

DEFAULT_STALL_TIMEOUT_S = 300.0
"""Seconds without a stage change or CPU use before a sweep is declared stalled (``--stall-timeout``)."""

MIN_CPU_FRACTION = 0.05
"""Share of one core this process must use between polls to count as working. A stalled process with a
live progress bar measured about 0.01."""

EXIT_STALLED = 3
"""Exit status of a sweep ended by the watchdog."""


def exit_stalled(message: str) -> None:
    """Default stall action: the one-line error on stderr, then end the process (finished shards are on disk)."""
    sys.stderr.write(f"\nerror: {message}\n")
    sys.stderr.flush()
    os._exit(EXIT_STALLED)


class StallWatchdog:
    """Watches one process's sweep for stalls; use as a context manager around the shard loop.

    Args:
      timeout_s: seconds without progress before ``on_stall`` runs; 0 or
        less disables the watchdog.
      on_stall: called once, from the watchdog thread, with the message
        (default :func:`exit_stalled`).
      poll_s: seconds between checks.
      cpu_time: the process's CPU seconds so far (default
        ``time.process_time``, all threads).
    """

    def __init__(self, timeout_s: float = DEFAULT_STALL_TIMEOUT_S, *,
                 on_stall: Callable[[str], None] = exit_stalled, poll_s: float = 1.0,
                 cpu_time: Callable[[], float] = time.process_time):
        self.timeout_s = float(timeout_s)
        self.on_stall = on_stall
        self.poll_s = float(poll_s)
        self.cpu_time = cpu_time
        self.shard = ""
        self.waiting_on = "starting"
        self.finished: list[str] = []
        self.kept_in = ""
        self.stalled: Optional[str] = None
        self._lock = threading.Lock()
        self._version = 0
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None

    @property
    def enabled(self) -> bool:
        return self.timeout_s > 0

    def stage(self, waiting_on: str, shard: Optional[str] = None) -> None:
        """Report progress: the shard now running (when given) and what it waits on next."""
        with self._lock:
            if shard is not None:
                self.shard = shard
            self.waiting_on = waiting_on
            self._version += 1

    def shard_done(self, shard: str) -> None:
        """Report a finished (written) shard."""
        with self._lock:
            self.finished.append(shard)
            self.waiting_on = "the next shard"
            self._version += 1

    def message(self, idle_s: float) -> str:
        kept = f"{len(self.finished)} finished shard{'s' if len(self.finished) != 1 else ''} kept"
        where = f" in {self.kept_in}" if self.kept_in else ""
        return (f"shard {self.shard or '?'} stalled: no progress for {idle_s:.0f} s (CPU idle) while waiting on "
                f"{self.waiting_on}; {kept}{where}; rerun the same command to resume, --stall-timeout to change "
                f"the limit")

    def __enter__(self) -> "StallWatchdog":
        if self.enabled:
            self._thread = threading.Thread(target=self._watch, name="mjxfall-stall-watchdog", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.poll_s * 2 + 1.0)

    def _watch(self) -> None:
        last_cpu = self.cpu_time()
        last_wall = time.monotonic()
        last_progress = last_wall
        with self._lock:
            seen = self._version
        while not self._stop.wait(self.poll_s):
            now, cpu = time.monotonic(), self.cpu_time()
            with self._lock:
                version = self._version
            busy = (cpu - last_cpu) >= MIN_CPU_FRACTION * (now - last_wall)
            if busy or version != seen:
                last_progress = now
            seen, last_cpu, last_wall = version, cpu, now
            idle = now - last_progress
            if idle >= self.timeout_s:
                with self._lock:
                    self.stalled = self.message(idle)
                self.on_stall(self.stalled)
                return


__all__ = ["DEFAULT_STALL_TIMEOUT_S", "EXIT_STALLED", "MIN_CPU_FRACTION", "StallWatchdog", "exit_stalled"]
