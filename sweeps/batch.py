"""One compiled, batched (and optionally sharded) rollout that returns metrics only.

The record of a 50 s rollout is about a megabyte per scenario; the metrics of Eq. (54) are a
few dozen numbers. `batched_rollout` computes them inside the compiled function, so a chunk
of scenarios returns small arrays. Each argument is batched or shared (`in_axes`): by default
the scenarios are batched and the gains shared; a gain grid batches the gains. The batch
runs as `uvms_jax.dynamics.batch_mode` says: on a CPU the Jacobian form member by member,
each member's numbers then independent of the chunk size; the recursive form vectorised.
With a `jax.sharding.Mesh` the batch axis is split across its devices; every member is
simulated independently, so the numbers do not depend on the sharding.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from uvms_jax.actuators import actuator_metric_columns, actuator_metrics
from uvms_jax.dynamics import batch_mesh, batch_mode, place_on_mesh, resolve_method, sharded_over_batch
from uvms_jax.simulation import SimConfig, compiled_rollout, compute_metrics, metrics_window, paper_loop, validate_config

__all__ = [
    "SCENARIO_AXES",
    "Health",
    "batch_mesh",
    "batch_size",
    "batched_rollout",
    "chunk_batching",
    "compile_batched_rollout",
    "compiled_batched_rollout",
    "place_batch",
    "sweep_window",
]


class Health(NamedTuple):
    """Per-scenario divergence report (leading axis: scenarios).

    - `diverged`: bool; `fail_time`: s (-1 if none); `fail_index`: index into
      ``uvms_jax.simulation.state_names(...)`` of the first non-finite or out-of-range
      state component (-1 if none). A diverged member's state is frozen at its last good
      step, so its metrics are finite but meaningless.
    """

    diverged: Any
    fail_time: Any
    fail_index: Any


def sweep_window(duration: float, start: float | None = None) -> tuple:
    """The metrics window of a sweep of rollouts of `duration` s: the one rule of
    `uvms_jax.simulation.metrics_window` (Eq. 54's (10, 50] clipped to the record, or
    (duration / 5, duration] for rollouts of 10 s or less)."""
    return metrics_window(float(duration), start)


#: Default batch axes of (scenarios, gains, clik): scenarios batched, gains and CLIKA gains shared.
SCENARIO_AXES = (0, None, None)


def chunk_batching(method: str, batch: int, mesh: Mesh | None) -> str:
    """How a batch of `batch` members of `method` runs (`uvms_jax.dynamics.batch_mode`) on
    the platform of `mesh`'s devices (the default backend's without a mesh)."""
    return batch_mode(method, batch, None if mesh is None else mesh.devices.flat[0].platform)


def _check_axes(in_axes) -> tuple:
    in_axes = tuple(in_axes)
    if len(in_axes) != 3 or any(a not in (0, None) for a in in_axes):
        raise ValueError(f"in_axes = {in_axes!r}: expected three entries, each 0 (batched) or None (shared), for (scenarios, gains, clik)")
    if in_axes[2] is not None:
        raise ValueError("in_axes: the CLIKA gains are shared by the batch (give None for clik)")
    if in_axes == (None, None, None):
        raise ValueError("in_axes = (None, None, None): batch the scenarios, the gains or both")
    return in_axes


def compiled_batched_rollout(
    cfg: SimConfig,
    window: tuple | None = None,
    mesh: Mesh | None = None,
    compiler_options=None,
    in_axes=SCENARIO_AXES,
    batch: int = 1,
    loop=None,
):
    """The jitted ``f(scenarios, gains, clik, actuator_params) -> (Metrics, Health,
    actuator metrics)`` (one
    per arguments; `compiler_options` are passed to XLA, e.g.
    ``{"xla_backend_optimization_level": 0}``; `in_axes` as in `batched_rollout`, the
    actuator parameters are shared (None for the paper's ideal inputs); `batch`: the
    members per call, which resolves ``dynamics_method = "auto"``,
    `uvms_jax.dynamics.resolve_method`; `loop`: a `uvms_jax.simulation.ClosedLoop`,
    default ``paper_loop(cfg)``)."""
    validate_config(cfg)
    in_axes = _check_axes(in_axes)
    window = sweep_window(cfg.duration) if window is None else tuple(float(w) for w in window)
    opts = None if not compiler_options else tuple(sorted(dict(compiler_options).items()))
    loop = paper_loop(cfg) if loop is None else loop
    return _jitted(cfg, window, mesh, opts, in_axes, resolve_method(cfg.dynamics_method, batch), loop)


@functools.cache
def _jitted(cfg, window, mesh, opts, in_axes, method, loop):
    rollout = compiled_rollout(cfg, loop, method)

    def one(sc, gains, clik, actuator_params):
        res = rollout(sc, gains, clik, actuator_params)
        act = actuator_metric_columns(actuator_metrics(res.record.actuator, res.record.t))
        act = {k: v for k, (v, _) in act.items()}  # over the whole run; empty for ideal inputs
        return compute_metrics(res.record, window=window), Health(res.diverged, res.fail_time, res.fail_index), act

    return sharded_over_batch(one, (*in_axes, None), chunk_batching(method, 1, mesh), mesh, None if opts is None else dict(opts))


_COMPILED = {}


def compile_batched_rollout(
    cfg: SimConfig,
    args,
    *,
    in_axes=SCENARIO_AXES,
    mesh: Mesh | None = None,
    window=None,
    compiler_options=None,
    loop=None,
    actuator_params=None,
):
    """The compiled (ahead of time) program of `compiled_batched_rollout` for arguments like
    `args` (``(scenarios, gains, clik)``, placed with `place_batch`) and `actuator_params`,
    cached per shapes: call it as ``exe(*args, actuator_params)``. The sweep runner compiles
    through this, so the compile can be timed."""
    fn = compiled_batched_rollout(cfg, window, mesh, compiler_options, in_axes, batch_size(args, in_axes), loop)
    full = (*args, actuator_params)
    leaves, tree = jax.tree_util.tree_flatten(full)
    key = (fn, tree, tuple((np.shape(x), str(jnp.result_type(x))) for x in leaves))
    if key not in _COMPILED:
        _COMPILED[key] = fn.lower(*full).compile()
    return _COMPILED[key]


def batch_size(args, in_axes=SCENARIO_AXES) -> int:
    """The common leading length of the batched arguments (``ValueError`` if they differ)."""
    sizes = {}
    for name, a, ax in zip(("scenarios", "gains", "clik"), args, _check_axes(in_axes)):
        if ax is not None:
            shapes = {np.shape(x)[0] if np.ndim(x) else None for x in jax.tree_util.tree_leaves(a)}
            if len(shapes) != 1 or None in shapes:
                raise ValueError(
                    f"{name}: every leaf of a batched argument needs the same leading batch axis, got lengths {sorted(map(str, shapes))}"
                )
            sizes[name] = shapes.pop()
    if len(set(sizes.values())) > 1:
        raise ValueError(f"batched arguments of different lengths: {sizes}")
    return next(iter(sizes.values()))


def place_batch(args, in_axes=SCENARIO_AXES, mesh: Mesh | None = None):
    """Lay `(scenarios, gains, clik)` out as the compiled function expects them: batched
    arguments split along the mesh's ``"batch"`` axis, shared ones replicated."""
    return place_on_mesh(args, _check_axes(in_axes), mesh)


def batched_rollout(
    cfg: SimConfig,
    scenarios,
    gains,
    clik,
    *,
    in_axes=SCENARIO_AXES,
    mesh: Mesh | None = None,
    window=None,
    compiler_options=None,
    loop=None,
    actuator_params=None,
):
    """Simulate a batch of closed loops; return their metrics and health.

    **Arguments:**
    - `cfg`: `SimConfig` (static).
    - `scenarios`: a `Scenario`; `gains`: `Gains`; `clik`: `ClikGains`. An argument whose
      entry of `in_axes` is 0 has a leading batch axis (B,) on every leaf (scenarios from
      `sample_scenarios`, gains from `stack_gains` / `gain_grid`); one whose entry is None
      is shared by every member.
    - `in_axes`: batch axes of (scenarios, gains, clik), as ``jax.vmap``'s: ``(0, None,
      None)`` (default: scenarios batched, gains shared), ``(None, 0, None)`` (one scenario,
      a batch of gain sets) or ``(0, 0, None)`` (member k: scenario k with gain set k).
      The CLIKA gains are always shared.
    - `mesh`: optional one-axis `Mesh` named ``"batch"`` (`batch_mesh`); B must then be a
      multiple of its size. Results equal the unsharded ones with B / (mesh size) members.
    - `window`: metrics window (t0, t1], default `sweep_window(cfg.duration)`.
    - `compiler_options`: XLA options (e.g. `sweeps.FAST_COMPILE_OPTIONS`).
    - `loop`: the `uvms_jax.simulation.ClosedLoop` (default ``paper_loop(cfg)``);
      `actuator_params`: its actuator stage's parameters, shared by every member.

    **Returns:** ``(metrics, health, actuators)``: `Metrics` and `Health` with leading axis
    B, and the actuator metrics over the whole run (`uvms_jax.actuators.actuator_metric_columns`
    without units; empty for the paper's ideal inputs). A member that diverges is
    reported in `health` and does not affect the others.
    """
    args = (scenarios, gains, clik)
    b = batch_size(args, in_axes)
    if mesh is not None and b % mesh.size:
        raise ValueError(f"batch size {b}: must be a multiple of the mesh's {mesh.size} devices")
    fn = compiled_batched_rollout(cfg, window, mesh, compiler_options, in_axes, b, loop)
    return fn(*place_batch(args, in_axes, mesh), actuator_params)
