"""Figures of a sweep, from NumPy columns only (the numerics are not imported here).

Made with the object-oriented API on an explicit Agg canvas (no ``pyplot``, the process-wide
backend is left alone), as ``uvms_jax.plotting`` does.

- ``sweep_ee_errors.png``: per-case box plots of the RMS end-effector errors (Table 5).
- ``sweep_failure_rate.png``: failure rate against the current speed and against the
  disturbance severity (the mean amplitude scale of the external disturbance).
- ``sweep_error_cdf.png``: empirical CDFs of the position and orientation error norms.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_sweep", "fig_ee_errors", "fig_failure_rate", "fig_error_cdf"]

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
            centers, rate, count, edges = _bin_rate(c[col], np.asarray(c["diverged"], float), n_bins)
            ax.plot(centers, 100 * rate, "o-", color=_COLORS.get(case, None), label=f"case {case} ({100 * np.mean(c['diverged']):.1f} % overall)")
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
            ax.step(np.r_[v[0], v], np.r_[0.0, np.arange(1, len(v) + 1) / len(v)], where="post", color=_COLORS.get(case, None), label=f"case {case} (n = {len(v)})")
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


def plot_sweep(per_scenario: dict, out, window=None) -> list:
    """Write the three sweep figures into `out`; returns their paths."""
    out = Path(out)
    files = []
    for name, fig in (
        ("sweep_ee_errors.png", fig_ee_errors(per_scenario, window)),
        ("sweep_failure_rate.png", fig_failure_rate(per_scenario)),
        ("sweep_error_cdf.png", fig_error_cdf(per_scenario, window)),
    ):
        path = out / name
        tmp = path.with_name(path.name + ".tmp.png")
        fig.savefig(tmp, dpi=110)
        tmp.replace(path)
        files.append(path)
    return files
