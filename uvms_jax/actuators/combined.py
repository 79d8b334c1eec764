"""Thrusters on the vehicle coordinates and motors on the joints, as one actuator."""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax.numpy as jnp

from .._params import _pytree
from ._base import Actuator
from .joint_motors import MotorParams, motor_stage, validate_motors
from .joint_motors import _state_init as _motor_init
from .thrusters import ThrusterParams, thruster_stage, validate_thrusters
from .thrusters import _state_init as _thruster_init

__all__ = ["UVMSActuatorAux", "UVMSActuatorParams", "UVMSActuatorState", "thrusters_and_motors", "validate_actuators"]


@_pytree
class UVMSActuatorParams:
    """**Fields:** `thrusters`: a `ThrusterParams`; `motors`: a `MotorParams`."""

    thrusters: ThrusterParams
    motors: MotorParams


class UVMSActuatorState(NamedTuple):
    """**Fields:** `thrusters`: `ThrusterState` or ``()``; `motors`: `MotorState` or ``()``."""

    thrusters: Any
    motors: Any


class UVMSActuatorAux(NamedTuple):
    """**Fields:** `thrusters`: a `ThrusterAux`; `motors`: a `MotorAux`."""

    thrusters: Any
    motors: Any


def validate_actuators(p: UVMSActuatorParams, model_params=None) -> UVMSActuatorParams:
    """`validate_thrusters` and `validate_motors` on the two parts (fields named
    ``actuators.thrusters.*`` and ``actuators.motors.*``).

    **Returns:** `p` unchanged.
    """
    validate_thrusters(p.thrusters, model_params, where="actuators.thrusters")
    validate_motors(p.motors, model_params, where="actuators.motors")
    return p


@functools.cache
def thrusters_and_motors() -> Actuator:
    """Thrusters (allocation, limits, lag) on the vehicle coordinates and joint motors
    (limits, optional lag) on the joints.

    ``act_params`` is a `UVMSActuatorParams`; state a `UVMSActuatorState`; aux a
    `UVMSActuatorAux`.

    **Returns:** an `Actuator`.
    """

    def init(act_params, model_params, dtype):
        return UVMSActuatorState(_thruster_init(act_params.thrusters, dtype), _motor_init(act_params.motors, dtype))

    def dynamics(act_params, state, request, model_params):
        tau_v, dv, aux_v = thruster_stage(act_params.thrusters, state.thrusters, request, model_params)
        tau_q, dq, aux_q = motor_stage(act_params.motors, state.motors, request, model_params)
        return jnp.concatenate([tau_v, tau_q]), UVMSActuatorState(dv, dq), UVMSActuatorAux(aux_v, aux_q)

    return Actuator(init, dynamics)
