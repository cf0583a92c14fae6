"""Shared test set-up: JAX's persistent compilation cache in a folder CI keeps.

The folder is also exported as ``MJXFALL_CACHE_DIR``, so that subprocesses
and Ray workers started by the tests load the same compiled programs.
"""

import os
import pathlib

import jax

_CACHE = pathlib.Path(os.environ.get("MJXFALL_TEST_CACHE", pathlib.Path(__file__).parent.parent / ".cache" / "jax"))
_CACHE.mkdir(parents=True, exist_ok=True)
os.environ["MJXFALL_CACHE_DIR"] = str(_CACHE)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
