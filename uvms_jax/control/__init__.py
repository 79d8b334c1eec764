"""Controllers of Section 4 (cases 1-4), their sliding surfaces and the Table 4 gains; a
force-level PID baseline (`pid_torque`)."""

from .controllers import (
    CASE_NAMES,
    CASES,
    COMMANDS,
    ControlInputs,
    Controller,
    ControllerAux,
    ControllerState,
    make_controller,
)
from .gains import (
    GAIN_DOMAINS,
    PER_COORDINATE_FIELDS,
    POSITIVE,
    SCALAR_FIELDS,
    UNIT,
    Domain,
    Gains,
    gains_from_dict,
    gains_to_dict,
    paper_gains,
    validate_gains,
)
from .pid import PIDGains, PIDState, pid_torque, zero_controller
from .surfaces import s, z0, z0_dot, z2

__all__ = [
    "Domain",
    "GAIN_DOMAINS",
    "POSITIVE",
    "UNIT",
    "Gains",
    "PER_COORDINATE_FIELDS",
    "SCALAR_FIELDS",
    "paper_gains",
    "validate_gains",
    "gains_to_dict",
    "gains_from_dict",
    "ControlInputs",
    "ControllerState",
    "ControllerAux",
    "Controller",
    "make_controller",
    "CASES",
    "COMMANDS",
    "CASE_NAMES",
    "PIDGains",
    "PIDState",
    "pid_torque",
    "zero_controller",
    "z0",
    "z2",
    "s",
    "z0_dot",
]
