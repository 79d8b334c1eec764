"""Monte Carlo sweeps: sampling, divergence isolation, sharding, resume, CLI.

Short horizons (1 s at dt = 0.01 s) and XLA's fast-compile options keep this file quick;
the compiled rollouts are shared: sharded over the 4 forced CPU devices with chunks of 8
(two members per device: the module-scoped reference sweep and most tests), unsharded with
chunks of 2, and (slow) sharded with chunks of 4. The tests fail (never skip) without the
4 CPU devices of conftest.py.
"""

import csv
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sweeps
import uvms_jax as uv
from sweeps import (
    Sweep,
    SweepDistributions,
    load_distributions,
    run_sweep,
    sample_scenarios,
    validate_distributions,
)
from sweeps.cli import main as sweep_main
from sweeps.run import chunk_data, chunk_path, per_scenario_columns, summarize
from uvms_jax.simulation import loop_state_names, paper_scenario

DUR, DT = 1.0, 0.01
COMMON = {"cases": (4,), "duration": DUR, "dt": DT, "fast_compile": True}
N, CHUNK = 20, 8  # 3 chunks, the last padded with 4 extra scenarios; 2 members per device

pytestmark = pytest.mark.usefixtures("cpu_devices")


@pytest.fixture(scope="module")
def base():
    return paper_scenario()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted sharded sweep: N scenarios of case 4 in chunks of CHUNK (8)."""
    out = tmp_path_factory.mktemp("ref")
    res = run_sweep(out=out, n=N, chunk=CHUNK, seed=7, figures=False, progress=False, **COMMON)
    assert res["complete"] and len(res["computed"]) == 3
    return res


def _columns(res):
    return res["per_scenario"][4]


def _assert_same_columns(a, b, rtol=0.0):
    assert a.keys() == b.keys()
    for k in a:
        if a[k].dtype == object or a[k].dtype == bool or np.issubdtype(a[k].dtype, np.integer):
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        else:
            np.testing.assert_allclose(a[k], b[k], rtol=rtol, atol=0, equal_nan=True, err_msg=k)


# ------------------------------------------------------------------------------ sampling
def test_defaults_file_matches_dataclass():
    assert load_distributions() == SweepDistributions()


def test_sampling_is_per_index_and_plant_only(base):
    dist = load_distributions()
    key = jax.random.key(3)
    f, full = sweeps.sample_with_factors(key, np.arange(8), base, dist)
    part = sample_scenarios(key, None, base, dist, indices=jnp.arange(4, 8))
    for a, b in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(part)):
        assert a.shape[0] == 8
        np.testing.assert_array_equal(np.asarray(a)[4:], np.asarray(b))
    # the controller's nominal model is untouched; the plant varies within the bounds
    for a, b in zip(jax.tree_util.tree_leaves(full.params), jax.tree_util.tree_leaves(base.params)):
        np.testing.assert_array_equal(np.asarray(a), np.broadcast_to(np.asarray(b), np.shape(a)))
    speed = np.linalg.norm(np.asarray(full.plant_params.fluid_params.current), axis=-1)
    np.testing.assert_allclose(speed, np.asarray(f.current_speed), rtol=1e-12)
    assert np.all(np.asarray(full.plant_params.fluid_params.current)[:, 2] == 0)
    assert np.all((0.0 <= speed) & (speed <= 0.3))
    unc = np.asarray(full.plant_params.uncertainty.mass)
    assert np.all((0.7 <= unc) & (unc <= 1.3)) and np.ptp(unc) > 0
    am = np.asarray(full.plant_params.vehicle.added_mass) / np.asarray(base.plant_params.vehicle.added_mass)
    assert np.all((0.7 <= am) & (am <= 1.3)) and np.ptp(am, axis=1).min() > 0  # independent per term
    dr = np.asarray(full.plant_params.fluid_params.drag_coefficient) / float(base.plant_params.fluid_params.drag_coefficient)
    np.testing.assert_allclose(dr, np.asarray(f.drag_scale)[:, 12], rtol=1e-12)
    amp = np.asarray(full.disturbance.amplitude) / np.asarray(base.disturbance.amplitude)
    np.testing.assert_allclose(amp, np.asarray(f.amplitude_scale), rtol=1e-12)
    off = np.asarray(full.zeta0 - base.zeta0)
    assert np.all(np.abs(off) <= 0.05) and np.all(np.asarray(full.zeta_r0) == np.asarray(base.zeta_r0))
    assert len(set(np.asarray(full.noise_seed).tolist())) == 8
    init = sample_scenarios(key, None, base, dist.replace(zeta_r0="initial", noise_zeta=1e-3), indices=jnp.arange(4))
    np.testing.assert_array_equal(np.asarray(init.zeta_r0), np.asarray(init.zeta0))
    np.testing.assert_array_equal(np.asarray(init.zeta0), np.asarray(full.zeta0)[:4])
    assert np.all(np.asarray(init.noise_zeta) == 1e-3) and np.all(np.asarray(full.noise_zeta) == 0)
    other = sample_scenarios(jax.random.key(4), None, base, dist, indices=jnp.arange(4, 8))
    assert not np.allclose(np.asarray(other.zeta0), np.asarray(part.zeta0))


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"current_speed": (0.3, 0.1)}, r"distributions\.current_speed.*low must be <= high"),
        ({"current_speed": (-0.1, 0.1)}, r"distributions\.current_speed.*\[0, inf\)"),
        ({"uncertainty_mass": (0.0, 1.3)}, r"distributions\.uncertainty_mass.*\(0, inf\)"),
        ({"drag_scale": (-0.5, 1.5)}, r"distributions\.drag_scale.*positive"),
        ({"noise_zeta": -0.01}, r"distributions\.noise_zeta.*\[0, inf\)"),
        ({"zeta0_joint_offset": (0.0, math.inf)}, r"distributions\.zeta0_joint_offset.*finite"),
        ({"current_heading": (math.nan, 1.0)}, r"distributions\.current_heading.*finite"),
        ({"zeta_r0": "ik"}, r"distributions\.zeta_r0.*nominal"),
    ],
)
def test_invalid_distributions(override, match):
    with pytest.raises(ValueError, match=match):
        validate_distributions(SweepDistributions().replace(**override))


def test_gains_file(tmp_path):
    g = tmp_path / "gains.toml"
    g.write_text("[gains]\nrho5 = 4.0\n[gains_case4]\nk1 = 3.0\n")
    sw = Sweep.from_args(4, gains=g, **COMMON)
    assert float(sw.job.gains[4].rho5) == 4.0 and np.all(np.asarray(sw.job.gains[4].k1) == 3.0)
    assert sw.chunk_key(4) != Sweep.from_args(4, **COMMON).chunk_key(4)


# ------------------------------------------------------------------------------ rollouts
def test_diverging_member_does_not_poison_the_others(reference):
    """Member 2's plant mass is scaled by 0.05: the controller's inputs (built for the nominal
    mass) then destabilise it before the end of the 1 s run. The 7 others of the sharded batch of 8 (two per
    device, member 3 on the same device as member 2) are bitwise unchanged."""
    sw = Sweep.from_args(N, chunk=CHUNK, seed=7, **COMMON)
    cfg = sw.job.configs[4]
    fac, sc = sweeps.sample_with_factors(jax.random.key(sw.seed), np.arange(CHUNK), sw.job.scenario, sw.dist)
    pp = sc.plant_params
    bad = sc.replace(plant_params=pp.replace(uncertainty=pp.uncertainty.replace(mass=pp.uncertainty.mass.at[2].set(0.05))))
    run = lambda s: sweeps.batched_rollout(
        cfg, s, sw.job.gains[4], sw.job.clik, mesh=sw.mesh, window=sw.window, compiler_options=sw.compiler_options
    )
    m0, h0, a0 = run(sc)
    m1, h1, _ = run(bad)
    assert a0 == {}  # the paper's ideal inputs have no actuator metrics
    np.testing.assert_array_equal(np.asarray(h0.diverged), [False] * CHUNK)
    np.testing.assert_array_equal(np.asarray(h1.diverged), [k == 2 for k in range(CHUNK)])
    assert 0 < float(h1.fail_time[2]) <= DUR and int(h1.fail_index[2]) >= 0
    keep = np.array([k for k in range(CHUNK) if k != 2])
    for f in m0._fields:
        a, b = np.asarray(getattr(m0, f)), np.asarray(getattr(m1, f))
        np.testing.assert_array_equal(a[keep], b[keep], err_msg=f)
        assert np.all(np.isfinite(b[np.isfinite(a)])), f  # the frozen member stays finite
    # the unperturbed batch is the reference sweep's first chunk
    np.testing.assert_array_equal(np.asarray(m0.E_ee)[:, 0], _columns(reference)["E_x"][:CHUNK])
    # reporting: exactly that member fails, its metrics are NaN, the statistics skip it
    results = {4: chunk_data(np.arange(CHUNK), m1, h1, fac)}
    cols = per_scenario_columns(sw, results)[4]
    names = loop_state_names(sw.job.configs[4], sw.job.scenario, sw.job.gains[4])
    assert cols["fail_state"].tolist() == [names[int(h1.fail_index[2])] if k == 2 else "" for k in range(CHUNK)]
    assert np.isnan(cols["E_x"][2]) and np.all(np.isfinite(cols["E_x"][keep]))
    s = summarize(sw, {4: cols})["cases"]["case4"]
    assert s["n_failed"] == 1 and s["failure_rate"] == 1 / CHUNK
    assert s["metrics"]["E_x"]["median"] == pytest.approx(float(np.median(cols["E_x"][keep])))


def test_sharded_equals_unsharded(reference, tmp_path):
    """The reference shards chunks of 8 over 4 devices (two members per device); on one
    device with chunks of 2 the numbers are bitwise the same. On a CPU the Jacobian form
    runs member by member, so the chunk size does not round differently (vectorised, the
    rounding differences, amplified by the controllers' discontinuous sat/sign, reached
    about 1e-7 relative after 2 s)."""
    res = run_sweep(out=tmp_path, n=CHUNK, chunk=2, seed=7, mesh=None, figures=False, progress=False, **COMMON)
    assert res["summary"]["config"]["devices"] == 1 and reference["summary"]["config"]["devices"] == 4
    assert res["summary"]["config"]["batching"] == reference["summary"]["config"]["batching"] == "map"
    ref = {k: v[:CHUNK] for k, v in _columns(reference).items()}
    _assert_same_columns(_columns(res), ref, rtol=0.0)


def test_resume_recomputes_only_missing_chunks(reference, tmp_path):
    """An interrupted sweep (one chunk of three, and a temporary file left by a killed
    writer) resumes: only the missing chunks are computed, the finished one is not touched
    (same file time), the leftover temporary file is removed, and the result equals the
    uninterrupted sweep bitwise. A deleted chunk is recomputed alone; `force` recomputes all."""
    first = run_sweep(out=tmp_path, n=N, chunk=CHUNK, seed=7, stop_after=1, figures=False, progress=False, **COMMON)
    assert not first["complete"] and first["computed"] == [(4, 0)]
    assert sorted(p.name for p in (tmp_path / "chunks").iterdir()) == ["case4_chunk0000.npz"]
    stale = tmp_path / "chunks" / "case4_chunk0001.npz.tmp999999.npz"  # pid 999999: not running
    stale.write_bytes(b"partial")
    t0 = os.stat(chunk_path(tmp_path, 4, 0)).st_mtime_ns
    seen = []
    second = run_sweep(
        out=tmp_path,
        n=N,
        chunk=CHUNK,
        seed=7,
        figures=False,
        progress=False,
        on_chunk=lambda c, i, p, computed: seen.append((i, computed)),
        **COMMON,
    )
    assert second["complete"] and second["computed"] == [(4, 1), (4, 2)] and second["reused"] == [(4, 0)]
    assert seen == [(0, False), (1, True), (2, True)]
    assert not stale.exists() and os.stat(chunk_path(tmp_path, 4, 0)).st_mtime_ns == t0
    assert second["summary"]["cases"] == reference["summary"]["cases"]
    _assert_same_columns(_columns(second), _columns(reference))
    mtimes = {i: os.stat(chunk_path(tmp_path, 4, i)).st_mtime_ns for i in range(3)}
    chunk_path(tmp_path, 4, 1).unlink()
    third = run_sweep(out=tmp_path, n=N, chunk=CHUNK, seed=7, figures=False, progress=False, **COMMON)
    assert third["computed"] == [(4, 1)] and third["reused"] == [(4, 0), (4, 2)]
    assert all(os.stat(chunk_path(tmp_path, 4, i)).st_mtime_ns == mtimes[i] for i in (0, 2))
    _assert_same_columns(_columns(third), _columns(reference))
    fourth = run_sweep(out=tmp_path, n=N, chunk=CHUNK, seed=7, force=True, figures=False, progress=False, **COMMON)
    assert fourth["computed"] == [(4, 0), (4, 1), (4, 2)]
    assert all(os.stat(chunk_path(tmp_path, 4, i)).st_mtime_ns != mtimes[i] for i in (0, 2))
    _assert_same_columns(_columns(fourth), _columns(reference))


def test_same_seed_same_numbers(reference, tmp_path, base):
    """Same seed: the same numbers, recomputed from scratch (here for the first chunk); another
    seed: other scenarios. (Chunk size: see the sharded test, chunks of 2 vs 8, and the slow
    test below, chunks of 4 vs 8.)"""
    again = run_sweep(out=tmp_path, n=CHUNK, chunk=CHUNK, seed=7, figures=False, progress=False, **COMMON)
    _assert_same_columns(_columns(again), {k: v[:CHUNK] for k, v in _columns(reference).items()})
    f7, _ = sweeps.sample_with_factors(jax.random.key(7), np.arange(4), base, load_distributions())
    f8, _ = sweeps.sample_with_factors(jax.random.key(8), np.arange(4), base, load_distributions())
    assert not np.any(np.asarray(f7.current_speed) == np.asarray(f8.current_speed))
    np.testing.assert_array_equal(np.asarray(f7.current_speed), _columns(reference)["current_speed"][:4])


@pytest.mark.slow
def test_same_numbers_for_another_chunk_size(reference, tmp_path):
    """Chunks of 4 instead of 8 (another compiled batch shape): the same scenarios and,
    to rounding, the same metrics."""
    res = run_sweep(out=tmp_path, n=N, chunk=4, seed=7, figures=False, progress=False, **COMMON)
    a, b = _columns(res), _columns(reference)
    for k in ("current_speed", "unc_mass", "disturbance_severity", "noise_seed"):
        np.testing.assert_array_equal(a[k], b[k])
    _assert_same_columns(a, b, rtol=1e-7)


def test_cli_writes_all_outputs(reference, tmp_path, capsys):
    """The command writes every output with units in the headers and the window in every
    table; progress (with the compile time) goes to stderr, the table to stdout; a second
    run resumes without computing."""
    out = tmp_path / "cli"
    argv = [
        "--n",
        "12",
        "--chunk",
        "8",
        "--cases",
        "4",
        "--duration",
        "1",
        "--dt",
        "0.01",
        "--seed",
        "7",
        "--fast-compile",
        "--out",
        str(out),
    ]
    assert sweep_main(argv) == 0
    cap = capsys.readouterr()
    assert "2/2" in cap.err and "compiling case 4" in cap.err and "chunk" in cap.err
    assert "compiling" not in cap.out and "E_x [m] median" in cap.out
    for name in (
        "per_scenario.csv",
        "per_scenario.npz",
        "summary.csv",
        "summary.json",
        "sweep_ee_errors.png",
        "sweep_failure_rate.png",
        "sweep_error_cdf.png",
    ):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader((out / "per_scenario.csv").open()))
    assert len(rows) == 12
    assert {
        "E_x [m]",
        "E_psi [rad]",
        "E_tau1 [N]",
        "E_tau10 [N m]",
        "E_d10 [rad/s^2]",
        "t_settle_psi [s]",
        "TV_tau1 [N/s]",
        "diverged",
        "fail_time [s]",
        "fail_state",
        "current_speed [m/s]",
        "window_t0 [s]",
        "window_t1 [s]",
    } <= set(rows[0])
    assert {(r["window_t0 [s]"], r["window_t1 [s]"]) for r in rows} == {("0.2", "1.0")}
    # scenario i is the same whatever N and chunking: the first 12 equal the reference's
    np.testing.assert_array_equal([float(r["E_x [m]"]) for r in rows], _columns(reference)["E_x"][:12])
    srows = list(csv.DictReader((out / "summary.csv").open()))
    assert {(r["metric"], r["unit"]) for r in srows} >= {("E_x", "m"), ("E_tau4", "N m")}
    assert {r["window_t0 [s]"] for r in srows} == {"0.2"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["window"] == [0.2, 1.0]
    s = summary["cases"]["case4"]
    assert s["n"] == 12 and s["failure_rate"] == 0.0 and s["metrics"]["E_x"]["unit"] == "m"
    # the statistics are those of the per-scenario column (linear interpolation, as numpy's)
    ex = np.array([float(r["E_x [m]"]) for r in rows])
    np.testing.assert_allclose([s["metrics"]["E_x"][q] for q in ("p5", "median", "p95")], np.percentile(ex, [5, 50, 95]), rtol=1e-14)
    assert sweep_main([*argv, "--quiet", "--no-figures"]) == 0  # resumes: nothing recomputed, nothing on stderr
    cap = capsys.readouterr()
    assert "0 chunk(s) computed, 2 reused" in cap.out and cap.err == ""


def _boxes_as_drawn(ax):
    """Per box of a box plot: (median, q1, q3, lower whisker end, upper whisker end, fliers)."""
    lines = ax.get_lines()
    out = []
    for k, patch in enumerate(ax.patches):
        lo, hi, _, _, med, fl = lines[6 * k : 6 * k + 6]  # whiskers, caps, median, fliers per box
        y = patch.get_path().vertices[:, 1]
        out.append((med.get_ydata()[0], y.min(), y.max(), lo.get_ydata()[1], hi.get_ydata()[1], np.sort(fl.get_ydata())))
    return out


def _tukey(v):
    """Median, quartiles, whisker ends (the extreme data within 1.5 IQR of the box) and fliers."""
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    inside = v[(v >= q1 - 1.5 * (q3 - q1)) & (v <= q3 + 1.5 * (q3 - q1))]
    return med, q1, q3, inside.min(), inside.max(), np.sort(v[(v < inside.min()) | (v > inside.max())])


def test_sweep_figures_draw_the_members(reference):
    """The three sweep figures of the reference sweep's members, case 4 and a second case made
    from them with three members marked diverged (their metrics NaN, as a sweep writes them):
    the box plots are the quartiles, medians and whiskers of the members that did not
    diverge; the failure-rate curves are the failed fraction per equal-width bin of the
    current speed and of the disturbance severity; the CDFs step through the sorted error
    norms. The labels carry the names and units."""
    from sweeps.plots import fig_ee_errors, fig_error_cdf, fig_failure_rate

    c4 = {k: np.asarray(v) for k, v in _columns(reference).items()}
    c2 = {k: (v.copy() if v.dtype != object else v) for k, v in c4.items()}
    bad = np.array([1, 5, 6])
    c2["diverged"] = np.zeros(N, bool)
    c2["diverged"][bad] = True
    for k in ("E_x", "E_y", "E_z", "E_phi", "E_theta", "E_psi"):
        c2[k] = 2.0 * c2[k]
        c2[k][bad] = np.nan
    per = {4: c4, 2: c2}
    ok = {c: ~np.asarray(per[c]["diverged"], bool) for c in per}
    assert ok[4].all() and ok[2].sum() == N - 3

    fig = fig_ee_errors(per, window=(0.2, 1.0))
    assert "over (0.2, 1] s" in fig.get_suptitle() and f"{N} random scenarios" in fig.get_suptitle()
    for ax, (k, unit) in zip(fig.axes, [("x", "m"), ("y", "m"), ("z", "m"), ("phi", "rad"), ("theta", "rad"), ("psi", "rad")]):
        assert ax.get_ylabel() == f"RMS error E_{k} ({unit})" and ax.get_yscale() == "log"
        assert [tk.get_text() for tk in ax.get_xticklabels()] == ["case 4", "case 2"]
        for drawn, c in zip(_boxes_as_drawn(ax), (4, 2)):
            expect = _tukey(per[c][f"E_{k}"][ok[c]])
            np.testing.assert_allclose(drawn[:5], expect[:5], rtol=1e-13, err_msg=f"E_{k} case {c}")
            np.testing.assert_allclose(drawn[5], expect[5], rtol=1e-13)

    fig = fig_failure_rate(per)
    n_bins = 3  # N // 6 members per bin, at least 2 and at most 10 bins
    for ax, col in zip(fig.axes, ("current_speed", "disturbance_severity")):
        assert ax.get_ylabel() == "failure rate (%)" and col.replace("_", " ") in ax.get_title()
        assert ax.get_xlabel() == (
            "current speed (m/s)" if col == "current_speed" else "disturbance amplitude scale (mean over components, -)"
        )
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert labels == ["case 4 (0.0 % overall)", f"case 2 ({100 * 3 / N:.1f} % overall)"]
        for line, c in zip(ax.get_lines(), (4, 2)):
            x = np.asarray(per[c][col], float)
            edges = np.linspace(x.min(), x.max(), n_bins + 1)
            count = np.histogram(x, edges)[0]
            failed = np.histogram(x[~ok[c]], edges)[0]
            np.testing.assert_allclose(line.get_xdata(), 0.5 * (edges[1:] + edges[:-1]), rtol=1e-15)
            np.testing.assert_allclose(line.get_ydata(), 100 * failed / count, rtol=1e-15)

    fig = fig_error_cdf(per, window=(0.2, 1.0))
    for ax, keys, label in zip(
        fig.axes, (("x", "y", "z"), ("phi", "theta", "psi")), ("RMS position error norm (m)", "RMS orientation error norm (rad)")
    ):
        assert ax.get_xlabel() == label and ax.get_ylabel() == "fraction of scenarios (-)"
        for line, c in zip(ax.get_lines(), (4, 2)):
            v = np.sort(np.sqrt(sum(per[c][f"E_{k}"][ok[c]] ** 2 for k in keys)))
            np.testing.assert_allclose(line.get_xdata(), np.r_[v[0], v], rtol=1e-15)
            np.testing.assert_array_equal(line.get_ydata(), np.r_[0.0, np.arange(1, v.size + 1) / v.size])
            assert line.get_label() == f"case {c} (n = {v.size})"


def test_cli_diverged_members_exit_1(tmp_path, capsys):
    """Plants with 5 % of their mass (most diverge within 1 s): exit status 1, and stderr
    names each diverged member with the time and the state of its first failure, as
    per_scenario.csv does, and the same time and state as a single rollout of it."""
    dist = tmp_path / "light.toml"
    dist.write_text("[distributions]\nuncertainty_mass = [0.05, 0.05]\n")
    out = tmp_path / "div"
    argv = [
        "--n",
        "3",
        "--chunk",
        "8",
        "--cases",
        "4",
        "--duration",
        "1",
        "--dt",
        "0.01",
        "--fast-compile",
        "--no-figures",
        "--quiet",
        "--config",
        str(dist),
        "--out",
        str(out),
    ]
    assert sweep_main(argv) == 1
    err = capsys.readouterr().err
    rows = list(csv.DictReader((out / "per_scenario.csv").open()))
    bad = [r for r in rows if r["diverged"] == "1"]
    assert bad and f"case 4: {len(bad)} member(s) diverged" in err
    for r in rows:
        t = float(r["fail_time [s]"])
        listed = f"scenario {r['index']} at t = {t:.4g} s ({r['fail_state']})" in err
        if r["diverged"] == "1":
            assert 0 < t <= DUR and r["E_x [m]"] == "" and listed
        else:
            assert r["fail_state"] == "" and f"scenario {r['index']} at" not in err and 0 < float(r["E_x [m]"]) < math.inf
    # the reported time and state are those of a single rollout of that scenario
    k = int(bad[0]["index"])
    sw = Sweep.from_args(3, distributions=dist, **COMMON)
    _, sc = sweeps.sample_with_factors(jax.random.key(0), np.arange(k + 1), sw.job.scenario, sw.dist)
    one = jax.tree_util.tree_map(lambda x: x[k], sc)
    res = uv.make_rollout(sw.job.configs[4])(one, sw.job.gains[4], sw.job.clik)
    names = loop_state_names(sw.job.configs[4], sw.job.scenario, sw.job.gains[4])
    assert bool(res.diverged) and bad[0]["fail_state"] == names[int(res.fail_index)]
    assert float(bad[0]["fail_time [s]"]) == float(res.fail_time)
