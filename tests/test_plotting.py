"""The figure writer: file names, adaptive grids, no matplotlib at ``import uvms_jax``."""

import subprocess
import sys

import numpy as np
import pytest

from uvms_jax.plotting import FIGURE_FILES, fig_disturbance, fig_vehicle_pose, plot_all

DOF_10 = ("x", "y", "z", "psi", "q1", "q2", "q3", "q4", "q5", "q6")
DOF_12 = ("x", "y", "z", "phi", "theta", "psi", "q1", "q2", "q3", "q4", "q5", "q6")


def synthetic_record(n, case, *, seed=0, duration=50.0, dt=0.05):
    """Sinusoids with decaying offsets and a little noise, shaped like a rollout record."""
    rng = np.random.default_rng(seed + case)
    t = np.arange(0.0, duration + dt / 2, dt)
    T = t.size
    decay = np.exp(-t / (2.0 + case))[:, None]
    x_d = np.stack([0.5 * np.sin(0.1 * t), 0.5 * np.cos(0.1 * t), 0.2 + 0.01 * t] + [0.1 * np.sin(0.05 * t)] * 3, axis=1)
    x_E = x_d + 0.3 * decay + 1e-3 / case * rng.standard_normal((T, 6))
    w = 0.05 * (1 + np.arange(n))[None, :]
    zeta_r = np.sin(w * t[:, None])
    zeta = zeta_r + 0.2 * decay + 1e-3 / case * rng.standard_normal((T, n))
    d = np.cos(w * t[:, None])
    return {
        "t": t,
        "x_d": x_d,
        "x_E": x_E,
        "e_E": x_E - x_d,
        "zeta": zeta,
        "zeta_dot": np.gradient(zeta, dt, axis=0),
        "zeta_r": zeta_r,
        "zeta_r_dot": np.gradient(zeta_r, dt, axis=0),
        "tau": 10.0 * np.sin(2 * w * t[:, None]) + rng.standard_normal((T, n)),
        "d": d,
        "d_hat": d * (1.0 - decay) + 1e-2 * rng.standard_normal((T, n)),
        "s": 0.1 * decay * np.ones((T, n)),
        "delta_hat": 0.01 * case * (1.0 - np.exp(-t)),
        "chi_hat": np.broadcast_to((1.0 - decay)[:, :, None], (T, 2 * n, n)) * (case >= 3),
        "sigma_min": 0.3 + 0.05 * np.sin(0.2 * t),
    }


@pytest.mark.parametrize("dof_names", [DOF_10, DOF_12], ids=["N10", "N12"])
def test_plot_all_writes_every_figure(tmp_path, dof_names):
    records = {c: synthetic_record(len(dof_names), c) for c in (1, 4)}
    out = tmp_path / "figs" / "nested"  # created by plot_all
    paths = plot_all(records, out, dof_names=dof_names, dpi=80)
    assert [p.name for p in paths] == list(FIGURE_FILES)
    for p in paths:
        assert p.parent == out
        data = p.read_bytes()
        assert len(data) > 5000 and data[:8] == b"\x89PNG\r\n\x1a\n", p.name
    assert not list(out.glob("*.tmp*"))
    # No pyplot figure manager was used, so nothing stays open.
    if "matplotlib.pyplot" in sys.modules:
        assert sys.modules["matplotlib.pyplot"].get_fignums() == []


def test_grids_adapt_to_the_coordinates():
    records = {4: synthetic_record(12, 4)}
    assert len(fig_vehicle_pose(records, dof_names=DOF_12).axes) == 6
    assert len(fig_vehicle_pose({4: synthetic_record(10, 4)}, dof_names=DOF_10).axes) == 4
    assert len(fig_disturbance(records, dof_names=DOF_12).axes) == 12


def test_disturbance_figure_uses_highest_case():
    records = {c: synthetic_record(10, c) for c in (1, 2)}
    fig = fig_disturbance(records, dof_names=DOF_10)
    assert "Case 2" in fig.get_suptitle()


def test_joint_figures_skipped_without_joints(tmp_path):
    names = ("x", "y", "z", "psi")
    paths = plot_all({3: synthetic_record(4, 3)}, tmp_path, dof_names=names, dpi=60)
    written = {p.name for p in paths}
    assert "figS_joint_error.png" not in written and "figS_joint_torque.png" not in written
    assert "fig22_25_vehicle_error.png" in written


def test_wrong_width_is_reported(tmp_path):
    with pytest.raises(ValueError, match="dof_names"):
        plot_all({1: synthetic_record(10, 1)}, tmp_path, dof_names=DOF_12)


def test_import_uvms_jax_does_not_import_matplotlib():
    code = "import sys, uvms_jax; print(any(m == 'matplotlib' or m.startswith('matplotlib.') for m in sys.modules))"
    res = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "False"


def test_per_case_references_are_drawn_per_case():
    records = {c: synthetic_record(10, c) for c in (2, 3)}
    records[3]["zeta_r"] = records[3]["zeta_r"] + 0.1
    fig = fig_vehicle_pose(records, dof_names=DOF_10)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[:2] == ["Case 2 (PID-SMC-ESO)", "Case 3 (PID-SMC-ESO-FPI)"]
    assert "per case" in labels[-1]
    assert len(fig.axes[0].lines) == 4  # two actual, two references


def _line_data(fig):
    return [np.asarray(line.get_ydata()) for ax in fig.axes for line in ax.get_lines()]


def test_nested_record_names_plot_the_same():
    # Records whose controller fields sit in sub-records ("aux.d_hat", "controller.chi_hat"),
    # flat or as nested NamedTuples, give the same figures as the flat layout.
    from typing import NamedTuple

    rec = synthetic_record(10, 4)
    moved = {"d_hat": "aux.d_hat", "s": "aux.s", "delta_hat": "aux.delta_hat", "chi_hat": "controller.chi_hat"}
    flat = {moved.get(k, k): v for k, v in rec.items()}
    assert "d_hat" not in flat

    class Aux(NamedTuple):
        d_hat: np.ndarray
        s: np.ndarray
        delta_hat: np.ndarray

    class Ctrl(NamedTuple):
        chi_hat: np.ndarray

    top = {k: v for k, v in rec.items() if k not in moved}
    Rec = NamedTuple("Rec", [(k, np.ndarray) for k in top] + [("aux", Aux), ("controller", Ctrl)])
    nested = Rec(**top, aux=Aux(rec["d_hat"], rec["s"], rec["delta_hat"]), controller=Ctrl(rec["chi_hat"]))
    ref = _line_data(fig_disturbance({4: rec}, dof_names=DOF_10))
    assert len(ref) >= 20
    for r in (flat, nested):
        got = _line_data(fig_disturbance({4: r}, dof_names=DOF_10))
        assert len(got) == len(ref)
        for a, b in zip(got, ref):
            np.testing.assert_array_equal(a, b)
    from uvms_jax.plotting import fig_adaptive

    got, ref = _line_data(fig_adaptive({4: nested})), _line_data(fig_adaptive({4: rec}))
    assert len(got) == len(ref) >= 2
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)


def test_failed_figure_write_leaves_no_file(tmp_path, monkeypatch):
    import os

    from uvms_jax.files import ResultWriteError
    from uvms_jax.plotting import figures as figmod
    from uvms_jax.plotting import save_figure

    fig = fig_vehicle_pose({4: synthetic_record(10, 4)}, dof_names=DOF_10)

    def full(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(figmod.os, "replace", full)
    with pytest.raises(ResultWriteError, match=r"fig\.png: not written \(No space left on device\)"):
        save_figure(fig, tmp_path / "fig.png", dpi=40)
    assert os.listdir(tmp_path) == []
