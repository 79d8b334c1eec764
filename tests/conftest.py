"""Test configuration: float64 everywhere (as the entry points do), four host CPU devices,
JAX's persistent compilation cache.

The device count is forced, not suggested: an ``XLA_FLAGS`` already in the environment keeps
its other flags, but its ``--xla_force_host_platform_device_count`` is replaced by 4. The
tests run on the CPU unless ``JAX_PLATFORMS`` says otherwise; tests that shard a batch take
the `cpu_devices` fixture, which FAILS (never skips) when ``jax.devices()`` is not four CPU
devices. ``UVMS_JAX_NO_CACHE=1`` turns the compilation cache off.
"""

import os
import re

import pytest

N_DEVICES = 4
_FLAG = "--xla_force_host_platform_device_count"

# Must happen before jax is imported anywhere (the flag is read when the backend starts).
_flags = re.sub(rf"{_FLAG}=\S*", "", os.environ.get("XLA_FLAGS", "")).split()
os.environ["XLA_FLAGS"] = " ".join(_flags + [f"{_FLAG}={N_DEVICES}"])
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402  (after the environment is set)

from uvms_jax.runtime import enable_compilation_cache, enable_precision  # noqa: E402

enable_precision("float64")
enable_compilation_cache()  # no-op when UVMS_JAX_NO_CACHE is set


@pytest.fixture(scope="session")
def cpu_devices():
    """The four forced CPU devices; a test that needs them fails when they are not there."""
    devs = jax.devices()
    if len(devs) != N_DEVICES or any(d.platform != "cpu" for d in devs):
        pytest.fail(
            f"the sharding tests need {N_DEVICES} CPU devices, jax.devices() = {devs} "
            f"(XLA_FLAGS = {os.environ.get('XLA_FLAGS')!r}, JAX_PLATFORMS = {os.environ.get('JAX_PLATFORMS')!r}); "
            "was jax imported before tests/conftest.py ran?"
        )
    return devs
