"""Device placement, chunk sizing and the compilation cache (mjxfall.sweep.devices).

Several devices are real here: a subprocess starts JAX with four CPU host
devices (``XLA_FLAGS=--xla_force_host_platform_device_count=4``, which must
be set before JAX starts) and runs a plan-tier sweep whose chunks are split
over all four; its dataset equals the single-device one, row for row.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import pandas as pd
import pytest

from mjxfall.sweep import devices

ROOT = pathlib.Path(__file__).resolve().parents[1]

SHARDED_SWEEP = textwrap.dedent(
    """
    import sys
    import jax
    from mjxfall.cli import main
    from mjxfall.sweep import devices
    assert len(jax.local_devices()) == 4, jax.local_devices()
    # The chunk's arrays really are split four ways.
    x = devices.shard_batch(jax.numpy.zeros((8, 3)))
    assert len(x.sharding.device_set) == 4
    sys.exit(main(sys.argv[1:]))
    """
)


def test_sweep_over_four_host_devices_equals_one_device(tmp_path):
    """The plan tier of tests/test_sweep_cli.py's config, chunks split over 4 CPU devices: the same dataset."""
    from mjxfall import store
    from mjxfall.cli import main
    from tests.test_sweep_cli import PLAN_TOML

    config = tmp_path / "plan.toml"
    config.write_text(PLAN_TOML)
    one, four = tmp_path / "one", tmp_path / "four"
    assert main(["sweep", str(config), "--out", str(one), "--quiet"]) == 0
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip())
    done = subprocess.run([sys.executable, "-c", SHARDED_SWEEP, "sweep", str(config), "--out", str(four), "--quiet"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    a, b = store.read_dataset(one), store.read_dataset(four)
    assert len(a) == 12
    pd.testing.assert_frame_equal(a, b)
    assert store.shard_metadata(store.shard_files(four)[0])["device"]["count"] == 4
    assert store.shard_metadata(store.shard_files(one)[0])["device"]["count"] == 1


def test_shard_batch_rejects_a_batch_not_divisible_by_the_devices():
    cpu = jax.local_devices()[0]
    with pytest.raises(ValueError, match="not a multiple of the 2 devices"):
        devices.shard_batch(jnp.zeros((3, 2)), [cpu, cpu])
    with pytest.raises(ValueError, match="devices: asked for"):
        devices.local_devices(len(jax.local_devices()) + 1)


def test_rollout_slots_refill_only_large_chunks_on_one_cpu_device():
    """A quarter of a chunk of >= 64 pushes on one CPU device; side by side (0) for smaller chunks, several devices
    or an accelerator (a stand-in device object with another platform)."""
    cpu = jax.local_devices()[0]
    assert cpu.platform == "cpu"
    assert devices.rollout_slots(540, [cpu]) == 135
    assert devices.rollout_slots(64, [cpu]) == 16
    assert devices.rollout_slots(63, [cpu]) == 0
    assert devices.rollout_slots(540, [cpu, cpu]) == 0

    class Accelerator:
        platform = "gpu"

    assert devices.rollout_slots(540, [Accelerator()]) == 0


def test_bytes_per_env_is_the_slope_of_xla_memory():
    """(16, 16) float32 in and out per env: at least 2 KiB each, and the slope is exact for a batch-linear program."""
    kernel = jax.jit(jax.vmap(lambda x: jnp.sin(x) @ x.T))
    per_env = devices.bytes_per_env(lambda b: kernel.lower(jnp.ones((b, 16, 16), jnp.float32)).compile())
    assert 2 * 16 * 16 * 4 <= per_env <= 8 * 16 * 16 * 4


def test_auto_chunk_size_fits_memory_and_is_a_power_of_two_per_device():
    free = devices.device_memory_bytes()
    per_env = free / 1000.0  # so 1000 environments would fill the device
    chunk = devices.auto_chunk_size(per_env, fraction=0.5)
    n = devices.chunk_multiple()
    per_device = chunk // n
    assert chunk % n == 0 and per_device & (per_device - 1) == 0
    assert 256 <= per_device <= 500  # the largest power of two <= 500
    assert devices.auto_chunk_size(1.0, max_chunk=4096) == 4096
    assert devices.auto_chunk_size(free * 10.0) == n  # never below one env per device


def test_compilation_cache_is_on_in_the_user_cache_folder(tmp_path):
    """A fresh process (the cache is set up once per process): the folder fills on the first compile."""
    script = textwrap.dedent(
        """
        import jax, jax.numpy as jnp
        from mjxfall.sweep import devices
        target = devices.enable_compilation_cache()
        jax.jit(lambda x: jnp.cos(x) * 3.25 + 0.5)(jnp.arange(7.0)).block_until_ready()
        print(target)
        """
    )
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(XDG_CACHE_HOME=str(tmp_path / "xdg"), JAX_PLATFORMS="cpu")
    env.pop(devices.CACHE_ENV, None)
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    target = tmp_path / "xdg" / "mjxfall" / "jax"
    assert done.stdout.strip() == str(target)
    assert any(target.iterdir())


def test_the_compile_log_has_a_line_per_stage_of_each_program(tmp_path):
    """``$MJXFALL_COMPILE_LOG`` (what ``mjxfall sweep`` and the test suite write): label, seconds, stage, name."""
    script = textwrap.dedent(
        """
        import jax, jax.numpy as jnp
        from mjxfall.sweep import devices
        assert devices.log_compiles_from_env(lambda: "probe") is not None
        devices.log_compiles_from_env(lambda: "probe")  # twice: still one line per event

        def scaled_cosine(x):
            return jnp.cos(x) * 3.25 + 0.5

        jax.jit(scaled_cosine)(jnp.arange(7.0)).block_until_ready()
        """
    )
    log = tmp_path / "compile.tsv"
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}  # compiled, not loaded
    env.update({devices.COMPILE_LOG_ENV: str(log), "JAX_PLATFORMS": "cpu"})
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    rows = [line.split("\t") for line in log.read_text().splitlines()]
    mine = [(label, stage) for label, seconds, stage, name in rows if "scaled_cosine" in name]
    assert sorted(mine) == [("probe", "compile"), ("probe", "lower"), ("probe", "trace")]
    assert all(float(seconds) >= 0 or stage.startswith("compile saved") for _, seconds, stage, _ in rows)
