"""The main job: the Section 4 simulation of the chosen cases, resumable, with outputs.

A `SimJob` holds everything a run needs (validated before anything is compiled); `run_job`
runs the cases one after another, writing each case's time series as soon as it is done,
then ``tables.json``, ``timeseries.npz``, ``tables.md`` and the figures.

Configuration files (TOML) may contain the tables of `uvms_jax._config` ([model],
[vehicle], [arm], [fluid], [uncertainty]) and

- ``[gains]``: control gains for every case; ``[gains_caseK]``: overrides for case K
  (what ``uvms-tune`` writes);
- ``[clik]``: k_p, k_o, damping; ``[trajectory]``: offset, cos_amp, sin_amp, omega, rate;
- ``[disturbance]``: amplitude, omega, phase (N each);
- ``[initial]``: x_E0 (initial end-effector pose), q_guess (inverse-kinematics start), or
  zeta0 directly;
- ``[simulation]``: cases, duration, dt, record_dt, clik_method, sat_mode,
  divergence_threshold.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._config import (
    load_toml,
    params_from_dict,
    params_to_dict,
    pytree_from_dict,
    pytree_to_dict,
    write_toml,
)
from ..control import (
    CASE_NAMES,
    CASES,
    gains_from_dict,
    gains_to_dict,
    paper_gains,
    validate_gains,
)
from ..files import atomic_savez as _atomic_savez
from ..files import atomic_write as _atomic_write
from ..files import json_default as _json_default
from ..kinematics._clik import (
    PAPER_Q0_GUESS,
    PAPER_X_E0,
    paper_clik_gains,
    paper_trajectory,
    solve_ik,
)
from .metrics import EE_NAMES, compute_metrics, metrics_window
from .rollout import make_rollout, state_names
from .scenario import (
    SimConfig,
    paper_disturbance,
    paper_scenario,
    validate_config,
    validate_scenario,
)

__all__ = ["SimJob", "load_job_config", "run_job", "tables_from_metrics"]

_SIM_KEYS = {"cases", "duration", "dt", "record_dt", "clik_method", "sat_mode", "divergence_threshold", "dynamics_method"}
_KNOWN = {"model", "vehicle", "arm", "fluid", "uncertainty", "gains", "clik", "trajectory", "disturbance", "initial", "simulation"} | {
    f"gains_case{c}" for c in CASES
}


def load_job_config(path) -> dict:
    d = load_toml(path)
    unknown = set(d) - _KNOWN
    if unknown:
        raise ValueError(f"{path}: unknown table(s) {sorted(unknown)}; allowed: {sorted(_KNOWN)}")
    return d


@dataclasses.dataclass
class SimJob:
    """A validated simulation job: per-case configs, the scenario and the gains."""

    cases: tuple
    configs: dict  # case -> SimConfig
    scenario: Any
    gains: dict  # case -> Gains
    clik: Any
    precision: str
    raw: dict  # the effective configuration, TOML-ready

    @classmethod
    def from_args(cls, cases=(1, 2, 3, 4), duration=None, dt=None, precision="float64", config=None, clik=None, sat=None):
        d = load_job_config(config) if config is not None else {}
        sim = dict(d.get("simulation", {}))
        bad = set(sim) - _SIM_KEYS
        if bad:
            raise ValueError(f"[simulation] unknown key(s) {sorted(bad)}; allowed: {sorted(_SIM_KEYS)}")
        if "cases" in sim and cases is None:
            cases = sim["cases"]
        cases = tuple(int(c) for c in cases)
        for c in cases:
            if c not in CASES:
                raise ValueError(f"cases: {c} is not a case; allowed values are {CASES}")
        if len(set(cases)) != len(cases) or not cases:
            raise ValueError(f"cases = {cases}: give each case once, at least one")
        dtype = jnp.float64 if precision == "float64" else jnp.float32
        if precision == "float64" and not jax.config.jax_enable_x64:
            raise ValueError("precision float64 needs jax_enable_x64 (uvms_jax.runtime.enable_precision)")
        params = params_from_dict(d, base=None)
        params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params)
        base = dict(
            duration=float(duration if duration is not None else sim.get("duration", 50.0)),
            dt=float(dt if dt is not None else sim.get("dt", SimConfig.dt)),
            record_dt=float(sim.get("record_dt", 0.05)),
            clik_method=str(clik or sim.get("clik_method", "quaternion")),
            sat_mode=str(sat or sim.get("sat_mode", "paper")),
            divergence_threshold=float(sim.get("divergence_threshold", 1e6)),
            dynamics_method=str(sim.get("dynamics_method", "auto")),
        )
        configs = {c: validate_config(SimConfig(case=c, **base)) for c in cases}
        n = params.n_dof
        g_all = gains_from_dict(d.get("gains", {}), n, base=paper_gains(n, dtype))
        gains = {}
        for c in cases:
            g = gains_from_dict(d.get(f"gains_case{c}", {}), n, base=g_all)
            gains[c] = validate_gains(jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), g), n)
        clik_g = pytree_from_dict(paper_clik_gains(dtype), d.get("clik", {}), "clik")
        for name in ("k_p", "k_o"):
            v = np.asarray(getattr(clik_g, name))
            if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f"clik.{name} = {v.tolist()}: expected 3 values in (0, inf)")
        if not (np.isfinite(clik_g.damping) and clik_g.damping >= 0):
            raise ValueError(f"clik.damping = {float(clik_g.damping)}: allowed range is [0, inf)")
        sc = paper_scenario(params, dtype=dtype)
        traj = pytree_from_dict(paper_trajectory(dtype), d.get("trajectory", {}), "trajectory")
        for f_ in dataclasses.fields(traj):
            v = np.asarray(getattr(traj, f_.name))
            if v.shape != (6,) or not np.all(np.isfinite(v)):
                raise ValueError(f"trajectory.{f_.name}: expected 6 finite values, got {v.tolist()}")
        dist = pytree_from_dict(paper_disturbance(n, dtype), d.get("disturbance", {}), "disturbance")
        init = dict(d.get("initial", {}))
        bad = set(init) - {"x_E0", "q_guess", "zeta0"}
        if bad:
            raise ValueError(f"[initial] unknown key(s) {sorted(bad)}; allowed: ['q_guess', 'x_E0', 'zeta0']")
        if "zeta0" in init:
            z0 = np.asarray(init["zeta0"], float)
            if z0.shape != (n,):
                raise ValueError(f"initial.zeta0: expected {n} values, got {z0.shape}")
        elif "x_E0" in init or "q_guess" in init:
            z0 = solve_ik(params, init.get("x_E0", PAPER_X_E0), init.get("q_guess", PAPER_Q0_GUESS))
        else:
            z0 = np.asarray(sc.zeta0)
        z0 = jnp.asarray(z0, dtype)
        sc = sc.replace(trajectory=traj, disturbance=dist, zeta0=z0, zeta_r0=z0)
        validate_scenario(sc)
        raw = params_to_dict(params)
        raw["gains"] = gains_to_dict(g_all)
        for c in cases:
            if f"gains_case{c}" in d:
                raw[f"gains_case{c}"] = gains_to_dict(gains[c])
        raw["clik"] = pytree_to_dict(clik_g)
        raw["trajectory"] = pytree_to_dict(traj)
        raw["disturbance"] = pytree_to_dict(dist)
        raw["initial"] = {"zeta0": np.asarray(z0).tolist()}
        raw["simulation"] = {"cases": list(cases), **base}
        return cls(cases, configs, sc, gains, clik_g, precision, raw)

    @property
    def window(self) -> tuple:
        """The metrics window (t0, t1] of this job (`metrics_window` of its duration)."""
        return metrics_window(self.configs[self.cases[0]].duration)

    def write_config(self, path):
        write_toml(path, self.raw)

    def case_key(self, case) -> str:
        """A hash of everything that determines one case's result (for resuming)."""
        blob = {k: v for k, v in self.raw.items() if not k.startswith("gains")}
        blob["gains"] = gains_to_dict(self.gains[case])
        blob["simulation"] = dict(blob["simulation"], cases=None)
        blob["case"] = case
        blob["precision"] = self.precision
        blob["jax"] = jax.__version__
        return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]


def tables_from_metrics(metrics, n_dof) -> dict:
    """Tables 5-7 of one case as plain floats (SI units)."""
    t5 = {f"E_{k}": float(v) for k, v in zip(EE_NAMES, np.asarray(metrics.E_ee))}
    t6 = {f"E_tau{j + 1}": float(v) for j, v in enumerate(np.asarray(metrics.E_tau))}
    t7 = {f"E_d{j + 1}": float(v) for j, v in enumerate(np.asarray(metrics.E_d))}
    return {"table5": t5, "table6": t6, "table7": t7}




def _run_case(job: SimJob, case, log):
    cfg = job.configs[case]
    fn = make_rollout(cfg)
    t0 = time.perf_counter()
    log(f"case {case} ({CASE_NAMES[case]}): compiling ...", end="", flush=True)
    compiled = fn.lower(job.scenario, job.gains[case], job.clik).compile()
    t1 = time.perf_counter()
    log(f" {t1 - t0:.1f} s; simulating {cfg.duration:g} s at dt = {cfg.dt:g} s ...", end="", flush=True)
    res = jax.block_until_ready(compiled(job.scenario, job.gains[case], job.clik))
    t2 = time.perf_counter()
    log(f" {t2 - t1:.2f} s")
    rec = {k: np.asarray(v) for k, v in res.record._asdict().items()}
    health = dict(diverged=bool(res.diverged), fail_time=float(res.fail_time), fail_index=int(res.fail_index))
    return rec, health, dict(compile_s=t1 - t0, run_s=t2 - t1)


def run_job(job: SimJob, out_dir, *, force=False, figures=True, log=print) -> dict:
    """Run (or resume) a job; returns the tables, divergence reports and written files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = state_names(job.scenario.params.n_dof, job.scenario.params.dof_names)
    records, tables, diverged, timing = {}, {"table5": {}, "table6": {}, "table7": {}}, {}, {}
    extra = {"settling_time": {}, "chattering": {}}
    window = job.window
    for case in job.cases:
        path = out / f"timeseries_case{case}.npz"
        key = job.case_key(case)
        rec = None
        if path.exists() and not force:
            with np.load(path) as z:
                if str(z["_key"]) == key:
                    rec = {k: z[k] for k in z.files if not k.startswith("_")}
                    health = json.loads(str(z["_health"]))
                    log(f"case {case} ({CASE_NAMES[case]}): reusing {path}")
        if rec is None:
            rec, health, timing[f"case{case}"] = _run_case(job, case, log)
            _atomic_savez(path, _key=np.asarray(key), _health=np.asarray(json.dumps(health)), **rec)
        records[case] = rec
        if health["diverged"]:
            diverged[f"case{case}"] = dict(
                time=health["fail_time"], state=names[health["fail_index"]], threshold=job.configs[case].divergence_threshold
            )
            for t in tables:
                tables[t][f"case{case}"] = None
            continue
        m = compute_metrics(rec, window=window)
        tb = tables_from_metrics(m, job.scenario.params.n_dof)
        for t in tables:
            tables[t][f"case{case}"] = tb[t]
        extra["settling_time"][f"case{case}"] = {
            f"t_{k}": (float(v) if np.isfinite(v) else None) for k, v in zip(EE_NAMES, np.asarray(m.settling))
        }  # None: never settles within +-0.01
        extra["chattering"][f"case{case}"] = {f"TV_tau{j + 1}": float(v) for j, v in enumerate(np.asarray(m.chattering))}
    from .paper_values import PAPER_TABLES

    doc = dict(
        tables,
        units="SI (m, rad, N, N m, m/s^2, rad/s^2)",
        window=list(window),
        window_rule=f"RMS over ({window[0]:g}, {window[1]:g}] s, samples every {job.configs[job.cases[0]].record_dt:g} s (Eq. 54)",
        tau_frame="body-frame input tau = J^-T tau_zeta",
        settling_time=extra["settling_time"],
        chattering=extra["chattering"],
        diverged=diverged,
        paper=PAPER_TABLES,
        timing=timing,
        config=job.raw,
        dof_names=list(job.scenario.params.dof_names),
    )
    _atomic_write(out / "tables.json", json.dumps(doc, indent=1, allow_nan=False, default=_json_default))
    _atomic_savez(out / "timeseries.npz", **{f"case{c}/{k}": v for c, r in records.items() for k, v in r.items()})
    _atomic_write(out / "tables.md", tables_markdown(tables, PAPER_TABLES, job.cases, window))
    figs = []
    if figures:
        from ..plotting import plot_all

        log("writing figures ...", end="", flush=True)
        figs = plot_all(records, out, dof_names=job.scenario.params.dof_names, window=window)
        log(f" {len(figs)} PNG files")
    return dict(tables=tables, diverged=diverged, figures=figs, records=records, doc=doc)



def tables_markdown(tables, paper, cases, window) -> str:
    """Tables 5-7 as Markdown, ours / paper, with the window in each title."""
    w = f"RMS over ({window[0]:g}, {window[1]:g}] s"
    lines = []
    for key, title, scale in (
        ("table5", "Table 5 (x 1e-3 m, rad)", 1e3),
        ("table6", "Table 6 (N, N m)", 1.0),
        ("table7", "Table 7 (x 1e-3 m/s^2, rad/s^2)", 1e3),
    ):
        lines.append(f"**{title}**, {w}, ours / paper\n")
        lines.append("| | " + " | ".join(f"case {c}" for c in cases) + " |")
        lines.append("|---|" + "---|" * len(cases))
        for name in paper[key]["case1"]:
            cells = []
            for c in cases:
                ours = (tables[key].get(f"case{c}") or {}).get(name)
                pv = paper[key][f"case{c}"][name]
                o = "diverged" if ours is None else f"{ours * scale:.4g}"
                p = "-" if pv is None else f"{pv * scale:.4g}"
                cells.append(f"{o} / {p}")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)
