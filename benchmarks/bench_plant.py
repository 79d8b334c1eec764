"""Plant-only throughput: uvms_jax forward dynamics + RK4 against ``mujoco.rollout``.

Both integrate the open-loop plant at the paper's step (0.005 s, RK4) from per-member
initial states (the paper's zeta(0) plus N(0, 0.05^2) on every coordinate, seeded) under a
constant generalised force tau_zeta = G_zeta(zeta_i(0)) (the nominal gravity-buoyancy load
at the start, so the arm roughly holds its pose and nothing diverges). uvms_jax integrates
the true plant of Eq. (17) (current, 10 % uncertainty, Morison hydrodynamics); MuJoCo the
model of `benchmarks.mujoco_model` (ellipsoid fluid model). Throughput is
``batch * steps / wall`` in simulated steps per second, the best of several calls.

uvms_jax: ``jit(vmap(scan(rk4)))`` with the parameters as a (non-batched) argument, so
nothing is constant-folded that a parameter sweep could not batch. Only the final state is
returned; MuJoCo writes every step's state into a preallocated array (its API), a cost
under 1 % of a step here.
"""

from __future__ import annotations

import time

import numpy as np

from ._common import cast_floats, precision, time_call

__all__ = ["make_jax_plant", "paper_zeta0", "initial_states", "run_jax", "run_mujoco"]

DT = 0.005


def _rk4_scan(f, t, y, h):
    """Classical RK4 with its four stages as a `lax.scan` (the closed-loop rollout's form):
    the vector field is traced once, which keeps compilation short."""
    import jax
    import jax.numpy as jnp

    dtype = jax.tree_util.tree_leaves(y)[0].dtype
    a_st = jnp.asarray([0.0, 0.5, 0.5, 1.0], dtype)
    b_st = jnp.asarray([1.0, 2.0, 2.0, 1.0], dtype) / 6.0
    tm = jax.tree_util.tree_map

    def stage(c, ab):
        k_prev, acc = c
        a, b = ab
        k = f(t + a * h, tm(lambda yi, ki: yi + (a * h) * ki, y, k_prev))
        return (k, tm(lambda s, ki: s + b * ki, acc, k)), None

    zeros = tm(jnp.zeros_like, y)
    (_, acc), _ = jax.lax.scan(stage, (zeros, zeros), (a_st, b_st))
    return tm(lambda yi, s: yi + h * s, y, acc)


def make_jax_plant(n_steps: int, dt: float = DT, *, unrolled: bool = False, method: str = "jacobian"):
    """``f(params, zeta0, zeta_dot0, tau) -> (zeta, zeta_dot)`` after `n_steps` RK4 steps,
    jit-compiled and vmapped over the leading axis of the three arrays (params shared).

    **Arguments:**
    - `n_steps`: steps per call; `dt`: step, s.
    - `unrolled`: use `uvms_jax.integrators.rk4_step` (four traced stages) instead of the
      stage scan.
    - `method`: `forward_dynamics`'s evaluation, "jacobian" or "recursive".
    """
    import jax
    import jax.numpy as jnp

    from uvms_jax import forward_dynamics, with_evaluation
    from uvms_jax.integrators import rk4_step

    step_fn = rk4_step if unrolled else _rk4_scan

    def one(params, zeta0, zeta_dot0, tau):
        h = jnp.asarray(dt, zeta0.dtype)
        params = with_evaluation(params, method)

        def f(t, y):
            return (y[1], forward_dynamics(params, y[0], y[1], tau, true_plant=True))

        def body(y, i):
            return step_fn(f, i.astype(zeta0.dtype) * h, y, h), None

        y, _ = jax.lax.scan(body, (zeta0, zeta_dot0), jnp.arange(n_steps))
        return y

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))


def paper_zeta0(params) -> np.ndarray:
    """The paper's zeta(0) (NOTES.md: inverse kinematics of the initial pose), float64."""
    import uvms_jax as U

    with precision("float64"):
        return np.asarray(U.paper_scenario(cast_floats(params, np.float64)).zeta0)


def initial_states(params, zeta_ref, batch: int, seed: int = 0):
    """Per-member zeta(0) (`zeta_ref` plus N(0, 0.05^2), member 0 exactly `zeta_ref`), zero
    velocity, and the constant input tau = G_zeta(zeta_ref) (nominal restoring forces,
    evaluated with the NumPy model of `benchmarks.numpy_baseline`, which matches uvms_jax to
    rounding, so no JAX compilation is spent on it).

    **Returns:** float64 NumPy arrays ``(zeta0, zeta_dot0, tau)``, each (batch, N).
    """
    from .numpy_baseline import NumpyUVMS

    zeta_ref = np.asarray(zeta_ref, np.float64)
    rng = np.random.default_rng(seed)
    zeta0 = zeta_ref[None] + 0.05 * rng.standard_normal((batch, zeta_ref.shape[0]))
    zeta0[0] = zeta_ref
    _, G = NumpyUVMS(params).dynamics(zeta_ref, np.zeros_like(zeta_ref), true_plant=False)
    return zeta0, np.zeros_like(zeta0), np.broadcast_to(G, zeta0.shape).copy()


def run_jax(
    params,
    zeta_ref,
    batch: int,
    dtype: str,
    n_steps: int,
    *,
    min_time: float,
    unrolled: bool = False,
    method: str = "jacobian",
    shard: bool | None = None,
) -> dict:
    """Compile and time the uvms_jax plant for one batch size and dtype. `shard` (default:
    for ``method="recursive"``, which calls no LAPACK routine) splits the batch over all
    JAX devices, the parameters replicated (see `bench_closed_loop.run_throughput`)."""
    import jax
    import jax.numpy as jnp

    from uvms_jax.dynamics import calls_lapack

    from ._common import batch_sharding

    shard = not calls_lapack(method) if shard is None else shard
    zeta0, zd0, tau = initial_states(params, zeta_ref, batch)
    with precision(dtype) as dt:
        p = cast_floats(params, dt)
        args = tuple(jnp.asarray(x, dt) for x in (zeta0, zd0, tau))
        shd = batch_sharding(batch) if shard else None
        if shd is not None:
            p, args = jax.device_put(p, shd[1]), jax.device_put(args, shd[0])
        fn = make_jax_plant(n_steps, unrolled=unrolled, method=method)
        t0 = time.perf_counter()
        compiled = fn.lower(p, *args).compile()
        compile_s = time.perf_counter() - t0
        out = compiled(p, *args)
        finite = bool(np.all(np.isfinite(np.asarray(out[0]))))
        tm = time_call(lambda: jax.block_until_ready(compiled(p, *args)), min_time=min_time, warmup=False)
    return {
        "engine": "uvms_jax",
        "method": method,
        "dtype": dtype,
        "batch": batch,
        "devices": 1 if shd is None else shd[0].mesh.size,
        "steps_per_call": n_steps,
        "compile_s": compile_s,
        "wall_best_s": tm["best"],
        "wall_median_s": tm["median"],
        "reps": tm["reps"],
        "steps_per_s": batch * n_steps / tm["best"],
        "finite": finite,
    }


def run_mujoco(params, zeta_ref, batch: int, nthread: int, n_steps: int, *, min_time: float) -> dict:
    """Time ``mujoco.rollout`` of the equivalent model for one batch size and thread count."""
    import mujoco
    from mujoco import rollout

    from .mujoco_model import build_model, qpos_index

    model = build_model(params)
    zeta0, zd0, tau = initial_states(params, zeta_ref, batch)
    idx = qpos_index(params)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d = mujoco.MjData(model)
    state0 = np.zeros((batch, mujoco.mj_stateSize(model, spec)))
    for i in range(batch):
        mujoco.mj_resetData(model, d)
        d.qpos[idx] = zeta0[i]
        d.qvel[idx] = zd0[i]
        mujoco.mj_getState(model, d, state0[i], spec)
    ctrl = np.zeros((batch, 1, model.nu))
    ctrl[:, 0, idx] = tau  # motor j drives qpos j, gear 1
    datas = [mujoco.MjData(model) for _ in range(max(nthread, 1))]
    out = np.empty((batch, n_steps, state0.shape[1]))
    with rollout.Rollout(nthread=nthread) as pool:

        def call():
            pool.rollout(model, datas, state0, ctrl, nstep=n_steps, state=out)

        tm = time_call(call, min_time=min_time)
    return {
        "engine": "mujoco.rollout",
        "dtype": "float64",
        "batch": batch,
        "nthread": nthread,
        "steps_per_call": n_steps,
        "wall_best_s": tm["best"],
        "wall_median_s": tm["median"],
        "reps": tm["reps"],
        "steps_per_s": batch * n_steps / tm["best"],
        "finite": bool(np.all(np.isfinite(out))),
    }
