"""Actuators: configuration matrix, allocation (exactness, limits, saturation-aware against
clipping), smooth-mode and lag gradients against finite differences, the actuator pairs
against independent computations, metrics against NumPy, and every bad input's error."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_matches_central_difference, central_difference

import uvms_jax as U
from uvms_jax.actuators import (
    ActuatorRequest,
    UVMSActuatorParams,
    allocate,
    allocate_box_lsq,
    allocate_clipped,
    allocate_pinv,
    allocate_redistributed,
    identity_actuator,
    joint_motors,
    motor_metrics,
    motor_params,
    saturate,
    thruster_configuration,
    thruster_metrics,
    thruster_params,
    thrusters,
    thrusters_and_motors,
    validate_actuators,
    vehicle_jacobian,
)
from uvms_jax.presets import preset_thrusters

ALL_DOFS = ("x", "y", "z", "phi", "theta", "psi")
WRENCH_SCALE = np.array([85.0, 85.0, 120.0, 26.0, 14.0, 22.0])  # the BlueROV2's max body wrench


@pytest.fixture(scope="module")
def rov():
    p = preset_thrusters(lag=False)
    T = np.asarray(thruster_configuration(p.positions, p.directions))
    return p, T, np.asarray(p.thrust_min), np.asarray(p.thrust_max)


@pytest.fixture(scope="module")
def model6():
    return U.paper_params(vehicle_dofs=ALL_DOFS)


@pytest.fixture(scope="module")
def model4():
    return U.paper_params()


def _np_config(r, d):
    """Independent T: one column per thruster, [d/|d|; r x d/|d|] by NumPy."""
    cols = []
    for ri, di in zip(np.asarray(r), np.asarray(d)):
        di = di / np.sqrt(di @ di)
        cols.append(np.concatenate([di, np.cross(ri, di)]))
    return np.stack(cols, 1)


def test_configuration_matrix_matches_numpy():
    rng = np.random.default_rng(1)
    r, d = rng.normal(size=(7, 3)), rng.normal(size=(7, 3)) * 3
    T = np.asarray(thruster_configuration(r, d))
    assert T.shape == (6, 7)
    np.testing.assert_allclose(T, _np_config(r, d), rtol=0, atol=1e-14)
    # Columns are unit forces and their moments: |force| = 1, moment orthogonal to force.
    np.testing.assert_allclose(np.linalg.norm(T[:3], axis=0), 1.0, atol=1e-14)
    np.testing.assert_allclose(np.sum(T[:3] * T[3:], 0), 0.0, atol=1e-14)


def _batch(scale, n=512, seed=0):
    return jax.random.normal(jax.random.PRNGKey(seed), (n, 6), jnp.float64) * jnp.asarray(WRENCH_SCALE) * scale


METHODS = [("clip", 0), ("redistributed", 8), ("box_lsq", 50)]


@pytest.mark.parametrize("method,n_iter", METHODS)
def test_allocation_exact_without_saturation(rov, method, n_iter):
    _, T, lo, hi = rov
    W = _batch(0.05)
    U_ = jax.jit(jax.vmap(lambda w: allocate(method, jnp.asarray(T), w, lo, hi, n_iter)))(W)
    u_pinv = np.asarray(W) @ np.linalg.pinv(T).T  # independent: NumPy's SVD pseudo-inverse
    assert np.all((u_pinv < hi) & (u_pinv > lo)), "the batch must not saturate"
    err = np.abs(np.asarray(U_) @ T.T - np.asarray(W)).max(axis=1) / np.abs(np.asarray(W)).max(axis=1)
    assert err.max() < 1e-12
    np.testing.assert_allclose(np.asarray(U_), u_pinv, rtol=0, atol=1e-12 * np.abs(u_pinv).max())


@pytest.mark.parametrize("method,n_iter", METHODS)
@pytest.mark.parametrize("smooth", [False, True])
def test_allocation_never_exceeds_limits(rov, method, n_iter, smooth):
    _, T, lo, hi = rov
    W = _batch(3.0)  # far beyond what the thrusters can give
    b = 0.5 if smooth else None
    U_ = np.asarray(jax.jit(jax.vmap(lambda w: allocate(method, jnp.asarray(T), w, lo, hi, n_iter, b)))(W))
    assert np.all(np.isfinite(U_))
    assert np.all(U_ <= hi) and np.all(U_ >= lo)


def test_saturation_aware_allocation_beats_clipping(rov):
    """The README's allocation comparison, at the precision it prints: of 2000 random body
    wrenches at 0.8 x the BlueROV2 Heavy's maximum, 1786 saturate the pseudo-inverse, and
    over those the mean |w - T u| is 40.6 clipped, 23.8 redistributed, 22.7 box least
    squares (never worse than clipping, case by case).

    The draw is seeded (threefry: integer arithmetic) and the allocators are deterministic,
    so only rounding can move these numbers between CPUs. The count is exact: every wrench's
    largest excess of a limit is checked to be far from 0 against the pseudo-inverse's
    rounding (a few ulps of |u| times cond(T) ~ 8), so no wrench can change sides. Rounding
    moves a member's error by rounding (or, where an iteration's choice of a limit sits
    within rounding of it, that one member by a finite amount, 1/1786 of it in the mean), so
    a mean cannot move by the 0.05 that would change its third digit: each is asserted to
    round to the printed value, more than 1e-6 inside that value's rounding interval."""
    _, T, lo, hi = rov
    Tj = jnp.asarray(T)
    W = _batch(0.8, n=2000, seed=3)
    u_pinv = np.asarray(jax.vmap(lambda w: allocate_pinv(Tj, w))(W))
    excess = np.maximum(u_pinv - hi, lo - u_pinv).max(axis=1)  # > 0: saturates
    sat = excess > 0
    rounding = 64 * np.finfo(float).eps * np.linalg.cond(T) * np.abs(u_pinv).max()
    assert np.abs(excess).min() > 1e3 * rounding, "a wrench sits within rounding of a limit: the count is not robust"
    assert sat.sum() == 1786
    err = {}
    for name, fn in [
        ("clip", lambda w: allocate_clipped(Tj, w, lo, hi)),
        ("redistributed", lambda w: allocate_redistributed(Tj, w, lo, hi, 8)),
        ("box_lsq", lambda w: allocate_box_lsq(Tj, w, lo, hi, 50)),
    ]:
        u = np.asarray(jax.jit(jax.vmap(fn))(W))
        err[name] = np.linalg.norm(u @ T.T - np.asarray(W), axis=1)[sat]
    print(
        f"\nsaturating wrenches: {sat.sum()} of {len(sat)}; mean |w - T u|: clip {err['clip'].mean():.6f}, "
        f"redistributed {err['redistributed'].mean():.6f}, box_lsq {err['box_lsq'].mean():.6f}; "
        f"redistributed better in {np.mean(err['redistributed'] < err['clip']):.4f} of the cases"
    )
    for name, printed in (("clip", 40.6), ("redistributed", 23.8), ("box_lsq", 22.7)):
        mean = err[name].mean()
        assert abs(mean - printed) < 0.05 - 1e-6, f"{name}: mean |w - T u| = {mean:.6f}, the README says {printed}"
    # The box-constrained least squares starts at the clipped solution and descends: it is
    # never worse, case by case (up to the rounding of |w - T u|, a few ulps of |w|).
    assert np.all(err["box_lsq"] <= err["clip"] + 64 * np.finfo(float).eps * np.abs(np.asarray(W)).max())
    # The redistributed pseudo-inverse is better in the great majority of the cases.
    assert np.mean(err["redistributed"] < err["clip"]) > 0.95


def test_box_lsq_reaches_the_constrained_optimum(rov):
    """The box-constrained optimum satisfies the KKT conditions: the gradient g = T^T (T u - w)
    is zero at free thrusters, >= 0 at the lower and <= 0 at the upper limit."""
    _, T, lo, hi = rov
    w = jnp.asarray(WRENCH_SCALE * np.array([0.9, -0.5, 0.8, 0.3, -0.4, 0.6]))
    u = np.asarray(allocate_box_lsq(jnp.asarray(T), w, lo, hi, 2000))
    g = T.T @ (T @ u - np.asarray(w))
    at_lo, at_hi = np.isclose(u, lo, atol=1e-9), np.isclose(u, hi, atol=1e-9)
    assert np.any(at_lo | at_hi)
    free = ~(at_lo | at_hi)
    assert np.all(np.abs(g[free]) < 1e-6)
    assert np.all(g[at_lo] > -1e-6) and np.all(g[at_hi] < 1e-6)


def test_saturate_soft_clip():
    u = jnp.linspace(-100.0, 100.0, 2001)
    s = np.asarray(saturate(u, -40.0, 50.0, 2.0))
    c = np.clip(np.asarray(u), -40.0, 50.0)
    assert np.all(np.abs(s - c) <= np.log(2.0) / 2.0 + 1e-12)
    assert np.all(np.diff(s) >= 0)  # monotone (flat to rounding far outside the limits)
    mid = (np.asarray(u) > -45.0) & (np.asarray(u) < 55.0)
    assert np.all(np.diff(s)[mid[1:]] > 0)
    soft = jax.jit(lambda x: saturate(x, -40.0, 50.0, 2.0))
    slope = np.asarray(jax.jit(jax.vmap(jax.grad(soft)))(u))
    assert np.all((slope >= 0) & (slope <= 1 + 1e-12)) and np.all(np.isfinite(slope))
    # and it is the slope: central differences at every grid point (elementwise, step 1e-3,
    # 1/500 of the soft corner's width 1/b), within their error estimate, compared on the
    # scale of the slope inside the limits (1). The value is a difference of terms of the
    # size |u| + |limits| (softplus of b (u - limit), divided by b): a few ulps of those.
    cd = central_difference(lambda x: np.asarray(soft(x)), np.asarray(u), [np.ones(u.shape)], 1e-3, noise_scale=np.abs(u) + 50.0)
    assert_matches_central_difference("saturate'", slope[None], cd, scale=1.0)
    np.testing.assert_array_equal(np.asarray(saturate(u, -40.0, 50.0)), c)


def _fd_check(name, f, x, h, noise_ulps=4.0):
    """jax.grad of the scalar f at x against central differences along each coordinate
    (steps h and h / 2, h a scalar or one per coordinate), within the error estimate of
    `conftest.central_difference` (truncation from the two steps, rounding from the spread
    of f's values, at least ``noise_ulps`` ulps of f); each component's bound must be at most
    1e-3 of the gradient's largest component, so the check is not vacuous."""
    x = np.asarray(x, float)
    f = jax.jit(f)
    g = np.asarray(jax.jit(jax.grad(f))(jnp.asarray(x)))
    assert np.all(np.isfinite(g))
    dirs = [np.eye(x.size)[k].reshape(x.shape) for k in range(x.size)]
    cd = central_difference(lambda v: float(f(jnp.asarray(v))), x, dirs, np.broadcast_to(h, x.shape).ravel(), noise_ulps=noise_ulps)
    assert_matches_central_difference(name, g.ravel(), cd, scale=np.abs(cd.value).max())
    return g


@pytest.mark.parametrize("method,n_iter", METHODS)
def test_smooth_allocation_gradients_match_finite_differences(rov, method, n_iter):
    """The smooth allocation's gradient in the wrench and in the forward limits, at a
    saturating wrench, against central differences within their error estimate. The step
    1e-3 (about 1e-5 of the wrench's components and of the limits) keeps both parts of the
    estimate small: at 1e-5 the rounding of the iterated allocation, about 3 delta / h,
    dominates; at 1e-2 the curvature of the soft limits does."""
    _, T, lo, hi = rov
    weights = jnp.linspace(0.5, 1.5, 8)
    w0 = WRENCH_SCALE * np.array([0.9, -0.5, 0.8, 0.3, -0.4, 0.6])  # saturating

    def f_w(w):
        return jnp.sum(weights * allocate(method, jnp.asarray(T), w, lo, hi, n_iter, 0.5) ** 2)

    g = _fd_check(f"{method} d/dw", f_w, w0, h=1e-3)
    assert np.abs(g).max() > 0

    def f_limits(h):  # through the forward limits
        return jnp.sum(weights * allocate(method, jnp.asarray(T), jnp.asarray(w0), lo, h, n_iter, 0.5))

    _fd_check(f"{method} d/du_max", f_limits, hi, h=1e-3)


def test_smooth_allocation_gradient_wrt_geometry(rov):
    """The gradient of the delivered wrench's error in the thruster positions (through T and
    the allocation) against central differences within their error estimate."""
    p, _, lo, hi = rov
    w0 = jnp.asarray(WRENCH_SCALE * np.array([0.9, -0.5, 0.8, 0.3, -0.4, 0.6]))

    def f(r):
        Tr = thruster_configuration(r, p.directions)
        return jnp.sum((Tr @ allocate("redistributed", Tr, w0, lo, hi, 8, 0.5) - w0) ** 2)

    # f = |T u - w|^2 is a small residual of terms of the size of |w| (~160 here, |T u - w|
    # ~7): its rounding is about 4 |w| / |T u - w| ~ 100 ulps of f, doubled for the
    # allocation's own rounding.
    _fd_check("d/d positions", f, np.asarray(p.positions), h=1e-5, noise_ulps=200.0)


def _rk4_lag(act, ap, model, req, dt, n):
    """Integrate an actuator's state alone (constant request) by RK4."""
    st = act.init(ap, model, jnp.float64)

    def rhs(s):
        return act.dynamics(ap, s, req, model)[1]

    def step(s, _):
        k1 = rhs(s)
        add = lambda a, b, c: jax.tree_util.tree_map(lambda x, y: x + c * y, a, b)
        k2 = rhs(add(s, k1, dt / 2))
        k3 = rhs(add(s, k2, dt / 2))
        k4 = rhs(add(s, k3, dt))
        s = jax.tree_util.tree_map(lambda x, a, b, c, d: x + dt / 6 * (a + 2 * b + 2 * c + d), s, k1, k2, k3, k4)
        return s, None

    return jax.lax.scan(step, st, None, length=n)[0]


def test_thrust_lag_step_response_and_gradient(model6):
    """A constant command: u(t) = u_cmd (1 - exp(-t / tau)) per thruster; gradients of the
    lagged thrust wrt the time constants and the request against central differences."""
    p = preset_thrusters(lag=True, smooth=True, allocation="clip")
    tc = np.linspace(0.02, 0.05, 8)
    p = p.replace(time_constant=jnp.asarray(tc))
    zeta = jnp.asarray(np.r_[0.1, -0.2, 0.3, 0.05, -0.04, 0.3, np.zeros(6)])
    tau0 = np.r_[20.0, -10.0, 15.0, 1.0, -0.5, 2.0, np.zeros(6)]
    req = ActuatorRequest(0.0, zeta, jnp.zeros(12), jnp.asarray(tau0))
    act = thrusters()
    dt, n = 1e-3, 60
    s = _rk4_lag(act, p, model6, req, dt, n)
    u_cmd = np.asarray(act.dynamics(p, act.init(p, model6, jnp.float64), req, model6)[2].thrust_command)
    np.testing.assert_allclose(np.asarray(s.thrust), u_cmd * (1 - np.exp(-n * dt / tc)), rtol=1e-7, atol=1e-12)  # RK4 error ~1e-8

    def f(x):  # x = [time constants (8), vehicle request (6)]: one compilation for both
        r = req._replace(tau_zeta=jnp.concatenate([x[8:], jnp.zeros(6)]))
        return jnp.sum(jnp.linspace(1, 2, 8) * _rk4_lag(act, p.replace(time_constant=x[:8]), model6, r, dt, n).thrust)

    # steps ~1e-3 of each variable's size: 1e-5 s for the time constants, 1e-3 for the request
    g = _fd_check("d/d(tau, request)", f, np.r_[tc, tau0[:6]], h=np.r_[np.full(8, 1e-5), np.full(6, 1e-3)])
    assert np.all(np.abs(g[:8]) > 0)


@pytest.mark.parametrize("dofs", [ALL_DOFS, ("x", "y", "z", "psi")])
def test_thrusters_deliver_the_request_without_saturation(dofs):
    """No lag, no saturation: the plant receives the request (J^T T T^+ J^-T tau = tau),
    checked over a vmapped batch of random states and requests; the joint part passes."""
    model = U.paper_params(vehicle_dofs=dofs)
    p = preset_thrusters(lag=False, model_params=model)
    act = thrusters()
    N = model.n_dof
    rng = np.random.default_rng(5)
    zeta = rng.uniform(-0.6, 0.6, (64, N))
    tau = rng.normal(size=(64, N)) * 2.0
    reqs = ActuatorRequest(jnp.zeros(64), jnp.asarray(zeta), jnp.zeros((64, N)), jnp.asarray(tau))
    out, sd, aux = jax.jit(jax.vmap(lambda r: act.dynamics(p, (), r, model)))(reqs)
    assert sd == ()
    np.testing.assert_allclose(np.asarray(out), tau, rtol=0, atol=1e-12 * np.abs(tau).max())
    assert np.all(np.asarray(aux.saturated) == 0)
    # Independent J: finite differences of the body velocities are not needed; the requested
    # wrench satisfies J^T w = tau_v with J from j1/j2 of the full Euler angles.
    for k in range(3):
        J = np.asarray(vehicle_jacobian(model, jnp.asarray(zeta[k])))
        np.testing.assert_allclose(J.T @ np.asarray(aux.wrench_requested[k]), tau[k, : model.n_vehicle], atol=1e-12)


def test_vehicle_jacobian_matches_body_velocities(model6):
    """J zeta_dot_v = [J1 eta1_dot; J2 eta2_dot] with J1 = rzyx^T and J2 of Eq. (4) by NumPy."""
    phi, th, psi = 0.3, -0.4, 1.1
    zeta = jnp.asarray(np.r_[1.0, 2.0, 3.0, phi, th, psi, np.zeros(6)])
    c, s = np.cos, np.sin
    Rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    Ry = np.array([[c(th), 0, s(th)], [0, 1, 0], [-s(th), 0, c(th)]])
    Rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    J2 = np.array([[1, 0, -s(th)], [0, c(phi), c(th) * s(phi)], [0, -s(phi), c(th) * c(phi)]])
    J = np.zeros((6, 6))
    J[:3, :3], J[3:, 3:] = (Rz @ Ry @ Rx).T, J2
    np.testing.assert_allclose(np.asarray(vehicle_jacobian(model6, zeta)), J, atol=1e-14)


def test_thrusters_with_lag_deliver_the_lagged_thrusts(model6):
    p = preset_thrusters(lag=True)
    act = thrusters()
    st = act.init(p, model6, jnp.float64)
    assert np.asarray(st.thrust).shape == (8,) and np.all(np.asarray(st.thrust) == 0)
    u = jnp.linspace(-5.0, 5.0, 8)
    zeta = jnp.asarray(np.r_[0, 0, 0, 0.2, -0.1, 0.7, np.zeros(6)])
    tau = jnp.asarray(np.r_[30.0, 0, 0, 0, 0, 0, 0.1 * np.ones(6)])
    out, sd, aux = act.dynamics(p, st._replace(thrust=u), ActuatorRequest(0.0, zeta, zeta * 0, tau), model6)
    T = np.asarray(thruster_configuration(p.positions, p.directions))
    J = np.asarray(vehicle_jacobian(model6, zeta))
    np.testing.assert_allclose(np.asarray(out[:6]), J.T @ T @ np.asarray(u), atol=1e-12)
    np.testing.assert_allclose(np.asarray(out[6:]), 0.1, atol=0)
    np.testing.assert_allclose(np.asarray(sd.thrust), (np.asarray(aux.thrust_command) - np.asarray(u)) / 0.029, atol=1e-9)
    np.testing.assert_allclose(np.asarray(aux.wrench_delivered), T @ np.asarray(u), atol=1e-12)


def test_joint_motors_limits_and_lag(model4):
    mp = motor_params([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [-1.0, -1.0, -1.0, -1.0, -1.0, -0.5], time_constant=0.02, model_params=model4)
    act = joint_motors()
    st = act.init(mp, model4, jnp.float64)
    tau = jnp.asarray(np.r_[7.0, 8.0, 9.0, 10.0, 0.5, -2.0, 3.0, 4.5, -3.0, 7.0])
    req = ActuatorRequest(0.0, jnp.zeros(10), jnp.zeros(10), tau)
    out, sd, aux = act.dynamics(mp, st, req, model4)
    np.testing.assert_array_equal(np.asarray(out[:4]), [7.0, 8.0, 9.0, 10.0])  # vehicle passes
    np.testing.assert_array_equal(np.asarray(aux.torque_command), [0.5, -1.0, 3.0, 4.0, -1.0, 6.0])
    np.testing.assert_array_equal(np.asarray(aux.saturated), [0, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(np.asarray(out[4:]), 0.0)  # lagged torque starts at zero
    np.testing.assert_allclose(np.asarray(sd.torque), np.asarray(aux.torque_command) / 0.02)
    # No lag: the limited torque at once; smooth: within log(2)/b of it, inside the limits.
    mp0 = motor_params(2.0, n_joints=6)
    out0 = joint_motors().dynamics(mp0, (), req, model4)[0]
    np.testing.assert_array_equal(np.asarray(out0[4:]), np.clip(np.asarray(tau[4:]), -2, 2))
    mps = motor_params(2.0, n_joints=6, smooth=True, sharpness=20.0)
    outs = np.asarray(joint_motors().dynamics(mps, (), req, model4)[0][4:])
    assert np.all(np.abs(outs - np.clip(np.asarray(tau[4:]), -2, 2)) <= np.log(2) / 20 + 1e-12)
    assert np.all(np.abs(outs) <= 2.0)
    assert abs(outs[1]) < 2.0 - 0.03  # the soft clip bends before the limit


def test_identity_and_combined_actuators(model6):
    tau = jnp.asarray(np.r_[10.0, -5.0, 8.0, 0.5, -0.3, 0.7, 20.0, -20.0, 0.2, 0.1, 0.0, -0.3])
    zeta = jnp.asarray(np.r_[0, 0, 0, 0.1, 0.2, 0.3, np.zeros(6)])
    req = ActuatorRequest(0.0, zeta, zeta * 0, tau)
    out, sd, aux = identity_actuator().dynamics(None, (), req, model6)
    assert identity_actuator().init(None, model6, jnp.float64) == () and sd == () and aux == ()
    np.testing.assert_array_equal(np.asarray(out), np.asarray(tau))
    ap = UVMSActuatorParams(preset_thrusters(lag=False), motor_params(10.0, n_joints=6))
    validate_actuators(ap, model6)
    act = thrusters_and_motors()
    st = act.init(ap, model6, jnp.float64)
    out, sd, aux = jax.jit(act.dynamics)(ap, st, req, model6)
    t_only = thrusters().dynamics(ap.thrusters, (), req, model6)[0]
    m_only = joint_motors().dynamics(ap.motors, (), req, model6)[0]
    np.testing.assert_allclose(np.asarray(out[:6]), np.asarray(t_only[:6]), atol=1e-14)
    np.testing.assert_allclose(np.asarray(out[6:]), np.asarray(m_only[6:]), atol=0)
    np.testing.assert_array_equal(np.asarray(out[6:8]), [10.0, -10.0])
    names = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(aux)[0]]
    assert ".thrusters.thrust" in names and ".motors.saturated" in names


def test_metrics_match_numpy():
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.005, 0.02, 200))
    u = rng.normal(size=(200, 8)) * 20
    sat = (rng.uniform(size=(200, 8)) < 0.3).astype(float)
    wr, wd = rng.normal(size=(200, 6)), rng.normal(size=(200, 6))
    from uvms_jax.actuators import MotorAux, ThrusterAux

    aux = ThrusterAux(jnp.asarray(wr), jnp.asarray(wd), jnp.asarray(u), jnp.asarray(u), jnp.asarray(sat))
    m = thruster_metrics(aux, jnp.asarray(t))
    trap = lambda y: np.trapezoid(y, t, axis=0)
    dur = t[-1] - t[0]
    np.testing.assert_allclose(np.asarray(m.saturation_fraction), trap(sat) / dur, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(m.peak_thrust), np.abs(u).max(0), rtol=0)
    np.testing.assert_allclose(np.asarray(m.wrench_error_rms), np.sqrt(trap((wr - wd) ** 2) / dur), rtol=1e-12)
    np.testing.assert_allclose(float(m.energy_proxy), trap(np.sum(np.abs(u) ** 1.5, 1)), rtol=1e-12)
    # Constant thrusts on a uniform grid: E = sum |u_i|^1.5 * duration exactly.
    tt = jnp.linspace(0.0, 2.0, 11)
    uc = jnp.broadcast_to(jnp.asarray([10.0, -4.0, 0, 0, 0, 0, 0, 1.0]), (11, 8))
    mc = thruster_metrics(
        aux._replace(thrust=uc, saturated=jnp.ones((11, 8)), wrench_requested=jnp.zeros((11, 6)), wrench_delivered=jnp.zeros((11, 6))), tt
    )
    np.testing.assert_allclose(float(mc.energy_proxy), 2.0 * (10**1.5 + 4**1.5 + 1.0), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(mc.saturation_fraction), 1.0, rtol=1e-13)
    maux = MotorAux(jnp.asarray(wr), jnp.asarray(wd), jnp.asarray(wd), jnp.asarray(sat[:, :6]))
    mm_ = motor_metrics(maux, jnp.asarray(t))
    np.testing.assert_allclose(np.asarray(mm_.torque_error_rms), np.sqrt(trap((wr - wd) ** 2) / dur), rtol=1e-12)
    # The energy proxy is differentiable at zero thrust: |u|^1.5 has slope 0 there (exactly
    # what the symmetric central difference of |u|^1.5 gives), so its gradient is 0, not NaN.
    energy = jax.jit(lambda x: thruster_metrics(aux._replace(thrust=x), jnp.asarray(t)).energy_proxy)
    grad_energy = jax.jit(jax.grad(energy))
    np.testing.assert_array_equal(np.asarray(grad_energy(jnp.zeros((200, 8)))), 0.0)
    # At the random thrusts (none near 0, where |u|^1.5 curves fast) the gradient along
    # random directions agrees with central differences within their error estimate.
    dirs, h = [rng.normal(size=u.shape) for _ in range(4)], 1e-5
    assert np.abs(u).min() > 100 * h * max(np.abs(d).max() for d in dirs)
    g = np.asarray(grad_energy(jnp.asarray(u)))
    cd = central_difference(lambda x: float(energy(jnp.asarray(x))), u, dirs, h)
    assert_matches_central_difference("d energy proxy / d thrust", [np.sum(g * d) for d in dirs], cd)


# ----------------------------------------------------------------------------------------
# Bad input: one-line ValueError naming the field, before anything compiles.

GOOD_R = np.array([[0.2, 0.1, 0.0], [0.2, -0.1, 0.0], [-0.2, 0.1, 0.0], [-0.2, -0.1, 0.0]])
GOOD_D = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 0]])


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"directions": np.r_[GOOD_D[:3], [[0.0, 0.0, 0.0]]]}, r"^thrusters\.directions\[3\]: zero length"),
        (
            {"thrust_min": [-1.0, -1.0, 2.0, -1.0], "thrust_max": 2.0},
            r"^thrusters\.thrust_min\[2\] = 2\.0 >= thrusters\.thrust_max\[2\] = 2\.0",
        ),
        (
            {"thrust_min": -1.0, "thrust_max": [1.0, -3.0, 1.0, 1.0]},
            r"^thrusters\.thrust_min\[1\] = -1\.0 >= thrusters\.thrust_max\[1\] = -3\.0",
        ),
        ({"time_constant": [0.01, -0.02, 0.01, 0.01]}, r"^thrusters\.time_constant\[1\] = -0\.02: allowed range is \(0, inf\) s"),
        ({"time_constant": 0.0}, r"^thrusters\.time_constant\[0\] = 0\.0: allowed range is \(0, inf\) s"),
        ({"directions": GOOD_D[:3]}, r"^thrusters\.directions has shape \(3, 3\), expected \(4, 3\)"),
        ({"positions": np.zeros((4, 2))}, r"^thrusters\.positions has shape \(4, 2\)"),
        ({"thrust_max": [1.0, np.nan, 1.0, 1.0]}, r"^thrusters\.thrust_max = .*must be finite"),
        ({"allocation": "qp"}, r"^thrusters\.allocation = 'qp': must be one of"),
        ({"n_iter": -1}, r"^thrusters\.n_iter = -1"),
        ({"smooth": True, "sharpness": 0.0}, r"^thrusters\.sharpness = 0\.0: allowed range is \(0, inf\)"),
    ],
)
def test_bad_thruster_input(kw, match):
    args = {"positions": GOOD_R, "directions": GOOD_D, "thrust_min": -1.0, "thrust_max": 1.0, "time_constant": 0.01}
    args.update(kw)
    with pytest.raises(ValueError, match=match) as e:
        thruster_params(
            args.pop("positions"), args.pop("directions"), args.pop("thrust_min"), args.pop("thrust_max"), args.pop("time_constant"), **args
        )
    assert "\n" not in str(e.value)


def test_rank_below_free_dofs_is_refused(model4, model6):
    # Four thrusters in a plane: rank 4 at most, below the six free dofs.
    with pytest.raises(
        ValueError,
        match=r"^thrusters: the configuration matrix T has rank 4 on the free vehicle dofs \['x', 'y', 'z', 'phi', 'theta', 'psi'\], needs 6",
    ):
        thruster_params(GOOD_R, GOOD_D, -1.0, 1.0, model_params=model6)
    # Enough for the paper's four dofs (X, Y, Z, N rows).
    thruster_params(GOOD_R, GOOD_D, -1.0, 1.0, model_params=model4)
    # Parallel thrusters: rank 2 on (x, y, z, psi).
    with pytest.raises(
        ValueError, match=r"^thrusters: the configuration matrix T has rank 2 on the free vehicle dofs \['x', 'y', 'z', 'psi'\], needs 4"
    ):
        thruster_params(GOOD_R, np.tile([1.0, 0, 0], (4, 1)), -1.0, 1.0, model_params=model4)


@pytest.mark.parametrize(
    "args,kw,match",
    [
        (
            ([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [-1.0, 2.0, -1.0, -1.0, -1.0, -1.0]),
            {},
            r"^motors\.torque_min\[1\] = 2\.0 >= motors\.torque_max\[1\] = 2\.0: min must be below max",
        ),
        ((1.0, None, [0.1, 0.1, -0.1, 0.1, 0.1, 0.1]), {}, r"^motors\.time_constant\[2\] = -0\.1: allowed range is \(0, inf\) s"),
        (([1.0, 2.0, 3.0],), {}, r"^motors\.torque_min has shape \(3,\), expected \(6,\)"),
        ((-1.0,), {}, r"^motors\.torque_min\[0\] = 1\.0 >= motors\.torque_max\[0\] = -1\.0"),
        ((1.0,), {"sharpness": -1.0}, r"^motors\.sharpness = -1\.0"),
    ],
)
def test_bad_motor_input(model4, args, kw, match):
    with pytest.raises(ValueError, match=match) as e:
        motor_params(*args, model_params=model4, **kw)
    assert "\n" not in str(e.value)


def test_bad_combined_input_names_the_part(model6):
    ap = UVMSActuatorParams(preset_thrusters(lag=False), motor_params(1.0, n_joints=6))
    bad = ap.replace(motors=ap.motors.replace(torque_max=jnp.full(6, -2.0)))
    with pytest.raises(ValueError, match=r"^actuators\.motors\.torque_min\[0\] = -1\.0 >= actuators\.motors\.torque_max\[0\] = -2\.0"):
        validate_actuators(bad, model6)
    bad = ap.replace(thrusters=ap.thrusters.replace(directions=ap.thrusters.directions.at[5].set(0.0)))
    with pytest.raises(ValueError, match=r"^actuators\.thrusters\.directions\[5\]: zero length"):
        validate_actuators(bad, model6)


def test_actuator_vmaps_over_its_parameters(model6):
    """A batch of thruster limits (one leading axis on the parameter leaves) through the
    jitted actuator equals the members one by one; the wrench error grows as limits shrink."""
    p = preset_thrusters(lag=False)
    zeta = jnp.asarray(np.r_[0, 0, 0, 0.1, -0.1, 0.4, np.zeros(6)])
    req = ActuatorRequest(0.0, zeta, zeta * 0, jnp.asarray(np.r_[60.0, 40.0, 80.0, 5.0, -3.0, 6.0, np.zeros(6)]))
    scales = jnp.asarray([0.25, 0.5, 1.0, 2.0])
    batch = p.replace(thrust_max=scales[:, None] * p.thrust_max, thrust_min=scales[:, None] * p.thrust_min)
    act = thrusters()
    axes = p.replace(**{f: None for f in ("positions", "directions", "time_constant", "sharpness")}, thrust_max=0, thrust_min=0)
    out, _, aux = jax.jit(jax.vmap(act.dynamics, in_axes=(axes, None, None, None)))(batch, (), req, model6)
    for k in range(4):
        one = act.dynamics(p.replace(thrust_max=batch.thrust_max[k], thrust_min=batch.thrust_min[k]), (), req, model6)[0]
        np.testing.assert_allclose(np.asarray(out[k]), np.asarray(one), rtol=1e-12, atol=1e-12)
    err = np.linalg.norm(np.asarray(aux.wrench_requested - aux.wrench_delivered), axis=1)
    assert np.all(np.diff(err) <= 1e-9) and err[0] > 1.0 and err[-1] < 1e-9
