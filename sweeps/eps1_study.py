"""The eps1 study: Tables 5 and 7 against the ESO's boundary-layer width, step refined per eps1.

    python -m sweeps.eps1_study [--config sweeps/studies/eps1.toml] [--out eps1_out] [--force] [--quiet]

For every case and sat variant of Eq. (27) listed in the TOML file (default
``sweeps/studies/eps1.toml``, which documents every key), the nominal scenario of Section 4
is simulated for log-spaced eps1 values (Table 4's other gains). The ESO is stiff near
``z_tilde = 0`` (linearised rate ``rho1^2 / (2 |d_tilde|)``, `uvms_jax.observer.eso`), so
each eps1 runs at the largest step of ``dt_choices`` that resolves it at its boundary-layer
floor (`step_for`); the eps1 values that share a step, a case and a sat variant run as one
compiled, batched rollout (`sweeps.compile_batched_rollout`, gains batched). At the
smallest eps1 the step is halved (and halved again while an entry moves by more than
``step_tolerance``). Every batch is written to ``OUT/points/`` as soon as it is done; a
rerun resumes, a folder made with other options is refused unless ``--force``.

Outputs in OUT: ``eps1_study.csv`` / ``.npz`` (one row per case, sat variant, eps1 and step:
Tables 5 and 7 with units, the floor formula's value), ``step_halving.csv``, ``match.csv``
and ``match.md`` (the eps1 values at which each printed entry is matched within
``match_factor``; whether one eps1 matches them all), ``eps1_study.png``. Progress with ETA
on stderr; stdout gets the match summary.

Exit status: 0 done; 1 done, but a point diverged (listed on stderr); 2 bad input, an
output folder that cannot be used, or a result that could not be written.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

__all__ = [
    "DEFAULT_CONFIG",
    "RK4_REAL_STABILITY",
    "StudyConfig",
    "floor_estimate",
    "load_study",
    "main",
    "match_table",
    "resolving_step",
    "run_study",
    "step_for",
]

DEFAULT_CONFIG = Path(__file__).parent / "studies" / "eps1.toml"
#: Where classical RK4's stability region meets the negative real axis, h lambda = -2.785.
RK4_REAL_STABILITY = 2.785
EXIT_DIVERGED, EXIT_USAGE = 1, 2
POINT_FORMAT = 1
CONFIG_FILE = "study_config.json"
_EE = ("x", "y", "z", "phi", "theta", "psi")
_STUDY_KEYS = {
    "cases": [1, 2, 3, 4],
    "duration": 50.0,
    "record_dt": 0.05,
    "eps1": "log:1e-4:0.02:7",
    "dt_max": 0.0025,
    "dt_choices": [0.0025, 0.00125, 0.000625, 0.0003125, 0.00015625],
    "d_dot": 0.04,
    "safety": 1.0,
    "halving_check": True,
    "step_tolerance": 0.05,
    "max_halvings": 2,
    "match_factor": 2.0,
}


# ------------------------------------------------------------------------------ the step rule
def floor_estimate(eps1, rho1, rho3, d_dot):
    """The ESO's boundary-layer floor of the disturbance estimation error (NOTES.md):
    ``|d_tilde| ~ rho1 sqrt(eps1 |d_dot| / rho3)``, where ``d_hat`` follows a disturbance
    changing at ``|d_dot|`` with ``z_tilde ~ eps1 |d_dot| / rho3`` inside the layer of Eq. (27).

    **Arguments:** `eps1` (m/s or rad/s), `rho1`, `rho3` (Table 4), `d_dot` (m/s^3 or rad/s^3);
    scalars or arrays.

    **Returns:** the floor, m/s^2 or rad/s^2.
    """
    return rho1 * np.sqrt(np.asarray(eps1, float) * abs(d_dot) / rho3)


def resolving_step(d_tilde, rho1, safety: float = 1.0):
    """The largest RK4 step that resolves the ESO at an estimation error `d_tilde`.

    The ``rho1 sig(z_tilde)^(1/2)`` term of Eq. (26) has the linearised rate
    ``lambda = rho1^2 / (2 |d_tilde|)`` (with ``rho1 sqrt(|z_tilde|) ~ |d_tilde|``), so an
    explicit step h follows it only while ``h lambda < 2.785``:
    ``h < 2 * 2.785 |d_tilde| / rho1^2`` (``rho1^2 h / 5.6 < |d_tilde|``, `uvms_jax.observer.eso`).

    **Arguments:** `d_tilde` (m/s^2 or rad/s^2), `rho1` (Table 4), `safety`: factor in (0, 1].

    **Returns:** the step bound, s.
    """
    return safety * 2.0 * RK4_REAL_STABILITY * np.abs(d_tilde) / rho1**2


def step_for(eps1, rho1, rho3, d_dot, choices, dt_max, safety: float = 1.0) -> float:
    """The step an eps1 runs at: the largest of `choices` not above
    ``min(dt_max, resolving_step(floor_estimate(eps1, ...)))``.

    **Raises:** ``ValueError`` naming eps1 when no choice is small enough.
    """
    bound = min(float(dt_max), float(resolving_step(floor_estimate(eps1, rho1, rho3, d_dot), rho1, safety)))
    ok = [h for h in choices if h <= bound * (1 + 1e-12)]
    if not ok:
        raise ValueError(
            f"[study] eps1 = {eps1:g}: needs a step of at most {bound:.3g} s, below every dt_choices "
            f"value (smallest {min(choices):g} s); add a smaller one"
        )
    return float(max(ok))


# ------------------------------------------------------------------------------ configuration
class StudyConfig:
    """A validated study: the TOML values (``study``: the ``[study]`` keys with defaults filled
    in; ``sat_modes``: {mode: cases}; ``mode_eps1``: {mode: the eps1 values it runs};
    ``mode_halving``: {mode: whether it gets the step-halving check}), see `plan`."""

    def __init__(self, study: dict, sat_modes: dict, eps1: np.ndarray, source: str, mode_eps1=None, mode_halving=None):
        self.study, self.sat_modes, self.eps1, self.source = study, sat_modes, eps1, source
        self.mode_eps1 = mode_eps1 or {m: eps1 for m in sat_modes}
        self.mode_halving = mode_halving or {m: study["halving_check"] for m in sat_modes}

    def describe(self) -> dict:
        return {
            "study": {**self.study, "eps1": self.eps1.tolist()},
            "sat_modes": self.sat_modes,
            "mode_eps1": {m: v.tolist() for m, v in self.mode_eps1.items()},
            "mode_halving": self.mode_halving,
            "format": POINT_FORMAT,
        }

    def fingerprint(self) -> str:
        """Hash of `describe` in canonical decimals (`uvms_jax.reliability.stable_key`): equal on
        every machine and NumPy build (``np.geomspace`` may differ in the last bit)."""
        from uvms_jax.reliability import stable_key

        return stable_key(self.describe())


def _num(where, v, lo=0.0, lo_open=True, hi=math.inf, hi_open=True, rng=None):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where} = {v!r}: expected a finite number in {rng or '(0, inf)'}")
    if (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi):
        raise ValueError(f"{where} = {v!r}: allowed range is {rng or '(0, inf)'}")
    return float(v)


def _divides(h, record_dt) -> bool:
    k = record_dt / h
    return round(k) >= 1 and abs(k - round(k)) <= 1e-9 * k


def _cases(where, v):
    if not isinstance(v, list) or not v:
        raise ValueError(f"{where} = {v!r}: expected a non-empty list of cases from [1, 2, 3, 4]")
    for c in v:
        if isinstance(c, bool) or c not in (1, 2, 3, 4):
            raise ValueError(f"{where}: {c!r} is not a case; allowed values are [1, 2, 3, 4]")
    if len(set(v)) != len(v):
        raise ValueError(f"{where} = {v!r}: a case is given twice")
    return sorted(v)


def load_study(path=None) -> StudyConfig:
    """Read and check a study TOML file (default `DEFAULT_CONFIG`); nothing is compiled.

    **Raises:** ``ValueError`` (one line, naming the table and key and the allowed range).
    """
    from uvms_jax.simulation import SimConfig, validate_config

    from .grid import parse_grid_spec
    from .sampling import load_study_file

    path = DEFAULT_CONFIG if path is None else Path(path)
    d = load_study_file(path, ("study", "sat_modes"), _STUDY_KEYS)
    raw = d["study"]
    s = {**_STUDY_KEYS, **raw}
    s["cases"] = _cases("[study] cases", s["cases"])
    for k in ("duration", "record_dt", "dt_max", "d_dot"):
        s[k] = _num(f"[study] {k}", s[k])
    s["safety"] = _num("[study] safety", s["safety"], hi=1.0, hi_open=False, rng="(0, 1]")
    s["step_tolerance"] = _num("[study] step_tolerance", s["step_tolerance"], hi=1.0, rng="(0, 1)")
    s["match_factor"] = _num("[study] match_factor", s["match_factor"], lo=1.0, lo_open=False, rng="[1, inf)")
    if not isinstance(s["halving_check"], bool):
        raise ValueError(f"[study] halving_check = {s['halving_check']!r}: expected true or false")
    mh = s["max_halvings"]
    if isinstance(mh, bool) or not isinstance(mh, int) or not 1 <= mh <= 6:
        raise ValueError(f"[study] max_halvings = {mh!r}: allowed range is [1, 6] (an integer)")
    m = s["duration"] / s["record_dt"]
    if abs(m - round(m)) > 1e-9 * max(m, 1):
        raise ValueError(f"[study] duration = {s['duration']!r}: must be a whole multiple of record_dt = {s['record_dt']!r}")
    ch = s["dt_choices"]
    if not isinstance(ch, list) or not ch:
        raise ValueError(f"[study] dt_choices = {ch!r}: expected a non-empty list of steps in s")
    for h in ch:
        _num("[study] dt_choices entry", h)
        if not _divides(h, s["record_dt"]):
            raise ValueError(f"[study] dt_choices: {h!r} s does not divide record_dt = {s['record_dt']!r} s into a whole number of steps")
    s["dt_choices"] = sorted({float(h) for h in ch}, reverse=True)
    if not _divides(s["dt_max"], s["record_dt"]):
        raise ValueError(f"[study] dt_max = {s['dt_max']!r}: must divide record_dt = {s['record_dt']!r} s into a whole number of steps")
    try:
        eps1 = parse_grid_spec("eps1", s["eps1"], "[study]")
    except ValueError as e:
        raise ValueError(str(e)) from None
    for v in eps1:
        if not v > 0:
            raise ValueError(f"[study] eps1 = {v:g}: allowed range is (0, inf)")
    if len(set(eps1.tolist())) != len(eps1):
        raise ValueError(f"[study] eps1 = {s['eps1']!r}: a value is given twice")
    eps1 = np.sort(eps1)[::-1].copy()
    modes = d.get("sat_modes", {"paper": s["cases"]})
    if not isinstance(modes, dict) or not modes:
        raise ValueError("[sat_modes]: expected a table of sat variants, e.g. paper = [1, 2, 3, 4]")
    sat, mode_eps1, mode_halving = {}, {}, {}
    for name, entry in modes.items():
        try:
            validate_config(SimConfig(sat_mode=name))
        except ValueError as e:
            raise ValueError(f"[sat_modes] {name}: {str(e).split(': ', 1)[-1]}") from None
        if isinstance(entry, dict):  # {cases = [...], eps1 = [...], halving_check = bool}
            bad = set(entry) - {"cases", "eps1", "halving_check"}
            if bad or "cases" not in entry:
                raise ValueError(
                    f"[sat_modes] {name}: expected a list of cases or a table with cases and optionally "
                    f"eps1 and halving_check (got keys {sorted(entry)})"
                )
            cases = entry["cases"]
        else:
            entry, cases = {}, entry
        sat[name] = _cases(f"[sat_modes] {name}", cases)
        extra = set(sat[name]) - set(s["cases"])
        if extra:
            raise ValueError(f"[sat_modes] {name} = {cases}: case(s) {sorted(extra)} not in [study] cases = {s['cases']}")
        sub = eps1
        if "eps1" in entry:
            vals = parse_grid_spec("eps1", entry["eps1"], f"[sat_modes] {name}")
            sub = []
            for v in vals:
                hit = [e for e in eps1 if abs(e - v) <= 1e-9 * e]
                if not hit:
                    raise ValueError(f"[sat_modes] {name} eps1 = {v:g}: not one of [study] eps1 = {', '.join(f'{e:.6g}' for e in eps1)}")
                sub.append(hit[0])
            sub = np.asarray(sorted(set(sub), reverse=True))
        mode_eps1[name] = sub
        hc = entry.get("halving_check", s["halving_check"])
        if not isinstance(hc, bool):
            raise ValueError(f"[sat_modes] {name} halving_check = {hc!r}: expected true or false")
        mode_halving[name] = hc
    from uvms_jax.simulation.scenario import check_config_budget

    finest = min(s["dt_choices"] + [s["dt_max"]]) / 2 ** s["max_halvings"]
    try:  # the record of one batch at the finest step the study may take, before anything is allocated
        check_config_budget(SimConfig(duration=s["duration"], dt=finest, record_dt=s["record_dt"]), n_dof=10, batch=max(len(eps1), 1))
    except ValueError as e:
        raise ValueError(
            f"[study] duration = {s['duration']!r} s, record_dt = {s['record_dt']!r} s (finest step {finest:g} s, "
            f"{len(eps1)} eps1 values per batch): {str(e).split(': ', 1)[-1]}"
        ) from None
    g = _paper_rho()
    for v in eps1:  # every eps1 must have a step
        step_for(v, g["rho1"], g["rho3"], s["d_dot"], s["dt_choices"], s["dt_max"], s["safety"])
    return StudyConfig(s, sat, eps1, str(path), mode_eps1, mode_halving)


def _paper_rho() -> dict:
    from uvms_jax.control import paper_gains

    g = paper_gains(10)
    return {"rho1": float(np.asarray(g.rho1)), "rho3": float(np.asarray(g.rho3))}


def plan(cfg: StudyConfig) -> list[dict]:
    """The batches of the sweep: ``{"sat_mode", "case", "dt", "eps1": [...], "role": "sweep"}``
    per sat variant, case and step (largest step first)."""
    s, g = cfg.study, _paper_rho()
    steps = {float(e): step_for(e, g["rho1"], g["rho3"], s["d_dot"], s["dt_choices"], s["dt_max"], s["safety"]) for e in cfg.eps1}
    out = []
    for mode, cases in cfg.sat_modes.items():
        for case in cases:
            for h in sorted(set(steps.values()), reverse=True):
                vals = [e for e in cfg.mode_eps1[mode].tolist() if steps[e] == h]
                if vals:
                    out.append({"sat_mode": mode, "case": case, "dt": h, "eps1": vals, "role": "sweep"})
    return out


# ------------------------------------------------------------------------------ running
def _point_path(out: Path, b: dict) -> Path:
    return out / "points" / f"case{b['case']}_{b['sat_mode']}_dt{b['dt']:.8g}_{b['role']}.npz"


def _point_blob(cfg: StudyConfig, b: dict, eps1) -> dict:
    """What a point file's key covers: the study's horizon and record, the point's case,
    saturation, step and eps1 values."""
    return {
        "format": POINT_FORMAT,
        "duration": cfg.study["duration"],
        "record_dt": cfg.study["record_dt"],
        "case": b["case"],
        "sat_mode": b["sat_mode"],
        "dt": b["dt"],
        "eps1": eps1,
    }


def _point_key(cfg: StudyConfig, b: dict) -> str:
    from uvms_jax.reliability import stable_key

    return stable_key(_point_blob(cfg, b, b["eps1"]))


def _legacy_point_key(cfg: StudyConfig, b: dict, eps1) -> str:
    """The key of a point file written before the keys were canonical (raw floats, no package
    version), computed with the eps1 values the file holds: it proves a file was made with
    this study's options up to the last bit of those values."""
    blob = _point_blob(cfg, b, [float(v) for v in eps1])
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]


#: The fields of a point file and their shapes (E: the eps1 values of the batch).
def _point_fields(n_eps1: int) -> dict:
    return {
        "eps1": (n_eps1,),
        "E_ee": (n_eps1, 6),
        "E_d": (n_eps1, -1),
        "diverged": (n_eps1,),
        "fail_time": (n_eps1,),
        "fail_index": (n_eps1,),
    }


def _read_point(path: Path, key: str, cfg: StudyConfig | None = None, b: dict | None = None):
    """The arrays of a point file of this study, None when there is none.

    A file whose key is not `key` is accepted when it carries the older (raw-float) key of
    the same batch (`_legacy_point_key`) and eps1 values equal to the batch's to 1e-12.

    **Raises:** ``ValueError`` for a file of other options; `uvms_jax.reliability.DamagedFile`
    naming a damaged one (not an archive, a flipped byte, a field missing or of the wrong
    shape) and the remedy."""
    from uvms_jax.reliability import read_npz

    if not path.exists():
        return None
    n = None if b is None else len(b["eps1"])
    remedy = "delete it (it is recomputed) or use --force"
    z = read_npz(path, remedy=remedy, fields={"_key": (), **(_point_fields(n) if n is not None else {})})
    stored = str(z["_key"])
    if stored != key:
        same = (
            cfg is not None
            and b is not None
            and np.allclose(z["eps1"], b["eps1"], rtol=1e-12, atol=0)
            and stored == _legacy_point_key(cfg, b, z["eps1"])
        )
        if not same:
            raise ValueError(f"{path}: made with other options than this study; use another --out, or --force")
    return {k: v for k, v in z.items() if not k.startswith("_")}


def check_folder(cfg: StudyConfig, out, force: bool = False) -> Path:
    """Check `out` before compiling: writable and, unless `force`, holding no study made with
    other options. **Raises:** ``ValueError`` (one line)."""
    from uvms_jax.files import check_output_dir

    out = check_output_dir(out)
    f = out / CONFIG_FILE
    if f.exists() and not force:
        try:
            old = json.loads(f.read_text())
            if not isinstance(old, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError):
            raise ValueError(f"{f}: damaged; delete it or use --force") from None
        from uvms_jax.reliability import canonical

        # The same options: its fingerprint, or (written before the fingerprints were canonical)
        # its description equal to this study's in canonical decimals.
        same_options = canonical({k: old.get(k) for k in cfg.describe()}) == canonical(cfg.describe())
        if old.get("fingerprint") != cfg.fingerprint() and not same_options:
            raise ValueError(
                f"--out {out}: holds an eps1 study made with other options (config {old.get('source')}); "
                "use another --out, or --force to replace its results"
            )
    return out


def _run_batch(cfg: StudyConfig, job, b: dict, quiet: bool):
    import jax

    import uvms_jax.progress as progress

    from .batch import compile_batched_rollout, sweep_window
    from .grid import gain_grid

    sim = _sim_config(cfg, job, b)
    gains, _ = gain_grid(job.gains[b["case"]], {"eps1": b["eps1"]})
    args = (job.scenario, gains, job.clik)
    in_axes = (None, 0, None)
    with progress.compiling(f"case {b['case']}, sat {b['sat_mode']}, dt = {b['dt']:g} s, {len(b['eps1'])} eps1 value(s)", quiet=quiet):
        exe = compile_batched_rollout(sim, args, in_axes=in_axes, window=sweep_window(sim.duration))
    metrics, health, _ = jax.block_until_ready(exe(*args, None))  # the paper's ideal inputs: no actuator metrics
    return {
        "eps1": np.asarray(b["eps1"], float),
        "E_ee": np.asarray(metrics.E_ee),
        "E_d": np.asarray(metrics.E_d),
        "diverged": np.asarray(health.diverged),
        "fail_time": np.asarray(health.fail_time),
        "fail_index": np.asarray(health.fail_index),
    }


def _sim_config(cfg: StudyConfig, job, b: dict):
    """The `SimConfig` of batch `b`: the job's for its case, with the batch's step and sat."""
    import dataclasses

    from uvms_jax.simulation import validate_config

    return validate_config(
        dataclasses.replace(job.configs[b["case"]], dt=b["dt"], sat_mode=b["sat_mode"], record_dt=cfg.study["record_dt"])
    )


def _rel_change(a, b) -> np.ndarray:
    """|a - b| / |b| per entry (a: the coarser step, b: the finer)."""
    return np.abs(np.asarray(a) - np.asarray(b)) / np.abs(np.asarray(b))


def run_study(cfg: StudyConfig, out, *, force: bool = False, quiet: bool = False, figures: bool = True) -> dict:
    """Run (or resume) the study and write its outputs.

    **Arguments:** `cfg` (`load_study`), `out` (folder), `force` (recompute and replace),
    `quiet` (no progress), `figures` (write the PNG).

    **Returns:** ``{"rows": list of row dicts, "halving": list, "match": list, "files": [...],
    "computed": n, "reused": n, "diverged": list}``.
    """
    import uvms_jax.progress as progress
    from uvms_jax.cli.job import SimJob
    from uvms_jax.files import atomic_savez, atomic_write, json_default
    from uvms_jax.reliability import report_progress

    out = check_folder(cfg, out, force)
    (out / "points").mkdir(exist_ok=True)
    s = cfg.study
    job = SimJob.from_args(cases=s["cases"], duration=s["duration"])
    atomic_write(
        out / CONFIG_FILE,
        json.dumps({**cfg.describe(), "fingerprint": cfg.fingerprint(), "source": cfg.source}, indent=1, default=json_default),
    )
    batches = plan(cfg)
    results, computed, reused = [], 0, 0
    work = lambda b: len(b["eps1"]) * round(s["duration"] / b["dt"])
    first_halvings = [
        {"eps1": [0.0], "dt": _step_of(batches, m, c, float(cfg.mode_eps1[m].min())) / 2}
        for m, cs in cfg.sat_modes.items()
        for c in cs
        if cfg.mode_halving[m]
    ]
    total = sum(work(b) for b in batches + first_halvings)
    with progress.bar(total=total, desc="eps1 study (member steps)", unit="step", quiet=quiet) as bar:

        def do(b):
            nonlocal computed, reused
            path, key = _point_path(out, b), _point_key(cfg, b)
            data = None if force else _read_point(path, key, cfg, b)
            if data is None:
                bar.clear()
                data = _run_batch(cfg, job, b, quiet)
                atomic_savez(path, _key=np.asarray(key), **data)
                computed += 1
            else:
                reused += 1
            bar.update(work(b))
            bar.refresh()
            results.append((b, data))
            report_progress(len(results), len(batches), "batches")
            return data

        halving = []

        def halve(mode, case):
            """The step-halving chain at the smallest eps1 (stops at the first halving that
            moves every entry by less than step_tolerance)."""
            e_min = float(cfg.mode_eps1[mode].min())
            base = next(bb for bb in batches if bb["sat_mode"] == mode and bb["case"] == case and e_min in bb["eps1"])
            prev_h = base["dt"]
            prev = {k: v[base["eps1"].index(e_min)] for k, v in results_for(results, base).items()}
            for n in range(s["max_halvings"]):
                h = prev_h / 2
                if not _divides(h, s["record_dt"]):
                    progress.log(f"eps1 study: case {case}, {mode}: {h:g} s does not divide record_dt; halving stops", quiet=quiet)
                    return
                b = {"sat_mode": mode, "case": case, "dt": h, "eps1": [e_min], "role": "halving"}
                if n:
                    bar.total += work(b)
                cur = {k: v[0] for k, v in do(b).items()}
                ch5, ch7 = _rel_change(prev["E_ee"], cur["E_ee"]), _rel_change(prev["E_d"], cur["E_d"])
                worst5, worst7 = int(np.argmax(ch5)), int(np.argmax(ch7))
                halving.append(
                    {
                        "sat_mode": mode,
                        "case": case,
                        "eps1": e_min,
                        "dt": prev_h,
                        "dt_half": h,
                        "worst_table5": float(ch5[worst5]),
                        "worst_table5_entry": f"E_{_EE[worst5]}",
                        "worst_table7": float(ch7[worst7]),
                        "worst_table7_entry": f"E_d{worst7 + 1}",
                        "passed": bool(max(ch5.max(), ch7.max()) < s["step_tolerance"]),
                    }
                )
                if halving[-1]["passed"]:
                    return
                progress.log(
                    f"eps1 study: case {case}, {mode}: halving {prev_h:g} s moves {halving[-1]['worst_table5_entry']} "
                    f"by {ch5.max():.1%}, {halving[-1]['worst_table7_entry']} by {ch7.max():.1%}"
                    + ("; halving again" if n + 1 < s["max_halvings"] else "; max_halvings reached"),
                    quiet=quiet,
                )
                prev_h, prev = h, cur

        for mode, cases in cfg.sat_modes.items():
            for case in cases:
                for b in batches:
                    if b["sat_mode"] == mode and b["case"] == case:
                        do(b)
                if cfg.mode_halving[mode]:
                    halve(mode, case)
    rows = _rows(cfg, job, results)
    files = write_outputs(cfg, out, rows, halving, figures=figures)
    diverged = [r for r in rows if r["diverged"]]
    return {
        "rows": rows,
        "halving": halving,
        "match": match_table(cfg, rows),
        "files": files,
        "computed": computed,
        "reused": reused,
        "diverged": diverged,
    }


def _step_of(batches, mode, case, eps1) -> float:
    return next(b["dt"] for b in batches if b["sat_mode"] == mode and b["case"] == case and eps1 in b["eps1"])


def results_for(results, b) -> dict:
    return next(d for bb, d in results if bb == b)


def _rows(cfg: StudyConfig, job, results) -> list[dict]:
    """One row per (case, sat_mode, eps1, dt); ``finest`` marks the finest step of each
    (case, sat_mode, eps1), the value the match table uses."""
    from uvms_jax.simulation import loop_state_names

    g = _paper_rho()
    rows = []
    for b, d in results:
        names = None
        for j, e in enumerate(d["eps1"].tolist()):
            r = {"case": b["case"], "sat_mode": b["sat_mode"], "eps1": e, "dt": b["dt"], "role": b["role"]}
            r.update({f"E_{k}": float(d["E_ee"][j, i]) for i, k in enumerate(_EE)})
            r.update({f"E_d{i + 1}": float(v) for i, v in enumerate(d["E_d"][j])})
            r["floor"] = float(floor_estimate(e, g["rho1"], g["rho3"], cfg.study["d_dot"]))
            r["diverged"] = bool(d["diverged"][j])
            r["fail_time"] = float(d["fail_time"][j])
            fi = int(d["fail_index"][j])
            if r["diverged"] and fi >= 0 and names is None:
                names = loop_state_names(_sim_config(cfg, job, b), job.scenario, job.gains[b["case"]])
            r["fail_state"] = names[fi] if r["diverged"] and fi >= 0 else ""
            rows.append(r)
    finest = {}
    for r in rows:
        k = (r["case"], r["sat_mode"], r["eps1"])
        finest[k] = min(finest.get(k, math.inf), r["dt"])
    for r in rows:
        r["finest"] = r["dt"] == finest[(r["case"], r["sat_mode"], r["eps1"])]
    rows.sort(key=lambda r: (r["sat_mode"] != "paper", r["sat_mode"], r["case"], -r["eps1"], -r["dt"]))
    return rows


# ------------------------------------------------------------------------------ tables
def _units(job_dofs=None) -> dict:
    dofs = job_dofs or ["x", "y", "z", "psi", "q1", "q2", "q3", "q4", "q5", "q6"]
    u = {"case": None, "sat_mode": None, "eps1": "m/s or rad/s", "dt": "s", "role": None}
    u.update({f"E_{k}": ("m" if i < 3 else "rad") for i, k in enumerate(_EE)})
    u.update({f"E_d{i + 1}": ("m/s^2" if d in ("x", "y", "z") else "rad/s^2") for i, d in enumerate(dofs)})
    u.update({"floor": "m/s^2 or rad/s^2", "diverged": None, "fail_time": "s", "fail_state": None, "finest": None})
    return u


def _header(name, unit) -> str:
    return name if unit is None else f"{name} [{unit}]"


def _csv(rows: list[dict], units: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = list(rows[0]) if rows else list(units)
    w.writerow([_header(c, units.get(c)) for c in cols])
    for r in rows:
        w.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in (r[c] for c in cols)])
    return buf.getvalue()


def _paper_entry(table: str, case: int, entry: str):
    from uvms_jax.simulation.paper_values import PAPER_TABLES

    return PAPER_TABLES[table][f"case{case}"].get(entry)


def _entries():
    return [("table5", f"E_{k}") for k in _EE] + [("table7", f"E_d{i}") for i in range(1, 11)]


def match_table(cfg: StudyConfig, rows: list[dict]) -> list[dict]:
    """Per sat variant, case and printed entry of Tables 5 and 7: the eps1 values (finest step
    of each) at which ours / paper lies in [1 / match_factor, match_factor], the eps1
    whose ratio is closest to 1, the eps1 values where ours crosses the paper's value
    (interpolated linearly in log-log between neighbouring eps1), the log-log slope d log E / d log eps1 between the two
    smallest eps1, and (where no eps1 matches and the entry still falls towards the paper's
    value there, slope > 0.25) the eps1 at which that line reaches the paper's value,
    ``eps1_min (paper / E(eps1_min))^(1 / slope)``: an extrapolation, not a simulation."""
    f = cfg.study["match_factor"]
    units = _units()
    out = []
    for mode, cases in cfg.sat_modes.items():
        for case in cases:
            pts = sorted(
                (r for r in rows if r["sat_mode"] == mode and r["case"] == case and r["finest"] and not r["diverged"]),
                key=lambda r: -r["eps1"],
            )
            for table, entry in _entries():
                paper = _paper_entry(table, case, entry)
                if paper is None:
                    continue
                ratios = [(r["eps1"], r[entry] / paper) for r in pts]
                ok = [e for e, q in ratios if 1 / f <= q <= f]
                best = min(ratios, key=lambda t: abs(math.log(t[1]))) if ratios else (math.nan, math.nan)
                cross = []
                for (ea, qa), (eb, qb) in zip(ratios, ratios[1:]):
                    la, lb = math.log(qa), math.log(qb)
                    if la == 0.0:
                        cross.append(ea)
                    elif la * lb < 0:
                        cross.append(math.exp(math.log(ea) + (math.log(eb) - math.log(ea)) * la / (la - lb)))
                if ratios and math.log(ratios[-1][1]) == 0.0:
                    cross.append(ratios[-1][0])
                slope = extra = math.nan
                if len(pts) >= 2:
                    (e1, v1), (e0, v0) = [(r["eps1"], r[entry]) for r in pts[-2:]]
                    slope = math.log(v1 / v0) / math.log(e1 / e0)
                    if not ok and not cross and slope > 0.25 and paper < v0:
                        extra = e0 * (paper / v0) ** (1 / slope)
                out.append(
                    {
                        "sat_mode": mode,
                        "case": case,
                        "table": table,
                        "entry": entry,
                        "unit": units[entry],
                        "paper": paper,
                        "matching_eps1": ok,
                        "best_eps1": best[0],
                        "best_ratio": best[1],
                        "crossing_eps1": cross,
                        "slope": slope,
                        "extrapolated_eps1": extra,
                    }
                )
    return out


def _fmt_list(v) -> str:
    return "none" if not v else ", ".join(f"{e:.3g}" for e in v)


def match_markdown(cfg: StudyConfig, match: list[dict], halving: list[dict]) -> str:
    """``match.md``: per sat variant a table (entries x cases) of the eps1 values matching the
    paper within ``match_factor`` (ratio ours/paper at the best eps1 in brackets), the count
    of entries each eps1 matches, and the step-halving check."""
    f = cfg.study["match_factor"]
    lines = [
        f"# eps1 matching each printed entry of Tables 5 and 7 within a factor of {f:g}",
        "",
        f"Nominal scenario, {cfg.study['duration']:g} s; cell: eps1 values (m/s or rad/s) where ours/paper is in "
        f"[{1 / f:g}, {f:g}], or none; in brackets the eps1 closest to the paper and ours/paper there, the eps1 where "
        "ours equals the paper's value (log-log interpolation between neighbouring eps1), and for an entry "
        "matched nowhere that still falls towards the paper's value at the smallest eps1, the eps1 where the "
        "log-log line through the two smallest eps1 reaches it (an extrapolation, not a simulation).",
        "",
    ]
    for mode, cases in cfg.sat_modes.items():
        lines += [f"## sat = {mode}", "", "| entry | " + " | ".join(f"case {c}" for c in cases) + " |", "|---|" + "---|" * len(cases)]
        for _table, entry in _entries():
            cells = []
            for c in cases:
                m = next((x for x in match if x["sat_mode"] == mode and x["case"] == c and x["entry"] == entry), None)
                if m is None:
                    cells.append("-")
                    continue
                extra = "" if not math.isfinite(m["extrapolated_eps1"]) else f"; extrapolated {m['extrapolated_eps1']:.2g}"
                cross = "" if not m["crossing_eps1"] else "; equal at " + ", ".join(f"{e:.2g}" for e in m["crossing_eps1"])
                cells.append(f"{_fmt_list(m['matching_eps1'])} ({m['best_eps1']:.3g}: x{m['best_ratio']:.3g}{cross}{extra})")
            lines.append(f"| {entry} | " + " | ".join(cells) + " |")
        mm = [x for x in match if x["sat_mode"] == mode]
        lines += ["", f"Entries matched at one eps1 ({len(mm)} printed entries, all cases):", ""]
        for e in sorted(cfg.eps1.tolist(), reverse=True):
            n = sum(e in x["matching_eps1"] for x in mm)
            n5 = sum(e in x["matching_eps1"] for x in mm if x["table"] == "table5")
            n7 = sum(e in x["matching_eps1"] for x in mm if x["table"] == "table7")
            lines.append(f"- eps1 = {e:.3g}: {n} of {len(mm)} (Table 5: {n5}, Table 7: {n7})")
        lines.append("")
    if halving:
        lines += [
            "## Step-halving check at the smallest eps1",
            "",
            "| sat | case | eps1 | dt [s] | dt/2 [s] | worst Table 5 change | worst Table 7 change | below tolerance |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for h in halving:
            lines.append(
                f"| {h['sat_mode']} | {h['case']} | {h['eps1']:.3g} | {h['dt']:g} | {h['dt_half']:g} | "
                f"{h['worst_table5']:.2%} ({h['worst_table5_entry']}) | {h['worst_table7']:.2%} ({h['worst_table7_entry']}) | "
                f"{'yes' if h['passed'] else 'no'} |"
            )
        lines.append("")
    return "\n".join(lines)


def write_outputs(cfg: StudyConfig, out: Path, rows, halving, *, figures: bool = True) -> list[str]:
    """Write the tables, the NPZ and the figure; return the file names."""
    from uvms_jax.files import atomic_write, save_npz

    units = _units()
    atomic_write(out / "eps1_study.csv", _csv(rows, units))
    num = [c for c in rows[0] if isinstance(rows[0][c], (int, float, bool))] if rows else []
    arrays = {c: np.asarray([r[c] for r in rows]) for c in num}
    arrays["sat_mode"] = np.asarray([r["sat_mode"] for r in rows])
    arrays["role"] = np.asarray([r["role"] for r in rows])
    labels = {c: {"dims": ["point"], "units": units.get(c)} for c in arrays}
    save_npz(out / "eps1_study.npz", arrays, labels, meta={**cfg.describe(), "window": [10.0, min(50.0, cfg.study["duration"])]})
    hunits = {
        "sat_mode": None,
        "case": None,
        "eps1": "m/s or rad/s",
        "dt": "s",
        "dt_half": "s",
        "worst_table5": "-",
        "worst_table5_entry": None,
        "worst_table7": "-",
        "worst_table7_entry": None,
        "passed": None,
    }
    atomic_write(out / "step_halving.csv", _csv(halving, hunits))
    match = match_table(cfg, rows)
    mrows = [
        {
            **m,
            "matching_eps1": ";".join(f"{e:.6g}" for e in m["matching_eps1"]) or "none",
            "crossing_eps1": ";".join(f"{e:.6g}" for e in m["crossing_eps1"]) or "none",
        }
        for m in match
    ]
    atomic_write(
        out / "match.csv",
        _csv(
            mrows,
            {
                "sat_mode": None,
                "case": None,
                "table": None,
                "entry": None,
                "unit": None,
                "paper": "unit",
                "matching_eps1": "m/s or rad/s",
                "best_eps1": "m/s or rad/s",
                "best_ratio": "-",
                "crossing_eps1": "m/s or rad/s",
                "slope": "-",
                "extrapolated_eps1": "m/s or rad/s",
            },
        ),
    )
    atomic_write(out / "match.md", match_markdown(cfg, match, halving))
    files = ["eps1_study.csv", "eps1_study.npz", "step_halving.csv", "match.csv", "match.md"]
    if figures and rows:
        figure(cfg, rows).savefig(out / "eps1_study.png", dpi=80)
        files.append("eps1_study.png")
    return files


# ------------------------------------------------------------------------------ figure
def figure(cfg: StudyConfig, rows):
    """Per case (columns): the mean of Table 5's position entries, of its orientation
    entries, and of Table 7's entries against eps1 (log-log), each sat variant a line, the
    paper's values as horizontal marks, and the floor formula beside Table 7."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cases = cfg.study["cases"]
    fig = Figure(figsize=(4.2 * len(cases), 10), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.asarray(fig.subplots(3, len(cases), squeeze=False))
    groups = [
        ("Table 5 position: mean of E_x, E_y, E_z (m)", "table5", [f"E_{k}" for k in _EE[:3]]),
        ("Table 5 orientation: mean of E_phi, E_theta, E_psi (rad)", "table5", [f"E_{k}" for k in _EE[3:]]),
        ("Table 7: mean of E_d1..E_d10 (m/s^2, rad/s^2)", "table7", [f"E_d{i}" for i in range(1, 11)]),
    ]
    styles = {"paper": ("-", "o"), "continuous": ("--", "s")}
    eps = np.sort(cfg.eps1)
    g = _paper_rho()
    for j, case in enumerate(cases):
        for i, (label, table, entries) in enumerate(groups):
            ax = axes[i, j]
            for mode, mcases in cfg.sat_modes.items():
                if case not in mcases:
                    continue
                pts = sorted((r for r in rows if r["case"] == case and r["sat_mode"] == mode and r["finest"]), key=lambda r: r["eps1"])
                x = [r["eps1"] for r in pts]
                y = [np.mean([r[e] for e in entries]) for r in pts]
                ls, mk = styles.get(mode, (":", "^"))
                ax.plot(x, y, ls, marker=mk, color="tab:blue" if mode == "paper" else "tab:orange", label=f"ours, sat {mode}")
                if table == "table7":
                    lo = [min(r[e] for e in entries) for r in pts]
                    hi = [max(r[e] for e in entries) for r in pts]
                    ax.fill_between(x, lo, hi, color="tab:blue" if mode == "paper" else "tab:orange", alpha=0.12)
            vals = [v for v in (_paper_entry(table, case, e) for e in entries) if v is not None]
            ax.axhline(np.mean(vals), color="k", lw=1.5, label="paper (mean)")
            ax.axhspan(min(vals), max(vals), color="k", alpha=0.07, label="paper (range of entries)")
            if table == "table7":
                ax.plot(
                    eps,
                    floor_estimate(eps, g["rho1"], g["rho3"], cfg.study["d_dot"]),
                    "g:",
                    lw=2,
                    label=f"floor rho1 sqrt(eps1 |d_dot| / rho3), |d_dot| = {cfg.study['d_dot']:g}",
                )
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("ESO boundary-layer width eps1 (m/s, rad/s)")
            ax.set_ylabel(label, fontsize=8)
            ax.set_title(f"case {case}" if i == 0 else "", fontsize=11)
            ax.grid(True, which="both", alpha=0.3)
            if j == 0 or len([m for m, mc in cfg.sat_modes.items() if case in mc]) > 1:
                ax.legend(fontsize=7)
    return fig


# ------------------------------------------------------------------------------ command line
def build_parser():
    ap = argparse.ArgumentParser(
        prog="python -m sweeps.eps1_study",
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n")[-1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="study TOML (default sweeps/studies/eps1.toml)")
    ap.add_argument("--out", type=Path, default=Path("eps1_out"), help="output folder (default ./eps1_out)")
    ap.add_argument("--force", action="store_true", help="recompute and replace results already in --out, even of other options")
    ap.add_argument("--no-figures", action="store_true", help="skip the PNG figure")
    ap.add_argument("--quiet", action="store_true", help="no progress bar or compile times on stderr")
    ap.add_argument("--no-cache", action="store_true", help="do not use JAX's persistent compilation cache (also: UVMS_JAX_NO_CACHE=1)")
    return ap


def main(argv=None) -> int:
    """Entry point; returns the exit status (130 after Ctrl-C, with one line saying how far
    it got)."""
    from uvms_jax.reliability import run_command

    return run_command("eps1-study", lambda intr: _main(argv), hard_exit=argv is None)


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    err = lambda msg: print(f"eps1-study: error: {msg}", file=sys.stderr)
    if not args.config.is_file():
        err(
            f"--config {args.config}: no such file" if not args.config.exists() else f"--config {args.config}: is a folder, not a TOML file"
        )
        return EXIT_USAGE
    from uvms_jax import runtime

    runtime.enable_precision("float64")
    try:
        cfg = load_study(args.config)
        check_folder(cfg, args.out, args.force)  # before compiling
    except ValueError as e:
        err(e)
        return EXIT_USAGE
    runtime.enable_compilation_cache(not args.no_cache)
    t0 = time.perf_counter()
    if not args.quiet:
        n = sum(len(b["eps1"]) for b in plan(cfg))
        print(
            f"eps1-study: {n} points (case x sat x eps1) in {len(plan(cfg))} batches, {cfg.study['duration']:g} s each -> {args.out}/",
            file=sys.stderr,
        )
    from uvms_jax.reliability import FolderBusy, FolderLock

    try:
        with FolderLock(args.out, "eps1-study"):
            res = run_study(cfg, args.out, force=args.force, quiet=args.quiet, figures=not args.no_figures)
    except (ValueError, OSError, FolderBusy) as e:
        err(e)
        return EXIT_USAGE
    wall = time.perf_counter() - t0
    print(match_markdown(cfg, res["match"], res["halving"]))
    print(f"{res['computed']} batch(es) computed, {res['reused']} reused, {wall:.1f} s; wrote {', '.join(res['files'])} into {args.out}/")
    if res["diverged"]:
        for r in res["diverged"]:
            print(
                f"eps1-study: case {r['case']}, sat {r['sat_mode']}, eps1 = {r['eps1']:.3g}, dt = {r['dt']:g} s diverged at "
                f"t = {r['fail_time']:.4g} s ({r['fail_state']})",
                file=sys.stderr,
            )
        return EXIT_DIVERGED
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
