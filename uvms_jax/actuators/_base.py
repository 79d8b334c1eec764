"""The actuator seam: what the controller asks for, what the plant receives.

An actuator stands between the controller and the plant. It receives an `ActuatorRequest`
(time, measured state, the generalised force ``tau_zeta`` the controller asks for) and
returns the generalised force the plant receives, the time derivative of its own state
(integrated by the caller's ODE solver with the plant) and diagnostics. Like the
controllers it is a pair of pure functions, its parameters passed as an argument so that
``grad`` and ``vmap`` reach them.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from .._params import VEHICLE_DOF_NAMES
from ..kinematics import eta_from_zeta, j1, j2

__all__ = ["Actuator", "ActuatorRequest", "identity_actuator", "vehicle_jacobian"]


class ActuatorRequest(NamedTuple):
    """What the actuator stage receives at time t.

    **Fields:**
    - `t`: time, s.
    - `zeta`: generalised coordinates, shape (N,) (the measured true state).
    - `zeta_dot`: generalised velocities, shape (N,).
    - `tau_zeta`: generalised force the controller asks for, shape (N,).
    - `plant`: the true plant's response to a delivered force, ``plant(tau_zeta) ->
      zeta_ddot`` (Eq. 17 at this state, the loop's disturbance included), for a stage that
      must know the plant (`uvms_jax.actuators.prescribed_joints`); None outside a loop.
    """

    t: Any
    zeta: Any
    zeta_dot: Any
    tau_zeta: Any
    plant: Any = None


class Actuator(NamedTuple):
    """An actuator as a pair of pure functions.

    **Fields:**
    - `init`: ``init(act_params, model_params, dtype) -> state`` (a pytree, may be ``()``).
    - `dynamics`: ``dynamics(act_params, state, request, model_params) ->
      (tau_zeta_delivered (N,), state_dot, aux)``; ``state_dot`` has the structure of
      ``state``, ``aux`` holds diagnostics (a pytree of arrays, may be ``()``).
    """

    init: Callable
    dynamics: Callable


def _identity_init(act_params, model_params, dtype):
    return ()


def _identity_dynamics(act_params, state, request, model_params):
    return request.tau_zeta, (), ()


@functools.cache
def identity_actuator() -> Actuator:
    """The paper's ideal actuator: the plant receives exactly the requested force.

    **Returns:** an `Actuator` with state ``()`` and aux ``()`` (always the same object, so
    a closed loop built with it compiles once).
    """
    return Actuator(_identity_init, _identity_dynamics)


def vehicle_jacobian(model_params, zeta):
    """J, shape (n_vehicle, n_vehicle): body velocities of the free vehicle axes from the
    rates of the free vehicle coordinates (the free rows and columns of
    diag(J1(eta2), J2(eta2)), Eqs. 3-5).

    The generalised force of the vehicle coordinates is ``tau_zeta_v = J^T tau_body``.

    **Arguments:**
    - `model_params`: a `UVMSParams` (its static ``vehicle_dofs``).
    - `zeta`: generalised coordinates, shape (N,).

    **Returns:** shape (n_vehicle, n_vehicle).
    """
    eta, _ = eta_from_zeta(model_params, zeta)
    eta2 = eta[3:6]
    z = jnp.zeros((3, 3), eta.dtype)
    Jf = jnp.concatenate([jnp.concatenate([j1(eta2), z], 1), jnp.concatenate([z, j2(eta2)], 1)], 0)
    idx = free_axes(model_params)
    return Jf[np.ix_(idx, idx)]


def free_axes(model_params) -> np.ndarray:
    """Indices (static) of the free body axes among [u, v, w, p, q, r]."""
    return np.array([VEHICLE_DOF_NAMES.index(n) for n in model_params.vehicle_dofs], dtype=int)


def validation_error(message: str) -> ValueError:
    """A one-line ``ValueError`` (newlines folded)."""
    return ValueError(" ".join(str(message).split()))


def check_limits_and_lags(where: str, lo, hi, lo_name: str, hi_name: str, unit: str, tc, lag: bool) -> None:
    """The checks thrusters and joint motors share: every lower limit below its upper
    limit, every time constant positive (non-negative without a lag); ``ValueError``
    naming the first bad entry."""
    for i in range(len(lo)):
        if not lo[i] < hi[i]:
            raise validation_error(f"{where}.{lo_name}[{i}] = {lo[i]} >= {where}.{hi_name}[{i}] = {hi[i]}: min must be below max ({unit})")
    for i in range(len(tc)):
        if tc[i] < 0 or (lag and tc[i] <= 0):
            rng = "(0, inf) s" if lag else "[0, inf) s"
            raise validation_error(f"{where}.time_constant[{i}] = {tc[i]}: allowed range is {rng}")
