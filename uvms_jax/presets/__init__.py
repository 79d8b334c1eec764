"""Real vehicles as data: sourced parameter sets beside the paper's model.

``bluerov2-alpha5`` (file ``bluerov2_alpha5.toml``): a BlueROV2 Heavy (13.5 kg, 6 DOF,
8 Blue Robotics T200 thrusters) carrying a Reach Robotics Alpha 5 arm (4 revolute joints,
jaw fixed). The file records every number with its source and, where sources disagree, the
alternatives and the reason for the choice. Its tables:

- ``[model]``, ``[vehicle]``, ``[fluid]``: keys of `uvms_jax.UVMSParams`' groups
  (`VehicleParams` with Fossen's negative added-mass and damping signs).
- ``[thrusters]``: positions, directions (NED body axes, origin at CG), forward/reverse
  limits (N) and first-order lag time constants (s) of the eight thrusters.
- ``[arm_mount]``: pose of the arm's base frame in the vehicle frame.
- ``[arm_joints]``: the joints as a URDF places them (origin xyz, rpy, axis), joint ranges,
  torque limits and the fixed jaw (tool) offset.
- ``[arm_links]``: link masses, displaced volumes and centres of mass.

The functions here turn the tables into the package's pytrees::

    from uvms_jax.presets import preset_thrusters, preset_motors, preset_arm_joints, urdf_chain
    thr = preset_thrusters("bluerov2-alpha5")            # ThrusterParams
    joints, (R0, p0) = preset_arm_joints("bluerov2-alpha5")  # URDFJoints and the mount pose
    frames = urdf_chain(joints, q, base=(R0, p0))        # [(R, p)] of each joint, then the jaw
"""

from __future__ import annotations

import os
from importlib import resources

import jax.numpy as jnp

from .._config import load_toml, pytree_from_dict
from .._params import VehicleParams, paper_params
from ..actuators import MotorParams, ThrusterParams, motor_params, thruster_params
from ..kinematics import rzyx
from .urdf import (
    URDFJoints,
    axis_rotation,
    urdf_chain,
    urdf_joints,
    urdf_joints_from_xml,
    validate_urdf_joints,
)

__all__ = [
    "PRESETS",
    "URDFJoints",
    "axis_rotation",
    "load_preset",
    "preset_arm_joints",
    "preset_motors",
    "preset_path",
    "preset_thrusters",
    "preset_vehicle",
    "urdf_chain",
    "urdf_joints",
    "urdf_joints_from_xml",
    "validate_urdf_joints",
]

#: Preset names and their files in this package.
PRESETS = {"bluerov2-alpha5": "bluerov2_alpha5.toml"}


def preset_path(name: str) -> str:
    """Path of a preset's TOML file (``ValueError`` naming the allowed presets)."""
    if name not in PRESETS:
        raise ValueError(f"preset = {name!r}: must be one of {sorted(PRESETS)}")
    return os.fspath(resources.files(__package__).joinpath(PRESETS[name]))


def load_preset(name: str) -> dict:
    """A preset's tables as a dict (the TOML file parsed)."""
    return load_toml(preset_path(name))


def preset_vehicle(name: str = "bluerov2-alpha5", dtype=None) -> VehicleParams:
    """The preset's ``[vehicle]`` table as `VehicleParams` (every field given by the file)."""
    d = load_preset(name)["vehicle"]
    shapes = paper_params(dtype=dtype).vehicle  # the fields' shapes (every value is replaced)
    missing = sorted(set(VehicleParams.__dataclass_fields__) - set(d))
    if missing:
        raise ValueError(f"preset {name!r} [vehicle]: missing key(s) {missing}")
    return pytree_from_dict(shapes, d, "vehicle")


def preset_thrusters(
    name: str = "bluerov2-alpha5",
    *,
    allocation: str = "box_lsq",
    n_iter: int | None = None,
    lag: bool = True,
    smooth: bool = False,
    sharpness: float = 1.0,
    model_params=None,
    dtype=None,
) -> ThrusterParams:
    """The preset's ``[thrusters]`` table as validated `ThrusterParams`.

    **Arguments:** `allocation`, `n_iter`, `smooth`, `sharpness` as in
    `uvms_jax.actuators.thruster_params`; `lag` False ignores the time constants;
    `model_params` checks the rank of T on its free dofs.
    """
    t = load_preset(name)["thrusters"]
    return thruster_params(
        t["positions"],
        t["directions"],
        t["thrust_min"],
        t["thrust_max"],
        t["time_constant"] if lag else None,
        allocation=allocation,
        n_iter=n_iter,
        smooth=smooth,
        sharpness=sharpness,
        model_params=model_params,
        dtype=dtype,
    )


def preset_motors(
    name: str = "bluerov2-alpha5", *, time_constant=None, smooth: bool = False, sharpness: float = 10.0, dtype=None
) -> MotorParams:
    """The preset's joint torque limits (``[arm_joints] torque_max``, symmetric) as
    validated `MotorParams`; `time_constant` (s) adds a first-order lag."""
    tmax = load_preset(name)["arm_joints"]["torque_max"]
    return motor_params(tmax, None, time_constant, n_joints=len(tmax), smooth=smooth, sharpness=sharpness, dtype=dtype)


def preset_arm_joints(name: str = "bluerov2-alpha5", dtype=None):
    """The preset's arm: ``(URDFJoints, (R_mount, p_mount))``, the mount pose of the arm's
    base frame in the vehicle frame (``[arm_mount]``)."""
    d = load_preset(name)
    a, m = d["arm_joints"], d["arm_mount"]
    joints = urdf_joints(a["xyz"], a["rpy"], a["axis"], a["tool_xyz"], a["tool_rpy"], dtype=dtype)
    f = lambda x: jnp.asarray(x, dtype=dtype if dtype is not None else jnp.result_type(float))
    return joints, (rzyx(f(m["rpy"])), f(m["position"]))
