"""Bad inputs to the library and to ``uvms-sim``: each a one-line error naming the field and
its allowed range, exit status 2, before anything is compiled; nothing earlier replaced."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uvms_jax.simulation.metrics import (
    EE_NAMES,
    check_window,
    compute_metrics,
    metrics_window,
    rms_window,
    safe_sqrt,
)


def flat_record(T=101, dt=0.05, n=10, seed=0, scale=1.0):
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    return {
        "t": t,
        "e_E": scale * rng.normal(size=(T, 6)),
        "tau": rng.normal(size=(T, n)),
        "d": rng.normal(size=(T, n)),
        "aux.d_hat": rng.normal(size=(T, n)),
    }


# ---------------------------------------------------------------- the metrics window


@pytest.mark.parametrize(
    "duration, expected",
    [(50.0, (10.0, 50.0)), (60.0, (10.0, 50.0)), (20.0, (10.0, 20.0)), (10.0, (2.0, 10.0)), (1.0, (0.2, 1.0))],
)
def test_window_rule(duration, expected):
    assert metrics_window(duration) == pytest.approx(expected, abs=1e-15)


def test_window_rule_matches_numpy_rms():
    # A 5 s record at 0.05 s: window (1, 5], samples 21..100 (80 of them).
    r = flat_record()
    m = compute_metrics(r)
    idx = np.arange(21, 101)
    np.testing.assert_allclose(m.E_ee, np.sqrt((r["e_E"][idx] ** 2).mean(0)), rtol=1e-12)
    np.testing.assert_allclose(m.E_d, np.sqrt(((r["d"] - r["aux.d_hat"])[idx] ** 2).mean(0)), rtol=1e-12)


def test_legacy_d_hat_key_gives_same_metrics():
    r = flat_record()
    legacy = dict(r)
    legacy["d_hat"] = legacy.pop("aux.d_hat")
    np.testing.assert_array_equal(compute_metrics(r).E_d, compute_metrics(legacy).E_d)


@pytest.mark.parametrize(
    "window, match",
    [
        ((4.0, 2.0), r"window.*t0 < t1"),
        ((10.0, 50.0), r"window = \(10, 50\]: outside the record; allowed range is 0 <= t0 < t1 <= 5"),
        ((-1.0, 2.0), r"window.*outside the record"),
        ((1.0, 1.01), r"window.*holds no sample"),
        ((float("nan"), 2.0), r"window.*finite"),
    ],
)
def test_bad_window_raises(window, match):
    with pytest.raises(ValueError, match=match):
        compute_metrics(flat_record(), window=window)


def test_bad_window_rule_arguments():
    with pytest.raises(ValueError, match=r"window.*duration = 5"):
        metrics_window(5.0, start=6.0)
    with pytest.raises(ValueError, match=r"duration"):
        metrics_window(0.0)
    with pytest.raises(ValueError, match=r"duration"):
        metrics_window(True)


def test_traced_record_needs_window_and_checks_order():
    r = {k: jnp.asarray(v) for k, v in flat_record().items()}
    with pytest.raises(ValueError, match="window: required"):
        jax.jit(lambda rr: compute_metrics(rr).E_ee)(r)
    with pytest.raises(ValueError, match="window"):
        jax.jit(lambda rr: compute_metrics(rr, window=(3.0, 1.0)).E_ee)(r)
    out = jax.jit(lambda rr: compute_metrics(rr, window=(1.0, 5.0)).E_ee)(r)
    np.testing.assert_allclose(out, compute_metrics(flat_record()).E_ee, rtol=1e-12)
    assert check_window(r["t"], (1.0, 5.0)) == (1.0, 5.0)


def test_metrics_gradient_finite_at_exact_zero():
    base = flat_record()

    def e_ee(a):
        r = dict(base, e_E=a * jnp.asarray(base["e_E"]))
        return jnp.sum(compute_metrics(r, window=(1.0, 5.0)).E_ee)

    g0 = jax.grad(e_ee)(0.0)
    assert math.isfinite(float(g0)) and float(g0) == 0.0
    # away from zero the gradient is the exact derivative of a * RMS
    g1 = float(jax.grad(e_ee)(0.5))
    assert g1 == pytest.approx(float(e_ee(1.0)), rel=1e-12)
    assert float(jax.grad(lambda x: safe_sqrt(x))(0.0)) == 0.0
    assert float(jax.grad(lambda x: safe_sqrt(x))(4.0)) == pytest.approx(0.25)


def test_rms_window_is_eq54():
    rng = np.random.default_rng(1)
    t = np.arange(1001) * 0.05
    x = rng.normal(size=(1001, 6))
    m = (t > 10 + 1e-9) & (t <= 50 + 1e-9)
    assert m.sum() == 800
    np.testing.assert_allclose(rms_window(jnp.asarray(t), jnp.asarray(x)), np.sqrt((x[m] ** 2).mean(0)), rtol=1e-12)
    assert len(EE_NAMES) == 6
