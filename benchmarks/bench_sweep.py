"""Throughput of the sweep's batched rollout against a Python loop of single rollouts.

    python benchmarks/bench_sweep.py                       # 5 s rollouts, batches 1 .. 1024
    python benchmarks/bench_sweep.py --duration 2 --sizes 1 16 64 --budget 300

Both sides do the same work per scenario: a case-4 rollout of the paper's scenario, perturbed
by `sweeps.sample_scenarios`, and its metrics (Eq. 54) inside the compiled function. The loop
calls one jitted unbatched function per scenario; the batch calls `sweeps.batched_rollout`
once per batch (vmapped, sharded over the devices when there are several: by default the
CPU cores are made into XLA devices, as ``uvms-sweep`` does, so a batch size is rounded up
to a multiple of their number). Compile time is
measured separately (ahead-of-time ``lower().compile()``) and left out of the rates. Batch sizes whose predicted run time (from the
last measured rate) would exceed the remaining ``--budget`` are skipped and reported so.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated time per rollout, s (default 5)")
    ap.add_argument("--dt", type=float, default=0.005, help="RK4 step, s (default 0.005)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 64, 256, 1024], help="batch sizes")
    ap.add_argument("--loop", type=int, default=8, help="scenarios in the Python-loop baseline (default 8)")
    ap.add_argument("--case", type=int, default=4)
    ap.add_argument("--budget", type=float, default=900.0, help="wall-time budget for the runs, s (default 900)")
    ap.add_argument("--fast-compile", action="store_true", help="XLA optimisation level 0 (shorter compile, slower run)")
    ap.add_argument("--precision", choices=("float64", "float32"), default="float64")
    ap.add_argument(
        "--cpu-devices",
        type=int,
        default=None,
        help="XLA host devices the batch is sharded over, as uvms-sweep does (default: the CPU cores; "
        "1: one device). The loop always runs on one device.",
    )
    args = ap.parse_args(argv)
    from uvms_jax.runtime import force_cpu_devices, usable_cores

    force_cpu_devices(usable_cores() if args.cpu_devices is None else args.cpu_devices)  # before JAX starts

    from uvms_jax import enable_precision

    enable_precision(args.precision)
    import jax

    import sweeps
    from uvms_jax.control import paper_gains
    from uvms_jax.kinematics import paper_clik_gains
    from uvms_jax.simulation import SimConfig, compiled_rollout, compute_metrics, paper_loop, paper_scenario

    t_start = time.perf_counter()
    cfg = SimConfig(case=args.case, duration=args.duration, dt=args.dt)
    window = sweeps.sweep_window(cfg.duration)
    opts = sweeps.FAST_COMPILE_OPTIONS if args.fast_compile else None
    base = paper_scenario()
    gains, clik = paper_gains(base.params.n_dof), paper_clik_gains()
    dist = sweeps.load_distributions()
    key = jax.random.key(0)
    mesh = sweeps.batch_mesh()
    n_dev = 1 if mesh is None else mesh.size
    steps = int(round(cfg.duration / cfg.dt))
    print(
        f"bench_sweep: case {cfg.case}, duration {cfg.duration:g} s, dt {cfg.dt:g} s ({steps} RK4 steps per rollout), "
        f"{args.precision}, {len(jax.devices())} {jax.devices()[0].platform} device(s), {os.cpu_count()} CPU cores, "
        f"{platform.processor() or platform.machine()}, fast_compile={args.fast_compile}"
    )

    # ---- baseline: Python loop over single jitted rollouts (metrics inside, as the batch does)
    rollout = compiled_rollout(cfg, paper_loop(cfg))
    single = jax.jit(lambda sc: compute_metrics(rollout(sc, gains, clik).record, window=window), compiler_options=opts)
    scs = sweeps.sample_scenarios(key, max(args.loop, 1), base, dist)
    one = lambda i: jax.tree_util.tree_map(lambda x: x[i], scs)
    t0 = time.perf_counter()
    single = single.lower(one(0)).compile()
    t_compile_single = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(args.loop):
        jax.block_until_ready(single(one(i)))
    t_loop = time.perf_counter() - t0
    rate_loop = args.loop / t_loop
    print(
        f"\nPython loop of {args.loop} single rollouts: compile {t_compile_single:.1f} s, "
        f"{t_loop / args.loop:.3f} s per rollout, {rate_loop:.2f} scenarios/s"
    )

    print(f"\n{'batch':>6} {'compile s':>10} {'run s':>9} {'scenarios/s':>12} {'x loop':>8}")
    rate = rate_loop
    rows = []
    for b in args.sizes:
        b_eff = -(-b // n_dev) * n_dev
        elapsed = time.perf_counter() - t_start
        predicted = 1.5 * b_eff / rate  # one timed call, with some margin
        if elapsed + predicted > args.budget:
            print(f"{b:>6} {'skipped':>10}  (predicted {predicted:.0f} s; {args.budget - elapsed:.0f} s of the budget left)")
            continue
        sc = sweeps.sample_scenarios(key, b_eff, base, dist)
        g, c = gains, clik
        t0 = time.perf_counter()
        compiled = sweeps.compile_batched_rollout(cfg, (sc, g, c), mesh=mesh, window=window, compiler_options=opts)
        t_compile = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(sc, g, c, None))
        t_run = time.perf_counter() - t0
        rate = b_eff / t_run
        rows.append((b_eff, rate))
        print(f"{b_eff:>6} {t_compile:>10.1f} {t_run:>9.2f} {rate:>12.2f} {rate / rate_loop:>8.2f}", flush=True)
    if rows:
        best = max(rows, key=lambda r: r[1])
        print(
            f"\nbest: batch {best[0]}, {best[1]:.2f} scenarios/s = {best[1] / rate_loop:.1f} x the loop; "
            f"a 50 s rollout costs about {cfg.duration and 50.0 / cfg.duration:.0f} x these times "
            f"(dt {cfg.dt:g} s); total wall time {time.perf_counter() - t_start:.0f} s"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
