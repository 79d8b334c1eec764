"""``uvms-sweep``: Monte Carlo robustness sweep of the four controllers (issue 4).

    uvms-sweep                                   # 16 scenarios x cases 1-4, 50 s, ./sweep_out/ (~7 min, 2 cores)
    uvms-sweep --n 256 --chunk 32 --cases 2 4 --config my_dist.toml --out big

N random scenarios (plant scales, added mass, drag, current, disturbance, initial offsets,
noise; see ``sweeps/default.toml``) are simulated for every case in chunks through one
compiled vmapped rollout per case, sharded over all devices when there are several (on a
CPU the cores are made into XLA devices, ``--cpu-devices``). Each
chunk is written to ``OUT/chunks/`` as soon as it is done; re-running the same command
resumes. Outputs: ``per_scenario.csv``/``.npz``, ``summary.csv``/``.json`` and three PNG
figures. Exit status: 0 done, 2 bad input, 3 stopped early (``--max-chunks``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from uvms_jax.runtime import force_cpu_devices, usable_cores
from uvms_jax.simulation import SimConfig

PRECISIONS = ("float64", "float32")


def build_parser():
    ap = argparse.ArgumentParser(prog="uvms-sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=16, help="number of random scenarios (default 16: about 2 min per case for 50 s rollouts on 2 CPU cores)")
    ap.add_argument("--cases", type=int, nargs="+", default=[1, 2, 3, 4], help="controller cases (default 1 2 3 4)")
    ap.add_argument("--seed", type=int, default=0, help="PRNG seed of the scenarios (default 0)")
    ap.add_argument("--chunk", type=int, default=None, help="scenarios per compiled batch (default min(16, N), a multiple of the device count)")
    ap.add_argument("--duration", type=float, default=50.0, help="simulated time, s (default 50)")
    ap.add_argument("--dt", type=float, default=SimConfig.dt, help=f"RK4 step, s (default {SimConfig.dt:g}, as uvms-sim; must divide 0.05)")
    ap.add_argument("--config", type=Path, default=None, help="TOML with a [distributions] table overriding sweeps/default.toml")
    ap.add_argument("--gains", type=Path, default=None, help="TOML with [gains] / [gains_caseK] tables (as uvms-sim --config reads)")
    ap.add_argument("--out", type=Path, default=Path("sweep_out"), help="output folder (default ./sweep_out)")
    ap.add_argument("--precision", choices=PRECISIONS, default="float64")
    ap.add_argument("--window-start", type=float, default=None, help="metrics window start t0, s (default 10, or duration/5 for runs of 10 s or less)")
    ap.add_argument("--fast-compile", action="store_true", help="lower XLA optimisation: about half the compile time, twice the run time")
    ap.add_argument("--max-chunks", type=int, default=None, help="compute at most this many chunks, then stop (resume later)")
    ap.add_argument("--force", action="store_true", help="recompute chunks already in the output folder")
    ap.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--cpu-devices", type=int, default=None,
                    help="split the host CPU into this many XLA devices so the batch is sharded over the cores "
                         "(default: the number of cores; ignored when XLA_FLAGS already sets a device count)")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.cpu_devices is not None and args.cpu_devices < 1:
        print(f"uvms-sweep: error: --cpu-devices = {args.cpu_devices}: allowed range is [1, inf)", file=sys.stderr)
        return 2
    force_cpu_devices(usable_cores() if args.cpu_devices is None else args.cpu_devices)
    from uvms_jax import runtime

    runtime.enable_precision(args.precision)
    from .run import Sweep, run_sweep

    try:
        window = None if args.window_start is None else (args.window_start, args.duration)
        sweep = Sweep.from_args(
            args.n,
            cases=args.cases,
            seed=args.seed,
            chunk=args.chunk,
            duration=args.duration,
            dt=args.dt,
            distributions=args.config,
            gains=args.gains,
            precision=args.precision,
            window=window,
            fast_compile=args.fast_compile,
        )
        if args.max_chunks is not None and args.max_chunks < 0:
            raise ValueError(f"--max-chunks = {args.max_chunks}: allowed range is [0, inf)")
    except (ValueError, OSError) as e:
        print(f"uvms-sweep: error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    d = sweep.describe()
    print(
        f"uvms-sweep: {sweep.n} scenarios x cases {list(sweep.cases)}, {d['duration']:g} s at dt = {d['dt']:g} s, "
        f"chunks of {sweep.chunk} on {d['devices']} device(s), seed {sweep.seed} -> {args.out}/",
        file=sys.stderr,
    )
    res = run_sweep(sweep, args.out, force=args.force, stop_after=args.max_chunks, figures=not args.no_figures, progress=not args.quiet)
    wall = time.perf_counter() - t0
    if not res["complete"]:
        print(f"uvms-sweep: stopped after {len(res['computed'])} new chunk(s) ({wall:.1f} s); run again to resume", file=sys.stderr)
        return 3
    print(f"\n{'case':>4} {'failed':>8} {'E_x med [p5, p95] (m)':>34} {'E_psi med [p5, p95] (rad)':>34}")
    for cs in res["summary"]["cases"].values():
        row = f"{cs['case']:>4} {cs['n_failed']:>3}/{cs['n']:<4}"
        for k in ("E_x", "E_psi"):
            s = cs["metrics"][k]
            row += "  " + ("-" * 32 if s["median"] is None else f"{s['median']:10.4g} [{s['p5']:9.4g}, {s['p95']:9.4g}]")
        print(row)
    print(f"\n{len(res['computed'])} chunk(s) computed, {len(res['reused'])} reused, {wall:.1f} s; wrote "
          + ", ".join(str(Path(f).name) for f in res["files"]) + f" into {args.out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
