"""Shared test set-up: JAX's persistent compilation cache, and compiled programs released per module.

The cache lives in ``.cache/jax`` of the checkout (``MJXFALL_TEST_CACHE``
moves it) and is exported as ``MJXFALL_CACHE_DIR``, so that subprocesses and
Ray workers started by the tests, and later modules compiling the same
programs, find them there.
"""

import gc
import os
import pathlib

import jax
import pytest

_CACHE = pathlib.Path(os.environ.get("MJXFALL_TEST_CACHE", pathlib.Path(__file__).parent.parent / ".cache" / "jax"))
_CACHE.mkdir(parents=True, exist_ok=True)
os.environ["MJXFALL_CACHE_DIR"] = str(_CACHE)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Drop every in-memory compiled program when a test module finishes.

    Each XLA:CPU executable keeps its own memory mappings for as long as
    JAX's caches hold it; over the whole suite in one process they pass the
    kernel's ``vm.max_map_count`` (65530 by default), and XLA then aborts or
    segfaults in the next compile or cache write. Modules share compiled
    programs through the persistent cache, not through memory.
    """
    yield
    jax.clear_caches()
    gc.collect()
