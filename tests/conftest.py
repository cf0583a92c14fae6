"""Shared test set-up: XLA:CPU's compile flags, JAX's persistent compilation cache, the executables store, and
compiled programs released per module.

The cache lives outside the checkout, in ``$XDG_CACHE_HOME/mjxfall/jax-tests``
(else ``~/.cache/mjxfall/jax-tests``; ``MJXFALL_TEST_CACHE`` moves it), so that
a later run of the suite on the same machine, from this checkout or a fresh
clone, loads the programs an earlier run compiled; its entries are keyed by
the program, the XLA flags and the JAX version, so a changed program only
misses. It is exported as ``MJXFALL_CACHE_DIR``, so that subprocesses and Ray
workers started by the tests, and later modules compiling the same programs,
find them there. Every program is kept, however fast it compiled: the suite
compiles thousands of small programs (eager operations on arrays among them)
in well under a second each, and loading them is faster still (a warm suite
took 408 s with them, 467 s with only the programs that compiled in over a
second). At the start of a run the folder is cut to ``CACHE_LIMIT_BYTES``,
the least recently written entries first.

Its ``executables`` folder keeps the MJX passes' executables whole
(``mjxfall.sim.executables``, as ``mjxfall sweep`` does): a module that runs
pass 1, the planner batch or pass 2 with a robot and shapes another module
(or an earlier run) used loads the program without tracing or lowering it,
where the compilation cache alone would trace and lower it first.
"""

import gc
import os
import pathlib

#: XLA:CPU compile options for the suite: XLA's older loop emitters instead of its fusion emitters.
#: Almost all of the suite's time is compiling MJX programs that then run for well under a second,
#: and the older emitters compile them in about half the time. ``MJXFALL_TEST_XLA_FLAGS=""`` runs the
#: suite with XLA's defaults. Set before JAX starts its backend, which reads ``XLA_FLAGS`` once.
_TEST_XLA_FLAGS = os.environ.get("MJXFALL_TEST_XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")
_user_flags = os.environ.get("XLA_FLAGS", "")
os.environ["XLA_FLAGS"] = " ".join(
    [_user_flags] + [flag for flag in _TEST_XLA_FLAGS.split() if flag.split("=")[0] not in _user_flags]).strip()

import jax  # noqa: E402 (after XLA_FLAGS)
import pytest

#: The test cache's size bound, bytes (a whole suite's programs take about 62 MB).
CACHE_LIMIT_BYTES = 2 * 1024**3


def _test_cache_dir() -> pathlib.Path:
    """``$MJXFALL_TEST_CACHE``, else ``$XDG_CACHE_HOME/mjxfall/jax-tests``, else ``~/.cache/mjxfall/jax-tests``."""
    from mjxfall.sweep.devices import cache_home

    if os.environ.get("MJXFALL_TEST_CACHE"):
        return pathlib.Path(os.environ["MJXFALL_TEST_CACHE"])
    return cache_home() / "jax-tests"


def prune_cache(folder: pathlib.Path, limit: int) -> None:
    """Delete the oldest files (by modification time) until the folder holds at most ``limit`` bytes."""
    from mjxfall.sim import executables

    executables.prune(folder, limit, pattern="*")


_CACHE = _test_cache_dir()
_CACHE.mkdir(parents=True, exist_ok=True)
if "PYTEST_XDIST_WORKER" not in os.environ:  # once per run, before any worker reads the folder
    prune_cache(_CACHE, CACHE_LIMIT_BYTES)
os.environ["MJXFALL_CACHE_DIR"] = str(_CACHE)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
# JAX's default also points XLA's own caches (GPU autotuning) into the cache folder, and that path then enters
# every entry's key: a copied or moved folder would miss every entry. The suite runs on the CPU, where those caches
# hold nothing.
jax.config.update("jax_persistent_cache_enable_xla_caches", "none")

# The MJX passes' executables kept whole (mjxfall.sim.executables), where `mjxfall sweep` keeps them under this
# cache: a module that runs a pass another module (or an earlier run) compiled, with the same robot by content and
# the same shapes, loads it without tracing or lowering it. Bounded as the cache is, the least recently used first
# (an edit to the kernels, robot or sim source makes their keys new).
from mjxfall.sim import executables as _executables  # noqa: E402

_executables.enable(_CACHE / "executables")
if "PYTEST_XDIST_WORKER" not in os.environ:
    _executables.prune(_CACHE / "executables", CACHE_LIMIT_BYTES)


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
    from mjxfall.sim import executables

    jax.clear_caches()
    executables.release_all()  # the executables a sweep run in this process loaded (mjxfall.sim.executables)
    gc.collect()


# --------------------------------------------------------------------------
# Parallel runs (``make test``: pytest-xdist, two workers, a file at a time)

#: Files that run on the same worker as another (they share results computed once per process, or compiled
#: programs through the persistent cache).
SHARED_SCOPES = {"tests/test_pass2_mujoco_c.py": "tests/test_shaping.py",
                 "tests/test_validate.py": "tests/test_shaping.py",
                 "tests/test_engine.py": "tests/test_rollout.py"}

#: The slowest files first (cold, on a 2-core machine), so the workers finish together.
SLOWEST_FIRST = ("tests/test_pass2_mujoco_c.py", "tests/test_shaping.py", "tests/test_rollout.py", "tests/test_engine.py",
                 "tests/test_planner.py", "tests/test_validate.py",
                 "tests/test_report.py", "tests/test_refine.py", "tests/test_sweep_cli.py", "tests/test_plan_tier.py",
                 "tests/test_pre_fall.py", "tests/test_devices.py", "tests/test_second_humanoid.py")


def pytest_collection_modifyitems(session, config, items):
    """Order the files slowest first (a stable sort: the order within a file is kept)."""
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::", 1)[0], len(rank)))


@pytest.hookimpl(optionalhook=True)  # a plain pytest run without xdist ignores it
def pytest_xdist_make_scheduler(config, log):
    """xdist's file-at-a-time scheduling (whatever ``--dist`` says), with the files of SHARED_SCOPES joined to
    their partner's scope."""
    from xdist.scheduler import LoadFileScheduling

    class SharedFileScheduling(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            scope = super()._split_scope(nodeid)
            return SHARED_SCOPES.get(scope, scope)

    return SharedFileScheduling(config, log)


# --------------------------------------------------------------------------
# Where the suite's time goes: MJXFALL_COMPILE_LOG=FILE appends one line per trace, lowering and
# XLA compile (test id, seconds, the stage, the function's name), to find the tests that compile the most.

_CURRENT_TEST = {"id": "collection"}


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    _CURRENT_TEST["id"] = item.nodeid


from mjxfall.sweep.devices import log_compiles_from_env  # noqa: E402

log_compiles_from_env(lambda: _CURRENT_TEST["id"])
