"""Dynamics: SPD mass matrix, power balance, Euler-Lagrange agreement, energy, net weight."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uvms_jax import dynamics as D
from uvms_jax import kinematics as K
from uvms_jax._params import ArmParams, paper_params

SIX = ("x", "y", "z", "phi", "theta", "psi")


def _three_joint(p):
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
    "three_joints_six_dof": _three_joint(paper_params(vehicle_dofs=SIX)),
    "vacuum": paper_params(vehicle_dofs=SIX, fluid=False),
}


def _state(p, seed):
    rng = np.random.default_rng(seed)
    z = rng.uniform(-1.0, 1.0, p.n_dof)
    for k, name in enumerate(p.vehicle_dofs):
        if name in ("phi", "theta"):
            z[k] *= 0.5
    return jnp.asarray(z), jnp.asarray(rng.normal(size=p.n_dof))


@pytest.mark.parametrize("name", CONFIGS)
def test_mass_matrix_spd(name):
    p = CONFIGS[name]
    mm = jax.jit(lambda z: D.mass_matrix(p, z))
    for seed in range(5):
        z, _ = _state(p, seed)
        M = np.asarray(mm(z))
        np.testing.assert_allclose(M, M.T, atol=1e-10)
        assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("name", CONFIGS)
def test_power_balance(name):
    """zeta_dot^T (M_dot - 2 C) zeta_dot = 0 for rigid body plus added mass (Eq. 13)."""
    p = CONFIGS[name]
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


def _lagrangian_energies(p):
    """Independent kinetic and potential energies (fluid off) from the frame motion alone.

    Every body's kinetic energy is 0.5 m |v_c|^2 + 0.5 w^T I_c w with v_c from the time
    derivative of the centre of mass position and w from R_dot R^T, both by AD of the
    forward kinematics, and each link cylinder's inertia about its own centroid.
    """
    veh, arm, fl = p.vehicle, p.arm, p.fluid_params
    n = arm.n_joints
    a_next = np.concatenate([np.asarray(arm.a)[1:], [0.0]])
    d = np.asarray(arm.d)
    r = np.asarray(arm.link_radius)
    segs = []  # (link, centroid in frame, axis, mass, I_c)
    for i in range(n):
        for c, e, L in (([0, 0, -d[i] / 2], [0, 0, 1.0], abs(d[i])), ([a_next[i] / 2, 0, 0], [1.0, 0, 0], abs(a_next[i]))):
            m = float(arm.density) * math.pi * r[i] ** 2 * L
            e = np.asarray(e)
            I = m * (3 * r[i] ** 2 + L**2) / 12 * (np.eye(3) - np.outer(e, e)) + m * r[i] ** 2 / 2 * np.outer(e, e)
            segs.append((i, np.asarray(c, float), m, I))

    def poses(z):
        k = K.forward_kinematics(p, z)
        return k.I_R_v, k.eta[:3], k.I_R_i, k.I_p_i

    def T(z, zd):
        (Rv, ov, Ri, oi), (Rvd, ovd, Rid, oid) = jax.jvp(poses, (z,), (zd,))
        W = Rv.T @ Rvd
        w = jnp.array([W[2, 1], W[0, 2], W[1, 0]])
        vg = ovd + Rvd @ veh.r_g
        Ig = jnp.diag(veh.inertia)
        E = 0.5 * veh.mass * vg @ vg + 0.5 * w @ Ig @ w
        for i, c, m, I in segs:
            vc = oid[i] + Rid[i] @ c
            Wi = Ri[i].T @ Rid[i]
            wi = jnp.array([Wi[2, 1], Wi[0, 2], Wi[1, 0]])
            E = E + 0.5 * m * vc @ vc + 0.5 * wi @ I @ wi
        return E

    def U(z):
        Rv, ov, Ri, oi = poses(z)
        E = -veh.mass * fl.gravity * (ov + Rv @ veh.r_g)[2]
        for i, c, m, I in segs:
            E = E - m * fl.gravity * (oi[i] + Ri[i] @ c)[2]
        return E

    return T, U


@pytest.mark.parametrize("name", ["vacuum", "three_joints_six_dof_vacuum"])
def test_matches_euler_lagrange(name):
    p = CONFIGS["vacuum"] if name == "vacuum" else _three_joint(paper_params(vehicle_dofs=SIX, fluid=False))
    T, U = _lagrangian_energies(p)

    @jax.jit
    def euler_lagrange(z, zd):
        M_el = jax.hessian(T, argnums=1)(z, zd)
        dTdzd = lambda z, zd: jax.grad(T, argnums=1)(z, zd)
        # c = d/dt(dT/dzd) - dT/dz with zeta_ddot = 0
        c_el = jax.jvp(lambda z: dTdzd(z, zd), (z,), (zd,))[1] - jax.grad(T, argnums=0)(z, zd)
        return M_el, c_el, jax.grad(U)(z)

    terms_fn = jax.jit(lambda z, zd: D.dynamics_terms(p, z, zd))
    for seed in range(3):
        z, zd = _state(p, 20 + seed)
        M_el, c_el, g_el = euler_lagrange(z, zd)
        terms = terms_fn(z, zd)
        np.testing.assert_allclose(terms.mass_matrix, M_el, atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(terms.bias.coriolis, c_el, atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(terms.bias.restoring, g_el, atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(terms.bias.restoring, jax.grad(lambda z: D.potential_energy(p, z))(z), atol=1e-9)


def test_restoring_matches_potential_with_fluid():
    p = paper_params(vehicle_dofs=SIX)
    z, _ = _state(p, 3)
    np.testing.assert_allclose(D.bias_forces(p, z, jnp.zeros(p.n_dof)).restoring,
                               jax.grad(lambda z: D.potential_energy(p, z))(z), atol=1e-9)


def test_arm_net_weight_in_water():
    """Heave force to hold the arm = (rho_link - rho_water) g pi r^2 * 2.99 m (about 341 N)."""
    p = paper_params()
    z0 = jnp.asarray(K.solve_ik(p, K.PAPER_X_E0, K.PAPER_Q0_GUESS))
    G = D.bias_forces(p, z0, jnp.zeros(10)).restoring
    expected = (2700 - 1025.9) * 9.81 * math.pi * 0.047**2 * 2.99
    assert abs(-G[2] - expected) < 1e-6 * expected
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
    """Drag, current, gravity and input off: 10 s free motion keeps the kinetic energy."""
    p = paper_params(vehicle_dofs=SIX)
    p = p.replace(
        vehicle=p.vehicle.replace(linear_damping=jnp.zeros(6), quadratic_damping=jnp.zeros(6)),
        fluid_params=p.fluid_params.replace(drag_coefficient=jnp.asarray(0.0), current=jnp.zeros(3), gravity=jnp.asarray(0.0)),
    )
    from uvms_jax.integrators import rk4_step

    z, zd = _state(p, 5)
    zd = 0.5 * zd
    h = 2e-3

    def f(t, y):
        z, zd = y
        return zd, D.forward_dynamics(p, z, zd, jnp.zeros_like(zd), true_plant=False)

    def body(y, t):
        y = rk4_step(f, t, y, h)
        return y, D.kinetic_energy(p, *y)

    E0 = D.kinetic_energy(p, z, zd)
    _, E = jax.jit(lambda y: jax.lax.scan(body, y, jnp.arange(int(10 / h)) * h))((z, zd))
    drift = np.max(np.abs(np.asarray(E) - E0)) / E0
    assert drift < 1e-6, drift


def test_true_plant_scaling():
    p = paper_params()
    z, zd = _state(p, 2)
    nom = D.plant_terms(p, z, zd, true_plant=False)
    tru = D.plant_terms(p, z, zd, true_plant=True)
    np.testing.assert_allclose(tru.mass_matrix, 1.1 * nom.mass_matrix, rtol=1e-12)
    np.testing.assert_allclose(tru.bias.restoring, 1.1 * nom.bias.restoring, rtol=1e-12)
    rel = D.dynamics_terms(p, z, zd - D.current_velocity(p)).bias
    np.testing.assert_allclose(tru.bias.damping, 1.1 * rel.damping, rtol=1e-12)
    tau = jnp.asarray(np.random.default_rng(0).normal(size=10))
    acc = D.forward_dynamics(p, z, zd, tau)
    np.testing.assert_allclose(tru.mass_matrix @ acc + tru.bias.total(), tau, atol=1e-9)


def test_jit_vmap_grad():
    p = paper_params()
    zs = jnp.asarray(np.random.default_rng(0).normal(size=(8, 10)))
    M = jax.jit(jax.vmap(lambda z: D.mass_matrix(p, z)))(zs)
    np.testing.assert_allclose(M[3], D.mass_matrix(p, zs[3]), rtol=1e-12, atol=1e-10)
    # Gradient of an energy with respect to a physical parameter (the link radius).
    g = jax.grad(lambda r: D.kinetic_energy(p.replace(arm=p.arm.replace(link_radius=r)), zs[0], zs[1]))(p.arm.link_radius)
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0
