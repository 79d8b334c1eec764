"""Test configuration: float64 everywhere (as the entry points do), four host CPU devices,
JAX's persistent compilation cache.

The device count is forced, not suggested: an ``XLA_FLAGS`` already in the environment keeps
its other flags, but its ``--xla_force_host_platform_device_count`` is replaced by 4. The
tests run on the CPU unless ``JAX_PLATFORMS`` says otherwise; tests that shard a batch take
the `cpu_devices` fixture, which FAILS (never skips) when ``jax.devices()`` is not four CPU
devices. ``UVMS_JAX_NO_CACHE=1`` turns the compilation cache off.
"""

import math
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


# --- shared helpers -------------------------------------------------------------------
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from uvms_jax._params import ArmParams, paper_params  # noqa: E402
from uvms_jax.presets import preset_params  # noqa: E402

#: The six vehicle coordinates (roll and pitch free).
SIX = ("x", "y", "z", "phi", "theta", "psi")


def three_joint_arm(p):
    """A 3-joint arm built from the same parameter types (the model is not hard-wired)."""
    arm = ArmParams(
        alpha=jnp.asarray([0.0, math.pi / 2, 0.0]),
        a=jnp.asarray([0.0, 0.1, 0.8]),
        d=jnp.asarray([0.3, 0.05, 0.25]),
        theta_offset=jnp.zeros(3),
        base_position=jnp.asarray([0.4, 0.1, 0.2]),
        base_rpy=jnp.asarray([0.1, -0.2, 0.3]),
        tool_offset=jnp.asarray([0.2, 0.0, 0.0]),
        link_radius=jnp.asarray([0.05, 0.04, 0.03]),
        density=jnp.asarray(2700.0),
        n_joints=3,
    )
    return p.replace(arm=arm)


CONFIGS = {
    "paper4dof": paper_params(),
    "six_dof_vehicle": paper_params(vehicle_dofs=SIX),
    "three_joints_six_dof": three_joint_arm(paper_params(vehicle_dofs=SIX)),
    "vacuum": paper_params(vehicle_dofs=SIX, fluid=False),
}
#: The configurations and a real vehicle (its URDF arm as a DH table, one density per link).
MODELS = {**CONFIGS, "bluerov2_alpha5": preset_params("bluerov2-alpha5")}


def assert_trees_close(a, b, rtol=1e-12, atol=1e-12):
    """The same pytree structure and every leaf close (`numpy.testing.assert_allclose`),
    a failing leaf named by its path."""
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for (path, y), x in zip(jax.tree_util.tree_leaves_with_path(b), jax.tree_util.tree_leaves(a)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol, err_msg=jax.tree_util.keystr(path))


def random_state(p, seed):
    """A reproducible (zeta, zeta_dot) for the model `p` (roll and pitch kept moderate)."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(-1.0, 1.0, p.n_dof)
    for k, name in enumerate(p.vehicle_dofs):
        if name in ("phi", "theta"):
            z[k] *= 0.5
    return jnp.asarray(z), jnp.asarray(rng.normal(size=p.n_dof))


@pytest.fixture(scope="session")
def paper():
    """Section 4's scenario, Table 4's gains and the CLIKA gains (float64)."""
    import uvms_jax as uv

    return uv.paper_scenario(), uv.paper_gains(10), uv.paper_clik_gains()
