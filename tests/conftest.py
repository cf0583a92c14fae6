"""Shared test set-up: JAX's persistent compilation cache in a folder CI keeps.

The folder is also exported as ``MJXFALL_CACHE_DIR``, so that subprocesses
and Ray workers started by the tests use the same compiled programs.

The suite's own process reads the cache but writes nothing to it (the
minimum compile time for a write is set out of reach): late in this
long-lived process, XLA:CPU aborts (SIGABRT inside
``executable.serialize()``) while writing some MJX programs' entries, though
the same writes succeed in a fresh process. Entries come from those fresh
processes: ``make demo`` (its sweep has tests/test_validate.py's shapes) and
the subprocesses the tests start.
"""

import os
import pathlib

import jax

_CACHE = pathlib.Path(os.environ.get("MJXFALL_TEST_CACHE", pathlib.Path(__file__).parent.parent / ".cache" / "jax"))
_CACHE.mkdir(parents=True, exist_ok=True)
os.environ["MJXFALL_CACHE_DIR"] = str(_CACHE)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1e9)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
