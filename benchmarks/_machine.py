"""The machine a benchmark ran on, recorded beside its figures in the JSON."""

from __future__ import annotations

import importlib.metadata
import os
import pathlib
import platform

import jax
import numpy as np


def package_version(name: str) -> str | None:
    """Installed version of a distribution, or None where it is not installed."""
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def machine_info(*packages: str) -> dict:
    """CPU model and usable cores, JAX's first device, XLA flags and package versions.

    ``packages`` names extra distributions whose versions are recorded (as
    ``<name>_version`` with dashes as underscores); jax, jaxlib and numpy are
    always recorded.
    """
    cpu = platform.processor() or "unknown"
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    device = jax.devices()[0]
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count()
    info = dict(
        platform=device.platform, device_kind=device.device_kind, device_count=jax.device_count(),
        cpu_model=cpu, cpu_count=os.cpu_count(), cpus_usable=usable,
        jax_version=jax.__version__, jaxlib_version=package_version("jaxlib"), numpy_version=np.__version__,
    )
    for name in packages:
        info[f"{name.replace('-', '_')}_version"] = package_version(name)
    info.update(python_version=platform.python_version(), hostname=platform.node(),
                xla_flags=os.environ.get("XLA_FLAGS", ""))
    return info


def count_files(folder: pathlib.Path) -> int:
    """Files under ``folder`` (0 where it does not exist): how many entries a compile cache holds."""
    return sum(1 for p in folder.rglob("*") if p.is_file()) if folder.exists() else 0


def write_result(result: dict, name: str, out=None):
    """Write a benchmark's JSON to ``out`` (default ``benchmarks/results/<name>-<platform>.json``); returns the path."""
    import json
    import pathlib

    import jax

    path = pathlib.Path(out) if out else (pathlib.Path(__file__).resolve().parent / "results"
                                          / f"{name}-{jax.devices()[0].platform}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2, default=float))
    return path
