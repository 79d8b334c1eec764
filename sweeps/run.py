"""A resumable Monte Carlo sweep: N random scenarios x controller cases, in chunks.

`Sweep.from_args` validates everything (before anything is compiled); `run_sweep` runs it:
per case, ONE compiled vmapped rollout (`batched_rollout`) is applied to chunks of the same
size (the last one padded with extra scenarios whose results are dropped). Every finished
chunk is written at once, atomically, to ``OUT/chunks/caseK_chunkIIII.npz`` with a hash of
the configuration; a later run with the same configuration skips it (a file with another
hash is recomputed). When every chunk is there, the per-scenario table, the per-case summary
and the figures are written.

Scenario i is the same for every case (common random numbers: the cases are compared on the
same worlds) and does not depend on the chunk size: it is drawn from ``fold_in(key(seed), i)``.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np
from jax.sharding import Mesh

from uvms_jax.files import atomic_savez as _atomic_savez
from uvms_jax.files import atomic_write as _atomic_write
from uvms_jax.files import json_default as _json_default
from uvms_jax.control import CASE_NAMES, CASES
from uvms_jax.simulation import EE_NAMES, SimConfig, state_names
from uvms_jax.simulation.rollout import calls_lapack
from uvms_jax.simulation.job import SimJob

from .batch import batch_mesh, batched_rollout, sweep_window
from .sampling import ScenarioFactors, SweepDistributions, factor_columns, load_distributions, sample_with_factors, validate_distributions

__all__ = ["Sweep", "run_sweep", "summarize", "metric_columns", "chunk_data", "per_scenario_columns", "chunk_path", "FAST_COMPILE_OPTIONS", "CHUNK_FORMAT"]

#: Largest per-device batch of the LAPACK-calling (Jacobian-form) rollout when the batch is
#: sharded over several CPU devices: jaxlib's batched LAPACK kernels split a batch over
#: XLA's thread pool and block a pool thread until the slices finish; with two devices
#: both pool threads blocked so (stack dump: `jax::ParallelBatchMap`) at 64 per device,
#: while 16 per device ran.
MAX_LAPACK_SHARD = 16

#: Bumped when the content of a chunk file changes meaning.
CHUNK_FORMAT = 1
#: XLA options of ``fast_compile``: about half the compile time, about twice the run time
#: (worth it for short sweeps and tests).
FAST_COMPILE_OPTIONS = {"xla_backend_optimization_level": 0}
DEFAULT_CHUNK = 16
_METRIC_FIELDS = ("E_ee", "E_tau", "E_d", "settling", "chattering")


def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


@dataclasses.dataclass
class Sweep:
    """A validated sweep: the per-case simulation job, the distributions and the chunking.

    Build it with `Sweep.from_args`; `run_sweep` accepts one or the same keyword arguments.
    """

    n: int
    seed: int
    chunk: int
    job: SimJob
    dist: SweepDistributions
    window: tuple
    mesh: Any
    compiler_options: dict | None

    @classmethod
    def from_args(
        cls,
        n: int = 16,
        *,
        cases=(1, 2, 3, 4),
        seed: int = 0,
        chunk: int | None = None,
        duration: float = 50.0,
        dt: float = SimConfig.dt,
        distributions: SweepDistributions | str | os.PathLike | None = None,
        gains=None,
        precision: str = "float64",
        mesh="auto",
        window=None,
        fast_compile: bool = False,
    ) -> "Sweep":
        """Validate the arguments (``ValueError`` naming the bad one) and build the job.

        **Arguments:**
        - `n`: number of scenarios (> 0). `cases`: controller cases (1-4). `seed`: integer.
        - `chunk`: scenarios per compiled batch (default ``min(16, n)`` rounded up to a
          multiple of the device count); with several devices a multiple of their number.
        - `duration`, `dt`: rollout length and RK4 step, s.
        - `distributions`: `SweepDistributions`, or a TOML file overriding
          ``sweeps/default.toml``, or None (the defaults).
        - `gains`: None, or a TOML file as ``uvms-sim --config`` reads it (``[gains]``,
          ``[gains_caseK]``, and optionally the model/scenario tables of
          `uvms_jax.simulation.job`).
        - `precision`: "float64" or "float32".
        - `mesh`: "auto" (shard the batch axis over ``jax.devices()`` when there are several),
          None (one device) or a one-axis `Mesh` named "batch".
        - `window`: metrics window (t0, t1], default `sweep_window(duration)`.
        - `fast_compile`: compile with `FAST_COMPILE_OPTIONS`.
        """
        if not _is_int(n) or n <= 0:
            raise ValueError(f"n = {n!r}: the number of scenarios must be an integer in [1, inf)")
        if not _is_int(seed):
            raise ValueError(f"seed = {seed!r}: must be an integer")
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
            dist = validate_distributions(distributions)
        else:
            dist = load_distributions(distributions)
        if isinstance(mesh, str):
            if mesh != "auto":
                raise ValueError(f"mesh = {mesh!r}: give 'auto', None or a jax.sharding.Mesh")
            mesh = batch_mesh()
        if mesh is not None and (not isinstance(mesh, Mesh) or mesh.axis_names != ("batch",)):
            raise ValueError("mesh: must be a jax.sharding.Mesh with the single axis 'batch'")
        n_dev = 1 if mesh is None else mesh.size
        if chunk is None:
            chunk = -(-min(DEFAULT_CHUNK, n) // n_dev) * n_dev
        if not _is_int(chunk) or chunk <= 0:
            raise ValueError(f"chunk = {chunk!r}: must be an integer in [1, inf)")
        if chunk % n_dev:
            raise ValueError(f"chunk = {chunk}: must be a multiple of the {n_dev} devices the batch is sharded over")
        win = sweep_window(float(duration)) if window is None else tuple(float(w) for w in window)
        if len(win) != 2 or not (0 <= win[0] < win[1] <= duration):
            raise ValueError(f"window = {window!r}: expected (t0, t1) with 0 <= t0 < t1 <= duration")
        job = SimJob.from_args(cases=cases, duration=float(duration), dt=float(dt), precision=precision, config=gains)
        lapack = any(calls_lapack(cfg.dynamics_method) for cfg in job.configs.values())
        if n_dev > 1 and lapack and chunk // n_dev > MAX_LAPACK_SHARD:
            raise ValueError(
                f"chunk = {chunk}: with dynamics_method 'auto'/'jacobian' sharded over {n_dev} devices the allowed "
                f"range is [1, {MAX_LAPACK_SHARD * n_dev}] ({MAX_LAPACK_SHARD} per device): larger batched LAPACK "
                "calls split over XLA's thread pool and can wait on each other for ever (jaxlib 0.10.2). Set "
                "dynamics_method = 'recursive' in the [simulation] table (no LAPACK call) or use one device")
        opts = dict(FAST_COMPILE_OPTIONS) if fast_compile else None
        return cls(int(n), int(seed), int(chunk), job, dist, win, mesh, opts)

    @property
    def cases(self) -> tuple:
        return self.job.cases

    @property
    def n_chunks(self) -> int:
        return -(-self.n // self.chunk)

    def chunk_key(self, case) -> str:
        """Hash of everything that determines a chunk's numbers (stored in each chunk file)."""
        blob = dict(
            format=CHUNK_FORMAT,
            job=self.job.case_key(case),
            dist=self.dist.to_dict(),
            seed=self.seed,
            n=self.n,
            chunk=self.chunk,
            window=list(self.window),
            compiler_options=self.compiler_options,
        )
        return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]

    def describe(self) -> dict:
        """The effective configuration (JSON-ready)."""
        return dict(
            n=self.n,
            seed=self.seed,
            chunk=self.chunk,
            cases=list(self.cases),
            duration=self.job.configs[self.cases[0]].duration,
            dt=self.job.configs[self.cases[0]].dt,
            window=list(self.window),
            precision=self.job.precision,
            devices=1 if self.mesh is None else int(self.mesh.size),
            fast_compile=self.compiler_options is not None,
            distributions=self.dist.to_dict(),
            job=self.job.raw,
        )


# ------------------------------------------------------------------------------ metric names
def metric_columns(dof_names) -> list[tuple[str, str, str, int]]:
    """(column, Metrics field, unit, component) for every per-scenario metric:
    E_x..E_psi (Table 5), E_tau1..N (Table 6), E_d1..N (Table 7), settling times
    t_settle_x..psi and chattering indices TV_tau1..N."""
    lin = lambda name: name in ("x", "y", "z")
    ee_unit = lambda k: "m" if k < 3 else "rad"
    cols = [(f"E_{k}", "E_ee", ee_unit(i), i) for i, k in enumerate(EE_NAMES)]
    cols += [(f"E_tau{j + 1}", "E_tau", "N" if lin(d) else "N m", j) for j, d in enumerate(dof_names)]
    cols += [(f"E_d{j + 1}", "E_d", "m/s^2" if lin(d) else "rad/s^2", j) for j, d in enumerate(dof_names)]
    cols += [(f"t_settle_{k}", "settling", "s", i) for i, k in enumerate(EE_NAMES)]
    cols += [(f"TV_tau{j + 1}", "chattering", "N/s" if lin(d) else "N m/s", j) for j, d in enumerate(dof_names)]
    return cols


# ------------------------------------------------------------------------------ files


def chunk_path(out, case, i) -> Path:
    return Path(out) / "chunks" / f"case{case}_chunk{i:04d}.npz"


def _load_chunk(path: Path, key: str):
    """The chunk's arrays if the file exists, is readable and has hash `key`; else None."""
    if not path.exists():
        return None
    try:
        with np.load(path) as z:
            if str(z["_key"]) != key:
                return "mismatch"
            return {k: z[k] for k in z.files if not k.startswith("_")}
    except Exception:  # a truncated or foreign file is recomputed
        return "mismatch"


class _Progress:
    """Plain-text progress on stderr: chunks done, scenarios and scenarios/s."""

    def __init__(self, case, total, chunk, stream=None, enabled=True):
        self.case, self.total, self.chunk = case, total, chunk
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.done = self.computed = 0
        self.t0 = time.perf_counter()
        self.t_first = None

    def update(self, computed: bool, n_valid: int):
        self.done += 1
        now = time.perf_counter()
        if computed:
            self.computed += 1
            if self.t_first is None:
                self.t_first, self.n_after = now, 0
            else:
                self.n_after += n_valid
        if not self.enabled:
            return
        width = 24
        fill = int(width * self.done / self.total)
        if self.computed >= 2:
            rate = f"{self.n_after / (now - self.t_first):.2f} scenarios/s"
        elif self.computed == 1:
            rate = f"{self.chunk / (now - self.t0):.2f} scenarios/s incl. compile"
        else:
            rate = "reused"
        msg = (
            f"case {self.case}: [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} chunks, "
            f"{self.computed} computed, {rate}, {now - self.t0:.0f} s"
        )
        end = "" if self.tty and self.done < self.total else "\n"
        print(("\r" if self.tty else "") + msg, end=end, file=self.stream, flush=True)


# ------------------------------------------------------------------------------ running
def run_sweep(
    sweep: Sweep | None = None,
    out=None,
    *,
    force: bool = False,
    stop_after: int | None = None,
    on_chunk: Callable | None = None,
    figures: bool = True,
    progress: bool = True,
    log: Callable = print,
    **kwargs,
) -> dict:
    """Run (or resume) a sweep and write its outputs.

    **Arguments:**
    - `sweep`: a `Sweep`, or None to build one from `kwargs` (`Sweep.from_args`).
    - `out`: output folder (default ``./sweep_out``).
    - `force`: recompute chunks already in ``out/chunks``.
    - `stop_after`: compute at most this many chunks in this call, then return
      (``complete=False`` if any are left); a later call resumes.
    - `on_chunk`: called as ``on_chunk(case, index, path, computed)`` after each chunk.
    - `figures`: write the PNG figures; `progress`: progress lines on stderr; `log`:
      where other messages go.

    **Returns:** a dict with ``complete``; ``computed`` and ``reused`` lists of
    (case, chunk index); when complete also ``per_scenario`` (case -> dict of NumPy
    columns), ``summary`` (as in ``summary.json``) and ``files``.
    """
    if sweep is not None and kwargs:
        raise ValueError(f"run_sweep: give either a Sweep or its arguments, not both (got {sorted(kwargs)})")
    sw = Sweep.from_args(**kwargs) if sweep is None else sweep
    out = Path("sweep_out" if out is None else out)
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    _atomic_write(out / "sweep_config.json", json.dumps(sw.describe(), indent=1, default=_json_default))
    base = sw.job.scenario
    key = jax.random.key(sw.seed)
    computed, reused, budget = [], [], stop_after
    results = {}
    for case in sw.cases:
        cfg = sw.job.configs[case]
        if sw.dist.noise_zeta > 0 or sw.dist.noise_zeta_dot > 0:
            # the controller sees noisy measurements only with this static switch on
            cfg = dataclasses.replace(cfg, measurement_noise=True)
        ckey = sw.chunk_key(case)
        first = True
        prog = _Progress(case, sw.n_chunks, sw.chunk, enabled=progress)
        parts = []
        for i in range(sw.n_chunks):
            path = chunk_path(out, case, i)
            data = None if force else _load_chunk(path, ckey)
            if data == "mismatch":
                log(f"case {case}: {path} was made with another configuration; recomputing it")
                data = None
            if data is None:
                if budget is not None and budget <= 0:
                    return dict(complete=False, computed=computed, reused=reused, out=out)
                if first and progress:
                    print(f"case {case} ({CASE_NAMES[case]}): compiling and running a chunk of "
                          f"{sw.chunk} scenarios ...", file=sys.stderr, flush=True)
                first = False
                idx = np.arange(i * sw.chunk, (i + 1) * sw.chunk)
                valid = int(min(sw.chunk, sw.n - i * sw.chunk))
                fac, sc = sample_with_factors(key, idx, base, sw.dist)
                metrics, health = batched_rollout(
                    cfg, sc, sw.job.gains[case], sw.job.clik, mesh=sw.mesh, window=sw.window, compiler_options=sw.compiler_options
                )
                data = chunk_data(idx, metrics, health, fac, valid)
                _atomic_savez(path, _key=np.asarray(ckey), **data)
                computed.append((case, i))
                if budget is not None:
                    budget -= 1
                was_computed = True
            else:
                reused.append((case, i))
                was_computed = False
            parts.append(data)
            prog.update(was_computed, len(data["index"]))
            if on_chunk is not None:
                on_chunk(case, i, path, was_computed)
        results[case] = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    per_scenario = per_scenario_columns(sw, results)
    summary = summarize(sw, per_scenario)
    files = _write_outputs(sw, out, per_scenario, summary, results)
    if figures:
        from .plots import plot_sweep

        files += plot_sweep(per_scenario, out, window=sw.window)
    return dict(complete=True, computed=computed, reused=reused, per_scenario=per_scenario, summary=summary, files=files, out=out)


def chunk_data(indices, metrics, health, factors, valid=None) -> dict:
    """The NumPy arrays of one chunk file (the first `valid` members; padding dropped)."""
    valid = len(indices) if valid is None else valid
    data = {f: np.asarray(getattr(metrics, f))[:valid] for f in _METRIC_FIELDS}
    data.update({f"health_{f}": np.asarray(v)[:valid] for f, v in health._asdict().items()})
    data.update({f"factor_{f}": np.asarray(v)[:valid] for f, v in factors._asdict().items()})
    data["index"] = np.asarray(indices)[:valid]
    return data


def per_scenario_columns(sw: Sweep, results: dict) -> dict:
    """Per case, the columns of ``per_scenario.csv`` from its concatenated chunk arrays:
    case, index, the metrics (NaN for a diverged member), diverged, fail_time, fail_state
    and the scalar scenario factors (`factor_columns`)."""
    p = sw.job.scenario.params
    names = state_names(p.n_dof, p.dof_names)
    out = {}
    for case, r in results.items():
        div = r["health_diverged"].astype(bool)
        cols = {"case": np.full(len(div), case), "index": r["index"]}
        for col, field, _, j in metric_columns(p.dof_names):
            v = r[field][:, j].astype(float)
            cols[col] = np.where(div, np.nan, v)  # a diverged member's metrics are meaningless
        cols["diverged"] = div
        cols["fail_time"] = r["health_fail_time"].astype(float)
        cols["fail_state"] = np.asarray([names[k] if d else "" for k, d in zip(r["health_fail_index"], div)], dtype=object)
        fac = ScenarioFactors(**{f: r[f"factor_{f}"] for f in ScenarioFactors._fields})
        cols.update(factor_columns(fac))
        out[case] = cols
    return out


def _quantile(x: np.ndarray, q: float) -> float:
    """Linear-interpolated quantile that handles +inf (never settled) without inf - inf."""
    x = np.sort(x)
    pos = q * (len(x) - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    if lo == hi or not np.isfinite(x[hi]):
        return float(x[lo] if lo == hi or pos - lo < 1e-12 else x[hi])
    return float(x[lo] + (pos - lo) * (x[hi] - x[lo]))


def summarize(sw: Sweep, per_scenario: dict) -> dict:
    """Per case: failure rate, the first failing states, and the median, 5th and 95th
    percentile of every metric over the members that did not diverge (null if none)."""
    p = sw.job.scenario.params
    cols = metric_columns(p.dof_names)
    doc = {}
    for case, c in per_scenario.items():
        div = c["diverged"]
        ok = ~div
        fails = {}
        for s in c["fail_state"][div]:
            fails[s] = fails.get(s, 0) + 1
        m = {}
        for col, _, unit, _ in cols:
            v = c[col][ok]
            m[col] = dict(
                unit=unit,
                median=_quantile(v, 0.5) if len(v) else None,
                p5=_quantile(v, 0.05) if len(v) else None,
                p95=_quantile(v, 0.95) if len(v) else None,
            )
        doc[f"case{case}"] = dict(
            case=case,
            name=CASE_NAMES[case],
            n=int(len(div)),
            n_failed=int(div.sum()),
            failure_rate=float(div.mean()),
            fail_states=fails,
            metrics=m,
        )
    return dict(
        cases=doc,
        window=list(sw.window),
        note="statistics over the members that did not diverge; t_settle = inf (JSON null): never settled within +-0.01",
        config=sw.describe(),
    )


def _json_num(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _clean(o):
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return _json_num(o)



def _write_outputs(sw: Sweep, out: Path, per_scenario: dict, summary: dict, results: dict) -> list:
    files = []
    keys = list(next(iter(per_scenario.values())).keys())
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(keys)
    for case, c in per_scenario.items():
        for r in range(len(c["index"])):
            row = []
            for k in keys:
                v = c[k][r]
                if isinstance(v, (bool, np.bool_)):
                    row.append(int(v))
                elif isinstance(v, (float, np.floating)):
                    row.append("" if np.isnan(v) else repr(float(v)))
                else:
                    row.append(v)
            w.writerow(row)
    _atomic_write(out / "per_scenario.csv", buf.getvalue())
    arrays = {}
    for case, c in per_scenario.items():
        for k, v in c.items():
            arrays[f"case{case}/{k}"] = v.astype(str) if v.dtype == object else v
        for k, v in results[case].items():
            if k.startswith("factor_"):
                arrays[f"case{case}/{k}"] = v  # the full factor arrays (per term / component)
    _atomic_savez(out / "per_scenario.npz", **arrays)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["case", "metric", "unit", "n", "n_failed", "failure_rate", "median", "p5", "p95"])
    for cs in summary["cases"].values():
        for name, s in cs["metrics"].items():
            fmt = lambda x: "" if x is None else repr(float(x))
            w.writerow([cs["case"], name, s["unit"], cs["n"], cs["n_failed"], repr(cs["failure_rate"]), fmt(s["median"]), fmt(s["p5"]), fmt(s["p95"])])
    _atomic_write(out / "summary.csv", buf.getvalue())
    _atomic_write(out / "summary.json", json.dumps(_clean(summary), indent=1, allow_nan=False, default=_json_default))
    files += [out / "per_scenario.csv", out / "per_scenario.npz", out / "summary.csv", out / "summary.json"]
    return files
