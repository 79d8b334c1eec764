"""Held-out evaluation: before/after metrics of two gain sets on the same scenarios.

The evaluation uses the paper's functions (``smooth=False``, ``sat_mode="paper"``), its
50 s scenario and its 5 ms step by default, and the window (10, 50] s of Eq. (54). Both
gain sets run on the same batch; scenario means are taken over the scenarios on which
neither diverged (the failures are counted separately).
"""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np

from uvms_jax.simulation import SimConfig

from .loss import Terms, make_batch_terms

__all__ = ["eval_config", "evaluate_terms", "compare", "format_table", "write_table", "METRICS"]

#: Rows of the before/after table: (key, label, unit).
METRICS = (
    ("pos", "RMS EE position error", "m"),
    ("ori", "RMS EE orientation error", "rad"),
    ("effort", "RMS control effort, mean_j RMS(tau_j) / before", "-"),
    ("effort_abs", "RMS control effort, |(RMS tau_j)_j|", "N, N m"),
    ("chatter", "chattering, mean_j TV(tau_j) / before", "-"),
    ("chatter_abs", "chattering, sum_j TV(tau_j) per s", "N/s, N m/s"),
    ("failures", "diverged scenarios", "count"),
)


def eval_config(case: int, duration: float = 50.0, dt: float = 0.005) -> SimConfig:
    """The `SimConfig` of the held-out evaluation: the paper's non-smooth functions."""
    return SimConfig(case=int(case), duration=float(duration), dt=float(dt), smooth=False, sat_mode="paper")


def evaluate_terms(cfg: SimConfig, scenarios, gains, clik, window) -> Terms:
    """`Terms` of every scenario of a batch (NumPy arrays)."""
    import jax

    f = make_batch_terms(cfg, window)
    t = jax.block_until_ready(f(scenarios, gains, clik))
    return Terms(*(np.asarray(x) for x in t))


def compare(before: Terms, after: Terms) -> dict:
    """Before/after summary: ``{metric: {"before", "after", "change"}}`` (change relative).

    Means are over the scenarios on which neither gain set diverged; ``effort`` and
    ``chatter`` are per-scenario ratios to `before` (so "before" is 1), averaged over
    components and scenarios. ``per_scenario`` lists the values of every scenario.
    """
    ok = ~(np.asarray(before.diverged) | np.asarray(after.diverged))
    out = {"n_scenarios": int(ok.size), "n_compared": int(ok.sum())}
    mean = lambda x: float(np.mean(x[ok])) if ok.any() else math.nan
    rows = {
        "pos": (before.pos, after.pos),
        "ori": (before.ori, after.ori),
        "effort": (np.ones(ok.size), np.mean(after.effort / before.effort, -1)),
        "effort_abs": (np.linalg.norm(before.effort, axis=-1), np.linalg.norm(after.effort, axis=-1)),
        "chatter": (np.ones(ok.size), np.mean(after.chatter / before.chatter, -1)),
        "chatter_abs": (np.sum(before.chatter, -1), np.sum(after.chatter, -1)),
    }
    for k, (b, a) in rows.items():
        vb, va = mean(np.asarray(b)), mean(np.asarray(a))
        out[k] = {"before": vb, "after": va, "change": (va / vb - 1.0) if vb else math.nan}
    fb, fa = int(np.sum(before.diverged)), int(np.sum(after.diverged))
    out["failures"] = {"before": fb, "after": fa, "change": fa - fb}
    out["per_scenario"] = {
        "pos_before": np.asarray(before.pos).tolist(),
        "pos_after": np.asarray(after.pos).tolist(),
        "ori_before": np.asarray(before.ori).tolist(),
        "ori_after": np.asarray(after.ori).tolist(),
        "effort_ratio": rows["effort"][1].tolist(),
        "chatter_ratio": rows["chatter"][1].tolist(),
        "diverged_before": np.asarray(before.diverged).tolist(),
        "diverged_after": np.asarray(after.diverged).tolist(),
    }
    return out


def format_table(summary: dict, title: str = "") -> str:
    """The before/after summary as aligned text."""
    lines = [title] if title else []
    lines.append(f"{'metric':<50} {'before':>12} {'after':>12} {'change':>9}")
    for key, label, unit in METRICS:
        r = summary[key]
        if key == "failures":
            lines.append(f"{label + ' (' + unit + ')':<50} {r['before']:>12d} {r['after']:>12d} {r['change']:>+9d}")
        else:
            lines.append(f"{label + ' (' + unit + ')':<50} {r['before']:>12.4g} {r['after']:>12.4g} {r['change']:>+9.1%}")
    lines.append(f"(means over the {summary['n_compared']} of {summary['n_scenarios']} held-out scenarios on which neither diverged)")
    return "\n".join(lines)


def write_table(path_stem, summaries: dict, extra: dict | None = None) -> list:
    """Write ``STEM.json`` and ``STEM.csv`` (rows: case, metric, before, after, change)."""
    from pathlib import Path

    stem = Path(path_stem)
    doc = dict(summaries)
    if extra:
        doc = {**extra, "cases": summaries}
    js = stem.with_suffix(".json")
    tmp = js.with_name(js.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, allow_nan=True))
    tmp.replace(js)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["case", "metric", "unit", "before", "after", "change"])
    for case, s in summaries.items():
        for key, label, unit in METRICS:
            r = s[key]
            w.writerow([case, key, unit, r["before"], r["after"], r["change"]])
    cs = stem.with_suffix(".csv")
    tmp = cs.with_name(cs.name + ".tmp")
    tmp.write_text(buf.getvalue())
    tmp.replace(cs)
    return [js, cs]
