"""Trajectories as values: Eq. (42), timed waypoints (min-jerk and quintic segments), a cubic
spline through poses and a user's function, through one protocol (`Trajectory.pose`).

Checked against independent computations: Eq. (42) bitwise against its formula; the quintic
segments' boundary conditions to float64 rounding; rates and accelerations against central
differences (error bound: Richardson truncation estimate plus rounding, `conftest`); the
spline's positions against SciPy's `CubicSpline`; slerp against the textbook sine formula
and unit norm to rounding; the CLIKA error at t = 0 after `start_on_trajectory` at
`solve_ik`'s tolerance; every bad ``[trajectory]`` value as a one-line ``uvms-sim`` error
with exit status 2 before anything compiles. The closed-loop checks (the README's own
controller on waypoints, ``jax.grad`` with respect to a waypoint, ``uvms-sim`` writing its
outputs) compile a rollout and are marked slow.
"""

import importlib.util
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_matches_central_difference, assert_usage_error, central_difference

import uvms_jax as uv
from uvms_jax.kinematics import (
    TrajectoryParams,
    desired_pose,
    desired_rates,
    euler_from_quat,
    min_jerk_phase,
    quintic_hermite,
    read_trajectory_table,
    slerp,
    trajectory_from_dict,
    trajectory_to_dict,
    validate_trajectory,
)

EPS = float(np.finfo(float).eps)
ROOT = Path(__file__).resolve().parents[1]
TIMES = [0.0, 1.0, 2.5, 3.0]
POSES = [
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [1.0, 2.0, -1.0, 0.3, 0.2, -0.5],
    [1.5, 0.0, 0.5, -0.2, -0.1, 1.5],
    [1.0, -0.5, 0.0, 0.1, 0.3, 2.9],
]


def _kinds():
    f = lambda p, t: p["a"] * jnp.array([jnp.sin(t), jnp.cos(2 * t), t**2, 0.1 * jnp.sin(t), 0.2 * jnp.cos(t), t])
    return {
        "paper": uv.paper_trajectory(),
        "min_jerk": uv.waypoint_trajectory(TIMES, POSES),
        "quintic": uv.waypoint_trajectory(TIMES, POSES, segment="quintic"),
        "spline_clamped": uv.spline_trajectory(TIMES, POSES),
        "spline_natural": uv.spline_trajectory(TIMES, POSES, bc="natural"),
        "function": uv.function_trajectory(f, {"a": jnp.asarray(0.7)}),
    }


KINDS = _kinds()


@jax.jit
def _rates_jit(traj, t):
    vel = lambda s: desired_rates(traj, s)[1]
    x, v, _ = desired_rates(traj, t)
    return x, v, jax.jvp(vel, (t,), (jnp.ones_like(t),))[1]


def _rates(traj, t):
    """Pose, velocity and acceleration at t by forward-mode AD (as the CLIKA takes them)."""
    return tuple(np.asarray(x) for x in _rates_jit(traj, jnp.asarray(t, float)))


# ------------------------------------------------------------------------------ Eq. (42)
def test_paper_kind_is_eq42_bitwise():
    tr = uv.paper_trajectory()
    old = lambda t: tr.offset + tr.cos_amp * jnp.cos(tr.omega * t) + tr.sin_amp * jnp.sin(tr.omega * t) + tr.rate * t
    for t in (0.0, 0.37, 12.5, 49.95):
        t = jnp.asarray(t)
        np.testing.assert_array_equal(np.asarray(desired_pose(tr, t)), np.asarray(old(t)))
        _, v_old = jax.jvp(old, (t,), (jnp.ones(()),))
        np.testing.assert_array_equal(np.asarray(desired_rates(tr, t)[1]), np.asarray(v_old))
    assert isinstance(tr, uv.Trajectory) and uv.TrajectoryParams is TrajectoryParams


# ------------------------------------------------------------------ boundary conditions
def test_quintic_segment_boundary_conditions_to_rounding():
    """Value, velocity and acceleration at both ends of `quintic_hermite` (d/dt = d/dtau / h);
    bound: a few roundings of each term's size."""
    rng = np.random.default_rng(0)
    p0, v0, a0, p1, v1, a1 = (jnp.asarray(rng.normal(size=3)) for _ in range(6))
    h = 1.7
    f = lambda tau: quintic_hermite(p0, v0, a0, p1, v1, a1, tau, h)
    d1 = lambda tau: jax.jvp(f, (tau,), (jnp.ones(()),))[1] / h
    d2 = lambda tau: jax.jvp(d1, (tau,), (jnp.ones(()),))[1] / h
    size = float(jnp.max(jnp.abs(jnp.stack([p0, p1, h * v0, h * v1, h * h * a0, h * h * a1]))))
    for tau, p, v, a in ((0.0, p0, v0, a0), (1.0, p1, v1, a1)):
        tau = jnp.asarray(tau)
        np.testing.assert_allclose(f(tau), p, rtol=0, atol=64 * EPS * size)
        np.testing.assert_allclose(d1(tau), v, rtol=0, atol=64 * EPS * size / h)
        np.testing.assert_allclose(d2(tau), a, rtol=0, atol=256 * EPS * size / h**2)
    # zero end rates: the min-jerk phase s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5
    z = jnp.zeros(3)
    tau = jnp.linspace(0.0, 1.0, 11)
    mj = jax.vmap(lambda s: quintic_hermite(p0, z, z, p1, z, z, s, h))(tau)
    np.testing.assert_allclose(mj, p0 + (p1 - p0) * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)[:, None], rtol=0, atol=16 * EPS * size)
    np.testing.assert_allclose(min_jerk_phase(tau), 10 * tau**3 - 15 * tau**4 + 6 * tau**5, rtol=0, atol=4 * EPS)


@pytest.mark.parametrize("segment", ["min_jerk", "quintic"])
def test_waypoints_hit_with_their_rates(segment):
    """At every waypoint time: the pose as given; the position's velocity and acceleration
    those of the waypoint (min-jerk: zero); the Euler rates zero (the orientation's phase is
    the min-jerk one, s' = s'' = 0 there). A time outside the span holds the end pose."""
    tr = KINDS[segment]
    V = np.zeros((4, 3)) if segment == "min_jerk" else np.asarray(tr.velocities)
    P = np.asarray(POSES)
    size = np.max(np.abs(P))
    for i, t in enumerate(TIMES):
        x, v, a = _rates(tr, t)
        np.testing.assert_allclose(x, P[i], rtol=0, atol=16 * EPS * size)
        np.testing.assert_allclose(v[:3], V[i], rtol=0, atol=64 * EPS * size / 0.5)
        np.testing.assert_allclose(a[:3], 0.0, rtol=0, atol=256 * EPS * size / 0.25)
        np.testing.assert_allclose(v[3:], 0.0, rtol=0, atol=64 * EPS * size / 0.5)
        np.testing.assert_allclose(a[3:], 0.0, rtol=0, atol=256 * EPS * size / 0.25)
    for t, i in ((-1.0, 0), (7.0, -1)):
        x, v, _ = _rates(tr, t)
        np.testing.assert_allclose(x, P[i], rtol=0, atol=16 * EPS * size)
        np.testing.assert_array_equal(v, 0.0)
    if segment == "quintic":  # default velocities: centred differences inside, zero at the ends
        inner = (P[2:, :3] - P[:-2, :3]) / (np.asarray(TIMES[2:]) - np.asarray(TIMES[:-2]))[:, None]
        np.testing.assert_allclose(V, np.vstack([np.zeros(3), inner, np.zeros(3)]), rtol=1e-15, atol=0)


def test_spline_matches_scipy_and_hits_waypoint_orientations():
    from scipy.interpolate import CubicSpline

    P = np.asarray(POSES)
    ts = np.linspace(0.0, 3.0, 31)
    for bc, scipy_bc in (("clamped", "clamped"), ("natural", "natural")):
        tr = KINDS[f"spline_{bc}"]
        ref = CubicSpline(TIMES, P[:, :3], bc_type=scipy_bc)
        got, v, _ = (np.asarray(x) for x in jax.vmap(_rates_jit, (None, 0))(tr, jnp.asarray(ts)))
        np.testing.assert_allclose(got[:, :3], ref(ts), rtol=0, atol=64 * EPS * np.max(np.abs(P)))
        np.testing.assert_allclose(v[:, :3], ref(ts, 1), rtol=0, atol=1e3 * EPS * np.max(np.abs(P)))
        for i, t in enumerate(TIMES):
            np.testing.assert_allclose(_rates(tr, t)[0], P[i], rtol=0, atol=32 * EPS * np.max(np.abs(P)))


# -------------------------------------------------------------- rates against differences
@pytest.mark.parametrize("kind", sorted(KINDS))
def test_rates_and_accelerations_against_central_differences(kind):
    """Velocity (forward-mode AD of the pose) and acceleration (AD of the velocity) against
    central differences at times inside segments (each kind is C-infinity there)."""
    tr = KINDS[kind]
    ts = [0.4, 1.7, 2.8] if kind != "paper" else [0.4, 17.0, 33.3]
    pose = lambda t: _rates(tr, t)[0]
    vel = lambda t: _rates(tr, t)[1]
    for t in ts:
        _, v, a = _rates(tr, t)
        for name, f, ad in (("velocity", pose, v), ("acceleration", vel, a)):
            cd = central_difference(f, np.asarray(t), [np.ones(())], 1e-3)
            scale = np.max(np.abs(cd.value)) * np.ones(6)
            assert_matches_central_difference(f"{kind} {name} at t = {t}", ad[None], cd, floor=1e-12 * scale[0], scale=scale)


# -------------------------------------------------------------------------- quaternions
def test_slerp_unit_norm_ends_and_textbook_formula():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(2, 4))
    q0, q1 = (jnp.asarray(x / np.linalg.norm(x)) for x in q)
    q1 = jnp.where(jnp.dot(q0, q1) < 0, -q1, q1)
    s = jnp.linspace(0.0, 1.0, 21)
    got = jax.vmap(lambda u: slerp(q0, q1, u))(s)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, rtol=0, atol=8 * EPS)
    W = np.arccos(float(jnp.dot(q0, q1)))
    ref = (np.sin((1 - s) * W)[:, None] * q0 + np.sin(s * W)[:, None] * q1) / np.sin(W)
    np.testing.assert_allclose(got, ref, rtol=0, atol=64 * EPS)
    np.testing.assert_allclose(got[0], q0, rtol=0, atol=8 * EPS)
    np.testing.assert_allclose(got[-1], q1, rtol=0, atol=8 * EPS)
    # equal orientations: the value is q0 and the gradient finite (the series branch)
    g = jax.grad(lambda a: jnp.sum(slerp(q0, a, 0.3) * jnp.arange(4.0)))(q0)
    assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(slerp(q0, q0, 0.3), q0, rtol=0, atol=8 * EPS)
    # the Euler angles of a quaternion round-trip through uv.quat_from_euler
    eta = jnp.asarray([0.3, -0.4, 2.0])
    np.testing.assert_allclose(euler_from_quat(uv.kinematics.quat_from_euler(eta)), eta, rtol=0, atol=16 * EPS)


@pytest.mark.parametrize("kind", ["min_jerk", "spline_clamped"])
def test_interpolated_orientation_is_a_unit_quaternion_and_hits_the_waypoints(kind):
    """The orientation between waypoints, as a quaternion (Q(eta(t))), equals the interpolant
    whose norm is 1 to rounding; at the waypoints it is the waypoint's."""
    tr = KINDS[kind]
    qe = uv.kinematics.quat_from_euler
    for i, t in enumerate(TIMES):
        d = np.asarray(qe(desired_pose(tr, t)[3:])) @ np.asarray(qe(jnp.asarray(POSES[i][3:])))
        assert abs(abs(d) - 1.0) <= 16 * EPS
    if kind == "min_jerk":  # slerp on the min-jerk phase, between the waypoints' quaternions
        t = 1.6
        tau = (t - 1.0) / 1.5
        Q0, Q1 = qe(jnp.asarray(POSES[1][3:])), qe(jnp.asarray(POSES[2][3:]))
        q = slerp(Q0, Q1, min_jerk_phase(jnp.asarray(tau)))
        np.testing.assert_allclose(float(jnp.linalg.norm(q)), 1.0, rtol=0, atol=8 * EPS)
        d = float(jnp.dot(q, qe(desired_pose(tr, t)[3:])))
        assert abs(abs(d) - 1.0) <= 64 * EPS


# -------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: uv.waypoint_trajectory([0.0, 1.0, 1.0], POSES[:3]), r"trajectory\.times = .*strictly increasing"),
        (lambda: uv.waypoint_trajectory([0.0], POSES[:1]), r"trajectory\.times: at least 2 waypoints"),
        (lambda: uv.waypoint_trajectory([0.0, 1.0], POSES[:3]), r"trajectory\.poses: expected shape \(2, 6\)"),
        (lambda: uv.waypoint_trajectory([0.0, math.nan], POSES[:2]), r"trajectory\.times: must be finite"),
        (lambda: uv.waypoint_trajectory([0.0, 1.0], [POSES[0], [0, 0, 0, 0, 1.6, 0]]), r"pitch theta .*\(-pi/2, pi/2\)"),
        (lambda: uv.waypoint_trajectory([0.0, 1.0], [POSES[0], [0, 0, 0, 0, 0, 3.5]]), r"psi changes by 3\.5 .*\|change\| < pi"),
        (lambda: uv.waypoint_trajectory([0.0, 1.0], POSES[:2], segment="cubic"), r"trajectory\.segment = 'cubic'"),
        (lambda: uv.waypoint_trajectory([0.0, 1.0], POSES[:2], velocities=np.zeros((2, 3))), r"only for segment = 'quintic'"),
        (lambda: uv.waypoint_trajectory([0, 1], POSES[:2], "quintic", np.zeros((3, 3))), r"trajectory\.velocities: expected shape"),
        (lambda: uv.spline_trajectory([0.0, 1.0], POSES[:2], bc="periodic"), r"trajectory\.bc = 'periodic'"),
        (lambda: uv.function_trajectory(lambda p, t: jnp.zeros(5)), r"trajectory\.fn: .*shape \(6,\), got \(5,\)"),
        (lambda: uv.function_trajectory(lambda p, t: jnp.full(6, jnp.nan)), r"trajectory\.fn\(params, 0\): must be finite"),
        (lambda: validate_trajectory(uv.paper_trajectory().replace(omega=jnp.ones(5))), r"trajectory\.omega: expected shape \(6,\)"),
    ],
)
def test_bad_trajectories_name_the_field(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_toml_tables_round_trip():
    for name in ("paper", "min_jerk", "quintic", "spline_natural"):
        tr = KINDS[name]
        back = trajectory_from_dict(trajectory_to_dict(tr))
        assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(tr)
        for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(tr)):
            np.testing.assert_array_equal(a, b)
    tr, start = read_trajectory_table({"kind": "spline", "times": TIMES, "poses": POSES, "start_on_trajectory": True})
    assert start is True and tr.bc == "clamped"
    with pytest.raises(ValueError, match="no TOML form"):
        trajectory_to_dict(KINDS["function"])


# ------------------------------------------------------------------ start on trajectory
@pytest.mark.parametrize("kind", ["paper", "min_jerk"])
def test_start_on_trajectory_clika_error_at_solve_ik_tolerance(kind):
    """After `start_on_trajectory`, the CLIKA's reconstruction error at t = 0 is within
    `solve_ik`'s tolerance tol = max(1e-12, 10 eps) per Euler-angle component: the position
    error directly, the quaternion error |e_o| = sin(angle / 2) <= angle / 2 <= (3 tol) / 2
    (the rotation between two ZYX triples is at most the sum of the three differences)."""
    sc = uv.paper_scenario()
    if kind == "min_jerk":
        sc = sc.replace(trajectory=uv.waypoint_trajectory([0.0, 2.0], [[0.2, 0.6, -1.0, 0.0, 0.05, 0.1], POSES[1]]))
    tol = max(1e-12, 10 * EPS)
    clik = uv.paper_clik_gains()
    x_d, x_d_dot, _ = desired_rates(sc.trajectory, 0.0)
    _, e_before = uv.clik_velocity(sc.params, clik, sc.zeta_r0, x_d, x_d_dot)
    assert float(jnp.linalg.norm(e_before[:3])) > 0.3  # the paper's start is far from its reference
    on = uv.start_on_trajectory(sc)
    _, e = uv.clik_velocity(on.params, clik, on.zeta_r0, x_d, x_d_dot)
    e = np.asarray(e)
    assert np.max(np.abs(e[:3])) <= tol, e
    assert np.linalg.norm(e[3:]) <= 1.5 * tol, e
    np.testing.assert_array_equal(on.zeta0, on.zeta_r0)
    kept = uv.start_on_trajectory(sc, plant=False)
    np.testing.assert_array_equal(kept.zeta0, sc.zeta0)
    np.testing.assert_array_equal(kept.zeta_r0, on.zeta_r0)


# --------------------------------------------------------------- uvms-sim: bad [trajectory]
@pytest.fixture
def sim(monkeypatch, capsys):
    """``uvms-sim`` in this process with the rollout's construction forbidden (validation
    must come first); returns (exit status, stdout, stderr)."""
    import uvms_jax.cli.job as job_mod
    from uvms_jax.cli.sim import main

    def forbidden(*a, **k):
        raise AssertionError("the rollout was built: validation must come first")

    monkeypatch.setattr(job_mod, "make_rollout", forbidden)

    def run(*argv):
        capsys.readouterr()
        rc = main([*argv, "--no-cache", "--quiet", "--no-figures"])
        return (rc, *capsys.readouterr())

    return run


_WP = 'kind = "waypoints"\ntimes = [0.0, 1.0]\n'
_P2 = "poses = [[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0]]\n"


@pytest.mark.parametrize(
    "table, needles",
    [
        ('kind = "bezier"\n', ["[trajectory] kind = 'bezier'", "['paper', 'waypoints', 'spline']"]),
        ('kind = "waypoints"\n' + _P2, ["[trajectory] times: missing"]),
        ('kind = "waypoints"\ntimes = [0.0, 0.0]\n' + _P2, ["[trajectory] times = [0.0, 0.0]", "strictly increasing"]),
        ('kind = "waypoints"\ntimes = [0.0]\nposes = [[0, 0, 0, 0, 0, 0]]\n', ["[trajectory] times = [0.0]", "at least 2"]),
        ('kind = "waypoints"\ntimes = "0 1"\n' + _P2, ["[trajectory] times = '0 1'", "a list of times in s"]),
        (_WP + "poses = [[0, 0, 0, 0, 0, 0]]\n", ["[trajectory] poses has shape (1, 6)", "2 poses"]),
        (_WP + "poses = [[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, nan, 0]]\n", ["[trajectory] poses", "must be finite"]),
        (_WP + "poses = [[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 2.0, 0]]\n", ["[trajectory] poses: pitch theta", "(-pi/2, pi/2)"]),
        (_WP + "poses = [[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 4.0]]\n", ["[trajectory] poses: psi changes by 4", "< pi"]),
        (_WP + _P2 + 'segment = "cubic"\n', ["[trajectory] segment = 'cubic'", "['min_jerk', 'quintic']"]),
        (_WP + _P2 + "velocities = [[0, 0, 0], [0, 0, 0]]\n", ["[trajectory] velocities: only with segment = 'quintic'"]),
        (_WP + _P2 + 'segment = "quintic"\nvelocities = [[0, 0, 0]]\n', ["[trajectory] velocities has shape (1, 3)"]),
        (_WP + _P2 + "bc = 'natural'\n", ["[trajectory] unknown key(s) ['bc'] for kind = 'waypoints'"]),
        ('kind = "spline"\ntimes = [0.0, 1.0]\n' + _P2 + 'bc = "periodic"\n', ["[trajectory] bc = 'periodic'", "['clamped', 'natural']"]),
        ("offset = [0.0, 1.0]\n", ["[trajectory] offset has shape (2,)", "6 numbers"]),
        ("times = [0.0, 1.0]\n", ["[trajectory] unknown key(s) ['times'] for kind = 'paper'"]),
        ("start_on_trajectory = 1\n", ["[trajectory] start_on_trajectory = 1", "true or false"]),
    ],
)
def test_bad_trajectory_toml_is_a_one_line_usage_error(sim, tmp_path, table, needles):
    path = tmp_path / "c.toml"
    path.write_text("[trajectory]\n" + table)
    assert_usage_error(sim("--config", str(path), "--cases", "4", "--duration", "0.1", "--out", str(tmp_path / "out")), *needles)
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ closed loop (slow)
def _example():
    spec = importlib.util.spec_from_file_location("examples_waypoint_trajectory", ROOT / "examples" / "waypoint_trajectory.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_own_controller_on_waypoints_and_grad_wrt_a_waypoint(capsys):
    """The README's PD law on a min-jerk waypoint trajectory through `uv.simulate`, started
    on the trajectory; ``jax.grad`` of the mean squared end-effector error with respect to
    the middle waypoint's x against central differences (Richardson truncation estimate
    plus the rollout's rounding, taken as 2^10 ulps of the loss: every step's rounding
    accumulates over the 200 RK4 steps)."""
    out = _example().main(["--duration", "2.0", "--dt", "0.01"])
    assert "d loss / d x_1" in capsys.readouterr().out
    rec = out["record"]
    assert float(jnp.max(jnp.abs(rec.e_E[0]))) <= 1.5 * max(1e-12, 10 * EPS)  # started on the trajectory
    assert np.all(np.isfinite(np.asarray(rec.e_E)))
    loss = out["loss"]  # not jitted again: uv.simulate's own program, compiled by the example, runs it
    x1 = np.asarray(out["x1"])
    cd = central_difference(lambda x: loss(jnp.asarray(x)), x1, [np.ones(())], 1e-3, noise_ulps=2.0**10)
    assert_matches_central_difference("d loss / d x_1", np.asarray(out["grad"])[None], cd)


@pytest.mark.slow
def test_uvms_sim_runs_a_waypoint_toml(tmp_path, capsys):
    from uvms_jax.cli.sim import main

    path = tmp_path / "wp.toml"
    path.write_text(
        "[trajectory]\n"
        'kind = "waypoints"\nsegment = "quintic"\nstart_on_trajectory = true\n'
        "times = [0.0, 0.5, 1.0]\n"
        "poses = [[-0.09, 0.4, -1.19, 0.0, 0.0, 0.0], [0.0, 0.5, -1.1, 0.0, 0.05, 0.1], [0.1, 0.5, -1.0, 0.0, 0.0, 0.2]]\n"
    )
    out = tmp_path / "out"
    rc = main(["--config", str(path), "--cases", "4", "--duration", "1.0", "--out", str(out), "--no-cache", "--quiet", "--no-figures"])
    assert rc == 0, capsys.readouterr().err
    for name in ("tables.json", "tables.md", "timeseries_case4.npz", "timeseries_case4.csv"):
        assert (out / name).is_file(), name
    cfg = json.loads((out / "tables.json").read_text())["config"]["trajectory"]
    assert cfg["kind"] == "waypoints" and cfg["segment"] == "quintic" and cfg["start_on_trajectory"] is True
    x_d = np.load(out / "timeseries_case4.npz")["x_d"]  # the last sample, t = 1 s, is the last waypoint
    np.testing.assert_allclose(x_d[-1], [0.1, 0.5, -1.0, 0.0, 0.0, 0.2], rtol=0, atol=1e-12)


def test_uvms_sweep_bad_trajectory_is_a_one_line_usage_error(tmp_path, capsys):
    """``uvms-sweep --gains FILE`` reads the same ``[trajectory]`` table (one reader)."""
    from sweeps.cli import main

    path = tmp_path / "g.toml"
    path.write_text('[trajectory]\nkind = "spline"\ntimes = [0.0, 1.0]\n' + _P2 + 'bc = "periodic"\n')
    rc = main(["--gains", str(path), "--n", "2", "--cases", "4", "--duration", "0.2", "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("uvms-sweep: error: ") and "[trajectory] bc = 'periodic'" in err[0], err[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_uvms_sweep_runs_on_a_spline(tmp_path, capsys):
    """A batch of sampled scenarios on a spline trajectory, started on it: every member
    finishes, and the sweep's configuration records the trajectory."""
    from sweeps.cli import main

    path = tmp_path / "g.toml"
    path.write_text(
        '[trajectory]\nkind = "spline"\nstart_on_trajectory = true\ntimes = [0.0, 0.5, 1.0]\n'
        "poses = [[-0.09, 0.4, -1.19, 0.0, 0.0, 0.0], [0.0, 0.5, -1.1, 0.0, 0.05, 0.1], [0.1, 0.5, -1.0, 0.0, 0.0, 0.2]]\n"
    )
    out = tmp_path / "out"
    argv = [
        "--gains",
        str(path),
        "--n",
        "2",
        "--cases",
        "4",
        "--duration",
        "1.0",
        "--out",
        str(out),
        "--quiet",
        "--no-figures",
        "--no-cache",
    ]
    rc = main(argv)
    assert rc == 0, capsys.readouterr().err
    cfg = json.loads((out / "sweep_config.json").read_text())["job"]["trajectory"]
    assert cfg["kind"] == "spline" and cfg["start_on_trajectory"] is True
    assert "0/2" in capsys.readouterr().out  # no member failed


def test_uvms_tune_reads_the_trajectory_table(tmp_path, capsys):
    """``uvms-tune --trajectory FILE``: a bad table is one line and exit status 2 before the
    output folder exists; a good one replaces the base scenario's trajectory and enters the
    training key (so a checkpoint of another trajectory is not resumed)."""
    from tuning.cli import main
    from tuning.train import TuneConfig, base_scenario

    bad = tmp_path / "bad.toml"
    bad.write_text('[trajectory]\nkind = "waypoints"\ntimes = [0.0, 0.0]\n' + _P2)
    rc = main(["--trajectory", str(bad), "--out", str(tmp_path / "out"), "--quiet", "--no-cache"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert (
        err[0].startswith("uvms-tune: error: --trajectory ")
        and "[trajectory] times = [0.0, 0.0]" in err[0]
        and "strictly increasing" in err[0]
    )
    assert not (tmp_path / "out").exists()
    good = tmp_path / "good.toml"
    good.write_text("[trajectory]\n" + _WP + _P2)
    sc = base_scenario(TuneConfig(trajectory=str(good)))
    assert isinstance(sc.trajectory, uv.WaypointTrajectory)
    assert TuneConfig(trajectory=str(good)).training_key() != TuneConfig().training_key()
    assert "trajectory" not in TuneConfig().training_options()  # Eq. (42): the keys of earlier runs
