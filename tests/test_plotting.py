"""The figure writer: what each figure draws (every curve is its record's column, angles
wrapped, limits and bands where they belong; axis labels name the coordinate and its unit),
file names, adaptive grids, no matplotlib at ``import uvms_jax``."""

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


VEHICLE = ("x", "y", "z", "phi", "theta", "psi")
SYMBOL = {"x": "x", "y": "y", "z": "z", "phi": r"\phi", "theta": r"\theta", "psi": r"\psi"}


def _curves(ax, n):
    """(x, y) of the lines of `ax` with `n` points: the time series, not the band and zero lines."""
    return [
        (np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)) for line in ax.get_lines() if len(line.get_xdata()) == n
    ]


def _assert_curves(ax, expected, atol=0.0):
    """The time series drawn on `ax`, in drawing order, are `expected` [(t, y), ...]."""
    got = _curves(ax, len(expected[0][0]))
    assert len(got) == len(expected), (ax.get_ylabel(), len(got), len(expected))
    for (gx, gy), (ex, ey) in zip(got, expected):
        np.testing.assert_array_equal(gx, ex)
        np.testing.assert_allclose(gy, ey, rtol=0, atol=atol)


def _unit(name, kind="position"):
    linear = name in ("x", "y", "z")
    return {"position": "m" if linear else "rad", "input": "N" if linear else "N m", "accel": "m/s²" if linear else "rad/s²"}[kind]


#: The word of each vehicle coordinate's body-frame input (SNAME: X surge force, ..., N yaw moment).
INPUT_WORD = {"x": "surge", "y": "sway", "z": "heave", "phi": "roll", "theta": "pitch", "psi": "yaw"}


def _assert_label(label, name, kind="position"):
    """An axis label names its coordinate (its symbol, q_{k} for joint k; the input's word for
    a vehicle force or moment; the name in brackets for a disturbance) and ends with its unit."""
    sym = SYMBOL.get(name, f"q_{{{name[1:]}}}")
    token = {"position": sym, "input": INPUT_WORD.get(name, sym), "accel": f"({name})"}[kind]
    assert token in label and label.endswith(f"[{_unit(name, kind)}]"), (label, name)


def _wrapped(e):
    return np.arctan2(np.sin(e), np.cos(e))


@pytest.mark.parametrize("dof_names", [DOF_10, DOF_12], ids=["N10", "N12"])
def test_coordinate_figures_draw_their_columns(dof_names):
    """Every panel of the per-coordinate figures draws, per case in case order, its record's
    column against t: zeta and the shared reference zeta_r (once), the tracking errors with
    the vehicle's angles wrapped (case 4's yaw is offset by 2 pi and drawn as case 1's is,
    unwrapped), tau, d and d_hat, d - d_hat; each label names the coordinate and its unit."""
    from uvms_jax.plotting import fig_disturbance_error, fig_joint_error, fig_joint_torque, fig_vehicle_error, fig_vehicle_input

    n = len(dof_names)
    records = {c: synthetic_record(n, c) for c in (1, 4)}
    psi = dof_names.index("psi")
    err = {c: r["zeta"] - r["zeta_r"] for c, r in records.items()}
    records[4]["zeta"] = records[4]["zeta"].copy()
    records[4]["zeta"][:, psi] += 2 * np.pi  # the same pose: the drawn error must not change
    t = records[1]["t"]
    vehicle = [i for i, d in enumerate(dof_names) if d in VEHICLE]
    joints = [i for i, d in enumerate(dof_names) if d not in VEHICLE]
    checks = [
        (
            fig_vehicle_pose,
            vehicle,
            lambda i: [(t, records[c]["zeta"][:, i]) for c in (1, 4)] + [(t, records[1]["zeta_r"][:, i])],
            "position",
        ),
        (fig_vehicle_error, vehicle, lambda i: [(t, err[c][:, i]) for c in (1, 4)], "position"),
        (fig_joint_error, joints, lambda i: [(t, err[c][:, i]) for c in (1, 4)], "position"),
        (fig_vehicle_input, vehicle, lambda i: [(t, records[c]["tau"][:, i]) for c in (1, 4)], "input"),
        (fig_joint_torque, joints, lambda i: [(t, records[c]["tau"][:, i]) for c in (1, 4)], "input"),
        (fig_disturbance, range(n), lambda i: [(t, records[4]["d"][:, i]), (t, records[4]["d_hat"][:, i])], "accel"),
        (fig_disturbance_error, range(n), lambda i: [(t, records[c]["d"][:, i] - records[c]["d_hat"][:, i]) for c in (1, 4)], "accel"),
    ]
    for make, columns, expected, kind in checks:
        fig = make(records, dof_names=dof_names)
        assert len(fig.axes) == len(columns), make.__name__
        for ax, i in zip(fig.axes, columns):
            # the vehicle's angle errors are wrapped, (e + pi) mod 2 pi - pi, and case 4's yaw
            # carries 2 pi more: a few roundings of numbers below 4 pi (ulp 1.8e-15) each
            wrapped = make is fig_vehicle_error and dof_names[i] in ("phi", "theta", "psi")
            _assert_curves(ax, expected(i), atol=1e-14 if wrapped else 0.0)
            _assert_label(ax.get_ylabel(), dof_names[i], kind)
    assert np.max(np.abs(_wrapped(records[4]["zeta"][:, psi] - records[4]["zeta_r"][:, psi]) - err[4][:, psi])) < 1e-14


def test_end_effector_figures_draw_the_pose():
    """Figs. 5-17: x_E per case with the shared x_d once (dashed black), in the plane and in
    3-D (z down), the errors e_E, and the zoom limited to the window with symmetric y
    limits 1.1 x the largest |e| inside it; the band at +-0.01 on every error panel."""
    from uvms_jax.plotting import fig_ee_error, fig_ee_path_3d, fig_ee_pose

    records = {c: synthetic_record(10, c) for c in (1, 4)}
    t = records[1]["t"]
    units = ["m"] * 3 + ["rad"] * 3
    fig = fig_ee_pose(records)
    for j, ax in enumerate(fig.axes):
        _assert_curves(ax, [(t, records[c]["x_E"][:, j]) for c in (1, 4)] + [(t, records[1]["x_d"][:, j])])
        assert ax.get_lines()[-1].get_color() == "k" and ax.get_lines()[-1].get_linestyle() == "--"
        assert SYMBOL[VEHICLE[j]] in ax.get_ylabel() and ax.get_ylabel().endswith(f"[{units[j]}]")
    for window in (None, (10.0, 50.0)):
        fig = fig_ee_error(records, t_window=window)
        for j, ax in enumerate(fig.axes):
            _assert_curves(ax, [(t, records[c]["e_E"][:, j]) for c in (1, 4)])
            bands = sorted(line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == ":")
            assert bands == [-0.01, 0.01]
            assert ax.get_ylabel().endswith(f"[{units[j]}]")
            if window is not None:
                inside = (t > 10.0) & (t <= 50.0)
                peak = max(np.abs(records[c]["e_E"][inside, j]).max() for c in (1, 4))
                assert ax.get_xlim() == window
                np.testing.assert_allclose(ax.get_ylim(), (-1.1 * peak, 1.1 * peak), rtol=1e-15)
    fig = fig_ee_path_3d(records)
    (ax,) = fig.axes
    drawn = [np.asarray(line.get_data_3d()) for line in ax.get_lines()]
    expected = [records[c]["x_E"][:, :3].T for c in (1, 4)] + [records[1]["x_d"][:, :3].T]
    assert len(drawn) == len(expected)
    for a, b in zip(drawn, expected):
        np.testing.assert_array_equal(a, b)
    assert ax.zaxis_inverted() and "[m]" in ax.get_zlabel() and "down" in ax.get_zlabel()


def test_adaptive_sigma_and_actuator_figures_draw_their_records():
    """delta_hat and the Frobenius norm of chi_hat, sigma_min(J_E), and each thruster's thrust
    and joint motor's torque with its own limits as dashed lines."""
    from uvms_jax.plotting import fig_adaptive, fig_motor_torque, fig_sigma_min, fig_thrust

    records = {c: synthetic_record(10, c) for c in (3, 4)}
    t = records[3]["t"]
    ax1, ax2 = fig_adaptive(records).axes
    _assert_curves(ax1, [(t, records[c]["delta_hat"]) for c in (3, 4)])
    _assert_curves(ax2, [(t, np.sqrt(np.sum(records[c]["chi_hat"] ** 2, axis=(1, 2)))) for c in (3, 4)], atol=1e-13)
    (ax,) = fig_sigma_min(records).axes
    _assert_curves(ax, [(t, records[c]["sigma_min"]) for c in (3, 4)])
    rng = np.random.default_rng(5)
    thrust, torque = rng.uniform(-40, 50, (t.size, 8)), rng.uniform(-10, 10, (t.size, 4))
    acts = {4: {"t": t, "actuator": {"thrusters": {"thrust": thrust}, "motors": {"torque": torque}}}}
    lo, hi = -40.2 - np.arange(8), 50.0 + np.arange(8)
    fig = fig_thrust(acts, lo, hi)
    assert len(fig.axes) == 8
    for i, ax in enumerate(fig.axes):
        _assert_curves(ax, [(t, thrust[:, i])])
        assert sorted(line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == "--") == [lo[i], hi[i]]
        assert ax.get_ylabel() == f"$u_{{{i + 1}}}$ [N]"
    dof = ("x", "y", "z", "phi", "theta", "psi", "q1", "q2", "q3", "q4")
    fig = fig_motor_torque(acts, -10.0, 10.0, dof_names=dof)
    assert len(fig.axes) == 4
    for i, ax in enumerate(fig.axes):
        _assert_curves(ax, [(t, torque[:, i])])
        assert f"q_{{{i + 1}}}" in ax.get_ylabel() and ax.get_ylabel().endswith("[N m]")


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
    """One panel per coordinate, in order, each drawing that coordinate's column."""
    records = {4: synthetic_record(12, 4)}
    for dof, rec in ((DOF_12, records[4]), (DOF_10, synthetic_record(10, 4))):
        fig = fig_vehicle_pose({4: rec}, dof_names=dof)
        vehicle = [i for i, n in enumerate(dof) if n in VEHICLE]
        assert len(fig.axes) == len(vehicle) == (6 if dof is DOF_12 else 4)
        for ax, i in zip(fig.axes, vehicle):
            _assert_curves(ax, [(rec["t"], rec["zeta"][:, i]), (rec["t"], rec["zeta_r"][:, i])])
            _assert_label(ax.get_ylabel(), dof[i])
    fig = fig_disturbance(records, dof_names=DOF_12)
    assert len(fig.axes) == 12
    for k, ax in enumerate(fig.axes):
        _assert_curves(ax, [(records[4]["t"], records[4]["d"][:, k]), (records[4]["t"], records[4]["d_hat"][:, k])])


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
    t = records[2]["t"]
    _assert_curves(  # two actual, then the two references, each in its own case
        fig.axes[0],
        [(t, records[c]["zeta"][:, 0]) for c in (2, 3)] + [(t, records[c]["zeta_r"][:, 0]) for c in (2, 3)],
    )
    assert [line.get_linestyle() for line in fig.axes[0].lines] == ["-", "-", "--", "--"]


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
    assert len(ref) == 2 * 10  # d and d_hat per coordinate
    for r in (flat, nested):
        got = _line_data(fig_disturbance({4: r}, dof_names=DOF_10))
        assert len(got) == len(ref)
        for a, b in zip(got, ref):
            np.testing.assert_array_equal(a, b)
    from uvms_jax.plotting import fig_adaptive

    got, ref = _line_data(fig_adaptive({4: nested})), _line_data(fig_adaptive({4: rec}))
    assert len(got) == len(ref) == 2  # delta_hat and ||chi_hat||_F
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
