"""Gradient-safe elementwise functions of `uvms_jax._math` (Section 2.4, Eq. 27)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_matches_central_difference, central_difference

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


def _elementwise(smooth):
    """The functions of `test_gradients_finite_everywhere` as elementwise values of (x, eps):
    sign, sat (paper, continuous), |x| as the 1-norm of one element, sig(x)^0.5."""

    def f(x, e):
        return jnp.stack(
            [
                sign(x, smooth),
                sat(x, e, "paper"),
                sat(x, e, "continuous"),
                jax.vmap(lambda v: norm1(v[None], smooth))(x),
                sig(x, 0.5, smooth),
            ]
        )

    return jax.jit(f)


def _check_relative_fd(name, f, x, s, ad, h=1e-4):
    """Central differences of the elementwise f at the points x with the steps h s (s the
    points' scales; rounding floor 8 ulps: closed forms) against ``ad`` = f'(x) s, within
    their error estimate; each bound at most 1e-3 of the element's size, max(|f'(x) s|,
    |f(x)|, |f(x - s)|, |f(x + s)|), so that a derivative that vanishes is compared on the
    size of f over the point's scale."""
    cd = central_difference(lambda v: np.asarray(f(v)), x, [s], h, noise_ulps=8.0)
    scale = np.max(np.abs(np.stack([cd.value[0]] + [np.asarray(f(x + k * s)) for k in (-1, 0, 1)])), axis=0)
    assert_matches_central_difference([name], np.asarray(ad)[None], cd, scale=scale[None])


@pytest.mark.parametrize("smooth", [False, True])
def test_gradients_finite_everywhere(smooth):
    """Finite gradients at exact zeros, subnormal, tiny and huge inputs; and where the
    function is differentiable at such a point (x != 0 and normal for the paper forms; every
    x for the smooth ones) they are its derivatives: central differences with a step
    1e-4 of the point's scale (|x|; for the smooth forms at least 1e-2, so that near 0 the
    step 1e-6 is a thousandth of the narrowest smooth width and the value's change there is
    not lost to the rounding of the terms of size delta; eps for the width of sat; 1 for
    exponents) agree within their error estimate (`conftest.central_difference`)."""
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

    g = np.asarray(others(jnp.asarray(SPECIAL)))
    assert np.all(np.isfinite(g))

    keep = np.ones(SPECIAL.shape, bool) if smooth else np.abs(SPECIAL) > 1e-200
    x = SPECIAL[keep]
    s = np.maximum(np.abs(x), 10 * SMOOTH_DELTA) if smooth else np.abs(x)
    gk = g[:, keep]
    f = _elementwise(smooth)
    # d/dx of sign, sat paper, sat continuous, |x| (elementwise and whole-vector), sig^0.5
    # (whole-vector), each times its step scale
    _check_relative_fd("d/dx", lambda v: f(v, 0.02), x, s, np.stack([gk[0], gk[1], gk[2], gk[4], gk[5]]) * s)
    np.testing.assert_array_equal(gk[6], gk[4])  # the vector 1-norm's gradient is elementwise
    # d/deps of sat (paper, continuous)
    e = np.full(x.shape, 0.02)
    g_cont = np.asarray(jax.vmap(jax.grad(lambda e, v: sat(v, e, "continuous")), (None, 0))(0.02, x))
    _check_relative_fd("d/deps", lambda ev: f(x, ev)[1:3], e, e, np.stack([gk[3], g_cont]) * e)
    # sig in x and in the exponent, at every exponent
    xs, a = (np.asarray(v) for v in _grid(x, EXPONENTS))
    gxs, gas = (np.asarray(v) for v in _sig_grads(smooth)(xs, a))
    ss = np.maximum(np.abs(xs), 10 * SMOOTH_DELTA) if smooth else np.abs(xs)
    _check_relative_fd("sig d/dx", lambda v: sig(v, a, smooth), xs, ss, gxs * ss)
    _check_relative_fd("sig d/da", lambda v: sig(xs, v, smooth), a, np.ones(a.shape), gas)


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
    """d sig / dx and d sig / da at ordinary points against central differences (steps 1e-5
    and 5e-6) within their error estimate (`conftest.central_difference`), each bound at
    most 1e-3 of the derivative; forward and reverse mode agree to rounding."""
    x, a = _grid([-2.0, -0.3, 0.04, 0.5, 3.0], EXPONENTS)
    f = jax.jit(lambda x, a: sig(x, a, smooth))
    gx, ga = _sig_grads(smooth)(x, a)
    ones, zeros = np.ones(x.shape), np.zeros(x.shape)
    cd = central_difference(
        lambda p: np.asarray(f(*p)), (np.asarray(x), np.asarray(a)), [(ones, zeros), (zeros, ones)], 1e-5, noise_ulps=8.0
    )
    assert_matches_central_difference(["d sig / dx", "d sig / da"], np.stack([np.asarray(gx), np.asarray(ga)]), cd)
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
