"""Hydrodynamics of the links and the vehicle against closed forms (Morison strip theory).

A two-joint arm with parallel vertical joint axes makes every link segment either vertical
or horizontal, so the added mass, buoyancy and drag of each segment have hand-derived
closed forms: link 1 is a vertical 0.3 m segment on joint axis 1 plus a 0.8 m horizontal one
along x_1, link 2 a vertical 0.2 m segment on joint axis 2, 0.8 m from joint axis 1. The
vehicle's own damping is zeroed where the links' drag is checked. Fluid on minus fluid off
isolates the added mass (in M) and the buoyancy (in G).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uvms_jax as uv

RHO, C_M, C_D, GRAV = 1025.9, 0.8, 1.05, 9.81
RADIUS = 0.05
BASE = np.array([0.5, 0.1, 0.2])
M_A = RHO * C_M * math.pi * RADIUS**2  # Morison added mass per metre, kg/m
C_DRAG = 0.5 * RHO * C_D * 2 * RADIUS  # cross-flow drag per metre, N s^2/m^3
# One compiled function each, shared by every test (the parameters are arguments).
MASS_MATRIX = jax.jit(uv.mass_matrix)
BIAS_FORCES = jax.jit(uv.bias_forces, static_argnames="current")
VEHICLE_ADDED = np.array([10.0, 110.0, 80.0, 10.0, 10.0, 10.0])  # -X_udot, ..., -N_rdot
FOUR = ("x", "y", "z", "psi")
SIX = ("x", "y", "z", "phi", "theta", "psi")


def _two_joint(fluid=True, n_quad=6, vehicle_dofs=FOUR):
    p = uv.paper_params(vehicle_dofs=vehicle_dofs, fluid=fluid, n_quad=n_quad)
    arm = uv.ArmParams(
        alpha=jnp.zeros(2),
        a=jnp.asarray([0.0, 0.8]),
        d=jnp.asarray([0.3, 0.2]),
        theta_offset=jnp.zeros(2),
        base_position=jnp.asarray(BASE),
        base_rpy=jnp.zeros(3),
        tool_offset=jnp.zeros(3),
        link_radius=jnp.full(2, RADIUS),
        density=jnp.asarray(2700.0),
        n_joints=2,
    )
    veh = p.vehicle.replace(linear_damping=jnp.zeros(6), quadratic_damping=jnp.zeros(6))
    return uv.validate_params(p.replace(arm=arm, vehicle=veh))


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _segments(q1):
    """Hand geometry of the two-joint arm in the vehicle frame (NED, z down).

    **Returns:** list of (link, centroid, unit axis, length) and the origin of frame 1 (on
    joint axis 1).
    """
    ez = np.array([0.0, 0.0, 1.0])
    u1 = np.array([math.cos(q1), math.sin(q1), 0.0])
    o1 = BASE + 0.3 * ez
    segs = [
        (1, BASE + 0.15 * ez, ez, 0.3),
        (1, o1 + 0.4 * u1, u1, 0.8),
        (2, o1 + 0.8 * u1 + 0.1 * ez, ez, 0.2),
    ]
    return segs, o1


def _zeta(psi, q1, q2=0.3, dofs=FOUR):
    eta = {"x": 0.4, "y": -0.7, "z": 1.1, "phi": 0.0, "theta": 0.0, "psi": psi}
    return jnp.asarray([eta[k] for k in dofs] + [q1, q2])


def _added_mass(p_on, p_off, z):
    return np.asarray(MASS_MATRIX(p_on, z) - MASS_MATRIX(p_off, z))


def test_added_mass_of_normal_segments():
    """M(fluid) - M(vacuum) = the vehicle's added mass + C_M rho pi r^2 per metre on the
    normal velocity of every segment (translations, yaw, joint rotations)."""
    on, off = _two_joint(), _two_joint(fluid=False)
    # q1 = 0, psi = 0: segments along z, x, z. Surge sees the two vertical ones, sway all
    # three, heave the horizontal one.
    dM = _added_mass(on, off, _zeta(0.0, 0.0))
    np.testing.assert_allclose(np.diag(dM)[:3], VEHICLE_ADDED[:3] + M_A * np.array([0.5, 1.3, 0.8]), rtol=1e-12)
    np.testing.assert_allclose(dM[:3, :3] - np.diag(np.diag(dM)[:3]), 0.0, atol=1e-10)
    for psi, q1 in ((0.0, math.pi / 2), (0.4, 0.0), (-1.1, 0.7)):
        dM = _added_mass(on, off, _zeta(psi, q1))
        R = _rz(psi)
        segs, _ = _segments(q1)
        trans = R @ np.diag(VEHICLE_ADDED[:3]) @ R.T
        yaw = VEHICLE_ADDED[5]
        for _, c, e, L in segs:
            Pn = np.eye(3) - np.outer(e, e)
            trans += M_A * L * R @ Pn @ R.T
            # rotation about the vehicle z axis: normal velocity a + s b along the segment,
            # integral of |a + s b|^2 over s in (-L/2, L/2) = L |a|^2 + L^3 / 12 |b|^2
            ez = np.array([0.0, 0.0, 1.0])
            a, b = Pn @ np.cross(ez, c), Pn @ np.cross(ez, e)
            yaw += M_A * (L * a @ a + L**3 / 12 * b @ b)
        np.testing.assert_allclose(dM[:3, :3], trans, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(dM[3, 3], yaw, rtol=1e-12)
        # joint 1: the 0.8 m segment sweeps about its end, link 2 moves 0.8 m from the axis;
        # joint 2 spins link 2 about its own axis: no added mass.
        np.testing.assert_allclose(dM[4, 4], M_A * (0.8**3 / 3 + 0.2 * 0.8**2), rtol=1e-12)
        assert abs(dM[5, 5]) < 1e-12


@pytest.mark.parametrize("dofs", [FOUR, SIX])
def test_added_mass_exact_from_two_points(dofs):
    """The strip integrand of the added mass is quadratic along a segment: 2 and 6
    Gauss-Legendre points give the same M to rounding."""
    p2, p6 = uv.paper_params(vehicle_dofs=dofs, n_quad=2), uv.paper_params(vehicle_dofs=dofs, n_quad=6)
    rng = np.random.default_rng(4)
    for _ in range(3):
        z = jnp.asarray(rng.uniform(-1.0, 1.0, p2.n_dof) * (0.5 if len(dofs) == 6 else 1.0))
        M2, M6 = np.asarray(MASS_MATRIX(p2, z)), np.asarray(MASS_MATRIX(p6, z))
        np.testing.assert_allclose(M2, M6, rtol=1e-12, atol=1e-12 * np.abs(M6).max())


def test_link_buoyancy_closed_form():
    """G(fluid) - G(vacuum): rho V g upwards at each segment's centroid plus the vehicle's
    buoyancy B = m g; heave force and roll/pitch moments in closed form."""
    on, off = _two_joint(vehicle_dofs=SIX), _two_joint(fluid=False, vehicle_dofs=SIX)
    zd = jnp.zeros(8)
    for psi, q1 in ((0.0, 0.0), (0.6, 1.2)):
        z = _zeta(psi, q1, dofs=SIX)
        dG = np.asarray(BIAS_FORCES(on, z, zd).restoring - BIAS_FORCES(off, z, zd).restoring)
        segs, _ = _segments(q1)
        b = np.array([RHO * math.pi * RADIUS**2 * L * GRAV for _, _, _, L in segs])
        c = np.array([s[1] for s in segs])  # vehicle frame; roll = pitch = 0 keeps gravity along z
        np.testing.assert_allclose(dG[2], b.sum() + 180.0 * GRAV, rtol=1e-12)
        np.testing.assert_allclose(dG[[0, 1, 5, 6, 7]], 0.0, atol=1e-9)
        # moment of the upward forces -b e_z at c; G is minus the generalised force
        np.testing.assert_allclose(dG[3], (b * c[:, 1]).sum(), rtol=1e-12)
        np.testing.assert_allclose(dG[4], -(b * c[:, 0]).sum(), rtol=1e-12)


@pytest.mark.parametrize("n_quad", [1, 2, 6])
def test_link_drag_in_uniform_current(n_quad):
    """System at rest in a current v_c: each segment feels 0.5 rho C_D (2 r) L |u_n| u_n,
    u_n the current's component normal to the segment, at its centroid (any quadrature
    order is exact for a uniform flow)."""
    vc = np.array([0.3, -0.2, 0.25])
    p = _two_joint(n_quad=n_quad)
    p = p.replace(fluid_params=p.fluid_params.replace(current=jnp.asarray(vc)))
    for psi, q1 in ((0.0, 0.0), (0.5, -0.9)):
        z = _zeta(psi, q1)
        dmp = np.asarray(BIAS_FORCES(p, z, jnp.zeros(6), current=True).damping)
        R = _rz(psi)
        segs, o1 = _segments(q1)
        F, M_veh, tq1 = np.zeros(3), np.zeros(3), 0.0
        for _, c, e, L in segs:
            e_I = R @ e
            u_n = vc - (vc @ e_I) * e_I
            f = C_DRAG * L * np.linalg.norm(u_n) * u_n
            F += f
            M_veh += np.cross(R @ c, f)
            tq1 += np.cross(R @ (c - o1), f)[2]
        # damping = D zeta_dot_rel = minus the generalised drag force
        np.testing.assert_allclose(dmp[:3], -F, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(dmp[3], -M_veh[2], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(dmp[4], -tq1, rtol=1e-12, atol=1e-14)
        assert abs(dmp[5]) < 1e-14  # link 2's force acts on its own axis
        assert np.abs(F).min() > 1e-3  # every component is exercised


def test_drag_quadrature_matters_only_for_nonuniform_flow():
    """Sway v = -0.4 w with joint 1 turning at w: the normal velocity on the 0.8 m segment is
    w (s - 0.4), changing sign at its middle, uniform on the vertical segments.

    Forces (uniform or odd integrands) are the same for every quadrature order and equal the
    closed form; the moments about joint 1 and the vehicle's z axis contain
    int |u|^3 du over (-0.4, 0.4) = 0.4^4 / 2, which Gauss-Legendre with Q points gives as
    0.4^4 sum_k w_k |xi_k|^3: it converges to the closed form as Q grows.
    """
    w = 1.3
    vy = -0.4 * w
    zd = jnp.zeros(6).at[1].set(vy).at[4].set(w)
    z = _zeta(0.0, 0.0)
    cubic = 0.4**4 / 2
    s1 = -0.3 * abs(vy) * vy  # vertical segment on joint axis 1 (force along y)
    s3 = -0.2 * (0.4 * w) ** 2  # vertical segment of link 2

    def closed_form(cub):
        # generalised damping = minus the generalised drag force
        fy = C_DRAG * (s1 + s3)
        t_q1 = C_DRAG * (0.8 * s3 - w**2 * cub)
        t_psi = C_DRAG * (0.5 * s1 - w**2 * cub + 1.3 * s3)
        return np.array([0.0, -fy, 0.0, -t_psi, -t_q1, 0.0])

    out = {}
    for Q in (2, 6, 32):
        out[Q] = np.asarray(BIAS_FORCES(_two_joint(n_quad=Q), z, zd).damping)
        xi, wq = np.polynomial.legendre.leggauss(Q)
        np.testing.assert_allclose(out[Q], closed_form(0.4**4 * np.sum(wq * np.abs(xi) ** 3)), rtol=1e-12, atol=1e-13)
    exact = closed_form(cubic)
    for Q in (2, 6, 32):
        np.testing.assert_allclose(out[Q][[0, 1, 2, 5]], exact[[0, 1, 2, 5]], rtol=1e-12, atol=1e-13)
    err = {Q: np.abs(out[Q][[3, 4]] - exact[[3, 4]]) for Q in out}
    assert np.all(err[2] > 1e-2 * np.abs(exact[[3, 4]]))  # 2 points: visibly off
    assert np.all(err[6] < err[2] / 10) and np.all(err[32] < err[6] / 10)


def _lagrange_coriolis(p):
    """C zeta_dot from the Euler-Lagrange equations of `kinetic_energy` at zeta_ddot = 0:
    d/dt (dT/dzeta_dot) - dT/dzeta."""

    def c(z, zd):
        dT_dzd = lambda z: jax.grad(uv.kinetic_energy, argnums=2)(p, z, zd)
        return jax.jvp(dT_dzd, (z,), (zd,))[1] - jax.grad(uv.kinetic_energy, argnums=1)(p, z, zd)

    return c


@pytest.mark.parametrize("dofs", [FOUR, SIX])
def test_coriolis_with_added_mass_is_lagrangian_and_scaled(dofs):
    """The Kirchhoff added-mass Coriolis terms are those of the Lagrangian T = 0.5 zeta_dot^T
    M zeta_dot, and the true plant's Coriolis vector is uncertainty.coriolis times the
    nominal one at the current-relative velocity (the other scales set apart)."""
    p = uv.paper_params(vehicle_dofs=dofs)
    p = p.replace(
        uncertainty=p.uncertainty.replace(
            mass=jnp.asarray(1.3), coriolis=jnp.asarray(0.7), damping=jnp.asarray(1.9), restoring=jnp.asarray(1.15)
        ),
        fluid_params=p.fluid_params.replace(current=jnp.asarray([0.2, -0.1, 0.15])),
    )
    c_el = _lagrange_coriolis(p)
    vc = np.asarray(uv.current_velocity(p))
    assert np.abs(vc[:3]).min() > 0.05

    @jax.jit
    def terms(z, zd):
        nominal = uv.plant_terms(p, z, zd, true_plant=False).bias.coriolis
        true = uv.plant_terms(p, z, zd, true_plant=True).bias.coriolis
        return nominal, true, c_el(z, zd), c_el(z, zd - vc)

    rng = np.random.default_rng(7)
    for _ in range(2):
        z = rng.uniform(-1.0, 1.0, p.n_dof)
        if len(dofs) == 6:
            z[3:5] *= 0.5
        nominal, true, ref, ref_rel = map(np.asarray, terms(jnp.asarray(z), jnp.asarray(rng.normal(size=p.n_dof))))
        np.testing.assert_allclose(nominal, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
        np.testing.assert_allclose(true, 0.7 * ref_rel, rtol=1e-9, atol=1e-9 * np.abs(ref_rel).max())
        assert np.abs(ref_rel - ref).max() > 1e-3 * np.abs(ref).max()  # the current matters here
