"""``uvms-sim``: the paper's Section 4 simulation, all four cases, Tables 5-7 and figures.

    uvms-sim                      # all four cases, 50 s, results in ./uvms_out/
    uvms-sim --cases 4 --duration 20 --out run1 --config my.toml

Each case's time series is written to ``DIR/timeseries_caseK.npz`` as soon as it finishes;
re-running with the same options and output folder reuses the finished cases (``--force``
recomputes). ``tables.json`` holds Tables 5-7 in SI units with the paper's values beside.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .. import runtime

PRECISIONS = ("float64", "float32")


def build_parser():
    ap = argparse.ArgumentParser(prog="uvms-sim", description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, nargs="+", default=[1, 2, 3, 4], help="controller cases to run (1-4)")
    ap.add_argument("--duration", type=float, default=None, help="simulated time, s (default 50)")
    ap.add_argument("--dt", type=float, default=None, help="RK4 step, s (default 0.0025; must divide 0.05)")
    ap.add_argument("--precision", choices=PRECISIONS, default="float64")
    ap.add_argument("--config", type=Path, default=None, help="TOML file overriding parameters, gains, trajectory, ...")
    ap.add_argument("--out", type=Path, default=Path("uvms_out"), help="output folder (default ./uvms_out)")
    ap.add_argument("--clik", choices=("quaternion", "euler"), default=None, help="CLIKA law (default quaternion, Eq. 10)")
    ap.add_argument("--sat", choices=("paper", "continuous"), default=None, help="ESO sat (default: as printed, Eq. 27)")
    ap.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    ap.add_argument("--force", action="store_true", help="recompute cases already in the output folder")
    ap.add_argument("--write-config", type=Path, default=None, help="write the full effective configuration as TOML and exit")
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


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    runtime.enable_precision(args.precision)
    from ..simulation.job import SimJob, run_job

    try:
        job = SimJob.from_args(
            cases=args.cases,
            duration=args.duration,
            dt=args.dt,
            precision=args.precision,
            config=args.config,
            clik=args.clik,
            sat=args.sat,
        )
    except ValueError as e:
        print(f"uvms-sim: error: {e}", file=sys.stderr)
        return 2
    if args.write_config is not None:
        job.write_config(args.write_config)
        print(f"wrote {args.write_config}")
        return 0
    result = run_job(job, args.out, force=args.force, figures=not args.no_figures, log=print)
    from ..simulation.paper_values import PAPER_TABLES

    print_tables(result["tables"], PAPER_TABLES, job.cases, job.window)
    for c, info in result["diverged"].items():
        print(f"\n{c} DIVERGED at t = {info['time']:.3f} s: {info['state']} left the finite range "
              f"(|x| <= {info['threshold']:g}); its table entries are omitted.")
    print(f"\nwrote {args.out / 'tables.json'}, {args.out / 'timeseries.npz'}"
          + ("" if args.no_figures else f" and {len(result['figures'])} figures") + f" into {args.out}/")
    return 1 if result["diverged"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
