"""A resumable Monte Carlo sweep: N random scenarios (and optionally a gain grid) x cases.

`Sweep.from_args` validates everything (before anything is compiled); `run_sweep` runs it:
per case, ONE compiled batched rollout (`batched_rollout`) is applied to chunks of the same
size (the last one padded with repeated members whose results are dropped). The members of
a sweep are the pairs (grid point g, scenario i), member k = g * N + i (without a grid: the
scenarios). Every finished chunk is written at once, atomically, to
``OUT/chunks/caseK_chunkIIII.npz`` with a hash of the configuration; a later run with the
same configuration skips it. A folder made with other options, or holding a damaged chunk
file, is refused (`SweepConflict`) unless ``force``. When every chunk is there, the
per-scenario table, the summary and the figures are written.

Scenario i is the same for every case and every grid point (common random numbers: the cases
and the gains are compared on the same worlds) and does not depend on the chunk size: it is
drawn from ``fold_in(key(seed), i)``. A sweep may be split over processes (`run_sweep`'s
``shard``): each computes a disjoint set of chunks, into one folder or several
(`merge_sweeps` gives the union).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np
from jax.sharding import Mesh

import uvms_jax.progress as progress_report
from uvms_jax.cli.job import SimJob
from uvms_jax.control import CASE_NAMES, CASES
from uvms_jax.files import (
    atomic_savez,
    atomic_write,
    check_output_dir,
    json_default,
    load_npz,
    save_npz,
)
from uvms_jax.reliability import (
    DamagedFile,
    FolderLock,
    check_budget,
    holder,
    read_npz,
    remove_stale_temporaries,
    report_progress,
    stable_key,
    tmp_path,
)
from uvms_jax.simulation import EE_NAMES, SimConfig, loop_state_names

from .batch import batch_mesh, chunk_batching, compile_batched_rollout, place_batch, sweep_window
from .grid import gain_grid
from .paths import check_paths, needs_separate_kinematics, path_unit
from .sampling import (
    ScenarioFactors,
    SweepDistributions,
    factor_columns,
    load_sweep_file,
    sample_with_factors,
    validate_distributions,
)

__all__ = [
    "CHUNK_FORMAT",
    "FAST_COMPILE_OPTIONS",
    "MAX_SEED",
    "Sweep",
    "SweepConflict",
    "SweepResults",
    "chunk_data",
    "chunk_path",
    "column_units",
    "diverged_members",
    "load_sweep",
    "member_range_chunks",
    "merge_sweeps",
    "metric_columns",
    "per_scenario_columns",
    "run_sweep",
    "shard_chunks",
    "summarize",
]

#: Bumped when the content of a chunk file changes meaning.
CHUNK_FORMAT = 2
#: XLA options of ``fast_compile``: 10-20 % less compile time, about 1.3x the run time
#: (measured on one case, 16 members mapped: 8.9 -> 7.2 s; 64 members vectorised, recursive
#: form: 113 -> 100 s); worth it only for short sweeps and tests.
FAST_COMPILE_OPTIONS = {"xla_backend_optimization_level": 0}
DEFAULT_N = 16
DEFAULT_CHUNK = 16
#: Largest seed: the PRNG key takes an unsigned 32-bit integer.
MAX_SEED = 2**32 - 1
_METRIC_FIELDS = ("E_ee", "E_tau", "E_d", "settling", "chattering")
CONFIG_FILE = "sweep_config.json"


class SweepConflict(ValueError):
    """The output folder holds results this sweep would replace or cannot use (made with
    other options, or a damaged chunk file); the message says what and what to do."""


def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


@dataclasses.dataclass
class Sweep:
    """A validated sweep: the per-case simulation job, the distributions, the gain grid and
    the chunking.

    `n` is the number of sampled scenarios (per grid point); with ``sampled=False`` the one
    nominal scenario of the job is used instead (a gain grid on the paper's scenario).
    `grid` is None or ``{gain name: (G,) values of each grid point}`` (the product already
    formed, `gain_grid`). Build it with `Sweep.from_args`.
    """

    n: int
    seed: int
    chunk: int
    job: SimJob
    dist: SweepDistributions
    window: tuple
    mesh: Any
    compiler_options: dict | None
    grid: dict | None = None
    sampled: bool = True
    grid_axes: dict | None = None

    @classmethod
    def from_args(
        cls,
        n: int | None = None,
        *,
        cases=(1, 2, 3, 4),
        seed: int = 0,
        chunk: int | None = None,
        duration: float = 50.0,
        dt: float = SimConfig.dt,
        distributions: SweepDistributions | str | os.PathLike | None = None,
        gains=None,
        grid: dict | None = None,
        precision: str = "float64",
        mesh="auto",
        window=None,
        fast_compile: bool = False,
        preset: str | None = None,
        allocation: str | None = None,
    ) -> Sweep:
        """Validate the arguments (``ValueError`` naming the bad one) and build the job.

        **Arguments:**
        - `n`: number of random scenarios (> 0). Default 16; with a grid, None runs every
          grid point on the job's nominal scenario only (no sampling).
        - `cases`: controller cases (1-4). `seed`: integer in [0, 2^32 - 1].
        - `chunk`: members per compiled batch (default ``min(16, members)`` rounded up to
          a multiple of the device count); with several devices a multiple of their number.
        - `duration`, `dt`: rollout length and RK4 step, s.
        - `distributions`: `SweepDistributions`, or a TOML file with a ``[distributions]``
          table overriding ``sweeps/default.toml`` and optionally a ``[grid]`` table, or
          None (the defaults).
        - `gains`: None, or a TOML file as ``uvms-sim --config`` reads it (``[gains]``,
          ``[gains_caseK]``, and optionally the model/scenario tables of
          `uvms_jax.cli.job`).
        - `grid`: ``{gain name: values}`` (`sweeps.grid.parse_grid_spec`); overrides the
          same names of the file's ``[grid]`` table. Every combination is run.
        - `precision`: "float64" or "float32".
        - `mesh`: "auto" (shard the batch axis over ``jax.local_devices()`` when there are several),
          None (one device) or a one-axis `Mesh` named "batch".
        - `window`: metrics window (t0, t1], default `sweep_window(duration)`.
        - `fast_compile`: compile with `FAST_COMPILE_OPTIONS`.
        - `preset`, `allocation`: a vehicle of `uvms_jax.presets` and its thrust allocation
          (as `uvms_jax.simulation.SimJob.from_args`; the file of `gains` may also name
          them): its model, task, thrusters and motors replace the paper's.
        """
        if n is not None and (not _is_int(n) or n <= 0):
            raise ValueError(f"n = {n!r}: the number of scenarios must be an integer in [1, inf)")
        if not _is_int(seed) or not 0 <= seed <= MAX_SEED:
            raise ValueError(f"seed = {seed!r}: must be an integer in [0, {MAX_SEED}]")
        cases = tuple(cases)
        for c in cases:
            if not _is_int(c) or c not in CASES:
                raise ValueError(f"cases: {c!r} is not a case; allowed values are {CASES}")
        if precision not in ("float64", "float32"):
            raise ValueError(f"precision = {precision!r}: allowed values are ('float64', 'float32')")
        for name, v in (("duration", duration), ("dt", dt)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: allowed range is (0, inf) s")
        if isinstance(distributions, SweepDistributions):
            dist, file_grid = validate_distributions(distributions), {}
        else:
            dist, file_grid = load_sweep_file(distributions)
        axes = {**file_grid, **(grid or {})}
        sampled = n is not None or not axes
        n = (DEFAULT_N if n is None else n) if sampled else 1
        if isinstance(mesh, str):
            if mesh != "auto":
                raise ValueError(f"mesh = {mesh!r}: give 'auto', None or a jax.sharding.Mesh")
            mesh = batch_mesh()
        if mesh is not None and (not isinstance(mesh, Mesh) or mesh.axis_names != ("batch",)):
            raise ValueError("mesh: must be a jax.sharding.Mesh with the single axis 'batch'")
        n_dev = 1 if mesh is None else mesh.size
        win = sweep_window(float(duration)) if window is None else tuple(float(w) for w in window)
        if len(win) != 2 or not (0 <= win[0] < win[1] <= duration):
            raise ValueError(f"window = {window!r}: expected (t0, t1) with 0 <= t0 < t1 <= duration")
        job = SimJob.from_args(
            cases=cases,
            duration=float(duration),
            dt=float(dt),
            precision=precision,
            config=gains,
            config_option="--gains",
            preset=preset,
            allocation=allocation,
        )
        if sampled:
            check_paths(dist.paths, job.scenario)  # every path exists, every draw in its leaf's range
        table = None
        if axes:
            for case in job.cases:  # every case's grid must be valid (the base gains may differ per case)
                _, table = gain_grid(job.gains[case], axes)
        members = n * (1 if table is None else len(next(iter(table.values()))))
        if chunk is None:
            chunk = -(-min(DEFAULT_CHUNK, members) // n_dev) * n_dev
        if not _is_int(chunk) or chunk <= 0:
            raise ValueError(f"chunk = {chunk!r}: must be an integer in [1, inf)")
        if chunk % n_dev:
            raise ValueError(f"chunk = {chunk}: must be a multiple of the {n_dev} devices the batch is sharded over")
        cfg0 = job.configs[job.cases[0]]
        n_dof = job.scenario.params.n_dof
        # One chunk holds per member its scenario, its loop state through the RK4 stages and
        # its metrics: about 64 state-sized vectors (2 (26 + 20 N + 2 N^2) values each).
        check_budget(
            cfg0.duration / cfg0.dt,
            64,
            2 * (26 + 20 * n_dof + 2 * n_dof * n_dof),
            chunk,
            option="duration/dt",
            batch_option="chunk",
        )
        opts = dict(FAST_COMPILE_OPTIONS) if fast_compile else None
        return cls(
            int(n),
            int(seed),
            int(chunk),
            job,
            dist,
            win,
            mesh,
            opts,
            table,
            sampled,
            {k: np.asarray(v, float) for k, v in axes.items()} or None,
        )

    @property
    def cases(self) -> tuple:
        return self.job.cases

    @property
    def n_grid(self) -> int:
        """Number of grid points (1 without a grid)."""
        return 1 if self.grid is None else len(next(iter(self.grid.values())))

    @property
    def members(self) -> int:
        """Members per case: grid points x scenarios."""
        return self.n_grid * self.n

    @property
    def batching(self) -> str:
        """How a chunk runs (`uvms_jax.dynamics.batch_mode`): "map", member by member (the
        Jacobian form on a CPU), or "vmap", vectorised."""
        return chunk_batching(self.job.configs[self.cases[0]].dynamics_method, self.chunk, self.mesh)

    @property
    def n_chunks(self) -> int:
        return -(-self.members // self.chunk)

    def chunk_key(self, case) -> str:
        """Hash of everything that determines a chunk's numbers (stored in each chunk file)."""
        blob = {
            "format": CHUNK_FORMAT,
            "job": self.job.case_key(case),
            "sweep": {k: v for k, v in self.describe().items() if k not in ("job", "cases")},
        }
        return stable_key(blob)  # canonical decimals (equal across machines) and the package version

    def fingerprint(self) -> str:
        """Hash of the whole configuration (every case): equal for the parts of one sweep."""
        blob = {"sweep": self.describe(), "chunks": {str(c): self.chunk_key(c) for c in self.cases}}
        return stable_key(blob)

    def describe(self) -> dict:
        """The effective configuration (JSON-ready); with the names the tables need."""
        p = self.job.scenario.params
        cfg = self.job.configs[self.cases[0]]
        return {
            "n": self.n,
            "sampled": self.sampled,
            "seed": self.seed,
            "chunk": self.chunk,
            "cases": list(self.cases),
            "duration": cfg.duration,
            "dt": cfg.dt,
            "record_dt": cfg.record_dt,
            "window": list(self.window),
            "precision": self.job.precision,
            "devices": 1 if self.mesh is None else int(self.mesh.size),
            "batching": self.batching,
            "fast_compile": self.compiler_options is not None,
            "grid": None if self.grid is None else {k: np.asarray(v).tolist() for k, v in self.grid_axes.items()},
            "distributions": self.dist.to_dict(),
            "job": self.job.raw,
            "dof_names": list(p.dof_names),
            "state_names": loop_state_names(
                cfg, self.job.scenario, self.job.gains[cfg.case], self.job.actuator_params, loop=self.job.loop(cfg.case)
            ),
            "actuator_units": self.actuator_units(),
        }

    def actuator_units(self) -> dict | None:
        """Column -> unit of the actuator metrics (None without a preset's actuators)."""
        if self.job.actuator_params is None:
            return None
        from uvms_jax.actuators import MotorMetrics, ThrusterMetrics, actuator_metric_columns

        p, ap = self.job.scenario.params, self.job.actuator_params
        m, k, nj = np.shape(ap.thrusters.thrust_max)[0], p.n_vehicle, p.n_joints
        zeros = {
            "thrusters": ThrusterMetrics(np.zeros(m), np.zeros(m), np.zeros(k), 0.0),
            "motors": MotorMetrics(np.zeros(nj), np.zeros(nj), np.zeros(nj)),
        }
        cols = actuator_metric_columns(zeros, p.vehicle_dofs, p.dof_names[p.n_vehicle :])
        return {name: unit for name, (_, unit) in cols.items()}

    def meta(self) -> dict:
        """`describe` with the grid table and the fingerprint: what ``sweep_config.json`` holds."""
        d = self.describe()
        d["grid_points"] = None if self.grid is None else {k: np.asarray(v).tolist() for k, v in self.grid.items()}
        d["fingerprint"] = self.fingerprint()
        d["chunk_keys"] = {str(c): self.chunk_key(c) for c in self.cases}
        d["n_chunks"] = self.n_chunks
        return d


def _meta(sw) -> dict:
    return sw.meta() if isinstance(sw, Sweep) else sw


# ------------------------------------------------------------------------------ names and units
def _lin(name) -> bool:
    return name in ("x", "y", "z")


def metric_columns(dof_names) -> list[tuple[str, str, str, int]]:
    """(column, Metrics field, unit, component) for every per-scenario metric:
    E_x..E_psi (Table 5), E_tau1..N (Table 6), E_d1..N (Table 7), settling times
    t_settle_x..psi and chattering indices TV_tau1..N."""
    ee_unit = lambda k: "m" if k < 3 else "rad"
    cols = [(f"E_{k}", "E_ee", ee_unit(i), i) for i, k in enumerate(EE_NAMES)]
    cols += [(f"E_tau{j + 1}", "E_tau", "N" if _lin(d) else "N m", j) for j, d in enumerate(dof_names)]
    cols += [(f"E_d{j + 1}", "E_d", "m/s^2" if _lin(d) else "rad/s^2", j) for j, d in enumerate(dof_names)]
    cols += [(f"t_settle_{k}", "settling", "s", i) for i, k in enumerate(EE_NAMES)]
    cols += [(f"TV_tau{j + 1}", "chattering", "N/s" if _lin(d) else "N m/s", j) for j, d in enumerate(dof_names)]
    return cols


#: Units of the scalar factor columns (`sampling.factor_columns`); "-": dimensionless.
FACTOR_UNITS = {
    "current_speed": "m/s",
    "current_heading": "rad",
    "unc_mass": "-",
    "unc_coriolis": "-",
    "unc_damping": "-",
    "unc_restoring": "-",
    "added_mass_scale_mean": "-",
    "drag_scale_mean": "-",
    "disturbance_severity": "-",
    "disturbance_omega_scale_mean": "-",
    "zeta0_offset_max": "m or rad",
    "noise_seed": None,
}


def column_units(meta) -> dict:
    """Column -> unit (None: a label or count) of ``per_scenario.csv``/``.npz``."""
    meta = _meta(meta)
    units = {"case": None, "grid_point": None}
    for name in meta["grid_points"] or {}:
        units[name] = None  # a gain of Table 4 (units as the gain's, see uvms_jax.control.Gains)
    units["index"] = None
    units.update({col: unit for col, _, unit, _ in metric_columns(meta["dof_names"])})
    units.update(meta.get("actuator_units") or {})
    units.update({"diverged": None, "fail_time": "s", "fail_state": None})
    if meta["sampled"]:
        units.update(FACTOR_UNITS)
        units.update(_path_units(meta))
    units.update({"window_t0": "s", "window_t1": "s"})
    return units


def _path_units(meta) -> dict:
    """Units of the path keys' columns (``key``; a draw per element: ``key[j]``, the same unit)."""
    out = {}
    for k, v in meta["distributions"].items():
        if "." in k:
            out[k] = path_unit(k, v.get("apply", "set") if isinstance(v, dict) else "set")
    return out


def _header(name, unit) -> str:
    return name if unit is None else f"{name} [{unit}]"


def _factor_labels(meta) -> dict:
    """Labels of the full factor arrays in the NPZ."""
    dof = meta["dof_names"]
    z_units = ["m" if _lin(d) else "rad" for d in dof]
    veh = ["X_udot", "Y_vdot", "Z_wdot", "K_pdot", "M_qdot", "N_rdot"]
    lin6 = ["X_u", "Y_v", "Z_w", "K_p", "M_q", "N_r"]
    lab = lambda coords, units: {"dims": ["scenario", "component"], "coords": [None, coords], "units": units}
    return {
        "factor_current_speed": {"dims": ["scenario"], "units": "m/s"},
        "factor_current_heading": {"dims": ["scenario"], "units": "rad"},
        "factor_uncertainty": lab(["mass", "coriolis", "damping", "restoring"], "-"),
        "factor_added_mass_scale": lab([*veh, "C_M"], "-"),
        "factor_drag_scale": lab([*lin6, *(f"{k}|{k[2]}|" for k in lin6), "C_D"], "-"),
        "factor_amplitude_scale": lab(dof, "-"),
        "factor_omega_scale": lab(dof, "-"),
        "factor_phase_offset": lab(dof, "rad"),
        "factor_zeta0_offset": lab(dof, z_units),
        "factor_noise_seed": {"dims": ["scenario"], "units": None},
    }


# ------------------------------------------------------------------------------ files
def chunk_path(out, case, i) -> Path:
    return Path(out) / "chunks" / f"case{case}_chunk{i:04d}.npz"


def chunk_rows(members: int, chunk: int, i: int) -> int:
    """Members in chunk `i` (the last one may be short; its padding is not stored)."""
    return int(min(chunk, members - i * chunk))


def _members_of(meta: dict) -> int:
    grid = meta.get("grid_points")
    return int(meta["n"]) * (1 if not grid else len(next(iter(grid.values()))))


def _read_chunk(path: Path, key: str, rows: int | None = None):
    """``("ok", arrays)``, ``("missing", None)``, ``("damaged", reason)`` or ``("other", None)``.

    A chunk of this sweep (its ``_key`` equal to `key`) must hold every metric, health and
    ``index`` field, each with `rows` rows (when given): a file with one row of two would
    otherwise give one member's metrics to both."""
    if not path.exists():
        return "missing", None
    try:
        z = read_npz(path, remedy="delete it (it is recomputed) or use --force")
    except DamagedFile as e:
        return "damaged", str(e).split("damaged (", 1)[-1].rsplit(");", 1)[0]
    if "_key" not in z:
        return "damaged", "no configuration hash in it"
    if str(z["_key"]) != key:
        return "other", None
    data = {k: v for k, v in z.items() if not k.startswith("_")}
    need = [*_METRIC_FIELDS, "health_diverged", "index"]
    lacking = [f for f in need if f not in data]
    if lacking:
        return "damaged", f"no {', '.join(lacking)} in it"
    n = rows if rows is not None else len(data["index"])
    for k, v in data.items():
        if np.ndim(v) < 1 or np.shape(v)[0] != n:
            return "damaged", f"{k} has {np.shape(v)[0] if np.ndim(v) else 0} rows, expected {n}"
    return "ok", data


def _differences(old: dict, new: dict) -> list[str]:
    skip = ("job", "state_names", "dof_names", "fingerprint", "chunk_keys", "n_chunks", "grid_points", "figures")
    keys = [k for k in new if k not in skip]

    def short(v):
        text = json.dumps(v, default=json_default)
        return text if len(text) <= 60 else text[:57] + "..."

    out = []
    for k in keys:
        if old.get(k) != json.loads(json.dumps(new[k], default=json_default)):
            out.append(f"{k}: {short(old.get(k))} there, {short(new[k])} now")
    if not out and old.get("job") != json.loads(json.dumps(new["job"], default=json_default)):
        out.append("the model, gains or simulation settings (--gains file)")
    return out or ["the software version or the configuration hash"]


# The results of a sweep folder (what --force clears, whose temporaries are removed); no other file is touched.
_RESULTS = re.compile(r"^(?:per_scenario\.(?:csv|npz)|summary\.(?:csv|json)|sweep_[a-z0-9_]+\.png)$")
_NAMES = re.compile(
    r"^(?:case\d+_chunk\d+\.npz|per_scenario\.(?:csv|npz)|summary\.(?:csv|json)|sweep_config\.json|sweep_[a-z0-9_]+\.png|\.write_check)$"
)
_CHUNK = re.compile(r"^case(\d+)_chunk(\d+)\.npz$")


def _remove_stale_temporaries(folder: Path) -> None:
    """Remove temporary files left by a killed process (`uvms_jax.reliability.remove_stale_temporaries`:
    this host's, of processes that are gone; older unnamed-host ones only when this process
    holds the folder alone)."""
    lock = holder(folder.parent if folder.name == "chunks" else folder)
    remove_stale_temporaries(folder, alone=bool(lock and lock.alone), names=_NAMES)


def _existing_chunks(out: Path) -> set:
    """``{(case, i)}`` of the chunk files in `out/chunks` (one listing, whatever the chunk count)."""
    try:
        names = os.listdir(out / "chunks")
    except OSError:
        return set()
    return {(int(m[1]), int(m[2])) for m in map(_CHUNK.match, names) if m}


def clear_results(out: Path, chunks=None) -> None:
    """Remove an earlier sweep's outputs from `out` and its chunk files (those of `chunks`,
    a set of chunk indices of any case; all when None): ``--force`` leaves one sweep's files."""
    for p in sorted(out.iterdir()) if out.is_dir() else ():
        if _RESULTS.match(p.name):
            p.unlink(missing_ok=True)
    for case, i in _existing_chunks(out):
        if chunks is None or i in chunks:
            chunk_path(out, case, i).unlink(missing_ok=True)


def check_folder(sw: Sweep, out, *, force: bool = False) -> dict:
    """Check `out` before anything is compiled: writable, and holding no results of
    another sweep (``sweep_config.json`` or chunk files made with other options) and no
    damaged chunk file, unless `force`.

    **Returns:** ``{(case, i): arrays}`` of the chunks already there (empty with `force`).

    **Raises:** ``ValueError`` for an unusable folder, `SweepConflict` for results it would
    replace or cannot read.
    """
    out = check_output_dir(out)
    _remove_stale_temporaries(out)
    _remove_stale_temporaries(out / "chunks")
    meta = sw.meta()
    cfg_file = out / CONFIG_FILE
    if cfg_file.exists() and not force:
        try:
            old = json.loads(cfg_file.read_text())
            if not isinstance(old, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as e:
            raise SweepConflict(f"{cfg_file}: damaged ({e}); delete it or use --force") from None
        if old.get("fingerprint") != meta["fingerprint"]:
            raise SweepConflict(
                f"--out {out}: holds a sweep made with other options ({'; '.join(_differences(old, meta))}); "
                "use another --out, or --force to replace its results"
            )
    done = {}
    if force:
        return done
    there = _existing_chunks(out)
    for case in sw.cases:
        key = sw.chunk_key(case)
        for i in sorted(i for c, i in there if c == case and i < sw.n_chunks):
            path = chunk_path(out, case, i)
            status, data = _read_chunk(path, key, chunk_rows(sw.members, sw.chunk, i))
            if status == "damaged":
                raise SweepConflict(f"{path}: damaged ({data}); delete it (it is recomputed) or use --force")
            if status == "other":
                raise SweepConflict(f"{path}: made with other options than this sweep; use another --out, or --force to replace it")
            if status == "ok":
                done[(case, i)] = data
    return done


def member_range_chunks(sw: Sweep, start: int, stop: int) -> range:
    """The chunks of members ``start <= k < stop`` (``--range START:STOP``); both ends must
    fall on chunk boundaries (multiples of the chunk size, or `stop` = the member count)."""
    m, c = sw.members, sw.chunk
    if not (_is_int(start) and _is_int(stop) and 0 <= start < stop <= m):
        raise ValueError(f"--range {start}:{stop}: expected 0 <= START < STOP <= {m} (the members per case)")
    if start % c or (stop % c and stop != m):
        raise ValueError(f"--range {start}:{stop}: START and STOP must be multiples of the chunk size {c} (or STOP = {m})")
    return range(start // c, -(-stop // c))


def shard_chunks(n_chunks: int, shard) -> range:
    """The chunk indices of part I of K (``shard = (I, K)``, 0 <= I < K): a contiguous range,
    the parts together cover every chunk once. A `range` is returned as it is (`member_range_chunks`)."""
    if shard is None:
        return range(n_chunks)
    if isinstance(shard, range):
        return shard
    i, k = shard
    if not (_is_int(i) and _is_int(k) and k >= 1 and 0 <= i < k):
        raise ValueError(f"shard = {i}/{k}: expected I/K with K >= 1 and 0 <= I < K")
    return range(i * n_chunks // k, (i + 1) * n_chunks // k)


def _chunk_inputs(sw: Sweep, case: int, i: int, key):
    """The batch of chunk `i`: (args, in_axes, indices, grid indices, factors, valid)."""
    ks = np.arange(i * sw.chunk, (i + 1) * sw.chunk)
    valid = int(min(sw.chunk, sw.members - i * sw.chunk))
    kc = np.minimum(ks, sw.members - 1)  # padding repeats the last member; its results are dropped
    g_idx, s_idx = kc // sw.n, kc % sw.n
    fac = None
    if sw.sampled:
        fac, sc = sample_with_factors(key, s_idx, sw.job.scenario, sw.dist)
        s_axis = 0
    else:
        sc, s_axis = sw.job.scenario, None
        s_idx = np.full_like(s_idx, -1)
    if sw.grid is None:
        gains, g_axis = sw.job.gains[case], None
    else:
        stacked, _ = gain_grid(sw.job.gains[case], sw.grid_axes, validate=False)
        gains, g_axis = jax.tree_util.tree_map(lambda x: x[g_idx], stacked), 0
    return (sc, gains, sw.job.clik), (s_axis, g_axis, None), s_idx, g_idx, fac, valid


def _config_for(sw: Sweep, case):
    cfg = sw.job.configs[case]
    if sw.sampled and (sw.dist.noise_zeta > 0 or sw.dist.noise_zeta_dot > 0 or needs_separate_kinematics(sw.dist.paths)):
        # the controller sees noisy measurements only with this static switch on; with it the
        # plant's kinematics is computed apart from the model's (a path key may make them differ)
        cfg = dataclasses.replace(cfg, measurement_noise=True)
    return cfg


# ------------------------------------------------------------------------------ running
def run_sweep(
    sweep: Sweep | None = None,
    out=None,
    *,
    force: bool = False,
    stop_after: int | None = None,
    shard=None,
    on_chunk: Callable | None = None,
    figures: bool = True,
    progress: bool = True,
    log: Callable | None = None,
    **kwargs,
) -> dict:
    """Run (or resume) a sweep and write its outputs.

    **Arguments:**
    - `sweep`: a `Sweep`, or None to build one from `kwargs` (`Sweep.from_args`).
    - `out`: output folder (default ``./sweep_out``).
    - `force`: recompute every chunk and replace the folder's results even when they were
      made with other options (without it such a folder is refused: `SweepConflict`).
    - `stop_after`: compute at most this many chunks in this call, then return
      (``complete=False`` if any are left); a later call resumes.
    - `shard`: ``(I, K)``: compute only part I of K of the chunks (`shard_chunks`), or a
      `range` of chunk indices (`member_range_chunks`); the outputs are written once every
      chunk of the sweep is in `out`.
    - `on_chunk`: called as ``on_chunk(case, index, path, computed)`` after each chunk.
    - `figures`: write the PNG figures; `progress`: progress bar and compile times on
      stderr; `log`: where other messages go (default: stderr).

    **Returns:** a dict with ``complete``; ``computed`` and ``reused`` lists of
    (case, chunk index); ``missing`` (chunks of other parts not yet in `out`); when
    complete also ``per_scenario`` (case -> dict of NumPy columns), ``summary`` (as in
    ``summary.json``), ``diverged`` (`diverged_members`) and ``files``.
    """
    if sweep is not None and kwargs:
        raise ValueError(f"run_sweep: give either a Sweep or its arguments, not both (got {sorted(kwargs)})")
    sw = Sweep.from_args(**kwargs) if sweep is None else sweep
    if log is None:
        log = lambda msg: progress_report.log(msg, quiet=not progress)
    out = Path("sweep_out" if out is None else out)
    mine = shard_chunks(sw.n_chunks, shard)
    check_output_dir(out)
    with FolderLock(out, "uvms-sweep", part=part_name(shard)):
        done = check_folder(sw, out, force=force)
        if force:
            clear_results(out, None if shard is None else set(mine))
        return _run_sweep(sw, out, done, mine, stop_after=stop_after, shard=shard, on_chunk=on_chunk, figures=figures, progress=progress)


def part_name(shard) -> str | None:
    """The lock name of a part of a sweep (``shard-I-of-K``, ``chunks-A-B``), None for the whole."""
    if shard is None:
        return None
    if isinstance(shard, range):
        return f"chunks-{shard.start}-{shard.stop}"
    return f"shard-{shard[0]}-of-{shard[1]}"


def _run_sweep(sw, out, done, mine, *, stop_after, shard, on_chunk, figures, progress) -> dict:
    (out / "chunks").mkdir(exist_ok=True)
    meta = sw.meta()
    # whether this run draws figures: not an option of the numbers (outside the fingerprint);
    # a --merge of the parts follows it
    atomic_write(out / CONFIG_FILE, json.dumps({**meta, "figures": bool(figures)}, indent=1, default=json_default))
    key = jax.random.key(sw.seed)
    computed, reused, budget = [], [], stop_after
    total = len(mine) * len(sw.cases)
    # counted over the chunks found (not over every chunk: a sweep may have millions)
    n_done = sum(1 for c, i in done if c in sw.cases and i in mine)
    report_progress(n_done, total, "chunks")
    for case in sw.cases:
        cfg = _config_for(sw, case)
        ckey = sw.chunk_key(case)
        n_there = sum(1 for c, i in done if c == case and i in mine)
        exe = None
        with progress_report.bar(total=len(mine), desc=f"case {case}", unit="chunk", quiet=not progress, initial=n_there) as bar:
            for i in mine:
                path = chunk_path(out, case, i)
                if (case, i) in done:
                    reused.append((case, i))
                    if on_chunk is not None:
                        on_chunk(case, i, path, False)
                    continue
                if budget is not None and budget <= 0:
                    return {"complete": False, "computed": computed, "reused": reused, "missing": [], "out": out}
                args, in_axes, s_idx, g_idx, fac, valid = _chunk_inputs(sw, case, i, key)
                args = place_batch(args, in_axes, sw.mesh)
                if exe is None:
                    bar.clear()
                    with progress_report.compiling(f"case {case} ({CASE_NAMES[case]}), chunks of {sw.chunk}", quiet=not progress):
                        exe = compile_batched_rollout(
                            cfg,
                            args,
                            in_axes=in_axes,
                            mesh=sw.mesh,
                            window=sw.window,
                            compiler_options=sw.compiler_options,
                            loop=sw.job.loop(case),
                            actuator_params=sw.job.actuator_params,
                        )
                    bar.refresh()
                metrics, health, act = exe(*args, sw.job.actuator_params)
                data = chunk_data(s_idx, metrics, health, fac, valid, grid_index=g_idx if sw.grid is not None else None, actuators=act)
                atomic_savez(path, _key=np.asarray(ckey), **data)
                done[(case, i)] = data
                computed.append((case, i))
                n_done += 1
                report_progress(n_done, total, "chunks")
                if budget is not None:
                    budget -= 1
                bar.update(1)
                bar.set_postfix_str(f"{valid} members/chunk", refresh=False)
                if on_chunk is not None:
                    on_chunk(case, i, path, True)
    missing = []
    if shard is not None:  # the other parts may have finished into the same folder
        for case in sw.cases:
            ckey = sw.chunk_key(case)
            for i in range(sw.n_chunks):
                if (case, i) not in done:
                    status, data = _read_chunk(chunk_path(out, case, i), ckey, chunk_rows(sw.members, sw.chunk, i))
                    if status == "ok":
                        done[(case, i)] = data
                    else:
                        missing.append((case, i))
    if missing:
        return {"complete": False, "computed": computed, "reused": reused, "missing": missing, "out": out}
    results = {case: _concat([done[(case, i)] for i in range(sw.n_chunks)]) for case in sw.cases}
    res = write_outputs(meta, out, results, figures=figures)
    return {"complete": True, "computed": computed, "reused": reused, "missing": [], "out": out, **res}


def _concat(parts) -> dict:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def chunk_data(indices, metrics, health, factors, valid=None, *, grid_index=None, actuators=None) -> dict:
    """The NumPy arrays of one chunk file (the first `valid` members; padding dropped):
    the metrics, ``health_*``, ``factor_*`` (when sampled), ``index`` (scenario index,
    -1 for the nominal scenario), ``grid_index`` (with a grid) and ``actuator_*`` (the
    actuator metrics of a preset's thrusters and motors)."""
    valid = len(indices) if valid is None else valid
    data = {f: np.asarray(getattr(metrics, f))[:valid] for f in _METRIC_FIELDS}
    data.update({f"actuator_{k}": np.asarray(v)[:valid] for k, v in (actuators or {}).items()})
    data.update({f"health_{f}": np.asarray(v)[:valid] for f, v in health._asdict().items()})
    if factors is not None:
        data.update({f"factor_{f}": np.asarray(v)[:valid] for f, v in factors._asdict().items() if f != "paths"})
        data.update({f"path_{k}": np.asarray(v)[:valid] for k, v in (factors.paths or {}).items()})
    data["index"] = np.asarray(indices)[:valid]
    if grid_index is not None:
        data["grid_index"] = np.asarray(grid_index)[:valid]
    return data


def per_scenario_columns(sw, results: dict) -> dict:
    """Per case, the columns of ``per_scenario.csv`` from its concatenated chunk arrays:
    case, (grid_point and the grid's gains), index, the metrics (NaN for a diverged
    member), diverged, fail_time, fail_state, (the scalar scenario factors,
    `factor_columns`) and the metrics window. `sw`: a `Sweep` or its ``sweep_config.json``."""
    meta = _meta(sw)
    names = meta["state_names"]
    table = meta["grid_points"]
    w0, w1 = meta["window"]
    out = {}
    for case, r in results.items():
        div = r["health_diverged"].astype(bool)
        m = len(div)
        cols = {"case": np.full(m, case)}
        if table is not None:
            g = r["grid_index"]
            cols["grid_point"] = g
            cols.update({name: np.asarray(v, float)[g] for name, v in table.items()})
        cols["index"] = r["index"]
        for col, field, _, j in metric_columns(meta["dof_names"]):
            v = r[field][:, j].astype(float)
            cols[col] = np.where(div, np.nan, v)  # a diverged member's metrics are meaningless
        for k in sorted(r):
            if k.startswith("actuator_"):
                cols[k[len("actuator_") :]] = np.where(div, np.nan, r[k].astype(float))
        cols["diverged"] = div
        cols["fail_time"] = r["health_fail_time"].astype(float)
        cols["fail_state"] = np.asarray([names[k] if d else "" for k, d in zip(r["health_fail_index"], div)], dtype=object)
        if meta["sampled"]:
            paths = {k[len("path_") :]: v for k, v in r.items() if k.startswith("path_")}
            fac = ScenarioFactors(**{f: r[f"factor_{f}"] for f in ScenarioFactors._fields if f != "paths"}, paths=paths)
            cols.update(factor_columns(fac))
        cols["window_t0"] = np.full(m, float(w0))
        cols["window_t1"] = np.full(m, float(w1))
        out[case] = cols
    return out


def diverged_members(per_scenario: dict) -> list[dict]:
    """Every diverged member: case, scenario index, grid point (or None), fail time (s) and
    the first state that left the finite range."""
    rows = []
    for case, c in per_scenario.items():
        for r in np.flatnonzero(c["diverged"]):
            rows.append(
                {
                    "case": int(case),
                    "index": int(c["index"][r]),
                    "grid_point": int(c["grid_point"][r]) if "grid_point" in c else None,
                    "time": float(c["fail_time"][r]),
                    "state": str(c["fail_state"][r]),
                }
            )
    return rows


def _quantile(x: np.ndarray, q: float) -> float:
    """Linear-interpolated quantile that handles +inf (never settled) without inf - inf."""
    x = np.sort(x)
    pos = q * (len(x) - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    if lo == hi or not np.isfinite(x[hi]):
        return float(x[lo] if lo == hi or pos - lo < 1e-12 else x[hi])
    return float(x[lo] + (pos - lo) * (x[hi] - x[lo]))


def _stats(c: dict, rows: np.ndarray, cols) -> dict:
    div = c["diverged"][rows]
    fails = {}
    for s in c["fail_state"][rows][div]:
        fails[s] = fails.get(s, 0) + 1
    m = {}
    for col, _, unit, _ in cols:
        v = c[col][rows][~div]
        m[col] = {
            "unit": unit,
            "median": _quantile(v, 0.5) if len(v) else None,
            "p5": _quantile(v, 0.05) if len(v) else None,
            "p95": _quantile(v, 0.95) if len(v) else None,
        }
    return {"n": len(div), "n_failed": int(div.sum()), "failure_rate": float(div.mean()), "fail_states": fails, "metrics": m}


def summarize(sw, per_scenario: dict) -> dict:
    """Per case (and per grid point): failure rate, the first failing states, and the
    median, 5th and 95th percentile of every metric over the members that did not diverge
    (null if none). `sw`: a `Sweep` or its ``sweep_config.json``."""
    meta = _meta(sw)
    cols = metric_columns(meta["dof_names"])
    doc, grid = {}, {}
    for case, c in per_scenario.items():
        every = np.arange(len(c["diverged"]))
        doc[f"case{case}"] = {"case": case, "name": CASE_NAMES[case], **_stats(c, every, cols)}
        if meta["grid_points"] is not None:
            pts = []
            for g in range(len(next(iter(meta["grid_points"].values())))):
                rows = np.flatnonzero(c["grid_point"] == g)
                gains = {k: v[g] for k, v in meta["grid_points"].items()}
                pts.append({"case": case, "grid_point": g, "gains": gains, **_stats(c, rows, cols)})
            grid[f"case{case}"] = pts
    note = "statistics over the members that did not diverge; t_settle = inf (JSON null): never settled within +-0.01"
    if grid:
        note += "; 'cases' pools every grid point, 'grid' gives each point"
    return {"cases": doc, "grid": grid or None, "window": list(meta["window"]), "note": note, "config": meta}


def _clean(o):
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def _cell(v):
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return "" if np.isnan(v) else repr(float(v))
    return v


def _csv(rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerows(rows)
    return buf.getvalue()


def write_outputs(sw, out, results: dict, *, figures: bool = True) -> dict:
    """Write ``per_scenario.csv``/``.npz``, ``summary.csv``/``.json`` (and the figures)
    from the concatenated chunk arrays of every case. `sw`: a `Sweep` or its
    ``sweep_config.json`` (no JAX needed: a merge writes the same files).

    **Returns:** ``per_scenario``, ``summary``, ``diverged`` and the written ``files``.
    """
    meta = _meta(sw)
    out = Path(out)
    per_scenario = per_scenario_columns(meta, results)
    summary = summarize(meta, per_scenario)
    units = column_units(meta)
    keys = list(next(iter(per_scenario.values())).keys())
    units.update({k: units.get(k.split("[")[0]) for k in keys if k not in units and "[" in k})  # a path drawn per element
    rows = [[_header(k, units.get(k)) for k in keys]]
    for c in per_scenario.values():
        rows += [[_cell(c[k][r]) for k in keys] for r in range(len(c["index"]))]
    atomic_write(out / "per_scenario.csv", _csv(rows))
    arrays, labels = {}, {}
    factor_labels = _factor_labels(meta)
    for case, c in per_scenario.items():
        for k, v in c.items():
            arrays[f"case{case}/{k}"] = v.astype(str) if v.dtype == object else v
            labels[f"case{case}/{k}"] = {"dims": ["member"], "coords": [None], "units": units.get(k)}
        for k, v in results[case].items():
            if k.startswith("factor_"):  # the full factor arrays (per term / component)
                arrays[f"case{case}/{k}"] = v
                labels[f"case{case}/{k}"] = factor_labels[k]
    npz_meta = {"window": list(meta["window"]), "cases": meta["cases"], "config": meta}
    save_npz(out / "per_scenario.npz", arrays, labels, npz_meta)
    w0, w1 = meta["window"]
    gnames = list(meta["grid_points"] or {})
    head = [
        "case",
        *(["grid_point", *gnames] if gnames else []),
        "metric",
        "unit",
        "n",
        "n_failed",
        "failure_rate",
        "median",
        "p5",
        "p95",
        "window_t0 [s]",
        "window_t1 [s]",
    ]
    rows = [head]
    fmt = lambda x: "" if x is None else repr(float(x))
    groups = (
        [(cs, []) for cs in summary["cases"].values()]
        if not gnames
        else [(p, [p["grid_point"], *(p["gains"][g] for g in gnames)]) for pts in summary["grid"].values() for p in pts]
    )
    for s, extra in groups:
        for name, st in s["metrics"].items():
            rows.append(
                [
                    s["case"],
                    *extra,
                    name,
                    st["unit"],
                    s["n"],
                    s["n_failed"],
                    repr(s["failure_rate"]),
                    fmt(st["median"]),
                    fmt(st["p5"]),
                    fmt(st["p95"]),
                    repr(float(w0)),
                    repr(float(w1)),
                ]
            )
    atomic_write(out / "summary.csv", _csv(rows))
    atomic_write(out / "summary.json", json.dumps(_clean(summary), indent=1, allow_nan=False, default=json_default))
    files = [out / "per_scenario.csv", out / "per_scenario.npz", out / "summary.csv", out / "summary.json"]
    if figures:
        from .plots import plot_sweep

        files += plot_sweep(per_scenario, out, window=meta["window"], grid=meta["grid_points"], summary=summary, units=units)
    return {"per_scenario": per_scenario, "summary": summary, "diverged": diverged_members(per_scenario), "files": files}


# ------------------------------------------------------------------------------ merging, loading
def _read_config(folder: Path) -> dict:
    path = Path(folder) / CONFIG_FILE
    if not Path(folder).is_dir():
        raise ValueError(f"--merge {folder}: not a folder")
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"--merge {folder}: no {CONFIG_FILE} (not a sweep folder)") from None
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: damaged ({e})") from None


def merge_sweeps(folders, out, *, force: bool = False, figures: bool | None = None) -> dict:
    """The union of the parts of one sweep computed into several folders (``--shard``).

    Every folder must hold the same configuration (``sweep_config.json``); together they
    must hold every chunk. The chunk files are copied into ``out/chunks`` (so `out` is a
    complete, resumable sweep folder) and the outputs written from them. Needs no JAX.
    `figures`: draw the PNG figures (None: as the parts did, so parts run with
    ``--no-figures`` give a merge without them; a part that drew them, or a folder that
    does not say, draws them).

    **Raises:** ``ValueError`` naming the folder that differs or the chunks none holds;
    `SweepConflict` when `out` holds another sweep (unless `force`).
    """
    folders = [Path(f) for f in folders]
    if not folders:
        raise ValueError("--merge: give at least one folder")
    metas = [_read_config(f) for f in folders]
    meta = metas[0]
    for f, m in zip(folders[1:], metas[1:]):
        if m.get("fingerprint") != meta.get("fingerprint"):
            raise ValueError(f"--merge {f}: made with other options than {folders[0]} ({'; '.join(_differences(m, meta))})")
    if figures is None:
        figures = any(m.get("figures", True) for m in metas)
    out = check_output_dir(out)
    with FolderLock(out, "uvms-sweep --merge"):
        return _merge(folders, meta, out, force=force, figures=figures)


def _merge(folders, meta, out, *, force, figures) -> dict:
    cfg_file = out / CONFIG_FILE
    if cfg_file.exists() and not force and out.resolve() not in {f.resolve() for f in folders}:
        old = json.loads(cfg_file.read_text())
        if old.get("fingerprint") != meta["fingerprint"]:
            raise SweepConflict(f"--out {out}: holds a sweep made with other options; use another --out, or --force")
    (out / "chunks").mkdir(exist_ok=True)
    results, missing = {}, []
    for case in meta["cases"]:
        key = meta["chunk_keys"][str(case)]
        parts = []
        for i in range(meta["n_chunks"]):
            found = None
            for f in folders:
                status, data = _read_chunk(chunk_path(f, case, i), key, chunk_rows(_members_of(meta), int(meta["chunk"]), i))
                if status == "damaged":
                    raise SweepConflict(f"{chunk_path(f, case, i)}: damaged ({data}); delete it and run that part again")
                if status == "ok":
                    found = (f, data)
                    break
            if found is None:
                missing.append(f"case {case} chunk {i}")
                continue
            src, dst = chunk_path(found[0], case, i), chunk_path(out, case, i)
            if src.resolve() != dst.resolve():
                tmp = tmp_path(dst, ".npz")
                try:
                    shutil.copyfile(src, tmp)
                    os.replace(tmp, dst)
                except OSError as e:
                    tmp.unlink(missing_ok=True)
                    raise ValueError(f"{dst}: not written ({e.strerror or e})") from None
            parts.append(found[1])
        if parts:
            results[case] = _concat(parts)
    if missing:
        shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        raise ValueError(f"--merge: {shown} (of {meta['n_chunks']} chunks per case) in none of the folders; run the missing part(s) first")
    atomic_write(cfg_file, json.dumps(meta, indent=1, default=json_default))
    return {"complete": True, "out": out, **write_outputs(meta, out, results, figures=figures)}


class SweepResults(NamedTuple):
    """A sweep folder read back (`load_sweep`).

    - `per_scenario`: case -> {column: `uvms_jax.files.Labelled`} (``.data``, ``.units``,
      ``.dims``, ``.coords``): the columns of ``per_scenario.csv`` and the full factor arrays
      (``factor_*``); ``{k: v.data for k, v in r.per_scenario[4].items() if v.data.ndim == 1}``
      is what ``pandas.DataFrame`` takes.
    - `summary`: the content of ``summary.json``.
    - `config`: the content of ``sweep_config.json``.
    - `window`: the metrics window (t0, t1], s.
    """

    per_scenario: dict
    summary: dict
    config: dict
    window: tuple


def load_sweep(folder) -> SweepResults:
    """Read the outputs of a finished sweep (``uvms-sweep --out folder``) with their names,
    units and configuration.

    **Raises:** ``ValueError`` naming the folder when it holds no finished sweep.
    """
    folder = Path(folder)
    if not (folder / "per_scenario.npz").exists():
        raise ValueError(f"{folder}: no per_scenario.npz (not a finished sweep folder)")
    arrays, meta = load_npz(folder / "per_scenario.npz")
    per_case = {}
    for name, lab in arrays.items():
        case, _, col = name.partition("/")
        per_case.setdefault(int(case.removeprefix("case")), {})[col] = lab
    summary = json.loads((folder / "summary.json").read_text())
    config = json.loads((folder / CONFIG_FILE).read_text()) if (folder / CONFIG_FILE).exists() else meta.get("config", {})
    return SweepResults(per_case, summary, config, tuple(meta["window"]))
