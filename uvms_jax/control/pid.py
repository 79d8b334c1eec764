"""A baseline at the level of generalised forces: a PID on the CLIKA reference.

``tau_zeta = -(K_p e1 + K_i int e1 dt + K_d z1)`` with ``e1 = zeta - zeta_r`` and
``z1 = zeta_dot - zeta_r_dot`` (each gain a diagonal, shape (n,)): no model, no observer.
It commands generalised forces (`Controller.command` "force"), so the loop passes
tau_zeta to the actuators unchanged, where the paper's laws command accelerations that
the loop multiplies by M_hat. `zero_controller` is the loop without control (tau_zeta = 0).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax.numpy as jnp

from .controllers import ControlInputs, Controller
from .gains import POSITIVE, Domain

__all__ = ["PIDGains", "PIDState", "pid_torque", "zero_controller"]


class PIDGains(NamedTuple):
    """Diagonal gains of `pid_torque`, each shape (n,): `kp` [N/m, N m/rad], `ki` [N/(m s),
    N m/(rad s)], `kd` [N s/m, N m s/rad], in the units of the coordinate's generalised force."""

    kp: Any
    ki: Any
    kd: Any


class PIDState(NamedTuple):
    """`int_e1`: the integral of e1 = zeta - zeta_r, shape (n,)."""

    int_e1: Any


@functools.cache
def pid_torque() -> Controller:
    """The PID of this module as a `Controller` commanding generalised forces.

    **Returns:** a `Controller` with ``command = "force"`` and ``gains = ("kp", "ki", "kd")``
    (kp, kd in (0, inf), ki in [0, inf): no integral action at 0);
    its `dynamics` returns ``(tau_zeta, PIDState derivative, {"e1": e1, "z1": z1})``.
    """

    def init(gains: PIDGains, n: int, dtype=None) -> PIDState:
        dtype = jnp.result_type(gains.kp, 1.0) if dtype is None else dtype
        return PIDState(int_e1=jnp.zeros((n,), dtype))

    def dynamics(gains: PIDGains, state: PIDState, inputs: ControlInputs):
        e1, z1 = inputs.e1, inputs.z1
        tau_zeta = -(gains.kp * e1 + gains.ki * state.int_e1 + gains.kd * z1)
        return tau_zeta, PIDState(int_e1=e1), {"e1": e1, "z1": z1}

    domains = (("kp", POSITIVE), ("ki", Domain(0.0, low_closed=True)), ("kd", POSITIVE))
    return Controller(init=init, dynamics=dynamics, command="force", gains=("kp", "ki", "kd"), domains=domains)


@functools.cache
def zero_controller() -> Controller:
    """No control: the command is tau_zeta = 0 (thrusters off, joints unactuated unless the
    actuator stage drives them, e.g. `uvms_jax.actuators.prescribed_joints`).

    **Returns:** a `Controller` commanding generalised forces, with state ``()``, no gains
    (``LoopParams.gains = ()``) and aux ``()``.
    """

    def init(gains, n: int, dtype=None):
        return ()

    def dynamics(gains, state, inputs: ControlInputs):
        return jnp.zeros_like(inputs.zeta), (), ()

    return Controller(init=init, dynamics=dynamics, command="force")
