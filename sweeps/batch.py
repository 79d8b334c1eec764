"""One compiled, vmapped (and optionally sharded) rollout that returns metrics only.

The record of a 50 s rollout is about a megabyte per scenario; the metrics of Eq. (54) are a
few dozen numbers. `batched_rollout` computes them inside the compiled function, so a chunk
of scenarios returns small arrays. The gains and CLIKA gains are shared by the whole batch
(not batched). With a `jax.sharding.Mesh` the batch axis is split across its devices; every
member is simulated independently, so the numbers do not depend on the sharding.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from uvms_jax.simulation import Metrics, SimConfig, compute_metrics, validate_config
from uvms_jax.simulation.metrics import TABLE_WINDOW
from uvms_jax.simulation.rollout import _method, _rollout

__all__ = ["Health", "batched_rollout", "sweep_window", "batch_mesh", "compiled_batched_rollout"]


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
    """The metrics window (t0, duration]: Eq. (54)'s t0 = 10 s by default; for rollouts of
    10 s or less (short test sweeps) t0 = duration / 5, so the window is never empty."""
    t0 = TABLE_WINDOW[0] if start is None else float(start)
    if start is None and duration <= t0:
        t0 = duration / 5.0
    if not (0 <= t0 < duration):
        raise ValueError(f"window start = {t0!r}: allowed range is [0, duration = {duration!r})")
    return (float(t0), float(duration))


def batch_mesh(devices=None) -> Mesh | None:
    """A one-axis mesh named ``"batch"`` over `devices` (default ``jax.devices()``); None for
    a single device."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), ("batch",)) if len(devices) > 1 else None


_CACHE = {}


def compiled_batched_rollout(cfg: SimConfig, window: tuple | None = None, mesh: Mesh | None = None, compiler_options=None):
    """The jitted ``f(scenarios, gains, clik) -> (Metrics, Health)`` (cached per arguments;
    `compiler_options` are passed to XLA, e.g. ``{"xla_backend_optimization_level": 0}``)."""
    validate_config(cfg)
    window = sweep_window(cfg.duration) if window is None else tuple(float(w) for w in window)
    opts = dict(compiler_options) if compiler_options else None
    key = (cfg, window, mesh, None if opts is None else tuple(sorted(opts.items())))
    if key not in _CACHE:

        def one(sc, gains, clik):
            res = _rollout(cfg, sc, gains, clik, _method(cfg))
            return compute_metrics(res.record, window=window), Health(res.diverged, res.fail_time, res.fail_index)

        fn = jax.vmap(one, in_axes=(0, None, None))
        if mesh is None:
            _CACHE[key] = jax.jit(fn, compiler_options=opts)
        else:
            batch = NamedSharding(mesh, PartitionSpec("batch"))
            rep = NamedSharding(mesh, PartitionSpec())
            _CACHE[key] = jax.jit(fn, in_shardings=(batch, rep, rep), out_shardings=batch, compiler_options=opts)
    return _CACHE[key]


def batched_rollout(cfg: SimConfig, scenarios, gains, clik, *, mesh: Mesh | None = None, window=None, compiler_options=None):
    """Simulate a batch of scenarios with shared gains; return their metrics and health.

    **Arguments:**
    - `cfg`: `SimConfig` (static).
    - `scenarios`: a `Scenario` whose leaves all have a leading batch axis (B,)
      (e.g. from `sample_scenarios`).
    - `gains`: `Gains` and `clik`: `ClikGains`, unbatched, shared by every member.
    - `mesh`: optional one-axis `Mesh` named ``"batch"`` (`batch_mesh`); B must then be a
      multiple of its size. Results equal the unsharded ones.
    - `window`: metrics window (t0, t1], default `sweep_window(cfg.duration)`.
    - `compiler_options`: XLA options (e.g. `sweeps.FAST_COMPILE_OPTIONS`).

    **Returns:** ``(metrics, health)``: `Metrics` and `Health` with leading axis B. A
    member that diverges is reported in `health` and does not affect the others.
    """
    b = jax.tree_util.tree_leaves(scenarios)[0].shape[0]
    if mesh is not None and b % mesh.size:
        raise ValueError(f"batch size {b}: must be a multiple of the mesh's {mesh.size} devices")
    fn = compiled_batched_rollout(cfg, window, mesh, compiler_options)
    if mesh is not None:  # lay the inputs out as the compiled function expects them
        scenarios = jax.device_put(scenarios, NamedSharding(mesh, PartitionSpec("batch")))
        gains, clik = jax.device_put((gains, clik), NamedSharding(mesh, PartitionSpec()))
    return fn(scenarios, gains, clik)
