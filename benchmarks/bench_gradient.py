"""Cost and memory of the full-horizon gradient of the tuning loss against the forward rollout.

    python -m benchmarks.bench_gradient                  # 50 s, dt 0.005, smooth, 1 scenario
    python -m benchmarks.bench_gradient --batch 8 --duration 15 --dt 0.01   # a training step
    python -m benchmarks.bench_gradient --no-checkpoint  # also compile the unchecked gradient

Both sides compute the same scalar, the `tuning.loss.batch_loss` of case 4 (RMS pose error,
effort and chattering over (10, T], raw units), for the default tuned gains of case 4:

- forward: ``jit(loss)``; gradient: ``jit(value_and_grad(loss))`` with respect to every
  tuned gain (reverse mode through ``lax.scan``; the rollout's ``checkpoint=True`` keeps
  one state per record interval, 0.05 s, and recomputes the interval's 10 RK4 steps);
- time: the best of a few calls after compilation (the ratio is the target: <= 5x);
- memory: XLA's ``memory_analysis()`` of each executable (temporary buffers: what the
  computation needs on top of its arguments and outputs) and the peak RSS of a separate
  process per side (``--isolate``, default on; it includes compilation's own peak).
With ``--no-checkpoint`` the gradient with ``SimConfig(checkpoint=False)`` is compiled as
well (not run) to show the memory the checkpointing saves.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from ._common import machine_info, max_rss_mib, time_call

__all__ = ["measure", "main"]


def _memory(compiled) -> dict:
    ma = compiled.memory_analysis()
    if ma is None:
        return {}
    out = {
        k: int(getattr(ma, k + "_in_bytes"))
        for k in ("temp_size", "argument_size", "output_size", "generated_code_size")
        if hasattr(ma, k + "_in_bytes")
    }
    out["peak_bytes"] = out.get("temp_size", 0) + out.get("argument_size", 0) + out.get("output_size", 0)
    return out


def _setup(args):
    import jax
    import jax.numpy as jnp

    from sweeps import load_distributions, sample_scenarios
    from tuning import LossConfig, Parameterisation, batch_loss, default_tuned, unit_reference
    from uvms_jax.control import paper_gains
    from uvms_jax.kinematics import paper_clik_gains
    from uvms_jax.simulation import SimConfig, paper_scenario

    base = paper_scenario(dtype=jnp.float64)
    if args.batch == 1:
        sc = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], base)
    else:
        sc = sample_scenarios(jax.random.PRNGKey(0), args.batch, base, load_distributions())
    n = base.params.n_dof
    param = Parameterisation(default_tuned(4), n)
    gains, clik = paper_gains(n, jnp.float64), paper_clik_gains(jnp.float64)
    theta = param.init(gains, clik)
    window = (min(10.0, args.duration / 5.0), args.duration)
    lc = LossConfig(window=window)
    ref = unit_reference(args.batch, n)

    def make(checkpoint):
        cfg = SimConfig(
            case=4,
            duration=args.duration,
            dt=args.dt,
            smooth=args.mode == "smooth",
            sat_mode="continuous" if args.mode == "smooth" else "paper",
            checkpoint=checkpoint,
        )
        return lambda th: batch_loss(th, gains, clik, sc, ref, cfg=cfg, param=param, lc=lc)[0]

    return make, theta, param


def measure(args, only=None) -> dict:
    """Compile and time the forward loss and its gradient; returns a dict of numbers."""
    import jax
    import numpy as np

    make, theta, param = _setup(args)
    out = {"duration_s": args.duration, "dt_s": args.dt, "batch": args.batch, "mode": args.mode, "parameters": param.size}
    fns = {"forward": jax.jit(make(True)), "gradient": jax.jit(jax.value_and_grad(make(True)))}
    for name, f in fns.items():
        if only is not None and name != only:
            continue
        t0 = time.perf_counter()
        lowered = f.lower(theta)
        t1 = time.perf_counter()
        compiled = lowered.compile()
        t2 = time.perf_counter()
        val = jax.block_until_ready(compiled(theta))
        tm = time_call(lambda c=compiled: jax.block_until_ready(c(theta)), min_time=0.0, min_reps=args.reps)
        out[name] = dict(trace_lower_s=t1 - t0, compile_s=t2 - t1, best_s=tm["best"], median_s=tm["median"], memory=_memory(compiled))
        if name == "gradient":
            leaves = jax.tree_util.tree_leaves(val[1])
            out["gradient"]["finite"] = bool(all(np.all(np.isfinite(np.asarray(x))) for x in leaves))
            out["gradient"]["norm"] = float(np.sqrt(sum(float(np.sum(np.asarray(x) ** 2)) for x in leaves)))
    if args.no_checkpoint and only in (None, "gradient"):
        t0 = time.perf_counter()
        compiled = jax.jit(jax.value_and_grad(make(False))).lower(theta).compile()
        out["gradient_no_checkpoint"] = dict(compile_s=time.perf_counter() - t0, memory=_memory(compiled))
    out["max_rss_mib"] = max_rss_mib()
    return out


def _child(args, only) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.bench_gradient", "--only", only, "--json", "-"]
    cmd += [
        "--duration",
        str(args.duration),
        "--dt",
        str(args.dt),
        "--batch",
        str(args.batch),
        "--mode",
        args.mode,
        "--reps",
        str(args.reps),
    ]
    if args.no_checkpoint and only == "gradient":
        cmd.append("--no-checkpoint")
    res = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return json.loads(res.stdout.strip().splitlines()[-1])


def _mib(b):
    return f"{b / 2**20:.1f} MiB"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_gradient", description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=50.0, help="horizon, s (the paper's 50)")
    ap.add_argument("--dt", type=float, default=0.005, help="RK4 step, s")
    ap.add_argument("--batch", type=int, default=1, help="scenarios (vmapped; >1 draws them from sweeps' distributions)")
    ap.add_argument("--mode", choices=("smooth", "paper"), default="smooth", help="smooth surrogates (training) or the paper's functions")
    ap.add_argument("--reps", type=int, default=2, help="timed calls per side after the warm-up call")
    ap.add_argument("--no-checkpoint", action="store_true", help="also compile the gradient without checkpointing (memory only)")
    ap.add_argument("--isolate", action=argparse.BooleanOptionalAction, default=True, help="one process per side (clean peak RSS)")
    ap.add_argument("--only", choices=("forward", "gradient"), default=None, help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None, help="write the numbers as JSON to this file ('-': stdout, last line)")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    if args.only is not None:
        res = measure(args, args.only)
    elif args.isolate:
        res = _child(args, "forward")
        g = _child(args, "gradient")
        res["forward_max_rss_mib"] = res.pop("max_rss_mib")
        res["gradient"] = g["gradient"]
        if "gradient_no_checkpoint" in g:
            res["gradient_no_checkpoint"] = g["gradient_no_checkpoint"]
        res["gradient_max_rss_mib"] = g["max_rss_mib"]
    else:
        res = measure(args)
    if args.only is None:
        res["machine"] = machine_info()
        f, g = res["forward"], res["gradient"]
        res["ratio"] = g["best_s"] / f["best_s"]
        print(
            f"full-horizon gradient vs forward: case 4, {args.duration:g} s at dt = {args.dt:g} s, {args.mode} functions, "
            f"batch {args.batch}, {res['parameters']} tuned gains (float64)"
        )
        print(f"  forward : {f['best_s']:.2f} s (trace+lower {f['trace_lower_s']:.1f} s, compile {f['compile_s']:.1f} s)")
        print(
            f"  gradient: {g['best_s']:.2f} s (trace+lower {g['trace_lower_s']:.1f} s, compile {g['compile_s']:.1f} s), finite: {g['finite']}"
        )
        print(f"  cost ratio gradient / forward: {res['ratio']:.2f}x (target <= 5x)")
        print(
            f"  XLA memory, forward : temp {_mib(f['memory'].get('temp_size', 0))}, peak (temp + args + outputs) {_mib(f['memory'].get('peak_bytes', 0))}"
        )
        print(
            f"  XLA memory, gradient: temp {_mib(g['memory'].get('temp_size', 0))}, peak (temp + args + outputs) {_mib(g['memory'].get('peak_bytes', 0))}"
        )
        if "gradient_no_checkpoint" in res:
            m = res["gradient_no_checkpoint"]["memory"]
            print(f"  XLA memory, gradient without checkpointing: temp {_mib(m.get('temp_size', 0))}")
        if "forward_max_rss_mib" in res:
            print(
                f"  peak RSS (own process, compilation included): forward {res['forward_max_rss_mib']:.0f} MiB, gradient {res['gradient_max_rss_mib']:.0f} MiB"
            )
        print(f"  load average at the end: {[round(x, 2) for x in os.getloadavg()]}")
    if args.json == "-":
        print(json.dumps(res))
    elif args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
