"""Test configuration: float64 everywhere (as the entry points do), one CPU process."""

import os

# Several forced CPU devices let the sharding tests run on a one-CPU machine; must be set
# before jax is imported anywhere.
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=4")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
