"""The NumPy baseline of the benchmarks computes the same closed loop as uvms_jax.

The benchmark's ">= 50x the NumPy baseline" is only honest if both simulate the same thing.
The baseline writes the same equations independently in NumPy and takes uvms_jax's two
forward-mode derivatives (J_b_dot zeta_dot in the Coriolis term, zeta_r_ddot of the CLIKA)
by the complex step, which is exact to rounding. So the two may differ only by rounding in a
different order of operations, amplified by the closed loop over 1 s (100 RK4 steps of
10 ms, the step of the other closed-loop tests, whose compiled rollout this one is; the
ESO's sig(.)^(1/2) terms have unbounded slope at z_tilde = 0). The tolerances, relative to
each signal's largest magnitude over the run:

- at t = 0 (same state, one vector-field evaluation): 1e-10 (seen: <= 8e-15);
- over the 1 s rollout: 1e-9 for every recorded signal (seen: <= 2.7e-13, the true lumped
  disturbance d, a difference of accelerations).

A central-difference baseline would only reach about 1e-7 to 1e-8 (truncation against
cancellation); an indexing or sign slip in either implementation shows as O(1e-3..1)
differences. The whole module takes about 20 s of CPU, most of it compiling the rollout.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import uvms_jax as U

# `benchmarks/` is not an installed package: make the repository root importable (plain
# `pytest` puts only tests/ on sys.path).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.numpy_baseline import NumpyClosedLoop  # noqa: E402


@pytest.fixture(scope="module")
def setup():
    sc = U.paper_scenario()
    gains, clik = U.paper_gains(10), U.paper_clik_gains()
    return sc, gains, clik, NumpyClosedLoop(sc, gains, clik)


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def test_initial_state_layout(setup):
    sc, gains, clik, nb = setup
    cfg = U.SimConfig(case=4, duration=1.0, dt=0.01)
    flat, _ = ravel_pytree(U.init_state(cfg, sc, gains))
    assert flat.shape == (nb.size,)
    np.testing.assert_array_equal(np.asarray(flat), nb.y0)


@pytest.fixture(scope="module")
def rollouts(setup):
    sc, gains, clik, nb = setup
    cfg = U.SimConfig(case=4, duration=1.0, dt=0.01)
    rec = U.make_rollout(cfg)(sc, gains, clik).record
    return rec, nb.simulate(cfg.duration, cfg.dt, cfg.record_dt)


def test_vector_field_matches(rollouts):
    """Along the trajectory: the CLIKA (zeta_r_dot and its complex-step derivative), the
    surfaces, the control and the plant's acceleration (through d = zeta_ddot - F - u)."""
    rec, out = rollouts
    np.testing.assert_allclose(out["t"], np.asarray(rec.t), rtol=0, atol=1e-12)
    # at t = 0 both start from the same state: the vector fields agree to rounding.
    for name in ("zeta_r_dot", "zeta_r_ddot", "tau_zeta", "d", "s", "z2"):
        assert _rel(out[name][0], U.record_field(rec, name)[0]) < 1e-10, name


def test_short_rollout_matches(rollouts):
    rec, out = rollouts
    names = ("zeta", "zeta_dot", "zeta_r", "zeta_r_dot", "zeta_r_ddot", "tau_zeta", "d", "d_hat", "s", "z2")
    for name in names:
        assert _rel(out[name], U.record_field(rec, name)) < 1e-9, name
    # the comparison is not vacuous: the loop moved and the observer is active.
    assert np.max(np.abs(np.asarray(rec.aux.d_hat[-1]))) > 1e-3
    assert np.max(np.abs(out["zeta"][-1] - out["zeta"][0])) > 1e-3
