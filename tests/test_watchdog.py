"""The stall watchdog (mjxfall.sweep.watchdog): idle processes stall, stages and CPU use are progress.

The CPU clock each test gives the watchdog is the real CPU clock of one thread of the test's own
(``_thread_clock``), not the whole process's: in a test worker XLA's thread pools may still be finishing an
earlier module's work, which would read as progress and keep an idle test from stalling.

The end-to-end case (a sweep whose second shard blocks ends with the one-line
error and keeps the first shard) is ``test_sweep_cli.py::test_stuck_shard_ends_the_sweep_keeping_finished_shards``.
"""

from __future__ import annotations

import contextlib
import threading
import time

from mjxfall.sweep.watchdog import StallWatchdog


@contextlib.contextmanager
def _thread_clock(busy: threading.Event):
    """Yields the CPU clock (s) of a thread that spins while ``busy`` is set and sleeps otherwise."""
    done = threading.Event()

    def run():
        x = 0
        while not done.is_set():
            if busy.is_set():
                x += 1
            else:
                done.wait(0.01)

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    clock = time.pthread_getcpuclockid(worker.ident)
    try:
        yield lambda: time.clock_gettime(clock)
    finally:
        done.set()
        worker.join()


def _watch(timeout_s: float, cpu_time):
    stalls: list[str] = []
    dog = StallWatchdog(timeout_s, on_stall=stalls.append, poll_s=0.05, cpu_time=cpu_time)
    return dog, stalls


def _wait_for(stalls: list, limit_s: float = 10.0) -> float:
    """Seconds until the first stall (at most ``limit_s``)."""
    tick = time.monotonic()
    while not stalls and time.monotonic() - tick < limit_s:
        time.sleep(0.02)
    return time.monotonic() - tick


def test_an_idle_shard_stalls_within_the_timeout_with_its_stage_named():
    with _thread_clock(threading.Event()) as cpu_time:
        dog, stalls = _watch(0.4, cpu_time)
        with dog:
            dog.stage("compiling or loading its programs", shard="m0_s0_v0_c0")
            dog.shard_done("m0_s0_v0_c0")
            dog.stage("MJX validation (54 pushes)", shard="m0_s0_v0_c1")
            waited = _wait_for(stalls)
    assert len(stalls) == 1
    assert 0.35 <= waited < 3.0  # the upper bound leaves room for a loaded machine
    message = stalls[0]
    assert "\n" not in message
    assert message.startswith("shard m0_s0_v0_c1 stalled: no progress for")
    assert "waiting on MJX validation (54 pushes)" in message and "1 finished shard kept" in message


def test_stage_changes_are_progress():
    with _thread_clock(threading.Event()) as cpu_time:
        dog, stalls = _watch(0.3, cpu_time)
        with dog:
            for i in range(20):  # 1 s of stages every 0.05 s
                dog.stage(f"stage {i}", shard="s")
                time.sleep(0.05)
            assert not stalls
            _wait_for(stalls)
    assert len(stalls) == 1 and "waiting on stage 19" in stalls[0]


def test_a_busy_cpu_is_progress_without_any_stage():
    busy = threading.Event()
    busy.set()
    with _thread_clock(busy) as cpu_time:
        dog, stalls = _watch(0.3, cpu_time)
        with dog:
            time.sleep(1.2)  # four timeouts of spinning
            assert not stalls, stalls
            busy.clear()
            waited = _wait_for(stalls)
    assert len(stalls) == 1
    assert 0.25 <= waited < 3.0


def test_cpu_below_the_threshold_is_idle():
    clock = {"cpu": 0.0}

    def cpu_time():  # 1 % of a core: what a stalled process with a live progress bar used
        clock["cpu"] += 0.01 * 0.05
        return clock["cpu"]

    dog, stalls = _watch(0.3, cpu_time)
    with dog:
        _wait_for(stalls)
    assert len(stalls) == 1


def test_zero_timeout_turns_it_off():
    dog, stalls = _watch(0.0, time.process_time)
    with dog:
        time.sleep(0.3)
    assert not dog.enabled and dog._thread is None and not stalls
