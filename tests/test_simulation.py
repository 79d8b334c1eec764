"""Closed loop: batching, divergence reports, metrics, the uvms-sim job."""

import json
import math

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

from uvms_jax.simulation import (
    SimConfig,
    init_state,
    make_rollout,
    rollout,
    state_names,
    step,
    validate_config,
)
from uvms_jax.simulation.metrics import chattering_index, rms_window, settling_time

CFG = SimConfig(case=4, duration=1.0, dt=0.01)


@pytest.fixture(scope="module")
def setup(paper):
    return paper


@pytest.fixture(scope="module")
def short_run(setup):
    sc, g, c = setup
    return rollout(CFG, sc, g, c)


def test_record_shapes_and_health(short_run):
    r = short_run
    rec = r.record
    assert rec.t.shape == (21,) and rec.zeta.shape == (21, 10) and rec.controller.chi_hat.shape == (21, 20, 10)
    np.testing.assert_allclose(rec.t, np.arange(21) * 0.05, atol=1e-12)
    assert not bool(r.diverged) and float(r.fail_time) == -1.0
    for leaf in jax.tree_util.tree_leaves(rec):
        assert np.all(np.isfinite(np.asarray(leaf)))
    # zeta(0) solves the initial pose; the desired pose starts elsewhere (Eq. 42).
    np.testing.assert_allclose(rec.x_E[0], [-0.09, 0.4, -1.19, 0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(rec.x_d[0], [1.0, -1.0, -0.5, 0.0, 0.1, 0.15], atol=1e-12)
    # Heave input ~ the arm's net weight in water times the uncertainty scale 1.1.
    assert 300 < -float(rec.tau[-1, 2]) < 450


def test_lumped_disturbance_matches_eq18(setup, short_run):
    """d recorded = zeta_ddot - F - u: check it against a finite difference of zeta_dot."""
    sc, g, c = setup
    cfg = SimConfig(case=4, duration=1.0, dt=0.001, record_dt=0.001)
    r = make_rollout(cfg)(sc, g, c)
    rec = r.record
    # zeta_ddot by central differences of the recorded velocity, at interior samples
    zdd = (rec.zeta_dot[2:] - rec.zeta_dot[:-2]) / (2 * 0.001)
    from uvms_jax.dynamics import plant_terms

    def F_u(z, zd, tau_zeta):
        nom = plant_terms(sc.params, z, zd, true_plant=False)
        F = -jnp.linalg.solve(nom.mass_matrix, nom.bias.total())
        return F, jnp.linalg.solve(nom.mass_matrix, tau_zeta)

    F, u = jax.jit(jax.vmap(F_u))(rec.zeta[1:-1], rec.zeta_dot[1:-1], rec.tau_zeta[1:-1])
    d_fd = zdd - F - u
    k = slice(200, 900)  # away from the initial transient of the sign terms
    np.testing.assert_allclose(rec.d[1:-1][k], d_fd[k], atol=5e-3 * float(jnp.abs(rec.d).max()) + 1e-3)


def test_vmap_equals_python_loop(setup):
    sc, g, c = setup
    amps = jnp.asarray([0.5, 1.0, 2.0])
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), sc)
    batch = batch.replace(disturbance=batch.disturbance.replace(amplitude=sc.disturbance.amplitude[None] * amps[:, None]))
    gb = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), g)
    gb = gb.replace(k1=gb.k1 * jnp.asarray([1.0, 2.0, 3.0])[:, None])
    cb = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), c)
    res_b = make_rollout(CFG, batch=True)(batch, gb, cb)
    single = make_rollout(CFG)
    for i in range(3):
        sc_i = jax.tree_util.tree_map(lambda x, i=i: x[i], batch)
        g_i = jax.tree_util.tree_map(lambda x, i=i: x[i], gb)
        res_i = single(sc_i, g_i, c)
        # on a CPU the Jacobian form runs member by member: the same program, bitwise
        for a, b in zip(jax.tree_util.tree_leaves(res_i), jax.tree_util.tree_leaves(res_b)):
            np.testing.assert_array_equal(np.asarray(b[i]), np.asarray(a))
    # the members really differ
    assert float(jnp.abs(res_b.record.tau[0] - res_b.record.tau[2]).max()) > 1.0


def test_unstable_gain_reported_as_diverged(setup):
    """An ESO gain far beyond RK4's stability limit at this step: reported, not NaN."""
    sc, g, c = setup
    bad = g.replace(rho2=jnp.asarray(1e5))
    r = make_rollout(CFG)(sc, bad, c)
    assert bool(r.diverged)
    assert 0.0 < float(r.fail_time) <= 1.0
    shapes = jax.eval_shape(lambda: init_state(CFG, sc, bad))
    name = state_names(shapes, sc.params.dof_names)[int(r.fail_index)]
    # The observer's state is the one that leaves the range: step the loop by hand from
    # the last recorded state and check which component crosses the threshold first.
    k = int(round(float(r.fail_time) / CFG.dt))
    y = init_state(CFG, sc, bad)
    for i in range(k):
        y_new = step(CFG, sc, bad, c, i * CFG.dt, y)
        flat = np.asarray(jax.flatten_util.ravel_pytree(y_new)[0])
        if i < k - 1:
            y = y_new
    bad_idx = np.nonzero(~np.isfinite(flat) | (np.abs(flat) > CFG.divergence_threshold))[0]
    assert bad_idx.size and int(bad_idx[0]) == int(r.fail_index)
    assert name.startswith("controller.eso.")
    for leaf in jax.tree_util.tree_leaves(r.record):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_bad_initial_state_reported_at_t0(setup):
    """A state out of range from the start: diverged at t = 0, named, a finite record."""
    sc, g, c = setup
    bad = sc.replace(zeta_dot0=sc.zeta_dot0.at[6].set(1e7))
    r = make_rollout(CFG)(bad, g, c)
    assert bool(r.diverged) and float(r.fail_time) == 0.0
    shapes = jax.eval_shape(lambda: init_state(CFG, bad, g))
    assert state_names(shapes, sc.params.dof_names)[int(r.fail_index)] == "zeta_dot[q3]"
    for leaf in jax.tree_util.tree_leaves(r.record):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_metrics_match_numpy():
    rng = np.random.default_rng(0)
    t = np.arange(1001) * 0.05
    x = rng.normal(size=(1001, 3))
    m = (t > 10 + 1e-9) & (t <= 50 + 1e-9)
    assert m.sum() == 800  # N1 of Eq. (54)
    np.testing.assert_allclose(rms_window(jnp.asarray(t), jnp.asarray(x)), np.sqrt((x[m] ** 2).mean(0)), rtol=1e-12)
    e = np.stack([np.exp(-t), 0.02 * np.ones_like(t), np.where(t < 30, 0.0, 1.0)], -1)
    st = np.asarray(settling_time(jnp.asarray(t), jnp.asarray(e), 0.01))
    assert abs(st[0] - t[np.argmax(np.exp(-t) <= 0.01)]) < 1e-12 and math.isinf(st[1]) and math.isinf(st[2])
    tv = np.asarray(chattering_index(jnp.asarray(t), jnp.asarray(x)))
    idx = np.nonzero(m)[0]
    np.testing.assert_allclose(tv, np.abs(np.diff(x[idx], axis=0)).sum(0) / 40.0, rtol=1e-12)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(case=5), r"config\.case"),
        (dict(dt=0.003), r"config\.dt.*divide"),
        (dict(duration=-1.0), r"config\.duration"),
        (dict(clik_method="rpy"), r"config\.clik_method"),
        (dict(sat_mode="hard"), r"config\.sat_mode"),
    ],
)
def test_bad_config_rejected(kw, match):
    with pytest.raises(ValueError, match=match):
        validate_config(SimConfig(**kw))


def test_bad_gains_rejected_before_compile(setup):
    sc, g, c = setup
    with pytest.raises(ValueError, match=r"gains\.c1"):
        rollout(CFG, sc, g.replace(c1=-g.c1), c)


def test_uvms_sim_reports_divergence(tmp_path, capsys):
    from uvms_jax.cli.sim import main

    cfg = tmp_path / "bad.toml"
    cfg.write_text("[gains]\nrho2 = 100000.0\n")
    out = tmp_path / "o"
    assert main(["--cases", "4", "--duration", "1", "--dt", "0.01", "--out", str(out), "--no-figures", "--config", str(cfg)]) == 1
    printed = capsys.readouterr().out
    assert "case4 DIVERGED at t =" in printed
    doc = json.loads((out / "tables.json").read_text())
    assert doc["table5"]["case4"] is None and "case4" in doc["diverged"]


def test_uvms_sim_bad_input(tmp_path, capsys):
    from uvms_jax.cli.sim import main

    assert main(["--cases", "7", "--out", str(tmp_path)]) == 2
    assert "cases" in capsys.readouterr().err
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[gains]\nalpha2 = 1.5\n")
    assert main(["--config", str(cfg), "--out", str(tmp_path)]) == 2
    assert "gains.alpha2" in capsys.readouterr().err
