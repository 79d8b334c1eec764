"""The main job: the Section 4 simulation of the chosen cases, resumable, with outputs.

A `SimJob` holds everything a run needs (validated before anything is compiled); `run_job`
runs the cases overlapped (the next case is traced and compiled while the previous one runs,
on as many devices as there are), writing each case's time series as soon as it is done,
then ``tables.json``, ``tables.md`` and the figures. Each case's file
(``timeseries_caseK.npz``, with its CSV) is the one copy of its record:
`uvms_jax.load_results` reads them all.

Configuration files (TOML) may contain the tables of `uvms_jax._config` ([model],
[vehicle], [arm], [fluid], [uncertainty]) and

- ``[gains]``: control gains for every case; ``[gains_caseK]``: overrides for case K
  (what ``uvms-tune`` writes);
- ``[clik]``: k_p, k_o, damping;
- ``[trajectory]`` (`uvms_jax.kinematics.read_trajectory_table`): ``kind = "paper"``
  (default; Eq. 42's offset, cos_amp, sin_amp, omega, rate), ``"waypoints"`` (times, poses,
  segment = "min_jerk" | "quintic", velocities, accelerations) or ``"spline"`` (times,
  poses, bc = "clamped" | "natural"); ``start_on_trajectory = true`` starts the reference
  and the plant on the trajectory's pose at t = 0;
- ``[disturbance]``: amplitude, omega, phase (N each);
- ``[initial]``: x_E0 (initial end-effector pose), q_guess (inverse-kinematics start), or
  zeta0 directly;
- ``[simulation]``: cases (used when no cases are passed), duration, dt, record_dt,
  clik_method, sat_mode, divergence_threshold, dynamics_method, control_rate (Hz, a
  digital controller; absent: continuous), sensor_delay (control periods).

Every value is checked strictly, by name: its type (a bool is not a number, a string is not
a number), its shape (a list where a scalar belongs is an error giving the expected shape),
finiteness and range. The record a case keeps in memory is bounded (`MAX_RECORD_BYTES`).

Result files are labelled (`uvms_jax.files.save_npz`; names and units from
`uvms_jax.simulation.labels`) and written atomically. A folder holding results made with
other options is not written into unless ``force`` (`SimJob.conflicts`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import sys
import threading
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .. import progress
from .._config import (
    PARAM_TABLES,
    load_toml,
    params_from_dict,
    params_to_dict,
    pytree_from_dict,
    pytree_to_dict,
    write_toml,
)
from .._params import _is_real_numbers, check_field_types
from ..actuators import ALLOCATIONS
from ..control import (
    CASE_NAMES,
    CASES,
    gains_from_dict,
    gains_to_dict,
    paper_gains,
    validate_gains,
)
from ..files import LABELS_KEY, atomic_write, json_default, load_npz, save_npz
from ..kinematics._clik import (
    PAPER_Q0_GUESS,
    PAPER_X_E0,
    paper_clik_gains,
    paper_trajectory,
    solve_ik,
)
from ..kinematics._trajectories import read_trajectory_table, trajectory_to_dict
from ..reliability import FolderLock, read_npz, remove_stale_temporaries, report_progress, stable_key
from ..results import write_record_csv
from ..runtime import PRECISIONS
from ..simulation import actuated_loop, loop_state_names, make_rollout, paper_loop
from ..simulation.labels import flatten_record, record_labels
from ..simulation.metrics import EE_NAMES, TABLE_WINDOW, compute_metrics, metrics_window
from ..simulation.scenario import (
    SimConfig,
    check_config_budget,
    paper_disturbance,
    paper_scenario,
    start_on_trajectory,
    validate_config,
    validate_scenario,
)

__all__ = [
    "MAX_RECORD_BYTES",
    "SimJob",
    "check_config_types",
    "load_job_config",
    "record_bytes",
    "run_job",
    "tables_from_metrics",
    "tables_markdown",
]

#: Largest record one case may hold in memory, bytes (2 GiB: about 20 000 s of simulated
#: time at the default 0.05 s sampling of the paper's 10-DOF system).
MAX_RECORD_BYTES = 2 * 1024**3
#: Version of the case files' layout (labelled archives; older unlabelled ones are read too).
CASE_FILE_FORMAT = 2

# [simulation] key -> (kind, default)
_SIM = {
    "cases": ("cases", None),
    "duration": ("positive", SimConfig.duration),
    "dt": ("positive", SimConfig.dt),
    "record_dt": ("positive", SimConfig.record_dt),
    "clik_method": ("str", SimConfig.clik_method),
    "sat_mode": ("str", SimConfig.sat_mode),
    "divergence_threshold": ("positive", SimConfig.divergence_threshold),
    "dynamics_method": ("str", SimConfig.dynamics_method),
    "control_rate": ("rate", SimConfig.control_rate),
    "sensor_delay": ("delay", SimConfig.sensor_delay),
}
_KNOWN = {*PARAM_TABLES, "gains", "clik", "trajectory", "disturbance", "initial", "simulation", "actuators"} | {
    f"gains_case{c}" for c in CASES
}
#: [simulation] keys written to the effective configuration only when not at their default
#: (so the continuous loop's files and resume keys stay what they were).
_OPTIONAL = ("control_rate", "sensor_delay")


def load_job_config(path, option: str = "--config") -> dict:
    """Read a job's TOML file; unknown tables and tables that are not tables are errors.

    `option` names the file in messages (the command-line option that gave it)."""
    d = load_toml(path, option)
    unknown = set(d) - _KNOWN
    if unknown:
        raise ValueError(f"{path}: unknown table(s) {sorted(unknown)}; allowed: {sorted(_KNOWN)}")
    for k, v in d.items():
        if not isinstance(v, dict):
            raise ValueError(f"{path}: [{k}] must be a table of keys, got {type(v).__name__} {v!r}")  # noqa: TRY004 (bad input is a ValueError everywhere)
    return d


def check_config_types(cfg: SimConfig) -> SimConfig:
    """Strict Python types of a `SimConfig`'s fields (``duration=True`` or ``smooth="yes"``
    are errors naming the field): `uvms_jax._params.check_field_types` with ``config``."""
    return check_field_types(cfg, "config")


def _cases(value, where: str) -> tuple:
    if isinstance(value, (str, bool, int)) or not isinstance(value, (list, tuple)):
        raise ValueError(f"{where} = {value!r}: expected a list of case numbers from {CASES}")  # noqa: TRY004 (bad input is a ValueError everywhere)
    for c in value:
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c not in CASES:
            raise ValueError(f"{where}: {c!r} is not a case; allowed values are {CASES}")
    if len(set(value)) != len(value) or not value:
        raise ValueError(f"{where} = {list(value)}: give each case once, at least one")
    return tuple(int(c) for c in value)


def _sim_value(sim: dict, key: str):
    kind, default = _SIM[key]
    if key not in sim:
        return default
    v = sim[key]
    if kind == "cases":
        return _cases(v, "[simulation] cases")
    if kind == "str":
        if not isinstance(v, str):
            raise ValueError(f"[simulation] {key} = {v!r}: expected a string")
        return v
    if kind in ("rate", "delay"):
        return _digital_value(f"[simulation] {key}", kind, v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"[simulation] {key} = {v!r}: expected a number in (0, inf)")  # noqa: TRY004 (bad input is a ValueError everywhere)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"[simulation] {key} = {v!r}: allowed range is (0, inf)")
    return float(v)


def _digital_value(where: str, kind: str, v):
    """A control rate (Hz) or a sensor delay (control periods), checked by name and range."""
    from ..simulation.scenario import CONTROL_RATE_RANGE

    if kind == "rate":
        lo, hi = CONTROL_RATE_RANGE
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"{where} = {v!r}: allowed range is [{lo:g}, {hi:g}] Hz")
        return float(v)
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ValueError(f"{where} = {v!r}: allowed range is the whole numbers 0, 1, 2, ... (control periods)")
    return int(v)


def record_bytes(cfg: SimConfig, n_dof: int, itemsize: int = 8) -> int:
    """An upper estimate of the bytes one rollout's record holds: per sample the pose
    signals (4 x 6), the per-coordinate signals (about 20 N, controller states included)
    and chi_hat (2 N x N) twice over (the record and its host copy)."""
    per_sample = 2 * (26 + 20 * n_dof + 2 * n_dof * n_dof)
    return int(cfg.n_records) * per_sample * itemsize


def _check_record_size(cfg: SimConfig, n_dof: int, itemsize: int) -> None:
    m = cfg.duration / cfg.record_dt
    per = record_bytes(dataclasses.replace(cfg, duration=cfg.record_dt), n_dof, itemsize) / 2
    limit_s = MAX_RECORD_BYTES / per * cfg.record_dt
    if m + 1 > MAX_RECORD_BYTES / per:
        raise ValueError(
            f"config.duration = {cfg.duration:g} s: the record would hold {m + 1:.3g} samples "
            f"({(m + 1) * per / 2**30:.3g} GiB, over the {MAX_RECORD_BYTES / 2**30:g} GiB limit); "
            f"allowed range is (0, {limit_s:.6g}] s at record_dt = {cfg.record_dt:g} s"
        )


def _vector(init: dict, key: str, n: int):
    v = init[key]
    if not _is_real_numbers(v) or np.shape(v) != (n,):
        raise ValueError(f"[initial] {key} = {v!r}: expected {n} numbers")
    x = np.asarray(v, float)
    if not np.all(np.isfinite(x)):
        raise ValueError(f"[initial] {key} = {x.tolist()}: must be finite")
    return x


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
    preset: str | None = None  # the vehicle preset (uvms_jax.presets), None for the paper's model
    actuator_params: Any = None  # thrusters and joint motors of a preset, None: the paper's ideal inputs

    def loop(self, case):
        """The `ClosedLoop` of `case`: the paper's, or with the preset's thrusters and motors."""
        cfg = self.configs[case]
        return paper_loop(cfg) if self.actuator_params is None else actuated_loop(cfg)

    @classmethod
    def from_args(
        cls,
        cases=None,
        duration=None,
        dt=None,
        precision="float64",
        config=None,
        clik=None,
        sat=None,
        config_option="--config",
        preset=None,
        allocation=None,
        control_rate=None,
        sensor_delay=None,
    ):
        """Build and validate a job (nothing is compiled).

        **Arguments:** `cases` (default: ``[simulation] cases`` of the file, else 1-4; 4
        with a preset), `duration`, `dt`, `clik` (clik_method), `sat` (sat_mode): override
        the file's ``[simulation]`` values; `precision`: "float64" or "float32"; `config`: a
        TOML path (`config_option` names it in messages); `preset`: a vehicle of
        `uvms_jax.presets.PRESETS` (overrides ``[model] preset``): its model, task, thrusters
        and joint motors replace the paper's, the file's tables still override them;
        `allocation`: the thrust allocation of a preset (overrides ``[actuators]
        allocation``; "clip", "redistributed" or "box_lsq", default "box_lsq").

        `control_rate` (Hz) and `sensor_delay` (control periods) override the file's
        ``[simulation]`` values too: a digital controller (`SimConfig.control_rate`).

        **Raises:** ``ValueError`` naming the bad value and its allowed range or shape.
        """
        if precision not in PRECISIONS:
            raise ValueError(f"precision = {precision!r}: allowed values are {PRECISIONS}")
        d = load_job_config(config, config_option) if config is not None else {}
        sim = dict(d.get("simulation", {}))
        bad = set(sim) - set(_SIM)
        if bad:
            raise ValueError(f"[simulation] unknown key(s) {sorted(bad)}; allowed: {sorted(_SIM)}")
        file_cases = _sim_value(sim, "cases")
        dtype = jnp.float64 if precision == "float64" else jnp.float32
        if precision == "float64" and not jax.config.jax_enable_x64:
            raise ValueError("precision float64 needs jax_enable_x64 (uvms_jax.runtime.enable_precision)")
        model = dict(d.get("model", {}))
        file_preset = model.pop("preset", None)
        preset = file_preset if preset is None else preset
        act = dict(d.get("actuators", {}))
        bad = set(act) - {"allocation"}
        if bad:
            raise ValueError(f"[actuators] unknown key(s) {sorted(bad)}; allowed: ['allocation']")
        allocation = act.get("allocation", "box_lsq") if allocation is None else allocation
        if preset is not None:
            from ..presets import PRESETS, load_preset, preset_params

            if not isinstance(preset, str) or preset not in PRESETS:
                raise ValueError(f"preset = {preset!r}: allowed values are {sorted(PRESETS)}")
            if allocation not in ALLOCATIONS:
                raise ValueError(f"allocation = {allocation!r}: allowed values are {list(ALLOCATIONS)}")
            base_params, preset_doc = preset_params(preset, dtype), load_preset(preset)
            if cases is None and file_cases is None:
                cases = (4,)
        elif act or allocation != "box_lsq":
            raise ValueError("[actuators] allocation: thrusters exist only with a preset ([model] preset or --preset)")
        else:
            base_params, preset_doc = None, {}
        tables = {k: d[k] for k in PARAM_TABLES if k in d}
        if "model" in tables:
            tables["model"] = model
        params = params_from_dict(tables, base=base_params)
        params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params)
        if cases is None:
            cases = file_cases if file_cases is not None else CASES
        cases = _cases(list(cases), "cases")
        base = {k: _sim_value(sim, k) for k in _SIM if k != "cases"}
        for k, v in (("duration", duration), ("dt", dt), ("clik_method", clik), ("sat_mode", sat)):
            if v is not None:
                base[k] = v
        for k, v, kind in (("control_rate", control_rate, "rate"), ("sensor_delay", sensor_delay, "delay")):
            if v is not None:
                base[k] = _digital_value(k, kind, v)
        base = {k: v for k, v in base.items() if k not in _OPTIONAL or v != _SIM[k][1]}
        configs = {}
        n = params.n_dof
        for c in cases:
            cfg = check_config_types(SimConfig(case=c, **base))
            configs[c] = validate_config(cfg)
            _check_record_size(cfg, n, np.dtype(dtype).itemsize)
            check_config_budget(cfg, n, itemsize=np.dtype(dtype).itemsize)
        # Plain floats for the float fields, so that 1 and 1.0 make the same case key.
        base = {k: float(v) if isinstance(getattr(SimConfig, k), float) else v for k, v in base.items()}
        g_all = gains_from_dict(d.get("gains", {}), n, base=paper_gains(n, dtype))
        gains = {}
        for c in cases:
            g = gains_from_dict(d.get(f"gains_case{c}", {}), n, base=g_all)
            gains[c] = validate_gains(jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), g), n)
        clik_g = pytree_from_dict(paper_clik_gains(dtype), d.get("clik", {}), "clik")
        for name in ("k_p", "k_o"):
            v = np.asarray(getattr(clik_g, name))
            if np.any(v <= 0):
                raise ValueError(f"[clik] {name} = {v.tolist()}: allowed range is (0, inf)")
        if not clik_g.damping >= 0:
            raise ValueError(f"[clik] damping = {float(clik_g.damping)}: allowed range is [0, inf)")
        traj = pytree_from_dict(paper_trajectory(dtype), preset_doc.get("trajectory", {}), "trajectory")
        traj, start_on = read_trajectory_table(d.get("trajectory", {}), base=traj, dtype=dtype)
        dist = pytree_from_dict(paper_disturbance(params, dtype), d.get("disturbance", {}), "disturbance")
        init = dict(d.get("initial", preset_doc.get("initial", {})))
        bad = set(init) - {"x_E0", "q_guess", "zeta0"}
        if bad:
            raise ValueError(f"[initial] unknown key(s) {sorted(bad)}; allowed: ['q_guess', 'x_E0', 'zeta0']")
        if "zeta0" in init and set(init) - {"zeta0"}:
            raise ValueError("[initial]: give zeta0 or x_E0/q_guess, not both")
        if "initial" not in d and "zeta0" in init and np.shape(init["zeta0"]) != (n,):
            raise ValueError(
                f"[initial] zeta0: the preset's has {np.size(init['zeta0'])} numbers, the model has {n} coordinates "
                f"({', '.join(params.dof_names)}); give [initial] zeta0 with {n} numbers, or x_E0 and q_guess"
            )
        z0 = _vector(init, "zeta0", n) if "zeta0" in init else None
        x_e0 = _vector(init, "x_E0", 6) if "x_E0" in init else None
        q_g = _vector(init, "q_guess", params.n_joints) if "q_guess" in init else None
        # Everything above is checked; the inverse kinematics below is the first heavy step.
        sc = paper_scenario(params, dtype=dtype, zeta0=z0)
        if z0 is None and (x_e0 is not None or q_g is not None):
            try:
                z0 = solve_ik(params, PAPER_X_E0 if x_e0 is None else x_e0, PAPER_Q0_GUESS if q_g is None else q_g)
            except ValueError as e:
                raise ValueError(
                    f"[initial] x_E0 / q_guess: the pose is not reached ({e}); give a reachable x_E0, another q_guess, or zeta0"
                ) from None
        elif z0 is None:
            z0 = np.asarray(sc.zeta0)
        z0 = jnp.asarray(z0, dtype)
        sc = sc.replace(trajectory=traj, disturbance=dist, zeta0=z0, zeta_r0=z0)
        if start_on:
            sc = start_on_trajectory(sc)
        validate_scenario(sc)
        actuator_params = None
        if preset is not None:
            from ..presets import preset_actuators

            actuator_params = preset_actuators(preset, allocation=allocation, model_params=params, dtype=dtype)
        raw = params_to_dict(params)
        if preset is not None:
            raw["model"]["preset"] = preset
            raw["actuators"] = {"allocation": allocation}
        raw["gains"] = gains_to_dict(g_all)
        for c in cases:
            if f"gains_case{c}" in d:
                raw[f"gains_case{c}"] = gains_to_dict(gains[c])
        raw["clik"] = pytree_to_dict(clik_g)
        raw["trajectory"] = trajectory_to_dict(traj) | ({"start_on_trajectory": True} if start_on else {})
        raw["disturbance"] = pytree_to_dict(dist)
        raw["initial"] = {"zeta0": np.asarray(z0).tolist()}
        raw["simulation"] = {"cases": list(cases), **base}
        return cls(cases, configs, sc, gains, clik_g, precision, raw, preset, actuator_params)

    @property
    def window(self) -> tuple:
        """The metrics window (t0, t1] of this job (`metrics_window` of its duration)."""
        return metrics_window(self.configs[self.cases[0]].duration)

    def write_config(self, path):
        """Write the full effective configuration as TOML (atomically)."""
        write_toml(path, self.raw)

    def case_key(self, case) -> str:
        """A hash of everything that determines one case's result (for resuming)."""
        blob = {k: v for k, v in self.raw.items() if not k.startswith("gains")}
        blob["gains"] = gains_to_dict(self.gains[case])
        blob["simulation"] = dict(blob["simulation"], cases=None)
        blob["case"] = case
        blob["precision"] = self.precision
        blob["jax"] = jax.__version__
        return stable_key(blob)  # canonical decimals and the package version

    def job_key(self) -> str:
        """A hash of the whole job (every case's key and the case list): the identity of
        ``tables.json`` and ``tables.md``."""
        blob = {"cases": list(self.cases), "keys": [self.case_key(c) for c in self.cases]}
        return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]

    def _legacy_job_key(self, prev: dict):
        # tables.json of an earlier version (no job_key): the same job when it holds the same
        # configuration and the same cases.
        same = json.loads(json.dumps(self.raw, default=json_default)) == prev.get("config") and set(prev.get("table5", {})) == {
            f"case{c}" for c in self.cases
        }
        return self.job_key() if same else None

    def conflicts(self, out_dir) -> list:
        """Files in `out_dir` that this job would replace though another job made them:
        ``[(file name, reason)]`` (empty when the folder is new or holds this job's files)."""
        out = Path(out_dir)
        found = []
        for case in self.cases:
            path = out / f"timeseries_case{case}.npz"
            if path.exists():
                try:
                    key, _ = _read_case_header(path)
                except ValueError:
                    found.append((path.name, "damaged"))
                    continue
                if key != self.case_key(case):
                    found.append((path.name, "other options"))
        doc = out / "tables.json"
        if doc.exists():
            try:
                prev = json.loads(doc.read_text())
                made = prev.get("job_key") or self._legacy_job_key(prev)
            except (OSError, ValueError, AttributeError):
                made = "damaged"
            if made != self.job_key():
                found.append((doc.name, "damaged" if made == "damaged" else "other options"))
                for name in ("timeseries.npz", "tables.md"):
                    if (out / name).exists():
                        found.append((name, "other options"))
        return found


_CASE_REMEDY = "rerun with --force to recompute it (or delete it)"


def _read_case_file(path: Path, n_records: int | None = None):
    """``(key, health, record)`` of a case file (the labelled format or the older unlabelled
    one), checked: the key a string and, when `n_records` is given (a file to resume from),
    the health a table of ``diverged``, ``fail_time`` and ``fail_index`` and every array one
    row per record sample.

    **Raises:** `uvms_jax.reliability.DamagedFile` naming the file, what is wrong and the remedy."""
    from ..reliability import DamagedFile

    def bad(why):
        return DamagedFile(f"{path}: damaged ({why}); {_CASE_REMEDY}")

    z = read_npz(path, remedy=_CASE_REMEDY)
    if LABELS_KEY in z:
        arrays, meta = load_npz(path, remedy=_CASE_REMEDY)
        rec = {k: v.data for k, v in arrays.items()}
        key, health = meta.get("key"), meta.get("health")
    else:
        rec = {k: v for k, v in z.items() if not k.startswith("_")}
        try:
            key, health = str(z["_key"]), json.loads(str(z["_health"]))
        except (KeyError, ValueError):
            raise bad("no configuration key or health record in it") from None
    if not isinstance(key, str):
        raise bad("no configuration key in it")
    if n_records is not None:  # a file to resume from: its health and every array checked too
        fields = {"diverged": bool, "fail_time": (int, float), "fail_index": int}
        if not isinstance(health, dict) or any(not isinstance(health.get(f), t) for f, t in fields.items()):
            raise bad(f"its health record {health!r} is not a table of {sorted(fields)}")
        if "t" not in rec:
            raise bad("no 't' in it")
        for k, v in rec.items():
            if np.ndim(v) < 1 or np.shape(v)[0] != n_records:
                raise bad(f"{k!r} has shape {np.shape(v)}, expected {n_records} samples first")
    return key, health, rec


def _read_case_header(path: Path):
    """(key, health) of a case file (`_read_case_file`)."""
    key, health, _ = _read_case_file(path)
    return key, health


def tables_from_metrics(metrics, n_dof) -> dict:
    """Tables 5-7 of one case as plain floats (SI units)."""
    t5 = {f"E_{k}": float(v) for k, v in zip(EE_NAMES, np.asarray(metrics.E_ee))}
    t6 = {f"E_tau{j + 1}": float(v) for j, v in enumerate(np.asarray(metrics.E_tau))}
    t7 = {f"E_d{j + 1}": float(v) for j, v in enumerate(np.asarray(metrics.E_d))}
    return {"table5": t5, "table6": t6, "table7": t7}


def _run_cases(job: SimJob, cases, quiet, bar, save):
    """Run `cases` in order, overlapped: this thread traces and lowers the cases one after
    another while two workers compile them (XLA compiles without holding Python's lock) and
    start each as soon as it is compiled (JAX dispatches asynchronously), the i-th case on
    device i mod D of the D local devices (`uvms-sim --cpu-devices` splits the CPU into
    several), and one worker per device waits for its
    runs to end and calls ``save(case, record, health)`` at once (a finished run is kept if
    the job is interrupted later). Each case runs the same compiled program with the same
    inputs as it would alone, so the records are the same.

    **Yields:** ``(case, record, health, timing)`` in the order of `cases`."""
    from concurrent.futures import ThreadPoolExecutor

    devices = jax.local_devices()
    compile_pool = ThreadPoolExecutor(2)
    wait_pools = [ThreadPoolExecutor(1) for _ in devices]
    last_end = [0.0] * len(devices)

    def wait(d, case, out, t_start, compile_s):
        jax.block_until_ready(out)
        t_end = time.perf_counter()
        run_s = t_end - max(t_start, last_end[d])  # runs on one device queue: each starts when the previous ends
        last_end[d] = t_end
        rec = flatten_record(out.record)
        health = {"diverged": bool(out.diverged), "fail_time": float(out.fail_time), "fail_index": int(out.fail_index)}
        save(case, rec, health)
        return rec, health, {"compile_s": compile_s, "run_s": run_s}

    def compile_and_start(d, case, lowered, args, lower_s):
        t0 = time.perf_counter()
        compiled = lowered.compile()
        compile_s = lower_s + time.perf_counter() - t0
        if not quiet:
            bar.write(f"compiling case {case} ... {compile_s:.1f} s", file=sys.stderr)
        t_start = time.perf_counter()
        return wait_pools[d].submit(wait, d, case, compiled(*args), t_start, compile_s)

    try:
        started = []
        for i, case in enumerate(cases):
            d = i % len(devices)
            args = (job.scenario, job.gains[case], job.clik) + (() if job.actuator_params is None else (job.actuator_params,))
            if d:  # device 0 takes the arguments as they are: the program `simulate` compiles
                args = jax.device_put(args, devices[d])
            bar.set_postfix_str(f"compiling case {case}")
            t0 = time.perf_counter()
            lowered = make_rollout(job.configs[case], loop=job.loop(case)).lower(*args)
            started.append((case, compile_pool.submit(compile_and_start, d, case, lowered, args, time.perf_counter() - t0)))
        bar.set_postfix_str("running")
        for case, fut in started:
            yield (case, *fut.result().result())
    finally:
        for pool in (compile_pool, *wait_pools):
            pool.shutdown(wait=False, cancel_futures=True)


def run_job(job: SimJob, out_dir, *, force=False, figures=True, quiet=False, animate=False) -> dict:
    """Run (or resume) a job; returns the tables, divergence reports and written files.

    Progress (compiling, a bar over the cases with ETA) goes to standard error unless
    `quiet`. Finished cases with the same options are reused unless `force`. With `animate`
    each finished case is also drawn as ``animation_caseK.gif``
    (`uvms_jax.plotting.animate`).

    **Raises:** ``ValueError`` when `out_dir` holds results of another job and not
    `force`; `uvms_jax.files.ResultWriteError` naming a result that could not be written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out, "uvms-sim") as lock:
        remove_stale_temporaries(out, alone=lock.alone)
        if not force:
            clash = job.conflicts(out)
            if clash:
                raise ValueError(conflict_message(out, clash))
        result = _run_job(job, out, force=force, figures=figures, quiet=quiet, animate=animate)
        if force:  # the earlier job's other files go (once this job's are written): one job's results only
            # (a combined timeseries.npz of an earlier version goes too: the case files are the one copy)
            keep = {f"timeseries_case{c}.{x}" for c in job.cases for x in ("npz", "csv")} | {"tables.json", "tables.md"}
            clear_results(out, keep=keep | {Path(f).name for f in result["figures"] + result["animations"]})
        return result


#: The files `run_job` writes into its folder (what ``--force`` clears first).
RESULT_FILES = re.compile(
    r"^(?:timeseries(?:_case\d+)?\.npz|timeseries_case\d+\.csv|tables\.(?:json|md)|fig[0-9S][A-Za-z0-9_]*\.png|animation_case\d+\.gif)$"
)


def clear_results(out, keep=frozenset()) -> list:
    """Remove the result files (`RESULT_FILES`) of an earlier job from `out`, but those named
    in `keep`; no other file is touched. **Returns:** the paths removed."""
    removed = []
    for p in sorted(Path(out).iterdir()):
        if RESULT_FILES.match(p.name) and p.name not in keep and p.is_file():
            try:
                p.unlink()
            except OSError as e:
                raise ValueError(f"--out {out}: {p.name} of an earlier job cannot be removed ({e.strerror or e})") from None
            removed.append(p)
    return removed


def _run_job(job: SimJob, out: Path, *, force, figures, quiet, animate=False) -> dict:
    params = job.scenario.params
    records, tables, diverged, timing = {}, {"table5": {}, "table6": {}, "table7": {}}, {}, {}
    extra = {"settling_time": {}, "chattering": {}}
    window = job.window
    bar = progress.bar(total=len(job.cases), desc="cases", unit="case", quiet=quiet)
    report_progress(0, len(job.cases), "cases")
    stored = {}  # finished cases of this job, reused
    try:
        for case in job.cases:
            path = out / f"timeseries_case{case}.npz"
            if path.exists() and not force:
                key, health, rec = _read_case_file(path, job.configs[case].n_records)
                if key == job.case_key(case):
                    stored[case] = (rec, health)

        saved, saved_lock = set(stored), threading.Lock()
        report_progress(len(saved), len(job.cases), "cases")

        def save(case, rec, health):
            meta = {
                "key": job.case_key(case),
                "health": health,
                "case": case,
                "format": CASE_FILE_FORMAT,
                "window": list(window),
                "dof_names": list(params.dof_names),
            }
            save_npz(out / f"timeseries_case{case}.npz", rec, record_labels(rec, params), meta=meta)
            with saved_lock:  # the workers save side by side
                saved.add(case)
                report_progress(len(saved), len(job.cases), "cases")

        fresh = _run_cases(job, [c for c in job.cases if c not in stored], quiet, bar, save)
        for case in job.cases:
            path = out / f"timeseries_case{case}.npz"
            if case in stored:
                rec, health = stored[case]
                if not quiet:  # above the bar, on standard error
                    bar.write(f"case {case} ({CASE_NAMES[case]}): reusing {path}", file=sys.stderr)
            else:
                done, rec, health, timing[f"case{case}"] = next(fresh)
                assert done == case
            bar.update(1)
            records[case] = rec
            if health["diverged"]:
                names = loop_state_names(job.configs[case], job.scenario, job.gains[case], job.actuator_params, loop=job.loop(case))
                diverged[f"case{case}"] = {
                    "time": health["fail_time"],
                    "state": names[health["fail_index"]],
                    "threshold": job.configs[case].divergence_threshold,
                }
                for table in tables.values():
                    table[f"case{case}"] = None
                continue
            if job.actuator_params is not None:
                extra.setdefault("actuators", {})[f"case{case}"] = _actuator_table(rec, params)
            if job.scenario.plant_params.joint_limits is not None:
                extra.setdefault("joint_limits", {})[f"case{case}"] = joint_limit_table(rec, job.scenario.plant_params)
            m = compute_metrics(rec, window=window)
            tb = tables_from_metrics(m, params.n_dof)
            for t, table in tables.items():
                table[f"case{case}"] = tb[t]
            extra["settling_time"][f"case{case}"] = {
                f"t_{k}": (float(v) if np.isfinite(v) else None) for k, v in zip(EE_NAMES, np.asarray(m.settling))
            }  # None: never settles within +-0.01
            extra["chattering"][f"case{case}"] = {f"TV_tau{j + 1}": float(v) for j, v in enumerate(np.asarray(m.chattering))}
    finally:
        bar.close()
    paper, paper_doc = paper_values(job.preset, window, params.n_dof, job.cases)
    record_dt = job.configs[job.cases[0]].record_dt
    doc = dict(
        tables,
        units="SI (m, rad, N, N m, m/s^2, rad/s^2)",
        window=list(window),
        window_rule=f"RMS over ({window[0]:g}, {window[1]:g}] s, samples every {record_dt:g} s (Eq. 54)",
        tau_frame="body-frame input tau = J^-T tau_zeta",
        settling_time=extra["settling_time"],
        chattering=extra["chattering"],
        actuators=extra.get("actuators"),
        joint_limits=extra.get("joint_limits"),
        joint_limits_rule="over the whole run, trapezoidal in time: the fraction of the time each joint is beyond a stop (1), "
        "and its largest penetration (rad)"
        if extra.get("joint_limits")
        else None,
        actuators_rule="over the whole run, trapezoidal in time; saturation fractions of the time (1)"
        if job.actuator_params is not None
        else None,
        diverged=diverged,
        paper=paper_doc,
        preset=job.preset,
        timing=timing,
        config=job.raw,
        precision=job.precision,
        dof_names=list(params.dof_names),
        job_key=job.job_key(),
    )
    atomic_write(out / "tables.json", json.dumps(doc, indent=1, allow_nan=False, default=json_default))
    for case, rec in records.items():  # the physical signals as labelled CSV, beside each case's NPZ
        write_record_csv(out / f"timeseries_case{case}.csv", rec, params)
    atomic_write(out / "tables.md", tables_markdown(tables, paper, job.cases, window))
    figs = []
    if figures:
        from ..plotting import plot_actuators, plot_all

        progress.log("writing figures ...", quiet=quiet)
        figs = plot_all(records, out, dof_names=params.dof_names, window=window)
        if job.actuator_params is not None:
            figs += plot_actuators(records, job.actuator_params, out, dof_names=params.dof_names)
    anims = []
    if animate:
        from ..plotting import animate as write_animation

        for case, rec in records.items():
            if f"case{case}" not in diverged:
                title = f"case {case} ({CASE_NAMES[case]})" + (f", {job.preset}" if job.preset else "")
                anims.append(write_animation(rec, job.scenario.plant_params, out / f"animation_case{case}.gif", title=title, quiet=quiet))
    return {
        "tables": tables,
        "diverged": diverged,
        "figures": figs,
        "animations": anims,
        "records": records,
        "doc": doc,
        "window": window,
        "paper": paper,
    }


def _actuator_table(rec: dict, params) -> dict:
    """The actuator metrics of a flat record of `thrusters_and_motors` over the whole run:
    ``{column: {"value", "unit"}}`` (`uvms_jax.actuators.actuator_metric_columns`)."""
    from ..actuators import MotorAux, ThrusterAux, UVMSActuatorAux, actuator_metric_columns, actuator_metrics

    aux = UVMSActuatorAux(
        ThrusterAux(**{f: jnp.asarray(rec[f"actuator.thrusters.{f}"]) for f in ThrusterAux._fields}),
        MotorAux(**{f: jnp.asarray(rec[f"actuator.motors.{f}"]) for f in MotorAux._fields}),
    )
    cols = actuator_metric_columns(actuator_metrics(aux, jnp.asarray(rec["t"])), params.vehicle_dofs, params.dof_names[params.n_vehicle :])
    return {k: {"value": float(v), "unit": u} for k, (v, u) in cols.items()}


def joint_limit_table(rec: dict, plant) -> dict:
    """The joint stops' metrics of a flat record over the whole run: ``{column: {"value",
    "unit"}}`` with columns ``joint_limits.time_at_limit.qK`` (fraction of the time beyond
    a stop) and ``joint_limits.max_penetration.qK`` (rad) (`uvms_jax.dynamics.joint_limit_metrics`)."""
    from ..dynamics import joint_limit_columns, joint_limit_metrics

    q = np.asarray(rec["zeta"])[:, plant.n_vehicle :]
    cols = joint_limit_columns(joint_limit_metrics(plant.joint_limits, q, np.asarray(rec["t"])), plant.dof_names[plant.n_vehicle :])
    return {k: {"value": float(v), "unit": u} for k, (v, u) in cols.items()}


def conflict_message(out: Path, clash: list) -> str:
    """One line saying which files of `out` another job made and how to proceed."""
    files = ", ".join(f"{name} ({why})" for name, why in clash)
    return f"--out {out} holds results this run would replace: {files}; pass --force to replace them or choose another --out"


def paper_values(preset, window, n_dof: int, cases) -> tuple[dict, dict | None]:
    """The paper's Tables 5-7 to print beside ours, and to store in ``tables.json``.

    They belong to the paper's model and its window, (10, 50] s (Eq. 54): beside a preset's
    tables, or a run over another window (a 5 s run's RMS errors are those of the
    transient and would read as off by orders of magnitude), the printed tables get "-" and
    ``tables.json`` gets None.

    **Returns:** ``(tables to print, tables for tables.json or None)``.
    """
    from ..simulation.paper_values import PAPER_TABLES

    if preset is None and tuple(float(t) for t in window) == TABLE_WINDOW:
        return PAPER_TABLES, PAPER_TABLES
    return no_paper_values(n_dof, cases), None


def no_paper_values(n_dof: int, cases) -> dict:
    """Tables of the paper's layout with every value None: what ours stand beside for a
    model that is not the paper's (a preset), printed as "-"."""
    names = {
        "table5": [f"E_{k}" for k in EE_NAMES],
        "table6": [f"E_tau{j + 1}" for j in range(n_dof)],
        "table7": [f"E_d{j + 1}" for j in range(n_dof)],
    }
    return {k: {f"case{c}": dict.fromkeys(v) for c in (1, *cases)} for k, v in names.items()}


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
