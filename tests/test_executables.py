"""Executables kept whole on disk (mjxfall.sim.executables): keys by content, plain jit where there is no key,
and a new process that runs a stored program without tracing it, bit for bit.

The MJX passes through ``mjxfall sweep`` are covered in tests/test_report.py (a second process loads the
sweep's three executables and writes the same dataset).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import shutil
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxfall import _struct
from mjxfall.sim import executables

ROOT = pathlib.Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True, eq=False)  # compared by identity, as RobotModel is
class Gains:
    kp: np.ndarray
    name: str


def scaled(x, gains):
    return x * jnp.asarray(gains.kp, x.dtype)


SCALED = executables.Program(scaled, static_argnames=("gains",))


@_struct.dataclass
class Opaque:
    """A pytree that keeps its programs out of the store (as the Warp engine does)."""

    store_executables = False
    value: jax.Array


def test_keys_follow_content_not_identity():
    x = jnp.ones(3, jnp.float32)
    base = SCALED.key(x, gains=Gains(np.array([1.0, 2.0, 3.0]), "a"))
    assert SCALED.key(x, gains=Gains(np.array([1.0, 2.0, 3.0]), "a")) == base  # another object, same content
    assert SCALED.key(x, gains=Gains(np.array([1.0, 2.0, 3.5]), "a")) != base  # one number changed
    assert SCALED.key(x, gains=Gains(np.array([1.0, 2.0, 3.0]), "b")) != base
    assert SCALED.key(jnp.ones(4, jnp.float32), gains=Gains(np.array([1.0, 2.0, 3.0, 4.0]), "a")) != base
    assert SCALED.key(jnp.ones(3, jnp.float16), gains=Gains(np.array([1.0, 2.0, 3.0]), "a")) != base
    assert SCALED.key(jnp.zeros(3, jnp.float32), gains=Gains(np.array([1.0, 2.0, 3.0]), "a")) == base  # values: traced
    here, there = (pathlib.Path(folder) / "models" / "robot.xml" for folder in ("/work/a", "/tmp/clone"))
    assert SCALED.key(x, gains=Gains(np.ones(3), here)) == SCALED.key(x, gains=Gains(np.ones(3), there))  # moved
    assert SCALED.key(x, gains=Gains(np.ones(3), here)) != SCALED.key(x, gains=Gains(np.ones(3), here.with_name("b")))
    assert SCALED.key(np.zeros(3, np.float32), gains=Gains(np.array([1.0, 2.0, 3.0]), "a")) == base  # as jit: one trace
    committed = jax.device_put(jnp.ones(3, jnp.float32), jax.devices()[0])
    assert SCALED.key(committed, gains=Gains(np.array([1.0, 2.0, 3.0]), "a")) != base  # placed: jit keys its sharding


def test_what_cannot_be_keyed_runs_as_plain_jit(tmp_path):
    previous = executables.folder()
    executables.enable(tmp_path)
    try:
        with pytest.raises(executables.Unkeyable):
            SCALED.key(jnp.ones(3), gains=lambda: 1)  # a function from outside the package: its source is not keyed
        with pytest.raises(executables.Unkeyable):
            SCALED.key(Opaque(jnp.ones(3)), gains=Gains(np.ones(3), "a"))
        plain = executables.STATS["plain"]
        inside = jax.jit(lambda x: SCALED(x, gains=Gains(np.array([2.0, 2.0, 2.0]), "a")))(jnp.ones(3))
        np.testing.assert_array_equal(inside, [2.0, 2.0, 2.0])
        assert executables.STATS["plain"] == plain + 1  # traced arguments: the outer program compiles it
        with jax.disable_jit():
            np.testing.assert_array_equal(SCALED(jnp.ones(3), gains=Gains(np.array([3.0, 3.0, 3.0]), "a")), [3.0] * 3)
        assert executables.STATS["plain"] == plain + 2  # eager, as jax.jit is under disable_jit
        assert list(tmp_path.iterdir()) == []
    finally:
        executables.enable(previous)


def test_the_key_follows_the_source_of_the_layers_a_pass_is_made_of(tmp_path):
    """An edit to kernels, robot, sim or a shared helper is a new key; one to the sweep, store, report or CLI
    (which a pass cannot import: tests/test_layers.py) keeps every key."""
    package = tmp_path / "mjxfall"
    shutil.copytree(ROOT / "mjxfall", package, ignore=shutil.ignore_patterns("__pycache__"))
    base = executables.source_digest(package)
    assert base == executables.source_digest(ROOT / "mjxfall")
    for edited, same in (("sweep/runner.py", True), ("report/build.py", True), ("cli.py", True), ("store.py", True),
                         ("sim/pass2.py", False), ("kernels/planner.py", False), ("robot/model.py", False),
                         ("_struct.py", False)):
        path = package / edited
        original = path.read_bytes()
        path.write_bytes(original + b"\n# an edit\n")
        assert (executables.source_digest(package) == base) is same, edited
        path.write_bytes(original)
    (package / "sim" / "new_stage.py").write_text("X = 1\n")
    assert executables.source_digest(package) != base  # a new module of a traced layer


def called_back(x):
    jax.debug.callback(lambda v: None, x)  # a host callback: its executable cannot be serialised
    return x * 2.0


CALLED_BACK = executables.Program(called_back)


def test_an_executable_that_cannot_be_kept_runs_and_later_calls_are_plain_jit(tmp_path):
    """It is compiled once and not kept; the store remembers, so a later call with its key (another process, or
    after a release) is a plain jit call, which the compilation cache serves, not a fresh compile."""
    previous = executables.folder()
    executables.enable(tmp_path)
    try:
        before = dict(executables.STATS)
        np.testing.assert_array_equal(CALLED_BACK(jnp.ones(3)), [2.0] * 3)
        assert executables.STATS["not kept"] == before["not kept"] + 1
        assert [p.suffix for p in tmp_path.iterdir()] == [executables.NOT_KEPT_SUFFIX]
        CALLED_BACK.release()
        np.testing.assert_array_equal(CALLED_BACK(jnp.ones(3) + 1.0), [4.0] * 3)
        assert executables.STATS["not kept"] == before["not kept"] + 1
        assert executables.STATS["plain"] == before["plain"] + 1
        assert executables.STATS["compiled"] == before["compiled"]
    finally:
        executables.enable(previous)


def test_the_store_keeps_its_size_bound(tmp_path):
    for i, size in enumerate([300, 300, 300]):
        path = tmp_path / f"{i}{executables.SUFFIX}"
        path.write_bytes(b"x" * size)
        os.utime(path, (1000 + i, 1000 + i))
    executables.prune(tmp_path, 650)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"1{executables.SUFFIX}", f"2{executables.SUFFIX}"]


SCRIPT = textwrap.dedent("""
    import hashlib, json, sys
    import jax, jax.numpy as jnp, numpy as np
    jax.config.update("jax_compilation_cache_dir", sys.argv[2])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    from mjxfall.sim import executables

    traces = []

    def solve(a, b):
        traces.append(1)
        spd = a @ jnp.swapaxes(a, -1, -2) + 3.0 * jnp.eye(a.shape[-1])   # LAPACK potrf on a CPU
        chol = jnp.linalg.cholesky(spd)
        return jnp.tanh(chol).sum(-1) + jnp.cos(b) * jnp.sin(b), jnp.max(chol, axis=(1, 2)) > 1.0

    program = executables.Program(solve)
    executables.enable(sys.argv[1])
    jnp.ones(3).block_until_ready()  # the process has used the compilation cache before the program's compile
    a = jnp.asarray(np.random.default_rng(0).normal(size=(16, 5, 5)), jnp.float32)
    out = program(a, jnp.linspace(0.0, 1.0, 5))
    print(json.dumps({"traces": len(traces), "stats": executables.STATS,
                      "digest": hashlib.sha256(b"".join(np.asarray(o).tobytes() for o in out)).hexdigest()}))
""")


def run_script(store: pathlib.Path, cache: pathlib.Path) -> dict:
    import json

    done = subprocess.run([sys.executable, "-c", SCRIPT, str(store), str(cache)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_new_process_runs_the_stored_program_without_tracing_it(tmp_path):
    """Two failure modes of loaded executables are pinned here: jaxlib's LAPACK kernels are loaded by lowering
    (a process that only loads a Cholesky program crashes without ``_prepare_runtime``), and an executable that
    came from the persistent compilation cache serialises without its functions (``_fresh_compile``): the first
    process below meets the program in a persistent cache that already holds it."""
    store, cache = tmp_path / "store", tmp_path / "cache"
    cold = run_script(tmp_path / "warm-up", cache)  # fills the persistent cache with the program
    first = run_script(store, cache)
    second = run_script(store, cache)
    assert (cold["traces"], first["traces"], second["traces"]) == (1, 1, 0)
    assert first["stats"]["compiled"] == 1 and second["stats"]["loaded"] == 1
    assert second["digest"] == first["digest"] == cold["digest"]
    assert len(list(store.glob(f"*{executables.SUFFIX}"))) == 1
