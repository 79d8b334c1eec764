"""`uvms_jax.export`: the MJCF and URDF of a model are the package's multibody system.

MuJoCo compiles the exported text; its joint-space mass matrix, gravity-minus-buoyancy forces
and end-effector position at random configurations are compared with `uvms_jax.mass_matrix`,
`uvms_jax.bias_forces(...).restoring` and `uvms_jax.forward_kinematics`, for every model of
tests/conftest.py (the paper's 4-DOF and 6-DOF vehicle, a 3-joint arm, the vacuum) and every
preset of `uvms_jax.presets`.

The tolerances are float64 rounding bounds, not measured values. Both sides compute each
quantity by a chain of products along the kinematic tree; an entry is a sum over the n + 1
bodies of terms each computed by at most k = 4 N + 16 floating-point operations (N the number
of coordinates: the 3 N products of rotations and offsets down the chain, the 6x6 sandwich and
the sum), so the standard bound gamma_k = k eps / (1 - k eps) applies to each side relative
to the sum of the terms' absolute values. That sum is bounded without cancellation: for the
mass matrix by sum_b (m_b (1 + L)^2 + tr I_b) (L: the farthest body point from the vehicle
origin, |J| <= 1 + L), for the restoring forces by (sum_b (m_b + rho V_b) g)(1 + L), for the
end effector by |eta_p| + L. The two sides' errors add: the bound is 2 gamma_k times it.
"""

import math

import numpy as np
import pytest
from conftest import CONFIGS, random_state

from uvms_jax import bias_forces, forward_kinematics, mass_matrix
from uvms_jax.dynamics import body_mass_matrices
from uvms_jax.export import qpos_index, to_mjcf, to_urdf
from uvms_jax.presets import PRESETS, preset_params

mujoco = pytest.importorskip("mujoco")

EPS = np.finfo(np.float64).eps
MODELS = {**CONFIGS, **{f"preset:{name}": preset_params(name) for name in PRESETS}}


def _full_mass(m, d):
    M = np.zeros((m.nv, m.nv))
    if hasattr(d, "qM"):  # MuJoCo 3.x: mj_fullM(m, dst, qM)
        mujoco.mj_fullM(m, M, d.qM)
    else:  # MuJoCo 4.x: mj_fullM(m, d, dst)
        mujoco.mj_fullM(m, d, M)
    return M


def _reach(p):
    """L: a bound on the distance of any body point from the vehicle origin (m)."""
    arm, veh = p.arm, p.vehicle
    chain = np.sum(np.abs(np.asarray(arm.a))) + np.sum(np.abs(np.asarray(arm.d))) + np.max(np.asarray(arm.link_radius))
    return float(np.linalg.norm(np.asarray(arm.base_position)) + chain + np.linalg.norm(np.asarray(arm.tool_offset))) + float(
        max(np.linalg.norm(np.asarray(veh.r_g)), np.linalg.norm(np.asarray(veh.r_b)))
    )


def _gamma(p):
    k = 4 * p.n_dof + 16
    return k * EPS / (1 - k * EPS)


def _scales(p):
    bm = body_mass_matrices(p.replace(fluid=False))
    L = _reach(p)
    mass = np.asarray(bm.mass)
    trace = np.trace(np.asarray(bm.rigid)[:, 3:, 3:], axis1=1, axis2=2)
    s_M = float(np.sum(mass * (1 + L) ** 2 + trace))
    g = float(p.fluid_params.gravity)
    rho = float(p.fluid_params.density) if p.fluid else 0.0
    buoy = float(p.vehicle.buoyancy_ratio) * mass[0] if p.fluid else 0.0
    s_G = (float(np.sum(mass)) + buoy + rho * float(np.sum(np.asarray(bm.volume)))) * g * (1 + L)
    return s_M, s_G, L


@pytest.fixture(scope="module", params=list(MODELS), ids=list(MODELS))
def model(request):
    p = MODELS[request.param]
    return p, mujoco.MjModel.from_xml_string(to_mjcf(p, current=False))


def test_mjcf_matches_mass_matrix_restoring_forces_and_end_effector(model):
    """At three random configurations (roll and pitch included where free), MuJoCo's qM equals
    M_zeta of the rigid bodies (MuJoCo's fluid added mass is a force, not part of qM), its
    qfrc_bias - qfrc_gravcomp at zero velocity equals the restoring forces G_zeta (buoyancy
    included: gravcomp on the links and on the vehicle's buoyancy body), and the site
    ``end_effector`` equals p_E, each within 2 gamma_k of its scale (module docstring)."""
    p, m = model
    d = mujoco.MjData(m)
    idx = qpos_index(p)
    s_M, s_G, L = _scales(p)
    gam = _gamma(p)
    rigid = p.replace(fluid=False)
    for seed in range(3):
        zeta, _ = random_state(p, seed)
        zeta = np.asarray(zeta)
        d.qpos[:] = 0.0
        d.qpos[idx] = zeta
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        M_mj = _full_mass(m, d)[np.ix_(idx, idx)]
        G_mj = (d.qfrc_bias - d.qfrc_gravcomp)[idx]
        p_mj = d.site_xpos[m.site("end_effector").id]

        M_ref = np.asarray(mass_matrix(rigid, zeta))
        G_ref = np.asarray(bias_forces(p, zeta, np.zeros_like(zeta)).restoring)
        kin = forward_kinematics(p, zeta)
        p_ref = np.asarray(kin.p_E)

        tol_M, tol_G = 2 * gam * s_M, 2 * gam * s_G
        tol_p = 2 * gam * (float(np.linalg.norm(np.asarray(kin.eta[:3]))) + L)
        err_M, err_G, err_p = (float(np.max(np.abs(x - y))) for x, y in ((M_mj, M_ref), (G_mj, G_ref), (p_mj, p_ref)))
        print(f"seed {seed}: |dM| {err_M:.1e} (bound {tol_M:.1e}), |dG| {err_G:.1e} ({tol_G:.1e}), |dp| {err_p:.1e} ({tol_p:.1e})")
        assert err_M <= tol_M, f"mass matrix: max |M_mujoco - M_zeta| = {err_M:.3e} > {tol_M:.3e}"
        assert err_G <= tol_G, f"restoring forces: max |G_mujoco - G_zeta| = {err_G:.3e} > {tol_G:.3e}"
        assert err_p <= tol_p, f"end effector: |p_mujoco - p_E| = {err_p:.3e} > {tol_p:.3e}"
        # the bounds say something: each far below the quantity it bounds
        assert tol_M < 1e-10 * np.max(np.abs(M_ref)) and tol_p < 1e-10 * (np.linalg.norm(p_ref) + L)


def test_preset_mass_matrix_to_1e_12():
    """The issue's claim for the preset: MuJoCo's mass matrix of the exported preset is the
    package's to 1e-12 relative to its largest entry (the rounding bound above is smaller)."""
    for name in PRESETS:
        p = preset_params(name)
        m = mujoco.MjModel.from_xml_string(to_mjcf(p))
        d = mujoco.MjData(m)
        zeta, _ = random_state(p, 7)
        d.qpos[qpos_index(p)] = np.asarray(zeta)
        mujoco.mj_forward(m, d)
        idx = qpos_index(p)
        M_ref = np.asarray(mass_matrix(p.replace(fluid=False), zeta))
        assert np.max(np.abs(_full_mass(m, d)[np.ix_(idx, idx)] - M_ref)) <= 1e-12 * np.max(np.abs(M_ref))


def test_mjcf_carries_mass_density_current_and_joint_ranges():
    """The model's scalar settings reach MuJoCo: total mass, water density, the current as
    the medium's velocity, gravity along +z (NED), one motor per coordinate, and a
    ``joint_range`` as the hinges' limited range; per-link densities of a preset appear as
    different geom densities (the case that raised a TypeError before)."""
    p = preset_params("bluerov2-alpha5")
    lo, hi = np.zeros(p.n_joints), np.linspace(1.0, 2.0, p.n_joints)
    m = mujoco.MjModel.from_xml_string(to_mjcf(p, joint_range=(lo, hi)))
    bm = body_mass_matrices(p)
    assert math.isclose(float(np.sum(m.body_mass)), float(np.sum(bm.mass)), rel_tol=16 * EPS)
    assert m.opt.density == float(p.fluid_params.density)
    np.testing.assert_array_equal(m.opt.wind, np.asarray(p.fluid_params.current))
    np.testing.assert_array_equal(m.opt.gravity, [0.0, 0.0, float(p.fluid_params.gravity)])
    assert m.nu == m.nv == p.n_dof
    arm_joints = [m.joint(f"q{i + 1}").id for i in range(p.n_joints)]
    assert all(m.jnt_limited[j] for j in arm_joints)
    np.testing.assert_array_equal(m.jnt_range[arm_joints], np.stack([lo, hi], 1))
    link_mass = np.array([m.body(f"link{i + 1}").mass[0] for i in range(p.n_joints)])
    np.testing.assert_allclose(link_mass, np.asarray(bm.mass[1:]), rtol=16 * EPS, atol=0)
    assert len(set(np.asarray(p.arm.density).tolist())) == p.n_joints  # four densities, not one
    with pytest.raises(ValueError, match="joint_range"):
        to_mjcf(p, joint_range=(hi, lo))


def test_qpos_index_orders_the_vehicle_chain():
    """With all six vehicle coordinates the exported chain is x, y, z, psi, theta, phi (R =
    Rz Ry Rx): `qpos_index` maps zeta's phi, theta, psi to qpos 5, 4, 3; MuJoCo's vehicle body
    orientation at that qpos is `rzyx` of the Euler angles (to a few ulps)."""
    p = CONFIGS["six_dof_vehicle"]
    idx = qpos_index(p)
    assert idx[:6].tolist() == [0, 1, 2, 5, 4, 3]
    m = mujoco.MjModel.from_xml_string(to_mjcf(p))
    d = mujoco.MjData(m)
    zeta, _ = random_state(p, 3)
    d.qpos[idx] = np.asarray(zeta)
    mujoco.mj_kinematics(m, d)
    R = d.xmat[m.body("vehicle").id].reshape(3, 3)
    np.testing.assert_allclose(R, np.asarray(forward_kinematics(p, zeta).I_R_v), rtol=0, atol=32 * EPS)


@pytest.mark.parametrize("name", ["paper4dof", "six_dof_vehicle", "preset:bluerov2-alpha5"])
def test_urdf_has_the_rigid_mass_matrix(name):
    """The URDF, compiled by MuJoCo, has the package's rigid-body mass matrix. MuJoCo refuses
    massless moving links (the vehicle's coordinate chain, the end-effector frame), so the test
    gives every body at least mass b and inertia b (``boundmass``, ``boundinertia``, b = 1e-13):
    each of the at most n_v + 2 such bodies (one per vehicle coordinate, the vehicle link, the
    end-effector link) adds at most 6 b (1 + L)^2 to an entry (|J| <= 1 + L), which is added
    to the rounding bound of the MJCF test."""
    p = MODELS[name]
    b = 1e-13
    text = to_urdf(p).replace("</robot>", f'<mujoco><compiler boundmass="{b}" boundinertia="{b}"/></mujoco></robot>')
    m = mujoco.MjModel.from_xml_string(text)
    d = mujoco.MjData(m)
    idx = qpos_index(p)
    assert m.nv == p.n_dof
    s_M, _, L = _scales(p)
    tol = 2 * _gamma(p) * s_M + (len(p.vehicle_dofs) + 2) * 6 * b * (1 + L) ** 2
    for seed in range(2):
        zeta, _ = random_state(p, seed)
        d.qpos[idx] = np.asarray(zeta)
        mujoco.mj_forward(m, d)
        M_ref = np.asarray(mass_matrix(p.replace(fluid=False), zeta))
        err = float(np.max(np.abs(_full_mass(m, d)[np.ix_(idx, idx)] - M_ref)))
        print(f"{name} seed {seed}: |dM| {err:.1e} (bound {tol:.1e})")
        assert err <= tol
        assert tol < 1e-9 * np.max(np.abs(M_ref))


def test_preset_stops_become_hinge_ranges_and_the_benchmark_uses_the_exporter():
    """By default the preset's joint stops (``params.joint_limits``) are the arm hinges'
    ranges, ``joint_range=False`` leaves them out; the benchmark's model is the exporter's
    (the preset, per-link densities included, compiles and passes `check_model` to 1e-12)."""
    from benchmarks.mujoco_model import check_model, mjcf_from_params

    p = preset_params("bluerov2-alpha5")
    m = mujoco.MjModel.from_xml_string(to_mjcf(p))
    arm = [m.joint(f"q{i + 1}").id for i in range(p.n_joints)]
    assert all(m.jnt_limited[j] for j in arm)
    np.testing.assert_array_equal(m.jnt_range[arm], np.stack([np.asarray(p.joint_limits.q_min), np.asarray(p.joint_limits.q_max)], 1))
    m0 = mujoco.MjModel.from_xml_string(to_mjcf(p, joint_range=False))
    assert not any(m0.jnt_limited[j] for j in arm)
    assert mjcf_from_params(p) == to_mjcf(p, model_name="uvms_han2021")
    zeta, _ = random_state(p, 5)
    errs = check_model(p, np.asarray(zeta))
    assert max(errs.values()) <= 1e-12, errs
