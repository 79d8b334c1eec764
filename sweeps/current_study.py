"""Failure rate of a vehicle preset's controller against the current speed, for two thrust
allocations: ``python -m sweeps.current_study``.

    python -m sweeps.current_study                                    # sweeps/studies/current.toml
    python -m sweeps.current_study --config my.toml --out current_out --force

For every allocation and every current speed of the ``[study]`` table, one Monte Carlo sweep
(`sweeps.run_sweep`) of ``n`` scenarios: the current's speed fixed, its heading and every
other factor drawn as ``sweeps/default.toml`` (and the file's ``[distributions]``) says, with
the same seed for every speed and allocation (common random numbers: the members differ
only by the current speed and the allocation). A member fails when it diverges or when its
RMS end-effector position error over the metrics window exceeds ``failure_position_rms``
in x, y or z. Each sweep is an ordinary ``uvms-sweep`` folder under ``OUT/sweeps/``
(resumable chunk by chunk); the study writes ``OUT/current_study.csv`` and ``.json`` (units
in the names) and ``OUT/failure_rate.png`` (failure rate and mean thruster saturation
against current speed, one line per allocation).

Exit status: 0 done; 2 bad input or an output folder that cannot be used (before anything
is compiled).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from uvms_jax.actuators import ALLOCATIONS
from uvms_jax.presets import PRESETS

#: The study's file in the repository.
DEFAULT_CONFIG = Path(__file__).parent / "studies" / "current.toml"

_STUDY_KEYS = {
    "preset": str,
    "case": int,
    "speeds": list,
    "allocations": list,
    "n": int,
    "duration": float,
    "dt": float,
    "seed": int,
    "chunk": int,
    "failure_position_rms": float,
    "gains": str,
}


def load_study(path=DEFAULT_CONFIG, option: str = "--config") -> dict:
    """The ``[study]`` table (every key checked, ``ValueError`` naming it) and the
    ``[distributions]`` overrides of a study file."""
    from .sampling import load_study_file

    d = load_study_file(path, ("study", "distributions"), _STUDY_KEYS, option)
    st = d["study"]
    missing = {"preset", "speeds", "allocations", "n", "duration"} - set(st)
    if missing:
        raise ValueError(f"[study]: missing key(s) {sorted(missing)}")
    for k, kind in _STUDY_KEYS.items():
        if k not in st:
            continue
        v = st[k]
        ok = (
            isinstance(v, kind) and not isinstance(v, bool)
            if kind is not float
            else (isinstance(v, (int, float)) and not isinstance(v, bool))
        )
        if not ok:
            raise ValueError(f"[study] {k} = {v!r}: expected {kind.__name__ if kind is not list else 'a list'}")
    if st["preset"] not in PRESETS:
        raise ValueError(f"[study] preset = {st['preset']!r}: allowed values are {sorted(PRESETS)}")
    speeds = st["speeds"]
    if (
        not speeds
        or not all(isinstance(s, (int, float)) and not isinstance(s, bool) and math.isfinite(s) and 0 <= s <= 5 for s in speeds)
        or len(set(speeds)) != len(speeds)
    ):
        raise ValueError(f"[study] speeds = {speeds!r}: expected distinct current speeds in [0, 5] m/s")
    allocs = st["allocations"]
    if not allocs or any(a not in ALLOCATIONS for a in allocs) or len(set(allocs)) != len(allocs):
        raise ValueError(f"[study] allocations = {allocs!r}: expected distinct names from {list(ALLOCATIONS)}")
    for k, lo in (("n", 1), ("chunk", 1)):
        if k in st and st[k] < lo:
            raise ValueError(f"[study] {k} = {st[k]}: allowed range is [{lo}, inf)")
    for k in ("duration", "dt", "failure_position_rms"):
        if k in st and not (math.isfinite(st[k]) and st[k] > 0):
            raise ValueError(f"[study] {k} = {st[k]!r}: allowed range is (0, inf)")
    if "gains" in st and st["gains"]:
        g = Path(st["gains"])
        if not g.is_absolute():
            g = Path(path).parent / g
        if not g.is_file():
            raise ValueError(f"[study] gains = {st['gains']!r}: no such file ({g})")
        st["gains"] = str(g)
    else:
        st["gains"] = None
    return {"study": st, "distributions": dict(d.get("distributions", {}))}


def _folder(out: Path, allocation: str, speed: float) -> Path:
    return out / "sweeps" / f"{allocation}_current{speed:.3f}"


def study_sweeps(spec: dict, out: Path):
    """The `sweeps.Sweep` of every (allocation, speed) of the study: ``[(allocation, speed,
    Sweep, folder)]``, validated (nothing compiled)."""
    from .run import Sweep
    from .sampling import distributions_from_dict

    st = spec["study"]
    rows = []
    for alloc in st["allocations"]:
        for v in st["speeds"]:
            dist = distributions_from_dict({**spec["distributions"], "current_speed": [float(v), float(v)]})
            kw = {"dt": float(st["dt"])} if "dt" in st else {}
            sw = Sweep.from_args(
                int(st["n"]),
                cases=(int(st.get("case", 4)),),
                seed=int(st.get("seed", 0)),
                chunk=st.get("chunk"),
                duration=float(st["duration"]),
                distributions=dist,
                gains=st["gains"],
                preset=st["preset"],
                allocation=alloc,
                **kw,
            )
            rows.append((alloc, float(v), sw, _folder(out, alloc, float(v))))
    return rows


def failed_members(per_scenario: dict, threshold: float):
    """Boolean per member: diverged, or an RMS position error (E_x, E_y, E_z, m) above
    `threshold` m."""
    import numpy as np

    pos = np.stack([per_scenario[f"E_{k}"] for k in ("x", "y", "z")], 1)
    bad = np.any(~(pos <= threshold), 1)  # NaN (a diverged member) counts as failed
    return np.asarray(per_scenario["diverged"], bool) | bad


def summarize_study(results, threshold: float) -> list[dict]:
    """One row per (allocation, speed): members, failures, failure rate, divergences, the
    median position and orientation errors of the members that did not fail, and the mean
    thruster saturation fraction, wrench error and joint-motor saturation fraction over the
    members that did not diverge (a diverged member's metrics are NaN)."""
    import numpy as np

    rows = []
    for alloc, speed, cols in results:
        fail = failed_members(cols, threshold)
        ok = ~fail
        med = lambda k, cols=cols, ok=ok: float(np.median(cols[k][ok])) if ok.any() else None
        sat = np.stack([v for k, v in cols.items() if k.startswith("thrusters.saturation_fraction.")], 1)
        werr = np.stack([v for k, v in cols.items() if k.startswith("thrusters.wrench_error_rms.")], 1)
        msat = np.stack([v for k, v in cols.items() if k.startswith("motors.saturation_fraction.")], 1)
        rows.append(
            {
                "allocation": alloc,
                "current_speed [m/s]": speed,
                "n": int(len(fail)),
                "n_failed": int(fail.sum()),
                "failure_rate [1]": float(fail.mean()),
                "n_diverged": int(np.asarray(cols["diverged"], bool).sum()),
                "median E_pos [m]": None if not ok.any() else float(np.median(np.max(np.stack([cols[f"E_{k}"] for k in "xyz"], 1)[ok], 1))),
                "median E_psi [rad]": med("E_psi"),
                "mean thruster saturation fraction [1]": float(np.nanmean(sat)),
                "mean wrench error rms [N or N m]": float(np.nanmean(werr)),
                "mean joint motor saturation fraction [1]": float(np.nanmean(msat)),
            }
        )
    return rows


def plot_study(rows: list[dict], path: Path, threshold: float) -> Path:
    """Failure rate and mean thruster saturation against current speed, per allocation."""
    from matplotlib.figure import Figure

    from uvms_jax.plotting import save_figure

    fig = Figure(figsize=(9.0, 3.6), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    labels = {"clip": "clipped pseudo-inverse", "redistributed": "redistributed pseudo-inverse", "box_lsq": "box-constrained least squares"}
    for alloc in dict.fromkeys(r["allocation"] for r in rows):
        rs = sorted((r for r in rows if r["allocation"] == alloc), key=lambda r: r["current_speed [m/s]"])
        v = [r["current_speed [m/s]"] for r in rs]
        ax1.plot(v, [r["failure_rate [1]"] for r in rs], "o-", label=labels.get(alloc, alloc))
        (line,) = ax2.plot(v, [r["mean thruster saturation fraction [1]"] for r in rs], "o-", label=f"thrusters, {alloc}")
        ax2.plot(
            v, [r["mean joint motor saturation fraction [1]"] for r in rs], "s--", color=line.get_color(), label=f"joint motors, {alloc}"
        )
    n = rows[0]["n"]
    ax1.set(
        xlabel="current speed [m/s]",
        ylabel="failure rate [1]",
        ylim=(-0.03, 1.03),
        title=f"failed: diverged or RMS position error > {threshold:g} m ({n} scenarios each)",
    )
    ax2.set(xlabel="current speed [m/s]", ylabel="mean saturation fraction [1]", title="time at a limit (members that did not diverge)")
    for ax in (ax1, ax2):
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.title.set_fontsize(9)
    ax1.legend(fontsize="small")
    ax2.legend(fontsize="x-small")
    return save_figure(fig, path)


def run_study(spec: dict, out, *, force: bool = False, quiet: bool = False) -> dict:
    """Run (or resume) the study; returns ``{"rows", "files"}``."""
    from uvms_jax import progress
    from uvms_jax.files import atomic_write

    from .run import check_folder, run_sweep

    out = Path(out)
    plan = study_sweeps(spec, out)
    for _, _, sw, folder in plan:  # refuse a folder made with other options before computing
        if folder.exists():
            check_folder(sw, folder, force=force)
    results = []
    for i, (alloc, speed, sw, folder) in enumerate(plan):
        progress.log(f"[{i + 1}/{len(plan)}] allocation {alloc}, current {speed:g} m/s -> {folder}", quiet=quiet)
        folder.mkdir(parents=True, exist_ok=True)
        res = run_sweep(sw, folder, force=force, figures=False, progress=not quiet)
        results.append((alloc, speed, res["per_scenario"][sw.cases[0]]))
    thr = float(spec["study"].get("failure_position_rms", 0.05))
    rows = summarize_study(results, thr)
    head = list(rows[0])
    csv = (
        ",".join(head)
        + "\n"
        + "\n".join(",".join("" if r[k] is None else repr(r[k]) if isinstance(r[k], float) else str(r[k]) for k in head) for r in rows)
        + "\n"
    )
    atomic_write(out / "current_study.csv", csv)
    doc = {
        "rows": rows,
        "study": spec["study"],
        "distributions": spec["distributions"],
        "failure_rule": f"diverged, or RMS position error over the window > {thr:g} m in x, y or z",
        "window": list(plan[0][2].window),
    }
    atomic_write(out / "current_study.json", json.dumps(doc, indent=1))
    fig = plot_study(rows, out / "failure_rate.png", thr)
    return {"rows": rows, "files": [out / "current_study.csv", out / "current_study.json", fig]}


def main(argv=None) -> int:
    """Entry point; returns the exit status (130 after Ctrl-C, with one line saying how far
    it got)."""
    from uvms_jax.reliability import run_command

    return run_command("current_study", lambda intr: _main(argv), hard_exit=argv is None)


def _main(argv) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m sweeps.current_study",
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n")[-1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help=f"study file (default {DEFAULT_CONFIG.name} in sweeps/studies)")
    ap.add_argument("--out", type=Path, default=Path("current_study_out"), help="output folder (default ./current_study_out)")
    ap.add_argument("--force", action="store_true", help="recompute and replace results made with other options")
    ap.add_argument("--quiet", action="store_true", help="no progress on standard error")
    ap.add_argument("--no-cache", action="store_true", help="do not use JAX's persistent compilation cache")
    args = ap.parse_args(argv)
    from uvms_jax import runtime

    runtime.enable_precision("float64")
    if not args.no_cache:
        runtime.enable_compilation_cache()
    from uvms_jax.files import check_output_dir

    from .run import SweepConflict

    try:
        spec = load_study(args.config)
        check_output_dir(args.out, "--out")
        study_sweeps(spec, args.out)  # every sweep validated before anything compiles
    except ValueError as e:
        print("current_study: error: " + " ".join(str(e).split()), file=sys.stderr)
        return 2
    from uvms_jax.reliability import FolderBusy, FolderLock

    try:
        with FolderLock(args.out, "current_study"):
            res = run_study(spec, args.out, force=args.force, quiet=args.quiet)
    except (SweepConflict, ValueError, FolderBusy) as e:
        print("current_study: error: " + " ".join(str(e).split()), file=sys.stderr)
        return 2
    for r in res["rows"]:
        print(
            f"{r['allocation']:>14} {r['current_speed [m/s]']:>5.2f} m/s  failed {r['n_failed']:>3}/{r['n']:<3} "
            f"saturated {r['mean thruster saturation fraction [1]']:.3f}"
        )
    print("wrote " + ", ".join(str(p) for p in res["files"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
