"""The figures of Section 4 (Figures 5-31 and a few from the Supplementary Materials).

Every function takes NumPy arrays (a JAX array or a `Record` NamedTuple is converted with
``np.asarray``) and nothing from the numerics. `records` maps a case number (1-4, see
`CASE_LABELS`) to one rollout record: a dict (or `uvms_jax.simulation.Record`) whose arrays
have time as the leading axis - ``t`` (T,), ``x_d``/``x_E``/``e_E`` (T, 6), ``zeta``,
``zeta_r``, ``tau``, ``d``, ``d_hat`` (T, N), ``delta_hat`` (T,), ``chi_hat`` (T, 2N, N),
``sigma_min`` (T,). Any subset of the four cases may be present; each case keeps one colour
in every figure.

Each ``fig_*`` function builds and returns one `matplotlib.figure.Figure`; `plot_all` writes
all of them as PNG files and returns their paths. Figures are made with the object-oriented
API and an explicit Agg canvas, never through ``pyplot``: nothing is registered with a
figure manager (so nothing accumulates over many calls and nothing has to be closed), and the
process-wide backend is left alone (``matplotlib.use("Agg")`` here would change the backend
of a notebook that imports this module). Importing `uvms_jax` does not import this module.
"""

from __future__ import annotations

import math
import os
import pathlib
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the "3d" projection)

__all__ = [
    "CASE_COLORS",
    "CASE_LABELS",
    "FIGURE_FILES",
    "fig_adaptive",
    "fig_disturbance",
    "fig_disturbance_error",
    "fig_ee_error",
    "fig_ee_path_3d",
    "fig_ee_pose",
    "fig_joint_error",
    "fig_joint_torque",
    "fig_sigma_min",
    "fig_vehicle_error",
    "fig_vehicle_input",
    "fig_vehicle_pose",
    "plot_all",
    "save_figure",
]

#: Legend label of each case (Section 4, Table 4).
CASE_LABELS = {
    1: "Case 1 (PID-ESO)",
    2: "Case 2 (PID-SMC-ESO)",
    3: "Case 3 (PID-SMC-ESO-FPI)",
    4: "Case 4 (ANFTSMC-ESO)",
}
#: One colour per case, the same in every figure (Okabe-Ito, colour-blind safe).
CASE_COLORS = {1: "#CC79A7", 2: "#E69F00", 3: "#009E73", 4: "#0072B2"}
_EXTRA_COLORS = ("#D55E00", "#56B4E9", "#999999", "#F0E442")

#: Coordinates of the vehicle; every other name in `dof_names` is a manipulator joint.
VEHICLE_NAMES = ("x", "y", "z", "phi", "theta", "psi")
_LINEAR = ("x", "y", "z")
_GREEK = {"phi": r"\phi", "theta": r"\theta", "psi": r"\psi"}
_ANGLE_WORDS = {"phi": "roll", "theta": "pitch", "psi": "yaw"}
# Body-frame forces and moments in SNAME/Fossen notation, per vehicle coordinate.
_BODY_INPUT = {
    "x": ("X", "surge force"),
    "y": ("Y", "sway force"),
    "z": ("Z", "heave force"),
    "phi": ("K", "roll moment"),
    "theta": ("M", "pitch moment"),
    "psi": ("N", "yaw moment"),
}
#: End-effector pose components [x, y, z, phi, theta, psi].
EE_NAMES = VEHICLE_NAMES
#: Default window of the zoomed error plot (the evaluation window of Table 5), s.
ZOOM_WINDOW = (10.0, 50.0)
#: The +-0.01 (m or rad) band of Section 4's convergence statements.
BAND = 0.01

_LW = 1.0
_PANEL = (4.0, 2.1)  # inches per subplot (width, height)


# --------------------------------------------------------------------------------------
# Small helpers


def _flat(rec: Any, prefix: str = "") -> dict[str, Any]:
    items = rec._asdict().items() if hasattr(rec, "_asdict") else rec.items()
    out = {}
    for k, v in items:
        if v is None or (isinstance(v, tuple) and not v):  # an empty sub-record, e.g. ()
            continue
        if hasattr(v, "_asdict") or isinstance(v, Mapping):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _as_dict(rec: Any) -> dict[str, np.ndarray]:
    # A record's fields by name: nested records (``aux``, ``controller``) flattened with
    # dots ("aux.d_hat"), each also under its last part ("d_hat") when that is free.
    flat = _flat(rec)
    for k in list(flat):
        short = k.rsplit(".", 1)[-1]
        if short not in flat:
            flat[short] = flat[k]
    return flat


def _normalise(records: Mapping[int, Any]) -> dict[int, dict[str, Any]]:
    if not records:
        raise ValueError("records is empty: pass {case_number: record} for at least one case")
    return {int(c): _as_dict(records[c]) for c in sorted(records)}


def _get(recs: Mapping[int, Mapping[str, Any]], case: int, key: str) -> np.ndarray:
    try:
        return np.asarray(recs[case][key], dtype=float)
    except KeyError:
        raise KeyError(f"record of case {case} has no {key!r} (keys: {sorted(recs[case])})") from None


def _label(case: int) -> str:
    return CASE_LABELS.get(case, f"Case {case}")


def _color(case: int) -> str:
    if case in CASE_COLORS:
        return CASE_COLORS[case]
    return _EXTRA_COLORS[case % len(_EXTRA_COLORS)]


def _sym(name: str, sub: str | None = None) -> str:
    """Mathtext body of a coordinate name, optionally with an extra subscript.

    ``"psi"`` -> ``\\psi``, ``"q3"`` -> ``q_{3}`` (with ``sub="r"``: ``\\psi_{r}``, ``q_{3,r}``);
    names of another form are set upright.
    """
    if name in _GREEK or name in _LINEAR:
        base, idx = _GREEK.get(name, name), None
    else:
        m = re.fullmatch(r"([A-Za-z]+)_?(\d+)", name)
        base, idx = (m[1], m[2]) if m else (r"\mathrm{" + name.replace("_", r"\_") + "}", None)
    subs = ",".join(x for x in (idx, sub) if x)
    return f"{base}_{{{subs}}}" if subs else base


def _tex(name: str) -> str:
    """``"psi"`` -> ``$\\psi$``, ``"q3"`` -> ``$q_{3}$``."""
    return f"${_sym(name)}$"


def _unit(name: str) -> str:
    """Position unit of a coordinate: m for x, y, z; rad for angles and (revolute) joints."""
    return "m" if name in _LINEAR else "rad"


def _input_unit(name: str) -> str:
    return "N" if name in _LINEAR else "N m"


def _accel_unit(name: str) -> str:
    # The lumped disturbance enters as an acceleration: z_dot = nominal_rate + d (Eq. 25).
    return "m/s²" if name in _LINEAR else "rad/s²"


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _split(dof_names: Sequence[str]) -> tuple[list[int], list[int]]:
    vehicle = [i for i, n in enumerate(dof_names) if n in VEHICLE_NAMES]
    joints = [i for i, n in enumerate(dof_names) if n not in VEHICLE_NAMES]
    return vehicle, joints


def _check_width(recs, key: str, n: int) -> None:
    for c in recs:
        a = _get(recs, c, key)
        if a.ndim != 2 or a.shape[1] != n:
            raise ValueError(f"case {c}: {key!r} has shape {a.shape}, expected (T, {n}) for {n} dof_names")


# Fixed margins in inches. A hand-made layout: the constrained-layout engine measures every
# tick label once more before drawing and doubles the time a grid of subplots takes.
_LEFT, _RIGHT, _TOP, _XLABEL = 0.8, 0.15, 0.5, 0.45
_WSPACE, _HSPACE, _LEGEND_ROW = 0.85, 0.3, 0.22


def _grid(n: int, title: str) -> tuple[Figure, list[Any]]:
    """A figure with `n` subplots sharing the time axis, on a grid that grows with `n`.

    1, 2 or 3 columns; only the lowest subplot of each column carries the ``t [s]`` label.
    Call `_legend` last: it reserves the bottom margin for the legend.
    """
    ncols = 1 if n == 1 else (2 if n <= 4 else 3)
    nrows = math.ceil(n / ncols)
    width = _LEFT + _RIGHT + ncols * _PANEL[0] + (ncols - 1) * _WSPACE
    height = _TOP + _XLABEL + 2 * _LEGEND_ROW + nrows * _PANEL[1] + (nrows - 1) * _HSPACE
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    fig.subplots_adjust(
        left=_LEFT / width,
        right=1.0 - _RIGHT / width,
        top=1.0 - _TOP / height,
        bottom=(_XLABEL + 2 * _LEGEND_ROW) / height,
        wspace=_WSPACE / _PANEL[0],
        hspace=_HSPACE / _PANEL[1],
    )
    axes: list[Any] = []
    for i in range(n):
        axes.append(fig.add_subplot(nrows, ncols, i + 1, sharex=axes[0] if axes else None))
    for i, ax in enumerate(axes):
        if i + ncols < n:  # another subplot below: that one carries the label
            ax.tick_params(labelbottom=False)
        else:
            ax.set_xlabel("t [s]", fontsize=9)
        ax.tick_params(labelsize=8)
        ax.yaxis.set_major_locator(MaxNLocator(nbins=5))  # fewer ticks: legible, and ticks
        ax.grid(True, lw=0.4, alpha=0.5)  # dominate the drawing time of a grid of subplots
    axes[0].xaxis.set_major_locator(MaxNLocator(nbins=6))  # shared by all
    fig.suptitle(title, fontsize=11)
    return fig, axes


def _single(title: str, figsize=(6.4, 3.6)) -> tuple[Figure, Any]:
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.grid(True, lw=0.4, alpha=0.5)
    fig.suptitle(title, fontsize=11)
    return fig, ax


def _case_handles(cases: Sequence[int]) -> list[Line2D]:
    return [Line2D([], [], color=_color(c), lw=1.5, label=_label(c)) for c in cases]


def _legend(fig: Figure, handles: Sequence[Line2D]) -> None:
    """A figure legend centred below the subplots."""
    width, height = fig.get_size_inches()
    ncols = max(1, min(len(handles), int(width // 2.0)))
    if fig.get_layout_engine() is not None:
        fig.legend(handles=handles, loc="outside lower center", ncols=ncols, frameon=False, fontsize="small")
        return
    rows = math.ceil(len(handles) / ncols)
    fig.legend(handles=handles, loc="lower center", ncols=ncols, frameon=False, fontsize="small", borderaxespad=0.2)
    fig.subplots_adjust(bottom=(_XLABEL + rows * _LEGEND_ROW + 0.05) / height)


def _shared(recs, key: str) -> bool:
    """Whether every case carries the same `key` array (then it is drawn once)."""
    arrays = [_get(recs, c, key) for c in recs]
    first = arrays[0]
    return all(a.shape == first.shape and np.allclose(a, first, rtol=1e-9, atol=1e-12) for a in arrays[1:])


def _plot_reference(ax, recs, key: str, col: int, shared: bool) -> None:
    """Desired/reference signal: once in black dashed, or per case (dashed, case colour)."""
    cases = list(recs)
    for c in cases[:1] if shared else cases:
        ax.plot(
            _get(recs, c, "t"),
            _get(recs, c, key)[:, col],
            color="k" if shared else _color(c),
            ls="--",
            lw=_LW if shared else 0.8,
            zorder=5,
        )


def _reference_handle(label: str, shared: bool) -> Line2D:
    return Line2D([], [], color="k", ls="--", lw=_LW, label=label if shared else f"{label} (per case, dashed)")


def _band(ax, band: float | None) -> None:
    if band:
        for y in (-band, band):
            ax.axhline(y, color="0.35", ls=":", lw=0.8, zorder=1)


def _band_handle(band: float) -> Line2D:
    return Line2D([], [], color="0.35", ls=":", lw=0.8, label=f"$\\pm${band:g} band")


def _window_mask(t: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    """Eq. (54)'s window (`uvms_jax.simulation.metrics.window_mask`); a run shorter than
    the window shows its last 80 % (the short-run rule of `metrics_window`)."""
    from ..simulation.metrics import window_mask

    mask = np.asarray(window_mask(t, window))
    if not mask.any():
        mask = t > t[0] + 0.2 * (t[-1] - t[0])
    return mask


def _error_grid(
    recs,
    series: Callable[[int], np.ndarray],
    names: Sequence[str],
    ylabels: Sequence[str],
    title: str,
    *,
    band: float | None,
    t_window: tuple[float, float] | None,
) -> Figure:
    """One subplot per column of ``series(case)`` (T, len(names)), all cases overlaid.

    With `t_window`, the x axis is limited to it and each y axis to the symmetric range of
    the data inside it, so steady-state differences between the cases are visible.
    """
    fig, axes = _grid(len(names), title)
    data = {c: (_get(recs, c, "t"), series(c)) for c in recs}
    for j, ax in enumerate(axes):
        _band(ax, band)
        for c, (t, e) in data.items():
            ax.plot(t, e[:, j], color=_color(c), lw=_LW)
        ax.axhline(0.0, color="0.6", lw=0.5, zorder=0)
        ax.set_ylabel(ylabels[j], fontsize=9)
        if t_window is not None:
            peak = 0.0
            for t, e in data.values():
                v = np.abs(e[_window_mask(t, t_window), j])
                v = v[np.isfinite(v)]  # a diverged run's NaN/inf must not set the limits
                if v.size:
                    peak = max(peak, float(v.max()))
            lo = max(t_window[0], min(t[0] for t, _ in data.values()))
            hi = min(t_window[1], max(t[-1] for t, _ in data.values()))
            if hi > lo:
                ax.set_xlim(lo, hi)
            peak = 1.1 * peak if peak > 0 else 1e-6
            ax.set_ylim(-peak, peak)
    _legend(fig, _case_handles(recs) + ([_band_handle(band)] if band else []))
    return fig


# --------------------------------------------------------------------------------------
# Figures


def fig_ee_path_3d(records: Mapping[int, Any]) -> Figure:
    """Figure 5: desired and actual end-effector paths in the earth-fixed (NED) frame.

    **Arguments:**
    - `records`: ``{case: record}`` with ``x_d`` and ``x_E`` (T, 6).

    **Returns:** the figure (z axis inverted so that down is down).
    """
    recs = _normalise(records)
    fig = Figure(figsize=(6.4, 5.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    shared = _shared(recs, "x_d")
    for c in recs:
        p = _get(recs, c, "x_E")[:, :3]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=_color(c), lw=_LW)
        ax.scatter(p[:1, 0], p[:1, 1], p[:1, 2], color=_color(c), s=14, marker="o")
    for c in list(recs)[:1] if shared else recs:
        pd = _get(recs, c, "x_d")[:, :3]
        ax.plot(pd[:, 0], pd[:, 1], pd[:, 2], color="k" if shared else _color(c), ls="--", lw=_LW, zorder=5)
        ax.scatter(pd[:1, 0], pd[:1, 1], pd[:1, 2], color="k", s=14, marker="x")
    ax.invert_zaxis()
    ax.set_xlabel("$x_E$ (north) [m]")
    ax.set_ylabel("$y_E$ (east) [m]")
    ax.set_zlabel("$z_E$ (down) [m]")
    fig.suptitle("Fig. 5 - End-effector trajectory, desired vs actual (NED frame)")
    extra = [
        _reference_handle("Desired $x_d$", shared),
        Line2D([], [], color="0.3", marker="o", ls="none", ms=4, label="start (actual)"),
        Line2D([], [], color="k", marker="x", ls="none", ms=5, label="start (desired)"),
    ]
    _legend(fig, _case_handles(recs) + extra)
    return fig


def _ee_ylabel(j: int, error: bool = False) -> str:
    """``$x_E$ [m]``, ``$\\psi_E$ (yaw) [rad]``; with `error`, ``$e_x$ [m]`` and so on."""
    name = EE_NAMES[j]
    sym = _GREEK.get(name, name)
    word = f" ({_ANGLE_WORDS[name]})" if name in _ANGLE_WORDS else ""
    return (f"$e_{{{sym}}}$" if error else f"${sym}_E$") + word + f" [{_unit(name)}]"


def fig_ee_pose(records: Mapping[int, Any]) -> Figure:
    """Figures 6-11: desired and actual end-effector position and orientation angles.

    **Arguments:**
    - `records`: ``{case: record}`` with ``t``, ``x_d`` and ``x_E``.

    **Returns:** the figure, six subplots [x, y, z, phi, theta, psi].
    """
    recs = _normalise(records)
    fig, axes = _grid(6, "Figs. 6-11 - End-effector pose, desired vs actual")
    shared = _shared(recs, "x_d")
    for j, ax in enumerate(axes):
        for c in recs:
            ax.plot(_get(recs, c, "t"), _get(recs, c, "x_E")[:, j], color=_color(c), lw=_LW)
        _plot_reference(ax, recs, "x_d", j, shared)
        ax.set_ylabel(_ee_ylabel(j), fontsize=9)
    _legend(fig, _case_handles(recs) + [_reference_handle("Desired $x_d$", shared)])
    return fig


def fig_ee_error(records: Mapping[int, Any], *, band: float | None = BAND, t_window: tuple[float, float] | None = None) -> Figure:
    """Figures 12-17: end-effector pose errors ``e_E = x_E - x_d`` (angles wrapped).

    **Arguments:**
    - `records`: ``{case: record}`` with ``t`` and ``e_E``.
    - `band`: half-width of the dotted band (m or rad); None for none.
    - `t_window`: ``(t0, t1)`` to zoom into (e.g. `ZOOM_WINDOW` for the steady state), with
      tight symmetric y limits; None for the whole run.

    **Returns:** the figure, six subplots.
    """
    recs = _normalise(records)
    title = "Figs. 12-17 - End-effector pose errors $e_E = x_E - x_d$"
    if t_window is not None:
        title += f" (zoom, t in [{t_window[0]:g}, {t_window[1]:g}] s)"
    labels = [_ee_ylabel(j, error=True) for j in range(6)]
    return _error_grid(recs, lambda c: _get(recs, c, "e_E"), EE_NAMES, labels, title, band=band, t_window=t_window)


def fig_vehicle_pose(records: Mapping[int, Any], *, dof_names: Sequence[str]) -> Figure:
    """Figures 18-21: vehicle coordinates ``zeta`` vs the CLIKA reference ``zeta_r``.

    **Arguments:**
    - `records`: ``{case: record}`` with ``t``, ``zeta`` and ``zeta_r`` (T, N).
    - `dof_names`: the N coordinate names; those in `VEHICLE_NAMES` are plotted.

    **Returns:** the figure, one subplot per vehicle coordinate.
    """
    recs = _normalise(records)
    idx, _ = _split(dof_names)
    _check_width(recs, "zeta", len(dof_names))
    if not idx:
        raise ValueError(f"no vehicle coordinate among dof_names={tuple(dof_names)}")
    fig, axes = _grid(len(idx), "Figs. 18-21 - Vehicle position and attitude, reference vs actual")
    shared = _shared(recs, "zeta_r")
    for ax, i in zip(axes, idx):
        for c in recs:
            ax.plot(_get(recs, c, "t"), _get(recs, c, "zeta")[:, i], color=_color(c), lw=_LW)
        _plot_reference(ax, recs, "zeta_r", i, shared)
        ax.set_ylabel(f"{_tex(dof_names[i])} [{_unit(dof_names[i])}]", fontsize=9)
    _legend(fig, _case_handles(recs) + [_reference_handle(r"Reference $\zeta_r$", shared)])
    return fig


def _tracking_error(recs, c: int, idx: Sequence[int], names: Sequence[str]) -> np.ndarray:
    e = _get(recs, c, "zeta")[:, idx] - _get(recs, c, "zeta_r")[:, idx]
    ang = [k for k, i in enumerate(idx) if names[i] in _GREEK]  # vehicle angles: wrap
    if ang:
        e[:, ang] = _wrap(e[:, ang])
    return e


def fig_vehicle_error(
    records: Mapping[int, Any],
    *,
    dof_names: Sequence[str],
    band: float | None = BAND,
    t_window: tuple[float, float] | None = None,
) -> Figure:
    """Figures 22-25: vehicle tracking errors ``zeta - zeta_r`` (angles wrapped).

    **Arguments:**
    - `records`, `dof_names`: as `fig_vehicle_pose`.
    - `band`, `t_window`: as `fig_ee_error`.

    **Returns:** the figure, one subplot per vehicle coordinate.
    """
    recs = _normalise(records)
    idx, _ = _split(dof_names)
    _check_width(recs, "zeta", len(dof_names))
    if not idx:
        raise ValueError(f"no vehicle coordinate among dof_names={tuple(dof_names)}")
    names = [dof_names[i] for i in idx]
    labels = [f"${_sym(n)} - {_sym(n, 'r')}$ [{_unit(n)}]" for n in names]
    title = r"Figs. 22-25 - Vehicle tracking errors $\zeta - \zeta_r$"
    return _error_grid(recs, lambda c: _tracking_error(recs, c, idx, dof_names), names, labels, title, band=band, t_window=t_window)


def fig_joint_error(
    records: Mapping[int, Any],
    *,
    dof_names: Sequence[str],
    band: float | None = BAND,
    t_window: tuple[float, float] | None = None,
) -> Figure:
    """Figures S15-S20: manipulator joint tracking errors ``q - q_r``.

    **Arguments:**
    - `records`, `dof_names`: as `fig_vehicle_pose`; the names not in `VEHICLE_NAMES` are
      the joints.
    - `band`, `t_window`: as `fig_ee_error`.

    **Returns:** the figure, one subplot per joint.
    """
    recs = _normalise(records)
    _, idx = _split(dof_names)
    _check_width(recs, "zeta", len(dof_names))
    if not idx:
        raise ValueError(f"no joint coordinate among dof_names={tuple(dof_names)}")
    names = [dof_names[i] for i in idx]
    labels = [f"${_sym(n)} - {_sym(n, 'r')}$ [{_unit(n)}]" for n in names]
    title = r"Figs. S15-S20 - Joint tracking errors $q - q_r$"
    return _error_grid(recs, lambda c: _tracking_error(recs, c, idx, dof_names), names, labels, title, band=band, t_window=t_window)


def _input_grid(recs, idx: Sequence[int], dof_names: Sequence[str], title: str, labels: Sequence[str]) -> Figure:
    fig, axes = _grid(len(idx), title)
    for ax, i, label in zip(axes, idx, labels):
        for c in recs:
            ax.plot(_get(recs, c, "t"), _get(recs, c, "tau")[:, i], color=_color(c), lw=_LW)
        ax.set_ylabel(label, fontsize=9)
    _legend(fig, _case_handles(recs))
    return fig


def fig_vehicle_input(records: Mapping[int, Any], *, dof_names: Sequence[str]) -> Figure:
    """Figures 26-29: body-frame forces and moments on the vehicle.

    **Arguments:**
    - `records`: ``{case: record}`` with ``t`` and ``tau`` (T, N), body frame.
    - `dof_names`: the N coordinate names; the vehicle ones select the columns.

    **Returns:** the figure, one subplot per vehicle coordinate.
    """
    recs = _normalise(records)
    idx, _ = _split(dof_names)
    _check_width(recs, "tau", len(dof_names))
    if not idx:
        raise ValueError(f"no vehicle coordinate among dof_names={tuple(dof_names)}")
    labels = []
    for i in idx:
        sym, word = _BODY_INPUT[dof_names[i]]
        labels.append(f"${sym}$ ({word}) [{_input_unit(dof_names[i])}]")
    return _input_grid(recs, idx, dof_names, "Figs. 26-29 - Vehicle control inputs (body frame)", labels)


def fig_joint_torque(records: Mapping[int, Any], *, dof_names: Sequence[str]) -> Figure:
    """Figures S33-S38: manipulator joint torques.

    **Arguments:**
    - `records`, `dof_names`: as `fig_vehicle_input`; the joint columns are plotted.

    **Returns:** the figure, one subplot per joint.
    """
    recs = _normalise(records)
    _, idx = _split(dof_names)
    _check_width(recs, "tau", len(dof_names))
    if not idx:
        raise ValueError(f"no joint coordinate among dof_names={tuple(dof_names)}")
    labels = [f"$\\tau_{{{_sym(dof_names[i])}}}$ [{_input_unit(dof_names[i])}]" for i in idx]
    return _input_grid(recs, idx, dof_names, "Figs. S33-S38 - Joint torques of the manipulator", labels)


def fig_disturbance(records: Mapping[int, Any], *, dof_names: Sequence[str], case: int | None = None) -> Figure:
    """Figures 30-31 (S39-S44 for cases 1-3): lumped disturbance ``d`` and ESO estimate ``d_hat``.

    **Arguments:**
    - `records`: ``{case: record}`` with ``t``, ``d`` and ``d_hat`` (T, N).
    - `dof_names`: the N coordinate names.
    - `case`: which case to show; default the highest present (case 4 when run).

    **Returns:** the figure, one subplot per coordinate: d solid black, d_hat dashed in the
    case colour.
    """
    recs = _normalise(records)
    c = max(recs) if case is None else int(case)
    if c not in recs:
        raise KeyError(f"case {c} not in records (present: {sorted(recs)})")
    _check_width({c: recs[c]}, "d", len(dof_names))
    t, d, d_hat = _get(recs, c, "t"), _get(recs, c, "d"), _get(recs, c, "d_hat")
    fig, axes = _grid(len(dof_names), f"Figs. 30-31 - Lumped disturbance $d$ and ESO estimate $\\hat{{d}}$, {_label(c)}")
    for k, (ax, name) in enumerate(zip(axes, dof_names)):
        ax.plot(t, d[:, k], color="k", lw=_LW)
        ax.plot(t, d_hat[:, k], color=_color(c), ls="--", lw=_LW)
        ax.set_ylabel(f"$d_{{{k + 1}}}, \\hat{{d}}_{{{k + 1}}}$ ({name}) [{_accel_unit(name)}]", fontsize=9)
    handles = [
        Line2D([], [], color="k", lw=1.5, label="$d$ (true)"),
        Line2D([], [], color=_color(c), ls="--", lw=1.5, label=f"$\\hat{{d}}$ (ESO), {_label(c)}"),
    ]
    _legend(fig, handles)
    return fig


def fig_disturbance_error(records: Mapping[int, Any], *, dof_names: Sequence[str], t_window: tuple[float, float] | None = None) -> Figure:
    """Disturbance estimation errors ``d - d_hat`` of all cases (Table 7's signal).

    **Arguments:**
    - `records`, `dof_names`: as `fig_disturbance`.
    - `t_window`: as `fig_ee_error`.

    **Returns:** the figure, one subplot per coordinate.
    """
    recs = _normalise(records)
    _check_width(recs, "d", len(dof_names))
    labels = [f"$d_{{{k + 1}}} - \\hat{{d}}_{{{k + 1}}}$ ({n}) [{_accel_unit(n)}]" for k, n in enumerate(dof_names)]
    title = r"Disturbance estimation errors $d - \hat{d}$ (cf. Table 7)"
    return _error_grid(recs, lambda c: _get(recs, c, "d") - _get(recs, c, "d_hat"), dof_names, labels, title, band=None, t_window=t_window)


def fig_adaptive(records: Mapping[int, Any]) -> Figure:
    """Adaptive parameters: ``delta_hat`` (Eqs. 31, 44, 48) and ``||chi_hat||_F`` (Eqs. 37, 51).

    **Arguments:**
    - `records`: ``{case: record}`` with ``t``, ``delta_hat`` (T,) and ``chi_hat`` (T, 2N, N).

    **Returns:** the figure, two subplots.
    """
    recs = _normalise(records)
    fig, (ax1, ax2) = _grid(2, r"Adaptive parameters $\hat{\delta}$ and $\hat{\chi}$")
    for c in recs:
        t = _get(recs, c, "t")
        ax1.plot(t, _get(recs, c, "delta_hat").reshape(len(t)), color=_color(c), lw=_LW)
        chi = _get(recs, c, "chi_hat").reshape(len(t), -1)
        ax2.plot(t, np.linalg.norm(chi, axis=1), color=_color(c), lw=_LW)
    # delta_hat bounds ||d - d_hat||_1, an acceleration; chi_hat maps [s; int sig(s)^a4] to one.
    ax1.set_ylabel(r"$\hat{\delta}$ [m/s², rad/s²]", fontsize=9)
    ax2.set_ylabel(r"$\|\hat{\chi}\|_F$ [1/s, mixed]", fontsize=9)
    _legend(fig, _case_handles(recs))
    return fig


def fig_sigma_min(records: Mapping[int, Any]) -> Figure:
    """Smallest singular value of the end-effector Jacobian J_E (CLIKA conditioning).

    **Arguments:**
    - `records`: ``{case: record}`` with ``t`` and ``sigma_min`` (T,).

    **Returns:** the figure.
    """
    recs = _normalise(records)
    fig, ax = _single(r"Smallest singular value of $J_E$ (CLIKA conditioning)", figsize=(6.4, 3.8))
    for c in recs:
        t = _get(recs, c, "t")
        ax.plot(t, _get(recs, c, "sigma_min").reshape(len(t)), color=_color(c), lw=_LW)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\sigma_{\min}(J_E)$ [mixed: m, rad]", fontsize=9)
    _legend(fig, _case_handles(recs))
    return fig


# --------------------------------------------------------------------------------------
# Writing files

#: File name of each figure written by `plot_all`, in order.
FIGURE_FILES = (
    "fig05_ee_path_3d.png",
    "fig06_11_ee_pose.png",
    "fig12_17_ee_error.png",
    "fig12_17_ee_error_zoom.png",
    "fig18_21_vehicle_pose.png",
    "fig22_25_vehicle_error.png",
    "figS_joint_error.png",
    "fig26_29_vehicle_input.png",
    "figS_joint_torque.png",
    "fig30_31_disturbance.png",
    "figS_disturbance_error.png",
    "figS_adaptive.png",
    "figS_sigma_min.png",
)


def save_figure(fig: Figure, path: str | pathlib.Path, *, dpi: int = 120) -> pathlib.Path:
    """Write `fig` as an image (format from the suffix) and release its artists.

    **Arguments:**
    - `fig`: a figure from one of the ``fig_*`` functions.
    - `path`: output file; its folder is created if needed.
    - `dpi`: resolution.

    **Returns:** the path written.
    """
    from ..files import ResultWriteError

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # zlib level 1: PNG encoding otherwise takes a sixth of the time, for files ~1.3x smaller.
    extra = {"pil_kwargs": {"compress_level": 1}} if path.suffix.lower() == ".png" else {}
    # Written to a temporary file in the same folder, then renamed: no half-written figure.
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}{path.suffix}")
    try:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or None, **extra)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise ResultWriteError(f"{path}: not written ({e.strerror or e})") from e
    finally:
        fig.clear()  # break the figure <-> artist cycles now rather than at the next GC
    return path


def plot_all(
    records: Mapping[int, Any],
    out_dir: str | pathlib.Path,
    *,
    dof_names: Sequence[str],
    dpi: int = 120,
    window: tuple[float, float] = ZOOM_WINDOW,
) -> list[pathlib.Path]:
    """Write every figure of Section 4 for the cases present in `records` as PNG files.

    **Arguments:**
    - `records`: ``{case_number: record}`` for any subset of cases 1-4; a record is a dict
      of NumPy arrays (or a `Record`) with the keys listed in this module's docstring.
    - `out_dir`: folder for the files (created if needed).
    - `dof_names`: names of the N generalised coordinates, e.g.
      ``("x", "y", "z", "psi", "q1", ..., "q6")``; names in `VEHICLE_NAMES` are the
      vehicle's, the others the manipulator's joints.
    - `dpi`: resolution.
    - `window`: (t0, t1) of the zoomed end-effector error figure (the metrics window).

    **Returns:** the paths written, in the order of `FIGURE_FILES`; the joint figures are
    skipped when `dof_names` has no joint, the vehicle ones when it has no vehicle coordinate.
    """
    recs = _normalise(records)
    dof_names = tuple(dof_names)
    vehicle, joints = _split(dof_names)
    for key in ("zeta", "zeta_r", "tau", "d", "d_hat"):  # fail before drawing anything
        _check_width(recs, key, len(dof_names))
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    builders: dict[str, Callable[[], Figure]] = {
        "fig05_ee_path_3d.png": lambda: fig_ee_path_3d(recs),
        "fig06_11_ee_pose.png": lambda: fig_ee_pose(recs),
        "fig12_17_ee_error.png": lambda: fig_ee_error(recs),
        "fig12_17_ee_error_zoom.png": lambda: fig_ee_error(recs, t_window=tuple(window)),
        "fig18_21_vehicle_pose.png": lambda: fig_vehicle_pose(recs, dof_names=dof_names),
        "fig22_25_vehicle_error.png": lambda: fig_vehicle_error(recs, dof_names=dof_names),
        "figS_joint_error.png": lambda: fig_joint_error(recs, dof_names=dof_names),
        "fig26_29_vehicle_input.png": lambda: fig_vehicle_input(recs, dof_names=dof_names),
        "figS_joint_torque.png": lambda: fig_joint_torque(recs, dof_names=dof_names),
        "fig30_31_disturbance.png": lambda: fig_disturbance(recs, dof_names=dof_names),
        "figS_disturbance_error.png": lambda: fig_disturbance_error(recs, dof_names=dof_names),
        "figS_adaptive.png": lambda: fig_adaptive(recs),
        "figS_sigma_min.png": lambda: fig_sigma_min(recs),
    }
    skip = set()
    if not vehicle:
        skip |= {"fig18_21_vehicle_pose.png", "fig22_25_vehicle_error.png", "fig26_29_vehicle_input.png"}
    if not joints:
        skip |= {"figS_joint_error.png", "figS_joint_torque.png"}
    written = []
    for name in FIGURE_FILES:
        if name not in skip:
            written.append(save_figure(builders[name](), out / name, dpi=dpi))
    return written


#: Files of `plot_actuators`.
ACTUATOR_FIGURE_FILES = ("figA_thrust.png", "figA_joint_motor_torque.png")


def _series_with_limits(recs, key: str, lo, hi, title: str, ylabel, limit_label: str) -> Figure:
    """One subplot per column of `key` over time, every case, with the column's limits."""
    cases = sorted(recs)
    n = _get(recs, cases[0], key).shape[1]
    fig, axes = _grid(n, title)
    lo, hi = np.broadcast_to(np.asarray(lo, float), (n,)), np.broadcast_to(np.asarray(hi, float), (n,))
    for i, ax in enumerate(axes):
        for c in cases:
            ax.plot(_get(recs, c, "t"), _get(recs, c, key)[:, i], color=_color(c), lw=0.9)
        for lim in (lo[i], hi[i]):
            ax.axhline(lim, color="k", ls="--", lw=0.8)
        ax.set_ylabel(ylabel(i), fontsize=9)
    _legend(fig, _case_handles(cases) + [Line2D([], [], color="k", ls="--", lw=0.8, label=limit_label)])
    return fig


def fig_thrust(records: Mapping[int, Any], thrust_min, thrust_max) -> Figure:
    """Thrust of each thruster over time with its forward and reverse limits (N)."""
    return _series_with_limits(
        _normalise(records),
        "actuator.thrusters.thrust",
        thrust_min,
        thrust_max,
        "Thrust of each thruster, with its limits",
        lambda i: f"$u_{{{i + 1}}}$ [N]",
        "thrust limits",
    )


def fig_motor_torque(records: Mapping[int, Any], torque_min, torque_max, *, dof_names: Sequence[str]) -> Figure:
    """Delivered joint torque of each motor over time with its limits (N m)."""
    _, joints = _split(tuple(dof_names))
    return _series_with_limits(
        _normalise(records),
        "actuator.motors.torque",
        torque_min,
        torque_max,
        "Joint motor torques, with their limits",
        lambda i: f"{_tex(dof_names[joints[i]])} torque [N m]",
        "torque limits",
    )


def plot_actuators(records: Mapping[int, Any], actuator_params, out_dir, *, dof_names: Sequence[str], dpi: int = 120) -> list[pathlib.Path]:
    """Write the actuator figures (`ACTUATOR_FIGURE_FILES`): thrusts and joint-motor
    torques over time with their limits, for records of `uvms_jax.actuators.thrusters_and_motors`.

    **Arguments:** `records`: ``{case: record}`` holding ``actuator.thrusters.thrust`` and
    ``actuator.motors.torque``; `actuator_params`: the `UVMSActuatorParams` (the limits).

    **Returns:** the paths written.
    """
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    th, mo = actuator_params.thrusters, actuator_params.motors
    return [
        save_figure(fig_thrust(records, th.thrust_min, th.thrust_max), out / ACTUATOR_FIGURE_FILES[0], dpi=dpi),
        save_figure(fig_motor_torque(records, mo.torque_min, mo.torque_max, dof_names=dof_names), out / ACTUATOR_FIGURE_FILES[1], dpi=dpi),
    ]
