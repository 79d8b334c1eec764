"""Closed-loop throughput and single-rollout latency of uvms_jax, and the NumPy baseline.

Every configuration sets ``dt = DT = 0.005`` s, the paper's step, explicitly.

- Throughput: the uvms_jax rollout (CLIKA + ESO + case-4 control + plant, RK4 at 0.005 s,
  divergence guard and the record every 0.05 s included), ``make_rollout(cfg, batch=True)``
  over a batch of paper scenarios whose zeta(0) = zeta_r(0) are perturbed by N(0, 0.01^2)
  (seeded). Throughput is ``batch * steps / wall`` where the rollout of ``duration`` s takes
  ``n_records * steps_per_record`` RK4 steps (the last record interval is integrated too).
- NumPy: `benchmarks.numpy_baseline.NumpyClosedLoop` stepping the unperturbed paper
  scenario.
- Latency: one 50 s case-4 rollout (``SimConfig(dt=0.005)``): lowering and compile time, the best
  of several calls after compilation, XLA's memory analysis of the executable.
- Gradient: ``jax.grad`` of the mean squared end-effector position error of the record
  with respect to every gain, ``SimConfig(dt=0.005, smooth=True)`` (checkpointed record intervals),
  against the forward rollout of the same configuration.
"""

from __future__ import annotations

import time

import numpy as np

from ._common import cast_floats, max_rss_mib, precision, time_call

__all__ = ["DT", "batched_scenario", "run_throughput", "run_numpy", "run_latency", "run_gradient"]

#: The paper's solver step used by every benchmark, s (set explicitly: `SimConfig`'s default
#: may differ).
DT = 0.005


def batched_scenario(base, batch: int, seed: int = 0, scale: float = 0.01):
    """`batch` copies of a scenario (leading axis on every leaf), zeta(0) = zeta_r(0) perturbed."""
    import jax
    import jax.numpy as jnp

    sc = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), base)
    rng = np.random.default_rng(seed)
    dz = scale * rng.standard_normal((batch, base.params.n_dof))
    dz[0] = 0.0
    z0 = jnp.asarray(np.asarray(base.zeta0)[None] + dz, jnp.asarray(base.zeta0).dtype)
    return sc.replace(zeta0=z0, zeta_r0=z0)


def _broadcast(tree, batch):
    import jax
    import jax.numpy as jnp

    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), tree)


_BASE = {}


def _setup(dtype):
    """Paper scenario, gains and CLIKA gains cast to `dtype` (built once, in float64: the
    inverse kinematics of zeta(0) needs float64)."""
    import uvms_jax as U

    if "base" not in _BASE:
        with precision("float64"):
            _BASE["base"] = (U.paper_scenario(), U.paper_gains(10), U.paper_clik_gains())
    return tuple(cast_floats(x, dtype) for x in _BASE["base"])


def _steps(cfg) -> int:
    return cfg.n_records * cfg.steps_per_record


def run_throughput(
    batch: int, dtype: str, duration: float, *, min_time: float, method: str = "jacobian", shard: bool | None = None
) -> dict:
    """Compile and time the batched closed-loop rollout of `duration` s (`method`: the
    dynamics evaluation, ``SimConfig.dynamics_method``).

    `shard` (default: for ``method="recursive"``) splits the batch over all JAX devices
    (on a CPU: ``--xla_force_host_platform_device_count``, one thread each). The Jacobian
    form stays on one device: on a CPU `make_rollout(batch=True)` maps it member by member
    (`uvms_jax.dynamics.batch_mode`), a loop that splitting the batch axis does not divide
    (`uvms-sweep` shards such batches with ``shard_map``); vectorised, its batched LAPACK
    calls were seen to hang on a CPU split into devices (jaxlib 0.10.2, batch >= 128)."""
    import jax

    import uvms_jax as U
    from uvms_jax.dynamics import batch_mode, calls_lapack

    from ._common import batch_sharding

    shard = not calls_lapack(method) if shard is None else shard
    with precision(dtype) as dt:
        base, gains, clik = _setup(dt)
        cfg = U.SimConfig(case=4, duration=duration, dt=DT, dynamics_method=method)
        sc, g, c = batched_scenario(base, batch), _broadcast(gains, batch), _broadcast(clik, batch)
        shd = batch_sharding(batch) if shard else None
        if shd is not None:
            sc, g, c = jax.device_put((sc, g, c), shd[0])
        fn = U.make_rollout(cfg, batch=True)
        t0 = time.perf_counter()
        compiled = fn.lower(sc, g, c).compile()
        compile_s = time.perf_counter() - t0
        res = compiled(sc, g, c)
        n_div = int(np.sum(np.asarray(res.diverged)))
        tm = time_call(lambda: jax.block_until_ready(compiled(sc, g, c)), min_time=min_time, min_reps=2, warmup=False)
    steps = _steps(cfg)
    return {
        "engine": "uvms_jax closed loop",
        "method": method,
        "batching": batch_mode(method, batch),
        "dtype": dtype,
        "batch": batch,
        "devices": 1 if shd is None else shd[0].mesh.size,
        "duration_s": duration,
        "steps_per_rollout": steps,
        "compile_s": compile_s,
        "wall_best_s": tm["best"],
        "wall_median_s": tm["median"],
        "reps": tm["reps"],
        "steps_per_s": batch * steps / tm["best"],
        "diverged": n_div,
    }


def run_numpy(n_steps: int, *, repeats: int = 3) -> dict:
    """Steps per second of the NumPy closed loop on the paper scenario (best of `repeats`)."""
    from .numpy_baseline import NumpyClosedLoop

    with precision("float64") as dt:
        loop = NumpyClosedLoop(*_setup(dt))
    loop.steps_per_second(2, DT)  # warm up
    rates = [loop.steps_per_second(n_steps, DT) for _ in range(repeats)]
    return {
        "engine": "NumPy baseline closed loop",
        "dtype": "float64",
        "batch": 1,
        "steps_per_call": n_steps,
        "steps_per_s": max(rates),
        "steps_per_s_median": float(np.median(rates)),
        "reps": repeats,
    }


def _memory(compiled) -> dict:
    try:
        ma = compiled.memory_analysis()
    except Exception:  # backend without memory analysis
        return {}
    keys = ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes", "generated_code_size_in_bytes", "peak_memory_in_bytes")
    return {k.replace("_in_bytes", "_mib"): getattr(ma, k, 0) / 2**20 for k in keys if hasattr(ma, k)}


def run_latency(dtype: str, duration: float = 50.0, *, min_reps: int = 3, step: float | None = DT) -> dict:
    """Lowering, compile and run time of one unbatched case-4 rollout; XLA memory analysis.
    `step`: the RK4 step, s (None: `SimConfig`'s default)."""
    import jax

    import uvms_jax as U

    with precision(dtype) as dt:
        sc, gains, clik = _setup(dt)
        cfg = U.SimConfig(case=4, duration=duration) if step is None else U.SimConfig(case=4, duration=duration, dt=step)
        fn = U.make_rollout(cfg)
        t0 = time.perf_counter()
        lowered = fn.lower(sc, gains, clik)
        t1 = time.perf_counter()
        compiled = lowered.compile()
        t2 = time.perf_counter()
        res = jax.block_until_ready(compiled(sc, gains, clik))
        tm = time_call(lambda: jax.block_until_ready(compiled(sc, gains, clik)), min_time=0.0, min_reps=min_reps, warmup=False)
    return {
        "dtype": dtype,
        "duration_s": duration,
        "dt_s": cfg.dt,
        "steps": _steps(cfg),
        "lower_s": t1 - t0,
        "compile_s": t2 - t1,
        "run_best_s": tm["best"],
        "run_median_s": tm["median"],
        "reps": tm["reps"],
        "steps_per_s": _steps(cfg) / tm["best"],
        "diverged": bool(res.diverged),
        "memory": _memory(compiled),
        "max_rss_mib": max_rss_mib(),
    }


def run_gradient(duration: float, *, min_reps: int = 2) -> dict:
    """Cost of ``jax.grad`` (w.r.t. all gains) against the forward rollout, float64, smooth."""
    import jax
    import jax.numpy as jnp

    import uvms_jax as U

    with precision("float64") as dt:
        sc, gains, clik = _setup(dt)
        cfg = U.SimConfig(case=4, duration=duration, dt=DT, smooth=True)
        roll = U.make_rollout(cfg)

        def loss(g):
            rec = roll(sc, g, clik).record
            return jnp.mean(rec.e_E[:, :3] ** 2)

        fwd = jax.jit(loss)
        grad = jax.jit(jax.grad(loss))
        out = {"duration_s": duration, "steps": _steps(cfg)}
        for name, f in (("forward", fwd), ("grad", grad)):
            t0 = time.perf_counter()
            compiled = f.lower(gains).compile()
            out[f"{name}_compile_s"] = time.perf_counter() - t0
            val = jax.block_until_ready(compiled(gains))
            tm = time_call(lambda c=compiled: jax.block_until_ready(c(gains)), min_time=0.0, min_reps=min_reps, warmup=False)
            out[f"{name}_best_s"] = tm["best"]
            out[f"{name}_memory"] = _memory(compiled)
            if name == "grad":
                leaves = jax.tree_util.tree_leaves(val)
                out["grad_finite"] = bool(all(np.all(np.isfinite(np.asarray(x))) for x in leaves))
        out["ratio"] = out["grad_best_s"] / out["forward_best_s"]
        out["max_rss_mib"] = max_rss_mib()
    return out
