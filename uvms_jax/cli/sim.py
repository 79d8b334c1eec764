"""``uvms-sim``: the paper's Section 4 simulation, all four cases, Tables 5-7 and figures.

    uvms-sim                      # all four cases, 50 s, results in ./uvms_out/
    uvms-sim --cases 4 --duration 20 --out run1 --config my.toml

Each case's time series is written to ``DIR/timeseries_caseK.npz`` as soon as it finishes
(and its physical signals as labelled columns to ``DIR/timeseries_caseK.csv``);
re-running with the same options and output folder reuses the finished cases (``--force``
recomputes). ``tables.json`` holds Tables 5-7 in SI units with the paper's values beside.
Standard output carries the tables and the final ``wrote`` line only; progress goes to
standard error.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .. import runtime
from ..actuators import ALLOCATIONS
from ..files import ResultWriteError, check_output_dir
from ..presets import PRESETS

PRECISIONS = runtime.PRECISIONS

EPILOG = """exit status: 0 done; 1 a case diverged (reported with its time and state; its table
entries are null); 2 bad input, an unusable file or folder, results of other options in
--out without --force, or a result that could not be written.

The metrics window is Eq. (54)'s (10, 50] s clipped to the run; for runs of 10 s or less
(duration/5, duration]. The tables' titles and tables.json give the window used."""


def build_parser():
    ap = argparse.ArgumentParser(
        prog="uvms-sim",
        description=__doc__.split("\n\n")[0].replace("``", ""),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--cases",
        type=int,
        nargs="+",
        default=None,
        metavar="K",
        help="controller cases to run, from 1-4 (default: [simulation] cases of --config, else 1 2 3 4)",
    )
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="simulated time in s (default 50)")
    ap.add_argument("--dt", type=float, default=None, metavar="S", help="RK4 step in s; must divide the 0.05 s sampling (default 0.0025)")
    ap.add_argument(
        "--precision", choices=PRECISIONS, default="float64", help="floating-point precision of the whole run (default float64)"
    )
    ap.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="TOML file overriding parameters, gains, CLIKA gains, trajectory, disturbance, "
        "initial state and [simulation] settings (see --write-config for every key)",
    )
    ap.add_argument(
        "--out", type=Path, default=Path("uvms_out"), metavar="DIR", help="output folder, created if needed (default ./uvms_out)"
    )
    ap.add_argument(
        "--clik", choices=("quaternion", "euler"), default=None, help="CLIKA law: quaternion (Eq. 10) or euler (Eq. 9) (default quaternion)"
    )
    ap.add_argument(
        "--sat", choices=("paper", "continuous"), default=None, help="the ESO's sat: as printed in Eq. (27), or continuous (default paper)"
    )
    ap.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=None,
        help="simulate a real vehicle instead of the paper's model: its parameters, thrusters, "
        "joint motors and a task scaled to it (default: [model] preset of --config, else "
        "the paper's model); runs case 4 unless --cases is given",
    )
    ap.add_argument(
        "--allocation",
        choices=ALLOCATIONS,
        default=None,
        help="thrust allocation of a --preset: clipped pseudo-inverse, redistributed "
        "pseudo-inverse or box-constrained least squares (default box_lsq)",
    )
    ap.add_argument("--no-figures", action="store_true", help="do not write the PNG figures")
    ap.add_argument(
        "--animate",
        action="store_true",
        help="also write DIR/animation_caseK.gif for each case: the vehicle, the arm, the end effector's path and the reference",
    )
    ap.add_argument(
        "--control-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="run the controller digitally at this rate, 100-1000 Hz, with a zero-order hold; "
        "1/HZ must be a whole number of --dt steps (default: continuous)",
    )
    ap.add_argument(
        "--sensor-delay",
        type=int,
        default=None,
        metavar="K",
        help="the controller sees the samples K control periods late, K = 0, 1, 2, ... (needs --control-rate; default 0)",
    )
    ap.add_argument(
        "--force",
        action="store_true",
        help="recompute finished cases, and replace results in --out (or the --write-config file) made with other options",
    )
    ap.add_argument(
        "--write-config",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="write the full effective configuration as TOML and exit without simulating",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress on standard error")
    ap.add_argument(
        "--no-cache", action="store_true", help="do not use JAX's persistent compilation cache (UVMS_JAX_NO_CACHE=1 does the same)"
    )
    ap.add_argument(
        "--cpu-devices",
        type=int,
        default=None,
        metavar="K",
        help="split the host CPU into K XLA devices and run the cases side by side, the i-th case on device "
        "i mod K (default: min(2, usable cores); ignored when XLA_FLAGS already sets a device count)",
    )
    return ap


def _fmt(v, width=10):
    if v is None:
        return " " * (width - 1) + "-"
    if isinstance(v, float) and not math.isfinite(v):
        return f"{'inf':>{width}}"
    return f"{v:>{width}.4g}"


def print_tables(tables, paper, cases, window, out=None):
    """Tables 5-7 with the paper's values beside ours; the titles carry the window."""
    out = sys.stdout if out is None else out
    w = f"({window[0]:g}, {window[1]:g}] s"
    titles = {
        "table5": f"Table 5: RMS end-effector errors over {w} (m, rad)",
        "table6": f"Table 6: RMS body-frame inputs over {w} (N, N m)",
        "table7": f"Table 7: RMS disturbance estimation errors over {w} (m/s^2, rad/s^2)",
    }
    for key, title in titles.items():
        print(f"\n{title}; ours | paper", file=out)
        names = list(next(iter(paper[key].values())).keys())
        header = f"{'':>9} " + " ".join(f"{'case' + str(c):>21}" for c in cases)
        print(header, file=out)
        for name in names:
            row = f"{name:>9} "
            for c in cases:
                ours = tables[key].get(f"case{c}")
                v = None if ours is None else ours.get(name)
                row += f"{_fmt(v)} |{_fmt(paper[key][f'case{c}'][name])} "
            print(row, file=out)


def _error(msg) -> int:
    print("uvms-sim: error: " + " ".join(str(msg).split()), file=sys.stderr)
    return 2


def _check_write_config(path: Path, force: bool) -> None:
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"--write-config {path}: folder {parent} does not exist")
    if path.is_dir():
        raise ValueError(f"--write-config {path}: is a folder, not a file")
    if path.exists() and not force:
        raise ValueError(f"--write-config {path}: exists; pass --force to replace it or choose another file")


def main(argv=None) -> int:
    """Entry point of ``uvms-sim``; returns the exit status (see `EPILOG`; 130 after Ctrl-C,
    with one line saying how many cases were done)."""
    from ..reliability import run_command

    return run_command("uvms-sim", lambda intr: _main(argv), hard_exit=argv is None)


def _main(argv) -> int:
    from ..reliability import FolderBusy, FolderLock, exists, remove_if_empty, remove_stale_temporaries

    args = build_parser().parse_args(argv)
    try:
        runtime.check_cpu_devices(args.cpu_devices)
    except ValueError as e:
        return _error(e)
    runtime.force_cpu_devices(min(2, runtime.usable_cores()) if args.cpu_devices is None else args.cpu_devices)
    runtime.enable_precision(args.precision)
    if not args.no_cache:
        runtime.enable_compilation_cache()
    from .job import SimJob, conflict_message, run_job

    lock, existed = None, exists(args.out)
    try:
        if args.write_config is not None:
            _check_write_config(args.write_config, args.force)
        else:  # the folder first: a bad or busy --out is named before the initial-pose solve
            check_output_dir(args.out, "--out")
            lock = FolderLock(args.out, "uvms-sim").acquire()
            remove_stale_temporaries(args.out, alone=lock.alone)
        job = SimJob.from_args(
            cases=args.cases,
            duration=args.duration,
            dt=args.dt,
            control_rate=args.control_rate,
            sensor_delay=args.sensor_delay,
            precision=args.precision,
            config=args.config,
            clik=args.clik,
            sat=args.sat,
            preset=args.preset,
            allocation=args.allocation,
        )
        if args.write_config is None:
            clash = [] if args.force else job.conflicts(args.out)
            if clash:
                raise ValueError(conflict_message(args.out, clash))
    except (ValueError, FolderBusy) as e:
        if lock is not None:
            lock.release()
            remove_if_empty(args.out, existed)
        return _error(e)
    if args.write_config is not None:
        try:
            job.write_config(args.write_config)
        except ResultWriteError as e:
            return _error(e)
        print(f"wrote {args.write_config}")
        return 0
    try:
        result = run_job(job, args.out, force=args.force, figures=not args.no_figures, quiet=args.quiet, animate=args.animate)
    except (ResultWriteError, ValueError) as e:
        return _error(e)
    finally:
        lock.release()
    print_tables(result["tables"], result["paper"], job.cases, result["window"])
    for c, table in (result["doc"].get("actuators") or {}).items():
        print(f"\nActuators, {c}, over the whole run:")
        for name, e in table.items():
            print(f"{name:>40} {e['value']:>10.4g} {e['unit']}")
    for c, table in (result["doc"].get("joint_limits") or {}).items():
        print(f"\nJoint stops, {c}, over the whole run:")
        for name, e in table.items():
            print(f"{name:>40} {e['value']:>10.4g} {e['unit']}")
    for c, info in result["diverged"].items():
        print(
            f"\n{c} DIVERGED at t = {info['time']:.3f} s: {info['state']} left the finite range "
            f"(|x| <= {info['threshold']:g}); its table entries are omitted."
        )
    print(
        f"\nwrote {args.out / 'tables.json'}, timeseries_case*.npz / .csv"
        + ("" if args.no_figures else f" and {len(result['figures'])} figures")
        + (f", {len(result['animations'])} animation(s)" if result.get("animations") else "")
        + f" into {args.out}/"
    )
    return 1 if result["diverged"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
