"""Where a figure came from: the package versions and the machine, stored beside each run's numbers.

Trainings reproduce bit for bit on one machine but not across machines or package versions
(benchmarks/RESULTS.md, 2026-12-18), so a record without these cannot be rerun to the same numbers."""

from __future__ import annotations

import os
import platform
from importlib import metadata

# The distributions that can change a training's numbers (physics, learner, arithmetic).
PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "numpy", "scipy", "warp-lang")


def versions(packages: tuple[str, ...] = PACKAGES) -> dict[str, str | None]:
    """Installed version of each distribution; None where it is not installed."""
    out: dict[str, str | None] = {}
    for name in packages:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def cpu_model() -> str:
    """The host CPU's model name (Linux /proc/cpuinfo), else platform.processor()."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def provenance() -> dict:
    """Versions, Python, the host CPU and core count, and the first jax device (``platform:kind``)."""
    import jax

    d = jax.devices()[0]
    return {"versions": versions(), "python": platform.python_version(), "cpu": cpu_model(),
            "cpu_cores": os.cpu_count(), "device": f"{d.platform}:{getattr(d, 'device_kind', '')}",
            "xla_flags": os.environ.get("XLA_FLAGS", "")}
