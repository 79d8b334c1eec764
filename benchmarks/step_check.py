"""Integration-step check for the Section 4 scenario: Table 5 at dt and at dt / 2.

    python benchmarks/step_check.py [--dt 0.0025] [--cases 1 2 3 4]

Prints every Table 5 entry at both steps and the relative change; the step is accepted
when every change is below 5 %. Writes benchmarks/step_check.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dt", type=float, default=0.0025)
    ap.add_argument("--cases", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("step_check.json"))
    args = ap.parse_args(argv)
    import uvms_jax as uv

    uv.enable_precision("float64")
    from uvms_jax.simulation.metrics import EE_NAMES

    sc, clik = uv.paper_scenario(), uv.paper_clik_gains()
    g = uv.paper_gains(sc.params.n_dof)
    out, worst = {}, 0.0
    for case in args.cases:
        E = {}
        for dt in (args.dt, args.dt / 2):
            t0 = time.perf_counter()
            res = uv.make_rollout(uv.SimConfig(case=case, dt=dt))(sc, g, clik)
            E[dt] = np.asarray(uv.compute_metrics(res.record).E_ee)
            print(f"case {case}, dt = {dt:g} s: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
        rel = np.abs(E[args.dt / 2] / E[args.dt] - 1.0)
        worst = max(worst, float(rel.max()))
        out[f"case{case}"] = {
            name: {"dt": float(a), "dt/2": float(b), "rel_change": float(r)}
            for name, a, b, r in zip(EE_NAMES, E[args.dt], E[args.dt / 2], rel)
        }
        print(f"case {case}: " + ", ".join(f"E_{n} {100 * r:.2f} %" for n, r in zip(EE_NAMES, rel)))
    ok = worst < 0.05
    print(
        f"largest change of a Table 5 entry when halving dt = {args.dt:g} s: {100 * worst:.2f} % -> "
        + ("accepted (< 5 %)" if ok else "NOT accepted (>= 5 %)")
    )
    args.out.write_text(json.dumps({"dt": args.dt, "largest_rel_change": worst, "cases": out}, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
