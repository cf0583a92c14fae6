"""The deadlock-free vmap rule for batched LAPACK calls (mjxfall.sim.lapack_guard).

References: the same primitives called on the natively batched array (one
jaxlib LAPACK call over the whole batch, which never goes through a vmap
rule), compared bit for bit; and, in a process held to two cores, the loop
of ``benchmarks/lapack_pool_deadlock.py`` that hangs XLA:CPU without the
guard (four independent vmapped Cholesky factorisations of 64 32x32 matrices
per iteration; measured on the 2-core machine: deadlocked every time in 5
runs without the guard, 2000 iterations in 5.7 s with it).
"""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxfall.sim import lapack_guard

B, N = 64, 32


@pytest.fixture(autouse=True)
def _fresh_traces():
    """jnp.linalg's functions are jitted, and JAX keeps their batched traces: each test traces anew."""
    jax.clear_caches()
    yield
    jax.clear_caches()


@pytest.fixture
def guard_on(monkeypatch):
    monkeypatch.setattr(lapack_guard, "needed", lambda: True)


def _spd(batch: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(batch, n, n)).astype(np.float32)
    return a @ np.swapaxes(a, 1, 2) + n * np.eye(n, dtype=np.float32)


#: name: (the per-matrix function of (matrix (n, n), vector (n,)), whether it solves for the vector, the FLOP
#: jaxlib counts for its costliest LAPACK call on one n x n matrix)
CASES = {
    "cholesky": (lambda m, v: jnp.linalg.cholesky(m), False, N ** 3 // 3),
    "cho_solve": (lambda m, v: jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(m), True), v), True, N ** 3 // 3),
    "solve (LU)": (lambda m, v: jnp.linalg.solve(m, v), True, N ** 3),
    "eigvalsh": (lambda m, v: jnp.linalg.eigvalsh(m), False, 10 * N ** 3),
}


@pytest.mark.parametrize("name", list(CASES))
def test_chunked_batch_gives_the_bits_of_one_batched_call(name, guard_on):
    fn, solves, _ = CASES[name]
    m = jnp.asarray(_spd(B, N))
    v = jnp.asarray(np.random.default_rng(4).normal(size=(B, N)).astype(np.float32))
    chunked = jax.jit(jax.vmap(fn))(m, v)
    # One LAPACK call over the natively batched array (no vmap rule involved); vectors as (n, 1) columns.
    whole = jax.jit(lambda m, v: fn(m, v[..., None])[..., 0] if solves else fn(m, v))(m, v)
    np.testing.assert_array_equal(np.asarray(chunked), np.asarray(whole))
    text = str(jax.make_jaxpr(jax.vmap(fn))(m, v))
    assert "scan" in text or "while" in text, "the guard did not chunk the batch"


@pytest.mark.parametrize("name", list(CASES))
def test_small_batches_and_an_unneeded_guard_leave_the_call_alone(name, monkeypatch):
    fn, _, flop = CASES[name]
    m, v = jnp.asarray(_spd(B, N)), jnp.zeros((B, N), jnp.float32)
    monkeypatch.setattr(lapack_guard, "needed", lambda: False)
    assert "scan" not in str(jax.make_jaxpr(jax.vmap(fn))(m, v))
    monkeypatch.setattr(lapack_guard, "needed", lambda: True)
    small = lapack_guard.chunk_size(flop)
    assert 1 <= small < B
    assert "scan" not in str(jax.make_jaxpr(jax.vmap(fn))(m[:small], v[:small]))


def test_chunk_size_keeps_the_work_below_jaxlibs_split():
    for flop in (1, 5208, 10922, 199_999, 200_000, 10 ** 7):
        c = lapack_guard.chunk_size(flop)
        assert c >= 1
        assert c == 1 or c * flop < lapack_guard.LAPACK_INLINE_FLOP
        assert (c + 1) * flop >= lapack_guard.LAPACK_INLINE_FLOP


CHILD = r"""
import os, sys
cpus = sorted(os.sched_getaffinity(0))[:2]
os.sched_setaffinity(0, cpus)  # a 2-thread XLA:CPU pool, as on the 2-core CI machine
import jax, jax.numpy as jnp
import mjxfall.sim  # installs the guard
from mjxfall.sim import lapack_guard
assert lapack_guard.needed()
chol = jax.vmap(jnp.linalg.cholesky)
def body(i, c):
    a, b = c
    return (a + 1e-9 * (chol(a) + chol(3.0 * a)), b + 1e-9 * (chol(b) + chol(3.0 * b)))
a0 = jnp.broadcast_to(jnp.eye(32) * 32 + jnp.ones((32, 32)), (64, 32, 32))
out = jax.jit(lambda a, b: jax.lax.fori_loop(0, 300, body, (a, b)))(a0, 2.0 * a0)
jax.block_until_ready(out)
print("done", len(cpus))
"""


def test_guarded_loop_completes_on_a_two_thread_pool():
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop(lapack_guard.ENV, None)
    proc = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=180, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().startswith("done")
