"""What a user gets with the default settings: batching against a Python loop, one 50 s
rollout at the default step, and the ``uvms-sim`` command from a cold and a warm cache.

- Batching: case 4 at the default `SimConfig` (``dt`` 2.5 ms, ``dynamics_method="auto"``),
  `simulate_batch` over a batch of paper scenarios with perturbed zeta(0) = zeta_r(0)
  (`bench_closed_loop.batched_scenario`) against a Python loop calling `simulate` on each
  member (compiled once, before the timing). The ratio is the batched call's per-member
  throughput over the loop's: ``t_loop / t_batch``. Both compile times are reported. With
  several devices `simulate_batch` splits the batch over them; the same batch on one device
  (``devices=jax.devices()[:1]``) is timed too, as the baseline of the split. Where
  the batch runs member by member (`uvms_jax.dynamics.batch_mode` "map": the Jacobian form
  on a CPU), the same batch vectorised (``mode="vmap"``) is timed too, as its baseline.
- Latency: one 50 s case-4 rollout at the default step (`SimConfig()`), after compiling, in a
  fresh Python process (`run_default_latency`) and in the calling one.
- Command: ``uvms-sim --out DIR`` (no other argument: the four cases, tables and figures) as
  a subprocess, first with an empty compilation cache folder, then again with the cache it
  filled; and the warm run once more with ``--cpu-devices 1`` (the cases one after another
  on one device), the same-run baseline of the overlap.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ._common import precision, time_call

__all__ = ["run_batching", "run_default_latency", "run_command"]

ROOT = Path(__file__).resolve().parents[1]


def run_batching(batch: int, duration: float = 2.0, *, min_time: float = 0.5) -> dict:
    """Per-member throughput of `simulate_batch` over `batch` members against a Python loop
    of `simulate` over the same members (default settings, case 4, float64)."""
    import jax

    import uvms_jax as U
    from uvms_jax.dynamics import batch_mode, resolve_method
    from uvms_jax.simulation import compiled_rollout, paper_loop

    from .bench_closed_loop import _steps, batched_scenario

    with precision("float64"):
        base, gains, clik = U.paper_scenario(), U.paper_gains(10), U.paper_clik_gains()
        cfg = U.SimConfig(case=4, duration=duration)
        sc = batched_scenario(base, batch)
        members = [jax.tree_util.tree_map(lambda x, i=i: x[i], sc) for i in range(batch)]
        t0 = time.perf_counter()
        jax.block_until_ready(U.simulate(cfg, members[0], gains, clik))
        single_compile_s = time.perf_counter() - t0

        def loop():
            return [jax.block_until_ready(U.simulate(cfg, m, gains, clik)) for m in members]

        t_loop = time_call(loop, min_time=min_time, min_reps=1, warmup=False)
        t0 = time.perf_counter()
        res = jax.block_until_ready(U.simulate_batch(cfg, sc, gains, clik))
        batch_first_s = time.perf_counter() - t0
        t_batch = time_call(
            lambda: jax.block_until_ready(U.simulate_batch(cfg, sc, gains, clik)), min_time=min_time, min_reps=2, warmup=False
        )
        singles = loop()
        err = max(float(np.max(np.abs(np.asarray(res.record.zeta[i]) - np.asarray(singles[i].record.zeta)))) for i in range(batch))
        one_dev = None
        if len(jax.devices()) > 1:  # the same batch on one device: the baseline of the split over the devices
            one = jax.devices()[:1]
            jax.block_until_ready(U.simulate_batch(cfg, sc, gains, clik, devices=one))
            one_dev = time_call(
                lambda: jax.block_until_ready(U.simulate_batch(cfg, sc, gains, clik, devices=one)),
                min_time=min_time,
                min_reps=2,
                warmup=False,
            )
        method = resolve_method(cfg.dynamics_method, batch)
        mode = batch_mode(method, batch)
        vec = None
        if mode == "map":  # the same run's vectorised form of the same batch: the baseline of the mapped one
            f = compiled_rollout(dataclasses.replace(cfg, dynamics_method=method), paper_loop(cfg), (0, None, None, None), mode="vmap")
            t0 = time.perf_counter()
            jax.block_until_ready(f(sc, gains, clik, None))
            vec_first_s = time.perf_counter() - t0
            vec = time_call(lambda: jax.block_until_ready(f(sc, gains, clik, None)), min_time=min_time, min_reps=2, warmup=False)
    steps = _steps(cfg)
    return {
        "batch": batch,
        "duration_s": duration,
        "dt_s": cfg.dt,
        "method": method,
        "batching": mode,
        "vmap_best_s": None if vec is None else vec["best"],
        "vmap_compile_s": None if vec is None else vec_first_s - vec["best"],
        "map_over_vmap": None if vec is None else vec["best"] / t_batch["best"],
        "devices": len(jax.devices()),
        "one_device_best_s": None if one_dev is None else one_dev["best"],
        "devices_over_one": None if one_dev is None else one_dev["best"] / t_batch["best"],
        "single_compile_s": single_compile_s,
        "batch_compile_s": batch_first_s - t_batch["best"],
        "loop_best_s": t_loop["best"],
        "batch_best_s": t_batch["best"],
        "loop_steps_per_s": batch * steps / t_loop["best"],
        "batch_steps_per_s": batch * steps / t_batch["best"],
        "ratio": t_loop["best"] / t_batch["best"],
        "max_abs_zeta_difference": err,
        "diverged": int(np.sum(np.asarray(res.diverged))),
    }


def run_default_latency(duration: float = 50.0, *, min_reps: int = 3, fresh: bool = True) -> dict:
    """One case-4 rollout of `duration` s at the default step (`bench_closed_loop.run_latency`).

    `fresh`: in a new Python process (no compilation cache), as a user's script meets its
    first rollout; else in this process. After the earlier sections of `benchmarks.run`
    the same lowering and compile take longer in the long-lived process (9.1-11.8 s against
    5.5 s fresh for the 50 s rollout), so both are reported.
    """
    if not fresh:
        from .bench_closed_loop import run_latency

        return run_latency("float64", duration, min_reps=min_reps, step=None)
    env = dict(os.environ, UVMS_JAX_NO_CACHE="1")
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.bench_defaults", "--latency", repr(float(duration)), "--min-reps", str(int(min_reps))],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    if proc.returncode:
        tail = "\n".join(proc.stderr.strip().splitlines()[-20:])
        raise RuntimeError(f"the fresh-process rollout exited with status {proc.returncode}:\n{tail}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _uvms_sim(out: Path, cache: Path, *extra) -> float:
    env = dict(os.environ, UVMS_JAX_CACHE_DIR=str(cache))
    env.pop("XLA_FLAGS", None)  # the command as a user starts it
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "uvms_jax.cli.sim", "--out", str(out), *extra],
        cwd=ROOT,
        env=env,
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return time.perf_counter() - t0


def run_command() -> dict:
    """Wall time of ``uvms-sim`` with no options: cold cache, warm cache, and warm on one
    device (the same-run baseline)."""
    tmp = Path(tempfile.mkdtemp(prefix="uvms_bench_cli_"))
    try:
        cache = tmp / "cache"
        cold = _uvms_sim(tmp / "cold", cache)
        warm = _uvms_sim(tmp / "warm", cache)
        one_device = _uvms_sim(tmp / "one", cache, "--cpu-devices", "1")
        one_device_warm = _uvms_sim(tmp / "one2", cache, "--cpu-devices", "1")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"cold_s": cold, "warm_s": warm, "one_device_first_s": one_device, "one_device_warm_s": one_device_warm}


if __name__ == "__main__":  # the fresh process of `run_default_latency`
    import argparse

    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_defaults",
        description="One case-4 rollout at the default step, timed in this process (JSON on stdout).",
    )
    ap.add_argument("--latency", type=float, required=True, help="simulated duration, s")
    ap.add_argument("--min-reps", type=int, default=3, help="timed runs after the first (default 3)")
    a = ap.parse_args()
    if not (a.latency > 0 and a.min_reps >= 1):
        ap.error(f"--latency = {a.latency}, --min-reps = {a.min_reps}: allowed ranges are (0, inf) s and [1, inf)")
    print(json.dumps(run_default_latency(a.latency, min_reps=a.min_reps, fresh=False)))
