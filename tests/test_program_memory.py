"""Many distinct compiled programs in one process stay under a mapping limit (mjxfall.sim.program_memory).

The real limit (``vm.max_map_count``, 65,530) takes thousands of programs to
reach; the test gives ``release_if_crowded`` a limit a few hundred mappings
above the process's count, compiles 150 distinct programs (about 11 mappings
each on this CPU) with the guard before each, as the MJX passes call it,
and checks the count never passes the limit, the guard fired, and the
programs still give their results after a release.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxfall.sim import program_memory

pytestmark = pytest.mark.skipif(program_memory.map_count() is None, reason="no /proc/self/maps on this OS")

HEADROOM = 400  # mappings above the starting count: the limit of the test


def _program(x):
    return jnp.sin(x) * 2.0 + jnp.sum(x)


def test_many_programs_stay_under_the_limit_and_still_run():
    jax.clear_caches()
    limit = program_memory.map_count() + HEADROOM
    kernel = jax.jit(_program)
    released, peak = 0, 0
    for n in range(1, 151):  # 150 shapes: 150 programs, some 1,650 mappings without the guard
        released += program_memory.release_if_crowded(share=1.0, limit=limit)
        out = kernel(jnp.ones(n, jnp.float32)).block_until_ready()
        np.testing.assert_allclose(out, np.sin(1.0) * 2.0 + n, rtol=1e-6)
        peak = max(peak, program_memory.map_count())
    assert released >= 3
    assert peak <= limit + 20  # one program's mappings past the check, at most


def test_nothing_is_released_below_the_share():
    kernel = jax.jit(_program)
    kernel(jnp.ones(7, jnp.float32)).block_until_ready()
    cached = kernel._cache_size()
    assert not program_memory.release_if_crowded(share=0.5, limit=10 * program_memory.map_count())
    assert kernel._cache_size() == cached >= 1
    assert program_memory.release_if_crowded(share=0.5, limit=program_memory.map_count())
    assert kernel._cache_size() == 0


def test_the_limit_is_the_kernels():
    assert program_memory.map_limit() >= 1000
