"""Time per call of the model functions: mass_matrix, bias_forces, forward_dynamics.

    python benchmarks/bench_model.py [--batch 1024] [--repeat 200]

jit-compiled, single state and vmapped over a batch of states, float64; compile times too.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def _time(fn, *args, repeat):
    import jax

    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(repeat):
            out = fn(*args)
        jax.block_until_ready(out)
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--repeat", type=int, default=200)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("bench_model.json"))
    args = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp

    import uvms_jax as uv

    uv.enable_precision("float64")
    p = uv.paper_params()
    rng = np.random.default_rng(0)
    z = jnp.asarray(rng.uniform(-1, 1, (args.batch, 10)))
    zd = jnp.asarray(rng.normal(size=(args.batch, 10)))
    tau = jnp.asarray(rng.normal(size=(args.batch, 10)))
    funcs = {
        "mass_matrix": (lambda z, zd, tau: uv.mass_matrix(p, z)),
        "bias_forces": (lambda z, zd, tau: uv.bias_forces(p, z, zd, current=True)),
        "forward_dynamics": (lambda z, zd, tau: uv.forward_dynamics(p, z, zd, tau)),
    }
    rows = {}
    print(f"{'function':>18} {'compile 1':>10} {'per call 1':>11} {'compile B':>10} {'per call B':>11} {'per state B':>12}")
    for name, f in funcs.items():
        single = jax.jit(f)
        batched = jax.jit(jax.vmap(f))
        t0 = time.perf_counter()
        single.lower(z[0], zd[0], tau[0]).compile()
        c1 = time.perf_counter() - t0
        t0 = time.perf_counter()
        batched.lower(z, zd, tau).compile()
        cb = time.perf_counter() - t0
        t1 = _time(single, z[0], zd[0], tau[0], repeat=args.repeat)
        tb = _time(batched, z, zd, tau, repeat=max(args.repeat // 20, 5))
        rows[name] = dict(
            compile_single_s=c1,
            single_us=t1 * 1e6,
            compile_batch_s=cb,
            batch_ms=tb * 1e3,
            per_state_us=tb / args.batch * 1e6,
            batch=args.batch,
        )
        print(f"{name:>18} {c1:>9.2f}s {t1 * 1e6:>9.1f}us {cb:>9.2f}s {tb * 1e3:>9.2f}ms {tb / args.batch * 1e6:>10.2f}us")
    args.out.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
