"""The digital controller (`SimConfig.control_rate`, `sensor_delay`): the zero-order hold, the
sensor delay line, the forward-Euler controller state against a hand-stepped reference,
convergence to the continuous loop as the rate grows (the trajectory and a short run's
Tables 5 and 7), gradients through the hold against
finite differences, each bad input refused by name before compiling, vmap against
per-member runs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_matches_central_difference, central_difference

from uvms_jax.cli import sim as sim_cli
from uvms_jax.control import ControlInputs, Controller, make_controller, paper_gains
from uvms_jax.dynamics import forward_dynamics, mass_matrix
from uvms_jax.kinematics import clik_acceleration, paper_clik_gains
from uvms_jax.simulation import (
    ClosedLoop,
    DigitalState,
    SimConfig,
    closed_loop,
    compute_metrics,
    control_period,
    init_state,
    loop_state_names,
    metrics_window,
    paper_scenario,
    simulate,
    simulate_batch,
    validate_config,
    vector_field,
)
from uvms_jax.simulation.metrics import record_field

PAPER4 = make_controller(4, smooth=True)


def _probe_dynamics(gains, state, inputs):
    """The paper's case 4 (smooth), recording what it was given and what it commanded."""
    u, state_dot, aux = PAPER4.dynamics(gains, state, inputs)
    return u, state_dot, {"paper": aux, "inputs": inputs, "u": u}


#: Any controller passed as a value runs digitally: here case 4 with its inputs recorded.
PROBE = ClosedLoop(controller=Controller(PAPER4.init, _probe_dynamics))
K_DELAY = 2
#: 100 Hz with 2.5 ms steps: 4 steps per period, the record every step, 2 periods of delay,
#: measurement noise, smooth mode (one compiled program serves tests a, b, c and e).
CFG_HOLD = SimConfig(
    case=4, duration=0.2, dt=0.0025, record_dt=0.0025, control_rate=100.0, sensor_delay=K_DELAY, measurement_noise=True, smooth=True
)
N_SUB = 4
SIGMA_ZETA, SIGMA_ZETA_DOT = 1e-4, 1e-3


@pytest.fixture(scope="module")
def world():
    sc = paper_scenario()
    n = sc.params.n_dof
    return sc, paper_gains(n), paper_clik_gains()


@pytest.fixture(scope="module")
def noisy(world):
    sc, g, ck = world
    n = sc.params.n_dof
    return sc.replace(
        noise_zeta=jnp.full((n,), SIGMA_ZETA), noise_zeta_dot=jnp.full((n,), SIGMA_ZETA_DOT), noise_seed=jnp.asarray(7, jnp.uint32)
    )


@pytest.fixture(scope="module")
def hold_jvp(world, noisy):
    """The record and its derivative along the scale of K1 (forward mode), at a scale."""
    _, g, ck = world

    def run(scale):
        return simulate(CFG_HOLD, noisy, g.replace(k1=g.k1 * scale), ck, loop=PROBE)

    @jax.jit
    def rec_and_tangent(scale):
        res, d_res = jax.jvp(run, (scale,), (jnp.ones_like(scale),))
        return res, d_res.record

    return lambda scale: jax.tree_util.tree_map(np.asarray, rec_and_tangent(jnp.asarray(scale)))


@pytest.fixture(scope="module")
def hold_run(hold_jvp):
    res, _ = hold_jvp(1.0)
    assert not bool(res.diverged)
    return res.record


def _at(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def test_zero_order_hold(hold_run, noisy):
    """(a) tau is constant over each control period, changes at the sample instants, and is
    M_hat(zeta_m) u with the measurement of that sample."""
    rec = hold_run
    tau, u = rec.tau_zeta, rec.aux["u"]
    n_periods = (len(rec.t) - 1) // N_SUB
    assert n_periods == 20
    for k in range(n_periods):
        rows = slice(k * N_SUB, (k + 1) * N_SUB)
        np.testing.assert_array_equal(tau[rows], np.broadcast_to(tau[k * N_SUB], tau[rows].shape))
        np.testing.assert_array_equal(u[rows], np.broadcast_to(u[k * N_SUB], u[rows].shape))
        assert np.all(tau[(k + 1) * N_SUB] != tau[(k + 1) * N_SUB - 1]), f"tau did not change at sample {k + 1}"
        zeta_m = rec.aux["inputs"].zeta[k * N_SUB]
        M = np.asarray(jax.jit(mass_matrix)(noisy.params, jnp.asarray(zeta_m)))
        np.testing.assert_allclose(tau[k * N_SUB], M @ u[k * N_SUB], rtol=1e-10, atol=1e-9)


def _sample_noise(sc, j):
    """The measurement noise of control sample j, drawn as documented (per sample, from the seed)."""
    k1, k2 = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(sc.noise_seed), j))
    n = sc.params.n_dof
    return (np.asarray(sc.noise_zeta * jax.random.normal(k1, (n,))), np.asarray(sc.noise_zeta_dot * jax.random.normal(k2, (n,))))


def test_sensor_delay_and_noise(hold_run, noisy):
    """(b) with the delay K the controller's measurement at sample k is the recorded state at
    sample max(k - K, 0) plus that sample's noise; its reference is the current one."""
    rec = hold_run
    inp = rec.aux["inputs"]
    for k in range(21):
        j = max(k - K_DELAY, 0)
        nz, nzd = _sample_noise(noisy, j)
        np.testing.assert_allclose(inp.zeta[k * N_SUB], rec.zeta[j * N_SUB] + nz, rtol=0, atol=1e-14)
        np.testing.assert_allclose(inp.zeta_dot[k * N_SUB], rec.zeta_dot[j * N_SUB] + nzd, rtol=0, atol=1e-14)
        np.testing.assert_array_equal(inp.zeta_r[k * N_SUB], rec.zeta_r[k * N_SUB])
        np.testing.assert_array_equal(inp.t[k * N_SUB], rec.t[k * N_SUB])
    # The noise is a fresh draw per sample and of the scenario's size.
    diffs = np.stack([inp.zeta[k * N_SUB] - rec.zeta[(k - K_DELAY) * N_SUB] for k in range(K_DELAY, 21)])
    assert 0.7 < diffs.std() / SIGMA_ZETA < 1.3
    assert np.all(np.abs(np.diff(diffs, axis=0)) > 0)


def test_euler_against_hand_steps(hold_run, noisy, world):
    """(c) the controller's state and the reference after one and two periods equal forward
    Euler of the controller's own dynamics (Eqs. 26-27 for the ESO) and of the CLIKA, hand-stepped
    from the recorded inputs; the inputs are the CLIKA and the nominal model at the sample."""
    _, g, ck = world
    rec = hold_run
    T = 1.0 / CFG_HOLD.control_rate
    p = noisy.params
    x = PAPER4.init(g, p.n_dof)
    zeta_r = np.asarray(noisy.zeta_r0)
    for k in range(3):
        i = k * N_SUB
        jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12), _at(rec.controller, i), x)
        np.testing.assert_allclose(rec.zeta_r[i], zeta_r, rtol=1e-13, atol=1e-13)
        inputs = ControlInputs(**{f: jnp.asarray(v) for f, v in _at(rec.aux["inputs"], i)._asdict().items()})
        zr_dot, zr_ddot, _ = jax.jit(clik_acceleration)(p, ck, noisy.trajectory, jnp.asarray(zeta_r), k * T)
        np.testing.assert_allclose(inputs.zeta_r_dot, zr_dot, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(inputs.zeta_r_ddot, zr_ddot, rtol=1e-12, atol=1e-10)
        F = jax.jit(forward_dynamics, static_argnames="true_plant")(p, inputs.zeta, inputs.zeta_dot, jnp.zeros(p.n_dof), true_plant=False)
        np.testing.assert_allclose(inputs.F, F, rtol=1e-10, atol=1e-10)
        u, x_dot, _ = jax.jit(PAPER4.dynamics)(g, x, inputs)
        np.testing.assert_allclose(rec.aux["u"][i], u, rtol=1e-12, atol=1e-10)
        x = jax.tree_util.tree_map(lambda a, da: a + T * da, x, x_dot)
        zeta_r = zeta_r + T * np.asarray(zr_dot)
    assert float(jnp.abs(x.eso.d_hat).max()) > 0  # the ESO moved: the check is not on zeros


#: The convergence runs: 0.5 s, steps of 1 ms, the continuous loop and two rates a decade apart.
RATES = (100.0, 1000.0)
#: The continuous loop: the rollout of the lumped-disturbance check in `test_simulation.py`
#: (1 s, the record every step; one compiled program for both), its first 0.5 s every 10 ms.
CFG_CONTINUOUS = SimConfig(case=4, duration=1.0, dt=0.001, record_dt=0.001)


def _cfg_rate(rate):
    return SimConfig(case=4, duration=0.5, dt=0.001, record_dt=0.01, control_rate=rate)


#: The short window of the convergence runs: `metrics_window` of 0.5 s, (0.1, 0.5] s.
SHORT_WINDOW = metrics_window(0.5)


def _short_tables(rec, keep=slice(None)):
    """Tables 5 and 7 (one vector: E_ee then E_d) of a record over SHORT_WINDOW, the
    samples `keep` of it."""
    flat = {k: np.asarray(record_field(rec, k))[keep] for k in ("t", "e_E", "tau", "d", "d_hat")}
    m = compute_metrics(flat, window=SHORT_WINDOW)
    return np.concatenate([np.asarray(m.E_ee), np.asarray(m.E_d)])


@pytest.fixture(scope="module")
def rate_runs(world):
    """{rate (None: continuous): {"zeta": the record's zeta, "tables": `_short_tables`}}, at
    the same instants."""
    sc, g, ck = world
    res = simulate(CFG_CONTINUOUS, sc, g, ck)
    assert not bool(res.diverged)
    coarse = _cfg_rate(None)  # the digital runs' record: every `stride` samples of the continuous one
    stride = round(coarse.record_dt / CFG_CONTINUOUS.record_dt)
    keep = slice(0, (coarse.n_records - 1) * stride + 1, stride)
    runs, t = {None: {"zeta": np.asarray(res.record.zeta)[keep], "tables": _short_tables(res.record, keep)}}, np.asarray(res.record.t)[keep]
    for rate in RATES:
        res = simulate(_cfg_rate(rate), sc, g, ck)
        assert not bool(res.diverged)
        runs[rate] = {"zeta": np.asarray(res.record.zeta), "tables": _short_tables(res.record)}
        np.testing.assert_allclose(np.asarray(res.record.t), t, rtol=0, atol=1e-12)  # the same instants
    return runs


@pytest.mark.slow
def test_converges_to_continuous(rate_runs):
    """(d) the digital loop's trajectory approaches the continuous one like the period T."""
    err = {r: np.abs(rate_runs[r]["zeta"] - rate_runs[None]["zeta"]).max() for r in RATES}
    # first order: err(T) / T nearly constant (ten times the rate: ten times less)
    assert 8.0 < err[100.0] / err[1000.0] < 12.5, err
    assert err[1000.0] < 2e-3, err


@pytest.mark.slow
def test_short_tables_converge_to_continuous(rate_runs):
    """(d) Tables 5 and 7 of the 0.5 s runs (RMS over their window, (0.1, 0.5] s) approach
    the continuous loop's like T too: the largest relative difference of an entry is ten
    times smaller at ten times the rate (8-12.5x, first order as the trajectory). What a
    short run can show of the README's 50 s figures (at 1 kHz Table 5 within 1.1 % of the
    continuous loop, at 100 Hz Table 7 4-5x below it): those are measurements of 50 s
    runs at dt 1 ms, the commands in the README; inside 0.5 s the observer is still in its
    transient and Table 7 is not yet at its floor."""
    ref = rate_runs[None]["tables"]
    assert np.all(ref > 0)
    rel = {r: np.abs(rate_runs[r]["tables"] / ref - 1.0).max() for r in RATES}
    assert 8.0 < rel[100.0] / rel[1000.0] < 12.5, rel
    assert rel[1000.0] > 1e-6, rel  # the sampling is seen: the digital and continuous tables differ


def test_control_period_matches_rollout(world, noisy, hold_run):
    """`control_period` from `init_state` steps the same loop the rollout scans (two periods,
    with the noise, the delay line and the probe controller)."""
    _, g, ck = world
    y = init_state(CFG_HOLD, noisy, g, loop=PROBE, clik=ck)
    assert isinstance(y, DigitalState)
    period = jax.jit(lambda k, y: control_period(CFG_HOLD, noisy, g, ck, k, y, loop=PROBE))
    for k in (0, 1):
        y = period(k, y)
        i = (k + 1) * N_SUB
        np.testing.assert_allclose(y.zeta, hold_run.zeta[i], rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(y.hold.tau_zeta, hold_run.tau_zeta[i], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(y.controller.eso.d_hat, hold_run.controller.eso.d_hat[i], rtol=1e-12, atol=1e-12)
    names = loop_state_names(CFG_HOLD, noisy, g, loop=PROBE)
    assert "controller.eso.d_hat[q1]" in names and "sensor.zeta_dot[1,x]" in names
    assert not any(n.startswith("hold") for n in names)
    with pytest.raises(ValueError, match="needs clik"):
        init_state(CFG_HOLD, noisy, g, loop=PROBE)
    for call in (
        lambda: closed_loop.step(CFG_HOLD, noisy, g, ck, 0.0, y, loop=PROBE),
        lambda: vector_field(CFG_HOLD, noisy, g, ck, loop=PROBE),
    ):
        with pytest.raises(ValueError, match="config.control_rate = 100.0 makes the controller digital"):
            call()


def _loss(rec):
    """Mean squared end-effector error after t = 0 (no tangent needed: see `_dloss`)."""
    return np.mean(rec.e_E[1:] ** 2)


def _dloss(rec, d_rec):
    return np.mean(2 * rec.e_E[1:] * d_rec.e_E[1:])


def test_gradient_through_hold(hold_jvp):
    """(e) the derivative of the loss along the scale of K1 through the hold, the delay line
    and the noisy samples (smooth mode; forward mode) is finite and agrees with central finite
    differences."""
    res, d_rec = hold_jvp(1.0)
    grad = _dloss(res.record, d_rec)
    # central differences with their error estimated from two steps and the rollout's
    # rounding (`conftest.central_difference`)
    cd = central_difference(lambda s: _loss(hold_jvp(s)[0].record), np.float64(1.0), [1.0], 1e-4, f0=_loss(res.record), noise_ulps=1000.0)
    assert np.isfinite(grad) and abs(grad) > 1e-8
    assert_matches_central_difference(["d loss / d K1 scale through the hold"], [grad], cd, rel_bound_max=1e-5)
    # The held input's own derivative is piecewise constant too (the hold is differentiated).
    d_tau = d_rec.tau_zeta
    np.testing.assert_array_equal(d_tau[4:8], np.broadcast_to(d_tau[4], d_tau[4:8].shape))
    assert np.abs(d_tau[4]).max() > 0


@pytest.mark.slow
def test_vmap_equals_members(world, rate_runs):
    """(g) a batch of two scenarios equals the two single runs."""
    sc, g, ck = world
    cfg = _cfg_rate(1000.0)
    other = sc.replace(zeta0=sc.zeta0.at[0].add(0.02), zeta_r0=sc.zeta_r0.at[0].add(0.02))
    batch = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), sc, other)
    res = simulate_batch(cfg, batch, g, ck)
    np.testing.assert_allclose(res.record.zeta[0], rate_runs[1000.0]["zeta"], rtol=1e-10, atol=1e-12)
    single = simulate(cfg, other, g, ck).record
    np.testing.assert_allclose(res.record.zeta[1], single.zeta, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.record.tau_zeta[1], single.tau_zeta, rtol=1e-10, atol=1e-9)
    assert np.abs(res.record.zeta[1] - res.record.zeta[0]).max() > 1e-3


# --- bad input, refused by name before anything compiles ------------------------------
BAD = [
    (dict(control_rate=50.0), "config.control_rate", "[100, 1000] Hz"),
    (dict(control_rate=2000.0), "config.control_rate", "[100, 1000] Hz"),
    (dict(control_rate=float("nan")), "config.control_rate", "[100, 1000] Hz"),
    (dict(control_rate=True), "config.control_rate", "[100, 1000] Hz"),
    (dict(control_rate="fast"), "config.control_rate", "[100, 1000] Hz"),
    (dict(control_rate=300.0), "config.control_rate", "whole number of steps config.dt"),
    (dict(control_rate=400.0, dt=0.001), "config.control_rate", "whole number of steps config.dt"),
    (dict(control_rate=100.0, sensor_delay=-1), "config.sensor_delay", "whole numbers 0, 1, 2"),
    (dict(control_rate=100.0, sensor_delay=1.5), "config.sensor_delay", "whole numbers 0, 1, 2"),
    (dict(control_rate=100.0, sensor_delay=True), "config.sensor_delay", "whole numbers 0, 1, 2"),
    (dict(sensor_delay=1), "config.sensor_delay", "needs config.control_rate"),
    (dict(record_from_stage="yes"), "config.record_from_stage", "a bool"),
]


@pytest.fixture
def no_compile(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("compiled before the configuration was validated")

    monkeypatch.setattr(closed_loop, "_compiled", refuse)
    from uvms_jax.cli import job

    monkeypatch.setattr(job, "make_rollout", refuse)


@pytest.mark.parametrize("kw,field,allowed", BAD)
def test_bad_config_refused_by_name(kw, field, allowed, world, no_compile):
    """(f) each bad value: a one-line ValueError naming the field and its allowed range,
    from `validate_config` and from `simulate` before compiling."""
    sc, g, ck = world
    cfg = SimConfig(case=4, duration=0.1, **kw)
    for call in (lambda: validate_config(cfg), lambda: simulate(cfg, sc, g, ck), lambda: simulate_batch(cfg, sc, g, ck)):
        with pytest.raises(ValueError) as e:
            call()
        msg = str(e.value)
        assert field in msg and allowed in msg and "\n" not in msg, msg


def test_good_configs_pass():
    for kw in (
        dict(control_rate=100.0),
        dict(control_rate=1000, dt=0.001),
        dict(control_rate=400.0, dt=0.0025, sensor_delay=3),
        dict(control_rate=250.0, dt=0.0005),
    ):
        validate_config(SimConfig(**kw))
    assert SimConfig(control_rate=400.0, dt=0.0025).steps_per_period == 1
    assert SimConfig().steps_per_period == 0 and SimConfig().control_rate is None


CLI_BAD = [
    (["--control-rate", "50"], "control_rate = 50.0: allowed range is [100, 1000] Hz"),
    (["--control-rate", "1e4"], "control_rate = 10000.0: allowed range is [100, 1000] Hz"),
    (["--control-rate", "300"], "config.control_rate = 300.0 Hz"),
    (["--control-rate", "100", "--sensor-delay", "-2"], "sensor_delay = -2: allowed range is the whole numbers"),
    (["--sensor-delay", "1"], "config.sensor_delay = 1: a sensor delay needs config.control_rate"),
    (["--control-rate", "fast"], "--control-rate: invalid float value"),
    (["--control-rate", "100", "--sensor-delay", "1.5"], "--sensor-delay: invalid int value"),
]


@pytest.mark.parametrize("args,expect", CLI_BAD)
def test_cli_bad_input(args, expect, tmp_path, capsys, no_compile):
    """(f) uvms-sim: exit status 2 and the one-line error, nothing compiled or written."""
    out = tmp_path / "out"
    try:
        rc = sim_cli.main(["--cases", "4", "--duration", "1", "--out", str(out), "--quiet", "--no-cache", *args])
    except SystemExit as e:  # argparse's own refusals
        rc = e.code
    assert rc == 2
    err = capsys.readouterr().err
    assert expect in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    "table,expect",
    [
        ("control_rate = 5000", "[simulation] control_rate = 5000: allowed range is [100, 1000] Hz"),
        ("control_rate = true", "[simulation] control_rate = True: allowed range is [100, 1000] Hz"),
        ("control_rate = 100\nsensor_delay = 0.5", "[simulation] sensor_delay = 0.5: allowed range is the whole numbers"),
        ("sensor_delay = 2", "config.sensor_delay = 2: a sensor delay needs config.control_rate"),
    ],
)
def test_cli_toml_keys(table, expect, tmp_path, capsys, no_compile):
    """(f) the same keys in the [simulation] table of --config, checked the same way."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(f"[simulation]\n{table}\n")
    rc = sim_cli.main(["--cases", "4", "--config", str(cfg), "--out", str(tmp_path / "out"), "--quiet", "--no-cache"])
    assert rc == 2
    assert expect in capsys.readouterr().err


def test_cli_writes_the_digital_keys(tmp_path, capsys):
    """--write-config keeps the digital keys (and only when set: the continuous job's file
    and resume keys are those of before)."""
    from uvms_jax.cli.job import SimJob

    path = tmp_path / "c.toml"
    assert sim_cli.main(["--control-rate", "200", "--sensor-delay", "1", "--write-config", str(path), "--no-cache"]) == 0
    text = path.read_text()
    assert "control_rate = 200.0" in text and "sensor_delay = 1" in text
    job = SimJob.from_args(config=path)
    assert {(c.control_rate, c.sensor_delay) for c in job.configs.values()} == {(200.0, 1)}
    plain = SimJob.from_args()
    assert "control_rate" not in plain.raw["simulation"] and "sensor_delay" not in plain.raw["simulation"]
    assert plain.case_key(4) != job.case_key(4)
