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

import dataclasses
from typing import Any, NamedTuple

import jax
from jax.sharding import Mesh

from uvms_jax.actuators import actuator_metric_columns, actuator_metrics
from uvms_jax.dynamics import batch_mesh, batch_mode, place_on_mesh
from uvms_jax.simulation import (
    Loop,
    LoopParams,
    SimConfig,
    batch_size,
    compile_simulate,
    compute_metrics,
    metrics_window,
    simulate,
    validate_config,
)

__all__ = [
    "SCENARIO_AXES",
    "Health",
    "batch_mesh",
    "batched_rollout",
    "chunk_batching",
    "SweepMetrics",
    "compile_batched_rollout",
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


def chunk_batching(evaluation: str, batch: int, mesh: Mesh | None) -> str:
    """How a batch of `batch` members of the evaluation `evaluation` runs (`uvms_jax.dynamics.batch_mode`) on
    the platform of `mesh`'s devices (the default backend's without a mesh)."""
    return batch_mode(evaluation, batch, None if mesh is None else mesh.devices.flat[0].platform)


def _check_axes(in_axes) -> tuple:
    in_axes = tuple(in_axes)
    if len(in_axes) != 3 or any(a not in (0, None) for a in in_axes):
        raise ValueError(f"in_axes = {in_axes!r}: expected three entries, each 0 (batched) or None (shared), for (scenarios, gains, clik)")
    if in_axes[2] is not None:
        raise ValueError("in_axes: the CLIKA gains are shared by the batch (give None for clik)")
    if in_axes == (None, None, None):
        raise ValueError("in_axes = (None, None, None): batch the scenarios, the gains or both")
    return in_axes


@dataclasses.dataclass(frozen=True)
class SweepMetrics:
    """The reduction of one sweep member (`uvms_jax.simulation.simulate`'s ``reduce``): its
    `Metrics` over `window`, its `Health` and its actuator metrics over the whole run."""

    window: tuple

    def __call__(self, res, params):
        act = actuator_metric_columns(actuator_metrics(res.record.actuator, res.record.t))
        act = {k: v for k, (v, _) in act.items()}  # over the whole run; empty for ideal inputs
        return compute_metrics(res.record, window=self.window), Health(res.diverged, res.fail_time, res.fail_index), act


def _simulation(cfg: SimConfig, window, in_axes, loop):
    window = sweep_window(cfg.duration) if window is None else tuple(float(w) for w in window)
    return Loop.from_config(validate_config(cfg), loop), LoopParams(*_check_axes(in_axes), None), SweepMetrics(window)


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
    """The compiled (ahead of time) sweep program for arguments like `args` (``(scenarios,
    gains, clik)``) and `actuator_params` (`uvms_jax.simulation.compile_simulate` with
    `SweepMetrics`): call it as ``exe(*args, actuator_params)`` for any chunk of the same
    shapes. The sweep runner compiles through this, so the compile can be timed."""
    sim, axes, reduce = _simulation(cfg, window, in_axes, loop)
    devices = jax.local_devices()[:1] if mesh is None else list(mesh.devices.flat)  # no mesh: one device
    run = compile_simulate(
        sim, LoopParams(*args, actuator_params), batch_axes=axes, reduce=reduce, devices=devices, compiler_options=compiler_options
    )
    return lambda scenarios, gains, clik, actuator_params=None: run(LoopParams(scenarios, gains, clik, actuator_params))


def place_batch(args, in_axes=SCENARIO_AXES, mesh: Mesh | None = None):
    """Lay `(scenarios, gains, clik)` out over `mesh` as the compiled program would (batched
    arguments split along its ``"batch"`` axis, shared ones replicated), e.g. to time the
    transfer apart from the run."""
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
    b = batch_size(LoopParams(*args, None), LoopParams(*_check_axes(in_axes), None))
    if mesh is not None and b % mesh.size:
        raise ValueError(f"batch size {b}: must be a multiple of the mesh's {mesh.size} devices")
    sim, axes, reduce = _simulation(cfg, window, in_axes, loop)
    devices = jax.local_devices()[:1] if mesh is None else list(mesh.devices.flat)  # no mesh: one device
    return simulate(
        sim, LoopParams(*args, actuator_params), batch_axes=axes, reduce=reduce, devices=devices, compiler_options=compiler_options
    )
