"""The NumPy baseline of the benchmarks computes the same closed loop as uvms_jax, for each of
the four controllers of Section 4.

The benchmark's ">= 50x the NumPy baseline" is only honest if both simulate the same thing,
and the baseline is the independent check of the library's controllers. The baseline writes
the same equations independently in NumPy (float64, as the library here) and takes uvms_jax's
two forward-mode derivatives (J_b_dot zeta_dot in the Coriolis term, zeta_r_ddot of the CLIKA)
by the complex step, whose truncation error (h^2 = 1e-40 relative) is nil: the two may differ
only by rounding in a different order of operations, carried by the closed loop. Compared:
every signal both record (the states zeta, zeta_dot, zeta_r and every block of the controller
state; zeta_r_dot, zeta_r_ddot, tau_zeta, the lumped disturbance d, the CLIKA error and the
controller diagnostics d_hat, s, z2, z_tilde, u_r, delta_hat), each relative to its scale
(its largest magnitude; for d, a difference of accelerations zeta_ddot - F - u, the larger
of its own and the plant acceleration's). The horizon is 1 s, 100 RK4 steps of 10 ms: the
configuration of the other short closed-loop tests (whose compiled programs it shares, in
one process or through the persistent compilation cache), and the time the ESO needs to
enter its boundary layer (|z_tilde| <= eps1) in every coordinate, so that the second half
runs where the sig(.)^(1/2) term's slope rho1 / (2 sqrt|z_tilde|) is largest (asserted); a
shorter horizon would leave that regime out.

Tolerances (u = 2^-53, the float64 unit roundoff):

- One evaluation of the vector field (t = 0, the same state on both sides): the longest chain
  of dependent floating operations from the state to a signal (the DH chain, the body
  Jacobians, the five-body mass-matrix sums, the 10 x 10 LU solves of M_hat and M, the
  CLIKA's damped 6 x 6 solve, the complex-step passes) is well under n = 1000 operations,
  each of relative rounding <= u, adding at most linearly (Higham's gamma_n = n u); the
  solves amplify them by at most their componentwise (Skeel) condition number
  kappa = || |A^-1| |A| ||_inf, the one that bounds LU with partial pivoting, computed here
  from the baseline's matrices along the run (about 1e2 here). So eps_1 = n u kappa.
- The rollout: each RK4 step adds at most eps_1 to every state's relative difference (its
  rate's rounding weighted by h, where a step moves a state by less than its range over the
  run, asserted; plus u from the update), and the loop carries what entered at each step to
  the end.
  How far is measured on the baseline itself, not assumed (the ESO's sig(.)^(1/2) and sat
  have no useful Lipschitz bound: the slope of the first is unbounded at 0): a second run
  adds delta times each state's scale (fixed random signs) to the state after every step,
  the way rounding enters, and A_k, the change of signal k relative to its scale over
  delta, is the signal's amplification (delta = 1e-10: far above the rounding noise of the
  difference of two runs, small enough for a linear response, as 1e-12 gives the same A_k
  when tried by hand). Signal k's bound
  is eps_1 (1 + A_k). The probe takes one sign pattern where rounding takes others; the
  linear worst case of eps_1 over n operations covers that. The integrals of small signals
  are amplified most (e.g. int sig(e1)^alpha1, a few hundredths, driven by e1 = zeta -
  zeta_r, a difference of O(1) angles).

No bound exceeds 1e-6 (asserted: the probe found no chaotic amplification, which would leave
the comparison without power). Tried by hand on the baseline: a gain off by 1e-6 relative
(kd1, k1, rho3, rho4 or c1) moves some signal of every case that uses it past its bound, and
a flipped sign, a transposed chi_hat update or the ESO on z2 instead of z1 fails by orders of
magnitude.
"""

import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import uvms_jax as U

# `benchmarks/` is not an installed package: make the repository root importable (plain
# `pytest` puts only tests/ on sys.path).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.numpy_baseline import NumpyClosedLoop  # noqa: E402

CASES = (1, 2, 3, 4)
#: Unit roundoff of float64 and the operation count of one vector-field evaluation (above).
U_ROUND = 2.0**-53
N_OPS = 1000
#: Relative size of the difference added to every state at every step of the probe run.
PROBE = 1e-10
#: The controller's blocks, in the order of its `ControllerState` leaves and the baseline's y.
BLOCKS = ("int_e1", "int_z1", "int_a3", "int_b1", "z_hat", "d_hat", "delta_hat", "chi_hat", "int_phi")
#: The blocks each case integrates (the others have zero derivative in both).
USED = {
    1: ("z_hat", "d_hat", "delta_hat"),
    2: ("int_e1", "int_z1", "z_hat", "d_hat", "delta_hat"),
    3: ("int_e1", "int_z1", "z_hat", "d_hat", "delta_hat", "chi_hat", "int_phi"),
    4: BLOCKS,
}
#: The record's signals the baseline computes too (its `rhs` diagnostics and states).
SIGNALS = (
    *("zeta", "zeta_dot", "zeta_r", "zeta_r_dot", "zeta_r_ddot", "tau_zeta", "d", "clik_error"),
    *("d_hat", "s", "z2", "z_tilde", "u_r", "delta_hat"),
)


def _cfg(case):
    return U.SimConfig(case=case, duration=1.0, dt=0.01)


def _baseline_signals(nb, out):
    """The baseline's signals by name, the controller state split into its blocks."""
    sig = {k: np.asarray(out[k]) for k in SIGNALS}
    c0 = nb.slices["controller"].start
    for b in BLOCKS:
        sl = nb.slices[b]
        sig[f"controller.{b}"] = out["controller"][:, sl.start - c0 : sl.stop - c0]
    return sig


def _library_signals(rec):
    """The library record's signals by the same names (controller leaves in pytree order)."""
    sig = {k: np.asarray(U.record_field(rec, k)) for k in SIGNALS}
    leaves = jax.tree_util.tree_leaves(rec.controller)
    assert len(leaves) == len(BLOCKS)
    for b, leaf in zip(BLOCKS, leaves):
        leaf = np.asarray(leaf)
        sig[f"controller.{b}"] = leaf.reshape(leaf.shape[0], -1)
    return sig


def _scales(sig, zeta_ddot, axis=None):
    """Each signal's largest magnitude (d: with the plant acceleration), over `axis`."""
    s = {k: np.max(np.abs(v), axis=axis) for k, v in sig.items()}
    s["d"] = np.maximum(s["d"], np.max(np.abs(zeta_ddot), axis=axis))
    return s


def _skeel(A):
    return float(np.linalg.norm(np.abs(np.linalg.inv(A)) @ np.abs(A), np.inf))


def _states(out):
    """The baseline's full state y at the recorded samples."""
    return np.concatenate([out["zeta"], out["zeta_dot"], out["zeta_r"], out["controller"]], 1)


def _eps_one(nb, out, n=None):
    """eps_1 = N_OPS u kappa, kappa the largest Skeel condition number of the solved matrices
    (M_hat, the plant's M, the CLIKA's J J^T + lambda^2 I) at the first `n` samples."""
    kappa = 1.0
    for zeta, zeta_dot, zeta_r in list(zip(out["zeta"], out["zeta_dot"], out["zeta_r"]))[:n]:
        for model, true in ((nb.nom, False), (nb.plant, True)):
            kappa = max(kappa, _skeel(model.dynamics(zeta, zeta_dot, true_plant=true)[0]))
        J = nb.nom.ee_jacobian(nb.nom.forward_kinematics(zeta_r))
        kappa = max(kappa, _skeel(J @ J.T + nb.lam2 * np.eye(6)))
    return N_OPS * U_ROUND * kappa


@pytest.fixture(scope="module", params=CASES, ids=[f"case{c}" for c in CASES])
def run(request, paper):
    """The library's record and the baseline's (plain and probed) for one case."""
    case = request.param
    sc, gains, clik = paper
    cfg = _cfg(case)
    res = U.simulate(cfg, sc, gains, clik)  # the compiled program of the other 1 s tests
    assert not bool(res.diverged)
    nb = NumpyClosedLoop(sc, gains, clik, case=case)
    out = nb.simulate(cfg.duration, cfg.dt, cfg.record_dt)
    lib, base = _library_signals(jax.device_get(res.record)), _baseline_signals(nb, out)
    scale = _scales(base, out["zeta_ddot"])
    # The probe: PROBE times each state's scale, fixed random signs, added after every step.
    w = np.zeros(nb.size)
    for k in ("zeta", "zeta_dot", "zeta_r"):
        w[nb.slices[k]] = scale[k]
    for b in BLOCKS:
        w[nb.slices[b]] = scale[f"controller.{b}"]
    signs = np.random.default_rng(0).choice([-1.0, 1.0], nb.size)
    probed = _baseline_signals(nb, nb.simulate(cfg.duration, cfg.dt, cfg.record_dt, inject=PROBE * w * signs))
    gain = {k: float(np.max(np.abs(probed[k] - base[k])) / scale[k] / PROBE) if scale[k] > 0 else 0.0 for k in base}
    return dict(case=case, cfg=cfg, rec=res.record, nb=nb, out=out, lib=lib, base=base, scale=scale, gain=gain)


@pytest.mark.parametrize("case", CASES)
def test_initial_state_layout(paper, case):
    """The baseline's flat state is ravel_pytree of the library's SimState, for every case."""
    sc, gains, clik = paper
    nb = NumpyClosedLoop(sc, gains, clik, case=case)
    flat, _ = ravel_pytree(U.init_state(_cfg(case), sc, gains))
    assert flat.shape == (nb.size,)
    np.testing.assert_array_equal(np.asarray(flat), nb.y0)


def test_case_is_checked(paper):
    with pytest.raises(ValueError, match="case"):
        NumpyClosedLoop(*paper, case=5)


def test_vector_field_matches(run):
    """At t = 0 both start from the same state: one evaluation of the CLIKA (zeta_r_dot and
    its complex-step derivative), the surfaces, the control, the observer's inputs and the
    plant's acceleration (through d = zeta_ddot - F - u) agree to eps_1 (module docstring)."""
    np.testing.assert_allclose(run["out"]["t"], np.asarray(run["rec"].t), rtol=0, atol=1e-12)
    eps_1 = _eps_one(run["nb"], run["out"], n=1)
    first = {k: v[:1] for k, v in run["base"].items()}
    scale0 = _scales(first, run["out"]["zeta_ddot"][:1])
    for k in run["base"]:
        diff = float(np.max(np.abs(run["base"][k][0] - run["lib"][k][0])))
        assert diff <= eps_1 * scale0[k], (k, diff, scale0[k])


def test_rollout_matches(run):
    """Over the 1 s rollout every signal and every block of the controller state agrees to
    eps_1 (1 + A_k), A_k the signal's measured amplification of a difference entering every
    state at every step (module docstring)."""
    nb, out, scale = run["nb"], run["out"], run["scale"]
    # the premise of eps_1 per step: a step moves each state by less than its range
    y = _states(out)
    rates = np.array([nb.rhs(t, yk)[0] for t, yk in zip(out["t"], y)])
    for k in ("zeta", "zeta_dot", "zeta_r", *BLOCKS):
        sl = nb.slices[k]
        assert run["cfg"].dt * np.max(np.abs(rates[:, sl])) <= np.max(np.abs(y[:, sl])), k
    eps_1 = _eps_one(nb, out)
    bound = {k: eps_1 * (1.0 + a) for k, a in run["gain"].items()}
    assert max(bound.values()) <= 1e-6, bound
    for k, base in run["base"].items():
        diff = float(np.max(np.abs(base - run["lib"][k])))
        assert diff <= bound[k] * scale[k], (k, diff / scale[k], bound[k])


def test_comparison_is_not_vacuous(run):
    """The compared run exercises what the case computes: the loop moved, the observer, the
    robust term and every state the case integrates are active (the others stay exactly
    zero on both sides), and the ESO's paper sat took both branches (|z_tilde| above and
    below eps1)."""
    case, base, lib = run["case"], run["base"], run["lib"]
    assert np.max(np.abs(base["zeta"][-1] - base["zeta"][0])) > 1e-3
    assert np.max(np.abs(lib["d_hat"][-1])) > 1e-3
    assert np.max(np.abs(lib["u_r"])) > 1e-3
    for b in BLOCKS:
        name = f"controller.{b}"
        if b in USED[case]:
            assert np.max(np.abs(lib[name])) > 1e-3, name
        else:
            assert not np.any(lib[name]) and not np.any(base[name]), name
    eps1 = np.asarray(run["nb"].g["eps1"])
    z_tilde = np.abs(lib["z_tilde"])
    assert np.any(z_tilde > eps1) and np.any(z_tilde <= eps1)
    # the second half runs in the boundary layer in every coordinate
    half = len(z_tilde) // 2
    assert np.all(z_tilde[half:] <= eps1)
