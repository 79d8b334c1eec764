"""Dynamics: SPD mass matrix, power balance, Euler-Lagrange agreement, energy, net weight."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CONFIGS, MODELS, SIX, assert_matches_central_difference, central_difference, three_joint_arm
from conftest import random_state as _state

from uvms_jax import dynamics as D
from uvms_jax import kinematics as K
from uvms_jax._params import paper_params


@pytest.mark.parametrize("name", MODELS)
def test_mass_matrix_is_kinetic_energy_hessian(name):
    """M_zeta is the zeta_dot-Hessian of the kinetic energy computed from the frame motion
    (rigid bodies and Morison added mass, `_lagrangian_energies`), hence SPD; and
    `kinetic_energy` is that energy."""
    p = MODELS[name]
    T, _ = _lagrangian_energies(p)

    @jax.jit
    def f(z, zd):
        return D.mass_matrix(p, z), jax.hessian(T, argnums=1)(z, zd), T(z, zd), D.kinetic_energy(p, z, zd)

    for seed in range(3):
        z, zd = _state(p, seed)
        M, H, T_ind, T_pkg = map(np.asarray, f(z, zd))
        np.testing.assert_allclose(M, H, rtol=1e-10, atol=1e-10 * np.abs(H).max())
        np.testing.assert_allclose(T_pkg, T_ind, rtol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("name", MODELS)
def test_power_balance(name):
    """zeta_dot^T (M_dot - 2 C) zeta_dot = 0 for rigid body plus added mass (Eq. 13)."""
    p = MODELS[name]

    @jax.jit
    def f(z, zd):
        c = D.bias_forces(p, z, zd).coriolis
        Mdot = jax.jvp(lambda z: D.mass_matrix(p, z), (z,), (zd,))[1]
        return zd @ c, 0.5 * zd @ Mdot @ zd, D.mass_matrix(p, z)

    for seed in range(3):
        z, zd = _state(p, 10 + seed)
        lhs, rhs, M = f(z, zd)
        assert abs(lhs - rhs) <= 1e-10 * (1 + abs(rhs))
        assert abs(rhs) > 1e-6 * abs(zd @ M @ zd)  # the check is not vacuous


def _segments(p):
    """Every link segment from the DH table (NOTES.md), independent of the package, as
    arrays over the 2n segments: link index, centroid in the link frame, unit axis, length,
    radius, mass and inertia about the centroid (solid cylinder)."""
    arm = p.arm
    n = arm.n_joints
    a_next = np.concatenate([np.asarray(arm.a)[1:], [0.0]])
    d = np.asarray(arm.d)
    r = np.repeat(np.asarray(arm.link_radius), 2)
    link = np.repeat(np.arange(n), 2)
    c = np.zeros((2 * n, 3))
    c[0::2, 2], c[1::2, 0] = -d / 2, a_next / 2
    e = np.tile(np.array([[0, 0, 1.0], [1.0, 0, 0]]), (n, 1))
    L = np.stack([np.abs(d), np.abs(a_next)], 1).reshape(-1)
    m = np.repeat(np.broadcast_to(np.asarray(arm.density), (n,)), 2) * math.pi * r**2 * L
    eeT = e[:, :, None] * e[:, None, :]
    inertia = (m * (3 * r**2 + L**2) / 12)[:, None, None] * (np.eye(3) - eeT) + (m * r**2 / 2)[:, None, None] * eeT
    return link, c, e, L, r, m, inertia


def _vee(W):
    return jnp.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)


def _motion(p, z, zd):
    """Frames and their time derivatives along zd by forward-mode AD of the kinematics."""

    def poses(z):
        k = K.forward_kinematics(p, z)
        return k.I_R_v, k.eta[:3], k.I_R_i, k.I_p_i

    return jax.jvp(poses, (z,), (zd,))


def _lagrangian_energies(p):
    """Independent kinetic and potential energies from the frame motion alone.

    Every body's kinetic energy is 0.5 m |v_c|^2 + 0.5 w^T I_c w with v_c from the time
    derivative of the centre of mass position and w from R^T R_dot, both by AD of the
    forward kinematics, and each link cylinder's inertia about its own centroid. With the
    fluid on, the added mass adds 0.5 nu^T diag(-added_mass) nu for the vehicle (body twist
    nu) and, per link segment, the Morison strip energy 0.5 C_M rho pi r^2 times the integral
    of |v_n|^2 along it: with the normal velocity a + s b of the centroid (a) and of the
    rotation (b = w x e), 0.5 m_a (L |a|^2 + L^3 / 12 |b|^2). The potential energy adds the
    vehicle's buoyancy at r_b and each segment's rho V g at its centroid.
    """
    veh, fl = p.vehicle, p.fluid_params
    link, c, e, L, r, m, inertia = _segments(p)
    rho = float(fl.density) if p.fluid else 0.0
    m_a = rho * float(fl.added_mass_coefficient) * math.pi * r**2
    Pn = np.eye(3) - e[:, :, None] * e[:, None, :]

    def T(z, zd):
        (Rv, _, Ri, _), (Rvd, ovd, Rid, oid) = _motion(p, z, zd)
        w = _vee(Rv.T @ Rvd)
        vg = ovd + Rvd @ veh.r_g
        E = 0.5 * veh.mass * vg @ vg + 0.5 * w @ (jnp.asarray(veh.inertia) * w)
        vc = oid[link] + jnp.einsum("sab,sb->sa", Rid[link], c)  # centroid velocities, earth
        wi = _vee(jnp.einsum("sba,sbc->sac", Ri[link], Rid[link]))  # body angular velocities
        E = E + jnp.sum(0.5 * m * jnp.sum(vc**2, -1) + 0.5 * jnp.einsum("sa,sab,sb->s", wi, inertia, wi))
        if p.fluid:
            nu = jnp.concatenate([Rv.T @ ovd, w])
            E = E - 0.5 * nu @ (jnp.asarray(veh.added_mass) * nu)
            a = jnp.einsum("sab,scb,sc->sa", Pn, Ri[link], vc)  # normal centroid velocity, link frame
            b = jnp.cross(wi, e)
            E = E + jnp.sum(0.5 * m_a * (L * jnp.sum(a**2, -1) + L**3 / 12 * jnp.sum(b**2, -1)))
        return E

    def U(z):
        (Rv, ov, Ri, oi), _ = _motion(p, z, jnp.zeros_like(z))
        W = veh.mass * fl.gravity
        E = -W * (ov + Rv @ veh.r_g)[2]
        if p.fluid:
            E = E + veh.buoyancy_ratio * W * (ov + Rv @ veh.r_b)[2]
        zc = oi[link, 2] + jnp.einsum("sb,sb->s", Ri[link, 2], c)
        return E - jnp.sum((m - rho * math.pi * r**2 * L) * fl.gravity * zc)

    return T, U


def _rayleigh(p):
    """Independent dissipation function R(zeta, w) with D zeta_dot = dR/dw at w.

    Vehicle: -sum_k (X_k nu_k^2 / 2 + X_k|k| |nu_k|^3 / 3) over the body twist nu. Links: the
    cross-flow drag per metre 0.5 rho C_D (2 r) |v_n| v_n is the w-gradient of
    0.5 rho C_D (2 r) |v_n|^3 / 3, integrated along each segment with Gauss-Legendre points
    (`n_quad`), the point velocities from AD of the forward kinematics.
    """
    veh, fl = p.vehicle, p.fluid_params
    link, c, e, L, r, _, _ = _segments(p)
    xi, wq = np.polynomial.legendre.leggauss(p.n_quad)
    pts = c[:, None, :] + 0.5 * L[:, None, None] * xi[None, :, None] * e[:, None, :]  # (S, Q, 3)
    coef = 0.5 * float(fl.density) * float(fl.drag_coefficient) * 2 * r[:, None] * 0.5 * L[:, None] * wq

    def R(z, w):
        (Rv, _, Ri, _), (Rvd, ovd, Rid, oid) = _motion(p, z, w)
        nu = jnp.concatenate([Rv.T @ ovd, _vee(Rv.T @ Rvd)])
        E = -jnp.sum(jnp.asarray(veh.linear_damping) * nu**2 / 2 + jnp.asarray(veh.quadratic_damping) * jnp.abs(nu) ** 3 / 3)
        if not p.fluid:
            return E
        v = oid[link][:, None] + jnp.einsum("sab,sqb->sqa", Rid[link], pts)  # point velocities, earth
        v = jnp.einsum("sba,sqb->sqa", Ri[link], v)  # in the link frame
        v_n = v - jnp.sum(v * e[:, None], -1, keepdims=True) * e[:, None]
        return E + jnp.sum(coef * jnp.sum(v_n**2, -1) ** 1.5 / 3)

    return R


@pytest.mark.parametrize("name", ["vacuum", "three_joints_six_dof_vacuum"])
def test_matches_euler_lagrange(name):
    p = CONFIGS["vacuum"] if name == "vacuum" else three_joint_arm(paper_params(vehicle_dofs=SIX, fluid=False))
    T, U = _lagrangian_energies(p)

    @jax.jit
    def euler_lagrange(z, zd):
        M_el = jax.hessian(T, argnums=1)(z, zd)
        dTdzd = lambda z, zd: jax.grad(T, argnums=1)(z, zd)
        # c = d/dt(dT/dzd) - dT/dz with zeta_ddot = 0
        c_el = jax.jvp(lambda z: dTdzd(z, zd), (z,), (zd,))[1] - jax.grad(T, argnums=0)(z, zd)
        return M_el, c_el, jax.grad(U)(z)

    terms_fn = jax.jit(lambda z, zd: D.dynamics_terms(p, z, zd))
    grad_potential = jax.jit(jax.grad(lambda z: D.potential_energy(p, z)))
    for seed in range(3):
        z, zd = _state(p, 20 + seed)
        M_el, c_el, g_el = euler_lagrange(z, zd)
        terms = terms_fn(z, zd)
        np.testing.assert_allclose(terms.mass_matrix, M_el, atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(terms.bias.coriolis, c_el, atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(terms.bias.restoring, g_el, atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(terms.bias.restoring, grad_potential(z), atol=1e-9)


def test_restoring_matches_potential_with_fluid():
    p = paper_params(vehicle_dofs=SIX)
    z, _ = _state(p, 3)
    both = jax.jit(lambda z: (D.bias_forces(p, z, jnp.zeros(p.n_dof)).restoring, jax.grad(lambda z: D.potential_energy(p, z))(z)))
    np.testing.assert_allclose(*both(z), atol=1e-9)


def test_arm_net_weight_in_water():
    """Heave force to hold the arm = (rho_link - rho_water) g pi r^2 * 2.99 m (about 341 N)."""
    p = paper_params()
    z0 = jnp.asarray(K.solve_ik(p, K.PAPER_X_E0, K.PAPER_Q0_GUESS))
    G = D.bias_forces(p, z0, jnp.zeros(10)).restoring
    expected = (2700 - 1025.9) * 9.81 * math.pi * 0.047**2 * 2.99
    assert abs(-G[2] - expected) < 1e-13 * expected  # the same sum: rounding, 12 segments
    assert 335.0 < -G[2] < 345.0  # NOTES.md: about 338-341 N
    # In vacuum nothing floats: the arm's full weight plus the vehicle's (180 kg).
    Gv = D.bias_forces(p.replace(fluid=False), z0, jnp.zeros(10)).restoring
    np.testing.assert_allclose(-Gv[2], (2700 * math.pi * 0.047**2 * 2.99 + 180.0) * 9.81, rtol=1e-9)


def test_damping_dissipates_and_current_enters_as_relative_velocity():
    p = paper_params(vehicle_dofs=SIX)
    for seed in range(3):
        z, zd = _state(p, 30 + seed)
        dmp = D.bias_forces(p, z, zd).damping
        assert zd @ dmp > 0
    # Moving with the current: no damping at all.
    vc = D.current_velocity(p)
    np.testing.assert_allclose(D.bias_forces(p, z, vc, current=True).damping, 0.0, atol=1e-12)
    assert np.abs(D.bias_forces(p, z, vc, current=False).damping).max() > 1.0


def test_link_drag_matches_closed_form():
    """A single horizontal link translating normal to its axis: F = 0.5 rho C_D 2r L v^2."""
    p = paper_params(vehicle_dofs=SIX)
    p = p.replace(vehicle=p.vehicle.replace(linear_damping=jnp.zeros(6), quadratic_damping=jnp.zeros(6)))
    z = jnp.zeros(p.n_dof)
    v = 0.7
    zd = jnp.zeros(p.n_dof).at[2].set(v)  # heave: normal to every link of the q = 0 arm? check via geometry
    # Link axes at q = 0 in the earth frame:
    kin = K.forward_kinematics(p, z)
    geom = D.link_geometry(p)
    expected = 0.0
    for i in range(p.n_joints):
        for s in range(2):
            e = kin.I_R_i[i] @ geom.axis[i, s]
            vn = np.array([0, 0, v]) - (np.array([0, 0, v]) @ e) * e
            expected += 0.5 * 1025.9 * 1.05 * 2 * 0.047 * float(geom.length[i, s]) * np.linalg.norm(vn) * vn[2]
    np.testing.assert_allclose(D.bias_forces(p, z, zd).damping[2], expected, rtol=1e-10)


def test_energy_conserved_without_dissipation():
    """Drag, current, gravity and input off: 10 s free motion keeps the kinetic energy, and
    what it loses is RK4's error: doubling the step (2e-3 to 4e-3 s) multiplies the largest
    drift by about 2^4 = 16 (at least 8 is asserted), which an energy exchange by a term of
    the model, independent of the step, would not do."""
    p = paper_params(vehicle_dofs=SIX)
    p = p.replace(
        vehicle=p.vehicle.replace(linear_damping=jnp.zeros(6), quadratic_damping=jnp.zeros(6)),
        fluid_params=p.fluid_params.replace(drag_coefficient=jnp.asarray(0.0), current=jnp.zeros(3), gravity=jnp.asarray(0.0)),
    )
    from uvms_jax.integrators import rk4_step

    z, zd = _state(p, 5)
    zd = 0.5 * zd
    E0 = D.kinetic_energy(p, z, zd)

    def f(t, y):
        z, zd = y
        return zd, D.forward_dynamics(p, z, zd, jnp.zeros_like(zd), true_plant=False)

    def drift(h):
        def body(y, t):
            y = rk4_step(f, t, y, h)
            return y, D.kinetic_energy(p, *y)

        _, E = jax.jit(lambda y: jax.lax.scan(body, y, jnp.arange(round(10 / h)) * h))((z, zd))
        return np.max(np.abs(np.asarray(E) - E0)) / E0

    fine, coarse = drift(2e-3), drift(4e-3)
    assert fine < 1e-6, fine
    assert coarse > 8 * fine, (coarse, fine)


def test_true_plant_scaling():
    """The true plant's M, D and G (Eq. 17) are the uncertainty scales times independent
    computations: the frame-motion kinetic energy (2 T = zeta_dot^T M zeta_dot on more
    velocities than M has entries), the gradient of the dissipation function at the
    current-relative velocity, the gradient of the potential energy; and forward_dynamics
    solves the true plant. Each scale differs, so a scale applied to the wrong term fails.
    (The Coriolis scale: tests/test_fluid.py.)"""
    p = paper_params(vehicle_dofs=SIX)
    p = p.replace(
        uncertainty=p.uncertainty.replace(
            mass=jnp.asarray(1.3), coriolis=jnp.asarray(0.7), damping=jnp.asarray(1.9), restoring=jnp.asarray(1.15)
        ),
        fluid_params=p.fluid_params.replace(current=jnp.asarray([0.2, -0.1, 0.15])),
    )
    T, U = _lagrangian_energies(p)
    R = _rayleigh(p)
    vc = D.current_velocity(p)
    N = p.n_dof
    rng = np.random.default_rng(0)
    tau = jnp.asarray(rng.normal(size=N))
    V = jnp.asarray(rng.normal(size=(N * (N + 1) // 2 + 10, N)))  # determines a symmetric M

    @jax.jit
    def f(z, zd):
        refs = jax.vmap(lambda v: 2 * T(z, v))(V), jax.grad(R, argnums=1)(z, zd - vc), jax.grad(U)(z)
        return D.plant_terms(p, z, zd, true_plant=True), refs, D.forward_dynamics(p, z, zd, tau)

    for seed in range(2):
        z, zd = _state(p, 40 + seed)
        tru, (two_T, dmp_ind, G_ind), acc = f(z, zd)
        quad = jnp.einsum("ki,ij,kj->k", V, tru.mass_matrix, V)
        np.testing.assert_allclose(quad, 1.3 * two_T, rtol=1e-10)
        np.testing.assert_allclose(tru.bias.damping, 1.9 * dmp_ind, rtol=1e-10, atol=1e-10 * np.abs(dmp_ind).max())
        np.testing.assert_allclose(tru.bias.restoring, 1.15 * G_ind, rtol=1e-10, atol=1e-10 * np.abs(G_ind).max())
        np.testing.assert_allclose(tru.mass_matrix @ acc + tru.bias.total(), tau, atol=1e-9)


def test_jit_vmap_grad():
    """vmap of the mass matrix equals one call per state; the gradient of the kinetic energy
    in the link radii (through the links' mass, inertia and added mass) is finite and is the
    derivative: central differences (each radius moved by 1e-4 and 5e-5 of itself) agree
    within their error estimate (`conftest.central_difference`)."""
    p = paper_params()
    zs = jnp.asarray(np.random.default_rng(0).normal(size=(8, 10)))
    M = jax.jit(jax.vmap(lambda z: D.mass_matrix(p, z)))(zs)
    np.testing.assert_allclose(M[3], D.mass_matrix(p, zs[3]), rtol=1e-12, atol=1e-10)
    # Gradient of an energy with respect to a physical parameter (the link radius).
    energy = jax.jit(lambda r: D.kinetic_energy(p.replace(arm=p.arm.replace(link_radius=r)), zs[0], zs[1]))
    r0 = np.asarray(p.arm.link_radius)
    g = np.asarray(jax.jit(jax.grad(energy))(jnp.asarray(r0)))
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0
    cd = central_difference(lambda r: float(energy(jnp.asarray(r))), r0, list(np.diag(r0)), 1e-4)
    assert_matches_central_difference("dT / d log link radius", g * r0, cd, scale=np.abs(cd.value).max())
