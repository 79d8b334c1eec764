"""Bad inputs to the library and to ``uvms-sim``: each a one-line error naming the field and
its allowed range, exit status 2, before anything is compiled; nothing earlier replaced."""

import dataclasses
import hashlib
import json
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_usage_error
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import uvms_jax as uv
from uvms_jax._config import params_from_dict
from uvms_jax._params import (
    check_field_types,
    check_state,
    paper_params,
    tree_replace,
    validate_params,
)
from uvms_jax.cli.job import check_config_types
from uvms_jax.control import gains_from_dict, paper_gains, validate_gains
from uvms_jax.simulation import SimConfig
from uvms_jax.simulation.metrics import (
    EE_NAMES,
    check_window,
    compute_metrics,
    metrics_window,
    rms_window,
    safe_sqrt,
)


def flat_record(T=101, dt=0.05, n=10, seed=0, scale=1.0):
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    return {
        "t": t,
        "e_E": scale * rng.normal(size=(T, 6)),
        "tau": rng.normal(size=(T, n)),
        "d": rng.normal(size=(T, n)),
        "aux.d_hat": rng.normal(size=(T, n)),
    }


# ---------------------------------------------------------------- the metrics window


@pytest.mark.parametrize(
    "duration, expected",
    [(50.0, (10.0, 50.0)), (60.0, (10.0, 50.0)), (20.0, (10.0, 20.0)), (10.0, (2.0, 10.0)), (1.0, (0.2, 1.0))],
)
def test_window_rule(duration, expected):
    assert metrics_window(duration) == pytest.approx(expected, abs=1e-15)


def test_window_rule_matches_numpy_rms():
    # A 5 s record at 0.05 s: window (1, 5], samples 21..100 (80 of them).
    r = flat_record()
    m = compute_metrics(r)
    idx = np.arange(21, 101)
    np.testing.assert_allclose(m.E_ee, np.sqrt((r["e_E"][idx] ** 2).mean(0)), rtol=1e-12)
    np.testing.assert_allclose(m.E_d, np.sqrt(((r["d"] - r["aux.d_hat"])[idx] ** 2).mean(0)), rtol=1e-12)


def test_record_with_aux_subrecord_gives_same_metrics():
    from typing import NamedTuple

    class Aux(NamedTuple):
        d_hat: np.ndarray

    class Rec(NamedTuple):
        t: np.ndarray
        e_E: np.ndarray
        tau: np.ndarray
        d: np.ndarray
        aux: Aux

    r = flat_record()
    rec = Rec(r["t"], r["e_E"], r["tau"], r["d"], Aux(r["aux.d_hat"]))
    for a, b in zip(compute_metrics(rec), compute_metrics(r)):
        np.testing.assert_array_equal(a, b)


def test_flatten_record_paths():
    from typing import NamedTuple

    from uvms_jax.simulation.labels import flatten_record

    class Eso(NamedTuple):
        z_hat: np.ndarray
        d_hat: np.ndarray

    class Ctrl(NamedTuple):
        eso: Eso
        chi_hat: np.ndarray

    class Rec(NamedTuple):
        t: np.ndarray
        controller: Ctrl
        actuator: tuple

    r = Rec(np.zeros(3), Ctrl(Eso(np.ones((3, 2)), 2 * np.ones((3, 2))), np.zeros((3, 4, 2))), ())
    flat = flatten_record(r)
    assert list(flat) == ["t", "controller.eso.z_hat", "controller.eso.d_hat", "controller.chi_hat"]
    assert flat["controller.eso.d_hat"][0, 0] == 2.0


def test_legacy_d_hat_key_gives_same_metrics():
    r = flat_record()
    legacy = dict(r)
    legacy["d_hat"] = legacy.pop("aux.d_hat")
    np.testing.assert_array_equal(compute_metrics(r).E_d, compute_metrics(legacy).E_d)


@pytest.mark.parametrize(
    "window, match",
    [
        ((4.0, 2.0), r"window.*t0 < t1"),
        ((10.0, 50.0), r"window = \(10, 50\]: outside the record; allowed range is 0 <= t0 < t1 <= 5"),
        ((-1.0, 2.0), r"window.*outside the record"),
        ((1.0, 1.01), r"window.*holds no sample"),
        ((float("nan"), 2.0), r"window.*finite"),
    ],
)
def test_bad_window_raises(window, match):
    with pytest.raises(ValueError, match=match):
        compute_metrics(flat_record(), window=window)


def test_bad_window_rule_arguments():
    with pytest.raises(ValueError, match=r"window.*duration = 5"):
        metrics_window(5.0, start=6.0)
    with pytest.raises(ValueError, match=r"duration"):
        metrics_window(0.0)
    with pytest.raises(ValueError, match=r"duration"):
        metrics_window(True)


def test_traced_record_needs_window_and_checks_order():
    r = {k: jnp.asarray(v) for k, v in flat_record().items()}
    with pytest.raises(ValueError, match="window: required"):
        jax.jit(lambda rr: compute_metrics(rr).E_ee)(r)
    with pytest.raises(ValueError, match="window"):
        jax.jit(lambda rr: compute_metrics(rr, window=(3.0, 1.0)).E_ee)(r)
    out = jax.jit(lambda rr: compute_metrics(rr, window=(1.0, 5.0)).E_ee)(r)
    np.testing.assert_allclose(out, compute_metrics(flat_record()).E_ee, rtol=1e-12)
    assert check_window(r["t"], (1.0, 5.0)) == (1.0, 5.0)


def test_metrics_gradient_finite_at_exact_zero():
    base = flat_record()

    def e_ee(a):
        r = dict(base, e_E=a * jnp.asarray(base["e_E"]))
        return jnp.sum(compute_metrics(r, window=(1.0, 5.0)).E_ee)

    g0 = jax.grad(e_ee)(0.0)
    assert math.isfinite(float(g0)) and float(g0) == 0.0
    # away from zero the gradient is the exact derivative of a * RMS
    g1 = float(jax.grad(e_ee)(0.5))
    assert g1 == pytest.approx(float(e_ee(1.0)), rel=1e-12)
    assert float(jax.grad(lambda x: safe_sqrt(x))(0.0)) == 0.0
    assert float(jax.grad(lambda x: safe_sqrt(x))(4.0)) == pytest.approx(0.25)


def test_rms_window_is_eq54():
    rng = np.random.default_rng(1)
    t = np.arange(1001) * 0.05
    x = rng.normal(size=(1001, 6))
    m = (t > 10 + 1e-9) & (t <= 50 + 1e-9)
    assert m.sum() == 800
    np.testing.assert_allclose(rms_window(jnp.asarray(t), jnp.asarray(x)), np.sqrt((x[m] ** 2).mean(0)), rtol=1e-12)
    assert len(EE_NAMES) == 6


# ---------------------------------------------------------------- library: types and shapes


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"duration": True}, r"config\.duration = True: expected a number, got bool"),
        ({"smooth": "yes"}, r"config\.smooth = 'yes': expected true or false"),
        ({"case": 4.0}, r"config\.case = 4\.0: expected an integer"),
        ({"clik_method": 1}, r"config\.clik_method = 1: expected a string"),
        ({"checkpoint": 1}, r"config\.checkpoint = 1: expected true or false"),
    ],
)
def test_simconfig_types(kw, match):
    with pytest.raises(ValueError, match=match):
        check_config_types(SimConfig(**kw))


def test_simconfig_good_types_pass():
    cfg = SimConfig(duration=2, dt=0.01, smooth=True)
    assert check_field_types(cfg, "config") is cfg


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"fluid": "no"}, r"fluid = 'no': expected true or false"),
        ({"n_quad": 2.7}, r"n_quad = 2\.7: expected an integer in \[1, 32\]"),
        ({"n_quad": True}, r"n_quad = True: expected an integer"),
        ({"vehicle_dofs": "xyz"}, r"vehicle_dofs = 'xyz'"),
        ({"dtype": jnp.int32}, r"dtype = int32: not a floating dtype"),
    ],
)
def test_paper_params_types(kw, match):
    with pytest.raises(ValueError, match=match):
        paper_params(**kw)


@pytest.mark.parametrize(
    "d, match",
    [
        ({"model": {"fluid": "no"}}, r"\[model\] fluid = 'no': expected true or false"),
        ({"model": {"n_quad": 2.7}}, r"\[model\] n_quad = 2\.7: expected an integer in \[1, 32\]"),
        ({"model": {"vehicle_dofs": "x"}}, r"\[model\] vehicle_dofs"),
        ({"vehicle": {"mass": [180.0, 190.0]}}, r"\[vehicle\] mass has shape \(2,\): expected a number \(shape \(\)\)"),
        ({"vehicle": {"mass": True}}, r"\[vehicle\] mass = True: expected a number"),
        ({"vehicle": {"mass": "heavy"}}, r"\[vehicle\] mass = 'heavy': expected a number"),
        ({"arm": {"link_radius": [[0.047] * 6] * 2}}, r"\[arm\] link_radius has shape \(2, 6\): expected 6 numbers"),
        ({"fluid": {"current": [0.1, 0.1]}}, r"\[fluid\] current has shape \(2,\): expected 3 numbers"),
        ({"vehicle": [180.0]}, r"\[vehicle\]: expected a table of keys, got list"),
        ({"vehicles": {"mass": 1.0}}, r"unknown table\(s\) \['vehicles'\]"),
        ({"uncertainty": {"mass": float("nan")}}, r"\[uncertainty\] mass = nan: must be finite"),
        ({"vehicle": {"mass": -1.0}}, r"params\.vehicle\.mass = -1\.0: allowed range is \(0, inf\) kg"),
    ],
)
def test_params_from_dict_strict(d, match):
    with pytest.raises(ValueError, match=match):
        params_from_dict(d)


def test_validate_params_mixed_batch_is_a_shape_error():
    p = paper_params()
    with pytest.raises(ValueError, match=r"params\.vehicle\.mass has shape \(2,\), expected \(\)"):
        validate_params(tree_replace(p, "vehicle.mass", jnp.asarray([180.0, 190.0])))
    with pytest.raises(ValueError, match=r"params\.arm\.link_radius has shape \(2, 6\), expected \(6,\)"):
        validate_params(tree_replace(p, "arm.link_radius", jnp.full((2, 6), 0.047)))
    with pytest.raises(ValueError, match=r"params\.vehicle\.mass has dtype int32"):
        validate_params(tree_replace(p, "vehicle.mass", jnp.asarray(180, jnp.int32)))
    # a batch shared by every leaf is a batch of parameter sets
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), p)
    assert validate_params(batch) is batch


@pytest.mark.parametrize(
    "d, match",
    [
        ({"c1": True}, r"gains\.c1 = True: expected a number or a list of 10 numbers"),
        ({"c1": [[1.0] * 10] * 2}, r"gains\.c1 has shape \(2, 10\): per-coordinate gains must have length n = 10"),
        ({"rho1": [5.0, 6.0]}, r"gains\.rho1 has shape \(2,\): must be a scalar"),
        ({"rho1": "five"}, r"gains\.rho1 = 'five': expected a number"),
        ({"k1": float("nan")}, r"gains\.k1 = .*must be finite"),
    ],
)
def test_gains_from_dict_strict(d, match):
    with pytest.raises(ValueError, match=match):
        gains_from_dict(d, 10)


def test_validate_gains_mixed_batch():
    g = paper_gains()
    with pytest.raises(ValueError, match=r"gains\.c1 has shape \(2, 10\): per-coordinate gains have shape \(10,\)"):
        validate_gains(g.replace(c1=jnp.ones((2, 10))))


def test_paper_gains_strongly_typed_no_recompile():
    g = paper_gains()
    assert not any(leaf.weak_type for leaf in jax.tree_util.tree_leaves(g))
    traces = []

    @jax.jit
    def f(gg):
        traces.append(1)
        return gg.rho1 * jnp.sum(gg.c1)

    f(g)
    f(g.replace(rho1=jnp.asarray(np.float64(3.0))))
    assert len(traces) == 1
    with pytest.raises(ValueError, match=r"paper_gains: dtype = int64: not a floating dtype"):
        paper_gains(10, jnp.int64)


def test_check_state_names_argument():
    p = paper_params()
    with pytest.raises(ValueError, match=r"^zeta: expected shape \(10,\), got \(9,\)$"):
        check_state(p, "zeta", jnp.zeros(9))
    with pytest.raises(ValueError, match=r"zeta_dot: expected shape \(\.\.\., 10\), got \(4, 9\)"):
        check_state(p, "zeta_dot", jnp.zeros((4, 9)), batch=True)
    x = jnp.zeros(10)
    assert check_state(p, "zeta", x) is x
    # at trace time too (shapes are static)
    with pytest.raises(ValueError, match=r"zeta: expected shape \(10,\)"):
        jax.jit(lambda z: check_state(p, "zeta", z))(jnp.zeros(9))


def test_tree_replace():
    p = paper_params()
    q = tree_replace(p, "vehicle.mass", 200.0)
    assert q.vehicle.mass == 200.0 and float(p.vehicle.mass) == 180.0
    assert q.arm is p.arm and q.vehicle.inertia is p.vehicle.inertia
    r = tree_replace(p, {"fluid_params.density": 1000.0, "arm.density": 2000.0, "n_quad": 4})
    assert (r.fluid_params.density, r.arm.density, r.n_quad) == (1000.0, 2000.0, 4)
    with pytest.raises(ValueError, match=r"tree_replace: 'vehicle\.masss': VehicleParams has no field 'masss'"):
        tree_replace(p, "vehicle.masss", 1.0)
    with pytest.raises(ValueError, match=r"'vehicles\.mass'"):
        tree_replace(p, "vehicles.mass", 1.0)
    assert tree_replace({"a": {"b": 1}}, "a.b", 2) == {"a": {"b": 2}}
    assert uv.tree_replace is tree_replace


_FIELDS = [(g, f.name) for g in ("vehicle", "fluid_params", "uncertainty") for f in dataclasses.fields(getattr(paper_params(), g))]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    field=st.sampled_from(_FIELDS),
    bad=st.one_of(
        st.booleans(),
        st.text(max_size=5),
        st.just(float("nan")),
        st.just(float("inf")),
        st.lists(st.floats(-10, 10), min_size=7, max_size=9),
        st.lists(st.lists(st.floats(0.1, 1.0), min_size=3, max_size=3), min_size=2, max_size=2),
    ),
)
def test_random_invalid_values_are_named(field, bad):
    group, name = field
    table = {"vehicle": "vehicle", "fluid_params": "fluid", "uncertainty": "uncertainty"}[group]
    with pytest.raises(ValueError) as err:
        params_from_dict({table: {name: bad}})
    msg = str(err.value)
    assert "\n" not in msg
    assert f"[{table}] {name}" in msg or f"params.{group}.{name}" in msg


@settings(max_examples=30, deadline=None)
@given(field=st.sampled_from(_FIELDS), scale=st.floats(-1e6, -1e-3))
def test_random_out_of_range_values_are_named(field, scale):
    group, name = field
    p = paper_params()
    old = np.asarray(getattr(getattr(p, group), name))
    from uvms_jax._params import _RANGES

    if (group, name) not in _RANGES:
        return  # unconstrained field (positions): any finite value is allowed
    _lo, hi, _, desc = _RANGES[(group, name)]
    value = (np.ones_like(old) * (abs(scale) if hi <= 0 else scale)).tolist()
    if hi <= 0:
        value = (np.ones_like(old) * abs(scale)).tolist()
    table = {"vehicle": "vehicle", "fluid_params": "fluid", "uncertainty": "uncertainty"}[group]
    with pytest.raises(ValueError, match=rf"params\.{group}\.{name} = .*: allowed range is {re.escape(desc)}"):
        params_from_dict({table: {name: value}})


# ---------------------------------------------------------------- uvms-sim: bad input, exit 2, nothing compiled


def _snapshot(root):
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            out[str(p.relative_to(root))] = (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
    return out


@pytest.fixture
def sim(monkeypatch, tmp_path, capsys):
    """Run ``uvms-sim`` in this process with the rollout's compilation forbidden; returns
    (exit status, stdout, stderr) and checks that tmp_path is left as it was."""
    import uvms_jax.cli.job as job_mod
    from uvms_jax.cli.sim import main

    def forbidden(*a, **k):
        raise AssertionError("the rollout was built: validation must come first")

    monkeypatch.setattr(job_mod, "make_rollout", forbidden)

    def run(*argv, unchanged=True):
        before = _snapshot(tmp_path)
        capsys.readouterr()
        rc = main([*argv, "--no-cache", "--quiet", "--no-figures"])
        out, err = capsys.readouterr()
        if unchanged:
            assert _snapshot(tmp_path) == before
        assert not list(tmp_path.rglob("*.tmp*"))
        return rc, out, err

    return run


def _toml(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "toml, needles",
    [
        ('[model]\nfluid = "no"\n', ["[model] fluid", "true or false"]),
        ("[model]\nn_quad = 2.7\n", ["[model] n_quad", "[1, 32]"]),
        ("[gains]\nc1 = true\n", ["gains.c1 = True", "10 numbers"]),
        ("[gains]\nc1 = [[1.0, 2.0], [3.0, 4.0]]\n", ["gains.c1 has shape (2, 2)", "length n = 10"]),
        ("[vehicle]\nmass = [180.0, 190.0]\n", ["[vehicle] mass has shape (2,)", "expected a number"]),
        ("[arm]\nlink_radius = [[0.047, 0.047], [0.047, 0.047]]\n", ["[arm] link_radius has shape (2, 2)", "6 numbers"]),
        ("vehicle = [1.0, 2.0]\n", ["[vehicle] must be a table"]),
        ("[vehicles]\nmass = 1.0\n", ["unknown table(s) ['vehicles']"]),
        ('[simulation]\nduration = "long"\n', ["[simulation] duration = 'long'", "(0, inf)"]),
        ("[simulation]\ncases = [9]\n", ["[simulation] cases: 9 is not a case", "(1, 2, 3, 4)"]),
        ('[simulation]\ncases = "4"\n', ["[simulation] cases = '4'", "list of case numbers"]),
        ("[simulation]\ncases = [true]\n", ["[simulation] cases: True is not a case"]),
        ("[simulation]\nduration = 1e12\n", ["config.duration = 1e+12 s", "steps per rollout", "allowed range is (0,"]),
        ("[disturbance]\namplitude = [nan, 0, 0, 0, 0, 0, 0, 0, 0, 0]\n", ["[disturbance] amplitude", "must be finite"]),
        ("[disturbance]\namplitude = [0.1, 0.2]\n", ["[disturbance] amplitude has shape (2,)", "10 numbers"]),
        ("[initial]\nzeta0 = [0.0, 0.0]\n", ["[initial] zeta0", "10 numbers"]),
        ("[initial]\nx_E0 = [50.0, 0, 0, 0, 0, 0]\n", ["[initial] x_E0 / q_guess: the pose is not reached", "give a reachable x_E0"]),
        ("[clik]\nk_p = [1.0, -1.0, 1.0]\n", ["[clik] k_p", "(0, inf)"]),
        ("[trajectory]\nomega = 0.1\n", ["[trajectory] omega has shape ()", "6 numbers"]),
        ("[simulation]\nsmooth = true\n", ["[simulation] unknown key(s) ['smooth']"]),
        ("[vehicle\nmass = 1", ["not valid TOML"]),
        ('[model]\npreset = "bluerov3"\n', ["preset = 'bluerov3'", "allowed values are ['bluerov2-alpha5', 'bluerov2-alpha5-hinsdale']"]),
        ('[model]\npreset = "bluerov2-alpha5"\n[actuators]\nallocation = "qp"\n', ["allocation = 'qp'", "'box_lsq'"]),
        ('[actuators]\nallocation = "clip"\n', ["[actuators] allocation", "only with a preset"]),
        ('[model]\npreset = "bluerov2-alpha5"\n[actuators]\nlag = false\n', ["[actuators] unknown key(s) ['lag']"]),
        ('[model]\npreset = "bluerov2-alpha5"\n[initial]\nzeta0 = [0.0, 0.0]\n', ["[initial] zeta0", "10 numbers"]),
        (
            '[model]\npreset = "bluerov2-alpha5"\n[arm]\nd = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]\n',
            ["[arm] d has 6 rows, the model's arm has 4 joints", "alpha, a, theta_offset, link_radius, density with 6 rows"],
        ),
        (
            '[model]\npreset = "bluerov2-alpha5"\nvehicle_dofs = ["x", "y", "z", "psi"]\n',
            ["[initial] zeta0: the preset's has 10 numbers, the model has 8 coordinates", "give [initial] zeta0 with 8 numbers"],
        ),
    ],
)
def test_bad_config_file(sim, tmp_path, toml, needles):
    cfg = _toml(tmp_path, toml)
    assert_usage_error(sim("--config", str(cfg), "--out", str(tmp_path / "o")), *needles)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


@pytest.mark.parametrize(
    "argv, needles",
    [
        (["--duration", "1e12"], ["config.duration = 1e+12 s", "steps per rollout"]),
        (["--duration", "nan"], ["config.duration = nan", "(0, inf)"]),
        (["--duration", "1", "--dt", "0.003"], ["config.dt = 0.003", "must divide"]),
        (["--cases", "5"], ["cases: 5 is not a case"]),
        (["--cases", "4", "4"], ["give each case once"]),
        (["--cpu-devices", "0"], ["--cpu-devices = 0", "allowed range is [1, "]),
        (["--cpu-devices", "4096"], ["--cpu-devices = 4096", "allowed range is [1, "]),
    ],
)
def test_bad_options(sim, tmp_path, argv, needles):
    assert_usage_error(sim(*argv, "--out", str(tmp_path / "o")), *needles)


def test_argparse_errors_exit_2(tmp_path):
    from uvms_jax.cli.sim import main

    with pytest.raises(SystemExit) as e:
        main(["--cases", "x", "--out", str(tmp_path)])
    assert e.value.code == 2


def test_files_and_folders(sim, tmp_path):
    assert_usage_error(
        sim("--config", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")), "--config", "missing.toml: no such file"
    )
    (tmp_path / "adir").mkdir()
    assert_usage_error(sim("--config", str(tmp_path / "adir"), "--out", str(tmp_path / "o")), "is a folder")
    afile = tmp_path / "afile"
    afile.write_text("mine")
    assert_usage_error(sim("--duration", "1", "--dt", "0.01", "--cases", "4", "--out", str(afile)), f"--out {afile}: is a file")
    assert_usage_error(sim("--duration", "1", "--dt", "0.01", "--cases", "4", "--out", str(afile / "sub")), "--out", "cannot be created")
    assert_usage_error(sim("--write-config", str(tmp_path / "nofolder" / "x.toml")), "--write-config", "does not exist")
    assert_usage_error(sim("--write-config", str(afile)), "--write-config", "exists; pass --force")
    assert afile.read_text() == "mine"


def test_unwritable_out(sim, tmp_path, monkeypatch):
    # A folder that refuses writes (as a read-only or full disk does, whoever runs the test).
    import pathlib

    real = pathlib.Path.write_bytes

    def refuse(self, data):
        if ".write_check" in self.name:
            raise PermissionError(13, "Permission denied")
        return real(self, data)

    monkeypatch.setattr(pathlib.Path, "write_bytes", refuse)
    out = tmp_path / "ro"
    out.mkdir()
    assert_usage_error(
        sim("--duration", "1", "--dt", "0.01", "--cases", "4", "--out", str(out)), f"--out {out}: cannot be written (Permission denied)"
    )


def test_other_options_refused_without_force(sim, tmp_path):
    from uvms_jax.files import save_npz

    out = tmp_path / "o"
    out.mkdir()
    (out / "tables.json").write_text(json.dumps({"job_key": "0123456789abcdef", "table5": {}}))
    (out / "tables.md").write_text("earlier tables")
    save_npz(
        out / "timeseries_case4.npz",
        {"t": np.zeros(3)},
        {"t": {"dims": ["t"], "units": "s"}},
        meta={"key": "another-key", "health": {"diverged": False}},
    )
    (out / "timeseries_case2.npz").write_bytes(b"PK\x03\x04 truncated")
    assert_usage_error(
        sim("--cases", "4", "2", "--duration", "1", "--dt", "0.01", "--out", str(out)),
        "timeseries_case4.npz (other options)",
        "timeseries_case2.npz (damaged)",
        "tables.json (other options)",
        "tables.md (other options)",
        "--force",
    )


def test_simulation_cases_used_when_no_cases_given(sim, tmp_path):
    cfg = _toml(tmp_path, "[simulation]\ncases = [4, 2]\nduration = 2.0\n")
    rc, out, err = sim("--config", str(cfg), "--write-config", str(tmp_path / "full.toml"), unchanged=False)
    assert rc == 0 and err == "" and out.strip() == f"wrote {tmp_path / 'full.toml'}"
    full = uv.load_toml(tmp_path / "full.toml")
    assert full["simulation"]["cases"] == [4, 2] and full["simulation"]["duration"] == 2.0
    rc, _, _ = sim("--config", str(cfg), "--cases", "3", "--write-config", str(tmp_path / "f3.toml"), unchanged=False)
    assert rc == 0 and uv.load_toml(tmp_path / "f3.toml")["simulation"]["cases"] == [3]


def test_help_texts():
    from uvms_jax.cli.sim import build_parser

    text = build_parser().format_help()
    assert "issue" not in text.lower()
    for action in build_parser()._actions:
        assert action.help, action.dest
        assert action.help.count("default") <= 1, action.help
    for opt in ("--quiet", "--no-cache", "--force", "--write-config", "--precision"):
        assert opt in text


@settings(max_examples=40, deadline=None)
@given(
    name=st.sampled_from(sorted(paper_gains().__dataclass_fields__)),
    bad=st.one_of(
        st.booleans(),
        st.text(max_size=4),
        st.just(float("nan")),
        st.just(float("-inf")),
        st.lists(st.floats(0.1, 0.5), min_size=2, max_size=4),
        st.lists(st.lists(st.floats(0.1, 0.5), min_size=10, max_size=10), min_size=2, max_size=2),
        st.floats(-100.0, -1e-6),
    ),
)
def test_random_invalid_gains_are_named(name, bad):
    with pytest.raises(ValueError) as err:
        gains_from_dict({name: bad}, 10)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"gains.{name} "), msg
