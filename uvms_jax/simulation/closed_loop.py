"""The closed loop of Section 4 (Fig. 3) as MJX shapes a simulator: a static `Loop` (its
pieces, passed as values, and its settings; one compilation per loop) and the arrays it
runs on, `LoopParams` (a pytree). The pieces: the controller (any ``(init, dynamics)``
pair, `Controller`, or None for a loop driven by actions), the actuator stage between the
controller and the plant (`Actuator`, identity by default) and the integrator
(`uvms_jax.integrators.Integrator`, RK4 by default). The loop's vector field is

    zeta_r_dot, zeta_r_ddot = CLIKA(zeta_r, t)                       (Eqs. 10/9, Remark 1)
    F = -M_hat^-1 (C_hat zeta_dot + D_hat zeta_dot + G_hat)          (Eq. 19, nominal model)
    u, controller_dot, aux = controller(gains, state, inputs)        (Eqs. 20-51 for the paper)
    tau_zeta, actuator_dot = actuator(M_hat u)                       (identity: tau_zeta = M_hat u;
                                                                      a "force" controller: u itself)
    zeta_ddot = true plant(tau_zeta, tau_zeta,d = -M_hat d_zeta(t))  (Eq. 17 with current)

and the public functions, in the style of MJX ``step(model, data)`` and brax
``reset``/``step``: `init` -> `LoopState`; `step` (one integrator step, by the controller
or by an external action); `simulate` (the scanned rollout with the record sampled every
``record_dt``, the divergence guard and the checkpointing; batched by `batch_axes` and
reduced per member by `reduce`, the one batching rule); `compile_simulate` (its program
ahead of time). The loop's data types are `uvms_jax.simulation.state`; the `SimConfig`
forms (``simulate(cfg, scenario, gains, clik)``, `simulate_batch`, `make_rollout`,
`init_state`, `vector_field`, ...) are `uvms_jax.simulation.compat`.

The true lumped disturbance of Eq. (18) is recorded as d = zeta_ddot - F - u.

A digital controller (``loop.control_rate`` set; continuous when None, the default): the
CLIKA, the nominal model F and the controller are evaluated once per control period
T = 1 / control_rate on the sample of the plant taken at the period's start (measurement
noise added to the sample, delayed by ``loop.sensor_delay`` periods through a ring buffer
in the loop's state); the commanded M_hat u is held (zero-order hold) while the
integrator steps the plant and the actuators with ``dt`` inside the period; the reference
zeta_r and the controller's state are advanced by forward Euler of their own dynamics at
the period T (`DigitalState`). Both loops are one scan body: the one
vector field either evaluates the control stage in every integrator stage (continuous) or
takes the held sample (digital), and one step function (`_advance`) adds the digital
loop's sample stage after the step that ends a period; one guard, one record, one noise
path.

Divergence: after every step the new state is checked (finite and below
``divergence_threshold``); the first failing step freezes the state, so a batch member that
diverges never turns the others' numbers into NaN, and the result says when and which state
component failed (`state_names`, from the state's pytree paths).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .. import _scalar as S
from .._evaluation import (
    LOOP_EVALUATIONS,
    batch_mesh,
    batch_mode,
    batched_like,
    is_recursive,
    place_on_mesh,
    resolve_method,
    sharded_over_batch,
    with_evaluation,
)
from .._linalg import eigvalsh_jacobi, mm, mv
from ..actuators._base import Actuator, ActuatorRequest, identity_actuator
from ..control import COMMANDS, ControlInputs, Controller, Gains, make_controller, validate_gains
from ..dynamics import model_and_plant_ops
from ..integrators import RK4, Integrator
from ..kinematics import (
    CLIK_LAWS,
    clik_acceleration,
    desired_pose,
    ee_jacobian,
    euler_from_rotation,
    forward_kinematics,
    j1,
    j2,
    selection_matrix,
    validate_clik_gains,
    validate_trajectory,
)
from ..runtime import program_cache
from .labels import path_name
from .scenario import Scenario, SimConfig, check_config_budget, external_disturbance, validate_config, validate_scenario
from .state import DigitalState, Hold, Record, RolloutResult, SensorBuffer, SimState, state_names

__all__ = [
    "Loop",
    "LoopParams",
    "LoopState",
    "init",
    "Actuator",
    "ActuatorRequest",
    "identity_actuator",
    "paper_loop",
    "step",
    "simulate",
    "compile_simulate",
    "batch_size",
    "loop_state_names",
    "body_input",
    "sigma_min",
    "ee_error",
]


@dataclasses.dataclass(frozen=True)
class Loop:
    """A closed loop, static and hashable (MJX's ``Model`` to `LoopParams`' data): its pieces
    and its settings; one compilation per `Loop`. The arrays it runs on are a `LoopParams`.

    **Pieces:**
    - `controller`: a `Controller` (``None``: no controller; the loop is driven by an
      external action, ``step(loop, params, state, action)``).
    - `actuator`: an `Actuator` (default `identity_actuator()`); `integrator`: an
      `Integrator` (default RK4).
    - `clik_law`: the CLIKA law, "quaternion" (Eq. 10) or "euler" (Eq. 9).
    - `evaluation`: how the model, the plant and the CLIKA are evaluated:
      "jacobian", "recursive", or "auto" (by the number of members simulated together,
      `uvms_jax.dynamics.resolve_method`). The loop sets its model's and its plant's
      ``UVMSParams.evaluation`` from it (`_evaluated`), the field the physics reads.

    **Settings** (as the fields of `SimConfig` of the same names): `duration`, `dt`,
    `record_dt` (s); `control_rate` (Hz, None: continuous) and `sensor_delay` (periods);
    `divergence_threshold`; `checkpoint`; `measurement_noise`; `record_from_stage`.
    """

    controller: Controller | None = None
    actuator: Actuator = dataclasses.field(default_factory=identity_actuator)
    integrator: Integrator = RK4
    clik_law: str = "quaternion"
    evaluation: str = "auto"
    duration: float = 50.0
    dt: float = 0.0025
    record_dt: float = 0.05
    control_rate: float | None = None
    sensor_delay: int = 0
    divergence_threshold: float = 1e6
    checkpoint: bool = True
    measurement_noise: bool = False
    record_from_stage: bool = True

    steps_per_period = SimConfig.steps_per_period
    steps_per_record = SimConfig.steps_per_record
    n_records = SimConfig.n_records

    @classmethod
    def from_config(cls, cfg: SimConfig, pieces: Any = None) -> Loop:
        """The `Loop` of a `SimConfig` (its settings) with the pieces of `pieces` (default:
        the paper's controller for ``cfg.case``, `paper_loop`)."""
        if pieces is None:
            pieces = cls(controller=make_controller(cfg.case, sat_mode=cfg.sat_mode, smooth=cfg.smooth))
        return cls(
            controller=pieces.controller,
            actuator=pieces.actuator,
            integrator=pieces.integrator,
            clik_law=cfg.clik_method,
            evaluation=cfg.dynamics_method,
            **{f: getattr(cfg, f) for f in _SETTINGS},
        )

    def config(self) -> SimConfig:
        """The loop's settings as a `SimConfig` (for the functions that take one; the
        controller's own fields, case, sat_mode and smooth, keep their defaults)."""
        return SimConfig(clik_method=self.clik_law, dynamics_method=self.evaluation, **{f: getattr(self, f) for f in _SETTINGS})


_SETTINGS = (
    "duration",
    "dt",
    "record_dt",
    "control_rate",
    "sensor_delay",
    "divergence_threshold",
    "checkpoint",
    "measurement_noise",
    "record_from_stage",
)


class LoopParams(NamedTuple):
    """The arrays a `Loop` runs on (a pytree: ``grad``, ``vmap`` and `simulate`'s
    `batch_axes` reach every leaf).

    - `scenario`: the `Scenario` (model and plant parameters, initial state, trajectory,
      current, disturbance, noise);
    - `gains`: the controller's gains (`Gains` for the paper's laws; ``()`` without one);
    - `clik`: the `ClikGains`;
    - `actuator`: the actuator stage's parameters (None for the identity).
    """

    scenario: Any
    gains: Any = ()
    clik: Any = None
    actuator: Any = None


class LoopState(NamedTuple):
    """What `init` and `step` pass along: the step count `i` (t = i dt) and the loop's state
    `x` (a `SimState`, or a `DigitalState` with a control rate)."""

    i: Any
    x: Any


def paper_loop(case: int | SimConfig = 4, **settings) -> Loop:
    """The closed loop of Section 4: the controller of `case` (1-4, `make_controller`) with
    identity actuators and RK4. `settings`: `Loop` fields (``duration``, ``dt``, ...) and
    the controller's ``sat_mode`` and ``smooth``. A `SimConfig` in place of the case gives
    its loop (`Loop.from_config`)."""
    if isinstance(case, SimConfig):
        if settings:
            raise TypeError("paper_loop(SimConfig): the config carries the settings; give no keywords")
        return Loop.from_config(case)
    sat_mode, smooth = settings.pop("sat_mode", "paper"), settings.pop("smooth", False)
    return Loop(controller=make_controller(case, sat_mode=sat_mode, smooth=smooth), **settings)


def loop_state_names(cfg, scenario=None, gains=None, actuator_params=None, *, loop: Any = None) -> list[str]:
    """`state_names` of the loop's state: the names that ``RolloutResult.fail_index``
    indexes (nothing is computed, only shapes). ``loop_state_names(loop, params)`` for a
    `Loop`; ``loop_state_names(cfg, scenario, gains, actuator_params, loop=None)`` for a
    `SimConfig`."""
    if isinstance(cfg, Loop):
        lp, params = cfg, scenario
    else:
        lp, params = Loop.from_config(cfg, loop), LoopParams(scenario, gains, None, actuator_params)
    shapes = jax.eval_shape(lambda: _checked(_state(_resolved(lp), params._replace(clik=None))))
    return state_names(shapes, params.scenario.params.dof_names)


def body_input(params, zeta, tau_zeta):
    """Body-frame input tau with tau_zeta = J^T tau (Eq. 13, J of Eq. 5 on the free dofs).

    The recursive evaluation (``params.evaluation``) solves the normal equations (J J^T) tau = J tau_zeta by the
    unrolled Cholesky factorisation instead of an LU call (J is invertible; same values to
    rounding).
    """
    E = jnp.asarray(selection_matrix(params), zeta.dtype)
    eta2 = (E @ zeta)[3:6]
    n = params.n_joints
    Jf = jnp.zeros((6 + n, 6 + n), zeta.dtype)
    Jf = Jf.at[:3, :3].set(j1(eta2)).at[3:6, 3:6].set(j2(eta2)).at[6:, 6:].set(jnp.eye(n, dtype=zeta.dtype))
    J = E.T @ Jf @ E  # rows: body velocities of the free dofs
    if is_recursive(params):
        return S.spd_solve(mm(J, J.T), mv(J, tau_zeta))
    return jnp.linalg.solve(J.T, tau_zeta)


def sigma_min(params, zeta_r):
    """Smallest singular value of J_E(zeta_r) (Eq. 8), the distance to a kinematic singularity.

    The recursive evaluation (``params.evaluation``) takes sqrt(lambda_min(J_E J_E^T)) by Jacobi rotations
    (`eigvalsh_jacobi`) instead of an SVD call; the square loses the relative accuracy of
    the smallest values in float32.
    """
    J = ee_jacobian(params, zeta_r)
    if is_recursive(params):
        return jnp.sqrt(jnp.maximum(eigvalsh_jacobi(mm(J, J.T))[..., 0], 0.0))
    return jnp.linalg.svd(J, compute_uv=False)[-1]


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def ee_error(x_E, x_d):
    """End-effector pose error x_E - x_d, angles wrapped to (-pi, pi] (Tables 5, Eq. 54)."""
    e = x_E - x_d
    return jnp.concatenate([e[..., :3], _wrap(e[..., 3:])], -1)


def _resolved(loop: Loop, batch: int = 1) -> Loop:
    """`loop` with its evaluation resolved for `batch` members simulated together ("auto"
    to "jacobian" or "recursive")."""
    ev = resolve_method(loop.evaluation, batch)
    return loop if ev == loop.evaluation else dataclasses.replace(loop, evaluation=ev)


def _evaluated(loop: Loop, params: LoopParams) -> LoopParams:
    """`params` with the scenario's model and plant evaluated as `loop` says (their static
    ``UVMSParams.evaluation`` set from ``loop.evaluation``, "auto" as for one member): where
    the loop's choice reaches the physics."""
    ev = resolve_method(loop.evaluation)
    sc = params.scenario
    if sc.params.evaluation == ev and sc.plant_params.evaluation == ev:
        return params
    sc = dataclasses.replace(sc, params=with_evaluation(sc.params, ev), plant_params=with_evaluation(sc.plant_params, ev))
    return params._replace(scenario=sc)


def _state(loop: Loop, params: LoopParams):
    """The loop's initial state: a `SimState` from the scenario's zeta0, zeta_dot0, zeta_r0,
    the controller's and the actuator's initial states; with a control rate the
    `DigitalState` holding the first sample, taken at t = 0 (``params.clik`` None: shapes
    only, ``hold = ()``)."""
    sc = params.scenario
    dtype = jnp.asarray(sc.zeta0).dtype
    zeta0, zeta_dot0 = jnp.asarray(sc.zeta0), jnp.asarray(sc.zeta_dot0)
    controller = () if loop.controller is None else loop.controller.init(params.gains, sc.params.n_dof, dtype)
    actuator = loop.actuator.init(params.actuator, sc.params, dtype)
    if loop.control_rate is None:
        return SimState(zeta=zeta0, zeta_dot=zeta_dot0, zeta_r=jnp.asarray(sc.zeta_r0), controller=controller, actuator=actuator)
    noise = _noise(loop, sc, 0, dtype)
    z_s, zd_s = (zeta0, zeta_dot0) if noise is None else (zeta0 + noise[0], zeta_dot0 + noise[1])
    K = loop.sensor_delay
    # Before the first sample the delay line holds it: the controller sees sample max(k - K, 0).
    sensor = SensorBuffer(jnp.broadcast_to(z_s, (K,) + z_s.shape), jnp.broadcast_to(zd_s, (K,) + zd_s.shape)) if K else ()
    y = DigitalState(zeta0, zeta_dot0, jnp.asarray(sc.zeta_r0), controller, actuator, hold=(), sensor=sensor)
    if params.clik is None or loop.controller is None:
        return y
    return _sample(loop, params, jnp.zeros((), dtype), y, noise)


_state_jit = jax.jit(_state, static_argnums=0)


def init(loop: Loop, params: LoopParams) -> LoopState:
    """The loop's initial `LoopState` at t = 0 (MJX ``make_data``, brax ``reset``): step 0
    and the state of `_state` (compiled: the digital loop's first sample evaluates the
    CLIKA, the model and the law)."""
    _check_loop(loop)
    return LoopState(jnp.asarray(0, jnp.int32), _state_jit(_resolved(loop), params))


def _control_stage(loop: Loop, params: LoopParams, t, zeta_r, controller, zeta_m, zeta_dot_m, nom) -> Hold:
    """The controller's side of the loop at t: the CLIKA at the reference (Eqs. 9-11), the
    nominal model's F at the measurement (Eq. 19, from `nom`) and the control law; the
    commanded generalised input tau_zeta (M_hat u for a controller commanding accelerations,
    the command itself for one commanding forces, `Controller.command`). The continuous loop
    evaluates it inside every stage of its integrator; the digital loop once per control
    sample, then holds it."""
    sc = params.scenario
    zr_dot, zr_ddot, e_clik = clik_acceleration(sc.params, params.clik, sc.trajectory, zeta_r, t, law=loop.clik_law)
    inputs = ControlInputs(
        e1=zeta_m - zeta_r,
        z1=zeta_dot_m - zr_dot,
        zeta_r_ddot=zr_ddot,
        F=nom.accel(None),
        t=t,
        zeta=zeta_m,
        zeta_dot=zeta_dot_m,
        zeta_r=zeta_r,
        zeta_r_dot=zr_dot,
    )
    command, c_dot, c_aux = loop.controller.dynamics(params.gains, controller, inputs)
    if getattr(loop.controller, "command", "acceleration") == "force":  # tau_zeta itself; u = M_hat^-1 tau_zeta
        tau_zeta, u = command, nom.accel(command) - inputs.F
    else:  # the computed-torque form of Eq. (19)
        tau_zeta, u = nom.mul(command), command
    return Hold(
        tau_zeta=tau_zeta,
        u=u,
        zeta_r_dot=zr_dot,
        zeta_r_ddot=zr_ddot,
        clik_error=e_clik,
        controller_dot=c_dot,
        zeta_m=zeta_m,
        zeta_dot_m=zeta_dot_m,
        aux=c_aux,
    )


def _field(loop: Loop, params: LoopParams, t, y: SimState, noise=None, hold=None):
    """Time derivative of the integrated state and the diagnostics at (t, y): the one vector
    field of both loops.

    - `hold` None (the continuous loop): the control stage (`_control_stage`) is evaluated
      here at the measurement ``y + noise``, and the reference and the controller's state
      are integrated with the plant.
    - `hold` a `Hold` (the digital loop, or an external action): the held command drives the
      plant; ``y.zeta_r`` and ``y.controller`` are ``()`` (they advance at the control
      samples, `_euler`).

    d = zeta_ddot - F - u is Eq. (18), F of the model the controller saw.
    """
    params = _evaluated(loop, params)
    sc = params.scenario
    p = sc.params
    if hold is None:
        if noise is None:
            zeta_m, zeta_dot_m, measured = y.zeta, y.zeta_dot, (None, None)
        else:
            zeta_m, zeta_dot_m = y.zeta + noise[0], y.zeta_dot + noise[1]
            measured = (zeta_m, zeta_dot_m)
        nom, tru = model_and_plant_ops(p, sc.plant_params, y.zeta, y.zeta_dot, *measured)
        hold = _control_stage(loop, params, t, y.zeta_r, y.controller, zeta_m, zeta_dot_m, nom)
        zr_dot, c_dot = hold.zeta_r_dot, hold.controller_dot
    else:
        nom, tru = model_and_plant_ops(p, sc.plant_params, y.zeta, y.zeta_dot)
        zr_dot, c_dot = (), ()
    tau_d = nom.mul(external_disturbance(sc.disturbance, t))  # tau_zeta,d = -M_hat d_zeta

    def plant(tau_zeta):  # Eq. (17) at (t, y)
        return tru.accel(tau_zeta + tau_d)

    request = ActuatorRequest(t=t, zeta=y.zeta, zeta_dot=y.zeta_dot, tau_zeta=hold.tau_zeta, plant=plant)
    tau_zeta, a_dot, a_aux = loop.actuator.dynamics(params.actuator, y.actuator, request, p)
    zeta_ddot = plant(tau_zeta)
    y_dot = SimState(zeta=y.zeta_dot, zeta_dot=zeta_ddot, zeta_r=zr_dot, controller=c_dot, actuator=a_dot)
    aux = dict(
        zeta_r_dot=hold.zeta_r_dot,
        zeta_r_ddot=hold.zeta_r_ddot,
        tau_zeta=tau_zeta,
        d=zeta_ddot - nom.accel(None) - hold.u,  # Eq. (18)
        clik_error=hold.clik_error,
        aux=hold.aux,
        actuator=a_aux,
    )
    return y_dot, aux


def _noise(loop: Loop, scenario: Scenario, index, dtype):
    """The measurement noise of one measurement (drawn from ``scenario.noise_seed`` and
    `index`: the integration step of the continuous loop, the control sample of the digital
    one), or None."""
    if not loop.measurement_noise:
        return None
    key = jax.random.fold_in(jax.random.PRNGKey(scenario.noise_seed), index)
    k1, k2 = jax.random.split(key)
    n = scenario.params.n_dof
    return (scenario.noise_zeta * jax.random.normal(k1, (n,), dtype), scenario.noise_zeta_dot * jax.random.normal(k2, (n,), dtype))


def _advance(loop: Loop, params: LoopParams, i, y, h, has_aux: bool, action=None):
    """One step of ``loop.dt`` from step `i` (t = i dt): the loop's integrator on `_field`,
    then, in the digital loop after the step that ends a control period, the sample stage
    (`_euler` of the reference and the controller's state, and the next `_sample`). With an
    `action` (a generalised input tau_zeta, held over the step) the controller is not
    evaluated: the plant and the actuators alone are stepped under it.

    **Returns:** ``(y_new, aux)``: the state at step i + 1 and, with `has_aux`, the
    diagnostics of the integrator's first stage (the field at (t, y)), else None.
    """
    dtype = h.dtype
    t = i.astype(dtype) * h
    digital = loop.control_rate is not None
    if action is not None:
        zero = jnp.zeros_like(action)
        hold = Hold(action, zero, (), (), (), (), (), (), ())
        x, noise = SimState(y.zeta, y.zeta_dot, (), (), y.actuator), None
    elif digital:  # the plant and the actuators under the held command
        x, hold, noise = SimState(y.zeta, y.zeta_dot, (), (), y.actuator), y.hold, None
    else:
        x, hold, noise = y, None, _noise(loop, params.scenario, i, dtype)

    def f(s, x):
        return _field(loop, params, s, x, noise, hold)

    if has_aux:
        x_new, aux = loop.integrator.step(f, t, x, h, has_aux=True)
    else:
        x_new, aux = loop.integrator.step(lambda s, x: f(s, x)[0], t, x, h), None
    if not digital and action is None:
        return x_new, aux
    y_new = y._replace(zeta=x_new.zeta, zeta_dot=x_new.zeta_dot, actuator=x_new.actuator)
    if action is not None:
        return y_new, aux
    i1 = i + 1
    n_sub = loop.steps_per_period

    def resample(y):
        y = _euler(y, jnp.asarray(n_sub * loop.dt, dtype))
        return _sample(loop, params, i1.astype(dtype) * h, y, _noise(loop, params.scenario, i1 // n_sub, dtype))

    return jax.lax.cond(i1 % n_sub == 0, resample, lambda y: y, y_new), aux


def _diagnostics(loop: Loop, params: LoopParams, i, y, h):
    """The field's diagnostics at step i's (t, y), as the first stage of `_advance` sees them."""
    t = i.astype(h.dtype) * h
    if loop.control_rate is not None:
        x = SimState(y.zeta, y.zeta_dot, (), (), y.actuator)
        return _field(loop, params, t, x, None, y.hold)[1]
    return _field(loop, params, t, y, _noise(loop, params.scenario, i, h.dtype))[1]


def _step(loop: Loop, params: LoopParams, state: LoopState, action=None) -> LoopState:
    h = jnp.asarray(loop.dt, jnp.asarray(state.x.zeta).dtype)
    i = jnp.asarray(state.i, jnp.int32)
    return LoopState(i + 1, _advance(loop, params, i, state.x, h, False, action)[0])


_step_jit = jax.jit(_step, static_argnums=0)


def step(loop, /, params, state=None, *args, action=None, **kwargs):
    """One step of ``loop.dt`` (MJX ``step(m, d) -> d``, brax/gymnax ``step``):
    ``step(loop, params, state, action=None) -> state``.

    - `loop`: a `Loop`; `params`: its `LoopParams`; `state`: a `LoopState` (`init`).
    - `action`: None: the loop's controller acts (continuous or digital, the steps of
      `simulate`, without its divergence guard). A generalised input tau_zeta (N,): the
      plant and the actuators are stepped under it, held over the step, and the controller
      is not evaluated (a loop without a controller needs one): how MPC or RL code drives
      the plant.

    Compiled once per `Loop`; differentiable and ``vmap``-able in `params`, `state` and
    `action`.

    The `SimConfig` form ``step(cfg, scenario, gains, clik, t, y, actuator_params=None, *,
    loop=None, noise=None) -> SimState`` steps a continuous loop from (t, y).
    """
    if isinstance(loop, SimConfig):
        from .compat import _config_step

        return _config_step(loop, params, state, *args, **kwargs)
    if len(args) == 1 and action is None:
        (action,), args = args, ()
    if args or kwargs:
        raise TypeError("step(loop, params, state, action=None): no other arguments")
    _check_loop(loop)
    if loop.controller is None and action is None:
        raise ValueError("step: loop.controller is None: give the action (the generalised input tau_zeta)")
    return _step_jit(_resolved(loop), params, state, action)


def _scan_records(loop: Loop, record_interval, y0, bad0, k_steps: int, h, dtype) -> RolloutResult:
    """Scan `record_interval` over the ``loop.n_records`` samples from `y0` (rematerialised
    per interval with ``loop.checkpoint``) and report the first failure: the carry is (state,
    step, alive, failing step, failing component); `bad0` flags `y0`'s bad components."""
    alive0 = ~jnp.any(bad0)
    body = jax.checkpoint(record_interval) if loop.checkpoint else record_interval
    carry0 = (
        y0,
        jnp.asarray(0, jnp.int32),
        alive0,
        jnp.where(alive0, -1, 0).astype(jnp.int32),
        jnp.where(alive0, -1, jnp.argmax(bad0)).astype(jnp.int32),
    )
    carry, rec = jax.lax.scan(body, carry0, None, length=loop.n_records)
    _, _, alive, fail_step, fail_idx = carry
    # A failure after the last sample is not part of the rollout.
    last = (loop.n_records - 1) * k_steps
    diverged = (~alive) & (fail_step <= last)
    fail_time = jnp.where(diverged, fail_step.astype(dtype) * h, -1.0)
    return RolloutResult(rec, diverged, fail_time, jnp.where(diverged, fail_idx, -1))


def _simulate(loop: Loop, params: LoopParams) -> RolloutResult:
    """The rollout of both loops, continuous and digital (``loop.control_rate``): one scan
    over the record samples, each a scan over its integration steps (`_advance`) behind one
    divergence guard, and one record."""
    params = _evaluated(loop, params)
    sc = params.scenario
    p = sc.params
    # Batched under vmap as soon as any input is (`batched_like`): one batching round of the scans.
    y0 = batched_like(_state(loop, params), *params)
    dtype = y0.zeta.dtype
    h = jnp.asarray(loop.dt, dtype)
    k_steps = loop.steps_per_record
    thr = jnp.asarray(loop.divergence_threshold, dtype)

    def bad_components(y):
        flat, _ = ravel_pytree(_checked(y))
        return ~jnp.isfinite(flat) | (jnp.abs(flat) > thr)

    # The diagnostics at a sample time t are those of stage 1 of the step that starts there.
    # By default (`loop.record_from_stage`), and always in the recursive form, they are taken
    # from that stage (`Integrator.has_aux`), which keeps one copy of the vector field in the
    # program; with record_from_stage False the Jacobian form evaluates the field once more
    # per sample (the same values to rounding: Tables 5-7 move by at most 3e-5 relative).
    stage_aux = (is_recursive(p) or loop.record_from_stage) and loop.integrator.has_aux

    def guarded_step(carry, _):
        y, i, alive, fail_step, fail_idx = carry
        y_new, aux = _advance(loop, params, i, y, h, stage_aux)
        bad = bad_components(y_new)
        ok = ~jnp.any(bad)
        newly = alive & ~ok
        fail_step = jnp.where(newly, i + 1, fail_step)
        fail_idx = jnp.where(newly, jnp.argmax(bad).astype(jnp.int32), fail_idx)
        keep = alive & ok
        y_next = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), y_new, y)
        return (y_next, i + 1, keep, fail_step, fail_idx), aux

    def record_interval(carry, _):
        y, i, alive = carry[0], carry[1], carry[2]
        t = i.astype(dtype) * h
        aux = None if stage_aux else _diagnostics(loop, params, i, y, h)
        carry, auxs = jax.lax.scan(guarded_step, carry, None, length=k_steps)
        if stage_aux:
            aux = jax.tree_util.tree_map(lambda x: x[0], auxs)
        kin = forward_kinematics(sc.plant_params, y.zeta)
        x_E = jnp.concatenate([kin.p_E, euler_from_rotation(kin.I_R_E)])
        x_d = desired_pose(sc.trajectory, t)
        rec = Record(
            t=t,
            x_d=x_d,
            x_E=x_E,
            e_E=ee_error(x_E, x_d),
            zeta=y.zeta,
            zeta_dot=y.zeta_dot,
            zeta_r=y.zeta_r,
            zeta_r_dot=aux["zeta_r_dot"],
            zeta_r_ddot=aux["zeta_r_ddot"],
            tau_zeta=aux["tau_zeta"],
            tau=body_input(p, y.zeta, aux["tau_zeta"]),
            d=aux["d"],
            sigma_min=sigma_min(p, y.zeta_r),
            clik_error=aux["clik_error"],
            controller=y.controller,
            aux=aux["aux"],
            actuator=aux["actuator"],
        )
        # A state that was never finite (bad initial values) records zeros, not NaN.
        rec = jax.tree_util.tree_map(lambda x: jnp.where(alive | (i > 0), x, jnp.zeros_like(x)), rec)
        return carry, rec

    return _scan_records(loop, record_interval, y0, bad_components(y0), k_steps, h, dtype)


# --- the digital controller (control_rate set) --------------------------------------------


def _checked(y):
    """The part of a loop state the divergence guard checks (and `loop_state_names` names):
    a `SimState` whole, a `DigitalState` without its hold, which the next step recomputes
    from it."""
    return y._replace(hold=()) if isinstance(y, DigitalState) else y


def _sample(loop: Loop, params: LoopParams, t, y: DigitalState, noise):
    """Control sample at the instant t: measure (noise, then the delay line), then the
    control stage (`_control_stage`) at the held reference with the nominal model at the
    measurement; returns the state with the new `Hold` and the pushed sensor buffer."""
    params = _evaluated(loop, params)
    p = params.scenario.params
    zeta_s, zeta_dot_s = (y.zeta, y.zeta_dot) if noise is None else (y.zeta + noise[0], y.zeta_dot + noise[1])
    if loop.sensor_delay:
        buf_z, buf_zd = y.sensor
        zeta_m, zeta_dot_m = buf_z[0], buf_zd[0]
        sensor = SensorBuffer(jnp.concatenate([buf_z[1:], zeta_s[None]]), jnp.concatenate([buf_zd[1:], zeta_dot_s[None]]))
    else:
        zeta_m, zeta_dot_m, sensor = zeta_s, zeta_dot_s, ()
    nom = model_and_plant_ops(p, p, zeta_m, zeta_dot_m)[0]  # the model at the measurement
    hold = _control_stage(loop, params, t, y.zeta_r, y.controller, zeta_m, zeta_dot_m, nom)
    return y._replace(hold=hold, sensor=sensor)


def _euler(y: DigitalState, T) -> DigitalState:
    """Forward Euler over one control period of the reference and the controller state:
    zeta_r,k+1 = zeta_r,k + T zeta_r_dot,k (Eqs. 9-10) and x_k+1 = x_k + T f(x_k, sample_k)
    for the controller's state (for the paper's cases the ESO of Eqs. 26-27 / 45-46, the
    integrals of Eqs. 21 and 24 and the adaptive laws of Eqs. 31, 37, 44, 48, 51)."""
    c = jax.tree_util.tree_map(lambda x, dx: x + T * dx, y.controller, y.hold.controller_dot)
    return y._replace(zeta_r=y.zeta_r + T * y.hold.zeta_r_dot, controller=c)


def _member(loop: Loop, reduce, params: LoopParams):
    res = _simulate(loop, params)
    return res if reduce is None else reduce(res, params)


@program_cache
def _compiled(loop: Loop, axes: tuple | None, mode: str | None, mesh, reduce, compiler_options):
    """The one compiled program per static loop, batching and reduction: ``jit`` of the
    rollout of `_simulate` (then `reduce`) for a resolved `loop`; with `axes` (one entry,
    0 or None, per `LoopParams` field) over the batch (`uvms_jax._evaluation.over_batch` in
    `mode`), its batch axis split over the devices of `mesh` when one is given. Called as
    ``f(scenario, gains, clik, actuator)``."""
    opts = None if compiler_options is None else dict(compiler_options)

    def fn(scenario, gains, clik, actuator=None):
        return _member(loop, reduce, LoopParams(scenario, gains, clik, actuator))

    if axes is None:
        return jax.jit(fn, compiler_options=opts)
    return sharded_over_batch(fn, axes, mode, mesh, opts)


def _is_concrete(tree) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def _check_precision(tree):
    """One floating dtype for every input: float32 leaves with float64 enabled (or a mix)
    are refused by name (use `uvms_jax.enable_precision` to run in float32)."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    floats = [(path_name(p), jnp.result_type(x)) for p, x in leaves if jnp.issubdtype(jnp.result_type(x), jnp.floating)]
    want = jnp.result_type(float)
    for name, dt in floats:
        if dt != want:
            raise ValueError(
                f"{name}: dtype {dt} while JAX computes in {want} (jax_enable_x64 = {bool(jax.config.jax_enable_x64)}); "
                f"give every input in {want}, or call uvms_jax.enable_precision('{dt}') before building them"
            )


def _check_loop(loop: Loop) -> None:
    """The loop's settings (as `validate_config` checks a `SimConfig`'s) and its pieces."""
    if not isinstance(loop, Loop):
        raise TypeError(f"loop: expected a Loop, got {type(loop).__name__}")
    if loop.evaluation not in LOOP_EVALUATIONS:
        raise ValueError(f"loop.evaluation = {loop.evaluation!r}: allowed values are {LOOP_EVALUATIONS}")
    if loop.clik_law not in CLIK_LAWS:
        raise ValueError(f"loop.clik_law = {loop.clik_law!r}: allowed values are {CLIK_LAWS}")
    validate_config(loop.config())
    if loop.controller is not None:
        command = getattr(loop.controller, "command", "acceleration")
        if command not in COMMANDS:
            raise ValueError(f"loop.controller.command = {command!r}: allowed values are {COMMANDS}")


def _check_params(loop: Loop, params: LoopParams, axes=None) -> None:
    """Concrete parameters are validated by name before compiling (batched ones too: each
    check holds per member)."""
    if not isinstance(params, LoopParams):
        raise TypeError(f"params: expected a LoopParams, got {type(params).__name__}")
    if not _is_concrete(params):
        return
    cfg = loop.config()
    _check_precision({"scenario": params.scenario, "gains": params.gains, "clik": params.clik})
    validate_scenario(params.scenario, cfg)
    if axes is None or axes[0] is None:
        validate_trajectory(params.scenario.trajectory)
    if axes is None or axes[2] is None:
        validate_clik_gains(params.clik)
    if isinstance(params.gains, Gains):  # per member when batched
        validate_gains(params.gains, params.scenario.params.n_dof)


def _axes(batch_axes) -> tuple | None:
    """`simulate`'s `batch_axes` as one entry per `LoopParams` field."""
    if batch_axes is None:
        return None
    if batch_axes == 0:
        return (0, 0, 0, 0)
    axes = tuple(batch_axes)
    if len(axes) != 4 or any(ax not in (0, None) for ax in axes):
        raise ValueError(
            f"batch_axes = {batch_axes!r}: expected 0 (every field batched), or a LoopParams of 0 (batched) "
            "and None (shared) entries, one per field (scenario, gains, clik, actuator)"
        )
    if all(ax is None for ax in axes):
        raise ValueError("batch_axes: every field shared; batch at least one field (or give batch_axes=None)")
    return axes


def batch_size(params: LoopParams, batch_axes) -> int:
    """The number of members of a batch: the common leading size of the fields of `params`
    that `batch_axes` (as for `simulate`) marks batched. **Raises:** ``ValueError`` naming
    each batched field's leading sizes when they differ (or a leaf has none)."""
    axes = _axes(batch_axes)
    per_field = {
        name: sorted({str(np.shape(x)[0]) if np.ndim(x) else "none" for x in jax.tree_util.tree_leaves(a)})
        for name, a, ax in zip(LoopParams._fields, params, axes)
        if ax is not None
    }
    sizes = {v for vs in per_field.values() for v in vs}
    if len(sizes) != 1 or "none" in sizes:
        raise ValueError(f"batch_axes: the batched fields must share one leading size, got {per_field}")
    return int(sizes.pop())


def simulate(loop, /, params=None, *args, batch_axes=None, reduce=None, devices=None, compiler_options=None, **kwargs):
    """Simulate a closed loop: ``simulate(loop, params, *, batch_axes=None, reduce=None,
    devices=None) -> result``, ``loop.duration`` s in steps of ``loop.dt``, the record
    every ``loop.record_dt``; compiled once per `Loop`, batching and `reduce`.

    **Arguments:**
    - `loop`: a `Loop` (static); `params`: its `LoopParams`.
    - `batch_axes`: None (one rollout), or which fields of `params` carry a leading batch
      axis, as ``jax.vmap``'s in_axes: a `LoopParams` of 0 (batched) and None (shared),
      e.g. ``LoopParams(scenario=0, gains=None, clik=None, actuator=None)``, or 0 (all).
      The one batching rule: ``loop.evaluation = "auto"`` picks the evaluation by the batch
      size (`uvms_jax.dynamics.resolve_method`); on a CPU the Jacobian form runs the members
      one after another in one program (so each equals its own rollout bitwise), the
      recursive form and every form on an accelerator are vectorised
      (`uvms_jax.dynamics.batch_mode`).
    - `reduce`: None (the `RolloutResult`), or ``reduce(result, params) -> pytree`` applied
      to each member inside the compiled program (metrics, losses: a batch then returns
      small arrays). Static: give a function defined once (a new lambda per call compiles
      again).
    - `devices` (batched only; default ``jax.local_devices()``, this process's): with more than one, the batch is
      split over min(len(devices), batch) of them, padded to a multiple of that count with
      copies of its last member (computed, then dropped); members then equal their
      one-device values to rounding, not bitwise. `compiler_options`: XLA options (a dict).

    Differentiable and ``vmap``-able in `params`; concrete parameters are validated first
    (``ValueError`` naming the field, before compiling).

    **Returns:** the `RolloutResult` (or `reduce`'s output), with a leading batch axis when
    batched.

    The `SimConfig` form ``simulate(cfg, scenario, gains, clik, actuator_params=None, *,
    loop=None)`` runs `cfg`'s loop with the pieces of `loop` (a `ClosedLoop` or a `Loop`,
    default the paper's controller for ``cfg.case``).
    """
    if isinstance(loop, SimConfig):
        cfg = loop
        pieces = kwargs.pop("loop", None)
        if kwargs or batch_axes is not None or reduce is not None or devices is not None or compiler_options is not None:
            raise TypeError("simulate(cfg, scenario, gains, clik, actuator_params=None, *, loop=None): no other keywords")
        loop, params = Loop.from_config(validate_config(cfg), pieces), LoopParams(params, *args)
    elif args or kwargs:
        raise TypeError("simulate(loop, params, *, batch_axes=None, reduce=None, devices=None, compiler_options=None)")
    return compile_simulate(
        loop, params, batch_axes=batch_axes, reduce=reduce, devices=devices, compiler_options=compiler_options, aot=False
    )(params)


def compile_simulate(
    loop: Loop, params: LoopParams, *, batch_axes=None, reduce=None, devices=None, compiler_options=None, aot: bool = True
):
    """`simulate`'s program for parameters shaped like `params`, validated and compiled
    ahead of the first call: ``run = compile_simulate(loop, params, ...)``, then
    ``run(params)`` for any `LoopParams` of those shapes (e.g. the chunks of a sweep), with
    `simulate`'s arguments and batching rule. ``aot=False`` compiles at the first call."""
    _check_loop(loop)
    if loop.controller is None:
        raise ValueError("simulate: loop.controller is None: a loop without a controller is stepped with actions (step)")
    axes = _axes(batch_axes)
    _check_params(loop, params, axes)
    b = 1 if axes is None else batch_size(params, axes)
    check_config_budget(loop.config(), n_dof=params.scenario.params.n_dof, batch=b)
    opts = None if not compiler_options else tuple(sorted(dict(compiler_options).items()))
    if axes is None:
        fn = _compiled(_resolved(loop), None, None, None, reduce, opts)
        if aot:
            fn = fn.lower(*params).compile()
        return lambda params: fn(*params)
    lp = _resolved(loop, b)
    devices = jax.local_devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("simulate: devices = []: give at least one device (default: jax.local_devices())")
    mode = batch_mode(lp.evaluation, b, devices[0].platform)
    mesh = batch_mesh(devices[:b])
    fn = _compiled(lp, axes, mode, mesh, reduce, opts)
    pad = 0 if mesh is None else -b % mesh.size

    def place(params):
        args = tuple(params)
        if mesh is None:
            return jax.device_put(args, devices[0]) if devices[0] != jax.local_devices()[0] else args
        if pad:
            args = tuple(
                a if ax is None else jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]), a)
                for a, ax in zip(args, axes)
            )
        return place_on_mesh(args, axes, mesh)

    if aot:
        fn = fn.lower(*place(params)).compile()

    def run(params):
        res = fn(*place(params))
        return jax.tree_util.tree_map(lambda x: x[:b], res) if pad else res

    return run
