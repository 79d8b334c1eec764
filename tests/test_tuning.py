"""Gradient-based gain tuning (issue 5): parameterisation, gradients, checkpoints, CLI.

Compilation dominates this file, so every test shares one compiled training gradient
(case 4, 0.5 s at dt = 0.01 s, 2 scenarios, smooth functions; `tuning.loss` caches it per
static configuration and the CLI builds the same one) and one compiled evaluation rollout
(0.5 s at dt = 0.005 s, paper functions). The full-horizon test (slow) compiles its own.
"""

import dataclasses
import json
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

try:
    import tuning  # noqa: F401
except ImportError:  # an editable install made before tuning/ existed maps uvms_jax only
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sweeps import load_distributions, sample_scenarios
from tuning import (
    GROUPS,
    TUNABLE,
    LossConfig,
    Parameterisation,
    TuneConfig,
    batch_loss,
    default_tuned,
    load_checkpoint,
    make_value_and_grad,
    resolve_tuned,
    save_checkpoint,
    theta_like,
    train_sim_config,
    unit_reference,
)
from tuning.cli import main as tune_main
from tuning.loss import Terms
from tuning.train import make_optimizer
from uvms_jax.control import PER_COORDINATE_FIELDS, SCALAR_FIELDS, Gains, gains_from_dict, paper_gains, validate_gains
from uvms_jax.kinematics import paper_clik_gains
from uvms_jax.simulation import SimConfig, paper_scenario
from uvms_jax.simulation.job import SimJob

N = 10
#: Every gain that acts in case 4 (kd1, kp1 are case 1's; rho4's delta_hat is unused).
CASE4_ALL = ("default", "exponents", "eps1", "clik")
#: The CLI options of the shared short configuration (must match `SHORT` below).
CLI_ARGS = [
    "--case", "4", "--steps", "4", "--batch", "2", "--train-duration", "0.5", "--train-dt", "0.01",
    "--train-window-start", "0.1", "--eval-batch", "2", "--eval-duration", "0.5", "--checkpoint-every", "2",
    "--tune", *CASE4_ALL, "--per-coordinate", "--compile-cache", "none", "--seed", "3",
]
SHORT = TuneConfig(
    case=4, steps=4, batch=2, train_duration=0.5, train_dt=0.01, train_window_start=0.1, eval_batch=2,
    eval_duration=0.5, checkpoint_every=2, tune=CASE4_ALL, seed=3, per_coordinate=True,
)


def _random_valid_gains(rng, n=N) -> Gains:
    """Gains drawn inside the ranges of `validate_gains` (log-uniform around Table 4)."""
    g = paper_gains(n)
    kw = {}
    for name in PER_COORDINATE_FIELDS + SCALAR_FIELDS:
        shape = (n,) if name in PER_COORDINATE_FIELDS else ()
        base = np.asarray(getattr(g, name))
        if name == "alpha2":
            v = rng.uniform(0.85, 0.99, shape)
        elif name in ("alpha3", "alpha4"):
            v = rng.uniform(0.5, 0.99, shape)
        elif name in ("beta1", "gamma1"):
            v = rng.uniform(1.05, 2.0, shape)
        else:
            v = base * np.exp(rng.uniform(-0.5, 0.5, shape))
        kw[name] = jnp.asarray(v)
    return validate_gains(g.replace(**kw), n)


# -------------------------------------------------------------------------------------
# Parameterisation (no rollouts)


def test_resolve_tuned_groups_and_errors():
    assert resolve_tuned(["default"], 4) == default_tuned(4)
    assert set(resolve_tuned(["default", "exponents"], 4)) == set(default_tuned(4)) | set(GROUPS["exponents"])
    assert "kd1" in default_tuned(1) and "kp1" in default_tuned(1) and "c1" not in default_tuned(1)
    assert "rho4" not in default_tuned(4)  # delta_hat does not enter case 4's law
    with pytest.raises(ValueError, match="alpha1"):
        resolve_tuned(["alpha1"], 4)
    with pytest.raises(ValueError, match="unknown gain"):
        resolve_tuned(["c9"], 4)


@pytest.mark.parametrize("seed", [0, 1])
def test_parameterisation_round_trip(seed):
    p = Parameterisation(TUNABLE, N)
    for g in (paper_gains(N), _random_valid_gains(np.random.default_rng(seed))):
        clik = paper_clik_gains().replace(k_p=jnp.asarray([0.5, 1.0, 2.0]), k_o=jnp.asarray([1.5, 1.0, 0.7]))
        theta = p.init(g, clik)
        assert set(theta) == set(TUNABLE)
        g2, clik2 = p.to_gains(theta, paper_gains(N))
        for name in PER_COORDINATE_FIELDS + SCALAR_FIELDS:
            np.testing.assert_allclose(np.asarray(getattr(g2, name)), np.asarray(getattr(g, name)), rtol=1e-12, atol=0, err_msg=name)
        np.testing.assert_allclose(np.asarray(clik2.k_p), np.asarray(clik.k_p), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(clik2.k_o), np.asarray(clik.k_o), rtol=1e-12)
        # the inverse of the inverse
        th2 = p.from_gains(g2, clik2)
        for k in theta:
            np.testing.assert_allclose(th2[k], np.asarray(theta[k]), rtol=1e-9, atol=1e-9, err_msg=k)


def test_shared_parameterisation_broadcasts():
    full = Parameterisation(TUNABLE, N)
    shared = Parameterisation(TUNABLE, N, shared=True)
    assert shared.size == len(PER_COORDINATE_FIELDS) + len(SCALAR_FIELDS) + 6
    th = shared.init()
    assert all(np.shape(th[k]) == () for k in PER_COORDINATE_FIELDS)
    rng = np.random.default_rng(2)
    th = {k: v + rng.standard_normal(np.shape(v)) for k, v in th.items()}
    th_full = {k: jnp.broadcast_to(v, full.shape(k)) for k, v in th.items()}
    (a, ca), (b, _) = shared.to_gains(th, paper_gains(N)), full.to_gains(th_full, paper_gains(N))
    for f in dataclasses.fields(Gains):
        np.testing.assert_array_equal(np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name)))
    back = shared.from_gains(a, ca)
    for k in th:
        np.testing.assert_allclose(back[k], np.asarray(th[k]), rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="same value"):
        shared.from_gains(paper_gains(N).replace(k1=jnp.arange(1.0, N + 1.0)))


def test_parameterisation_keeps_untuned_gains_and_rejects_out_of_range():
    p = Parameterisation(("k1", "alpha2"), N)
    base = paper_gains(N).replace(c1=jnp.full((N,), 7.0))
    g, _ = p.to_gains({"k1": jnp.zeros(N), "alpha2": jnp.zeros(N)}, base)
    np.testing.assert_array_equal(np.asarray(g.c1), 7.0)
    np.testing.assert_allclose(np.asarray(g.k1), 1.0)
    np.testing.assert_allclose(np.asarray(g.alpha2), 0.9)  # 0.8 + 0.2 sigmoid(0)
    with pytest.raises(ValueError, match="alpha2"):
        p.from_gains(paper_gains(N).replace(alpha2=jnp.full((N,), 0.7)))
    with pytest.raises(ValueError, match="unknown"):
        Parameterisation(("alpha1",), N)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("scale", [1.0, 30.0, 1e6, 1e300])
def test_parameterisation_any_theta_is_valid(dtype, scale):
    p = Parameterisation(TUNABLE, N)
    rng = np.random.default_rng(int(math.log10(scale)) + 7)
    base = paper_gains(N, dtype)
    for _ in range(5):
        fmax = float(np.finfo(np.dtype(dtype)).max)
        v = np.clip(rng.standard_normal(p.size) * scale, -fmax, fmax)
        v[::7] = np.sign(v[::7]) * np.inf  # even infinite steps land on the bounds
        g, clik = p.to_gains(theta_like(p, v, dtype), base, paper_clik_gains(dtype))
        validate_gains(g, N)
        assert np.all(np.asarray(g.alpha1) > 0) and np.all(np.asarray(g.alpha1) < 1)
        assert np.all(np.asarray(clik.k_p) > 0) and np.all(np.isfinite(np.asarray(clik.k_o)))


def test_every_optimiser_step_is_valid():
    """Adam steps with huge, random gradients (and a NaN one, skipped) keep the gains valid."""
    p = Parameterisation(resolve_tuned(CASE4_ALL, 4), N)
    theta = p.init()
    opt = make_optimizer(lr=5.0, clip_norm=1e6)
    state = opt.init(theta)
    base = paper_gains(N)

    @jax.jit
    def step(g, state, theta):
        upd, state = opt.update(g, state, theta)
        theta = optax.apply_updates(theta, upd)
        return state, theta, p.to_gains(theta, base)[0]

    rng = np.random.default_rng(0)
    for i in range(30):
        g = theta_like(p, rng.standard_normal(p.size) * 10.0 ** rng.uniform(-3, 8))
        if i == 10:
            g = jax.tree_util.tree_map(lambda x: x * np.nan, g)
        state, theta, gains = step(g, state, theta)
        assert all(np.all(np.isfinite(np.asarray(v))) for v in theta.values())
        validate_gains(gains, N)


def test_checkpoint_file_round_trip(tmp_path):
    p = Parameterisation(default_tuned(4), N)
    theta = p.init()
    opt = make_optimizer(0.1, 1.0)
    state = opt.init(theta)
    upd, state = opt.update(jax.tree_util.tree_map(jnp.ones_like, theta), state, theta)
    ref = unit_reference(2, N)
    path = tmp_path / "ck.npz"
    save_checkpoint(path, key="abc", step=3, theta=theta, best=theta, opt_state=state, rng=jax.random.PRNGKey(5), ref=ref, meta={"x": 1})
    assert load_checkpoint(path, key="other", opt_state_template=opt.init(theta), ref_type=Terms) is None
    ck = load_checkpoint(path, key="abc", opt_state_template=opt.init(theta), ref_type=Terms)
    assert ck["step"] == 3 and ck["meta"] == {"x": 1}
    np.testing.assert_array_equal(ck["rng"], np.asarray(jax.random.PRNGKey(5)))
    for a, b in zip(jax.tree_util.tree_leaves(ck["opt_state"]), jax.tree_util.tree_leaves(state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert [f.name for f in tmp_path.iterdir()] == ["ck.npz"]  # no temporary file left


# -------------------------------------------------------------------------------------
# Gradients (one shared compiled function)


@pytest.fixture(scope="module")
def short_problem():
    """The CLI's short training problem: the paper scenario (exactly zero initial errors:
    e1 = z1 = 0) and one sampled scenario; normalisers of the Table 4 gains."""
    cfg = train_sim_config(SHORT)
    param = Parameterisation(resolve_tuned(SHORT.tune, 4), N, SHORT.alpha2_low, shared=not SHORT.per_coordinate)
    lc = LossConfig(window=(SHORT.train_window_start, SHORT.train_duration))
    base = paper_scenario()
    other = sample_scenarios(jax.random.PRNGKey(11), 1, base, load_distributions())
    sc = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([jnp.asarray(a)[None], b]), base, other)
    g0, c0 = paper_gains(N), paper_clik_gains()
    vg = make_value_and_grad(cfg, param, lc)
    theta0 = param.init(g0, c0)
    (loss, aux), _ = vg(theta0, g0, c0, sc, unit_reference(2, N))
    ref = aux["terms"]
    return dict(cfg=cfg, param=param, lc=lc, sc=sc, g0=g0, c0=c0, vg=vg, theta0=theta0, ref=ref)


def test_loss_is_normalised_at_the_initial_gains(short_problem):
    P = short_problem
    (loss, aux), grads = P["vg"](P["theta0"], P["g0"], P["c0"], P["sc"], P["ref"])
    assert float(loss) == pytest.approx(1.0 + P["lc"].w_effort + P["lc"].w_chatter, rel=1e-12)
    assert float(aux["diverged"]) == 0.0
    assert all(np.all(np.isfinite(np.asarray(v))) for v in grads.values())
    # the paper scenario starts with e1 = z1 = 0 exactly: the gradient is finite there
    assert np.array_equal(np.asarray(P["sc"].zeta0[0]), np.asarray(P["sc"].zeta_r0[0]))


def test_gradient_matches_central_differences(short_problem):
    """d loss / d theta along a random direction inside each tuned gain (one gain matrix or
    scalar at a time) against central differences, float64, smooth functions."""
    P = short_problem
    vg, theta0 = P["vg"], P["theta0"]
    args = (P["g0"], P["c0"], P["sc"], P["ref"])
    # a point away from Table 4 (so the check is not at a special point)
    rng = np.random.default_rng(0)
    theta = {k: v + 0.1 * rng.standard_normal(np.shape(v)) for k, v in theta0.items()}
    (_, _), grads = vg(theta, *args)
    h = 1e-4
    report = {}
    for name in P["param"].tuned:
        d = rng.standard_normal(np.shape(theta[name]))
        d /= np.linalg.norm(d) if np.ndim(d) else abs(d)
        plus = dict(theta, **{name: theta[name] + h * d})
        minus = dict(theta, **{name: theta[name] - h * d})
        fd = (float(vg(plus, *args)[0][0]) - float(vg(minus, *args)[0][0])) / (2 * h)
        ad = float(np.sum(np.asarray(grads[name]) * d))
        report[name] = (ad, fd)
    for name, (ad, fd) in report.items():
        rel = abs(ad - fd) / max(abs(ad), abs(fd))
        print(f"FD check {name:>9}: autodiff {ad:+.10e}  central differences {fd:+.10e}  rel {rel:.1e}")
    for name, (ad, fd) in report.items():
        assert ad != 0.0, f"{name}: zero gradient"
        rel = abs(ad - fd) / max(abs(ad), abs(fd))
        assert rel < 1e-4, f"{name}: autodiff {ad:.10e} vs central differences {fd:.10e} (rel {rel:.2e})"


@pytest.mark.slow
def test_full_horizon_gradient_is_finite():
    """50 s (the paper's horizon), the paper's non-smooth functions, at the Table 4 gains on
    the paper scenario (zero initial errors) and at random valid gains on a sampled one."""
    cfg = SimConfig(case=4, duration=50.0, dt=0.01, smooth=False, sat_mode="paper")
    tuned = resolve_tuned(("default", "exponents", "eps1", "clik"), 4)
    param = Parameterisation(tuned, N)
    lc = LossConfig(window=(10.0, 50.0))
    g0, c0 = paper_gains(N), paper_clik_gains()
    base = paper_scenario()
    other = sample_scenarios(jax.random.PRNGKey(1), 1, base, load_distributions())
    scs = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([jnp.asarray(a)[None], b]), base, other)
    th_paper = param.init(g0, c0)
    th_rand = param.init(_random_valid_gains(np.random.default_rng(3)), c0.replace(k_p=jnp.asarray([0.7, 1.3, 1.1])))
    thetas = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), th_paper, th_rand)
    ref = unit_reference(1, N)

    def loss(th, sc):
        sc1 = jax.tree_util.tree_map(lambda x: x[None], sc)
        return batch_loss(th, g0, c0, sc1, ref, cfg=cfg, param=param, lc=lc)

    f = jax.jit(jax.vmap(jax.value_and_grad(loss, has_aux=True)))
    (val, aux), grads = f(thetas, scs)
    assert np.all(np.isfinite(np.asarray(val)))
    for name, g in grads.items():
        g = np.asarray(g)
        assert np.all(np.isfinite(g)), f"{name}: non-finite gradient {g}"
    assert np.any(np.asarray(grads["k1"]) != 0)


# -------------------------------------------------------------------------------------
# The command line: resume equals an uninterrupted run; outputs


class _Interrupt(Exception):
    pass


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("tune")
    a, b = root / "a", root / "b"
    assert tune_main(CLI_ARGS + ["--out", str(a)]) == 0

    def stop(step, info):
        if step == 3:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        tune_main(CLI_ARGS + ["--out", str(b)], callback=stop)
    assert not (b / "tuned_gains.toml").exists()
    ck = np.load(b / "case4" / "checkpoint.npz")
    assert int(ck["step"]) == 2  # every 2 steps; step 3 was lost with the interruption
    assert tune_main(CLI_ARGS + ["--out", str(b)]) == 0
    return a, b


def test_resume_gives_the_uninterrupted_result(cli_runs):
    a, b = cli_runs
    ha = json.loads((a / "case4" / "history.json").read_text())
    hb = json.loads((b / "case4" / "history.json").read_text())
    assert [h["step"] for h in ha["history"]] == list(range(SHORT.steps + 1))
    for x, y in zip(ha["history"], hb["history"]):
        for k in ("loss", "grad_norm", "pos", "ori", "effort", "chatter"):
            assert x[k] == pytest.approx(y[k], rel=1e-12, abs=0), k
    assert ha["best_step"] == hb["best_step"]
    assert (a / "tuned_gains.toml").read_text() == (b / "tuned_gains.toml").read_text()
    ja = json.loads((a / "before_after.json").read_text())["cases"]
    jb = json.loads((b / "before_after.json").read_text())["cases"]
    assert ja == jb
    # the loss went down on this short problem
    assert ha["history"][-1]["loss"] < ha["history"][0]["loss"]


def test_cli_outputs(cli_runs):
    a, _ = cli_runs
    for f in ("tuned_gains.toml", "loss_curve_case4.png", "before_after.json", "before_after.csv", "case4/history.json"):
        assert (a / f).is_file(), f
    # the gains file is accepted by uvms-sim's job loader and holds the tuned gains
    job = SimJob.from_args(cases=(4,), config=a / "tuned_gains.toml")
    from uvms_jax._config import load_toml

    d = load_toml(a / "tuned_gains.toml")
    g = gains_from_dict(d["gains_case4"], N)
    for f in dataclasses.fields(Gains):
        np.testing.assert_allclose(np.asarray(getattr(job.gains[4], f.name)), np.asarray(getattr(g, f.name)), rtol=1e-15)
    assert not np.allclose(np.asarray(g.k1), np.asarray(paper_gains(N).k1))
    np.testing.assert_allclose(np.asarray(job.clik.k_p), d["clik"]["k_p"])
    doc = json.loads((a / "before_after.json").read_text())
    s = doc["cases"]["case4"]
    assert s["n_scenarios"] == 2
    for k in ("pos", "ori", "effort", "effort_abs", "chatter", "chatter_abs", "failures"):
        assert set(s[k]) == {"before", "after", "change"}
    assert s["effort"]["before"] == 1.0
    rows = (a / "before_after.csv").read_text().splitlines()
    assert rows[0] == "case,metric,unit,before,after,change" and len(rows) == 8


def test_cli_rejects_bad_options(tmp_path, capsys):
    assert tune_main(["--steps", "-1", "--out", str(tmp_path), "--compile-cache", "none"]) == 2
    assert "steps" in capsys.readouterr().err
    assert tune_main(["--tune", "alpha1", "--out", str(tmp_path), "--compile-cache", "none"]) == 2
    with pytest.raises(SystemExit):
        tune_main(["--case", "5", "--out", str(tmp_path)])


def test_default_toml_is_the_default_configuration(tmp_path):
    from importlib import resources

    from tuning.cli import parse_args

    path = Path(str(resources.files("tuning") / "default.toml"))
    a = vars(parse_args([]))
    b = vars(parse_args(["--config", str(path)]))
    a.pop("config"), b.pop("config")
    assert a == b
    d = TuneConfig()
    for k, v in a.items():
        if hasattr(d, k) and k != "case":
            assert getattr(d, k) == (tuple(v) if isinstance(v, list) else v), k
    # a file sets defaults, flags override it; unknown keys are errors
    f = tmp_path / "t.toml"
    f.write_text('[tune]\ncase = "all"\nsteps = 7\nlr = 0.2\n')
    args = parse_args(["--config", str(f), "--steps", "9"])
    assert (args.case, args.steps, args.lr) == (["all"], 9, 0.2)
    f.write_text("[tune]\nstep = 7\n")
    with pytest.raises(SystemExit):
        parse_args(["--config", str(f)])
