"""Fixed-time ESO of Eqs. (26)-(27) on a synthetic plant ``z_dot = u_known + d(t)``.

The observer and the plant are integrated together by fixed-step RK4 (step 1e-3 s) inside a
``lax.scan``. The checks compare with what the equations give inside the sat boundary layer
(NOTES.md), where ``rho3 tanh(z~/eps) ~ rho3 z~/eps`` and the z~ dynamics are quasi-static,
``rho1 sig(z~)^(1/2) + rho2 sig(z~)^gamma1 ~ d~``:

- constant d: ``d~_dot = -rho3 z~ / eps = -(rho3 / (eps rho1^2)) d~^2``, so d~ decays like
  ``1 / (k t)`` with ``k = rho3 / (eps rho1^2)`` (not in fixed time);
- d = A sin(w t): d~_dot ~ 0 needs ``z~ = eps artanh(d_dot / rho3)``, so the peak of |d~| is
  ``rho1 sqrt(z*) + rho2 z*^gamma1`` with ``z* = eps artanh(A w / rho3)`` (to first order
  ``rho1 sqrt(eps A w / rho3)``), which halves when eps is divided by 4.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_matches_central_difference, central_difference

from uvms_jax.control import paper_gains
from uvms_jax.integrators import rk4_step
from uvms_jax.observer import ESOState, eso_dynamics, eso_init

H = 1e-3


@functools.partial(jax.jit, static_argnames=("steps", "h", "sat_mode", "smooth"))
def _run(gains, d_par, steps, h=H, sat_mode="paper", smooth=False):
    """Plant and ESO from z(0) = 0.5, z_hat(0) = d_hat(0) = 0; d(t) = d0 + A sin(w t).

    Returns d~ and z~ at t = h, 2h, ..., steps h.
    """
    n = gains.eps1.shape[-1]
    d0, amp, w = d_par
    ones = jnp.ones((n,))

    def dist(t):
        return (d0 + amp * jnp.sin(w * t)) * ones

    def f(t, y):
        z, est = y
        u_known = jnp.sin(t) * ones  # any known input; the ESO must cancel it exactly
        return u_known + dist(t), eso_dynamics(gains, est, z, u_known, sat_mode=sat_mode, smooth=smooth)

    def step(y, k):
        t = k * h
        y = rk4_step(f, t, y, h)
        return y, (dist(t + h) - y[1].d_hat, y[0] - y[1].z_hat)

    y0 = (0.5 * ones, eso_init(n))
    _, (d_tilde, z_tilde) = jax.lax.scan(step, y0, jnp.arange(steps))
    return d_tilde[:, 0], z_tilde[:, 0]


def _gains_eps(eps_values):
    """Table 4 gains (n = 1) stacked over eps1 values (a batch of gains for vmap)."""
    g = paper_gains(1)
    batch = [g.replace(eps1=jnp.full((1,), e)) for e in eps_values]
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *batch)


def _floor_formula(g, amp, w, eps):
    z_star = eps * np.arctanh(amp * w / float(g.rho3))
    first_order = float(g.rho1) * np.sqrt(eps * amp * w / float(g.rho3))
    refined = float(g.rho1) * np.sqrt(z_star) + float(g.rho2) * z_star ** float(g.gamma1)
    return first_order, refined


def test_init_and_dynamics_shapes():
    st = eso_init(3)
    assert isinstance(st, ESOState) and st.z_hat.shape == (3,) and not np.any(st.z_hat)
    np.testing.assert_array_equal(eso_init(3, z_hat0=0.2).z_hat, [0.2, 0.2, 0.2])
    g = paper_gains(3)
    z, nom = jnp.array([0.3, -0.01, 0.0]), jnp.array([1.0, 2.0, 3.0])
    st = ESOState(z_hat=jnp.array([0.1, 0.0, 0.0]), d_hat=jnp.array([0.5, -0.5, 0.0]))
    out = eso_dynamics(g, st, z, nom)
    zt = np.asarray(z - st.z_hat)
    sg = lambda x, a: np.abs(x) ** a * np.sign(x)
    np.testing.assert_allclose(out.z_hat, nom + 5 * sg(zt, 0.5) + 8 * sg(zt, 1.5) + st.d_hat, rtol=1e-14)
    sat = np.where(np.abs(zt) <= 0.02, np.tanh(zt / 0.02), np.sign(zt))
    np.testing.assert_allclose(out.d_hat, 6 * sat, rtol=1e-14)
    cont = eso_dynamics(g, st, z, nom, sat_mode="continuous")
    np.testing.assert_allclose(cont.d_hat, 6 * np.tanh(zt / 0.02), rtol=1e-14)
    np.testing.assert_allclose(eso_dynamics(g, st, z, nom, smooth=True).d_hat, cont.d_hat, rtol=1e-14)


def test_constant_disturbance():
    """(a) constant d: d~ enters the boundary layer within seconds, then decays as 1/(k t).

    The decay is algebraic, not fixed-time: the boundary layer of Eq. (27) turns the
    finite-time sign law into ``d~_dot = -k d~ |d~|``. It also makes the z~ dynamics stiff
    (linearised rate ``rho1^2 / (2 |d~|)``), so explicit RK4 resolves it only while
    ``|d~| > rho1^2 h / 5.6`` (RK4's real-axis stability limit 2.79); the step here
    (2.5e-4 s) keeps the measured window [5, 10] s inside that range for both widths.
    """
    eps = (0.02, 0.005)
    gb = _gains_eps(eps)
    h = 2.5e-4
    steps = 40_000  # 10 s
    d_tilde, z_tilde = jax.vmap(_run, (0, None, None, None))(gb, jnp.array([0.7, 0.0, 0.0]), steps, h)
    d_tilde, z_tilde = np.asarray(d_tilde), np.asarray(z_tilde)
    g = paper_gains(1)
    rho1 = float(g.rho1)
    i2, i5, i10 = 8_000 - 1, 20_000 - 1, 40_000 - 1
    for j, e in enumerate(eps):
        k = float(g.rho3) / (e * rho1**2)
        slope = (1 / abs(d_tilde[j, i10]) - 1 / abs(d_tilde[j, i5])) / 5.0
        assert slope == pytest.approx(k, rel=0.03), (e, slope, k)
        assert abs(d_tilde[j, i10]) < 1 / (k * 9.0)
        # quasi-static z~ = sig(d~ / rho1)^2: tiny, one-signed with d~
        np.testing.assert_allclose(z_tilde[j, i5:], np.sign(d_tilde[j, i5:]) * (d_tilde[j, i5:] / rho1) ** 2, rtol=0.05)
        # after the reaching phase |d~| decreases monotonically and keeps its sign
        assert np.all(np.diff(np.abs(d_tilde[j, i2:])) < 0)
        assert np.all(np.sign(d_tilde[j, i2:]) == np.sign(d_tilde[j, i10]))


def test_sinusoidal_disturbance_floor():
    """(b) d = A sin(w t): the steady-state floor matches NOTES.md and halves with eps / 4.

    The peak of |d~| over the last period agrees with both floor expressions within 1 %
    (measured: at most 0.65 % for the refined and 0.63 % for the first-order one, the same
    at steps 1e-3, 5e-4 and 2.5e-4 s); the ratio for eps / 4 is 2 within 1 % (measured
    0.5 %). The RMS follows the quasi-static shape peak sqrt(|cos w t|) within 6 %
    (measured 5.2 %): d~ lags the quasi-static value near the zero crossings of cos.
    """
    g = paper_gains(1)
    eps = (0.02, 0.005)
    gb = _gains_eps(eps)
    cases = [
        (1.0, 1.0, 5 * 6284),  # 5 periods of 2 pi s
        (0.2, np.pi / 15, 90_000),  # Section 4's disturbance rate: 3 periods of 30 s
    ]
    for amp, w, steps in cases:
        d_tilde, _ = jax.vmap(_run, (0, None, None))(gb, jnp.array([0.0, amp, w]), steps)
        last = np.asarray(d_tilde)[:, -int(2 * np.pi / w / H) :]  # the last period
        peaks = np.abs(last).max(axis=1)
        for j, e in enumerate(eps):
            first_order, refined = _floor_formula(g, amp, w, e)
            assert peaks[j] == pytest.approx(refined, rel=0.01), (amp, w, e, peaks[j], refined)
            assert peaks[j] == pytest.approx(first_order, rel=0.01), (amp, w, e, peaks[j], first_order)
            # quasi-static d~ ~ peak sqrt(|cos w t|): RMS = peak sqrt(2 / pi)
            rms = np.sqrt(np.mean(last[j] ** 2))
            assert rms == pytest.approx(first_order * np.sqrt(2 / np.pi), rel=0.06)
        assert peaks[0] / peaks[1] == pytest.approx(2.0, rel=0.01)


def test_jit_vmap_and_gradients():
    """(c) jit + vmap over gains; gradients of an observer cost w.r.t. every gain: finite
    and nonzero with the smooth and with the paper functions, and for each of rho1, rho2,
    rho3, gamma1 and eps1 the derivative (the gain moved in proportion to its value) agrees
    with central differences within their error estimate (`conftest.central_difference`,
    steps 1e-5 and 5e-6 of the gain). With the paper functions the cost is piecewise smooth
    (sig's kink and sat's jump are crossed at instants that move with the gains); no kink
    lies within those steps of Table 4's gains, while one does within 1e-4 of them and shows
    there as D(h) and D(h/2) apart: a bound above 1e-3 of the derivative, refused as saying
    nothing.

    The vmapped run and the single runs share the static arguments of the cost's forward
    pass (3000 steps, smooth), so the single-run comparison and the finite differences
    reuse one compiled function.
    """
    d_par = jnp.array([0.3, 0.5, 2.0])
    steps = 3000
    gb = _gains_eps((0.02, 0.01, 0.005))
    batched = np.asarray(jax.vmap(_run, (0, None, None, None, None, None))(gb, d_par, steps, H, "paper", True)[0])
    assert batched.shape == (3, steps) and np.all(np.isfinite(batched))
    g = paper_gains(1)

    def cost(gains, smooth):
        d_tilde, _ = _run(gains, d_par, steps, H, "paper", smooth)
        return jnp.mean(d_tilde**2)

    single = np.asarray(_run(g.replace(eps1=jnp.full((1,), 0.005)), d_par, steps, H, "paper", True)[0])
    np.testing.assert_allclose(batched[2], single, rtol=1e-12, atol=1e-15)
    # the vmapped run is not the same for every member
    assert np.abs(batched[0] - batched[2]).max() > 1e-3

    grad_cost = jax.jit(jax.grad(cost), static_argnums=1)
    names = ("rho1", "rho2", "rho3", "gamma1", "eps1")
    zero = jax.tree_util.tree_map(lambda x: np.zeros(np.shape(x)), g)
    dirs = [zero.replace(**{k: np.asarray(getattr(g, k), float)}) for k in names]
    for smooth in (True, False):
        grads = grad_cost(g, smooth)
        leaves = {k: np.asarray(v) for k, v in vars(grads).items()}
        assert all(np.all(np.isfinite(v)) for v in leaves.values()), (smooth, leaves)
        for k in names:
            assert np.any(leaves[k] != 0), (smooth, k)
        ad = [float(np.sum(leaves[k] * np.asarray(getattr(g, k)))) for k in names]
        cd = central_difference(lambda gains, smooth=smooth: float(cost(gains, smooth)), g, dirs, 1e-5)
        assert_matches_central_difference([f"{'smooth' if smooth else 'paper'} d cost / d log {k}" for k in names], ad, cd)
