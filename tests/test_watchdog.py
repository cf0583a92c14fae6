"""The stall watchdog (mjxfall.sweep.watchdog): idle processes stall, stages and CPU use are progress.

The end-to-end case (a sweep whose second shard blocks ends with the one-line
error and keeps the first shard) is ``test_sweep_cli.py::test_stuck_shard_ends_the_sweep_keeping_finished_shards``.
"""

from __future__ import annotations

import threading
import time

from mjxfall.sweep.watchdog import StallWatchdog


def _watch(timeout_s: float, **kwargs):
    stalls: list[str] = []
    dog = StallWatchdog(timeout_s, on_stall=stalls.append, poll_s=0.05, **kwargs)
    return dog, stalls


def test_an_idle_shard_stalls_within_the_timeout_with_its_stage_named():
    dog, stalls = _watch(0.4)
    with dog:
        dog.stage("compiling or loading its programs", shard="m0_s0_v0_c0")
        dog.shard_done("m0_s0_v0_c0")
        dog.stage("MJX validation (54 pushes)", shard="m0_s0_v0_c1")
        tick = time.monotonic()
        while not stalls and time.monotonic() - tick < 5.0:
            time.sleep(0.02)
    assert len(stalls) == 1
    waited = time.monotonic() - tick
    assert 0.35 <= waited < 1.5
    message = stalls[0]
    assert "\n" not in message
    assert message.startswith("shard m0_s0_v0_c1 stalled: no progress for")
    assert "waiting on MJX validation (54 pushes)" in message and "1 finished shard kept" in message


def test_stage_changes_are_progress():
    dog, stalls = _watch(0.3)
    with dog:
        for i in range(20):  # 1 s of stages every 0.05 s
            dog.stage(f"stage {i}", shard="s")
            time.sleep(0.05)
        assert not stalls
        time.sleep(1.0)
    assert len(stalls) == 1 and "waiting on stage 19" in stalls[0]


def test_a_busy_cpu_is_progress_without_any_stage():
    dog, stalls = _watch(0.3)
    stop = threading.Event()

    def spin():
        x = 0
        while not stop.is_set():
            x += 1

    with dog:
        worker = threading.Thread(target=spin)
        worker.start()
        time.sleep(1.2)
        stop.set()
        worker.join()
        assert not stalls, stalls
        time.sleep(0.8)
    assert len(stalls) == 1


def test_cpu_below_the_threshold_is_idle():
    clock = {"cpu": 0.0}

    def cpu_time():  # 1 % of a core: what a stalled process with a live progress bar used
        clock["cpu"] += 0.01 * 0.05
        return clock["cpu"]

    dog, stalls = _watch(0.3, cpu_time=cpu_time)
    with dog:
        time.sleep(1.0)
    assert len(stalls) == 1


def test_zero_timeout_turns_it_off():
    dog, stalls = _watch(0.0)
    with dog:
        time.sleep(0.3)
    assert not dog.enabled and dog._thread is None and not stalls
