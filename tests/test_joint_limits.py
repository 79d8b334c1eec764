"""The plant's joint stops (`uvms_jax.dynamics.JointLimits`): the limit torque's law in both
modes, its gradient against central differences, its place in the true plant only, the
preset's stops from its file, a joint pushed into its stop, and the errors for bad input.

Tolerances: the law is compared with the same formula in numpy (a few ulps of k s); the
plant's accelerations with and without stops differ by M^-1 tau_lim, compared to the
solve's rounding (cond(M) eps |zeta_ddot|, with cond(M) computed); the central difference
of a C^1 function with a piecewise-quadratic second derivative has error below h^2 max|f'''|
/ 6 plus the rounding eps |f| / h, both bounded from the law's constants.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uvms_jax as U
from uvms_jax.dynamics import (
    joint_limit_metrics,
    joint_limit_torque,
    joint_limits,
    limit_gains,
    penetration_bound,
    plant_limit_torque,
)
from uvms_jax.integrators import RK4
from uvms_jax.presets import load_preset, preset_joint_limits, preset_params

EPS = np.finfo(np.float64).eps
NAME = "bluerov2-alpha5"


def _lim(smooth=False, width=0.01):
    return joint_limits([-1.0, 0.0, -0.5], [1.0, 2.0, 0.5], [100.0, 200.0, 50.0], [3.0, 4.0, 0.5], smooth=smooth, width=width)


def test_hard_law_is_zero_inside_and_a_spring_damper_beyond():
    """Inside [q_min, q_max] the torque is exactly 0 at any speed; beyond a stop it is
    -k s - c q_dot (upper stop) and +k s - c q_dot (lower stop)."""
    lim = _lim()
    rng = np.random.default_rng(0)
    q_in = rng.uniform(np.asarray(lim.q_min), np.asarray(lim.q_max), (50, 3))
    qd = rng.normal(size=(50, 3))
    tau = jax.vmap(lambda q, v: joint_limit_torque(lim, q, v))(q_in, qd)
    np.testing.assert_array_equal(np.asarray(tau), 0.0)
    k, c = np.asarray(lim.stiffness), np.asarray(lim.damping)
    s = np.array([0.1, 0.3, 0.05])
    for sign, q in ((-1.0, np.asarray(lim.q_max) + s), (1.0, np.asarray(lim.q_min) - s)):
        got = np.asarray(joint_limit_torque(lim, q, qd[0]))
        want = sign * k * s - c * qd[0]
        np.testing.assert_allclose(got, want, rtol=0, atol=8 * EPS * np.max(np.abs(k * s) + np.abs(c * qd[0])))


def test_smooth_law_matches_hard_beyond_the_width_and_has_the_ramp_inside_it():
    """Smooth mode: zero inside the range; within w of a stop the spring is k s^2 / (2 w)
    and the damping gate x^2 (3 - 2 x); beyond w it is the hard law less k w / 2."""
    w = 0.01
    lim, hard = _lim(True, w), _lim(False)
    k, c = np.asarray(lim.stiffness), np.asarray(lim.damping)
    v = np.array([0.3, -0.2, 0.1])
    np.testing.assert_array_equal(np.asarray(joint_limit_torque(lim, np.zeros(3) + [0.0, 1.0, 0.0], v)), 0.0)
    s = np.full(3, 0.4 * w)
    x = s / w
    got = np.asarray(joint_limit_torque(lim, np.asarray(lim.q_max) + s, v))
    want = -k * s**2 / (2 * w) - c * x**2 * (3 - 2 * x) * v
    np.testing.assert_allclose(got, want, rtol=0, atol=16 * EPS * np.max(np.abs(k * s) + np.abs(c * v)))
    s = np.full(3, 5 * w)
    got = np.asarray(joint_limit_torque(lim, np.asarray(lim.q_min) - s, v))
    want = np.asarray(joint_limit_torque(hard, np.asarray(hard.q_min) - s, v)) - k * w / 2
    np.testing.assert_allclose(got, want, rtol=0, atol=16 * EPS * np.max(np.abs(k * s) + np.abs(c * v)))


@pytest.mark.parametrize("s_over_w", [-0.5, 0.2, 0.7, 1.5])
def test_smooth_law_gradient_matches_central_differences(s_over_w):
    """d tau / d q and d tau / d q_dot of the smooth law (C^1 everywhere) against central
    differences with h = 1e-5 w: the truncation error is at most h^2 / 6 max|f'''| (f''' of
    the ramp is 0, of the gate 12 c |q_dot| / w^3), plus the rounding 2 eps |f| / h, plus the
    rounding of q +- h itself (the step is h to eps |q|: 2 eps |q| / h |f'|)."""
    w = 0.01
    lim = _lim(True, w)
    q = np.asarray(lim.q_max) + s_over_w * w
    v = np.array([0.3, -0.2, 0.1])
    k, c = np.asarray(lim.stiffness), np.asarray(lim.damping)
    h = 1e-5 * w
    f = lambda qq: joint_limit_torque(lim, qq, v)
    J = np.asarray(jax.jacfwd(f)(jnp.asarray(q)))
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fd = (np.asarray(f(q + e)) - np.asarray(f(q - e))) / (2 * h)
        scale = np.max(np.abs(k * w) + np.abs(c * v))
        tol = h**2 / 6 * 12 * c[i] * abs(v[i]) / w**3 + 2 * EPS * scale / h + 2 * EPS * abs(q[i]) / h * abs(J[i, i])
        assert abs(J[i, i] - fd[i]) <= tol, (i, J[i, i], fd[i], tol)
    Jv = np.asarray(jax.jacfwd(lambda vv: joint_limit_torque(lim, jnp.asarray(q), vv))(jnp.asarray(v)))
    x = np.clip((q - np.asarray(lim.q_max)) / w, 0, 1)  # s as the law computes it (q - q_max rounded)
    np.testing.assert_allclose(np.diag(Jv), -c * x**2 * (3 - 2 * x), rtol=0, atol=8 * EPS * np.max(c))


def test_the_true_plant_feels_the_stops_and_the_nominal_model_does_not():
    """forward_dynamics of the true plant with stops equals the one without plus
    M^-1 tau_lim (same evaluation, both forms); inside the range they are equal bit for
    bit; the nominal model (true_plant=False) ignores the stops."""
    p0 = U.paper_params()
    n = p0.n_joints
    lim = joint_limits(np.full(n, -0.2), np.full(n, 0.2), np.full(n, 500.0), np.full(n, 5.0))
    p = p0.replace(joint_limits=lim)
    rng = np.random.default_rng(1)
    zeta = jnp.asarray(np.concatenate([rng.normal(size=4) * 0.1, rng.uniform(-0.5, 0.5, n)]))
    zd = jnp.asarray(rng.normal(size=p.n_dof) * 0.2)
    tau = jnp.asarray(rng.normal(size=p.n_dof) * 10)
    tau_lim = plant_limit_torque(p, zeta, zd)
    assert np.all(np.asarray(tau_lim)[:4] == 0) and np.any(np.asarray(tau_lim)[4:] != 0)
    M = np.asarray(U.mass_matrix(p0, zeta)) * float(p0.uncertainty.mass)
    for method in ("jacobian", "recursive"):
        pe, pe0 = U.with_evaluation(p, method), U.with_evaluation(p0, method)
        a = np.asarray(U.forward_dynamics(pe, zeta, zd, tau))
        a0 = np.asarray(U.forward_dynamics(pe0, zeta, zd, tau))
        want = np.linalg.solve(M, np.asarray(tau_lim))
        tol = 64 * np.linalg.cond(M) * EPS * (np.max(np.abs(a)) + np.max(np.abs(a0)))
        np.testing.assert_allclose(a - a0, want, rtol=0, atol=tol)
        nom = U.forward_dynamics(pe, zeta, zd, tau, true_plant=False)
        np.testing.assert_array_equal(np.asarray(nom), np.asarray(U.forward_dynamics(pe0, zeta, zd, tau, true_plant=False)))
    inside = zeta.at[4:].set(0.1)
    np.testing.assert_array_equal(np.asarray(U.forward_dynamics(p, inside, zd, tau)), np.asarray(U.forward_dynamics(p0, inside, zd, tau)))


def test_preset_stops_are_the_files_ranges_with_gains_for_the_step():
    """The preset's stops are ``[arm_joints] lower/upper``; the file's stiffness and damping
    are `limit_gains` at zeta0 for ``limit_dt`` to their 4 printed digits (relative 5e-4);
    another dt scales k by (limit_dt / dt)^2 and c by limit_dt / dt."""
    d = load_preset(NAME)
    a = d["arm_joints"]
    p = preset_params(NAME)
    np.testing.assert_array_equal(np.asarray(p.joint_limits.q_min), a["lower"])
    np.testing.assert_array_equal(np.asarray(p.joint_limits.q_max), a["upper"])
    assert preset_params(NAME, joint_limits=False).joint_limits is None
    k, c, _ = limit_gains(preset_params(NAME, joint_limits=False), np.asarray(d["initial"]["zeta0"]), a["limit_dt"])
    np.testing.assert_allclose(np.asarray(p.joint_limits.stiffness), k, rtol=5e-4)
    np.testing.assert_allclose(np.asarray(p.joint_limits.damping), c, rtol=5e-4)
    half = preset_joint_limits(NAME, dt=a["limit_dt"] / 2)
    np.testing.assert_allclose(np.asarray(half.stiffness), 4 * np.asarray(a["limit_stiffness"]), rtol=4 * EPS)
    np.testing.assert_allclose(np.asarray(half.damping), 2 * np.asarray(a["limit_damping"]), rtol=4 * EPS)


def test_a_joint_pushed_into_its_stop_stays_within_the_stated_penetration():
    """The preset's wrist starts at rest on its lower stop and is pushed into it by its
    motor's full torque T = 0.6 N m (vacuum, no gravity: only internal forces) for 0.25 s
    with RK4 at the stops' step: the penetration never exceeds `penetration_bound` at
    contact speed 0 and the largest inertia m = 1 / (M^-1)_44 the wrist has over the run
    (T / k plus the overshoot of the damping ratio that m gives), settles at T / k within
    that overshoot, and the time at the limit is the whole run. The integrated contact mode
    (omega dt = 1) differs from the continuous one by RK4's amplification error per step,
    |R(-1) - e^-1| / e^-1 = 1.9 % (R(x) = 1 + x + x^2/2 + x^3/6 + x^4/24): the allowance."""
    p = preset_params(NAME)
    p = p.replace(fluid=False, fluid_params=p.fluid_params.replace(gravity=jnp.asarray(0.0)))
    lim = p.joint_limits
    a = load_preset(NAME)["arm_joints"]
    dt = float(a["limit_dt"])
    zeta0 = jnp.asarray(load_preset(NAME)["initial"]["zeta0"]).at[9].set(float(lim.q_min[3]))
    T = float(a["torque_max"][3])
    tau = jnp.zeros(p.n_dof).at[9].set(-T)
    f = lambda t, y: (y[1], U.forward_dynamics(p, y[0], y[1], tau))

    @jax.jit
    def run(y):
        def body(y, _):
            y = RK4.step(f, 0.0, y, dt)
            return y, (y[0], 1.0 / jnp.diag(jnp.linalg.inv(U.mass_matrix(p, y[0]) * p.uncertainty.mass))[9])

        return jax.lax.scan(body, y, None, length=100)[1]

    zeta, m_eff = (np.asarray(x) for x in run((zeta0, jnp.zeros(p.n_dof))))
    pen = float(lim.q_min[3]) - zeta[:, 9]
    k = float(lim.stiffness[3])
    m = np.full(4, np.max(m_eff))
    bound = float(penetration_bound(lim, np.array([0, 0, 0, T]), np.zeros(4), m)[3])
    print(f"max penetration {np.max(pen):.6e} rad, T/k {T / k:.6e} rad, bound {bound:.6e} rad")
    assert T / k <= bound < 1.01 * T / k
    rk4 = abs((1 - 1 + 1 / 2 - 1 / 6 + 1 / 24) - np.exp(-1.0)) / np.exp(-1.0)
    assert np.max(pen) <= bound * (1 + rk4)
    assert np.min(pen[50:]) >= T / k * (1 - rk4)
    t = np.arange(1, 101) * dt
    mt = joint_limit_metrics(lim, zeta[:, 6:], t)
    np.testing.assert_allclose(np.asarray(mt.time_at_limit), [0.0, 0.0, 0.0, 1.0], rtol=0, atol=len(t) * EPS)  # a sum of 100 weights
    np.testing.assert_allclose(np.asarray(mt.max_penetration), [0, 0, 0, np.max(pen)], rtol=0, atol=0)


@pytest.mark.parametrize(
    "kw, match",
    [
        (
            dict(q_min=[0.0, 1.0], q_max=[1.0, 1.0]),
            r"joint_limits.q_min\[1\] = 1.0 >= joint_limits.q_max\[1\] = 1.0: min must be below max \(rad\)",
        ),
        (dict(stiffness=[1.0, 0.0]), r"joint_limits.stiffness = \[1.0, 0.0\]: allowed range is \(0, inf\) N m/rad"),
        (dict(damping=-1.0), r"joint_limits.damping = \[-1.0, -1.0\]: allowed range is \[0, inf\) N m s/rad"),
        (dict(q_max=[1.0, np.inf]), r"joint_limits.q_max = \[1.0, inf\]: must be finite"),
        (dict(width=0.0), r"joint_limits.width = 0.0: allowed range is \(0, inf\) rad"),
    ],
)
def test_bad_limits_are_named(kw, match):
    args = dict(q_min=[0.0, 0.0], q_max=[1.0, 1.0], stiffness=10.0, damping=1.0)
    width = kw.pop("width", 1e-3)
    args.update(kw)
    with pytest.raises(ValueError, match="^" + match + "$"):
        joint_limits(**args, width=width, n_joints=2)


def test_params_with_stops_of_the_wrong_length_are_refused():
    p = U.paper_params()
    with pytest.raises(ValueError, match=r"params.joint_limits.q_min has shape \(3,\): expected \(6,\)"):
        U.validate_params(p.replace(joint_limits=_lim()))


def test_stops_in_toml_tables():
    """``[joint_limits]`` sets the paper model's stops (all four per-joint keys needed),
    changes a preset's (missing keys keep the file's), ``enabled = false`` removes them,
    and `params_to_dict` writes them back; bad tables are named."""
    from uvms_jax import params_from_dict, params_to_dict

    n = 6
    d = {"joint_limits": {"q_min": [-1.0] * n, "q_max": [1.0] * n, "stiffness": [1e3] * n, "damping": [10.0] * n, "smooth": True}}
    p = params_from_dict(d)
    np.testing.assert_array_equal(np.asarray(p.joint_limits.q_max), 1.0)
    assert p.joint_limits.smooth is True
    back = params_from_dict(params_to_dict(p))
    for f in ("q_min", "q_max", "stiffness", "damping", "width"):
        np.testing.assert_array_equal(np.asarray(getattr(back.joint_limits, f)), np.asarray(getattr(p.joint_limits, f)))
    assert back.joint_limits.smooth is True
    pp = preset_params(NAME)
    q = params_from_dict({"joint_limits": {"q_max": [6.3, 3.8, 3.5, 3.12]}}, base=pp)
    np.testing.assert_array_equal(np.asarray(q.joint_limits.q_max), [6.3, 3.8, 3.5, 3.12])
    np.testing.assert_array_equal(np.asarray(q.joint_limits.stiffness), np.asarray(pp.joint_limits.stiffness))
    assert params_from_dict({"joint_limits": {"enabled": False}}, base=pp).joint_limits is None
    bad = [
        ({"q_min": [0.0] * n}, r"\[joint_limits\] missing key\(s\) \['q_max', 'stiffness', 'damping'\]"),
        ({**d["joint_limits"], "damping": [-1.0] * n}, r"joint_limits.damping = \[-1.0, .*\]: allowed range is \[0, inf\) N m s/rad"),
        ({"enabled": "no"}, r"\[joint_limits\] enabled = 'no': expected true or false"),
    ]
    for table, match in bad:
        with pytest.raises(ValueError, match=match):
            params_from_dict({"joint_limits": table})
    with pytest.raises(ValueError, match=r"\[joint_limits\] q_max has shape \(3,\): expected 4 numbers"):
        params_from_dict({"joint_limits": {"q_max": [6.3, 3.8, 3.5]}}, base=pp)
