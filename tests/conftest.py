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

from uvms_jax.runtime import enable_compilation_cache, enable_precision, memory_mappings, release_programs  # noqa: E402

enable_precision("float64")
enable_compilation_cache()  # no-op when UVMS_JAX_NO_CACHE is set


#: Memory mappings a worker may hold after a file before its compiled programs are dropped:
#: half of Linux's default limit (``vm.max_map_count`` = 65,530), so that one more file (at
#: most about 14,000 here) stays below it.
MAX_MAPS = 32768


@pytest.fixture(autouse=True, scope="module")
def _release_programs_when_many_are_loaded():
    """A worker that kept every program of its half of the suite loaded crossed Linux's
    limit of memory mappings per process (each loaded program holds hundreds) and died in
    the next deserialisation: after a file that leaves more than `MAX_MAPS`, the worker's
    programs are dropped (`uvms_jax.runtime.release_programs`); below it, the next files
    reuse them."""
    yield
    if memory_mappings() > MAX_MAPS:
        release_programs()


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


from typing import NamedTuple  # noqa: E402


class CentralDifference(NamedTuple):
    """Directional derivatives by central differences with their error estimates (see
    `central_difference`); every field has one leading entry per direction, then f's output
    shape."""

    #: D(h) and D(h/2): the central differences at the two steps.
    d_h: np.ndarray
    d_h2: np.ndarray
    #: The Richardson extrapolation (4 D(h/2) - D(h)) / 3, the value compared with.
    value: np.ndarray
    #: |D(h) - D(h/2)|: the truncation estimate.
    truncation: np.ndarray
    #: 3 delta / h: the rounding bound, delta the rounding level of one evaluation of f.
    rounding: np.ndarray
    #: delta (see `central_difference`).
    noise: np.ndarray

    @property
    def bound(self):
        return self.truncation + self.rounding


def central_difference(f, x, directions, h, *, f0=None, noise_ulps=4.0, noise_scale=None):
    """The derivatives of ``f`` at ``x`` along each of ``directions``, by central differences
    at the steps h and h / 2, with a bound on their error.

    ``x`` and each direction are arrays or pytrees of arrays of one structure; ``f`` maps
    such a point to a float or an array (each output element gets its own derivative and
    bound). ``h`` is a scalar or one step per direction. ``f0``, when given, is f(x) (a
    caller who has it saves one evaluation). Per direction d, five values of f are used, on
    the line x + t d at t = -h, -h/2, 0, h/2, h.

    Truncation. For a smooth f, D(h) = (f(x + h d) - f(x - h d)) / (2 h) = f' + c h^2 + O(h^4)
    with c = f''' / 6, and D(h/2) = f' + c h^2 / 4 + O(h^4). So D(h) - D(h/2) = 3 c h^2 / 4 +
    O(h^4) measures the h^2 term: it is 3 times the truncation error of D(h/2) and 3/4 of
    that of D(h). The value compared with is the Richardson extrapolation
    R = (4 D(h/2) - D(h)) / 3 = f' + O(h^4), whose truncation error is of higher order;
    |D(h) - D(h/2)| bounds it with room to spare while h is in the asymptotic range (the
    h^4 term below the h^2 term). A step too large for the function's curvature shows up as
    D(h) and D(h/2) far apart: a large bound, which `assert_matches_central_difference`
    rejects as saying nothing.

    Rounding. Each evaluation of f carries a rounding error of at most delta (the abscissae
    x + t d round too, which acts as the same kind of error). R = (8 (f(h/2) - f(-h/2)) -
    (f(h) - f(-h))) / (6 h), so its rounding error is at most (8 + 8 + 1 + 1) delta / (6 h)
    = 3 delta / h. (D(h) - D(h/2) has the same bound; its rounding is inside the measured
    truncation estimate, which only makes the sum larger. The autodiff value rounds too, by
    a few ulps of the gradient times the conditioning of its computation, far below
    delta / h at the steps used.) delta is measured on the machine that runs the test, from
    the spread of the evaluations: the fourth difference f(-h) - 4 f(-h/2) + 6 f(0) -
    4 f(h/2) + f(h) annihilates cubics, so it is f'''' (h/2)^4 (negligible at a small step)
    plus a combination of the five rounding errors with sqrt(70) ~ 8.4 times their standard
    deviation sigma. One fourth difference can cancel by chance, so the estimate pools the
    directions: sigma = RMS over the directions of the fourth differences / sqrt(70), and
    delta = 3 sigma (the largest rounding error expected), raised to a direction's own
    |fourth difference| where that is larger (rounding that differs between directions),
    and never below ``noise_ulps`` units of rounding of ``noise_scale`` (default: the largest
    |f| on the stencil). That floor is the caller's statement of f's conditioning: a few ulps
    for a closed-form function, more for an iteration or a rollout whose rounding
    accumulates; where f is a small difference of larger terms, ``noise_scale`` is the size
    of those terms. With delta = 3 sigma, the rounding bound 3 delta / h is about
    5 standard deviations of R's rounding error (sqrt(130) sigma / (6 h)).

    The bound is truncation + rounding; `assert_matches_central_difference` compares with it.
    """
    leaves, treedef = jax.tree_util.tree_flatten(x)
    hs = np.broadcast_to(np.asarray(h, dtype=float), (len(directions),))
    f0 = np.asarray(f(x) if f0 is None else f0, dtype=float)
    rows = []
    for d, hk in zip(directions, hs):
        dirs = treedef.flatten_up_to(d)

        def at(t, dirs=dirs):
            point = jax.tree_util.tree_unflatten(treedef, [a + t * np.asarray(v, dtype=float) for a, v in zip(leaves, dirs)])
            return np.asarray(f(point), dtype=float)

        rows.append([at(-hk), at(-hk / 2), f0, at(hk / 2), at(hk)])
    fm, fm2, fc, fp2, fp = (np.stack(v) for v in zip(*rows))
    hb = hs.reshape((-1,) + (1,) * f0.ndim)
    d_h = (fp - fm) / (2 * hb)
    d_h2 = (fp2 - fm2) / hb
    fourth = np.abs(fm - 4 * fm2 + 6 * fc - 4 * fp2 + fp)
    pooled = 3.0 * np.sqrt(np.mean(fourth**2, axis=0) / 70.0)
    scale = np.max(np.abs(np.stack([fm, fm2, fc, fp2, fp])), axis=0) if noise_scale is None else np.asarray(noise_scale, dtype=float)
    noise = np.maximum(np.maximum(pooled, fourth), noise_ulps * np.finfo(float).eps * scale)
    return CentralDifference(d_h, d_h2, (4 * d_h2 - d_h) / 3, np.abs(d_h - d_h2), 3 * noise / hb, noise)


def assert_matches_central_difference(name, ad, cd, *, floor=0.0, scale=None, rel_bound_max=1e-3):
    """Assert that the derivatives ``ad`` (autodiff, the shape of the `CentralDifference`
    ``cd``'s fields) agree with ``cd``: |ad - R| <= truncation + rounding + ``floor`` for every
    element, R the Richardson value. ``name`` names the quantity, or is a list of names, one
    per direction. ``floor`` (absolute) is for derivatives that are exactly
    zero, where no relative statement applies. So that the check cannot pass by a bound that
    says nothing, each bound must also be at most ``rel_bound_max`` times ``scale`` (default
    |R|; give the gradient's largest component where single components may vanish). Prints
    one line per element (seen with ``pytest -s``); returns the largest |ad - R| / bound."""
    ad = np.asarray(ad, dtype=float)
    err = np.abs(ad - cd.value)
    bound = cd.bound + floor
    scale = np.broadcast_to(np.abs(cd.value) if scale is None else np.asarray(scale, dtype=float), np.shape(err))

    def tag(i):
        i = tuple(int(j) for j in i)
        if isinstance(name, list | tuple):
            return f"{name[i[0]]}{list(i[1:]) if len(i) > 1 else ''}"
        return f"{name}{list(i) if i else ''}"

    for i in np.ndindex(np.shape(err)):
        rel = cd.bound[i] / scale[i] if scale[i] > 0 else np.inf
        print(
            f"FD {tag(i)}: autodiff {ad[i]:+.10e}  Richardson {cd.value[i]:+.10e}  |diff| {err[i]:.2e}  "
            f"bound {bound[i]:.2e} (truncation {cd.truncation[i]:.1e}, rounding {cd.rounding[i]:.1e}), {rel:.1e} of the scale"
        )
    bad = err > bound
    assert not np.any(bad), (
        f"{[tag(tuple(i)) for i in np.argwhere(bad)]}: autodiff {ad[bad]} vs central differences (Richardson) {cd.value[bad]}: "
        f"|diff| {err[bad]} above the error estimate {bound[bad]} (truncation {cd.truncation[bad]}, rounding {cd.rounding[bad]}; "
        f"D(h) {cd.d_h[bad]}, D(h/2) {cd.d_h2[bad]})"
    )
    loose = cd.bound > rel_bound_max * scale
    assert not np.any(loose), (
        f"{[tag(tuple(i)) for i in np.argwhere(loose)]}: the central-difference error estimate {cd.bound[loose]} is above "
        f"{rel_bound_max:g} x the scale {scale[loose]}: the check would say nothing (a step too large or too small for this function)"
    )
    return float(np.max(err / np.where(bound > 0, bound, np.inf)))


def assert_usage_error(res, *needles, prog: str = "uvms-sim"):
    """A command's ``(rc, out, err)`` is a usage error: exit status 2, nothing on standard
    output, one line ``PROG: error: ...`` on standard error containing every needle."""
    rc, out, err = res
    assert rc == 2, (rc, err)
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), err
    for n in needles:
        assert n in lines[0], (n, lines[0])
