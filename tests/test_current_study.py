"""The current-speed study of a vehicle preset: its file is checked by name before anything
compiles, its failure rule, and a short run whose rows equal the sweeps they summarise."""

import json

import numpy as np
import pytest

from sweeps import current_study as cs


def _write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


GOOD = '[study]\npreset = "bluerov2-alpha5"\nspeeds = [0.0, 0.4]\nallocations = ["clip"]\nn = 2\nduration = 0.5\n'


@pytest.mark.parametrize(
    "text, needle",
    [
        (
            GOOD.replace('"bluerov2-alpha5"', '"rov"'),
            "[study] preset = 'rov': allowed values are ['bluerov2-alpha5', 'bluerov2-alpha5-hinsdale']",
        ),
        (GOOD.replace("[0.0, 0.4]", "[0.0, -0.1]"), "[study] speeds = [0.0, -0.1]: expected distinct current speeds in [0, 5] m/s"),
        (GOOD.replace("[0.0, 0.4]", "[0.2, 0.2]"), "expected distinct current speeds"),
        (
            GOOD.replace('["clip"]', '["qp"]'),
            "[study] allocations = ['qp']: expected distinct names from ['clip', 'redistributed', 'box_lsq']",
        ),
        (GOOD.replace("n = 2", "n = 0"), "[study] n = 0: allowed range is [1, inf)"),
        (GOOD.replace("n = 2", "n = 2.5"), "[study] n = 2.5: expected int"),
        (GOOD.replace("duration = 0.5", "duration = -1.0"), "[study] duration = -1.0: allowed range is (0, inf)"),
        (GOOD + "speed = 1.0\n", "[study] unknown key(s) ['speed']"),
        (GOOD + 'gains = "missing.toml"\n', "[study] gains = 'missing.toml': no such file"),
        (GOOD + "[grid]\nrho1 = 1.0\n", "unknown table(s) ['grid']"),
        (GOOD + "[distributions]\ncurrent_speeds = [0.0, 1.0]\n", "[distributions] unknown key(s) ['current_speeds']"),
    ],
)
def test_bad_study_file_exit_2_before_compiling(tmp_path, capsys, monkeypatch, text, needle):
    import sweeps.run as run_mod

    monkeypatch.setattr(run_mod, "run_sweep", lambda *a, **k: (_ for _ in ()).throw(AssertionError("ran")))
    rc = cs.main(["--config", str(_write(tmp_path, text)), "--out", str(tmp_path / "o"), "--quiet", "--no-cache"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("current_study: error: "), err
    assert needle in err[0], err[0]


def test_failure_rule():
    cols = {
        "E_x": np.array([0.01, 0.2, np.nan, 0.01]),
        "E_y": np.array([0.01, 0.0, np.nan, 0.06]),
        "E_z": np.array([0.0, 0.0, np.nan, 0.0]),
        "diverged": np.array([False, False, True, False]),
    }
    np.testing.assert_array_equal(cs.failed_members(cols, 0.05), [False, True, True, True])
    np.testing.assert_array_equal(cs.failed_members(cols, 0.5), [False, False, True, False])


def test_short_study_rows_equal_its_sweeps_and_resume(tmp_path, monkeypatch):
    """Two speeds, one allocation, two scenarios each: each row is the failure count of its
    sweep folder's per-scenario table; the scenarios are the same at both speeds except for
    the current's speed (common random numbers); a second run computes nothing."""
    from sweeps import load_sweep

    cfg = _write(tmp_path, GOOD)
    out = tmp_path / "out"
    assert cs.main(["--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "current_study.json").read_text())
    rows = doc["rows"]
    assert [(r["allocation"], r["current_speed [m/s]"]) for r in rows] == [("clip", 0.0), ("clip", 0.4)]
    head = (out / "current_study.csv").read_text().splitlines()[0].split(",")
    assert "failure_rate [1]" in head and "current_speed [m/s]" in head
    per = []
    for r in rows:
        res = load_sweep(cs._folder(out, "clip", r["current_speed [m/s]"]))
        cols = {k: np.asarray(v.data if hasattr(v, "data") else v) for k, v in res.per_scenario[4].items()}
        per.append(cols)
        assert r["n_failed"] == int(cs.failed_members(cols, 0.05).sum()) and r["n"] == 2
        np.testing.assert_allclose(cols["current_speed"], r["current_speed [m/s]"], atol=1e-12)
    np.testing.assert_array_equal(per[0]["current_heading"], per[1]["current_heading"])
    np.testing.assert_array_equal(per[0]["unc_mass"], per[1]["unc_mass"])
    assert per[1]["thrusters.saturation_fraction.T1"].shape == (2,)
    assert (out / "failure_rate.png").stat().st_size > 10_000
    import sweeps.run as run_mod

    calls = []
    orig = run_mod.run_sweep
    monkeypatch.setattr(run_mod, "run_sweep", lambda *a, **k: calls.append(orig(*a, **k)) or calls[-1])
    assert cs.main(["--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    assert len(calls) == len(rows) and all(c["computed"] == [] for c in calls)


def test_figure_draws_the_rows(tmp_path, monkeypatch):
    """The study's figure, drawn from the committed study's rows: per allocation, the failure
    rate against the current speed (left) and the mean thruster and joint-motor saturation
    fractions (right, the motors dashed in the thrusters' colour); the labels name the
    quantities with their units and the failure rule's threshold."""
    from pathlib import Path

    import uvms_jax.plotting

    rows = json.loads((Path(__file__).resolve().parents[1] / "sweeps/studies/results/current/current_study.json").read_text())["rows"]
    drawn = []
    real = uvms_jax.plotting.save_figure

    def keep(fig, path, **kw):  # the lines as drawn, before save_figure clears the figure
        drawn.append(
            [
                [
                    (np.asarray(line.get_xdata()), np.asarray(line.get_ydata()), line.get_label(), line.get_color(), line.get_linestyle())
                    for line in ax.get_lines()
                ]
                for ax in fig.axes
            ]
        )
        drawn.append([(ax.get_xlabel(), ax.get_ylabel(), ax.get_title()) for ax in fig.axes])
        return real(fig, path, **kw)

    monkeypatch.setattr(uvms_jax.plotting, "save_figure", keep)
    path = cs.plot_study(rows, tmp_path / "f.png", 0.05)
    assert path.is_file()
    (left, right), labels = drawn
    names = {"clip": "clipped pseudo-inverse", "box_lsq": "box-constrained least squares"}
    assert [line[2] for line in left] == [names[a] for a in ("clip", "box_lsq")]
    for k, alloc in enumerate(("clip", "box_lsq")):
        rs = sorted((r for r in rows if r["allocation"] == alloc), key=lambda r: r["current_speed [m/s]"])
        v = [r["current_speed [m/s]"] for r in rs]
        assert v == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
        np.testing.assert_array_equal(left[k][0], v)
        np.testing.assert_array_equal(left[k][1], [r["n_failed"] / r["n"] for r in rs])
        thr, mot = right[2 * k], right[2 * k + 1]
        np.testing.assert_array_equal(thr[1], [r["mean thruster saturation fraction [1]"] for r in rs])
        np.testing.assert_array_equal(mot[1], [r["mean joint motor saturation fraction [1]"] for r in rs])
        assert (thr[2], mot[2]) == (f"thrusters, {alloc}", f"joint motors, {alloc}") and mot[3] == thr[3] and mot[4] == "--"
    assert (
        labels[0][:2] == ("current speed [m/s]", "failure rate [1]") and "RMS position error > 0.05 m (16 scenarios each)" in labels[0][2]
    )
    assert labels[1][:2] == ("current speed [m/s]", "mean saturation fraction [1]")
