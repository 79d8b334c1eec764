"""Gain grids: every grid point equals a single rollout with those gains; batch axes per
argument; the labelled outputs read back with `sweeps.load_sweep`."""

import csv

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sweeps
import uvms_jax as uv
from sweeps import Sweep, gain_grid, load_sweep, run_sweep, stack_gains
from sweeps.cli import main as sweep_main
from uvms_jax.files import load_npz

COMMON = {"cases": (4,), "duration": 1.0, "dt": 0.01}
RHO1, C1 = [4.0, 6.0], [0.8, 1.0, 1.5]  # 2 x 3 grid

pytestmark = pytest.mark.usefixtures("cpu_devices")


def test_gain_grid_and_stack():
    base = uv.paper_gains(10)
    g, table = gain_grid(base, {"rho1": RHO1, "c1": C1})
    assert table["rho1"].tolist() == [4, 4, 4, 6, 6, 6] and table["c1"].tolist() == C1 * 2  # first name slowest
    assert np.shape(g.rho1) == (6,) and np.shape(g.c1) == (6, 10) and np.shape(g.k1) == (6, 10)
    np.testing.assert_array_equal(np.asarray(g.c1)[4], np.full(10, 1.0))
    np.testing.assert_array_equal(np.asarray(g.k1), np.broadcast_to(np.asarray(base.k1), (6, 10)))
    s = stack_gains([base.replace(rho1=jnp.asarray(v)) for v in RHO1])
    np.testing.assert_array_equal(np.asarray(s.rho1), RHO1)
    assert np.shape(s.c1) == (2, 10)
    for bad, match in [({"rho9": [1.0]}, "not a gain"), ({"rho1": []}, "empty range"), ({"alpha2": [1.2]}, r"alpha2 = 1\.2.*\(0, 1\)")]:
        with pytest.raises(ValueError, match=match):
            gain_grid(base, bad)
    assert sweeps.parse_grid_spec("eps1", "log:1e-4:0.02:7").tolist() == pytest.approx(np.geomspace(1e-4, 0.02, 7).tolist(), rel=1e-15)
    assert sweeps.parse_grid_spec("rho1", "2:10:8").tolist() == np.linspace(2, 10, 8).tolist()


@pytest.fixture(scope="module")
def grid_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid")
    assert (
        sweep_main(
            [
                "--cases",
                "4",
                "--duration",
                "1",
                "--dt",
                "0.01",
                "--grid",
                "rho1=4:6:2",
                "c1=0.8,1.0,1.5",
                "--chunk",
                "8",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


def test_grid_points_equal_single_rollouts(grid_sweep):
    """Each of the 2 x 3 grid points (nominal scenario; gains batched, scenario shared,
    sharded over 4 devices) equals make_rollout(cfg) with those gains to 1e-9."""
    rows = list(csv.DictReader((grid_sweep / "per_scenario.csv").open()))
    assert len(rows) == 6 and [r["grid_point"] for r in rows] == [str(k) for k in range(6)]
    sw = Sweep.from_args(None, grid={"rho1": np.array(RHO1), "c1": np.array(C1)}, **COMMON)
    cfg, base = sw.job.configs[4], sw.job.gains[4]
    f = uv.make_rollout(cfg)
    for r in rows:
        g = base.replace(rho1=jnp.asarray(float(r["rho1"]), base.rho1.dtype), c1=jnp.full_like(base.c1, float(r["c1"])))
        m = uv.compute_metrics(f(sw.job.scenario, g, sw.job.clik).record, window=sw.window)
        assert r["index"] == "-1" and r["diverged"] == "0"
        for k, name in enumerate(uv.simulation.EE_NAMES):
            unit = "m" if k < 3 else "rad"
            np.testing.assert_allclose(float(r[f"E_{name} [{unit}]"]), float(m.E_ee[k]), rtol=1e-9, atol=0)
        np.testing.assert_allclose(float(r["E_tau3 [N]"]), float(m.E_tau[2]), rtol=1e-9)
    # the grid values are columns; the heat map is written
    assert sorted({(r["rho1"], r["c1"]) for r in rows}) == sorted((str(a), str(b)) for a in RHO1 for b in C1)
    assert (grid_sweep / "sweep_grid_heatmap.png").stat().st_size > 10_000


def test_grid_figures_draw_the_medians(grid_sweep):
    """The heat map of the 2 x 3 grid is, cell by cell (c1 up, rho1 across), log10 of the RMS
    position and orientation error norms of its member (one per grid point here, so the median
    is that member's), with the value written in the cell and the gains on the ticks; the
    line plot of one gain (the rho1 = 4 row as a one-gain grid) draws the same norms."""
    from sweeps.plots import fig_grid_heatmap, fig_grid_lines

    cols = {k: np.asarray(v.data) for k, v in load_sweep(grid_sweep).per_scenario[4].items()}
    grid = {"rho1": cols["rho1"], "c1": cols["c1"]}  # per grid point, as the sweep passes it
    pos = np.sqrt(cols["E_x"] ** 2 + cols["E_y"] ** 2 + cols["E_z"] ** 2)
    ori = np.sqrt(cols["E_phi"] ** 2 + cols["E_theta"] ** 2 + cols["E_psi"] ** 2)
    fig = fig_grid_heatmap({4: cols}, grid, window=(0.2, 1.0))
    axes = [ax for ax in fig.axes if ax.images]
    assert len(axes) == 2
    for ax, norm, label in zip(axes, (pos, ori), ("position error norm (m)", "orientation error norm (rad)")):
        expect = np.full((len(C1), len(RHO1)), np.nan)
        for k in range(6):
            expect[C1.index(cols["c1"][k]), RHO1.index(cols["rho1"][k])] = norm[k]
        np.testing.assert_allclose(np.asarray(ax.images[0].get_array()), np.log10(expect), rtol=1e-14)
        assert ax.get_title() == f"case 4: median RMS {label}" and (ax.get_xlabel(), ax.get_ylabel()) == ("gain rho1", "gain c1")
        assert [tk.get_text() for tk in ax.get_xticklabels()] == ["4", "6"]
        assert [tk.get_text() for tk in ax.get_yticklabels()] == ["0.8", "1", "1.5"]
        cells = {(round(tx.get_position()[1]), round(tx.get_position()[0])): tx.get_text() for tx in ax.texts}
        assert cells == {(i, j): f"{expect[i, j]:.3g}" for i in range(len(C1)) for j in range(len(RHO1))}
        assert ax.images[0].colorbar.ax.get_ylabel() == f"log10 {label}"
    row = np.flatnonzero(cols["rho1"] == RHO1[0])
    sub = {k: v[row] for k, v in cols.items()}
    fig = fig_grid_lines({4: sub}, {"c1": sub["c1"]})
    for ax, norm in zip(fig.axes, (pos, ori)):
        (line,) = ax.get_lines()
        np.testing.assert_array_equal(line.get_xdata(), C1)
        np.testing.assert_allclose(line.get_ydata(), norm[row], rtol=1e-14)
        assert ax.get_xlabel() == "gain c1" and ax.get_ylabel().startswith("median RMS ") and ax.get_ylabel().endswith(("(m)", "(rad)"))


def test_in_axes_scenarios_and_gains(grid_sweep):
    """Scenarios and gains both batched (member k: scenario k with gain set k) equals the
    same members with the gains shared, one gain set at a time."""
    sw = Sweep.from_args(2, **COMMON, fast_compile=True, mesh=None)
    _, sc = sweeps.sample_with_factors(jax.random.key(0), np.arange(2), sw.job.scenario, sw.dist)
    stacked, _ = gain_grid(sw.job.gains[4], {"rho1": [5.0]})
    gains4 = jax.tree_util.tree_map(lambda x: jnp.repeat(x, 2, 0), stacked)
    both, _, _ = sweeps.batched_rollout(
        sw.job.configs[4], sc, gains4, sw.job.clik, in_axes=(0, 0, None), window=sw.window, compiler_options=sw.compiler_options
    )
    shared, _, _ = sweeps.batched_rollout(
        sw.job.configs[4],
        sc,
        jax.tree_util.tree_map(lambda x: x[0], stacked),
        sw.job.clik,
        window=sw.window,
        compiler_options=sw.compiler_options,
    )
    np.testing.assert_allclose(np.asarray(both.E_ee), np.asarray(shared.E_ee), rtol=1e-12)
    with pytest.raises(ValueError, match="in_axes"):
        sweeps.batched_rollout(sw.job.configs[4], sc, gains4, sw.job.clik, in_axes=(0, 0, 0))


def test_load_sweep_names_units_shapes(grid_sweep):
    """Every array of the sweep's NPZ has its names, units and shape; the generic labelled
    loader reads the same archive; the configuration and window come back."""
    r = load_sweep(grid_sweep)
    assert r.window == (0.2, 1.0) and r.config["grid"] == {"rho1": RHO1, "c1": C1}
    cols = r.per_scenario[4]
    expect_units = {
        "E_x": "m",
        "E_psi": "rad",
        "E_tau1": "N",
        "E_tau4": "N m",
        "E_d1": "m/s^2",
        "E_d4": "rad/s^2",
        "t_settle_x": "s",
        "TV_tau1": "N/s",
        "fail_time": "s",
        "window_t0": "s",
        "window_t1": "s",
        "rho1": None,
        "c1": None,
        "grid_point": None,
        "index": None,
        "diverged": None,
        "fail_state": None,
    }
    for name, unit in expect_units.items():
        assert cols[name].units == unit, name
    for name, lab in cols.items():
        assert lab.data.shape == (6,) and lab.dims == ("member",), name
    arrays, meta = load_npz(grid_sweep / "per_scenario.npz")
    assert set(arrays) == {f"case4/{k}" for k in cols} and meta["window"] == [0.2, 1.0]
    assert r.summary["grid"]["case4"][5]["gains"] == {"rho1": 6.0, "c1": 1.5}
    header = (grid_sweep / "per_scenario.csv").read_text().splitlines()[0].split(",")
    assert [h.split(" [")[0] for h in header] == list(cols)  # the CSV has the NPZ's columns
    # the library's one loader reads the sweep folder with the same names, units and shapes
    import uvms_jax as uv

    res = uv.load_results(grid_sweep)
    loaded = res.arrays["per_scenario"]
    for name, lab in cols.items():
        assert loaded[f"case4/{name}"].units == lab.units and loaded[f"case4/{name}"].data.shape == (6,), name
    t = res.tables["per_scenario"]
    assert {t.names[h]: t.units[h] for h in t.columns} == {k: v.units for k, v in cols.items()}
    assert all(len(v) == 6 for v in t.columns.values())


def test_load_sweep_sampled_factors(tmp_path):
    """A sampled sweep's NPZ also carries the full factor arrays with coordinate names."""
    assert run_sweep(out=tmp_path, n=8, chunk=8, figures=False, progress=False, fast_compile=True, **COMMON)["complete"]
    cols = load_sweep(tmp_path).per_scenario[4]
    dof = list(uv.paper_params().dof_names)
    assert cols["factor_zeta0_offset"].data.shape == (8, 10) and cols["factor_zeta0_offset"].coords[1] == dof
    assert cols["factor_zeta0_offset"].units == ["m", "m", "m", "rad"] + ["rad"] * 6
    assert cols["factor_uncertainty"].coords[1] == ["mass", "coriolis", "damping", "restoring"]
    assert cols["factor_drag_scale"].data.shape == (8, 13) and cols["current_speed"].units == "m/s"
    assert cols["unc_mass"].units == "-" and cols["E_x"].data.shape == (8,)
