"""Gradient-based gain tuning: parameterisation, gradients, checkpoints, CLI.

Compilation dominates this file, so every test shares one compiled training gradient
(case 4, 0.5 s at dt = 0.01 s, 2 scenarios, smooth functions; `tuning.loss` caches it per
static configuration and the CLI builds the same one) and one compiled evaluation rollout
(0.5 s at dt = 0.005 s, paper functions). The full-horizon test (slow) compiles its own.
"""

import dataclasses
import json
import math
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import assert_matches_central_difference, central_difference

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
from tuning.errors import CheckpointError
from tuning.loss import Terms
from tuning.train import make_optimizer
from uvms_jax.cli.job import SimJob
from uvms_jax.control import (
    PER_COORDINATE_FIELDS,
    SCALAR_FIELDS,
    Gains,
    gains_from_dict,
    paper_gains,
    validate_gains,
)
from uvms_jax.kinematics import paper_clik_gains
from uvms_jax.simulation import paper_scenario

N = 10
#: Every gain that acts in case 4 (kd1, kp1 are case 1's; rho4's delta_hat is unused).
CASE4_ALL = ("default", "exponents", "eps1", "clik")
#: The CLI options of the shared short configuration (must match `SHORT` below).
CLI_ARGS = [
    "--case",
    "4",
    "--steps",
    "4",
    "--batch",
    "2",
    "--train-duration",
    "0.5",
    "--train-dt",
    "0.01",
    "--train-window-start",
    "0.1",
    "--eval-batch",
    "2",
    "--eval-duration",
    "0.5",
    "--checkpoint-every",
    "2",
    "--tune",
    *CASE4_ALL,
    "--per-coordinate",
    "--no-cache",
    "--seed",
    "3",
]
SHORT = TuneConfig(
    case=4,
    steps=4,
    batch=2,
    train_duration=0.5,
    train_dt=0.01,
    train_window_start=0.1,
    eval_batch=2,
    eval_duration=0.5,
    checkpoint_every=2,
    tune=CASE4_ALL,
    seed=3,
    per_coordinate=True,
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
    _upd, state = opt.update(jax.tree_util.tree_map(jnp.ones_like, theta), state, theta)
    ref = unit_reference(2, N)
    path = tmp_path / "ck.npz"
    save_checkpoint(
        path,
        key="abc",
        step=3,
        theta=theta,
        best=theta,
        opt_state=state,
        rng=jax.random.PRNGKey(5),
        ref=ref,
        meta={"x": 1},
        options={"lr": 0.1},
    )
    with pytest.raises(CheckpointError, match=r"made with other options \(--lr 0.1 there, 0.2 now\)"):
        load_checkpoint(path, key="other", opt_state_template=opt.init(theta), ref_type=Terms, options={"lr": 0.2})
    assert load_checkpoint(tmp_path / "none.npz", key="abc", opt_state_template=opt.init(theta), ref_type=Terms) is None
    ck = load_checkpoint(path, key="abc", opt_state_template=opt.init(theta), ref_type=Terms)
    assert ck["step"] == 3 and ck["meta"]["x"] == 1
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
    (_loss, aux), _ = vg(theta0, g0, c0, sc, unit_reference(2, N))
    ref = aux["terms"]
    return {"cfg": cfg, "param": param, "lc": lc, "sc": sc, "g0": g0, "c0": c0, "vg": vg, "theta0": theta0, "ref": ref}


def _numpy_terms(cfg, scenarios, gains, clik, window, loop=None, actuator_params=None):
    """The loss terms of every scenario from the records of the public rollout (with `loop`
    and `actuator_params`, default the paper's loop), computed in NumPy from the definitions
    (module docstring of `tuning.loss`), not by `tuning.loss.rollout_terms`."""
    from uvms_jax.simulation import make_rollout

    f = make_rollout(cfg, loop=loop)
    extra = () if actuator_params is None else (actuator_params,)
    out = []
    for i in range(np.shape(scenarios.zeta0)[0]):
        sc = jax.tree_util.tree_map(lambda x, i=i: x[i], scenarios)
        res = f(sc, gains, clik, *extra)
        t, e, tau = (np.asarray(x) for x in (res.record.t, res.record.e_E, res.record.tau))
        m = (t > window[0] + 1e-9) & (t <= window[1] + 1e-9)
        ms = np.mean(e[m] ** 2, axis=0)
        pair = m[1:] & m[:-1]
        out.append(
            {
                "pos": np.sqrt(ms[:3].sum()),
                "ori": np.sqrt(ms[3:].sum()),
                "effort": np.sqrt(np.mean(tau[m] ** 2, axis=0)),
                "chatter": np.abs(np.diff(tau, axis=0))[pair].sum(0) / (window[1] - window[0]),
                "diverged": bool(res.diverged),
            }
        )
    return Terms(**{k: np.stack([o[k] for o in out]) for k in Terms._fields})


def _numpy_loss(terms, ref, lc):
    track = (terms.pos / ref.pos + lc.w_orientation * terms.ori / ref.ori) / (1 + lc.w_orientation)
    per = track + lc.w_effort * np.mean(terms.effort / ref.effort, -1) + lc.w_chatter * np.mean(terms.chatter / ref.chatter, -1)
    return float(np.mean(per + lc.w_diverged * terms.diverged))


def test_loss_is_normalised_and_moves(short_problem):
    """With normalisers computed independently (NumPy, from the public rollout's records at
    the Table 4 gains), the loss there is 1 + w_u + w_c and its gradient agrees with central
    differences; at other gains it moves, and equals the NumPy loss of those gains' records."""
    P = short_problem
    lc, cfg = P["lc"], P["cfg"]
    ref_np = _numpy_terms(cfg, P["sc"], P["g0"], P["c0"], lc.window)
    assert not ref_np.diverged.any()
    ref = Terms(*(jnp.asarray(x) for x in ref_np))
    (loss, aux), grads = P["vg"](P["theta0"], P["g0"], P["c0"], P["sc"], ref)
    assert float(loss) == pytest.approx(1.0 + lc.w_effort + lc.w_chatter, rel=1e-10)
    assert float(aux["diverged"]) == 0.0
    assert all(np.all(np.isfinite(np.asarray(v))) for v in grads.values())
    # the paper scenario starts with e1 = z1 = 0 exactly: the gradient is finite there, and
    # right (the smooth functions are smooth at 0): along a random direction of all gains it
    # agrees with central differences within their error estimate
    assert np.array_equal(np.asarray(P["sc"].zeta0[0]), np.asarray(P["sc"].zeta_r0[0]))
    rng = np.random.default_rng(6)
    d = {k: rng.standard_normal(np.shape(v)) for k, v in P["theta0"].items()}
    norm = math.sqrt(sum(float(np.sum(v**2)) for v in d.values()))
    d = {k: v / norm for k, v in d.items()}
    ad = sum(float(np.sum(np.asarray(grads[k]) * d[k])) for k in d)
    # (one direction: no spread to pool, so the rounding floor is 1000 ulps of the loss; a
    # rollout's rounding accumulates over its steps: many ulps)
    loss_at = lambda th: float(P["vg"](th, P["g0"], P["c0"], P["sc"], ref)[0][0])
    cd = central_difference(loss_at, P["theta0"], [d], 1e-4, f0=float(loss), noise_ulps=1000.0)
    assert_matches_central_difference(["d loss at Table 4"], [ad], cd, rel_bound_max=1e-4)
    # other gains: the loss moves, by as much as the NumPy loss of their records says
    rng = np.random.default_rng(5)
    theta = {k: v + 0.2 * rng.standard_normal(np.shape(v)) for k, v in P["theta0"].items()}
    (loss1, _), _ = P["vg"](theta, P["g0"], P["c0"], P["sc"], ref)
    gains, clik = P["param"].to_gains(theta, P["g0"], P["c0"])
    expected = _numpy_loss(_numpy_terms(cfg, P["sc"], gains, clik, lc.window), ref_np, lc)
    assert abs(float(loss1) - float(loss)) > 1e-2
    assert float(loss1) == pytest.approx(expected, rel=1e-10)
    # and a wrong normaliser gives another loss (the reference is not the point itself)
    (loss2, _), _ = P["vg"](P["theta0"], P["g0"], P["c0"], P["sc"], ref._replace(pos=2.0 * ref.pos))
    assert float(loss2) == pytest.approx(float(loss) - 0.5 / (1 + lc.w_orientation), rel=1e-10)


def test_gradient_matches_central_differences(short_problem):
    """d loss / d theta along a random direction inside each tuned gain (one gain matrix or
    scalar at a time) against central differences of the same loss (float64, smooth
    functions, 0.5 s): for every gain the derivative agrees with the Richardson value of the
    differences at the steps 1e-4 and 5e-5 within their error estimate
    (`conftest.central_difference`: the truncation from the two steps, the rounding measured
    from the spread of the loss values, pooled over the 17 directions), and that estimate is
    at most 1e-3 of the derivative, so the check is sharp (the smallest derivative, alpha4's,
    is hundreds of times below the others, so the loss's rounding over the step is a larger
    part of it). The README states this."""
    P = short_problem
    vg, theta0 = P["vg"], P["theta0"]
    args = (P["g0"], P["c0"], P["sc"], P["ref"])
    # a point away from Table 4 (so the check is not at a special point)
    rng = np.random.default_rng(0)
    theta = {k: v + 0.1 * rng.standard_normal(np.shape(v)) for k, v in theta0.items()}
    (loss, _), grads = vg(theta, *args)
    names, dirs, ad = list(P["param"].tuned), [], []
    for name in names:
        d = rng.standard_normal(np.shape(theta[name]))
        d /= np.linalg.norm(d) if np.ndim(d) else abs(d)
        dirs.append({k: d if k == name else np.zeros(np.shape(v)) for k, v in theta.items()})
        ad.append(float(np.sum(np.asarray(grads[name]) * d)))
    assert all(a != 0.0 for a in ad), dict(zip(names, ad))
    # the rounding level is pooled over the 17 directions (floor: 16 ulps of the loss)
    cd = central_difference(lambda th: float(vg(th, *args)[0][0]), theta, dirs, 1e-4, f0=float(loss), noise_ulps=16.0)
    assert_matches_central_difference(names, ad, cd, rel_bound_max=1e-3)


@pytest.mark.slow
def test_non_smooth_gradient_is_finite():
    """The paper's non-smooth functions (sign, sig, the sat of Eq. 27): the gradient of every
    gain that acts in case 4 is finite and not all zero, at the Table 4 gains on the paper
    scenario (exactly zero initial errors, where sig(x)^a and sign have their kinks) and at
    random valid gains on a sampled scenario. 1 s rather than the paper's 50 s: the exact
    zeros, where a NaN would come from, are at t = 0; a longer horizon adds run time.

    At the random gains the loss is piecewise smooth with no kink within the step, so the
    gradient is also checked against central differences there, along two random directions
    of all gains (steps 1e-5 and 5e-6, `conftest.central_difference`): the custom derivatives
    of sig, sign and sat are the derivatives of the pieces. A kink within the step would
    show as D(h) and D(h/2) far apart, a bound too large to pass."""
    cfg = train_sim_config(TuneConfig(case=4, train_duration=1.0, train_dt=0.01, train_window_start=0.2, train_mode="paper-sat"))
    assert (cfg.smooth, cfg.sat_mode, cfg.checkpoint, cfg.record_from_stage) == (False, "paper", True, True)
    tuned = resolve_tuned(CASE4_ALL, 4)
    param = Parameterisation(tuned, N)
    lc = LossConfig(window=(0.2, 1.0))
    g0, c0 = paper_gains(N), paper_clik_gains()
    # batches of one scenario each: the paper's, and one sampled around it
    base = paper_scenario()
    paper_sc = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], base)
    other = sample_scenarios(jax.random.PRNGKey(1), 1, base, load_distributions())
    th_paper = param.init(g0, c0)
    th_rand = param.init(_random_valid_gains(np.random.default_rng(3)), c0.replace(k_p=jnp.asarray([0.7, 1.3, 1.1])))
    ref = unit_reference(1, N)

    # one unbatched compiled gradient, called at both points (it compiles in less time than
    # a vmap over the points)
    f = jax.jit(jax.value_and_grad(lambda th, sc: batch_loss(th, g0, c0, sc, ref, cfg=cfg, param=param, lc=lc), has_aux=True))
    points = [f(th_paper, paper_sc), f(th_rand, other)]
    val = np.stack([np.asarray(v) for (v, _), _ in points])
    grads = {k: np.stack([np.asarray(gr[k]) for _, gr in points]) for k in points[0][1]}
    assert np.all(np.isfinite(np.asarray(val)))
    for name, g in grads.items():
        g = np.asarray(g)
        assert np.all(np.isfinite(g)), f"{name}: non-finite gradient {g}"
        assert np.any(g[1] != 0), f"{name}: zero gradient at random gains"
    # at the exactly tracking start the law's gains still act (the sampled scenario moves it)
    assert np.any(np.asarray(grads["k1"]) != 0)
    # a directional check at the random gains; two directions give little spread to pool, so
    # the rounding floor is 1000 ulps of the loss (a rollout's rounding accumulates over its
    # steps: many ulps)
    rng = np.random.default_rng(7)
    dirs = []
    for _ in range(2):
        r = {k: rng.standard_normal(np.shape(v)) for k, v in th_rand.items()}
        norm = math.sqrt(sum(float(np.sum(v**2)) for v in r.values()))
        dirs.append({k: v / norm for k, v in r.items()})
    (loss_rand, _), g_rand = points[1]
    ad = [sum(float(np.sum(np.asarray(g_rand[k]) * d[k])) for k in d) for d in dirs]
    cd = central_difference(lambda th: float(f(th, other)[0][0]), th_rand, dirs, 1e-5, f0=float(loss_rand), noise_ulps=1000.0)
    assert_matches_central_difference(["paper functions, random direction 1", "random direction 2"], ad, cd, rel_bound_max=1e-4)


# -------------------------------------------------------------------------------------
# A vehicle preset: its thrusters and joint motors in the loop (one shared compiled gradient)

PRESET = "bluerov2-alpha5"
#: The preset's short configuration; `PRESET_CLI` gives the same options to the command.
PRESET_SHORT = TuneConfig(
    case=4,
    steps=1,
    batch=2,
    train_duration=0.5,
    train_window_start=0.1,
    eval_batch=2,
    eval_duration=0.5,
    preset=PRESET,
)
PRESET_CLI = [
    "--preset",
    PRESET,
    "--case",
    "4",
    "--steps",
    "1",
    "--batch",
    "2",
    "--train-duration",
    "0.5",
    "--train-window-start",
    "0.1",
    "--eval-batch",
    "2",
    "--eval-duration",
    "0.5",
]


@pytest.fixture(scope="module")
def preset_problem():
    """The training problem of `PRESET_SHORT` as `tune_case` builds it: the preset's task,
    two scenarios sampled around it, its smooth thrusters (box_lsq allocation, soft limits,
    thrust lag) and joint motors, normalisers of the Table 4 gains."""
    from tuning.train import base_scenario, model_actuators, model_loop

    tc = PRESET_SHORT
    base = base_scenario(tc, jnp.float64)
    n = base.params.n_dof
    cfg = train_sim_config(tc)
    param, lc = tc.parameterisation(n), tc.loss_config()
    k_train, _ = jax.random.split(jax.random.PRNGKey(tc.seed))
    sc = sample_scenarios(k_train, tc.batch, base, load_distributions())
    act = model_actuators(tc, base.params, smooth=True, dtype=jnp.float64)
    assert act.thrusters.smooth and act.motors.smooth and act.thrusters.lag and act.thrusters.allocation == "box_lsq"
    g0, c0 = paper_gains(n), paper_clik_gains()
    vg = make_value_and_grad(cfg, param, lc, model_loop(tc, cfg))
    theta0 = param.init(g0, c0)
    (_loss, aux), _ = vg(theta0, g0, c0, sc, unit_reference(tc.batch, n), act)
    return {"param": param, "lc": lc, "sc": sc, "g0": g0, "c0": c0, "vg": vg, "theta0": theta0, "ref": aux["terms"], "act": act}


def test_preset_gradient_matches_central_differences(preset_problem):
    """The preset's training loss (smooth controller, thrusters and motors, 0.5 s): at
    gains away from Table 4, d loss / d theta along k1, along rho1 and along a random
    direction of all tuned gains agrees with central differences of the same loss (steps
    1e-4 and 5e-5, Richardson) within their error estimate, at most 1e-4 of the derivative
    (`conftest.central_difference`), so the gradient through the allocation, the soft
    limits and the thrust lag is right. The thrusters' limits and lag act in this loss:
    widening the limits or shortening the lag (the same compiled function, other actuator
    parameters) changes loss and gradient."""
    P = preset_problem
    vg, act = P["vg"], P["act"]
    args = (P["g0"], P["c0"], P["sc"], P["ref"])
    rng = np.random.default_rng(1)
    theta = {k: v + 0.1 * rng.standard_normal(np.shape(v)) for k, v in P["theta0"].items()}
    (loss, aux), grads = vg(theta, *args, act)
    assert float(aux["diverged"]) == 0.0 and math.isfinite(float(loss))
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads.values())
    dirs = {}
    for name in ("k1", "rho1"):
        dirs[name] = {k: np.zeros(np.shape(v)) + (k == name) for k, v in theta.items()}
    r = {k: rng.standard_normal(np.shape(v)) for k, v in theta.items()}
    norm = math.sqrt(sum(float(np.sum(v**2)) for v in r.values()))
    dirs["random"] = {k: v / norm for k, v in r.items()}
    ad = [sum(float(np.sum(np.asarray(grads[k]) * d[k])) for k in theta) for d in dirs.values()]
    assert all(a != 0.0 for a in ad), dict(zip(dirs, ad))
    # three directions give little spread to pool: a rounding floor of 1000 ulps of the loss
    # (a rollout's rounding accumulates over its steps: many ulps)
    cd = central_difference(lambda th: float(vg(th, *args, act)[0][0]), theta, list(dirs.values()), 1e-4, f0=float(loss), noise_ulps=1000.0)
    assert_matches_central_difference([f"preset {n}" for n in dirs], ad, cd, rel_bound_max=1e-4)
    thr = act.thrusters
    wide = act.replace(thrusters=thr.replace(thrust_min=100.0 * thr.thrust_min, thrust_max=100.0 * thr.thrust_max))
    fast = act.replace(thrusters=thr.replace(time_constant=0.01 * thr.time_constant))
    for other in (wide, fast):
        (loss2, _), grads2 = vg(theta, *args, other)
        assert abs(float(loss2) - float(loss)) > 1e-3 * abs(float(loss))
        assert not np.allclose(np.asarray(grads2["k1"]), np.asarray(grads["k1"]), rtol=1e-3)


@pytest.fixture(scope="module")
def preset_cli_run(tmp_path_factory, preset_problem):
    """``uvms-tune --preset`` (`PRESET_CLI`), after `preset_problem` (its training gradient
    is the one compiled there)."""
    out = tmp_path_factory.mktemp("tune_preset") / "out"
    assert tune_main(PRESET_CLI + ["--quiet", "--out", str(out)]) == 0
    return out


def test_preset_tuned_gains_run_in_uvms_sim(preset_cli_run, capsys):
    """The tuned gains file names the preset and its allocation and is accepted by
    uvms-sim's job loader with ``--preset`` (and without: the file names it); the held-out
    numbers are those of that job's closed loop (hard thruster and motor limits, computed
    here from the public rollout's records) on the held-out scenarios, before and after."""
    from tuning.evaluate import eval_config
    from tuning.train import base_scenario
    from uvms_jax import load_toml
    from uvms_jax.files import load_npz

    out = preset_cli_run
    d = load_toml(out / "tuned_gains.toml")
    assert d["model"] == {"preset": PRESET} and d["actuators"] == {"allocation": "box_lsq"}
    job = SimJob.from_args(preset=PRESET, config=out / "tuned_gains.toml", duration=PRESET_SHORT.eval_duration, dt=PRESET_SHORT.eval_dt)
    assert job.configs[4] == eval_config(4, PRESET_SHORT.eval_duration, PRESET_SHORT.eval_dt)
    assert job.preset == PRESET and job.cases == (4,) and not job.actuator_params.thrusters.smooth
    assert job.actuator_params.thrusters.allocation == "box_lsq" and not job.actuator_params.motors.smooth
    g = gains_from_dict(d["gains_case4"], N)
    for f in dataclasses.fields(Gains):
        np.testing.assert_array_equal(np.asarray(getattr(job.gains[4], f.name)), np.asarray(getattr(g, f.name)))
    assert not np.allclose(np.asarray(g.k1), np.asarray(paper_gains(N).k1))
    assert SimJob.from_args(config=out / "tuned_gains.toml", duration=1.0).preset == PRESET
    # outputs record the preset and the allocation
    doc = json.loads((out / "before_after.json").read_text())
    assert doc["preset"] == PRESET and doc["allocation"] == "box_lsq"
    s = doc["cases"]["case4"]
    assert s["options"]["preset"] == PRESET and s["options"]["allocation"] == "box_lsq"
    _, meta = load_npz(out / "case4" / "checkpoint.npz")
    assert meta["checkpoint"]["options"]["preset"] == PRESET and meta["checkpoint"]["options"]["allocation"] == "box_lsq"
    assert json.loads((out / "case4" / "history.json").read_text())["options"]["preset"] == PRESET
    # the held-out batch: the preset's task with the sweep distributions, the second key of the seed
    base = base_scenario(PRESET_SHORT, jnp.float64)
    for a, b in zip(jax.tree_util.tree_leaves(base), jax.tree_util.tree_leaves(job.scenario)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    _, k_eval = jax.random.split(jax.random.PRNGKey(PRESET_SHORT.seed))
    eval_sc = sample_scenarios(k_eval, PRESET_SHORT.eval_batch, base, load_distributions())
    cfg, w = job.configs[4], tuple(s["window"])
    ps = s["per_scenario"]
    for when, gains in (("before", paper_gains(N)), ("after", job.gains[4])):
        t = _numpy_terms(cfg, eval_sc, gains, job.clik, w, loop=job.loop(4), actuator_params=job.actuator_params)
        assert not t.diverged.any()
        np.testing.assert_allclose(ps[f"pos_{when}"], t.pos, rtol=1e-9)
        np.testing.assert_allclose(ps[f"ori_{when}"], t.ori, rtol=1e-9)
    # a rerun on another model or allocation is refused (its checkpoint was made with the preset's)
    for other, needle in (
        ([], "--preset 'bluerov2-alpha5' there, None now"),
        (["--allocation", "clip"], "--allocation 'box_lsq' there, 'clip' now"),
    ):
        argv = [a for a in PRESET_CLI if a not in ("--preset", PRESET)] if not other else PRESET_CLI + other
        capsys.readouterr()
        assert tune_main(argv + ["--quiet", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "made with other options" in err and needle in err, err


# -------------------------------------------------------------------------------------
# The command line: resume equals an uninterrupted run; outputs


class _Interrupt(Exception):
    pass


#: Results of an earlier run of case 2 in the output folders: they must survive a case-4 run.
EARLIER_TOML = "[gains_case2]\nk1 = 3.0\n"
EARLIER_CASE2 = {"n_scenarios": 2, "window": [0.1, 0.5]}


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    """Run a: uninterrupted, progress captured. Run b: interrupted after step 3 (checkpoint
    at step 2), then resumed, quiet."""
    import contextlib
    import io

    from tuning.checkpoint import read_checkpoint_meta

    root = tmp_path_factory.mktemp("tune")
    a, b = root / "a", root / "b"
    for d in (a, b):
        d.mkdir()
        (d / "tuned_gains.toml").write_text(EARLIER_TOML)
        (d / "before_after.json").write_text(json.dumps({"cases": {"case2": EARLIER_CASE2}}))
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        assert tune_main(CLI_ARGS + ["--out", str(a)]) == 0

    def stop(step, info):
        if step == 3:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        tune_main(CLI_ARGS + ["--quiet", "--out", str(b)], callback=stop)
    assert (b / "tuned_gains.toml").read_text() == EARLIER_TOML  # nothing written for case 4 yet
    assert read_checkpoint_meta(b / "case4" / "checkpoint.npz")["step"] == 2  # every 2 steps; step 3 was lost
    out_b, err_b = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out_b), contextlib.redirect_stderr(err_b):
        assert tune_main(CLI_ARGS + ["--quiet", "--out", str(b)]) == 0
    return a, b, {"a": (out.getvalue(), err.getvalue()), "b": (out_b.getvalue(), err_b.getvalue())}


def _cases_without_timing(path):
    cases = json.loads(path.read_text())["cases"]
    return {k: {kk: vv for kk, vv in v.items() if kk != "timing"} for k, v in cases.items()}


def test_resume_gives_the_uninterrupted_result(cli_runs):
    a, b, _ = cli_runs
    ha = json.loads((a / "case4" / "history.json").read_text())
    hb = json.loads((b / "case4" / "history.json").read_text())
    assert [h["step"] for h in ha["history"]] == list(range(SHORT.steps + 1))
    for x, y in zip(ha["history"], hb["history"]):
        for k in ("loss", "grad_norm", "pos", "ori", "effort", "chatter"):
            assert x[k] == pytest.approx(y[k], rel=1e-12, abs=0), k
    assert ha["best_step"] == hb["best_step"]
    assert (a / "tuned_gains.toml").read_text() == (b / "tuned_gains.toml").read_text()
    assert _cases_without_timing(a / "before_after.json") == _cases_without_timing(b / "before_after.json")
    # the loss went down on this short problem
    assert ha["history"][-1]["loss"] < ha["history"][0]["loss"]


def test_resume_of_a_checkpoint_of_other_shapes_is_named(cli_runs, tmp_path, capsys):
    """A real checkpoint of this configuration (the right key) whose stored parameters have
    another shape, or lack one, is named with the file and the remedy, status 2, before the
    gradient compiles (no traceback from the parameterisation)."""
    from uvms_jax.files import load_npz, save_npz

    a, _, _ = cli_runs
    arrays, meta = load_npz(a / "case4" / "checkpoint.npz")
    name = sorted(k for k in arrays if k.startswith("theta/") and np.ndim(arrays[k].data) == 0)[0]
    for kind, change in (("shape", lambda d: d | {name: np.zeros(3)}), ("missing", lambda d: {k: v for k, v in d.items() if k != name})):
        out = tmp_path / kind
        (out / "case4").mkdir(parents=True)
        data = change({k: v.data for k, v in arrays.items()})
        labels = {k: {"dims": [f"axis{i}" for i in range(np.ndim(v))], "units": "-"} for k, v in data.items()}
        save_npz(out / "case4" / "checkpoint.npz", data, labels, meta=meta)
        assert tune_main(CLI_ARGS + ["--quiet", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        want = f"its {name} has shape (3,), this run's ()" if kind == "shape" else "its theta holds"
        assert err.startswith(f"uvms-tune: error: {out / 'case4' / 'checkpoint.npz'}: {want}") and "delete it" in err, err
        assert "Traceback" not in err and len(err.splitlines()) == 1, err


def test_training_key_carries_the_package_version(monkeypatch):
    """A checkpoint of another package version is not resumed: the key changes with it."""
    import uvms_jax

    k0 = SHORT.training_key()
    monkeypatch.setattr(uvms_jax, "__version__", uvms_jax.__version__ + ".post1")
    assert SHORT.training_key() != k0


def test_earlier_cases_are_kept(cli_runs):
    """A case-4 run into a folder with case-2 results merges: [gains_case2] and the case-2
    row stay, [gains_case4] and the case-4 row are added."""
    from uvms_jax import load_toml

    for d in cli_runs[:2]:
        t = load_toml(d / "tuned_gains.toml")
        assert t["gains_case2"] == {"k1": 3.0} and "gains_case4" in t
        cases = json.loads((d / "before_after.json").read_text())["cases"]
        assert cases["case2"] == EARLIER_CASE2 and "case4" in cases
        rows = (d / "before_after.csv").read_text().splitlines()
        assert [r.split(",")[0] for r in rows[1:]] == ["case2", "case4"]


def test_progress_on_stderr_tables_on_stdout(cli_runs):
    out, err = cli_runs[2]["a"]
    assert "compiling case 4 training gradient ... " in err and "compiling case 4 held-out evaluation ... " in err
    assert "case 4 tuning" in err and "4/4" in err and "loss=" in err  # tqdm: the bar, its loss
    # its rate, either way round (tqdm writes s/step below one step per second, step/s above)
    assert re.search(r"\d(s/step|step/s)", err), err
    assert "compiling" not in out and "%|" not in out and "s/step" not in out and "[case 4]" not in out
    assert out.startswith("case 4: held-out batch") and "window (0.1, 0.5] s" in out and out.rstrip().endswith("tuned_gains.toml")
    out_b, err_b = cli_runs[2]["b"]
    assert err_b == "" and out_b.startswith("case 4: held-out batch")  # --quiet


def test_cli_outputs(cli_runs):
    a, _, _ = cli_runs
    for f in (
        "tuned_gains.toml",
        "loss_curve_case4.png",
        "before_after.json",
        "before_after.csv",
        "case4/history.json",
        "case4/checkpoint.npz",
    ):
        assert (a / f).is_file(), f
    assert not [p for p in a.rglob("*") if ".tmp" in p.name]
    # the gains file is accepted by uvms-sim's job loader and holds the tuned gains
    job = SimJob.from_args(cases=(4,), config=a / "tuned_gains.toml")
    from uvms_jax import load_toml

    d = load_toml(a / "tuned_gains.toml")
    g = gains_from_dict(d["gains_case4"], N)
    for f in dataclasses.fields(Gains):
        np.testing.assert_allclose(np.asarray(getattr(job.gains[4], f.name)), np.asarray(getattr(g, f.name)), rtol=1e-15)
    assert not np.allclose(np.asarray(g.k1), np.asarray(paper_gains(N).k1))
    np.testing.assert_allclose(np.asarray(job.clik.k_p), d["clik"]["k_p"])
    assert "model" not in d and "actuators" not in d and job.preset is None  # the paper's model, ideal inputs
    doc = json.loads((a / "before_after.json").read_text())
    assert doc["preset"] is None and doc["allocation"] is None
    assert doc["units"]["pos"] == "m" and doc["units"]["ori"] == "rad" and doc["units"]["window"] == "s"
    s = doc["cases"]["case4"]
    assert s["n_scenarios"] == 2 and s["window"] == [0.1, 0.5]
    for k in ("pos", "ori", "effort", "effort_abs", "chatter", "chatter_abs", "failures"):
        assert set(s[k]) == {"before", "after", "change", "unit"} and s[k]["unit"] == doc["units"][k]
    assert s["effort"]["before"] == 1.0
    import csv

    rows = list(csv.DictReader((a / "before_after.csv").read_text().splitlines()))
    r = rows[-1]
    assert r["case"] == "case4" and float(r["window_start [s]"]) == 0.1 and float(r["window_end [s]"]) == 0.5
    assert float(r["pos_before [m]"]) == pytest.approx(s["pos"]["before"], rel=1e-15)
    assert float(r["ori_after [rad]"]) == pytest.approx(s["ori"]["after"], rel=1e-15)
    assert all("[" in h for h in rows[0] if h not in ("case", "n_scenarios", "n_compared"))  # every column has its unit
    # the checkpoint is a labelled archive: every array has its dims and unit
    from uvms_jax.files import load_npz

    arrays, meta = load_npz(a / "case4" / "checkpoint.npz")
    assert meta["checkpoint"]["step"] == SHORT.steps and meta["checkpoint"]["options"]["lr"] == SHORT.lr
    assert arrays["ref/pos"].units == "m" and arrays["ref/effort"].dims == ("scenario", "coordinate")
    assert all(v.units for v in arrays.values())
    h = json.loads((a / "case4" / "history.json").read_text())
    assert h["window"] == [0.1, 0.5] and h["units"]["time_s"] == "s"
    # the library's one loader reads the tuning folder: every column named, with its unit
    import uvms_jax as uv

    res = uv.load_results(a)
    t = res.tables["before_after"]
    assert t.names["pos_before [m]"] == "pos_before" and t.units["pos_before [m]"] == "m"
    assert t.units["ori_after [rad]"] == "rad" and t.units["window_start [s]"] == "s"
    assert all(len(v) == len(rows) for v in t.columns.values())
    assert res.documents["before_after"]["units"] == doc["units"]


def test_other_options_are_refused_then_fresh_starts_over(cli_runs, capsys, tmp_path):
    """Into (a copy of) run a's folder: --lr 0.1 is refused (the checkpoint has 0.05) and
    nothing changes; with --fresh the run starts over with the new rate."""
    import shutil

    a = tmp_path / "a"
    shutil.copytree(cli_runs[0], a)
    snap = {p: p.read_bytes() for p in a.rglob("*") if p.is_file()}
    assert tune_main(CLI_ARGS + ["--quiet", "--lr", "0.1", "--out", str(a)]) == 2
    err = capsys.readouterr().err
    assert "made with other options (--lr 0.05 there, 0.1 now)" in err and "--fresh" in err
    assert {p: p.read_bytes() for p in a.rglob("*") if p.is_file()} == snap
    h0 = json.loads((a / "case4" / "history.json").read_text())["history"]
    assert tune_main(CLI_ARGS + ["--quiet", "--lr", "0.1", "--fresh", "--out", str(a)]) == 0
    h1 = json.loads((a / "case4" / "history.json").read_text())
    assert h1["options"]["lr"] == 0.1
    assert h1["history"][0]["loss"] == pytest.approx(h0[0]["loss"], rel=1e-12)  # same start ...
    assert h1["history"][1]["loss"] != pytest.approx(h0[1]["loss"], rel=1e-9)  # ... another path
    from uvms_jax import load_toml

    assert load_toml(a / "tuned_gains.toml")["gains_case2"] == {"k1": 3.0}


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


# -------------------------------------------------------------------------------------
# A controller of one's own through uvms-tune (--controller MODULE:FACTORY)

OWN_LAW = Path(__file__).parent / "data" / "own_law.py"


@pytest.mark.slow
def test_uvms_tune_tunes_a_controller_of_ones_own(tmp_path):
    """``uvms-tune --controller FILE:pd`` tunes the law's declared gains (kp per coordinate,
    zeta) in their declared domains, with the command's loss, checkpoints and held-out
    evaluation: the tuned gains are written as ``[gains_controller]`` beside the factory,
    they lie inside (0, inf) and (0, 2), the loss went down, and an extended run resumes
    from the checkpoint with the first steps' history unchanged."""
    from uvms_jax import load_toml

    out = tmp_path / "own"
    short = CLI_ARGS[2 : CLI_ARGS.index("--tune")] + ["--seed", "3"]  # the paper-law test's options, its law's names aside
    # (and with the compilation cache: the resumed run reuses the first run's programs)
    args = short + ["--controller", f"{OWN_LAW}:pd", "--quiet", "--no-plot", "--out", str(out)]
    assert tune_main(args) == 0
    t = load_toml(out / "tuned_gains.toml")
    assert t["controller"] == {"factory": f"{OWN_LAW}:pd"} and set(t["gains_controller"]) == {"kp", "zeta"}
    kp, zeta = np.asarray(t["gains_controller"]["kp"]), float(t["gains_controller"]["zeta"])
    assert kp.shape == (10,) and np.all(kp > 0) and 0 < zeta < 2
    h = json.loads((out / "controller" / "history.json").read_text())
    assert h["tuned"] == ["kp", "zeta"] and [r["step"] for r in h["history"]] == [0, 1, 2, 3, 4]
    assert h["history"][-1]["loss"] < h["history"][0]["loss"]
    assert (kp != 4.0).any() and zeta != 0.9  # the gains moved
    doc = json.loads((out / "before_after.json").read_text())["cases"]
    assert set(doc) == {"controller"} and doc["controller"]["n_scenarios"] == 2
    # more steps: resumed from the checkpoint at step 4, the first steps as they were
    assert tune_main([*args, "--steps", "5"]) == 0
    h2 = json.loads((out / "controller" / "history.json").read_text())
    assert [r["step"] for r in h2["history"]] == [0, 1, 2, 3, 4, 5]
    assert [r["loss"] for r in h2["history"][:4]] == [r["loss"] for r in h["history"][:4]]
