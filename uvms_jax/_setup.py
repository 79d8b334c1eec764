"""Process-level settings made by entry points (never on ``import uvms_jax``)."""

from __future__ import annotations

import os


def enable_precision(precision: str = "float64") -> None:
    """Enable float64 in JAX for ``"float64"`` (entry points and tests call this)."""
    import jax

    if precision not in ("float64", "float32"):
        raise ValueError(f"precision = {precision!r}: allowed values are ('float64', 'float32')")
    jax.config.update("jax_enable_x64", precision == "float64")


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask; all cores off Linux)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def force_cpu_devices(k: int) -> None:
    """Ask XLA for `k` host CPU devices (one thread each), so that sharding the batch over
    them uses `k` cores. Effective only before JAX initialises its backends; an explicit
    ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS`` wins."""
    flags = os.environ.get("XLA_FLAGS", "")
    if k > 1 and "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={k}".strip()
