"""Actuators between the controller and the plant: thrusters (configuration matrix,
saturation-aware allocation, asymmetric limits, first-order lag), joint motors (torque
limits, optional lag), their combination, prescribed joint motion (`prescribed_joints`), and metrics over their
diagnostics.

Every actuator is an `Actuator` pair ``(init, dynamics)`` of pure functions with its
parameters passed as a pytree argument: jit-able, vmappable and differentiable (the
``smooth`` parameter switch gives C-infinity limits for gradient-based tuning).
"""

from ._base import Actuator, ActuatorRequest, identity_actuator, vehicle_jacobian
from .allocation import (
    ALLOCATIONS,
    allocate,
    allocate_box_lsq,
    allocate_clipped,
    allocate_pinv,
    allocate_redistributed,
    outside_limits,
    saturate,
)
from .combined import (
    UVMSActuatorAux,
    UVMSActuatorParams,
    UVMSActuatorState,
    thrusters_and_motors,
    validate_actuators,
)
from .joint_motors import (
    MotorAux,
    MotorParams,
    MotorState,
    joint_motors,
    motor_params,
    motor_stage,
    validate_motors,
)
from .metrics import (
    ENERGY_EXPONENT,
    METRIC_UNITS,
    MotorMetrics,
    ThrusterMetrics,
    actuator_metric_columns,
    actuator_metrics,
    energy_proxy,
    motor_metrics,
    peak_abs,
    rms_error,
    saturation_fraction,
    thruster_metrics,
    time_average,
    time_integral,
)
from .prescribed import prescribed_joints
from .thrusters import (
    ThrusterAux,
    ThrusterParams,
    ThrusterState,
    thruster_configuration,
    thruster_params,
    thruster_stage,
    thrusters,
    validate_thrusters,
)

__all__ = [
    "METRIC_UNITS",
    "actuator_metric_columns",
    "ALLOCATIONS",
    "ENERGY_EXPONENT",
    "Actuator",
    "ActuatorRequest",
    "MotorAux",
    "MotorMetrics",
    "MotorParams",
    "MotorState",
    "ThrusterAux",
    "ThrusterMetrics",
    "ThrusterParams",
    "ThrusterState",
    "UVMSActuatorAux",
    "UVMSActuatorParams",
    "UVMSActuatorState",
    "actuator_metrics",
    "allocate",
    "allocate_box_lsq",
    "allocate_clipped",
    "allocate_pinv",
    "allocate_redistributed",
    "energy_proxy",
    "identity_actuator",
    "joint_motors",
    "motor_metrics",
    "motor_params",
    "motor_stage",
    "outside_limits",
    "peak_abs",
    "prescribed_joints",
    "rms_error",
    "saturate",
    "saturation_fraction",
    "thruster_configuration",
    "thruster_metrics",
    "thruster_params",
    "thruster_stage",
    "thrusters",
    "thrusters_and_motors",
    "time_average",
    "time_integral",
    "validate_actuators",
    "validate_motors",
    "validate_thrusters",
    "vehicle_jacobian",
]
