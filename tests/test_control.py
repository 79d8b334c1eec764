"""Gains (Table 4), sliding surfaces (Eqs. 20, 21, 24) and the four controllers of Section 4.

Each controller is checked against its equations written out again here in NumPy.
"""

import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_matches_central_difference, assert_trees_close, central_difference

from uvms_jax.control import (
    CASES,
    PER_COORDINATE_FIELDS,
    SCALAR_FIELDS,
    ControlInputs,
    Controller,
    ControllerState,
    Gains,
    gains_from_dict,
    gains_to_dict,
    make_controller,
    paper_gains,
    s,
    validate_gains,
    z0,
    z0_dot,
    z2,
)
from uvms_jax.observer import ESOState

N = 10


# ----------------------------------------------------------------------------- NumPy reference
def np_sig(x, a):
    return np.abs(x) ** a * np.sign(x)


def np_sat(z, eps, mode):
    t = np.tanh(z / eps)
    return t if mode == "continuous" else np.where(np.abs(z) <= eps, t, np.sign(z))


def reference(case, g, st, inp, sat_mode="paper"):
    """Eqs. (20)-(21), (24), (26)-(27), (29), (31), (36)-(37), (43)-(51), written out in NumPy."""
    g = {k: np.asarray(v) for k, v in vars(g).items()}
    e1, z1, zr, F = (np.asarray(v) for v in (inp.e1, inp.z1, inp.zeta_r_ddot, inp.F))
    a1 = g["alpha2"] / (2 - g["alpha2"])
    I1, I2, I3, I4 = (np.asarray(v) for v in (st.int_sig_e1, st.int_sig_z1, st.int_sig_z2_a3, st.int_sig_z2_b1))
    Iphi, chi, delta = np.asarray(st.int_sig_phi), np.asarray(st.chi_hat), float(st.delta_hat)
    z_hat, d_hat = np.asarray(st.eso.z_hat), np.asarray(st.eso.d_hat)
    zero_n, zero_chi = np.zeros(N), np.zeros((2 * N, N))
    Z0 = g["c1"] * I1 + g["c2"] * I2
    Z2 = z1 + Z0
    Z0d = g["c1"] * np_sig(e1, a1) + g["c2"] * np_sig(z1, g["alpha2"])
    S = Z2 + g["c3"] * I3 + g["c4"] * I4
    out = dict(
        int_sig_e1=np_sig(e1, a1),
        int_sig_z1=np_sig(z1, g["alpha2"]),
        int_sig_z2_a3=zero_n,
        int_sig_z2_b1=zero_n,
        chi_hat=zero_chi,
        int_sig_phi=zero_n,
    )
    if case == 1:  # Eqs. (43)-(46)
        u = -F + zr - g["kd1"] * z1 - g["kp1"] * e1 - d_hat - delta * np.sign(z1)
        out.update(int_sig_e1=zero_n, int_sig_z1=zero_n, delta_hat=g["rho4"] * np.abs(z1).sum())
        z_obs, nominal = z1, F - zr + u
    elif case == 2:  # Eqs. (47)-(48)
        u = -(F - zr + Z0d) - g["k1"] * Z2 - d_hat - delta * np.sign(Z2)
        out.update(delta_hat=g["rho4"] * np.abs(Z2).sum())
        z_obs, nominal = z1, F - zr + u
    elif case == 3:  # Eqs. (49)-(51), (48)
        phi = np.concatenate([Z2, Iphi])
        u = -(F - zr + Z0d) - g["k1"] * Z2 - d_hat - chi.T @ phi
        out.update(delta_hat=g["rho4"] * np.abs(Z2).sum(), chi_hat=g["rho5"] * np.outer(phi, Z2), int_sig_phi=np_sig(Z2, g["alpha4"]))
        z_obs, nominal = z1, F - zr + u
    else:  # Theorem 2: Eqs. (29), (31), (36)-(37), ESO (26)-(27) on z2
        phi = np.concatenate([S, Iphi])
        u = -(F - zr + Z0d + g["c3"] * np_sig(Z2, g["alpha3"]) + g["c4"] * np_sig(Z2, g["beta1"])) - d_hat - g["k1"] * S - chi.T @ phi
        out.update(
            delta_hat=g["rho4"] * np.abs(S).sum(),
            chi_hat=g["rho5"] * np.outer(phi, S),
            int_sig_phi=np_sig(S, g["alpha4"]),
            int_sig_z2_a3=np_sig(Z2, g["alpha3"]),
            int_sig_z2_b1=np_sig(Z2, g["beta1"]),
        )
        z_obs, nominal = Z2, F - zr + Z0d + u
    zt = z_obs - z_hat
    out["eso"] = ESOState(
        z_hat=nominal + g["rho1"] * np_sig(zt, 0.5) + g["rho2"] * np_sig(zt, g["gamma1"]) + d_hat,
        d_hat=g["rho3"] * np_sat(zt, g["eps1"], sat_mode),
    )
    sliding = {1: z1, 2: Z2, 3: Z2, 4: S}[case]
    return u, ControllerState(**out), dict(s=sliding, z2=z1 if case == 1 else Z2, z_tilde=zt)


# ----------------------------------------------------------------------------- fixtures
def _random_gains(rng):
    g = paper_gains(N)
    kw = {k: getattr(g, k) * rng.uniform(0.7, 1.3, N) for k in ("c1", "c2", "c3", "c4", "eps1", "kd1", "kp1", "k1")}
    kw.update(alpha2=rng.uniform(0.85, 0.99, N), alpha3=rng.uniform(0.6, 0.95, N), beta1=rng.uniform(1.0, 1.6, N))
    kw.update({k: getattr(g, k) * rng.uniform(0.7, 1.3) for k in ("rho1", "rho2", "rho3", "rho4", "rho5")})
    kw.update(gamma1=jnp.asarray(1.7), alpha4=jnp.asarray(0.8))
    return g.replace(**{k: jnp.asarray(v) for k, v in kw.items()})


def _hand_state(rng, scale=0.3):
    v = lambda: jnp.asarray(rng.normal(0, scale, N))  # noqa: E731
    return ControllerState(
        int_sig_e1=v(),
        int_sig_z1=v(),
        int_sig_z2_a3=v(),
        int_sig_z2_b1=v(),
        eso=ESOState(z_hat=v(), d_hat=v()),
        delta_hat=jnp.asarray(0.37),
        chi_hat=jnp.asarray(rng.normal(0, 0.5, (2 * N, N))),
        int_sig_phi=v(),
    )


def _inputs(rng):
    e1 = rng.normal(0, 0.2, N)
    e1[3] = 0.0  # one coordinate exactly on the surface
    rest = (rng.normal(0, 0.2, N), rng.normal(0, 1, N), rng.normal(0, 2, N))  # z1, zeta_r_ddot, F
    return ControlInputs(*(jnp.asarray(x) for x in (e1, *rest)))


# ----------------------------------------------------------------------------- gains
def test_paper_gains():
    g = validate_gains(paper_gains())
    assert isinstance(g, Gains) and g.n == N
    for k in PER_COORDINATE_FIELDS:
        assert getattr(g, k).shape == (N,)
    for k in SCALAR_FIELDS:
        assert getattr(g, k).shape == ()
    expect = dict(
        c1=1,
        c2=2,
        c3=3,
        c4=4,
        alpha2=0.95,
        alpha3=0.9,
        beta1=1.1,
        eps1=0.02,
        kd1=2,
        kp1=1,
        k1=2,
        rho1=5,
        rho2=8,
        rho3=6,
        rho4=0.01,
        rho5=5,
        gamma1=1.5,
        alpha4=0.9,
    )
    for k, v in expect.items():
        np.testing.assert_allclose(getattr(g, k), v, rtol=0)
    np.testing.assert_allclose(g.alpha1, 0.95 / 1.05, rtol=1e-15)
    assert float(g.alpha1[0]) == pytest.approx(0.9048, abs=1e-4)
    assert paper_gains(4, dtype=jnp.float32).c1.dtype == jnp.float32
    assert len(jax.tree_util.tree_leaves(g)) == len(PER_COORDINATE_FIELDS) + len(SCALAR_FIELDS)
    assert g.replace(k1=g.k1 * 3).k1[0] == 6.0 and g.k1[0] == 2.0


BAD = [
    ("c1", lambda g: jnp.zeros(N), "(0, inf)"),
    ("c3", lambda g: -g.c3, "(0, inf)"),
    ("c4", lambda g: g.c4.at[7].set(0.0), "(0, inf)"),
    ("kd1", lambda g: -g.kd1, "(0, inf)"),
    ("kp1", lambda g: 0 * g.kp1, "(0, inf)"),
    ("k1", lambda g: -g.k1, "(0, inf)"),
    ("eps1", lambda g: 0 * g.eps1, "(0, inf)"),
    ("rho1", lambda g: jnp.asarray(0.0), "(0, inf)"),
    ("rho2", lambda g: jnp.asarray(-8.0), "(0, inf)"),
    ("rho3", lambda g: jnp.asarray(0.0), "(0, inf)"),
    ("rho4", lambda g: jnp.asarray(-0.01), "(0, inf)"),
    ("rho5", lambda g: jnp.asarray(0.0), "(0, inf)"),
    ("alpha2", lambda g: jnp.ones(N), "(0, 1)"),
    ("alpha3", lambda g: 0 * g.alpha3, "(0, 1)"),
    ("alpha4", lambda g: jnp.asarray(1.2), "(0, 1)"),
    ("beta1", lambda g: 0.9 * jnp.ones(N), "[1, inf)"),
    ("gamma1", lambda g: jnp.asarray(1.0), "(1, inf)"),
    ("c2", lambda g: jnp.ones(N - 1), "length n = 10"),
    ("alpha2", lambda g: jnp.asarray(0.95), "length n = 10"),
    ("rho1", lambda g: jnp.full(N, 5.0), "scalar"),
    ("k1", lambda g: g.k1.at[2].set(jnp.nan), "finite"),
    ("rho3", lambda g: jnp.asarray(jnp.inf), "finite"),
]


@pytest.mark.parametrize("field,bad,msg", BAD, ids=[f"{b[0]}-{i}" for i, b in enumerate(BAD)])
def test_invalid_gains_rejected(field, bad, msg):
    g = paper_gains()
    with pytest.raises(ValueError, match=rf"gains\.{field}\b.*{re.escape(msg)}"):
        validate_gains(g.replace(**{field: bad(g)}))


def test_validate_gains_edges():
    g = paper_gains()
    validate_gains(g.replace(beta1=jnp.ones(N)))  # beta1 = 1 is allowed
    with pytest.raises(ValueError, match=r"gains\.c1 .*length n = 5"):
        validate_gains(g, n=5)
    with pytest.raises(TypeError):
        validate_gains({"c1": 1.0})
    # batched gains (a leading batch axis) pass, tracers are skipped
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, 2 * x]), g)
    validate_gains(
        batch.replace(alpha2=jnp.stack([g.alpha2, g.alpha2]), alpha3=jnp.stack([g.alpha3] * 2), alpha4=jnp.stack([g.alpha4] * 2))
    )
    assert float(jax.jit(lambda gg: validate_gains(gg).c1.sum())(g)) == N


def test_gains_dict_round_trip():
    g = _random_gains(np.random.default_rng(0))
    d = gains_to_dict(g)
    assert set(d) == set(PER_COORDINATE_FIELDS + SCALAR_FIELDS)
    d = json.loads(json.dumps(d))  # plain floats and lists
    assert isinstance(d["rho1"], float) and isinstance(d["c1"], list) and len(d["c1"]) == N
    assert_trees_close(gains_from_dict(d, N), g, rtol=0, atol=0)
    # partial dicts start from the paper gains (or `base`); scalars broadcast
    h = gains_from_dict({"c4": 2.5, "rho5": 1, "k1": [3.0] * N}, N)
    np.testing.assert_array_equal(h.c4, np.full(N, 2.5))
    assert float(h.rho5) == 1.0 and float(h.c3[0]) == 3.0 and float(h.k1[0]) == 3.0
    assert float(gains_from_dict({}, N, base=g).rho2) == float(g.rho2)
    assert gains_from_dict({"c1": 1.0}, 3, base=paper_gains(3, jnp.float32)).c1.dtype == jnp.float32
    with pytest.raises(ValueError, match="'c5'"):
        gains_from_dict({"c5": 1.0}, N)
    with pytest.raises(ValueError, match="alpha1.*alpha2"):
        gains_from_dict({"alpha1": 0.9}, N)
    with pytest.raises(ValueError, match=r"gains\.c2 .*length n = 10"):
        gains_from_dict({"c2": [1.0, 2.0]}, N)
    with pytest.raises(ValueError, match=r"gains\.gamma1 .*\(1, inf\)"):
        gains_from_dict({"gamma1": 0.5}, N)
    with pytest.raises(ValueError, match=r"gains\.rho1"):
        gains_from_dict({"rho1": "five"}, N)


# ----------------------------------------------------------------------------- surfaces
def test_surfaces():
    rng = np.random.default_rng(1)
    c1, c2, c3, c4, i1, i2, i3, i4, e1, z1 = (rng.normal(size=N) for _ in range(10))
    a1, a2 = rng.uniform(0.8, 1.0, N), rng.uniform(0.8, 1.0, N)
    Z0 = z0(c1, c2, i1, i2)
    np.testing.assert_allclose(Z0, c1 * i1 + c2 * i2, rtol=1e-14)
    Z2 = z2(z1, Z0)
    np.testing.assert_allclose(Z2, z1 + c1 * i1 + c2 * i2, rtol=1e-14)
    np.testing.assert_allclose(s(Z2, c3, c4, i3, i4), Z2 + c3 * i3 + c4 * i4, rtol=1e-14)
    np.testing.assert_allclose(z0_dot(c1, c2, e1, z1, a1, a2), c1 * np_sig(e1, a1) + c2 * np_sig(z1, a2), rtol=1e-14)
    np.testing.assert_allclose(
        z0_dot(c1, c2, e1, z1, a1, a2, smooth=True, delta=1e-12), c1 * np_sig(e1, a1) + c2 * np_sig(z1, a2), rtol=1e-9
    )


# ----------------------------------------------------------------------------- controllers
def test_make_controller_rejects_unknown_case():
    for bad in (0, 5, -1, "4", None, True, 2.5):
        with pytest.raises(ValueError, match=r"case = .*allowed values are \(1, 2, 3, 4\)"):
            make_controller(bad)
    with pytest.raises(ValueError, match="sat_mode"):
        make_controller(4, sat_mode="tanh")
    assert CASES == (1, 2, 3, 4)
    assert all(isinstance(make_controller(c), Controller) for c in CASES)


def test_init_is_zero_and_shared():
    g = paper_gains()
    states = [make_controller(c).init(g, N) for c in CASES]
    for st in states:
        assert isinstance(st, ControllerState)
        assert st.chi_hat.shape == (2 * N, N) and st.delta_hat.shape == () and st.eso.z_hat.shape == (N,)
        assert all(not np.any(x) for x in jax.tree_util.tree_leaves(st))
        assert jax.tree_util.tree_structure(st) == jax.tree_util.tree_structure(states[0])
    assert make_controller(1).init(g, N, jnp.float32).int_sig_e1.dtype == jnp.float32


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("sat_mode", ["paper", "continuous"])
def test_dynamics_match_equations(case, sat_mode):
    rng = np.random.default_rng(10 * case + (sat_mode == "paper"))
    ctl = make_controller(case, sat_mode=sat_mode)
    dyn = jax.jit(ctl.dynamics)
    for g in (paper_gains(), _random_gains(rng)):
        st, inp = _hand_state(rng), _inputs(rng)
        u, st_dot, aux = dyn(g, st, inp)
        u_ref, st_ref, aux_ref = reference(case, g, st, inp, sat_mode)
        np.testing.assert_allclose(u, u_ref, rtol=1e-12, atol=1e-12)
        assert_trees_close(st_dot, st_ref)
        for k in ("s", "z2", "z_tilde"):
            np.testing.assert_allclose(getattr(aux, k), aux_ref[k], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(aux.d_hat, st.eso.d_hat, rtol=0)
        assert float(aux.delta_hat) == float(st.delta_hat)
        # the robust term is what the control law subtracts
        phi = np.concatenate([np.asarray(aux.s), np.asarray(st.int_sig_phi)])
        u_r_ref = float(st.delta_hat) * np.sign(aux.s) if case <= 2 else np.asarray(st.chi_hat).T @ phi
        np.testing.assert_allclose(aux.u_r, u_r_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("case", CASES)
def test_smooth_mode_approaches_paper_law(case):
    """With vanishing widths (1e-12) the smooth surrogates give the law with the continuous
    sat, to the surrogates' own error: the smooth 1-norm is |x| - delta + O(delta^2 / |x|)
    per element, so the adaptive laws move by at most N delta times a gain (<= 5 here), i.e.
    5e-11; smooth sig and sign differ by O(delta^2 / x^2), nothing at arguments that are 0 or
    far above delta (e1 and z1 here are 0 or above 1e-3, the state's terms O(0.1))."""
    rng = np.random.default_rng(case)
    g, st, inp = paper_gains(), _hand_state(rng), _inputs(rng)
    u_c, dot_c, _ = make_controller(case, sat_mode="continuous").dynamics(g, st, inp)
    # e1[3] = 0 exactly: the smooth and paper sig agree there (both 0)
    u_s, dot_s, _ = make_controller(case, smooth=True, delta=1e-12, width=1e-12).dynamics(g, st, inp)
    nonzero = np.concatenate([np.abs(np.asarray(x)) for x in (inp.e1, inp.z1)])
    assert np.all((nonzero == 0) | (nonzero > 1e-3))
    np.testing.assert_allclose(u_s, u_c, rtol=1e-12, atol=1e-10)
    assert_trees_close(dot_s, dot_c, rtol=1e-12, atol=1e-10)
    # with the default widths the surrogate is close, not equal
    u_d, _, _ = make_controller(case, smooth=True).dynamics(g, st, inp)
    assert 0 < np.max(np.abs(np.asarray(u_d) - np.asarray(u_c))) < 0.5


def test_jit_vmap_over_gains_and_switch_over_cases():
    rng = np.random.default_rng(7)
    gs = [paper_gains(), _random_gains(rng), _random_gains(rng)]
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *gs)
    st, inp = _hand_state(rng), _inputs(rng)
    ctls = [make_controller(c) for c in CASES]
    for ctl in ctls:
        out = jax.jit(jax.vmap(ctl.dynamics, (0, None, None)))(batch, st, inp)
        for i, g in enumerate(gs):
            assert_trees_close(jax.tree_util.tree_map(lambda x, i=i: x[i], out), ctl.dynamics(g, st, inp))
    # one state structure: lax.switch (and vmap over the case index) across the four cases
    switched = jax.jit(jax.vmap(lambda i: jax.lax.switch(i, [c.dynamics for c in ctls], gs[1], st, inp)))(jnp.arange(4))
    for i, ctl in enumerate(ctls):
        assert_trees_close(jax.tree_util.tree_map(lambda x, i=i: x[i], switched), ctl.dynamics(gs[1], st, inp))


@pytest.mark.parametrize("smooth", [False, True])
def test_gradients_finite_on_the_surface(smooth):
    """d(u, state_dot)/d(gains, state) is finite at e1 = z1 = 0 exactly (zero state and hand
    state), and it is the derivative: along random directions of (gains, state) (each gain
    moved in proportion to its value) it agrees with central differences within their error
    estimate (`conftest.central_difference`). The smooth forms are smooth at the surface and
    are checked there; the paper forms (sig, sign, sat: kinks at 0, a jump at |z~| = eps) are
    checked at a generic point, where no kink lies within the step."""
    rng = np.random.default_rng(3)
    g = paper_gains()
    zero = jnp.zeros(N)
    inp = ControlInputs(e1=zero, z1=zero, zeta_r_ddot=jnp.asarray(rng.normal(size=N)), F=jnp.asarray(rng.normal(size=N)))
    ctls = [make_controller(c, smooth=smooth) for c in CASES]
    w = jnp.asarray(rng.normal(size=N))

    def objective(gains, st, inp):
        total = 0.0
        for ctl in ctls:
            u, st_dot, _ = ctl.dynamics(gains, st, inp)
            total = total + jnp.dot(w, u) + sum(jnp.sum(x) for x in jax.tree_util.tree_leaves(st_dot))
        return total

    value_and_grad = jax.jit(jax.value_and_grad(objective, argnums=(0, 1)))
    # all-zero state: z2 = s = z~ = 0 too, every sig, sign, sat and norm at exactly 0
    st0 = ctls[0].init(g, N)
    _, (g_gains, g_state) = value_and_grad(g, st0, inp)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves((g_gains, g_state)))
    assert np.any(np.asarray(g_state.eso.d_hat) != 0)
    # hand-built state with e1 = z1 = 0 and zero z0 integrals (z2 = 0, s != 0 for case 4)
    st1 = _hand_state(rng)._replace(int_sig_e1=zero, int_sig_z1=zero)
    _, (g_gains, g_state) = value_and_grad(g, st1, inp)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves((g_gains, g_state)))
    for k in ("k1", "c3", "c4", "rho1", "rho3", "rho4", "rho5"):
        assert np.any(np.asarray(getattr(g_gains, k)) != 0), k

    points = [(st0, inp), (st1, inp)] if smooth else [(_hand_state(rng), _inputs(rng)._replace(e1=jnp.asarray(rng.normal(0, 0.2, N))))]
    for k, (st, at_inp) in enumerate(points):
        val, grads = value_and_grad(g, st, at_inp)
        dirs = [
            (
                jax.tree_util.tree_map(lambda x: np.asarray(x) * rng.normal(size=np.shape(x)), g),
                jax.tree_util.tree_map(lambda x: 0.1 * rng.normal(size=np.shape(x)), st),
            )
            for _ in range(4)
        ]
        ad = [
            sum(float(np.sum(np.asarray(a) * b)) for a, b in zip(jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(d)))
            for d in dirs
        ]
        # step 1e-5 at the surface: the state moves by ~1e-6, well inside the smooth width 1e-3
        cd = central_difference(
            lambda p, at_inp=at_inp: float(objective(*p, at_inp)), (g, st), dirs, 1e-5 if smooth else 1e-4, f0=float(val)
        )
        assert_matches_central_difference([f"point {k} direction {j}" for j in range(4)], ad, cd)
