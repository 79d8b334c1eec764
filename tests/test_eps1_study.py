"""The eps1 study (python -m sweeps.eps1_study): its TOML checks, the step rule, one tiny run
against a single rollout, resume and --force."""

import csv
import dataclasses
import math

import numpy as np
import pytest

from sweeps import eps1_study as es

# Case 4 over 1 s at 10 ms, as other tests of the suite compile it; |d_dot| = 1 makes the
# floor large enough that both eps1 values run at 10 ms.
TINY = """
[study]
cases = [4]
duration = 1.0
eps1 = [0.02, 0.001]
dt_max = 0.01
dt_choices = [0.01]
d_dot = 1.0
halving_check = false
match_factor = {factor}

[sat_modes]
paper = [4]
"""


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "line, field",
    [
        ("eps1 = [0.02, -0.001]", "eps1"),
        ("eps1 = [0.0]", "eps1"),
        ('eps1 = "0:0.02:3"', "eps1"),
        ("dt_choices = [0.0025, 0.003]", "dt_choices"),
        ("dt_max = 0.0007", "dt_max"),
        ("dt_choices = [0.05]\ndt_max = 0.05\neps1 = [1e-8]", "eps1"),  # no step small enough
        ("duration = 0.52", "duration"),
        ("safety = 1.5", "safety"),
        ("cases = [5]", "cases"),
        ("max_halvings = 0", "max_halvings"),
        ("colour = 1", "unknown key"),
    ],
)
def test_bad_study_refused_before_compiling(tmp_path, capsys, monkeypatch, line, field):
    def no_compile(*a, **k):
        raise AssertionError("compiled despite a bad input")

    monkeypatch.setattr("sweeps.batch.compile_batched_rollout", no_compile)
    cfg = _write(tmp_path, f"[study]\n{line}\n")
    out = tmp_path / "out"
    rc = es.main(["--config", str(cfg), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("eps1-study: error:"), err
    assert field in err[0], err
    assert not out.exists()  # refused before the output folder (or anything else) was made


def test_bad_sat_mode_and_missing_file(tmp_path, capsys):
    cfg = _write(tmp_path, "[sat_modes]\nsmooth = [4]\n")
    assert es.main(["--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[sat_modes] smooth" in err[0] and "paper" in err[0]
    cfg = _write(tmp_path, "[sat_modes]\ncontinuous = { cases = [4], eps1 = [0.03] }\n")
    assert es.main(["--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[sat_modes] continuous eps1 = 0.03" in err[0] and "[study] eps1" in err[0]
    assert not (tmp_path / "o").exists()
    assert es.main(["--config", str(tmp_path / "nope.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_step_rule_by_hand():
    # rho1 = 5, rho3 = 6, |d_dot| = 0.04 m/s^3 (Table 4, Section 4):
    # floor(1e-4) = 5 sqrt(1e-4 * 0.04 / 6) = 5 * 8.164966e-4 = 4.082483e-3 m/s^2;
    # h_max = 2 * 2.785 * 4.082483e-3 / 25 = 9.095772e-4 s -> 6.25e-4 s of the list;
    # floor(0.02) = 5 sqrt(0.02 * 0.04 / 6) = 5.773503e-2, h_max = 1.286336e-2 s -> dt_max.
    assert es.floor_estimate(1e-4, 5.0, 6.0, 0.04) == pytest.approx(4.082483e-3, rel=1e-6)
    assert es.resolving_step(4.082483e-3, 5.0) == pytest.approx(9.095772e-4, rel=1e-6)
    assert es.floor_estimate(0.02, 5.0, 6.0, 0.04) == pytest.approx(5.773503e-2, rel=1e-6)
    choices = [0.0025, 0.00125, 0.000625, 0.0003125]
    assert es.step_for(1e-4, 5.0, 6.0, 0.04, choices, 0.0025) == 0.000625
    assert es.step_for(0.02, 5.0, 6.0, 0.04, choices, 0.0025) == 0.0025
    # 1e-3: floor 1.290994e-2, h_max 2.876335e-3 s -> capped at dt_max; with safety 0.5: 1.438167e-3 -> 1.25e-3
    assert es.step_for(1e-3, 5.0, 6.0, 0.04, choices, 0.0025) == 0.0025
    assert es.step_for(1e-3, 5.0, 6.0, 0.04, choices, 0.0025, safety=0.5) == 0.00125
    assert es.resolving_step(1.290994e-2, 5.0, 0.5) == pytest.approx(1.438167e-3, rel=1e-6)


def test_default_study_plan():
    cfg = es.load_study()
    # eps1.toml: 7 values log-spaced from 1e-4 to Table 4's 0.02; the continuous sat at three
    # of them, case 4 only, without the halving check
    np.testing.assert_allclose(np.sort(cfg.eps1), 1e-4 * 200.0 ** (np.arange(7) / 6), rtol=1e-13)
    batches = es.plan(cfg)
    assert cfg.sat_modes == {"paper": [1, 2, 3, 4], "continuous": [4]}
    np.testing.assert_allclose(cfg.mode_eps1["continuous"], [0.02, math.sqrt(2) * 1e-3, 1e-4], rtol=1e-15)
    assert cfg.mode_halving == {"paper": True, "continuous": False}
    for mode, cases in cfg.sat_modes.items():
        for case in cases:
            got = sorted(e for b in batches if b["sat_mode"] == mode and b["case"] == case for e in b["eps1"])
            assert np.allclose(got, np.sort(cfg.mode_eps1[mode]))
    assert np.allclose(cfg.mode_eps1["paper"], cfg.eps1) and cfg.mode_halving["paper"]
    for b in batches:
        k = 0.05 / b["dt"]
        assert abs(k - round(k)) < 1e-9 and b["dt"] <= 0.0025
        assert all(es.step_for(e, 5.0, 6.0, 0.04, cfg.study["dt_choices"], 0.0025, cfg.study["safety"]) == b["dt"] for e in b["eps1"])


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("eps1")
    cfg = _write(d, TINY.format(factor=2.0))
    out = d / "out"
    rc = es.main(["--config", str(cfg), "--out", str(out), "--quiet"])
    return d, cfg, out, rc


def test_tiny_study_outputs_and_single_rollout(tiny_run):
    import uvms_jax as uv
    from uvms_jax.files import load_npz
    from uvms_jax.simulation import compiled_rollout, compute_metrics, metrics_window, paper_loop

    _, _, out, rc = tiny_run
    assert rc == 0
    for f in ("eps1_study.csv", "eps1_study.npz", "step_halving.csv", "match.csv", "match.md", "eps1_study.png"):
        assert (out / f).is_file(), f
    with open(out / "eps1_study.csv") as fh:
        rows = list(csv.DictReader(fh))
    head = list(rows[0])
    for col in (
        "eps1 [m/s or rad/s]",
        "dt [s]",
        "E_x [m]",
        "E_psi [rad]",
        "E_d1 [m/s^2]",
        "E_d4 [rad/s^2]",
        "E_d10 [rad/s^2]",
        "floor [m/s^2 or rad/s^2]",
    ):
        assert col in head, head
    assert [float(r["eps1 [m/s or rad/s]"]) for r in rows] == [0.02, 0.001]
    assert {r["dt [s]"] for r in rows} == {"0.01"}
    arrays, meta = load_npz(out / "eps1_study.npz")
    assert arrays["E_x"].units == "m" and arrays["E_d4"].units == "rad/s^2" and arrays["eps1"].units == "m/s or rad/s"
    assert meta["study"]["duration"] == 1.0
    # The point at eps1 = 1e-3 equals one rollout with that eps1 (the study's metrics, Eq. 54).
    cfg = uv.SimConfig(case=4, duration=1.0, dt=0.01)
    sc, g, c = uv.paper_scenario(), uv.paper_gains(10), uv.paper_clik_gains()
    g = g.replace(eps1=np.full(10, 0.001))
    res = compiled_rollout(dataclasses.replace(cfg, dynamics_method="jacobian"), paper_loop(cfg))(sc, g, c)
    m = compute_metrics(res.record, window=metrics_window(1.0))
    j = int(np.flatnonzero(arrays["eps1"].data == 0.001)[0])  # full precision from the NPZ
    ours = np.asarray([arrays[f"E_{k}"].data[j] for k in ("x", "y", "z", "phi", "theta", "psi")])
    np.testing.assert_allclose(ours, np.asarray(m.E_ee), rtol=1e-9, atol=0)
    e_d = np.asarray([arrays[f"E_d{i}"].data[j] for i in range(1, 11)])
    np.testing.assert_allclose(e_d, np.asarray(m.E_d), rtol=1e-9, atol=0)
    csv_e_x = float(rows[[float(r["eps1 [m/s or rad/s]"]) for r in rows].index(0.001)]["E_x [m]"])
    assert csv_e_x == pytest.approx(float(m.E_ee[0]), rel=1e-9)
    assert arrays["floor"].data[j] == pytest.approx(5 * math.sqrt(0.001 * 1.0 / 6), rel=1e-12)
    md = (out / "match.md").read_text()
    assert "| E_x |" in md and "E_d9" in md and "eps1 = 0.001:" in md


def test_rerun_resumes_and_force(tiny_run, monkeypatch, capsys):
    d, cfg, out, _ = tiny_run
    calls = []
    real = es._run_batch

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(es, "_run_batch", counting)
    before = (out / "points").iterdir().__next__().read_bytes()
    assert es.main(["--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    assert calls == []  # resumed: nothing recomputed
    assert "0 batch(es) computed, 1 reused" in capsys.readouterr().out
    assert (out / "points").iterdir().__next__().read_bytes() == before
    other = _write(d, TINY.format(factor=3.0), "other.toml")
    assert es.main(["--config", str(other), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0] and "other options" in err[0]
    assert calls == []
    assert es.main(["--config", str(other), "--out", str(out), "--quiet", "--force"]) == 0
    assert calls == [1]  # --force recomputes
    assert "1 batch(es) computed, 0 reused" in capsys.readouterr().out


def test_figure_draws_the_committed_study():
    """The study's figure, drawn from the committed results (``eps1_study.npz``): per case
    (columns) and group (rows: Table 5 position, Table 5 orientation, Table 7), the mean of the
    group's entries at each eps1 (finest step) per sat variant, the paper's mean as a
    horizontal line, and on the Table 7 row the band of our entries and the floor
    rho1 sqrt(eps1 |d_dot| / rho3) (rho1 = 5, rho3 = 6, Table 4); log-log axes with units."""
    from pathlib import Path

    from uvms_jax.files import load_npz
    from uvms_jax.simulation.paper_values import PAPER_TABLES

    arrays, _ = load_npz(Path(__file__).resolve().parents[1] / "sweeps/studies/results/eps1_study.npz")
    cols = {k: v.data for k, v in arrays.items()}
    rows = [{k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in cols.items()} for i in range(len(cols["case"]))]
    cfg = es.load_study()
    fig = es.figure(cfg, rows)
    axes = np.asarray(fig.axes).reshape(3, 4)
    groups = [
        ("table5", ["E_x", "E_y", "E_z"], "(m)"),
        ("table5", ["E_phi", "E_theta", "E_psi"], "(rad)"),
        ("table7", [f"E_d{i}" for i in range(1, 11)], "(m/s^2, rad/s^2)"),
    ]
    for j, case in enumerate((1, 2, 3, 4)):
        modes = [m for m in ("paper", "continuous") if case in cfg.sat_modes[m]]
        for i, (table, entries, unit) in enumerate(groups):
            ax = axes[i, j]
            assert ax.get_xscale() == ax.get_yscale() == "log" and ax.get_ylabel().endswith(unit)
            assert ax.get_xlabel() == "ESO boundary-layer width eps1 (m/s, rad/s)"
            lines = ax.get_lines()
            for line, mode in zip(lines, modes):
                pts = sorted((r for r in rows if r["case"] == case and r["sat_mode"] == mode and r["finest"]), key=lambda r: r["eps1"])
                assert len(pts) == len(cfg.mode_eps1[mode]) and line.get_label() == f"ours, sat {mode}"
                np.testing.assert_array_equal(line.get_xdata(), [r["eps1"] for r in pts])
                np.testing.assert_allclose(line.get_ydata(), [np.mean([r[e] for e in entries]) for r in pts], rtol=1e-15)
            paper = [v for e in entries if (v := PAPER_TABLES[table][f"case{case}"].get(e)) is not None]
            mean_line = lines[len(modes)]
            assert mean_line.get_label() == "paper (mean)"
            np.testing.assert_allclose(mean_line.get_ydata(), [np.mean(paper)] * 2, rtol=1e-15)
            if table == "table7":
                floor = lines[len(modes) + 1]
                eps = np.sort(cfg.eps1)
                np.testing.assert_allclose(floor.get_xdata(), eps, rtol=1e-15)
                np.testing.assert_allclose(floor.get_ydata(), 5.0 * np.sqrt(eps * 0.04 / 6.0), rtol=1e-14)
                pts = [r for r in rows if r["case"] == case and r["sat_mode"] == "paper" and r["finest"]]
                band = ax.collections[0].get_paths()[0].vertices[:, 1]  # the paper sat's band of entries
                lo, hi = min(min(r[e] for e in entries) for r in pts), max(max(r[e] for e in entries) for r in pts)
                np.testing.assert_allclose([band.min(), band.max()], [lo, hi], rtol=1e-15)
            else:
                assert len(lines) == len(modes) + 1
