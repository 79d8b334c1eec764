"""Identification through the prescribed-motion rollout (`uvms_jax.identify`): the loss's
gradient against central differences and over masked gaps, recovery of known parameters from
data the package simulated (with noise like the logs'), and the command's bad inputs."""

import gzip
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uvms_jax.data import Trial, hinsdale_dir, load_trial
from uvms_jax.identify import LossConfig, make_replays, make_windows, parameter_specs, replay, residuals, window_loss
from uvms_jax.identify.cli import main
from uvms_jax.presets import preset_joint_map, preset_params

EPS = np.finfo(np.float64).eps
DT, T = 0.1, 5.0
# the parameters fitted in the recovery test: (group, entry)
FREE = [("net_buoyancy", 0), ("r_b", 0), ("r_b", 1), ("wet_weight", 1), ("mocap_align", 0), ("mocap_align", 1), ("linear_damping", 3)]
TRUE_SHIFT = np.array([2.0, 0.004, -0.003, 0.05, 0.01, -0.008, 0.3])  # truth - prior, in the FREE units
NOISE_ANGLE, NOISE_POS = np.radians(0.1), 0.0005  # rad, m: within the logs' 0.04-0.25 deg, 0.2-1 mm


@pytest.fixture(scope="module")
def setup():
    prior = preset_params("bluerov2-alpha5-hinsdale")
    specs = parameter_specs(prior)
    d = hinsdale_dir() / "trials"
    jm = preset_joint_map()
    real = [load_trial(d, n, dt=DT, joint_map=jm, duration=T) for n in ("_alt_001-1", "012-0")]
    return prior, specs, real


def theta_of(specs, x):
    """The prior with the FREE entries shifted by x (a JAX vector)."""
    th = {k: jnp.asarray(s.prior) for k, s in specs.items()}
    for i, (k, j) in enumerate(FREE):
        th[k] = th[k].at[j].add(x[i])
    return th


@pytest.fixture(scope="module")
def synthetic(setup):
    """Trials simulated with the true parameters from the real trials' first poses and rates
    under their logged joint motion, with white noise of NOISE_ANGLE and NOISE_POS on every
    sample but the first (a noisy start biases the fit: 0.1 deg of initial roll rings like a
    change of roll damping; the real fit meets it with many windows, here two would not)."""
    prior, specs, real = setup
    rep = make_replays(real)
    truth = theta_of(specs, jnp.asarray(TRUE_SHIFT))
    ang, pos = jax.jit(lambda th: replay(prior, th, rep, DT))(truth)
    rng = np.random.default_rng(7)
    out = []
    for i, tr in enumerate(real):
        n = len(tr.t)
        eta = np.concatenate([np.asarray(pos[i, :n]), np.asarray(ang[i, :n])], -1)
        noise = np.r_[[NOISE_POS] * 3, [NOISE_ANGLE] * 3] * rng.standard_normal(eta.shape)
        noise[0] = 0.0  # the shooting start is exact: the test isolates the parameters
        eta = eta + noise
        mask = np.ones(n, bool)
        out.append(Trial(tr.name, 0.0, tr.t, eta, tr.quat, mask, tr.t_half, tr.q, tr.q_dot, tr.q_ddot, tr.eta_dot0))
    return out


def test_gradient_matches_central_differences_and_is_finite_over_gaps(setup, synthetic):
    """d loss / d theta by reverse mode against central differences on two parameters, with
    the error of the differences estimated from steps h and h/2 (Richardson: |D(h) - D(h/2)|
    / 3 bounds the truncation of D(h/2)) plus their rounding 4 eps |L| / h. Then a 1 s gap with
    NaN in the measured poses, masked: the gradient is finite and equals the one with any
    finite values in the gap (masked samples do not enter)."""
    prior, specs, _ = setup
    win = make_windows(synthetic, T - DT)
    cfg = LossConfig(dt=DT)
    v0 = jnp.asarray(np.stack([t.eta_dot0 for t in synthetic]))
    vg = jax.jit(jax.value_and_grad(lambda x, w: window_loss(prior, theta_of(specs, x), v0, w, cfg, specs)))
    f = lambda x, w: vg(x, w)[0]
    g = lambda x, w: vg(x, w)[1]
    x0 = jnp.zeros(len(FREE))
    L, grad = vg(x0, win)
    L, grad = float(L), np.asarray(grad)
    for i, h in ((0, 0.2), (4, 2e-4)):
        e = np.zeros(len(FREE))
        e[i] = 1.0
        d = lambda h, e=e: (float(f(x0 + h * e, win)) - float(f(x0 - h * e, win))) / (2 * h)
        d1, d2 = d(h), d(h / 2)
        tol = abs(d1 - d2) + 8 * EPS * abs(L) / (h / 2)
        assert abs(grad[i] - d2) <= tol + 1e-9 * abs(d2), (i, grad[i], d2, tol)
        assert abs(grad[i]) > 10 * tol  # a non-trivial check

    gap = slice(20, 30)
    eta_nan = np.asarray(win.eta).copy()
    eta_nan[:, gap] = np.nan
    eta_fill = np.asarray(win.eta).copy()
    eta_fill[:, gap] = 123.0
    mask = np.asarray(win.mask).copy()
    mask[:, gap] = False
    g_nan = np.asarray(g(x0, win._replace(eta=jnp.asarray(eta_nan), mask=jnp.asarray(mask))))
    g_fill = np.asarray(g(x0, win._replace(eta=jnp.asarray(eta_fill), mask=jnp.asarray(mask))))
    assert np.all(np.isfinite(g_nan))
    np.testing.assert_array_equal(g_nan, g_fill)


def test_recovers_known_parameters(setup, synthetic):
    """Gauss-Newton on the noise-weighted residuals (sigma = the added noise, so J^T J is the
    Fisher information) from the prior recovers the true shifts within 4 Cramer-Rao standard
    deviations (sqrt of the diagonal of (J^T J)^-1), each below a tenth of its shift."""
    prior, specs, _ = setup
    win = make_windows(synthetic, T - DT)
    cfg = LossConfig(dt=DT, sigma_angle=NOISE_ANGLE, sigma_pos=NOISE_POS, w_yaw=1.0, w_pos=1.0)
    v0 = jnp.asarray(np.stack([t.eta_dot0 for t in synthetic]))
    nf = len(FREE)
    r_free = lambda y: residuals(prior, theta_of(specs, y), v0, win, cfg).ravel()
    both = jax.jit(lambda y: (r_free(y), jax.jacfwd(r_free)(y)))
    y = jnp.zeros(nf)
    for _ in range(7):  # converged to 1e-7 of a scale unit from the prior (quadratic from the 5th)
        r, J = (np.asarray(a) for a in both(y))
        y = y - np.linalg.lstsq(J, r, rcond=None)[0]
    J = np.asarray(both(y)[1])
    std = np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
    err = np.abs(np.asarray(y) - TRUE_SHIFT)
    assert np.all(err < 4 * std), (err, std)
    assert np.all(std < 0.1 * np.abs(TRUE_SHIFT)), std  # each shift is resolved by the data


def test_bad_inputs_exit_2_before_compiling(tmp_path, capsys):
    """Bad options, a folder in another format, a damaged log and an existing output each
    give one line naming the problem and exit status 2."""
    assert main(["--window", "0.1", "--out", str(tmp_path / "a")]) == 2
    assert "--window" in capsys.readouterr().err
    other = tmp_path / "other"
    other.mkdir()
    (other / "data.csv").write_text("a,b\n1,2\n")
    assert main(["--data", str(other), "--out", str(tmp_path / "b")]) == 2
    assert "Hinsdale format" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    src = hinsdale_dir() / "trials"
    for k in ("joint_states", "mocap", "imu"):
        (bad / f"traj_alt_001-0_{k}.csv.gz").write_bytes((src / f"traj_alt_001-0_{k}.csv.gz").read_bytes())
    (bad / "metadata__alt_001-0.yml").write_text("start_time: 3.7\n")
    (bad / "traj_alt_001-0_mocap.csv.gz").write_bytes(gzip.compress(b"time_secs,x_pose\n0.0,1.0\n"))
    assert main(["--data", str(bad), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("uvms-identify: error")]
    assert len(lines) == 1 and "missing column" in lines[0] and "traj_alt_001-0_mocap" in lines[0], err
    out = tmp_path / "d"
    out.mkdir()
    (out / "errors.json").write_text(json.dumps({"mine": 1}))
    assert main(["--evaluate", "prior", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert json.loads((out / "errors.json").read_text()) == {"mine": 1}


def test_evaluate_writes_labelled_errors_and_the_sources_error(tmp_path):
    """``--evaluate prior`` on a folder of one trial with the source's simulation beside it:
    errors.json carries the overall roll and pitch RMSE, errors.csv one row per trial and
    model, a figure per trial; the source's roll and pitch RMSE equal an independent
    computation from its CSV (NumPy interpolation onto the unmasked grid samples, 1e-9 deg)."""
    src = hinsdale_dir()
    data = tmp_path / "set" / "trials"
    ref = tmp_path / "set" / "reference_sim"
    data.mkdir(parents=True)
    ref.mkdir()
    n = "_alt_008-1"
    for k in ("joint_states", "mocap", "imu"):
        (data / f"traj{n}_{k}.csv.gz").write_bytes((src / "trials" / f"traj{n}_{k}.csv.gz").read_bytes())
    (data / f"metadata_{n}.yml").write_bytes((src / "trials" / f"metadata_{n}.yml").read_bytes())
    (ref / f"{n}.csv.gz").write_bytes((src / "reference_sim" / f"{n}.csv.gz").read_bytes())
    out = tmp_path / "out"
    assert main(["--evaluate", "prior", "--data", str(data), "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "errors.json").read_text())
    assert doc["trials"] == 1 and doc["roll_rmse_deg"] > 0 and doc["pitch_rmse_deg"] > 0
    rows = (out / "errors.csv").read_text().splitlines()
    assert rows[0].startswith("trial,trajectory,split,model,samples,roll_rmse_deg,pitch_rmse_deg") and len(rows) == 3
    assert (out / "figures" / f"{n}.png").stat().st_size > 10000

    from uvms_jax.data import read_log

    tr = load_trial(data, n, dt=0.1, joint_map=preset_joint_map())
    r = read_log(ref / f"{n}.csv.gz", ("time_secs", "qs1", "qs2"))
    tg = tr.t + tr.t0
    m = tr.mask & (tg >= r["time_secs"][0]) & (tg <= r["time_secs"][-1])
    roll = np.interp(tg, r["time_secs"], r["qs1"]) - tr.eta[:, 3]
    pitch = -np.interp(tg, r["time_secs"], r["qs2"]) - tr.eta[:, 4]
    got = doc["models"]["reference_sim"]["all"]
    assert abs(got["roll_rmse_deg"] - np.degrees(np.sqrt(np.mean(roll[m] ** 2)))) < 1e-9
    assert abs(got["pitch_rmse_deg"] - np.degrees(np.sqrt(np.mean(pitch[m] ** 2)))) < 1e-9


def _two_trials(tmp_path):
    """A data folder of two arm trials of the shipped subset (two trajectories: one to fit, one held out)."""
    src = hinsdale_dir() / "trials"
    data = tmp_path / "data" / "trials"
    data.mkdir(parents=True)
    for n in ("_alt_008-0", "_alt_009-0"):
        for k in ("joint_states", "mocap", "imu"):
            (data / f"traj{n}_{k}.csv.gz").write_bytes((src / f"traj{n}_{k}.csv.gz").read_bytes())
        (data / f"metadata_{n}.yml").write_bytes((src / f"metadata_{n}.yml").read_bytes())
    return data


@pytest.mark.slow
def test_interrupted_fit_resumes_to_the_uninterrupted_result(tmp_path, capsys):
    """A fit stopped after its checkpoint at iteration 2 (its outputs gone, as when killed
    before writing them) and started again with 4 iterations resumes at 2 and ends with the
    parameters and the loss history of an uninterrupted 4-iteration fit, bitwise (the same
    compiled step applied to the same state)."""
    data = _two_trials(tmp_path)
    opts = [
        "--data",
        str(data),
        "--window",
        "2",
        "--dt",
        "0.2",
        "--held-out",
        "_alt_009",
        "--checkpoint-every",
        "2",
        "--no-figures",
        "--quiet",
    ]
    whole, part = tmp_path / "whole", tmp_path / "part"
    assert main([*opts, "--iterations", "4", "--out", str(whole)]) == 0
    assert main([*opts, "--iterations", "2", "--out", str(part)]) == 0
    assert int(np.load(part / "checkpoint.npz")["iteration"]) == 2
    for f in part.iterdir():  # killed after the checkpoint: only it is left
        if f.name != "checkpoint.npz":
            f.unlink() if f.is_file() else None
    assert main([*opts, "--iterations", "4", "--out", str(part)]) == 0
    a, b = json.loads((whole / "params.json").read_text()), json.loads((part / "params.json").read_text())
    assert a == b
    ha, hb = np.load(whole / "checkpoint.npz")["history"], np.load(part / "checkpoint.npz")["history"]
    assert ha.shape == (4, 2) and np.array_equal(ha, hb)
    # A damaged checkpoint is named, with the remedy, before anything compiles.
    for f in part.iterdir():
        if f.name != "checkpoint.npz" and f.is_file():
            f.unlink()
    ck = part / "checkpoint.npz"
    ck.write_bytes(ck.read_bytes()[:200])
    capsys.readouterr()
    assert main([*opts, "--iterations", "4", "--out", str(part)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"uvms-identify: error: {ck}: damaged") and err.endswith("delete it (the fit starts over) or use --force"), err


def test_checkpoint_key_carries_the_options_and_the_package_version(monkeypatch):
    """A checkpoint of other options, or of another package version, starts the fit over."""
    from types import SimpleNamespace

    import uvms_jax
    from uvms_jax.identify.cli import _options_key

    a = SimpleNamespace(window=4.0, dt=0.1, lr=0.01, held_out=None, exclude=[])
    train = [SimpleNamespace(name="trial_001")]
    k0 = _options_key(a, train)
    assert _options_key(SimpleNamespace(**{**vars(a), "lr": 0.02}), train) != k0
    monkeypatch.setattr(uvms_jax, "__version__", uvms_jax.__version__ + ".post1")
    assert _options_key(a, train) != k0
