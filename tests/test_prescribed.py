"""Prescribed joint motion (`uvms_jax.dynamics.prescribed`): the vehicle rows of Eq. (13) with
the joint accelerations given, against the full forward dynamics, under vmap and grad, and the
free-floating rollout's convergence order."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uvms_jax.dynamics import JointMotion, dynamics_terms, forward_dynamics, prescribed_accelerations, prescribed_rollout, with_evaluation
from uvms_jax.presets import preset_params

EPS = np.finfo(np.float64).eps


@pytest.fixture(scope="module")
def params():
    return preset_params("bluerov2-alpha5")


def states(n, seed=0):
    rng = np.random.default_rng(seed)
    eta = rng.normal(0, 1, (n, 6)) * [1, 1, 1, 0.3, 0.3, 1]
    eta_dot = rng.normal(0, 0.3, (n, 6))
    q = rng.uniform([0.5, 0.5, 0.5, 0.5], [5.5, 3.3, 3.0, 5.5], (n, 4))
    q_dot = rng.normal(0, 0.5, (n, 4))
    q_ddot = rng.normal(0, 1.0, (n, 4))
    return eta, eta_dot, q, q_dot, q_ddot


@pytest.mark.parametrize("method", ["jacobian", "recursive"])
def test_inverse_then_forward_dynamics_returns_the_motion(params, method):
    """The torques tau_q of the joint rows, fed with tau_v to the full forward dynamics (the
    other evaluation's LU or Cholesky solve of all N rows), give back the vehicle accelerations
    and the prescribed q_ddot. Bound: a linear solve's backward-stable error, kappa(M) eps times
    the size of the solution and of M^-1 (tau - n), with a factor 8 * N for the sums."""
    other = {"jacobian": "recursive", "recursive": "jacobian"}[method]
    eta, eta_dot, q, q_dot, q_ddot = states(4)
    tau_v = np.array([1.0, -2.0, 0.5, 0.1, -0.2, 0.05])
    inv = lambda *a: prescribed_accelerations(with_evaluation(params, method), *a, tau_v)
    fwd = lambda z, zd, tau: forward_dynamics(with_evaluation(params, other), z, zd, tau, true_plant=False)
    terms = lambda z, zd: dynamics_terms(params, z, zd)
    for i in range(2):  # op by op: faster here than compiling three programs
        a_v, tau_q = inv(eta[i], eta_dot[i], q[i], q_dot[i], q_ddot[i])
        zeta, zeta_dot = np.r_[eta[i], q[i]], np.r_[eta_dot[i], q_dot[i]]
        tau = np.r_[tau_v, tau_q]
        acc = np.asarray(fwd(zeta, zeta_dot, tau))
        t = terms(zeta, zeta_dot)
        M = np.asarray(t.mass_matrix)
        kappa = np.linalg.cond(M)
        want = np.r_[a_v, q_ddot[i]]
        scale = np.linalg.norm(want) + np.linalg.norm(np.linalg.solve(M, tau - np.asarray(t.bias.total())))
        bound = 8 * len(zeta) * kappa * EPS * scale
        err = np.abs(acc - want).max()
        assert err < bound, (i, err, bound)


def test_vmap_and_grad(params):
    """vmap over states equals the loop (to a few eps of the batch's rounding: the same
    operations, possibly fused differently); the gradient in q_ddot is the exact linear map
    -M_vv^-1 M_vq (kappa eps bound as above); the gradient in the vehicle's pitch agrees with
    central differences, whose error is estimated from two steps h and h/2 (Richardson: the
    error of D(h/2) is about |D(h) - D(h/2)| / 3), plus their rounding eps |f| / h."""
    eta, eta_dot, q, q_dot, q_ddot = states(3, seed=1)
    f = jax.jit(lambda *a: prescribed_accelerations(params, *a)[0])
    batch = jax.vmap(f)(eta, eta_dot, q, q_dot, q_ddot)
    loop = np.stack([f(eta[i], eta_dot[i], q[i], q_dot[i], q_ddot[i]) for i in range(3)])
    np.testing.assert_allclose(batch, loop, rtol=0, atol=64 * EPS * np.abs(loop).max())

    i = 0
    J = jax.jacfwd(f, argnums=4)(eta[i], eta_dot[i], q[i], q_dot[i], q_ddot[i])
    M = np.asarray(dynamics_terms(params, np.r_[eta[i], q[i]], np.r_[eta_dot[i], q_dot[i]]).mass_matrix)
    exact = -np.linalg.solve(M[:6, :6], M[:6, 6:])
    assert np.abs(J - exact).max() < 80 * np.linalg.cond(M) * EPS * np.abs(exact).max()

    def g(theta):
        e = jnp.asarray(eta[i]).at[4].set(theta)
        return jnp.sum(f(e, eta_dot[i], q[i], q_dot[i], q_ddot[i]) * jnp.arange(1.0, 7.0))

    th = float(eta[i, 4])
    grad = float(jax.grad(g)(th))
    d = lambda h: (float(g(th + h)) - float(g(th - h))) / (2 * h)
    h = 1e-3
    d1, d2 = d(h), d(h / 2)
    tol = abs(d1 - d2) + 4 * EPS * abs(float(g(th))) / (h / 2) + 1e-14
    assert abs(grad - d2) < tol, (grad, d2, tol)


def assert_pitch_gradient_in_buoyancy(pitch, r0):
    """d pitch / d buoyancy ratio at `r0` by ``jax.grad`` against central differences at
    h = 1e-3 and h / 2: the error of D(h/2) is about |D(h) - D(h/2)| / 3 (Richardson), plus
    the rounding of pitch (|pitch| < 1 rad) over h; the derivative is not negligible."""
    grad = float(jax.grad(pitch)(r0))
    d = lambda h: (float(pitch(r0 + h)) - float(pitch(r0 - h))) / (2 * h)
    h = 1e-3
    d1, d2 = d(h), d(h / 2)
    tol = abs(d1 - d2) + 4 * EPS * 1.0 / (h / 2) + 1e-14
    assert abs(grad) > 1e-3 and abs(grad - d2) < tol, (grad, d2, tol)


def motion(dt, T, t0=0.0):
    """A smooth arm motion q_i(t) = c_i + a_i sin(w_i t) sampled on the half-step grid."""
    t = t0 + 0.5 * dt * np.arange(2 * int(round(T / dt)) + 1)
    c, a, w = np.array([3.0, 1.9, 1.7, 3.1]), np.array([0.4, 0.3, 0.4, 0.5]), np.array([1.1, 1.7, 1.3, 2.0])
    s, co = np.sin(w * t[:, None]), np.cos(w * t[:, None])
    return JointMotion(jnp.asarray(t0), jnp.asarray(dt), jnp.asarray(c + a * s), jnp.asarray(a * w * co), jnp.asarray(-a * w**2 * s))


def test_rollout_converges_at_fourth_order_and_differentiates(params):
    """The rollout under RK4 is fourth-order: halving the step divides the error at t = 1 s
    against a dt/8 reference by 16 (accepted between 8 and 32, as the asymptotic regime sets in);
    under vmap over initial states it equals the loop; its gradient in the buoyancy ratio agrees
    with central differences (Richardson error estimate as above)."""
    roll = jax.jit(lambda p, e0, v0, m: prescribed_rollout(p, e0, v0, m).eta[-1])
    e0 = jnp.asarray([0.0, 0.0, 0.5, 0.05, -0.03, 0.2])
    v0 = jnp.asarray([0.02, 0.0, -0.01, 0.01, 0.0, 0.02])
    T = 1.0
    ref = roll(params, e0, v0, motion(0.1 / 8, T))
    errs = [np.abs(roll(params, e0, v0, motion(dt, T)) - ref).max() for dt in (0.1, 0.05)]
    assert 8 < errs[0] / errs[1] < 32, errs

    m = motion(0.1, T)
    E0 = jnp.stack([e0, e0.at[3].add(0.1), e0.at[4].add(-0.1)])
    batch = jax.vmap(roll, in_axes=(None, 0, None, None))(params, E0, v0, m)
    loop = np.stack([roll(params, x, v0, m) for x in E0])
    np.testing.assert_allclose(batch, loop, rtol=0, atol=1e-12 * np.abs(loop).max())

    def pitch(r):
        p = params.replace(vehicle=params.vehicle.replace(buoyancy_ratio=r))
        return roll(p, e0, v0, m)[4]

    assert_pitch_gradient_in_buoyancy(pitch, float(params.vehicle.buoyancy_ratio))


def _loop_params(params, m, e0, v0):
    """The loop's parameters for the free-floating vehicle under `m`: no disturbance, the
    joints starting on the motion, the motion as the actuator stage's parameters."""
    from uvms_jax.kinematics import paper_clik_gains
    from uvms_jax.simulation import LoopParams, paper_scenario
    from uvms_jax.simulation.scenario import paper_disturbance

    zero = jax.tree_util.tree_map(jnp.zeros_like, paper_disturbance(params))
    sc = paper_scenario(params, zeta0=np.r_[e0, np.asarray(m.q[0])], disturbance=zero)
    sc = sc.replace(zeta_dot0=jnp.asarray(np.r_[v0, np.asarray(m.q_dot[0])]))
    return LoopParams(sc, (), paper_clik_gains(), m)


def test_prescribed_joints_in_the_loop_follow_the_rollout(params):
    """The loop piece (`prescribed_joints` as the actuator stage, `zero_controller`) against
    `prescribed_rollout` (the joints given, not integrated), with the current both see: the
    two differ only by the RK4 error of the loop's integrated joints, so the difference falls
    at fourth order (halving the step divides it by 16; accepted between 8 and 32). Batched
    over two motions (`simulate`'s batch_axes on the actuator field) each member equals its own
    rollout bitwise (the Jacobian form runs members one after another on a CPU). The
    gradient of the final pitch in the buoyancy ratio agrees with central differences
    (Richardson error estimate, as above)."""
    from uvms_jax.actuators import prescribed_joints
    from uvms_jax.control import zero_controller
    from uvms_jax.simulation import Loop, LoopParams, simulate

    e0 = np.array([0.0, 0.0, 0.5, 0.05, -0.03, 0.2])
    v0 = np.array([0.02, 0.0, -0.01, 0.01, 0.0, 0.02])
    T, rec = 1.0, 0.02
    errs, loops = [], {}
    for dt in (0.02, 0.01):
        m = motion(dt, T)
        loops[dt] = Loop(
            controller=zero_controller(), actuator=prescribed_joints(), evaluation="jacobian", duration=T, dt=dt, record_dt=rec
        )
        lp = _loop_params(params, m, e0, v0)
        res = simulate(loops[dt], lp)
        assert not bool(res.diverged)
        ref = np.asarray(prescribed_rollout(params, e0, v0, m, current=True).eta)[:: int(round(rec / dt))]
        errs.append(np.abs(np.asarray(res.record.zeta)[:, :6] - ref[: res.record.zeta.shape[0]]).max())
    assert 8 < errs[0] / errs[1] < 32, errs

    loop = loops[0.01]
    m2 = m._replace(q=m.q * 1.05, q_dot=m.q_dot * 1.05, q_ddot=m.q_ddot * 1.05)
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), m, m2)
    batch = simulate(loop, lp._replace(actuator=both), batch_axes=LoopParams(None, None, None, 0))
    np.testing.assert_array_equal(np.asarray(batch.record.zeta[0]), np.asarray(res.record.zeta))
    np.testing.assert_array_equal(np.asarray(batch.record.zeta[1]), np.asarray(simulate(loop, lp._replace(actuator=m2)).record.zeta))

    def pitch(r):
        p = params.replace(vehicle=params.vehicle.replace(buoyancy_ratio=r))
        sc = dataclasses.replace(lp.scenario, params=p, plant_params=p)
        return simulate(loop, lp._replace(scenario=sc)).record.zeta[-1, 4]

    assert_pitch_gradient_in_buoyancy(pitch, float(params.vehicle.buoyancy_ratio))


@pytest.mark.parametrize("method", ["jacobian", "recursive"])
def test_prescribed_joints_torques_are_the_inverse_dynamics(params, method):
    """The stage's joint torques, found from the plant's forward dynamics (the joint block of
    M^-1), equal those of the partitioned inverse dynamics (`prescribed_accelerations`, the
    other evaluation), and the plant under them gives the vehicle's accelerations and the
    prescribed q_ddot (the nominal plant here: the true one adds the joint stops, which the
    stage's torques then hold against as well); the bound is the linear solves' kappa(M)
    eps, as above. Outside a loop (no plant in the request) the stage refuses by name."""
    from uvms_jax.actuators import ActuatorRequest, prescribed_joints

    other = {"jacobian": "recursive", "recursive": "jacobian"}[method]
    eta, eta_dot, q, q_dot, q_ddot = states(2, seed=3)
    tau_v = np.array([1.0, -2.0, 0.5, 0.1, -0.2, 0.05])
    pm = with_evaluation(params, method)
    stage = prescribed_joints(omega=3.0)
    for i in range(2):
        zeta, zeta_dot = np.r_[eta[i], q[i]], np.r_[eta_dot[i], q_dot[i]]
        # A motion whose sample at t = 0 is 0.01 rad off the state: the correction acts.
        qd, qdd = q_dot[i] + 0.02, q_ddot[i]
        m = JointMotion(jnp.asarray(0.0), jnp.asarray(0.1), jnp.asarray([q[i] + 0.01]), jnp.asarray([qd]), jnp.asarray([qdd]))
        a_q = qdd + 2 * 3.0 * (qd - q_dot[i]) + 9.0 * 0.01
        plant = lambda tau, z=zeta, zd=zeta_dot: forward_dynamics(pm, z, zd, tau, true_plant=False)
        req = ActuatorRequest(0.0, jnp.asarray(zeta), jnp.asarray(zeta_dot), jnp.asarray(np.r_[tau_v, np.zeros(4)]), plant)
        tau, _, aux = stage.dynamics(m, (), req, pm)
        a_v, tau_q = prescribed_accelerations(with_evaluation(params, other), eta[i], eta_dot[i], q[i], q_dot[i], a_q, tau_v)
        t = dynamics_terms(params, zeta, zeta_dot)
        M = np.asarray(t.mass_matrix)
        kappa = np.linalg.cond(M)
        scale = np.linalg.norm(np.asarray(tau)) + np.linalg.norm(np.asarray(t.bias.total()))
        bound = 8 * len(zeta) * kappa * EPS * scale
        assert np.abs(np.asarray(aux["tau_q"]) - np.asarray(tau_q)).max() < bound, i
        np.testing.assert_array_equal(np.asarray(tau)[:6], tau_v)
        acc = np.asarray(plant(tau))
        acc_scale = np.linalg.norm(np.r_[a_v, a_q]) + np.linalg.norm(np.linalg.solve(M, np.asarray(tau) - np.asarray(t.bias.total())))
        assert np.abs(acc - np.r_[a_v, a_q]).max() < 8 * len(zeta) * kappa * EPS * acc_scale, i
    with pytest.raises(ValueError, match="prescribed_joints: the request carries no plant"):
        stage.dynamics(m, (), req._replace(plant=None), pm)
    with pytest.raises(ValueError, match=r"omega = -1.0: allowed range is \[0, inf\) rad/s"):
        prescribed_joints(-1.0)
