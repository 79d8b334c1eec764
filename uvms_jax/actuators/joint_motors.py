"""Joint motors: torque limits per joint and an optional first-order torque lag.

The joint part of the controller's request, ``tau_q = tau_zeta[n_vehicle:]``, is limited to
``[torque_min, torque_max]`` per joint (hard clip, or the soft clip of
`uvms_jax.actuators.allocation.saturate` in smooth mode); with lag the delivered torque
follows ``tau_dot = (tau_cmd - tau) / tau_lag``.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._params import _pytree
from ._base import Actuator, check_limits_and_lags, validation_error
from .allocation import saturate

__all__ = ["MotorAux", "MotorParams", "MotorState", "joint_motors", "motor_params", "motor_stage", "validate_motors"]

# A torque within this fraction of its range from a limit counts as saturated (flags).
SATURATION_TOLERANCE = 1e-3


@_pytree(static=("lag", "smooth"))
class MotorParams:
    """One motor per joint.

    **Fields:**
    - `torque_min`, `torque_max`: limits per joint, N m, shape (n,).
    - `time_constant`: first-order lag per joint, s, shape (n,).
    - `sharpness`: b of the soft clip in smooth mode, 1/(N m) (scalar).
    - `lag`: static; False delivers the limited torque at once (no state).
    - `smooth`: static; True uses the soft clip.
    """

    torque_min: Any
    torque_max: Any
    time_constant: Any
    sharpness: Any
    lag: bool = False
    smooth: bool = False


class MotorState(NamedTuple):
    """The delivered joint torques, shape (n,), N m (with lag)."""

    torque: Any


class MotorAux(NamedTuple):
    """Diagnostics of the joint motors at one instant.

    **Fields:**
    - `torque_requested`: the controller's joint torques, shape (n,), N m.
    - `torque_command`: after the limits, shape (n,).
    - `torque`: delivered (after the lag), shape (n,).
    - `saturated`: 1.0 where the request lies beyond a limit (within 0.1 % of the range), shape (n,).
    """

    torque_requested: Any
    torque_command: Any
    torque: Any
    saturated: Any


def motor_params(
    torque_max,
    torque_min=None,
    time_constant=None,
    *,
    n_joints: int | None = None,
    smooth: bool = False,
    sharpness: float = 10.0,
    model_params=None,
    dtype=None,
) -> MotorParams:
    """Build and validate `MotorParams`.

    **Arguments:** `torque_max` (scalar or (n,)), `torque_min` (default ``-torque_max``),
    `time_constant` (None: no lag); `n_joints` (or `model_params`) to broadcast scalars;
    `smooth`, `sharpness`; `dtype` of the leaves.

    **Returns:** a validated `MotorParams`.
    """
    f = lambda x: jnp.asarray(x, dtype=dtype if dtype is not None else jnp.result_type(float))
    if n_joints is None:
        n_joints = model_params.n_joints if model_params is not None else int(np.size(torque_max))
    full = lambda x: jnp.broadcast_to(f(x), (n_joints,)) if np.ndim(x) == 0 else f(x)
    lag = time_constant is not None
    p = MotorParams(
        torque_min=full(-np.asarray(torque_max) if torque_min is None else torque_min),
        torque_max=full(torque_max),
        time_constant=full(0.0 if time_constant is None else time_constant),
        sharpness=f(sharpness),
        lag=lag,
        smooth=smooth,
    )
    return validate_motors(p, model_params)


def validate_motors(p: MotorParams, model_params=None, where: str = "motors") -> MotorParams:
    """Check `MotorParams` before compiling; ``ValueError`` naming the first bad field.

    Checks: shapes (n,) (n = the model's joint count when `model_params` is given), finite
    values, ``torque_min < torque_max``, time constants > 0 with lag (>= 0 without),
    sharpness > 0. Tracer leaves are skipped.

    **Returns:** `p` unchanged.
    """
    vals = {}
    for name in ("torque_min", "torque_max", "time_constant", "sharpness"):
        x = getattr(p, name)
        if isinstance(x, jax.core.Tracer):
            return p
        vals[name] = np.asarray(x)
    n = vals["torque_max"].shape[0] if vals["torque_max"].ndim == 1 else None
    if model_params is not None:
        n = model_params.n_joints
    for name in ("torque_min", "torque_max", "time_constant"):
        x = vals[name]
        if n is None or x.shape != (n,):
            raise validation_error(f"{where}.{name} has shape {x.shape}, expected ({n},) (one value per joint)")
    for name, x in vals.items():
        if not np.all(np.isfinite(x)):
            raise validation_error(f"{where}.{name} = {x.tolist()}: must be finite")
    check_limits_and_lags(where, vals["torque_min"], vals["torque_max"], "torque_min", "torque_max", "N m", vals["time_constant"], p.lag)
    if vals["sharpness"].shape != () or not vals["sharpness"] > 0:
        raise validation_error(f"{where}.sharpness = {vals['sharpness'].tolist()}: allowed range is (0, inf) 1/(N m), a scalar")
    return p


def _state_init(p: MotorParams, dtype):
    if not p.lag:
        return ()
    return MotorState(torque=jnp.zeros(jnp.shape(p.torque_max), dtype))


def motor_stage(p: MotorParams, state, request, model_params):
    """The joint part of the request through the motors.

    **Returns:** ``(tau_q (n_joints,), state_dot, MotorAux)``.
    """
    tau_q = request.tau_zeta[model_params.n_vehicle :]
    b = p.sharpness if p.smooth else None
    cmd = saturate(tau_q, p.torque_min, p.torque_max, b)
    if p.lag:
        tau = state.torque
        state_dot = MotorState(torque=(cmd - tau) / p.time_constant)
    else:
        tau, state_dot = cmd, ()
    tol = SATURATION_TOLERANCE * (p.torque_max - p.torque_min)
    sat = ((tau_q >= p.torque_max - tol) | (tau_q <= p.torque_min + tol)).astype(cmd.dtype)
    return tau, state_dot, MotorAux(tau_q, cmd, tau, sat)


@functools.cache
def joint_motors() -> Actuator:
    """Joint motors on the joint coordinates; the vehicle force passes unchanged.

    ``act_params`` is a `MotorParams`; the state a `MotorState` with lag, else ``()``;
    aux a `MotorAux`.

    **Returns:** an `Actuator`.
    """

    def init(act_params, model_params, dtype):
        return _state_init(act_params, dtype)

    def dynamics(act_params, state, request, model_params):
        tau_q, state_dot, aux = motor_stage(act_params, state, request, model_params)
        tau = jnp.concatenate([request.tau_zeta[: model_params.n_vehicle], tau_q])
        return tau, state_dot, aux

    return Actuator(init, dynamics)
