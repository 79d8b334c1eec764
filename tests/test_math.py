"""Gradient-safe elementwise functions of `uvms_jax._math` (Section 2.4, Eq. 27)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uvms_jax._math import SIGN_WIDTH, SMOOTH_DELTA, norm1, sat, sig, sign
from uvms_jax.integrators import rk4_step

X = np.array([-3.0, -0.7, -1e-3, -1e-9, 0.0, 1e-12, 2e-4, 0.05, 1.0, 4.2])
# Exactly zero, tiny (down to subnormal), moderate and large inputs.
SPECIAL = np.array([0.0, -0.0, 5e-324, -1e-300, 1e-12, -1e-6, 1e-3, 0.5, -7.0, 1e6, -1e12])
EXPONENTS = (0.5, 0.9, 0.9048, 1.0, 1.1, 1.5)


def _grad(f, x):
    return np.asarray(jax.jit(jax.vmap(jax.grad(f)))(jnp.asarray(x)))


def test_sig_values():
    for a in EXPONENTS:
        np.testing.assert_allclose(sig(X, a), np.abs(X) ** a * np.sign(X), rtol=1e-14, atol=0)
    # per-coordinate exponents broadcast with x
    a = np.linspace(0.5, 1.5, X.size)
    np.testing.assert_allclose(sig(X, a), np.abs(X) ** a * np.sign(X), rtol=1e-14, atol=0)
    assert sig(jnp.zeros((2, 3)), jnp.array([0.5, 0.9, 1.1])).shape == (2, 3)


def test_sig_smooth_values():
    d = SMOOTH_DELTA
    for a in EXPONENTS:
        expect = X * (X**2 + d**2) ** ((a - 1) / 2)
        np.testing.assert_allclose(sig(X, a, smooth=True), expect, rtol=1e-12, atol=0)
    # far from zero the surrogate matches the paper function
    big = np.array([-2.0, 0.3, 5.0])
    np.testing.assert_allclose(sig(big, 0.5, smooth=True), sig(big, 0.5), rtol=1e-5)
    np.testing.assert_allclose(sig(big, 0.5, smooth=True, delta=1e-6), sig(big, 0.5), rtol=1e-11)


def _grid(xs, exps):
    """Every (x, a) pair, flattened."""
    x, a = np.meshgrid(np.asarray(xs, float), np.asarray(exps, float), indexing="ij")
    return jnp.asarray(x.ravel()), jnp.asarray(a.ravel())


def _sig_grads(smooth):
    """Elementwise (d/dx, d/da) of sig at arrays of points, compiled once."""
    return jax.jit(jax.vmap(jax.grad(lambda x, a: sig(x, a, smooth), argnums=(0, 1))))


@pytest.mark.parametrize("smooth", [False, True])
def test_gradients_finite_everywhere(smooth):
    gx, ga = _sig_grads(smooth)(*_grid(SPECIAL, EXPONENTS))
    assert np.all(np.isfinite(gx)), gx
    assert np.all(np.isfinite(ga)), ga

    @jax.jit
    def others(x):
        return jnp.stack(
            [
                jax.vmap(jax.grad(lambda v: sign(v, smooth)))(x),
                jax.vmap(jax.grad(lambda v: sat(v, 0.02, "paper")))(x),
                jax.vmap(jax.grad(lambda v: sat(v, 0.02, "continuous")))(x),
                jax.vmap(jax.grad(lambda e, v: sat(v, e, "paper")), (None, 0))(0.02, x),
                jax.vmap(jax.grad(lambda v: norm1(v[None], smooth)))(x),
                # whole-vector gradients (the shapes the controllers use)
                jax.grad(lambda v: sig(v, 0.5, smooth).sum())(x),
                jax.grad(lambda v: norm1(v, smooth))(x),
            ]
        )

    assert np.all(np.isfinite(others(jnp.asarray(SPECIAL))))


def test_sig_gradient_at_zero_convention():
    gx, ga = _sig_grads(False)(*_grid([0.0], [0.5, 0.9, 1.0, 1.5]))
    np.testing.assert_array_equal(gx, [0.0, 0.0, 1.0, 0.0])
    np.testing.assert_array_equal(ga, [0.0, 0.0, 0.0, 0.0])
    # smooth surrogate: slope delta^(a-1) at zero
    np.testing.assert_allclose(jax.grad(lambda x: sig(x, 0.5, smooth=True))(0.0), SMOOTH_DELTA**-0.5, rtol=1e-12)
    # second derivatives are finite too (double where)
    hess = jax.jit(jax.hessian(lambda x, a: sig(x, a), argnums=(0, 1)))(0.0, 0.5)
    assert np.all(np.isfinite(np.asarray(jax.tree_util.tree_leaves(hess))))


@pytest.mark.parametrize("smooth", [False, True])
def test_sig_gradient_matches_finite_differences(smooth):
    h = 1e-6
    x, a = _grid([-2.0, -0.3, 0.04, 0.5, 3.0], EXPONENTS)
    f = jax.jit(lambda x, a: sig(x, a, smooth))
    gx, ga = _sig_grads(smooth)(x, a)
    fd_x = (np.asarray(f(x + h, a)) - np.asarray(f(x - h, a))) / (2 * h)
    fd_a = (np.asarray(f(x, a + h)) - np.asarray(f(x, a - h))) / (2 * h)
    np.testing.assert_allclose(gx, fd_x, rtol=1e-7)
    np.testing.assert_allclose(ga, fd_a, rtol=1e-7, atol=1e-12)
    # forward and reverse mode agree (the custom_jvp transposes correctly)
    v = x[:5]
    fwd, rev = jax.jit(lambda v: (jax.jacfwd(f)(v, a[:5]), jax.jacrev(f)(v, a[:5])))(v)
    np.testing.assert_allclose(fwd, rev, rtol=1e-14)


def test_sign():
    np.testing.assert_array_equal(sign(X), np.sign(X))
    np.testing.assert_allclose(sign(X, smooth=True), np.tanh(X / SIGN_WIDTH), rtol=1e-14)
    np.testing.assert_allclose(sign(X, smooth=True, width=0.5), np.tanh(X / 0.5), rtol=1e-14)
    assert np.all(_grad(sign, X) == 0.0)


def test_sat_modes():
    eps = 0.02
    z = np.array([-1.0, -0.021, -0.02, -0.01, 0.0, 0.005, 0.02, 0.0200001, 0.5])
    paper = np.where(np.abs(z) <= eps, np.tanh(z / eps), np.sign(z))
    np.testing.assert_allclose(sat(z, eps, "paper"), paper, rtol=1e-14)
    np.testing.assert_allclose(sat(z, eps), paper, rtol=1e-14)  # paper is the default
    np.testing.assert_allclose(sat(z, eps, "continuous"), np.tanh(z / eps), rtol=1e-14)
    # as printed, the paper's sat jumps from tanh(1) to 1 at |z| = eps
    assert float(sat(eps, eps)) == pytest.approx(np.tanh(1.0))
    assert float(sat(eps * (1 + 1e-9), eps)) == 1.0
    # per-coordinate widths
    e = np.array([0.01, 0.1])
    np.testing.assert_allclose(sat(np.array([0.05, 0.05]), e), [1.0, np.tanh(0.5)], rtol=1e-14)
    # gradient: tanh' inside the layer, 0 outside
    g = _grad(lambda x: sat(x, eps), np.array([0.01, 0.03]))
    np.testing.assert_allclose(g, [(1 - np.tanh(0.5) ** 2) / eps, 0.0], rtol=1e-12)
    with pytest.raises(ValueError, match="sat mode"):
        sat(z, eps, "bogus")


def test_norm1():
    v = np.array([[-1.0, 0.0, 2.5], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(norm1(v), np.abs(v).sum(-1), rtol=1e-14)
    d = SMOOTH_DELTA
    np.testing.assert_allclose(norm1(v, smooth=True), (np.sqrt(v**2 + d**2) - d).sum(-1), rtol=1e-12)
    np.testing.assert_array_equal(jax.grad(norm1)(jnp.array([-2.0, 0.0, 3.0])), [-1.0, 0.0, 1.0])
    np.testing.assert_array_equal(jax.grad(lambda x: norm1(x, True))(jnp.zeros(3)), [0.0, 0.0, 0.0])


def test_jit_vmap():
    f = jax.jit(jax.vmap(lambda x, a: sig(x, a) + sat(x, 0.1) + sign(x, True) + norm1(x[None], True)))
    out = f(jnp.asarray(X), jnp.full(X.shape, 0.9))
    assert out.shape == X.shape and np.all(np.isfinite(out))


def test_rk4_step_pytree():
    # y' = [-y0, t]: exact y0 = exp(-t), y1 = t^2 / 2; RK4 is exact for the polynomial part.
    f = lambda t, y: {"a": -y["a"], "b": t}
    y, h = {"a": jnp.asarray(1.0), "b": jnp.asarray(0.0)}, 0.01
    step = jax.jit(lambda t, y: rk4_step(f, t, y, h))
    for k in range(100):
        y = step(k * h, y)
    np.testing.assert_allclose(y["a"], np.exp(-1.0), rtol=1e-10)
    np.testing.assert_allclose(y["b"], 0.5, rtol=1e-12)
