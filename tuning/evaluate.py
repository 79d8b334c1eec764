"""Held-out evaluation: before/after metrics of two gain sets on the same scenarios.

The evaluation uses the paper's functions (``smooth=False``, ``sat_mode="paper"``), its
50 s scenario and its 5 ms step by default, and the window (10, 50] s of Eq. (54); with a
vehicle preset, its hard (non-smooth) thrusters and joint motors as ``uvms-sim --preset``. Both
gain sets run on the same batch; scenario means are taken over the scenarios on which
neither diverged (the failures are counted separately).
"""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np

from uvms_jax.files import atomic_write, json_default
from uvms_jax.simulation import SimConfig

from .loss import Terms, make_batch_terms

__all__ = [
    "METRICS",
    "PER_SCENARIO_UNITS",
    "UNITS",
    "compare",
    "compile_batch_terms",
    "eval_config",
    "evaluate_terms",
    "format_table",
    "table_rows",
    "write_table",
]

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
#: Unit of each metric of `METRICS`, and of the window.
UNITS = {**{key: unit for key, _, unit in METRICS}, "window": "s"}
#: Units of the per-scenario lists of `compare`.
PER_SCENARIO_UNITS = {
    "pos_before": "m",
    "pos_after": "m",
    "ori_before": "rad",
    "ori_after": "rad",
    "effort_ratio": "-",
    "chatter_ratio": "-",
    "diverged_before": "bool",
    "diverged_after": "bool",
}


def eval_config(case: int, duration: float = 50.0, dt: float = 0.005) -> SimConfig:
    """The `SimConfig` of the held-out evaluation: the paper's non-smooth functions."""
    return SimConfig(case=int(case), duration=float(duration), dt=float(dt), smooth=False, sat_mode="paper")


def compile_batch_terms(cfg: SimConfig, scenarios, gains, clik, window, loop=None, actuator_params=None):
    """Compile the batched evaluation of `evaluate_terms` for these argument types (so that
    its compilation can be timed apart from its run)."""
    return make_batch_terms(cfg, window, loop).compile(scenarios, gains, clik, actuator_params)


def evaluate_terms(cfg: SimConfig, scenarios, gains, clik, window, loop=None, actuator_params=None) -> Terms:
    """`Terms` of every scenario of a batch (NumPy arrays); `loop` and `actuator_params` as
    for `tuning.loss.rollout_terms` (None: the paper's loop)."""
    import jax

    f = make_batch_terms(cfg, window, loop)
    t = jax.block_until_ready(f(scenarios, gains, clik, actuator_params))
    return Terms(*(np.asarray(x) for x in t))


def compare(before: Terms, after: Terms) -> dict:
    """Before/after summary: ``{metric: {"before", "after", "change", "unit"}}`` (change
    relative; for ``failures`` the difference of the counts).

    Means are over the scenarios on which neither gain set diverged; ``effort`` and
    ``chatter`` are per-scenario ratios to `before` (so "before" is 1), averaged over
    components and scenarios. ``per_scenario`` lists the values of every scenario (units in
    `PER_SCENARIO_UNITS`).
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
    units = UNITS
    for k, (b, a) in rows.items():
        vb, va = mean(np.asarray(b)), mean(np.asarray(a))
        out[k] = {"before": vb, "after": va, "change": (va / vb - 1.0) if vb else math.nan, "unit": units[k]}
    fb, fa = int(np.sum(before.diverged)), int(np.sum(after.diverged))
    out["failures"] = {"before": fb, "after": fa, "change": fa - fb, "unit": units["failures"]}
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


def format_table(summary: dict, title: str = "", window=None) -> str:
    """The before/after summary as aligned text (with the metrics `window` (t0, t1] in s)."""
    lines = [title] if title else []
    lines.append(f"{'metric':<50} {'before':>12} {'after':>12} {'change':>9}")
    for key, label, unit in METRICS:
        r = summary[key]
        if key == "failures":
            lines.append(f"{label + ' (' + unit + ')':<50} {r['before']:>12d} {r['after']:>12d} {r['change']:>+9d}")
        else:
            lines.append(f"{label + ' (' + unit + ')':<50} {r['before']:>12.4g} {r['after']:>12.4g} {r['change']:>+9.1%}")
    where = f"window ({window[0]:g}, {window[1]:g}] s; " if window is not None else ""
    lines.append(
        f"({where}means over the {summary['n_compared']} of {summary['n_scenarios']} held-out scenarios on which neither diverged)"
    )
    return "\n".join(lines)


def csv_header(key: str, unit: str) -> str:
    """A CSV column name with its unit, ``name [unit]``."""
    return f"{key} [{unit}]"


def table_rows(cases: dict) -> tuple[list, list]:
    """The before/after CSV of several cases: one row per case (header, rows).

    Columns: ``case``, ``n_scenarios``, ``n_compared``, ``window_start [s]``,
    ``window_end [s]``, then for every metric of `METRICS` ``KEY_before [UNIT]``,
    ``KEY_after [UNIT]`` and ``KEY_change [relative]`` (``failures_change [count]``).
    """
    header = ["case", "n_scenarios", "n_compared", csv_header("window_start", "s"), csv_header("window_end", "s")]
    for key, _, unit in METRICS:
        change_unit = "count" if key == "failures" else "relative"
        header += [csv_header(f"{key}_before", unit), csv_header(f"{key}_after", unit), csv_header(f"{key}_change", change_unit)]
    rows = []
    for case, s in cases.items():  # an entry lacking a value (an older file's) gets an empty cell
        w = s.get("window") or ("", "")
        row = [case, s.get("n_scenarios", ""), s.get("n_compared", ""), w[0], w[1]]
        for key, _, _ in METRICS:
            r = s.get(key) or {}
            row += [r.get("before", ""), r.get("after", ""), r.get("change", "")]
        rows.append(row)
    return header, rows


def write_table(path_stem, cases: dict, extra: dict | None = None) -> list:
    """Write ``STEM.json`` (`UNITS`, `PER_SCENARIO_UNITS` and the ``cases``) and ``STEM.csv``
    (`table_rows`) atomically (`uvms_jax.files.atomic_write`).

    **Arguments:** `path_stem`: the path without suffix; `cases`: ``{"caseK": summary}``
    (`compare`'s, with its ``window``); `extra`: more top-level JSON entries.

    **Returns:** the two paths.
    """
    from pathlib import Path

    stem = Path(path_stem)
    doc = {"units": dict(UNITS), "per_scenario_units": dict(PER_SCENARIO_UNITS), **(extra or {}), "cases": cases}
    js, cs = stem.with_suffix(".json"), stem.with_suffix(".csv")
    atomic_write(js, json.dumps(doc, indent=1, allow_nan=True, default=json_default))
    buf = io.StringIO()
    w = csv.writer(buf)
    header, rows = table_rows(cases)
    w.writerow(header)
    w.writerows(rows)
    atomic_write(cs, buf.getvalue())
    return [js, cs]
