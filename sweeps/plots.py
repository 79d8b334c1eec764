"""Figures of a sweep, from NumPy columns only (the numerics are not imported here).

Made with the object-oriented API on an explicit Agg canvas (no ``pyplot``, the process-wide
backend is left alone), as ``uvms_jax.plotting`` does.

- ``sweep_ee_errors.png``: per-case box plots of the RMS end-effector errors (Table 5).
- ``sweep_failure_rate.png``: failure rate against the current speed and against the
  disturbance severity (the mean amplitude scale of the external disturbance).
- ``sweep_error_cdf.png``: empirical CDFs of the position and orientation error norms.
- ``sweep_paths.png`` (with path keys, `sweeps.paths`): the RMS position and orientation
  error norms of every member against each drawn parameter, one column per key.
- With a gain grid instead: ``sweep_grid_heatmap.png`` (two gains varied: the median RMS
  position and orientation error norms at every grid point, one row per case) or
  ``sweep_grid_lines.png`` (one gain varied).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = [
    "fig_ee_errors",
    "fig_error_cdf",
    "fig_failure_rate",
    "fig_grid_heatmap",
    "fig_grid_lines",
    "fig_paths",
    "path_keys",
    "plot_sweep",
]

_COLORS = {1: "tab:blue", 2: "tab:orange", 3: "tab:green", 4: "tab:red"}
_EE = (("x", "m"), ("y", "m"), ("z", "m"), ("phi", "rad"), ("theta", "rad"), ("psi", "rad"))


def _figure(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _ok(c):
    return ~np.asarray(c["diverged"], bool)


def fig_ee_errors(per_scenario: dict, window=None):
    """Box plots of E_x..E_psi per case over the members that did not diverge."""
    fig = _figure(12, 6.5)
    axes = fig.subplots(2, 3)
    cases = list(per_scenario)
    for ax, (k, unit) in zip(axes.flat, _EE):
        data = [np.asarray(per_scenario[c][f"E_{k}"])[_ok(per_scenario[c])] for c in cases]
        keep = [i for i, d in enumerate(data) if len(d)]
        if keep:
            bp = ax.boxplot([data[i] for i in keep], positions=[i + 1 for i in keep], widths=0.6, patch_artist=True)
            for patch, i in zip(bp["boxes"], keep):
                patch.set_facecolor(_COLORS.get(cases[i], "0.7"))
                patch.set_alpha(0.6)
        ax.set_xticks(range(1, len(cases) + 1), [f"case {c}" for c in cases])
        ax.set_ylabel(f"RMS error E_{k} ({unit})")
        ax.set_title(f"E_{k}")
        if keep and min(d.min() for d in data if len(d)) > 0:
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    n = len(next(iter(per_scenario.values()))["index"])
    w = "" if window is None else f" over ({window[0]:g}, {window[1]:g}] s"
    fig.suptitle(f"RMS end-effector errors{w}, {n} random scenarios (diverged members left out)")
    return fig


def _bin_rate(x, failed, n_bins):
    x = np.asarray(x, float)
    lo, hi = float(np.min(x)), float(np.max(x))
    if hi <= lo:
        hi = lo + 1e-12
    edges = np.linspace(lo, hi, n_bins + 1)
    which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, n_bins - 1)
    centers = 0.5 * (edges[1:] + edges[:-1])
    rate = np.full(n_bins, np.nan)
    count = np.zeros(n_bins, int)
    for b in range(n_bins):
        m = which == b
        count[b] = m.sum()
        if count[b]:
            rate[b] = np.mean(failed[m])
    return centers, rate, count, edges


def fig_failure_rate(per_scenario: dict, n_bins: int | None = None):
    """Failure rate per case against the current speed and the disturbance severity, the
    members binned into equal-width bins of each scalar."""
    fig = _figure(11, 4.5)
    axes = fig.subplots(1, 2)
    n = len(next(iter(per_scenario.values()))["index"])
    n_bins = n_bins or int(np.clip(n // 6, 2, 10))
    for ax, (col, label) in zip(
        axes,
        (("current_speed", "current speed (m/s)"), ("disturbance_severity", "disturbance amplitude scale (mean over components, -)")),
    ):
        for case, c in per_scenario.items():
            centers, rate, count, _ = _bin_rate(c[col], np.asarray(c["diverged"], float), n_bins)
            ax.plot(
                centers,
                100 * rate,
                "o-",
                color=_COLORS.get(case, None),
                label=f"case {case} ({100 * np.mean(c['diverged']):.1f} % overall)",
            )
            for x, y, k in zip(centers, rate, count):
                if k:
                    ax.annotate(f"n={k}", (x, 100 * y), textcoords="offset points", xytext=(0, 6), ha="center", fontsize=7)
        ax.set_xlabel(label)
        ax.set_ylabel("failure rate (%)")
        ax.set_ylim(-3, 103)
        ax.set_title(f"failure rate against {col.replace('_', ' ')} ({n_bins} bins)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Divergence (non-finite or out-of-range state) over {n} random scenarios")
    return fig


def fig_error_cdf(per_scenario: dict, window=None):
    """Empirical CDFs of the RMS position error norm sqrt(E_x^2 + E_y^2 + E_z^2) (m) and
    orientation error norm (rad) per case (diverged members left out)."""
    fig = _figure(11, 4.5)
    axes = fig.subplots(1, 2)
    for ax, (keys, label) in zip(
        axes,
        ((("x", "y", "z"), "RMS position error norm (m)"), (("phi", "theta", "psi"), "RMS orientation error norm (rad)")),
    ):
        for case, c in per_scenario.items():
            ok = _ok(c)
            v = np.sqrt(sum(np.asarray(c[f"E_{k}"])[ok] ** 2 for k in keys))
            if not len(v):
                continue
            v = np.sort(v)
            ax.step(
                np.r_[v[0], v],
                np.r_[0.0, np.arange(1, len(v) + 1) / len(v)],
                where="post",
                color=_COLORS.get(case, None),
                label=f"case {case} (n = {len(v)})",
            )
        ax.set_xlabel(label)
        ax.set_ylabel("fraction of scenarios (-)")
        if ax.has_data() and all(np.all(line.get_xdata() > 0) for line in ax.get_lines()):
            ax.set_xscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"CDF of the {label.split(' (')[0]}")
    w = "" if window is None else f" over ({window[0]:g}, {window[1]:g}] s"
    fig.suptitle(f"Empirical CDFs of the end-effector errors{w}")
    return fig


def _norms(c):
    ok = _ok(c)
    pos = np.sqrt(sum(np.asarray(c[f"E_{k}"], float) ** 2 for k in ("x", "y", "z")))
    ori = np.sqrt(sum(np.asarray(c[f"E_{k}"], float) ** 2 for k in ("phi", "theta", "psi")))
    return np.where(ok, pos, np.nan), np.where(ok, ori, np.nan)


def _grid_medians(c, n_points):
    """Per grid point: median position / orientation error norm over the members that did
    not diverge (NaN where all diverged) and the failure fraction."""
    pos, ori = _norms(c)
    g = np.asarray(c["grid_point"])
    med = lambda v, k: float(np.nanmedian(v[g == k])) if np.any(np.isfinite(v[g == k])) else np.nan
    fail = np.asarray([np.mean(~_ok(c)[g == k]) for k in range(n_points)])
    return np.asarray([med(pos, k) for k in range(n_points)]), np.asarray([med(ori, k) for k in range(n_points)]), fail


def fig_grid_heatmap(per_scenario: dict, grid: dict, window=None):
    """Heat maps of the median RMS position and orientation error norms over a grid of two
    gains (one row per case); cells where every member diverged are marked."""
    (n1, v1), (n2, v2) = list(grid.items())
    x, y = np.unique(np.asarray(v1)), np.unique(np.asarray(v2))
    cases = list(per_scenario)
    fig = _figure(11, 4.2 * len(cases))
    axes = np.atleast_2d(fig.subplots(len(cases), 2, squeeze=False))
    n_points = len(v1)
    for row, case in zip(axes, cases):
        pos, ori, fail = _grid_medians(per_scenario[case], n_points)
        for ax, vals, label in ((row[0], pos, "position error norm (m)"), (row[1], ori, "orientation error norm (rad)")):
            img = np.full((len(y), len(x)), np.nan)
            failed = np.zeros((len(y), len(x)), bool)
            for k in range(n_points):
                i, j = np.searchsorted(y, v2[k]), np.searchsorted(x, v1[k])
                img[i, j] = vals[k]
                failed[i, j] = fail[k] == 1.0
            finite = img[np.isfinite(img)]
            data = np.log10(img) if finite.size and finite.min() > 0 else img
            im = ax.imshow(data, origin="lower", aspect="auto", cmap="viridis")
            cb = fig.colorbar(im, ax=ax)
            cb.set_label(("log10 " if data is not img else "") + label)
            for i in range(len(y)):
                for j in range(len(x)):
                    txt = "diverged" if failed[i, j] else ("" if not np.isfinite(img[i, j]) else f"{img[i, j]:.3g}")
                    ax.text(j, i, txt, ha="center", va="center", fontsize=7, color="w")
            ax.set_xticks(range(len(x)), [f"{v:.3g}" for v in x])
            ax.set_yticks(range(len(y)), [f"{v:.3g}" for v in y])
            ax.set_xlabel(f"gain {n1}")
            ax.set_ylabel(f"gain {n2}")
            ax.set_title(f"case {case}: median RMS {label}")
    w = "" if window is None else f" over ({window[0]:g}, {window[1]:g}] s"
    fig.suptitle(f"Gain grid {n1} x {n2}: median RMS end-effector errors{w}")
    return fig


def fig_grid_lines(per_scenario: dict, grid: dict, window=None):
    """Median RMS position and orientation error norms against the one gain of a grid."""
    ((name, vals),) = list(grid.items())
    fig = _figure(11, 4.5)
    axes = fig.subplots(1, 2)
    for case, c in per_scenario.items():
        pos, ori, _ = _grid_medians(c, len(vals))
        for ax, v in zip(axes, (pos, ori)):
            ax.plot(vals, v, "o-", color=_COLORS.get(case, None), label=f"case {case}")
    for ax, label in zip(axes, ("position error norm (m)", "orientation error norm (rad)")):
        ax.set_xlabel(f"gain {name}")
        ax.set_ylabel(f"median RMS {label}")
        if np.all(np.asarray(vals) > 0) and np.max(vals) / np.min(vals) > 20:
            ax.set_xscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    w = "" if window is None else f" over ({window[0]:g}, {window[1]:g}] s"
    fig.suptitle(f"Gain {name}: median RMS end-effector errors{w}")
    return fig


def path_keys(c: dict) -> dict:
    """``{key: (M,) values}`` of the path draws among the columns `c`: a key drawn per
    leaf as it is, one drawn per element as the mean over its elements (``key[j]`` columns)."""
    out, elems = {}, {}
    for name, v in c.items():
        if "." not in name or name.startswith("E_"):
            continue
        head, sep, _ = name.partition("[")
        if sep:
            elems.setdefault(head, []).append(np.asarray(v, float))
        else:
            out[name] = np.asarray(v, float)
    out.update({f"mean of {k}[j]": np.mean(v, axis=0) for k, v in elems.items()})
    return out


def fig_paths(per_scenario: dict, units: dict | None = None, window=None):
    """The RMS position error norm (m, top) and orientation error norm (rad, bottom) of
    every member that did not diverge against each path key's draw (`path_keys`), per case."""
    keys = list(path_keys(next(iter(per_scenario.values()))))
    units = units or {}
    fig = _figure(max(7.0, 4.2 * len(keys) + 1), 7)
    axes = np.asarray(fig.subplots(2, len(keys), squeeze=False))
    for j, key in enumerate(keys):
        base = key.removeprefix("mean of ").removesuffix("[j]")
        unit = units.get(key, units.get(base))
        for case, c in per_scenario.items():
            x = path_keys(c)[key]
            for ax, y in zip(axes[:, j], _norms(c)):
                ax.plot(x, y, "o", ms=4, alpha=0.7, color=_COLORS.get(case, None), label=f"case {case}")
        for ax, label in zip(axes[:, j], ("RMS position error norm (m)", "RMS orientation error norm (rad)")):
            ax.set_xlabel(f"{key}" + (f" ({unit})" if unit else ""))
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
    n = len(next(iter(per_scenario.values()))["index"])
    w = "" if window is None else f" over ({window[0]:g}, {window[1]:g}] s"
    fig.suptitle(f"End-effector errors{w}\nagainst the drawn parameters, {n} scenarios")
    return fig


def _save(fig, path: Path) -> Path:
    """Write a figure atomically (`uvms_jax.plotting.save_figure`) and close it."""
    import matplotlib.pyplot as plt

    from uvms_jax.plotting import save_figure

    try:
        return save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)


def plot_sweep(per_scenario: dict, out, window=None, grid=None, summary=None, units=None) -> list:
    """Write the sweep figures into `out`; returns their paths. Without a grid: the three
    scenario figures (and `fig_paths` when there are path keys; `units`: column -> unit);
    with a `grid` (``{gain: (G,) values per grid point}``) of two gains the heat map, of
    one gain the line plot, of more none."""
    out = Path(out)
    if grid is None:
        figs = (
            ("sweep_ee_errors.png", lambda: fig_ee_errors(per_scenario, window)),
            ("sweep_failure_rate.png", lambda: fig_failure_rate(per_scenario)),
            ("sweep_error_cdf.png", lambda: fig_error_cdf(per_scenario, window)),
        )
        if path_keys(next(iter(per_scenario.values()))):
            figs += (("sweep_paths.png", lambda: fig_paths(per_scenario, units, window)),)
    elif len(grid) == 2:
        figs = (("sweep_grid_heatmap.png", lambda: fig_grid_heatmap(per_scenario, grid, window)),)
    elif len(grid) == 1:
        figs = (("sweep_grid_lines.png", lambda: fig_grid_lines(per_scenario, grid, window)),)
    else:
        figs = ()
    return [_save(make(), out / name) for name, make in figs]
