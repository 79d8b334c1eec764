"""Kinematics: Jacobians against AD of the forward kinematics, rotations, CLIKA convergence."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_matches_central_difference, central_difference, random_state

from uvms_jax import kinematics as K
from uvms_jax import with_evaluation
from uvms_jax._params import paper_params


@pytest.fixture(scope="module", params=[("x", "y", "z", "psi"), ("x", "y", "z", "phi", "theta", "psi")])
def params(request):
    return paper_params(vehicle_dofs=request.param)


def test_rotation_helpers_agree():
    rng = np.random.default_rng(0)
    for _ in range(5):
        e = jnp.asarray(rng.uniform([-1, -1, -3], [1, 1, 3]))
        R = K.rzyx(e)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(K.j3(e), R @ K.j2(e), atol=1e-12)
        np.testing.assert_allclose(K.tzyx(e) @ K.j2(e), np.eye(3), atol=1e-12)
        np.testing.assert_allclose(K.euler_from_rotation(R), e, atol=1e-12)
        Q1, Q2 = K.quat_from_euler(e), K.quat_from_rotation(R)
        np.testing.assert_allclose(Q1 * np.sign(Q1[0]), Q2, atol=1e-12)
        np.testing.assert_allclose(K.quaternion_error(Q2, Q2), np.zeros(3), atol=1e-12)
        # Euler rates -> earth angular velocity: S(w) = R_dot R^T.
        ed = jnp.asarray(rng.normal(size=3))
        Rdot = jax.jvp(K.rzyx, (e,), (ed,))[1]
        W = Rdot @ R.T
        np.testing.assert_allclose(np.array([W[2, 1], W[0, 2], W[1, 0]]), K.j3(e) @ ed, atol=1e-12)


def test_quaternion_error_is_small_angle_half_rotation():
    e_d = jnp.asarray([0.1, -0.2, 0.3])
    R_d = K.rzyx(e_d)
    dth = jnp.asarray([1e-4, -2e-4, 3e-4])
    R_r = K.rzyx(jnp.zeros(3)).at[:].set(jax.scipy.linalg.expm(K.smtrx(dth)) @ R_d)
    e_o = K.quaternion_error(K.quat_from_rotation(R_r), K.quat_from_rotation(R_d))
    # e_o = -(eta_r eps_d - eta_d eps_r - eps_d x eps_r) ~ + half the rotation vector (earth frame).
    np.testing.assert_allclose(e_o, 0.5 * dth, rtol=1e-3)


def test_quaternion_error_takes_the_shorter_rotation():
    """Q and -Q are one rotation: e_o is the same for both, and near a half turn from the
    identity (where eta crosses zero and quat_from_rotation's eta >= 0 flips the sign) it
    stays half the small rotation between reference and desired, not a flipped vector."""
    rng = np.random.default_rng(4)
    for e_d in ([3.1, 0.15, -3.1], [-3.135, 0.1, 3.13], list(rng.uniform(-3, 3, 3))):
        R_d = K.rzyx(jnp.asarray(e_d))
        dth = jnp.asarray(rng.normal(size=3) * 1e-4)
        R_r = jax.scipy.linalg.expm(K.smtrx(dth)) @ R_d
        Q_r, Q_d = K.quat_from_rotation(R_r), K.quat_from_euler(jnp.asarray(e_d))
        for s_r in (1.0, -1.0):
            for s_d in (1.0, -1.0):
                e_o = K.quaternion_error(s_r * Q_r, s_d * Q_d)
                np.testing.assert_allclose(e_o, 0.5 * dth, rtol=1e-3, atol=1e-9)


def test_initial_configuration_matches_notes():
    p = paper_params()
    z0 = K.solve_ik(p, K.PAPER_X_E0, K.PAPER_Q0_GUESS)
    np.testing.assert_allclose(K.ee_pose(p, z0), K.PAPER_X_E0, atol=1e-10)
    np.testing.assert_allclose(z0[4:], K.PAPER_Q0_GUESS, atol=1e-3)
    smin = np.linalg.svd(np.asarray(K.ee_jacobian(p, z0)), compute_uv=False)[-1]
    # The README's sigma_min(J_E) = 0.842 at its printed precision (the IK's residual, below
    # 1e-10, moves the singular value by far less than the 5e-4 of the last printed digit).
    assert abs(smin - 0.842) < 5e-4, smin


def test_rank_deficient_at_zero():
    p = paper_params()
    s = np.linalg.svd(np.asarray(K.ee_jacobian(p, jnp.zeros(10))), compute_uv=False)
    assert s[-1] < 1e-10  # joints 4 and 6 aligned (NOTES.md)


def test_ee_jacobian_matches_autodiff(params):
    p = params
    f_pos = lambda z: K.forward_kinematics(p, z).p_E
    f_rot = lambda z: K.forward_kinematics(p, z).I_R_E

    @jax.jit  # one program for the four states (op by op it compiles each operation)
    def both(z, zd):
        v_ad = jax.jvp(f_pos, (z,), (zd,))[1]
        R, Rdot = jax.jvp(f_rot, (z,), (zd,))
        W = Rdot @ R.T
        w_ad = jnp.array([W[2, 1], W[0, 2], W[1, 0]])
        return K.ee_jacobian(p, z) @ zd, jnp.concatenate([v_ad, w_ad]), K.ee_jacobian_euler(p, z), jax.jacfwd(lambda z: K.ee_pose(p, z))(z)

    for seed in range(4):
        z = random_state(p, seed)[0]
        zd = jnp.asarray(np.random.default_rng(100 + seed).normal(size=p.n_dof))
        Jzd, Jzd_ad, J_OE, J_OE_ad = both(z, zd)
        np.testing.assert_allclose(Jzd, Jzd_ad, atol=1e-11)
        # J_OE is the Jacobian of k_ee (A14).
        np.testing.assert_allclose(J_OE, J_OE_ad, atol=1e-10)


def test_body_jacobians_match_autodiff(params):
    p = params
    z = random_state(p, 7)[0]
    zd = jnp.asarray(np.random.default_rng(8).normal(size=p.n_dof))
    kin = K.forward_kinematics(p, z)
    _, J_b = K.body_jacobians(p, kin)

    def frames(z):
        k = K.forward_kinematics(p, z)
        R = jnp.concatenate([k.I_R_v[None], k.I_R_i], 0)
        o = jnp.concatenate([k.eta[None, :3], k.I_p_i], 0)
        return R, o

    (R, _), (Rd, od) = jax.jvp(frames, (z,), (zd,))
    V = J_b @ zd
    for b in range(R.shape[0]):
        np.testing.assert_allclose(V[b, :3], R[b].T @ od[b], atol=1e-11)
        Wb = R[b].T @ Rd[b]  # body-frame skew matrix of angular velocity
        np.testing.assert_allclose(V[b, 3:], [Wb[2, 1], Wb[0, 2], Wb[1, 0]], atol=1e-11)


def test_clik_acceleration_is_exact():
    p = paper_params()
    g, tr = K.paper_clik_gains(), K.paper_trajectory()
    z = jnp.asarray(K.solve_ik(p, K.PAPER_X_E0, K.PAPER_Q0_GUESS))
    for law in K.CLIK_LAWS:
        zd, zdd, _ = K.clik_acceleration(p, g, tr, z, 3.0, law=law)
        # d/dt of zeta_r_dot along the CLIKA (zeta_r moving with zeta_r_dot, t with 1), against
        # central differences with their error estimate (`conftest.central_difference`)
        f = jax.jit(lambda zt, law=law: K.clik_acceleration(p, g, tr, zt[0], zt[1], law=law)[0])
        cd = central_difference(f, (np.asarray(z), np.float64(3.0)), [(np.asarray(zd), 1.0)], 1e-4)
        assert_matches_central_difference(f"zeta_r_ddot ({law})", np.asarray(zdd)[None], cd, scale=np.abs(np.asarray(zdd)).max())


def _count_primitive(jaxpr, name: str) -> int:
    """Equations of primitive `name` in `jaxpr` and in every jaxpr nested in it."""
    from jax.extend.core import jaxprs_in_params

    n = 0
    for e in jaxpr.eqns:
        n += e.primitive.name == name
        n += sum(_count_primitive(getattr(j, "jaxpr", j), name) for j in jaxprs_in_params(e.params))
    return n


@pytest.mark.parametrize("evaluation, primal_op", [("jacobian", "lu"), ("recursive", "sqrt")])
@pytest.mark.parametrize("law", K.CLIK_LAWS)
def test_clik_acceleration_evaluates_the_law_once(law, evaluation, primal_op):
    """zeta_r_ddot comes from the linearisation of the one evaluation that gives zeta_r_dot:
    `clik_acceleration` holds as many of an operation that only the law's primal has as
    `clik_velocity` does. In the Jacobian form that is the LU factorisation of the Gram
    matrix J J^T (the tangent solves reuse its factors), in the recursive form the square
    roots of the unrolled Cholesky factor and the quaternion (their tangents divide by the
    root). A second primal evaluation (a plain `jax.jvp` beside the law) doubles them, and
    XLA merges neither the two LAPACK calls nor the recursive form's materialised entries,
    nor anything downstream of them."""
    p = paper_params()
    g, tr = K.paper_clik_gains(), K.paper_trajectory()
    z = jnp.asarray(K.solve_ik(p, K.PAPER_X_E0, K.PAPER_Q0_GUESS))
    p = with_evaluation(p, evaluation)
    acc = jax.make_jaxpr(lambda z, t: K.clik_acceleration(p, g, tr, z, t, law=law))(z, 3.0)
    vel = jax.make_jaxpr(lambda z, t: K.clik_velocity(p, g, z, *K.desired_rates(tr, t)[:2], law=law))(z, 3.0)
    n = _count_primitive(vel.jaxpr, primal_op)
    assert n > 0
    assert _count_primitive(acc.jaxpr, primal_op) == n


def test_clik_rejects_unknown_law():
    p = paper_params()
    with pytest.raises(ValueError, match=r"law = 'rpy': allowed values are \('quaternion', 'euler'\)"):
        K.clik_velocity(p, K.paper_clik_gains(), jnp.zeros(10), jnp.zeros(6), jnp.zeros(6), law="rpy")


def test_damped_pinv_reduces_to_pinv():
    J = jnp.asarray(np.random.default_rng(1).normal(size=(6, 10)))
    np.testing.assert_allclose(K.damped_pinv(J), np.linalg.pinv(np.asarray(J)), atol=1e-12)
    assert np.all(np.isfinite(K.damped_pinv(jnp.zeros((6, 10)), 0.1)))


@pytest.mark.parametrize("law", K.CLIK_LAWS)
def test_clik_converges_along_eq42(law):
    """CLIKA alone: starting 0.1 m or more away, the reference's error is below 1e-3 (m in
    position, rad in orientation) from 15 s on, over the 50 s of Section 4.

    RK4 at 25 ms (2000 steps): the CLIKA's error dynamics have a 1 s time constant and the
    trajectory periods are 50 and 60 s, so the step's truncation error (O(h^4) of the 1 s
    dynamics, about 1e-7 relative) is far below the 1e-3 asserted.
    """
    p = paper_params()
    g, tr = K.paper_clik_gains(), K.paper_trajectory()
    z0 = jnp.asarray(K.solve_ik(p, K.PAPER_X_E0, K.PAPER_Q0_GUESS))
    h = 0.025
    f = lambda z, t: K.clik_acceleration(p, g, tr, z, t, law=law)[0]

    # RK4 with its four stages as a scan, so the CLIKA is compiled once, not four times:
    # stage i evaluates f at z + c_i h k_{i-1} and adds b_i k_i.
    c_b = jnp.array([[0.0, 1 / 6], [0.5, 1 / 3], [0.5, 1 / 3], [1.0, 1 / 6]])

    def body(z, t):
        def stage(carry, cb):
            k, acc = carry
            k = f(z + cb[0] * h * k, t + cb[0] * h)
            return (k, acc + cb[1] * k), None

        (_, acc), _ = jax.lax.scan(stage, (jnp.zeros_like(z), jnp.zeros_like(z)), c_b)
        z = z + h * acc
        kin = K.forward_kinematics(p, z)
        x_d = K.desired_pose(tr, t + h)
        e_p = kin.p_E - x_d[:3]
        # Orientation error as the rotation angle between reference and desired frames.
        R_err = kin.I_R_E @ K.rzyx(x_d[3:]).T
        ang = jnp.arccos(jnp.clip((jnp.trace(R_err) - 1) / 2, -1.0, 1.0))
        return z, (jnp.max(jnp.abs(e_p)), ang)

    ts = jnp.arange(round(50 / h)) * h
    _, (ep, eo) = jax.jit(lambda z: jax.lax.scan(body, z, ts))(z0)
    ep, eo = np.asarray(ep), np.asarray(eo)
    after = ts + h >= 15.0
    assert ep[0] > 0.1  # starts far from the trajectory
    assert ep[after].max() < 1e-3 and eo[after].max() < 1e-3


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"x_target": [np.nan, 0, 0, 0, 0, 0]}, r"^solve_ik: x_target = \[nan, 0.0, .*every entry must be finite$"),
        ({"x_target": np.zeros(5)}, r"^solve_ik: x_target has shape \(5,\), expected \(6,\)$"),
        ({"q_guess": np.zeros(4)}, r"^solve_ik: q_guess has shape \(4,\), expected \(6,\)$"),
        ({"vehicle": [0, 0, np.inf, 0]}, r"^solve_ik: vehicle = \[0.0, 0.0, inf, 0.0\]: every entry must be finite$"),
        ({"tol": -1.0}, r"^solve_ik: tol = -1.0: allowed range is \(0, inf\)$"),
        ({"iters": 0}, r"^solve_ik: iters = 0: allowed range is integers >= 1$"),
    ],
)
def test_solve_ik_refuses_bad_input_by_name(kwargs, needle):
    """Each bad argument of the inverse kinematics is named before any iteration (a NaN
    target used to end in LAPACK's "SVD did not converge")."""
    p = paper_params()
    args = {"x_target": K.PAPER_X_E0, "q_guess": K.PAPER_Q0_GUESS} | kwargs
    with pytest.raises(ValueError, match=needle):
        K.solve_ik(p, args.pop("x_target"), args.pop("q_guess"), **args)
