"""The `SimConfig` forms of the closed loop, kept beside the `Loop` form as a thin
compatibility layer: each builds the `Loop` of a `SimConfig` (`Loop.from_config`) with the
pieces of a `ClosedLoop` (or a `Loop`) and runs the one program of `closed_loop`.

| `SimConfig` form | `Loop` form |
| --- | --- |
| ``simulate(cfg, scenario, gains, clik, loop=pieces)``, `rollout` | ``simulate(loop, LoopParams(...))`` |
| ``simulate_batch(cfg, ..., in_axes=...)`` | ``simulate(loop, params, batch_axes=LoopParams(...))`` |
| `make_rollout`, `compiled_rollout` | `compile_simulate` |
| `init_state`, ``step(cfg, ...)``, `control_period` | `init`, ``step(loop, params, state)`` |
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .._evaluation import batch_mode
from ..actuators._base import Actuator, identity_actuator
from ..control import Controller, make_controller
from ..integrators import RK4, Integrator
from ..kinematics import ClikGains
from .closed_loop import Loop, LoopParams, _advance, _compiled, _field, _resolved, _state, _state_jit, simulate
from .scenario import Scenario, SimConfig, validate_config
from .state import DigitalState, RolloutResult, SimState

__all__ = [
    "ClosedLoop",
    "actuated_loop",
    "init_state",
    "vector_field",
    "control_period",
    "compiled_rollout",
    "simulate_batch",
    "make_rollout",
    "rollout",
]


@dataclasses.dataclass(frozen=True)
class ClosedLoop:
    """The pieces of a closed loop alone (static, hashable), for the `SimConfig` form of the
    functions below; a `Loop` carries the same three pieces with the loop's settings.

    - `controller`: a `Controller` ``(init, dynamics)``; its gains are an argument of
      `simulate`, so ``grad`` and ``vmap`` reach them.
    - `actuator`: an `Actuator` (default `identity_actuator()`).
    - `integrator`: an `Integrator` (default `uvms_jax.integrators.RK4`).
    """

    controller: Controller
    actuator: Actuator = dataclasses.field(default_factory=identity_actuator)
    integrator: Integrator = RK4


def actuated_loop(cfg: SimConfig) -> ClosedLoop:
    """The controller of ``cfg.case`` (as `paper_loop`) through thrusters and joint motors
    (`uvms_jax.actuators.thrusters_and_motors`): the loop of a vehicle preset, whose
    `UVMSActuatorParams` are the rollout's ``actuator_params``."""
    from ..actuators import thrusters_and_motors

    return ClosedLoop(controller=make_controller(cfg.case, sat_mode=cfg.sat_mode, smooth=cfg.smooth), actuator=thrusters_and_motors())


def init_state(
    cfg: SimConfig, scenario: Scenario, gains, actuator_params=None, *, loop: ClosedLoop | Loop | None = None, clik: ClikGains | None = None
) -> SimState:
    """The `SimConfig` form of `init`: the `SimState` (with a control rate the `DigitalState`,
    which needs `clik`) for `cfg`'s loop with the pieces of `loop` (default: the paper's)."""
    if cfg.control_rate is not None and clik is None:
        raise ValueError("init_state: with config.control_rate set, the first control sample needs clik (ClikGains)")
    lp = _resolved(Loop.from_config(cfg, loop))
    params = LoopParams(scenario, gains, clik, actuator_params)
    return _state(lp, params) if cfg.control_rate is None else _state_jit(lp, params)


def vector_field(
    cfg: SimConfig,
    scenario: Scenario,
    gains,
    clik: ClikGains,
    actuator_params=None,
    *,
    loop: ClosedLoop | Loop | None = None,
):
    """The closed loop's vector field ``f(t, y) -> y_dot`` on `SimState` (measured state
    exact), for any ODE solver: with diffrax,
    ``diffrax.diffeqsolve(diffrax.ODETerm(lambda t, y, args: f(t, y)), ...)`` from
    `init_state`; evaluated as ``cfg.dynamics_method`` says ("auto": as for one member)."""
    _continuous_only(cfg, "vector_field")
    lp = _resolved(Loop.from_config(cfg, loop))
    params = LoopParams(scenario, gains, clik, actuator_params)

    def f(t, y):
        return _field(lp, params, t, y)[0]

    return f


def _config_step(
    cfg: SimConfig,
    scenario: Scenario,
    gains,
    clik: ClikGains,
    t,
    y: SimState,
    actuator_params=None,
    *,
    loop: ClosedLoop | Loop | None = None,
    noise=None,
) -> SimState:
    _continuous_only(cfg, "step")
    lp = _resolved(Loop.from_config(cfg, loop))
    params = LoopParams(scenario, gains, clik, actuator_params)
    h = jnp.asarray(cfg.dt, jnp.asarray(y.zeta).dtype)

    def f(s, x):
        return _field(lp, params, s, x, noise)[0]

    return lp.integrator.step(f, t, y, h)


def _continuous_only(cfg, name: str):
    if cfg.control_rate is not None:
        raise ValueError(
            f"{name}: config.control_rate = {cfg.control_rate!r} makes the controller digital; its loop "
            "has no continuous vector field: use control_period or simulate"
        )


def control_period(
    cfg: SimConfig,
    scenario: Scenario,
    gains,
    clik: ClikGains,
    k,
    y: DigitalState,
    actuator_params=None,
    *,
    loop: ClosedLoop | Loop | None = None,
) -> DigitalState:
    """One control period [t_k, t_k+1) of the digital loop, T = 1 / ``cfg.control_rate``:
    the plant and the actuators are integrated over ``T / cfg.dt`` steps under the held
    command of ``y.hold``; at t_k+1 the reference and the controller's state take their
    forward-Euler step (x_k+1 = x_k + T f(x_k, sample_k), for the paper's ESO Eqs. 26-27 on
    z2, Eqs. 45-46 on z1) and the sample k+1 is taken (noise, sensor delay). The steps are
    those of `simulate` (`_advance`), without its divergence guard.

    **Arguments:** `cfg` (with ``control_rate``), `scenario`, `gains`, `clik`, `actuator_params`,
    `loop` as in `simulate`; `k`: the index of the period (t_k = k T); `y`: the
    `DigitalState` at t_k (`init_state` for k = 0).

    **Returns:** the `DigitalState` at t_k+1.
    """
    lp = _resolved(Loop.from_config(cfg, loop))
    params = LoopParams(scenario, gains, clik, actuator_params)
    h = jnp.asarray(cfg.dt, jnp.asarray(y.zeta).dtype)
    n_sub = cfg.steps_per_period
    i0 = jnp.asarray(k, jnp.int32) * n_sub

    def sub_step(j, y):
        return _advance(lp, params, i0 + j, y, h, False)[0]

    return jax.lax.fori_loop(0, n_sub, sub_step, y)


def compiled_rollout(cfg: SimConfig, loop: ClosedLoop | Loop | None, in_axes: tuple | None = None, mode: str | None = None, mesh=None):
    """The `SimConfig` form of the compiled rollout: ``f(scenario, gains, clik,
    actuator_params=None) -> RolloutResult`` for `cfg`'s loop with the pieces of `loop`
    (evaluated as ``cfg.dynamics_method`` says, "auto" as for one member); with `in_axes` over the batch (`mode` "vmap" or "map",
    default `batch_mode`), split over `mesh`. No argument validation here."""
    lp = _resolved(Loop.from_config(cfg, loop))
    if in_axes is not None:
        in_axes = tuple(in_axes)
        mode = batch_mode(lp.evaluation) if mode is None else mode
    return _compiled(lp, in_axes, mode, mesh, None, None)


def simulate_batch(
    cfg: SimConfig,
    scenarios,
    gains,
    clik,
    actuator_params=None,
    *,
    loop: ClosedLoop | Loop | None = None,
    in_axes=(0, None, None, None),
    devices=None,
) -> RolloutResult:
    """The `SimConfig` form of a batched `simulate`: `in_axes` says which of (scenarios,
    gains, clik, actuator_params) carry a leading batch axis (0) and which are shared
    (None), as `simulate`'s `batch_axes`; the same batching rule and devices.

    **Returns:** `RolloutResult` with a leading batch axis.
    """
    in_axes = tuple(in_axes)
    if len(in_axes) != 4 or any(ax not in (0, None) for ax in in_axes):
        raise ValueError(
            f"simulate_batch: in_axes = {in_axes!r}: expected four entries, each 0 (batched) or None (shared), "
            "for (scenarios, gains, clik, actuator_params)"
        )
    lp = Loop.from_config(validate_config(cfg), loop)
    return simulate(lp, LoopParams(scenarios, gains, clik, actuator_params), batch_axes=LoopParams(*in_axes), devices=devices)


def make_rollout(cfg: SimConfig, *, batch: bool = False, loop: ClosedLoop | Loop | None = None):
    """The compiled ``f(scenario, gains, clik) -> RolloutResult`` for `cfg` and `loop`
    (default the paper's): the compiled program of `simulate` without validation (``.lower``
    works on it). ``batch=True`` maps all three arguments over a leading axis."""
    validate_config(cfg)
    return compiled_rollout(cfg, loop, (0, 0, 0) if batch else None)


def rollout(cfg: SimConfig, scenario: Scenario, gains, clik: ClikGains) -> RolloutResult:
    """Simulate the closed loop of Section 4 for one scenario (`simulate` with the paper's
    loop for ``cfg.case``)."""
    return simulate(cfg, scenario, gains, clik)
