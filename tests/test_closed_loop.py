"""The public closed loop: a user's own controller, integrators as values, the vector field,
12 DOF and measurement noise (both evaluations executed against each other:
`test_recursive.py`; the four cases over the paper's 50 s against the stored Tables 5-7:
`test_tables.py`)."""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_matches_central_difference, assert_trees_close, central_difference

import uvms_jax as uv

CFG = uv.SimConfig(case=4, duration=1.0, dt=0.01)


# --- the README's worked example: a PD computed-torque law on the paper's plant --------
class PDGains(NamedTuple):
    kp: jax.Array  # (N,), 1/s^2
    kd: jax.Array  # (N,), 1/s


def pd_init(gains, n, dtype=None):
    return ()  # no state


def pd_dynamics(gains, state, inputs):
    # u = zeta_r_ddot - Kd z1 - Kp e1 - F: tau = M_hat u = M_hat (...) + C + D + G
    u = inputs.zeta_r_ddot - gains.kd * inputs.z1 - gains.kp * inputs.e1 - inputs.F
    return u, (), {"u": u}


PD = uv.ClosedLoop(controller=uv.Controller(pd_init, pd_dynamics))
# The same law as a user's `Loop`: no SimConfig.case, the settings on the loop.
PD_LOOP = uv.Loop(controller=uv.Controller(pd_init, pd_dynamics), duration=1.0, dt=0.01)


def pd_loss(scale, sc, clik):
    n = sc.params.n_dof
    g = PDGains(kp=scale * 100.0 * jnp.ones(n), kd=20.0 * jnp.ones(n))
    rec = uv.simulate(PD_LOOP, uv.LoopParams(sc, g, clik)).record
    return jnp.mean(rec.e_E[5:] ** 2)


def test_user_controller_runs_vmaps_and_differentiates(paper):
    sc, _, clik = paper
    n = sc.params.n_dof
    res = uv.simulate(PD_LOOP, uv.LoopParams(sc, PDGains(100.0 * jnp.ones(n), 20.0 * jnp.ones(n)), clik))
    assert not bool(res.diverged)
    # the SimConfig form with the same pieces runs the same program
    old = uv.simulate(CFG, sc, PDGains(100.0 * jnp.ones(n), 20.0 * jnp.ones(n)), clik, loop=PD)
    assert_trees_close(old, res, rtol=0.0, atol=0.0)
    rec = res.record
    # the recorded diagnostics are the controller's own, and tau_zeta = M_hat u
    M = jax.jit(jax.vmap(lambda z: uv.mass_matrix(sc.params, z)))(rec.zeta)
    np.testing.assert_allclose(np.einsum("tij,tj->ti", M, rec.aux["u"]), rec.tau_zeta, rtol=1e-10, atol=1e-8)
    # the computed-torque loop tracks the CLIKA reference; weaker gains track worse
    e1 = np.abs(np.asarray(rec.zeta - rec.zeta_r))[10:].max()
    weak = uv.simulate(PD_LOOP, uv.LoopParams(sc, PDGains(4.0 * jnp.ones(n), 4.0 * jnp.ones(n)), clik)).record
    assert e1 < 0.02 < np.abs(np.asarray(weak.zeta - weak.zeta_r))[10:].max()
    m = uv.compute_metrics(rec, window=(0.2, 1.0))
    assert m.E_d is None and np.all(np.isfinite(np.asarray(m.E_ee)))
    # vmap over the gains equals one rollout per gain
    scales = jnp.asarray([0.5, 1.0, 2.0])
    batched = jax.vmap(lambda s: pd_loss(s, sc, clik))(scales)
    singles = [float(pd_loss(s, sc, clik)) for s in scales]
    np.testing.assert_allclose(batched, singles, rtol=1e-10)
    assert len(set(np.round(singles, 12))) == 3
    # grad through the whole rollout against a central difference (its error estimated from
    # two step sizes and the rollout's rounding, `conftest.central_difference`), within 1e-5
    g = float(jax.grad(pd_loss)(1.0, sc, clik))
    cd = central_difference(lambda s: float(pd_loss(s, sc, clik)), np.float64(1.0), [1.0], 1e-4, f0=singles[1], noise_ulps=1000.0)
    assert g != 0.0
    assert_matches_central_difference(["d pd_loss / d scale"], [g], cd, rel_bound_max=1e-5)


def test_simulate_batch_axes_and_auto(paper):
    sc, _, clik = paper
    n = sc.params.n_dof
    kps = jnp.asarray([2.0, 4.0])[:, None] * jnp.ones(n)
    gains = PDGains(kp=kps, kd=jnp.full((2, n), 4.0))
    axes = uv.LoopParams(scenario=None, gains=0, clik=None, actuator=None)
    res = uv.simulate(PD_LOOP, uv.LoopParams(sc, gains, clik), batch_axes=axes, devices=jax.devices()[:1])
    one = uv.simulate(PD_LOOP, uv.LoopParams(sc, PDGains(kps[1], gains.kd[1]), clik))
    # the SimConfig form (simulate_batch's in_axes) is the same batched program
    compat = uv.simulate_batch(CFG, sc, gains, clik, loop=PD, in_axes=(None, 0, None, None), devices=jax.devices()[:1])
    assert_trees_close(compat, res, rtol=0.0, atol=0.0)
    # On a CPU the Jacobian form runs member by member: each member is its unbatched rollout.
    for a, b in zip(jax.tree_util.tree_leaves(res), jax.tree_util.tree_leaves(one)):
        np.testing.assert_array_equal(np.asarray(a)[1], np.asarray(b))
    # Split over two devices, three members padded to four: the same members, to rounding.
    kps3 = jnp.asarray([2.0, 4.0, 3.0])[:, None] * jnp.ones(n)
    three = PDGains(kp=kps3, kd=jnp.full((3, n), 4.0))
    split = uv.simulate(PD_LOOP, uv.LoopParams(sc, three, clik), batch_axes=axes, devices=jax.devices()[:2])
    assert split.record.zeta.shape == (3,) + res.record.zeta.shape[1:]
    assert split.record.zeta.sharding.device_set == set(jax.devices()[:2])  # computed on both devices
    for a, b in zip(jax.tree_util.tree_leaves(split), jax.tree_util.tree_leaves(res)):
        np.testing.assert_allclose(np.asarray(a)[:2], np.asarray(b), rtol=1e-9, atol=1e-12)
    assert np.abs(np.asarray(split.record.zeta[2] - split.record.zeta[1])).max() > 1e-6  # the third member is its own
    with pytest.raises(ValueError, match="devices"):
        uv.simulate(PD_LOOP, uv.LoopParams(sc, gains, clik), batch_axes=axes, devices=[])
    with pytest.raises(ValueError, match="batch_axes"):
        uv.simulate(PD_LOOP, uv.LoopParams(sc, gains, clik), batch_axes=uv.LoopParams(None, 1, None, None))
    with pytest.raises(ValueError, match="in_axes"):
        uv.simulate_batch(CFG, sc, gains, clik, loop=PD, in_axes=(None, 1, None, None))
    assert uv.dynamics.resolve_method("auto", 2) == "jacobian"
    assert uv.dynamics.resolve_method("auto", uv.dynamics.AUTO_BATCH) == "recursive"
    bm = uv.dynamics.batch_mode
    assert (bm("auto", 2, "cpu"), bm("jacobian", 256, "cpu"), bm("auto", 64, "cpu"), bm("jacobian", 2, "gpu")) == (
        "map",
        "map",
        "vmap",
        "vmap",
    )
    with pytest.raises(ValueError, match="leading size"):
        uv.simulate(PD_LOOP, uv.LoopParams(sc, PDGains(kps, gains.kd[:1]), clik), batch_axes=axes)


def test_split_batch_gradient_matches_central_difference(paper):
    """Reverse mode through a batch split over two devices (the split is shard_map's, so
    the backward pass takes the residuals as the forward pass laid them out)."""
    sc, _, clik = paper
    n = sc.params.n_dof

    def loss(s):
        kps = s * jnp.asarray([2.0, 4.0, 3.0])[:, None] * jnp.ones(n)
        g = PDGains(kp=kps, kd=jnp.full((3, n), 4.0))
        rec = uv.simulate_batch(CFG, sc, g, clik, loop=PD, in_axes=(None, 0, None, None), devices=jax.devices()[:2]).record
        return jnp.mean(rec.e_E**2)

    g = float(jax.grad(loss)(1.0))
    cd = central_difference(lambda s: float(loss(s)), np.float64(1.0), [1.0], 1e-4, noise_ulps=1000.0)
    assert g != 0.0
    assert_matches_central_difference(["d loss / d scale, split batch"], [g], cd, rel_bound_max=1e-5)


def test_over_batch_modes_agree_and_refuse_bad_input():
    """Both batch modes give vmap's outputs, with a batch axis other than 0 and a shared
    argument; a bad mode or in_axes is refused by name."""
    from uvms_jax.dynamics import BATCH_MODES, over_batch

    f = lambda x, y, z: {"s": jnp.sin(x).sum() * y + z, "p": x * y}
    x, y, z = jnp.arange(12.0).reshape(3, 4), jnp.asarray(2.0), jnp.arange(4.0)
    out = {m: jax.jit(over_batch(f, (1, None, 0), m))(x, y, z) for m in BATCH_MODES}
    ref = jax.vmap(f, in_axes=(1, None, 0))(x, y, z)
    for m in BATCH_MODES:
        assert out[m]["p"].shape == (4, 3)
        for a, b in zip(jax.tree_util.tree_leaves(out[m]), jax.tree_util.tree_leaves(ref)):
            np.testing.assert_allclose(a, b, rtol=1e-15)
    with pytest.raises(ValueError, match=r"mode = 'scan': allowed values are \('vmap', 'map'\)"):
        over_batch(f, (0, None, None), "scan")
    with pytest.raises(ValueError, match=r"in_axes = \(\(0,\), None\): each entry must be an int"):
        over_batch(f, ((0,), None), "map")
    with pytest.raises(ValueError, match=r"in_axes = \(0, None\): one entry per argument, got 3"):
        over_batch(f, (0, None), "map")(x, y, z)


# --- integrators as values -------------------------------------------------------------
def test_integrators_orders_and_tableau():
    f = lambda t, y: {"a": -2.0 * y["a"] + jnp.cos(t)}
    exact = lambda t: (2 * np.cos(t) + np.sin(t)) / 5 + (1 - 2 / 5) * np.exp(-2 * t)

    def err(step, h):
        y, t = {"a": jnp.asarray(1.0)}, 0.0
        for _ in range(int(round(1.0 / h))):
            y = step(t, y, h)
            t += h
        return abs(float(y["a"]) - exact(1.0))

    for integ, order in ((uv.EULER, 1), (uv.HEUN, 2), (uv.RK4, 4)):
        step = jax.jit(lambda t, y, h, integ=integ: integ.step(f, t, y, h))  # one small program per method
        ratio = err(step, 0.02) / err(step, 0.01)
        assert abs(np.log2(ratio) - order) < 0.2, (integ.name, ratio)
    tab = uv.integrators.ButcherTableau(a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)), b=(1 / 6, 1 / 3, 1 / 3, 1 / 6), c=(0.0, 0.5, 0.5, 1.0))
    rk4_tab = uv.integrators.explicit_rk("rk4-tableau", tab)
    y = {"a": jnp.asarray(0.3)}
    np.testing.assert_allclose(rk4_tab.step(f, 0.1, y, 0.05)["a"], uv.RK4.step(f, 0.1, y, 0.05)["a"], rtol=1e-14)


def test_integrators_give_the_first_stage_aux():
    """``has_aux``: the same next state (bitwise) and the aux of f(t, y); a user's integrator
    without it is marked so, and a tableau whose first stage is not at t is refused."""
    f_aux = lambda t, y: ({"a": -2.0 * y["a"] + jnp.cos(t)}, {"t": t, "y": 3.0 * y["a"]})
    f = lambda t, y: f_aux(t, y)[0]
    y = {"a": jnp.asarray(0.3)}
    for integ in (uv.EULER, uv.HEUN, uv.RK4):
        assert integ.has_aux
        y1, aux = integ.step(f_aux, 0.1, y, 0.05, has_aux=True)
        assert float(y1["a"]) == float(integ.step(f, 0.1, y, 0.05)["a"]) != 0.3, integ.name
        assert (float(aux["t"]), float(aux["y"])) == (0.1, float(3.0 * y["a"])), integ.name
    assert not uv.integrators.Integrator("user", lambda f, t, y, h: y).has_aux
    with pytest.raises(ValueError, match=r"explicit_rk: c\[0\] = 0.5"):
        uv.integrators.explicit_rk("late", uv.integrators.ButcherTableau(a=((),), b=(1.0,), c=(0.5,)))


def test_batched_like_keeps_values_and_takes_the_batch_axis():
    """`batched_like`: bitwise the same leaves (NaN, -0.0, integers), batched under vmap when
    a reference is, unbatched when none is, and folded away in an unbatched program."""
    from uvms_jax.dynamics import batched_like

    v = {"f": jnp.asarray([-0.0, jnp.nan, jnp.inf, 1.5]), "i": jnp.asarray(7, jnp.int32)}
    r = jnp.arange(3.0)
    out = jax.vmap(lambda ri: batched_like(v, {"r": ri}, None))(r)
    assert out["f"].shape == (3, 4) and out["i"].shape == (3,)
    for k in range(3):
        np.testing.assert_array_equal(np.asarray(out["f"][k]).view(np.int64), np.asarray(v["f"]).view(np.int64))
        assert int(out["i"][k]) == 7
    # out_axes=None accepts only an unbatched output
    unb = jax.vmap(lambda ri: batched_like(v["f"], r), out_axes=None)(r)
    np.testing.assert_array_equal(np.asarray(unb).view(np.int64), np.asarray(v["f"]).view(np.int64))
    with pytest.raises(ValueError, match="out_axes"):
        jax.vmap(lambda ri: batched_like(v["f"], r, ri), out_axes=None)(r)
    assert batched_like(v, ()) is v
    hlo = jax.jit(batched_like).lower(v["f"], r).compile().as_text()
    assert "select" not in hlo


def test_loop_with_heun_and_vector_field(paper):
    sc, g, c = paper
    cfg = CFG  # the rollout of test_record_from_stage_equals_the_evaluated_record: compiled once for both
    # the public vector field, stepped by hand with RK4, reproduces the scanned rollout
    f = uv.vector_field(cfg, sc, g, c)
    y = uv.init_state(cfg, sc, g)
    rk4 = jax.jit(lambda t, y: uv.RK4.step(f, t, y, cfg.dt))
    for i in range(5):
        y = rk4(i * cfg.dt, y)
    rec = uv.simulate(cfg, sc, g, c).record
    assert float(rec.t[1]) == pytest.approx(5 * cfg.dt)
    np.testing.assert_allclose(np.asarray(y.zeta), np.asarray(rec.zeta[1]), rtol=1e-12, atol=1e-12)
    # another integrator is a value of the loop: Heun at the same step stays close to RK4
    # over the first 0.1 s
    heun = uv.ClosedLoop(controller=uv.paper_loop(cfg).controller, integrator=uv.HEUN)
    rh = uv.simulate(cfg, sc, g, c, loop=heun).record
    assert 0 < float(jnp.abs(rh.zeta[:3] - rec.zeta[:3]).max()) < 1e-3


def test_record_from_stage_equals_the_evaluated_record(paper):
    """`SimConfig.record_from_stage`: the Jacobian form's record taken from the
    integrator's first stage (the default) equals, to rounding, the record with the field
    evaluated once more at each sample, from a program with one copy of the field fewer; an
    integrator without ``has_aux`` gives the same program either way."""
    from uvms_jax.simulation import make_rollout

    sc, g, c = paper
    staged = CFG
    assert staged.record_from_stage
    evaluated = dataclasses.replace(CFG, record_from_stage=False)
    ref = uv.simulate(evaluated, sc, g, c)
    res = uv.simulate(staged, sc, g, c)  # the rollout of test_loop_with_heun_and_vector_field
    assert not bool(res.diverged) and float(jnp.abs(res.record.tau_zeta[-1] - res.record.tau_zeta[0]).max()) > 1e-2
    assert_trees_close(res, ref, rtol=1e-9, atol=1e-9)
    text = {k: make_rollout(cfg).lower(sc, g, c).as_text() for k, cfg in (("default", evaluated), ("staged", staged))}
    assert len(text["staged"]) < 0.75 * len(text["default"])
    mine = uv.ClosedLoop(controller=uv.paper_loop(CFG).controller, integrator=uv.Integrator("rk4, no aux", uv.RK4.step))
    own = {k: make_rollout(cfg, loop=mine).lower(sc, g, c).as_text() for k, cfg in (("default", evaluated), ("staged", staged))}
    assert own["staged"] == own["default"]


# --- other models and inputs ------------------------------------------------------------
def test_twelve_dof_closed_loop():
    p = uv.paper_params(vehicle_dofs=("x", "y", "z", "phi", "theta", "psi"))
    sc = uv.paper_scenario(p)
    res = uv.simulate(CFG, sc, uv.paper_gains(12), uv.paper_clik_gains())
    assert not bool(res.diverged) and res.record.zeta.shape == (21, 12)
    # the CLIKA uses roll and pitch too (redundancy), and the loop tracks them
    rec = res.record
    assert np.abs(np.asarray(rec.zeta_r[:, 3:5])).max() > 1e-2
    assert np.abs(np.asarray(rec.zeta[:, 3:5] - rec.zeta_r[:, 3:5])).max() < 0.05


def test_measurement_noise_in_a_rollout(paper):
    sc, g, c = paper
    cfg = dataclasses.replace(CFG, measurement_noise=True)
    clean = uv.simulate(CFG, sc, g, c).record
    zero = uv.simulate(cfg, sc, g, c).record  # noise switched on with zero deviations
    np.testing.assert_allclose(np.asarray(zero.zeta), np.asarray(clean.zeta), rtol=1e-12, atol=1e-12)
    sig = 1e-3 * jnp.ones(10)
    noisy = [uv.simulate(cfg, sc.replace(noise_zeta=sig, noise_seed=jnp.asarray(s, jnp.uint32)), g, c).record for s in (0, 1)]
    d0 = float(jnp.abs(noisy[0].tau_zeta - clean.tau_zeta).max())
    assert d0 > 1.0  # the controller acts on the noise
    assert float(jnp.abs(noisy[0].tau_zeta - noisy[1].tau_zeta).max()) > 1.0  # another seed, other noise


def test_mixed_precision_is_refused_by_name(paper):
    sc, g, c = paper
    with pytest.raises(ValueError, match=r"^clik\.k_p: dtype float32 while JAX computes in float64"):
        uv.simulate(CFG, sc, g, uv.paper_clik_gains(jnp.float32))
    with pytest.raises(ValueError, match=r"scenario\.zeta0: dtype float32"):
        uv.simulate(CFG, sc.replace(zeta0=sc.zeta0.astype(jnp.float32)), g, c)


def test_bad_disturbance_named(paper):
    sc, g, c = paper
    bad = sc.replace(disturbance=sc.disturbance.replace(amplitude=sc.disturbance.amplitude.at[3].set(jnp.nan)))
    with pytest.raises(ValueError, match=r"^scenario\.disturbance\.amplitude: must be finite"):
        uv.simulate(CFG, bad, g, c)
    with pytest.raises(ValueError, match=r"^scenario\.disturbance\.omega: expected shape \(\.\.\., 10\), got \(9,\)"):
        uv.simulate(CFG, sc.replace(disturbance=sc.disturbance.replace(omega=sc.disturbance.omega[:9])), g, c)
