"""The entry-wise recursion (``UVMSParams.evaluation = "recursive"``) against the Jacobian
form of the dynamics, and the entry-wise CLIKA against its array form.

Most of it runs eagerly (op by op): the recursion is thousands of scalar operations,
cheaper to execute a few times than to compile (its jitted gradient compiles for ~40 s).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CONFIGS, assert_trees_close, three_joint_arm
from conftest import random_state as _state

from uvms_jax import _scalar as S
from uvms_jax import dynamics as D
from uvms_jax._params import paper_params, validate_params
from uvms_jax.control import paper_gains
from uvms_jax.kinematics import (
    clik_acceleration,
    clik_velocity,
    ee_jacobian,
    ee_jacobian_euler,
    forward_kinematics,
    paper_clik_gains,
    paper_trajectory,
)
from uvms_jax.kinematics._entries import ee_entries
from uvms_jax.simulation import LoopParams, SimConfig, init_state, paper_loop, paper_scenario, simulate, validate_config
from uvms_jax.simulation.closed_loop import _field


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def _rec(p):
    """`p` evaluated in the recursive form."""
    return D.with_evaluation(p, "recursive")


def _perturbed_plant(p):
    """A plant with other masses, damping, current and uncertainty scales (same DH table)."""
    return p.replace(
        vehicle=p.vehicle.replace(mass=p.vehicle.mass * 1.3, linear_damping=p.vehicle.linear_damping * 0.7),
        arm=p.arm.replace(density=p.arm.density * 0.9, link_radius=p.arm.link_radius * 1.1),
        fluid_params=p.fluid_params.replace(current=jnp.asarray([0.3, -0.2, 0.1])),
        uncertainty=p.uncertainty.replace(mass=1.2, coriolis=0.8, damping=1.5, restoring=0.9),
    )


@pytest.mark.parametrize("name", CONFIGS)
def test_terms_match_jacobian_form(name):
    p = CONFIGS[name]
    z, zd = _state(p, 0)
    for current in (False, True):
        ref = D.dynamics_terms(p, z, zd, current=current)
        rec = D.dynamics_terms(_rec(p), z, zd, current=current)
        assert _rel(rec.mass_matrix, ref.mass_matrix) < 1e-13
        for a, b in zip(rec.bias, ref.bias):
            assert _rel(a, b) < 1e-12


def test_model_and_plant_and_forward_dynamics_match():
    model = paper_params()
    plant = _perturbed_plant(model)
    z, zd = _state(model, 5)
    ref = D.model_and_plant_terms(model, plant, z, zd)
    rec = D.model_and_plant_terms(_rec(model), _rec(plant), z, zd)
    for r, q in zip(rec, ref):
        assert _rel(r.mass_matrix, q.mass_matrix) < 1e-13
        for a, b in zip(r.bias, q.bias):
            assert _rel(a, b) < 1e-12
    rng = np.random.default_rng(1)
    tau, dist = jnp.asarray(rng.normal(size=10) * 50), jnp.asarray(rng.normal(size=10) * 5)
    for true_plant in (True, False):
        a_ref = D.forward_dynamics(plant, z, zd, tau, dist, true_plant=true_plant)
        a_rec = D.forward_dynamics(_rec(plant), z, zd, tau, dist, true_plant=true_plant)
        assert _rel(a_rec, a_ref) < 1e-11


def test_vmap_and_derivatives_match():
    p = paper_params()
    rng = np.random.default_rng(2)
    zs, zds = jnp.asarray(rng.uniform(-1, 1, (2, 10))), jnp.asarray(rng.normal(size=(2, 10)))
    tau = jnp.asarray(rng.normal(size=10) * 20)
    # jitted: the batched recursion compiles faster than it runs op by op (12 s against 21 s)
    fd = jax.jit(lambda m: jax.vmap(lambda z, zd: D.forward_dynamics(D.with_evaluation(p, m), z, zd, tau))(zs, zds), static_argnums=0)
    assert _rel(fd("recursive"), fd("jacobian")) < 1e-11

    # Directional derivative in (zeta, vehicle mass) (forward mode: the reverse mode is its
    # transpose, op by op).
    def f(z, mass, m):
        q = p.replace(vehicle=p.vehicle.replace(mass=mass))
        return D.forward_dynamics(D.with_evaluation(q, m), z, zds[0], tau)

    tangents = (zds[1], jnp.asarray(3.0))
    d_ref = jax.jvp(lambda z, m_: f(z, m_, "jacobian"), (zs[0], p.vehicle.mass), tangents)[1]
    d_rec = jax.jvp(lambda z, m_: f(z, m_, "recursive"), (zs[0], p.vehicle.mass), tangents)[1]
    assert _rel(d_rec, d_ref) < 1e-9


def test_closed_loop_field_matches():
    sc, g, c = paper_scenario(), paper_gains(10), paper_clik_gains()
    sc = sc.replace(plant_params=_perturbed_plant(sc.params))
    cfg = SimConfig(case=4, duration=1.0, dt=0.01)
    y = init_state(cfg, sc, g)
    loop = paper_loop(cfg)
    rng = np.random.default_rng(3)
    y = y._replace(zeta_dot=jnp.asarray(rng.normal(size=10) * 0.3), zeta_r=y.zeta + 0.01)
    # noise=None: one kinematics pass for both models; with noise the model sees other states
    noise = (jnp.asarray(rng.normal(size=10) * 1e-3), jnp.asarray(rng.normal(size=10) * 1e-2))
    refs = {}
    for key, nz in (("exact", None), ("noisy", noise)):
        refs[key] = _field(dataclasses.replace(loop, evaluation="jacobian"), LoopParams(sc, g, c), 0.7, y, nz)
        rec = _field(dataclasses.replace(loop, evaluation="recursive"), LoopParams(sc, g, c), 0.7, y, nz)
        for a, b in zip(jax.tree_util.tree_leaves(rec), jax.tree_util.tree_leaves(refs[key])):
            assert _rel(a, b) < 1e-9
    # the noise reaches the controller
    assert _rel(refs["noisy"][1]["tau_zeta"], refs["exact"][1]["tau_zeta"]) > 1e-6


@pytest.mark.parametrize("name", CONFIGS)
def test_entrywise_kinematics_and_clik_match(name):
    p = CONFIGS[name]
    z, zd = _state(p, 7)
    kin = forward_kinematics(p, z)
    p_E, R_E, J = ee_entries(p, z)
    assert _rel(S.stack(p_E, z[0]), kin.p_E) < 1e-14
    assert _rel(S.stack(R_E, z[0]), kin.I_R_E) < 1e-14
    assert _rel(S.stack(J, z[0]), ee_jacobian(p, z)) < 1e-14
    traj = paper_trajectory()
    # Both forms solve (J J^T + lambda^2 I) x = b with the law's Jacobian J (geometric for the
    # quaternion law, analytic for the Euler one) by backward-stable factorisations (LU, or
    # the unrolled Cholesky): their results differ by at most a small multiple c(6) of
    # cond(J J^T + lambda^2 I) * eps relative, and the linearisation that gives zeta_r_ddot
    # adds the same order. 100 covers c(6) and that second term.
    jac = {"quaternion": ee_jacobian, "euler": ee_jacobian_euler}
    eps = float(np.finfo(np.float64).eps)
    for law in ("quaternion", "euler"):
        for damping in (0.0, 0.2):
            g = paper_clik_gains().replace(k_o=jnp.asarray([0.5, 1.0, 2.0]), damping=jnp.asarray(damping))
            J = np.asarray(jac[law](p, z))
            bound = 100.0 * np.linalg.cond(J @ J.T + damping**2 * np.eye(6)) * eps
            ref = clik_acceleration(p, g, traj, z, 3.1, law=law)
            ent = clik_acceleration(_rec(p), g, traj, z, 3.1, law=law)
            for a, b in zip(ent, ref):
                assert _rel(a, b) < bound, (law, damping, _rel(a, b), bound)
    with pytest.raises(ValueError, match="law = 'rpy'"):
        clik_velocity(_rec(p), paper_clik_gains(), z, jnp.zeros(6), jnp.zeros(6), law="rpy")


def test_spd_solve_matches_numpy():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(7, 7))
    A = A @ A.T + 0.5 * np.eye(7)
    b = rng.normal(size=7)
    x = np.asarray(S.spd_solve(jnp.asarray(A), jnp.asarray(b)))
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-10)
    xb = np.asarray(jax.vmap(S.spd_solve)(jnp.stack([A, 2 * A]), jnp.stack([b, b])))
    np.testing.assert_allclose(xb[1], np.linalg.solve(2 * A, b), rtol=1e-10)


def test_structural_zeros_are_skipped():
    x = jnp.asarray(2.0)
    assert S.mul(0.0, x) == 0.0 and S.mul(1.0, x) is x and S.add(0.0, x) is x
    assert S.cross((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)) == (0.0, 0.0, 1.0)


def test_bad_evaluation_is_rejected():
    p = paper_params()
    z = jnp.zeros(10)
    with pytest.raises(ValueError, match="params.evaluation = 'rnea'.*jacobian"):
        validate_params(dataclasses.replace(p, evaluation="rnea"))
    with pytest.raises(ValueError, match="evaluation = 'rnea'.*jacobian"):
        D.with_evaluation(p, "rnea")
    with pytest.raises(ValueError, match="model.evaluation = 'jacobian', plant.evaluation = 'recursive'"):
        D.model_and_plant_ops(p, _rec(p), z, z)
    with pytest.raises(ValueError, match="config.dynamics_method = 'fast'"):
        validate_config(SimConfig(dynamics_method="fast"))
    with pytest.raises(ValueError, match=r"loop\.evaluation = 'fast': allowed values are \('auto', 'jacobian', 'recursive'\)"):
        simulate(paper_loop(4, duration=0.1, evaluation="fast"), LoopParams(paper_scenario(), paper_gains(10), paper_clik_gains()))


def test_eigvalsh_jacobi_matches_numpy():
    from uvms_jax._linalg import eigvalsh_jacobi

    rng = np.random.default_rng(5)
    mats = []
    for k in range(6):
        J = rng.normal(size=(6, 10)) * rng.uniform(0.01, 3.0, size=(6, 1))
        if k % 2:  # two nearly equal rows: one eigenvalue close to zero
            J[5] = J[4] + 1e-4 * rng.normal(size=10)
        mats.append(J @ J.T)
    mats += [np.diag([3.0, 1.0, 2.0, 1.0, 5.0, 0.5]), np.eye(6)]  # already diagonal, repeated
    A = np.stack(mats)
    ev = np.asarray(eigvalsh_jacobi(jnp.asarray(A)))  # batched over the leading axis
    ref = np.linalg.eigvalsh(A)
    assert np.max(np.abs(ev - ref) / np.max(np.abs(ref), axis=-1, keepdims=True)) < 1e-13
    with pytest.raises(ValueError, match="square"):
        eigvalsh_jacobi(jnp.zeros((3, 4)))


def test_lapack_free_record_terms_match():
    from uvms_jax.simulation import body_input, sigma_min

    p = paper_params()
    rng = np.random.default_rng(6)
    z = jnp.asarray(rng.normal(size=10) * 0.4)
    tau_zeta = jnp.asarray(rng.normal(size=10) * 50.0)
    # The LAPACK-free forms work on squares: (J J^T) tau = J tau_zeta by Cholesky, and
    # sigma_min = sqrt(lambda_min(J_E J_E^T)) by Jacobi rotations. A backward-stable method on
    # the square is accurate to a small multiple of cond(J)^2 eps relative (for the square
    # root of the smallest eigenvalue: eps lambda_max / (2 lambda_min)); 100 covers the
    # multiple (n <= 10) and the forming of the square.
    eps = float(np.finfo(np.float64).eps)
    s_E = np.linalg.svd(np.asarray(ee_jacobian(p, z)), compute_uv=False)
    J_inv_T = np.asarray(jax.jacfwd(lambda t: body_input(p, z, t))(tau_zeta))  # tau = J^-T tau_zeta is linear
    cond_J = np.linalg.cond(J_inv_T)
    assert _rel(body_input(_rec(p), z, tau_zeta), body_input(p, z, tau_zeta)) < 100.0 * cond_J**2 * eps
    assert _rel(sigma_min(_rec(p), z), sigma_min(p, z)) < 100.0 * (s_E[0] / s_E[-1]) ** 2 * eps


def test_recursive_rollout_calls_no_lapack_and_records_the_first_stage():
    """One recursive rollout, compiled once, against the Jacobian form's rollout of the same
    configuration, chained from the same initial state.

    - Batched LAPACK custom calls can deadlock when the CPU is split into several XLA
      devices: the paper model's recursive rollout must contain none (the Jacobian form has
      LU and SVD), so the evaluation reaches every part of it (init, steps, record).
    - The recursive form takes the record's diagnostics from the integrator's first stage
      (`Integrator.has_aux`); the Jacobian form evaluates the field again at each recorded
      (t, state). Every recorded leaf (states, tau_zeta, d, zeta_r_dot, zeta_r_ddot, the
      CLIKA error, the controller's aux, body_input, sigma_min) agrees to 1e-9, so the
      steps agree and each recorded diagnostic is the field's at its own sample (a stage of
      another time would differ by O(dt)). Run on a three-joint arm: the same code for any
      number of joints, half the compile time of the paper's six.
    """
    from uvms_jax.simulation import make_rollout

    cfgs = {m: SimConfig(case=4, duration=0.2, dt=0.01, record_dt=0.05, dynamics_method=m) for m in ("jacobian", "recursive")}
    sc, g, c = paper_scenario(), paper_gains(10), paper_clik_gains()
    assert "lapack" in make_rollout(cfgs["jacobian"]).lower(sc, g, c).as_text()
    assert "custom_call" not in make_rollout(cfgs["recursive"]).lower(sc, g, c).as_text()
    p = three_joint_arm(paper_params())
    sc = paper_scenario(p, zeta0=np.r_[np.zeros(p.n_dof - 3), 0.3, 0.5, -0.4])
    res = {m: make_rollout(cfg)(sc, paper_gains(p.n_dof), c) for m, cfg in cfgs.items()}
    rec = res["recursive"].record
    assert not bool(res["recursive"].diverged) and rec.t.shape == (5,) and rec.zeta.shape == (5, 7)
    assert float(jnp.abs(rec.zeta[-1] - rec.zeta[0]).max()) > 1e-4  # the loop moved
    assert float(jnp.abs(rec.tau_zeta[-1] - rec.tau_zeta[0]).max()) > 1e-2
    assert_trees_close(res["recursive"], res["jacobian"], rtol=1e-9, atol=1e-9)
