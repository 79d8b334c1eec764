"""``uvms-sweep``: Monte Carlo robustness sweep and gain grids of the four controllers.

    uvms-sweep                                   # 16 scenarios x cases 1-4, 50 s, ./sweep_out/
    uvms-sweep --n 256 --chunk 32 --cases 2 4 --config my_dist.toml --out big
    uvms-sweep --cases 4 --grid rho1=2:10:8 eps1=log:1e-4:0.02:7    # 56 gain sets, nominal scenario
    uvms-sweep --shard 0/2 --out part0 ...; uvms-sweep --shard 1/2 --out part1 ...; uvms-sweep --merge part0 part1 --out all
    srun uvms-sweep --distributed auto --out shared ...            # one part per process of a SLURM or MPI job

N random scenarios (plant scales, added mass, drag, current, disturbance, initial offsets,
noise; see ``sweeps/default.toml``; and any leaf of the nominal model or the plant by its
path, ``"model.vehicle.mass" = [150, 210]``), optionally crossed with a grid of gains, are simulated
for every case in chunks through one compiled batched rollout per case, sharded over all
devices when there are several (on a CPU the cores are made into XLA devices,
``--cpu-devices``). Each chunk is written to ``OUT/chunks/`` as soon as it is done;
re-running the same command resumes, a folder made with other options is refused unless
``--force``. Outputs: ``per_scenario.csv``/``.npz``, ``summary.csv``/``.json`` and PNG
figures. Progress and compile times go to stderr, the summary table to stdout.

Exit status: 0 done (with ``--shard``: this part done); 1 done, but at least one member
diverged (each is listed on stderr with its time and state, and in ``per_scenario.csv``);
2 bad input, an output folder that cannot be used, or a result that could not be written;
3 stopped early (``--max-chunks``; run again to resume).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from uvms_jax.actuators import ALLOCATIONS
from uvms_jax.presets import PRESETS
from uvms_jax.runtime import PRECISIONS, check_cpu_devices, force_cpu_devices, usable_cores

EXIT_DIVERGED, EXIT_USAGE, EXIT_STOPPED = 1, 2, 3


class _Usage(ValueError):
    pass


def build_parser():
    ap = argparse.ArgumentParser(
        prog="uvms-sweep",
        description=__doc__.split("\n\n")[0].replace("`", ""),
        epilog=__doc__.split("\n\n")[-1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--n",
        type=int,
        default=None,
        help="number of random scenarios (default 16; with --grid and no --n, every grid point runs on the nominal scenario only)",
    )
    ap.add_argument("--cases", type=int, nargs="+", default=None, help="controller cases (default 1 2 3 4; 4 with --preset)")
    ap.add_argument("--seed", type=int, default=0, help="PRNG seed of the scenarios, in [0, 2^32 - 1] (default 0)")
    ap.add_argument(
        "--chunk",
        type=int,
        default=None,
        help="members per compiled batch (default min(16, members), a multiple of the device count); "
        "with dynamics_method auto (the default), chunks of 64 or more run the recursive form vectorised: "
        "--chunk 256 on 2 cores ran 50 s "
        "members in 0.9 s each against 1.9 s with the default, after a 45 s compile per case, "
        "with 3 GB of memory and progress once per chunk",
    )
    ap.add_argument("--duration", type=float, default=50.0, help="simulated time, s (default 50)")
    ap.add_argument("--dt", type=float, default=None, help="RK4 step, s (default 0.0025, as uvms-sim; must divide 0.05)")
    ap.add_argument(
        "--config",
        "--distributions",
        dest="config",
        type=Path,
        default=None,
        help="TOML with a [distributions] table overriding sweeps/default.toml (its keys, or any model or plant "
        'parameter by its path: "plant.vehicle.mass" = [150, 210], "model.vehicle.mass", "model+plant.<path>"; '
        "docs/sweeps.md) and optionally a [grid] table",
    )
    ap.add_argument("--gains", type=Path, default=None, help="TOML with [gains] / [gains_caseK] tables (as uvms-sim --config reads)")
    ap.add_argument(
        "--grid",
        nargs="+",
        default=None,
        metavar="GAIN=SPEC",
        help="vary gains over every combination: GAIN=start:stop:count (lin-spaced), GAIN=log:start:stop:count "
        "or GAIN=v1,v2,...; GAIN a field of uvms_jax.control.Gains (rho1, c1, eps1, ...)",
    )
    ap.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=None,
        help="sweep a real vehicle instead of the paper's model: its parameters, thrusters, joint motors "
        "and task (as uvms-sim --preset; the random factors scale its plant)",
    )
    ap.add_argument(
        "--allocation",
        choices=ALLOCATIONS,
        default=None,
        help="thrust allocation of a --preset (default box_lsq): clipped pseudo-inverse, "
        "redistributed pseudo-inverse or box-constrained least squares",
    )
    ap.add_argument("--out", type=Path, default=Path("sweep_out"), help="output folder (default ./sweep_out)")
    ap.add_argument("--precision", choices=PRECISIONS, default="float64", help="floating-point precision (default float64)")
    ap.add_argument(
        "--window-start", type=float, default=None, help="metrics window start t0, s (default 10, or duration/5 for runs of 10 s or less)"
    )
    ap.add_argument(
        "--fast-compile",
        action="store_true",
        help="lower XLA optimisation: 10-20%% less compile time, about 1.3x the run time (worth it for short sweeps)",
    )
    ap.add_argument("--max-chunks", type=int, default=None, help="compute at most this many chunks, then stop (resume later)")
    ap.add_argument(
        "--shard",
        default=None,
        metavar="I/K",
        help="compute only part I of K (0 <= I < K) of the chunks, e.g. one array job of a scheduler; "
        "the outputs are written when every part is in --out (or join folders with --merge)",
    )
    ap.add_argument(
        "--range",
        dest="member_range",
        default=None,
        metavar="START:STOP",
        help="compute only members START <= k < STOP (multiples of --chunk; the members of a case are "
        "grid point x scenario, k = g * N + i); like --shard, for schedulers that hand out index ranges",
    )
    ap.add_argument(
        "--distributed",
        default=None,
        metavar="auto|HOST:PORT",
        help="start JAX's distributed system (jax.distributed) and compute this process's part of the chunks into --out, "
        "on its own devices: 'auto' finds the processes of a SLURM or Open MPI job (the part is the process index of the "
        "count); HOST:PORT is the coordinator (process 0's address), with --shard I/K giving this process's index I of K",
    )
    ap.add_argument(
        "--merge",
        nargs="+",
        type=Path,
        default=None,
        metavar="DIR",
        help="join the parts of one sweep computed into these folders and write the outputs into --out (no simulation)",
    )
    ap.add_argument(
        "--force", action="store_true", help="recompute and replace results already in the output folder, even of other options"
    )
    ap.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    ap.add_argument(
        "--figures",
        action="store_true",
        help="with --merge: draw the figures even though the parts ran with --no-figures (a merge follows the parts by default)",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress bar or compile times on stderr")
    ap.add_argument("--no-cache", action="store_true", help="do not use JAX's persistent compilation cache (also: UVMS_JAX_NO_CACHE=1)")
    ap.add_argument(
        "--cpu-devices",
        type=int,
        default=None,
        help="split the host CPU into this many XLA devices so the batch is sharded over the cores "
        "(default: the number of usable cores, 1 for a part given by --shard or --range, so that parts started "
        "on one host do not oversubscribe it and every part uses the same count; ignored when XLA_FLAGS already "
        "sets a device count)",
    )
    return ap


def _check_file(path: Path | None, option: str) -> None:
    if path is None:
        return
    from uvms_jax.reliability import check_input_file

    try:  # a regular file of bounded size, UTF-8 text (a FIFO or /dev/zero is never read)
        check_input_file(path, option)
    except ValueError as e:
        raise _Usage(str(e)) from None


def _parse_shard(text):
    if text is None:
        return None
    i, sep, k = text.partition("/")
    try:
        i, k = int(i), int(k)
    except ValueError:
        raise _Usage(f"--shard {text!r}: expected I/K with integers, e.g. 0/2") from None
    if not sep or k < 1 or not 0 <= i < k:
        raise _Usage(f"--shard {text}: expected I/K with K >= 1 and 0 <= I < K")
    return i, k


def _parse_range(text):
    if text is None:
        return None
    a, sep, b = text.partition(":")
    try:
        a, b = int(a), int(b)
    except ValueError:
        raise _Usage(f"--range {text!r}: expected START:STOP with integers, e.g. 0:64") from None
    if not sep or not 0 <= a < b:
        raise _Usage(f"--range {text}: expected 0 <= START < STOP")
    return a, b


def default_cpu_devices(args) -> int:
    """The CPU device count of a run: ``--cpu-devices``, else 1 for a part of a sweep
    (``--shard`` or ``--range``: parts started side by side on one host would each take all
    of its cores, and a merge needs the same count in every part), else the usable cores."""
    if args.cpu_devices is not None:
        return args.cpu_devices
    return 1 if (args.shard is not None or args.member_range is not None) else usable_cores()


def start_distributed(where: str, shard) -> str:
    """Start ``jax.distributed`` for ``--distributed`` and return this process's part as
    ``"I/K"``: with ``"auto"`` the cluster's processes (SLURM, Open MPI) found by JAX, with
    ``HOST:PORT`` the coordinator and `shard` ``(I, K)``, this process's index and the count."""
    import jax

    try:
        if where == "auto":
            jax.distributed.initialize()
        else:
            jax.distributed.initialize(coordinator_address=where, num_processes=shard[1], process_id=shard[0])
    except (RuntimeError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise _Usage(f"--distributed {where}: JAX's distributed system did not start ({first})") from None
    return f"{jax.process_index()}/{jax.process_count()}"


def _check_args(args) -> None:
    """Everything that needs no JAX, before JAX starts (its device count is set here)."""
    try:
        check_cpu_devices(args.cpu_devices)
    except ValueError as e:
        raise _Usage(str(e)) from None
    for name in ("n", "chunk"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise _Usage(f"--{name} = {v}: allowed range is [1, inf)")
    if not 0 <= args.seed <= 2**32 - 1:
        raise _Usage(f"--seed = {args.seed}: allowed range is [0, {2**32 - 1}]")
    if args.max_chunks is not None and args.max_chunks < 0:
        raise _Usage(f"--max-chunks = {args.max_chunks}: allowed range is [0, inf)")
    _check_file(args.config, "--config")
    _check_file(args.gains, "--gains")
    if args.merge is not None and (args.shard is not None or args.member_range is not None or args.grid is not None):
        raise _Usage("--merge: joins finished parts; give it only with --out, --force, --no-figures or --figures, and --quiet")
    if args.distributed is not None:
        d = args.distributed
        if args.merge is not None or args.member_range is not None:
            raise _Usage(f"--distributed {d}: not with --merge or --range (each process computes its part of the chunks)")
        if d == "auto" and args.shard is not None:
            raise _Usage("--distributed auto: the part is the process's index in the job; give no --shard")
        host, sep, port = d.rpartition(":")
        if d != "auto" and not (sep and host and port.isdigit() and 0 < int(port) < 65536):
            raise _Usage(f"--distributed {d!r}: expected 'auto' or HOST:PORT (the coordinator, process 0's address)")
        if d != "auto" and args.shard is None:
            raise _Usage(f"--distributed {d}: give --shard I/K, this process's index I of the K processes")
    if args.figures and (args.merge is None or args.no_figures):
        raise _Usage("--figures: only with --merge (a merge follows its parts' --no-figures), and not with --no-figures")
    _parse_shard(args.shard)
    _parse_range(args.member_range)
    if args.shard is not None and args.member_range is not None:
        raise _Usage("--shard and --range: give one of them")


def _report_divergence(rows, stream) -> None:
    by_case = {}
    for r in rows:
        by_case.setdefault(r["case"], []).append(r)
    for case, rs in by_case.items():
        shown = []
        for r in rs[:10]:
            who = "nominal scenario" if r["index"] < 0 else f"scenario {r['index']}"
            if r["grid_point"] is not None:
                who += f" at grid point {r['grid_point']}"
            shown.append(f"{who} at t = {r['time']:.4g} s ({r['state']})")
        more = f"; {len(rs) - 10} more in per_scenario.csv" if len(rs) > 10 else ""
        print(f"uvms-sweep: case {case}: {len(rs)} member(s) diverged: " + "; ".join(shown) + more, file=stream)


def _print_summary(summary) -> None:
    print(f"\n{'case':>4} {'failed':>8} {'E_x [m] median [p5, p95]':>34} {'E_psi [rad] median [p5, p95]':>34}")
    for cs in summary["cases"].values():
        row = f"{cs['case']:>4} {cs['n_failed']:>3}/{cs['n']:<4}"
        for k in ("E_x", "E_psi"):
            s = cs["metrics"][k]
            row += "  " + ("-" * 32 if s["median"] is None else f"{s['median']:10.4g} [{s['p5']:9.4g}, {s['p95']:9.4g}]")
        print(row)


def main(argv=None) -> int:
    """Entry point of ``uvms-sweep``; returns the exit status (130 after Ctrl-C, with one
    line saying how many chunks were done)."""
    from uvms_jax.reliability import run_command

    return run_command("uvms-sweep", lambda intr: _main(argv), hard_exit=argv is None)


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    err = lambda msg: print(f"uvms-sweep: error: {msg}", file=sys.stderr)
    try:
        _check_args(args)
    except _Usage as e:
        err(e)
        return EXIT_USAGE
    if args.merge is None:
        force_cpu_devices(default_cpu_devices(args))
    if args.distributed is not None:
        try:
            args.shard = start_distributed(args.distributed, _parse_shard(args.shard))
        except _Usage as e:
            err(e)
            return EXIT_USAGE
        if not args.quiet:
            import jax

            print(
                f"uvms-sweep: jax.distributed process {args.shard.replace('/', ' of ')}, {len(jax.local_devices())} local device(s)",
                file=sys.stderr,
            )
    from uvms_jax import runtime

    runtime.enable_precision(args.precision)
    runtime.enable_compilation_cache(not args.no_cache)
    from uvms_jax.files import check_output_dir
    from uvms_jax.reliability import FolderBusy, FolderLock, exists, remove_if_empty

    from .grid import parse_grid_args
    from .run import Sweep, check_folder, member_range_chunks, merge_sweeps, run_sweep

    t0 = time.perf_counter()
    lock, existed, ok = None, exists(args.out), False
    try:
        check_output_dir(args.out, "--out")  # a bad or busy folder is named before the initial-pose solve
        part = None if args.shard is None else "shard-{}-of-{}".format(*_parse_shard(args.shard))
        if args.member_range is not None:
            part = "members-{}-{}".format(*_parse_range(args.member_range))
        lock = FolderLock(args.out, "uvms-sweep", part=part).acquire()
        if args.merge is not None:
            res = merge_sweeps(
                args.merge, args.out, force=args.force, figures=False if args.no_figures else (True if args.figures else None)
            )
        else:
            from uvms_jax.simulation import SimConfig

            window = None if args.window_start is None else (args.window_start, args.duration)
            cases = args.cases if args.cases is not None else ((4,) if args.preset else (1, 2, 3, 4))
            sweep = Sweep.from_args(
                args.n,
                cases=cases,
                seed=args.seed,
                chunk=args.chunk,
                duration=args.duration,
                dt=SimConfig.dt if args.dt is None else args.dt,
                distributions=args.config,
                gains=args.gains,
                grid=None if args.grid is None else parse_grid_args(args.grid),
                precision=args.precision,
                window=window,
                fast_compile=args.fast_compile,
                preset=args.preset,
                allocation=args.allocation,
            )
            part = _parse_shard(args.shard)
            if args.member_range is not None:
                part = member_range_chunks(sweep, *_parse_range(args.member_range))
            check_folder(sweep, args.out, force=args.force)  # before compiling: a folder it cannot use is refused
            d = sweep.describe()
            grid = "" if sweep.grid is None else f" x {sweep.n_grid} grid points"
            what = f"{sweep.n} scenarios" if sweep.sampled else "the nominal scenario"
            if not args.quiet:
                print(
                    f"uvms-sweep: {what}{grid} x cases {list(sweep.cases)}, {d['duration']:g} s at dt = {d['dt']:g} s, "
                    f"chunks of {sweep.chunk} on {d['devices']} device(s), seed {sweep.seed} -> {args.out}/",
                    file=sys.stderr,
                )
            res = run_sweep(
                sweep,
                args.out,
                force=args.force,
                stop_after=args.max_chunks,
                shard=part,
                figures=not args.no_figures,
                progress=not args.quiet,
            )
        ok = True
    except (ValueError, OSError, FolderBusy) as e:  # ResultWriteError is an OSError naming the result
        err(e)
        return EXIT_USAGE
    finally:
        if lock is not None:
            lock.release()
            if not ok:
                remove_if_empty(args.out, existed)
    wall = time.perf_counter() - t0
    if not res["complete"]:
        if res["missing"]:
            print(
                f"uvms-sweep: part {args.shard or args.member_range} done ({len(res['computed'])} chunk(s) computed, {wall:.1f} s); "
                f"{len(res['missing'])} chunk(s) of other parts are not in {args.out}/ yet: the outputs are written "
                "when the last part finishes there, or with --merge",
                file=sys.stderr,
            )
            return 0
        print(f"uvms-sweep: stopped after {len(res['computed'])} new chunk(s) ({wall:.1f} s); run again to resume", file=sys.stderr)
        return EXIT_STOPPED
    _print_summary(res["summary"])
    done = "merged" if args.merge is not None else f"{len(res['computed'])} chunk(s) computed, {len(res['reused'])} reused"
    print(f"\n{done}, {wall:.1f} s; wrote " + ", ".join(str(Path(f).name) for f in res["files"]) + f" into {args.out}/")
    if res["diverged"]:
        _report_divergence(res["diverged"], sys.stderr)
        return EXIT_DIVERGED
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
