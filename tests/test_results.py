"""The files of ``uvms-sim``: labelled arrays read back by `uvms_jax.load_results` with
names, units and shapes; tables.json against an independent computation; resuming, --force,
a failed write, the older unlabelled case files, --write-config and --precision float32."""

import contextlib
import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import uvms_jax as uv
from uvms_jax.files import load_npz
from uvms_jax.simulation.metrics import record_field

ARGS = ["--cases", "4", "--duration", "1", "--dt", "0.01", "--no-figures", "--no-cache"]
DOF = ("x", "y", "z", "psi", "q1", "q2", "q3", "q4", "q5", "q6")
LIN = ["m", "m", "m", "rad", "rad", "rad", "rad", "rad", "rad", "rad"]


def _main(argv):
    from uvms_jax.cli.sim import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "o"
    rc, stdout, stderr = _main([*ARGS, "--out", str(out)])
    assert rc == 0, stderr
    return out, stdout, stderr


class Forbidden(Exception):
    pass


@pytest.fixture
def no_rollout(monkeypatch):
    import uvms_jax.cli.job as job_mod

    def forbidden(*a, **k):
        raise Forbidden("the rollout was built")

    monkeypatch.setattr(job_mod, "make_rollout", forbidden)


def test_streams(run):
    _, stdout, stderr = run
    assert "compiling" not in stdout and "cases" not in stdout.split("Table 5")[0]
    assert stdout.strip().splitlines()[-1].startswith("wrote ")
    assert "Table 5: RMS end-effector errors over (0.2, 1] s" in stdout
    assert "compiling case 4 ..." in stderr and "1/1" in stderr


def test_paper_values_only_beside_the_papers_window(run):
    """The paper's values stand beside ours only for its model over its window, (10, 50] s:
    the 1 s run prints "-" in the paper's column, and a 50 s run's window gets them."""
    from uvms_jax.cli.job import paper_values
    from uvms_jax.simulation.paper_values import PAPER_TABLES

    _, stdout, _ = run
    row = next(line for line in stdout.splitlines() if line.strip().startswith("E_x "))
    assert row.split("|")[1].strip() == "-", row
    assert paper_values(None, uv.metrics_window(50.0), 10, (4,)) == (PAPER_TABLES, PAPER_TABLES)
    for preset, duration in ((None, 5.0), (None, 30.0), ("bluerov2-alpha5", 50.0)):
        shown, stored = paper_values(preset, uv.metrics_window(duration), 10, (4,))
        assert stored is None and shown["table5"]["case4"] == dict.fromkeys(PAPER_TABLES["table5"]["case4"])


def test_load_results_names_units_shapes(run):
    out, _, _ = run
    res = uv.load_results(out)
    case = res.arrays["timeseries_case4"]
    T = 21
    expect = {
        "t": (("t",), "s", (T,)),
        "x_d": (("t", "ee"), ["m", "m", "m", "rad", "rad", "rad"], (T, 6)),
        "x_E": (("t", "ee"), ["m", "m", "m", "rad", "rad", "rad"], (T, 6)),
        "e_E": (("t", "ee"), ["m", "m", "m", "rad", "rad", "rad"], (T, 6)),
        "clik_error": (("t", "ee"), ["m", "m", "m", "rad", "rad", "rad"], (T, 6)),
        "zeta": (("t", "dof"), LIN, (T, 10)),
        "zeta_r": (("t", "dof"), LIN, (T, 10)),
        "zeta_dot": (("t", "dof"), [u + "/s" for u in LIN], (T, 10)),
        "zeta_r_dot": (("t", "dof"), [u + "/s" for u in LIN], (T, 10)),
        "zeta_r_ddot": (("t", "dof"), [u + "/s^2" for u in LIN], (T, 10)),
        "tau_zeta": (("t", "dof"), ["N", "N", "N"] + ["N m"] * 7, (T, 10)),
        "tau": (("t", "dof"), ["N", "N", "N"] + ["N m"] * 7, (T, 10)),
        "d": (("t", "dof"), [u + "/s^2" for u in LIN], (T, 10)),
        "d_hat": (("t", "dof"), [u + "/s^2" for u in LIN], (T, 10)),
        "s": (("t", "dof"), [u + "/s" for u in LIN], (T, 10)),
        "z2": (("t", "dof"), [u + "/s" for u in LIN], (T, 10)),
        "delta_hat": (("t",), "m/s^2, rad/s^2", (T,)),
        "chi_hat": (("t", "dof2", "dof"), "mixed", (T, 20, 10)),
        "sigma_min": (("t",), "mixed", (T,)),
    }
    required = set(expect)
    # controller states and diagnostics a record may also carry in its sub-records
    expect.update(
        {
            "z_hat": (("t", "dof"), [u + "/s" for u in LIN], (T, 10)),
            "z_tilde": (("t", "dof"), [u + "/s" for u in LIN], (T, 10)),
            "u_r": (("t", "dof"), [u + "/s^2" for u in LIN], (T, 10)),
            **{k: (("t", "dof"), "mixed", (T, 10)) for k in ("int_sig_e1", "int_sig_z1", "int_sig_z2_a3", "int_sig_z2_b1", "int_sig_phi")},
        }
    )
    # every array of the file, flat or in the aux / controller sub-records, is labelled
    base = {k: k.rsplit(".", 1)[-1] for k in case}
    assert required <= set(base.values()), sorted(required - set(base.values()))
    assert set(base.values()) <= set(expect), sorted(set(base.values()) - set(expect))
    for key, name in base.items():
        dims, units, shape = expect[name]
        a = case[key]
        assert a.dims == dims, name
        assert a.units == units, name
        assert a.data.shape == shape, name
        assert a.data.dtype == np.float64 and np.all(np.isfinite(a.data)), name
        for ax, coords in zip(dims, a.coords):
            if ax == "dof":
                assert tuple(coords) == DOF
            elif ax == "ee":
                assert tuple(coords) == ("x", "y", "z", "phi", "theta", "psi")
            elif ax == "dof2":
                assert tuple(coords) == DOF + tuple(f"int_{d}" for d in DOF)
            else:
                assert coords is None
    np.testing.assert_allclose(case["t"].data, np.arange(T) * 0.05, atol=1e-12)
    # each case's archive is the one copy of its record: no combined archive repeats it
    assert not (out / "timeseries.npz").exists() and set(res.arrays) == {"timeseries_case4"}
    assert res.meta["timeseries_case4"]["health"]["diverged"] is False
    assert res.config["simulation"]["duration"] == 1.0 and res.config["simulation"]["cases"] == [4]
    assert res.documents["tables"]["window"] == [0.2, 1.0]
    assert res.unlabelled == []


def test_tables_json_against_numpy(run):
    out, _, _ = run
    doc = json.loads((out / "tables.json").read_text())
    arrays, _ = load_npz(out / "timeseries_case4.npz")
    flat = {k: v.data for k, v in arrays.items()}
    get = {name: record_field(flat, name) for name in ("t", "e_E", "tau", "d", "d_hat")}
    t = get["t"]
    m = (t > 0.2 + 1e-9) & (t <= 1.0 + 1e-9)
    assert m.sum() == 16
    rms = lambda x: np.sqrt(np.mean(x[m] ** 2, axis=0))
    for name, v in zip(("x", "y", "z", "phi", "theta", "psi"), rms(get["e_E"])):
        assert doc["table5"]["case4"][f"E_{name}"] == pytest.approx(v, rel=1e-12)
    for j, v in enumerate(rms(get["tau"])):
        assert doc["table6"]["case4"][f"E_tau{j + 1}"] == pytest.approx(v, rel=1e-12)
    for j, v in enumerate(rms(get["d"] - get["d_hat"])):
        assert doc["table7"]["case4"][f"E_d{j + 1}"] == pytest.approx(v, rel=1e-12)
    assert doc["window"] == [0.2, 1.0] and "(0.2, 1] s" in doc["window_rule"]
    assert doc["precision"] == "float64" and doc["dof_names"] == list(DOF)
    assert doc["diverged"] == {} and doc["paper"] is None  # not the paper's window, (10, 50] s
    assert doc["config"]["simulation"]["dt"] == 0.01 and len(doc["job_key"]) == 16
    assert "RMS over (0.2, 1] s" in (out / "tables.md").read_text()


def test_record_columns(run):
    out, _, _ = run
    arrays, _ = load_npz(out / "timeseries_case4.npz")
    flat = {k: v.data for k, v in arrays.items()}
    cols = uv.record_columns(flat, uv.paper_params())
    lengths = {v.shape for v in cols.values()}
    assert lengths == {(21,)}
    short = {k.rsplit(".", 1)[-1]: k for k in flat}
    z = flat[short["zeta"]]
    assert np.array_equal(cols[f"{short['zeta']}.x [m]"], z[:, 0])
    assert np.array_equal(cols[f"{short['zeta']}.q6 [rad]"], z[:, 9])
    assert np.array_equal(cols[f"{short['tau']}.q1 [N m]"], flat[short["tau"]][:, 4])
    assert np.array_equal(cols["t [s]"], flat["t"])
    assert np.array_equal(cols[f"{short['chi_hat']}.psi.q3 [mixed]"], flat[short["chi_hat"]][:, 3, 6])
    assert np.array_equal(cols[f"{short['chi_hat']}.int_x.y [mixed]"], flat[short["chi_hat"]][:, 10, 1])
    # one column per scalar entry
    assert len(cols) == sum(int(np.prod(v.shape[1:])) for v in flat.values())
    from uvms_jax.results import split_column

    assert split_column("zeta.x [m]") == ("zeta.x", "m") and split_column("E_x") == ("E_x", None)


def test_time_series_csv(run):
    """``timeseries_case4.csv``: every physical signal of the NPZ record as a labelled column
    (name.coordinate [unit]), read back exactly (17 significant digits round-trip a float64),
    and the controller's internal states left to the NPZ."""
    out, _, _ = run
    arrays, _ = load_npz(out / "timeseries_case4.npz")
    flat = {k: v.data for k, v in arrays.items()}
    cols = uv.record_columns(flat, uv.paper_params())
    table = uv.load_results(out).tables["timeseries_case4"]
    kept = [k for k in cols if k.split(" ")[0].split(".")[0] not in ("controller", "aux")]
    assert list(table.columns) == kept and len(kept) < len(cols)
    assert {"t [s]", "zeta.x [m]", "tau.q1 [N m]", "e_E.psi [rad]", "sigma_min [mixed]"} <= set(kept)
    for k in kept:
        np.testing.assert_array_equal(table.columns[k], cols[k], err_msg=k)
    assert table.units["zeta.x [m]"] == "m" and table.units["t [s]"] == "s"


def test_resume_reuses_and_force_recomputes(run, no_rollout):
    out, _, _ = run
    case = out / "timeseries_case4.npz"
    stamp = case.stat().st_mtime_ns
    rc, _stdout, stderr = _main([*ARGS, "--out", str(out)])
    assert rc == 0 and "reusing" in stderr and "compiling" not in stderr
    assert case.stat().st_mtime_ns == stamp
    with pytest.raises(Forbidden):
        _main([*ARGS, "--out", str(out), "--force"])
    assert case.stat().st_mtime_ns == stamp


def test_legacy_case_file_resumes(run, no_rollout, tmp_path):
    out, _, _ = run
    arrays, meta = load_npz(out / "timeseries_case4.npz")
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    np.savez(
        legacy / "timeseries_case4.npz",
        _key=np.asarray(meta["key"]),
        _health=np.asarray(json.dumps(meta["health"])),
        **{k.rsplit(".", 1)[-1]: v.data for k, v in arrays.items()},
    )
    rc, _, stderr = _main([*ARGS, "--out", str(legacy), "--quiet"])
    assert rc == 0, stderr
    a = json.loads((legacy / "tables.json").read_text())
    b = json.loads((out / "tables.json").read_text())
    assert a["table5"] == b["table5"] and a["table7"] == b["table7"]


def test_failed_write_names_result_and_leaves_nothing(run, no_rollout, monkeypatch):
    out, _, _ = run
    from uvms_jax import files

    before = (out / "tables.json").read_bytes()
    real = os.replace

    def full_disk(src, dst):
        if str(dst).endswith("tables.json"):
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(files.os, "replace", full_disk)
    rc, stdout, stderr = _main([*ARGS, "--out", str(out)])
    assert rc == 2 and stdout == ""
    line = stderr.strip().splitlines()[-1]
    assert line == f"uvms-sim: error: {out / 'tables.json'}: not written (No space left on device)"
    assert (out / "tables.json").read_bytes() == before
    assert not list(out.glob("*.tmp*"))


def test_write_config_round_trip(run, tmp_path):
    from uvms_jax.cli.job import SimJob

    full = tmp_path / "full.toml"
    rc, stdout, _ = _main(["--cases", "4", "--duration", "1", "--dt", "0.01", "--write-config", str(full), "--no-cache"])
    assert rc == 0 and stdout.strip() == f"wrote {full}"
    d = uv.load_toml(full)
    assert {
        "model",
        "vehicle",
        "arm",
        "fluid",
        "uncertainty",
        "gains",
        "clik",
        "trajectory",
        "disturbance",
        "initial",
        "simulation",
    } <= set(d)
    job = SimJob.from_args(config=full)
    out, _, _ = run
    # the written file reproduces the run's job exactly (same identity as its tables.json)
    assert job.job_key() == json.loads((out / "tables.json").read_text())["job_key"]


def test_precision_float32(run, tmp_path):
    out32 = tmp_path / "o32"
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    p = subprocess.run(
        [sys.executable, "-m", "uvms_jax.cli.sim", *ARGS, "--precision", "float32", "--quiet", "--out", str(out32)],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    assert p.stderr == ""
    arrays, _ = load_npz(out32 / "timeseries_case4.npz")
    assert all(a.data.dtype == np.float32 for a in arrays.values())
    d32 = json.loads((out32 / "tables.json").read_text())
    out, _, _ = run
    d64 = json.loads((out / "tables.json").read_text())
    assert d32["precision"] == "float32"
    for table in ("table5", "table6"):
        for k, v in d64[table]["case4"].items():
            assert d32[table]["case4"][k] == pytest.approx(v, rel=2e-3, abs=1e-6), (table, k)


def test_load_results_generic_csv_and_npz(tmp_path):
    # The layout of any command's folder: labelled archives, CSVs with "name [unit]" headers,
    # JSON documents.
    from uvms_jax.files import save_npz

    (tmp_path / "per_scenario.csv").write_text("member,case,E_x [m],E_psi [rad],note\n0,4,0.001,0.002,ok\n1,4,0.003,,late\n")
    save_npz(
        tmp_path / "metrics.npz",
        {"E_ee": np.ones((2, 6))},
        {
            "E_ee": {
                "dims": ["member", "ee"],
                "coords": [None, ["x", "y", "z", "phi", "theta", "psi"]],
                "units": ["m", "m", "m", "rad", "rad", "rad"],
            }
        },
        meta={"config": {"seed": 3}},
    )
    np.savez(tmp_path / "old.npz", a=np.zeros(2))
    (tmp_path / "sweep_config.json").write_text(json.dumps({"window": [0.2, 1.0]}))
    res = uv.load_results(tmp_path)
    tab = res.tables["per_scenario"]
    np.testing.assert_array_equal(tab.columns["E_x [m]"], [0.001, 0.003])
    assert np.isnan(tab.columns["E_psi [rad]"][1])
    assert tab.units["E_x [m]"] == "m" and tab.names["E_psi [rad]"] == "E_psi" and tab.units["member"] is None
    assert list(tab.columns["note"]) == ["ok", "late"]
    e = res.arrays["metrics"]["E_ee"]
    assert e.dims == ("member", "ee") and e.units[3] == "rad" and e.data.shape == (2, 6)
    assert res.config == {"seed": 3} and res.documents["sweep_config"]["window"] == [0.2, 1.0]
    assert res.unlabelled == ["old.npz"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="holds no labelled result"):
        uv.load_results(empty)
    with pytest.raises(ValueError, match="is not a folder"):
        uv.load_results(tmp_path / "per_scenario.csv")


def test_folder_of_an_earlier_version_resumes(run, no_rollout, tmp_path):
    # Files as the previous version wrote them: unlabelled case archive, tables.json without
    # a job key. Same options: reused, not refused; other options: refused.
    out, _, _ = run
    arrays, meta = load_npz(out / "timeseries_case4.npz")
    old = tmp_path / "old"
    old.mkdir()
    np.savez(
        old / "timeseries_case4.npz",
        _key=np.asarray(meta["key"]),
        _health=np.asarray(json.dumps(meta["health"])),
        **{k.rsplit(".", 1)[-1]: v.data for k, v in arrays.items()},
    )
    doc = json.loads((out / "tables.json").read_text())
    doc.pop("job_key")
    (old / "tables.json").write_text(json.dumps(doc))
    rc, _, stderr = _main([*ARGS, "--out", str(old), "--quiet"])
    assert rc == 0, stderr
    assert "job_key" in json.loads((old / "tables.json").read_text())
    doc["config"]["simulation"]["dt"] = 0.005
    (old / "tables.json").write_text(json.dumps(doc))
    rc, _, stderr = _main([*ARGS, "--out", str(old), "--quiet"])
    assert rc == 2 and "tables.json (other options)" in stderr


def _same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_cases_side_by_side_equal_their_rollouts_alone(run, tmp_path, cpu_devices, paper):
    """Two cases run overlapped (case 4 traced and compiled while case 1 runs, and run on
    the second device): every array of case 4's record equals that of the one-case job
    (`run`: case 4 alone, on the first device), and every array of both cases' records
    equals that of `uv.simulate` with the same configuration on `paper_scenario`,
    `paper_gains` and `paper_clik_gains` (the README's "bitwise those of `uv.simulate`"),
    bit for bit."""
    from uvms_jax.simulation.labels import flatten_record

    out = tmp_path / "two"
    rc, _, stderr = _main(["--cases", "1", "4", "--duration", "1", "--dt", "0.01", "--no-figures", "--quiet", "--out", str(out)])
    assert rc == 0, stderr
    alone, _ = load_npz(run[0] / "timeseries_case4.npz")
    second, _ = load_npz(out / "timeseries_case4.npz")
    assert set(second) == set(alone)
    for k, v in alone.items():
        assert _same_bits(second[k].data, v.data), k
    sc, g, clik = paper
    for case in (1, 4):
        job, _ = load_npz(out / f"timeseries_case{case}.npz")
        res = uv.simulate(uv.SimConfig(case=case, duration=1.0, dt=0.01), sc, g, clik)
        assert not bool(res.diverged)
        lib = flatten_record(res.record)
        assert set(job) == set(lib), sorted(set(job) ^ set(lib))
        for k, v in lib.items():
            assert _same_bits(job[k].data, v), (case, k)
    tables = json.loads((out / "tables.json").read_text())
    assert list(tables["table5"]) == ["case1", "case4"]
    assert tables["table5"]["case1"] != tables["table5"]["case4"]
    assert tables["table5"]["case4"] == json.loads((run[0] / "tables.json").read_text())["table5"]["case4"]


def test_to_xarray_of_a_run(run, tmp_path):
    """A `uvms-sim` folder as xarray Datasets: every labelled array a variable with its
    axis names, entry names and units; time a coordinate; an axis name reused with another
    length renamed, never silently broadcast."""
    xr = pytest.importorskip("xarray", reason='xarray is not installed (pip install -e ".[xarray]")')
    from uvms_jax.files import save_npz
    from uvms_jax.results import to_xarray

    out, _, _ = run
    res = uv.load_results(out)
    ds = to_xarray(res, "timeseries_case4")
    assert isinstance(ds, xr.Dataset) and ds.attrs["meta"] == res.meta["timeseries_case4"]
    z = res.arrays["timeseries_case4"]["zeta"]
    np.testing.assert_array_equal(ds["zeta"].values, z.data)
    assert ds["zeta"].dims == z.dims and list(ds.coords[z.dims[1]].values) == list(z.coords[1])
    assert ds["zeta"].attrs["units"] == list(z.units)
    if "t" in res.arrays["timeseries_case4"]:
        np.testing.assert_array_equal(ds.coords["t"].values, res.arrays["timeseries_case4"]["t"].data)
    assert set(to_xarray(out)) == set(res.arrays)  # a folder, every archive

    save_npz(
        tmp_path / "two.npz",
        {"a": np.zeros((3, 2)), "b": np.ones((4,))},
        {"a": {"dims": ["k", "j"], "coords": [None, ["p", "q"]], "units": "m"}, "b": {"dims": ["k"], "units": "s"}},
    )
    ds = to_xarray(tmp_path, "two")
    assert ds["a"].dims == ("k", "j") and ds["b"].dims == ("b.k",) and ds["b"].attrs["units"] == "s"
    assert list(ds.coords["j"].values) == ["p", "q"]
    with pytest.raises(KeyError, match="no archive 'nope'"):
        to_xarray(tmp_path, "nope")
