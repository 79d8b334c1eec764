"""Real vehicles as data: sourced parameter sets beside the paper's model.

``bluerov2-alpha5`` (file ``bluerov2_alpha5.toml``): a BlueROV2 Heavy (13.5 kg, 6 DOF,
8 Blue Robotics T200 thrusters) carrying a Reach Robotics Alpha 5 arm (4 revolute joints,
jaw fixed). ``bluerov2-alpha5-hinsdale`` (file ``bluerov2_alpha5_hinsdale.toml``): the BlueROV2
with foam, lead weights, a DVL and an Alpha 5 of the Hinsdale 2023 free-floating trials
(`uvms_jax.data`), with the source simulator's arm, mount and the map from the logged hardware
axes to its joint angles (``[joint_map]``, `preset_joint_map`). Each file records every number
with its source and, where sources disagree, the alternatives and the reason for the choice.
Their tables:

- ``[model]``, ``[vehicle]``, ``[fluid]``: keys of `uvms_jax.UVMSParams`' groups
  (`VehicleParams` with Fossen's negative added-mass and damping signs).
- ``[thrusters]``: positions, directions (NED body axes, origin at CG), forward/reverse
  limits (N) and first-order lag time constants (s) of the eight thrusters.
- ``[arm_mount]``: pose of the arm's base frame in the vehicle frame.
- ``[arm_joints]``: the joints as a URDF places them (origin xyz, rpy, axis), joint ranges
  (the plant's joint stops, `preset_joint_limits`), torque limits and the fixed jaw (tool)
  offset.
- ``[arm_links]``: link masses, displaced volumes and centres of mass.

The functions here turn the tables into the package's pytrees::

    from uvms_jax.presets import preset_thrusters, preset_motors, preset_arm_joints, urdf_chain
    thr = preset_thrusters("bluerov2-alpha5")            # ThrusterParams
    joints, (R0, p0) = preset_arm_joints("bluerov2-alpha5")  # URDFJoints and the mount pose
    frames = urdf_chain(joints, q, base=(R0, p0))        # [(R, p)] of each joint, then the jaw
"""

from __future__ import annotations

import math
import os
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np

from .._config import load_toml, pytree_from_dict
from .._params import ArmParams, FluidParams, UncertaintyParams, UVMSParams, VehicleParams, paper_params, validate_params
from ..actuators import MotorParams, ThrusterParams, UVMSActuatorParams, motor_params, thruster_params
from ..kinematics import rzyx
from ..runtime import warn_if_float32
from .urdf import (
    DHArm,
    URDFJoints,
    axis_rotation,
    dh_from_urdf,
    urdf_chain,
    urdf_joints,
    urdf_joints_from_xml,
    validate_urdf_joints,
)

__all__ = [
    "PRESETS",
    "DHArm",
    "URDFJoints",
    "axis_rotation",
    "dh_from_urdf",
    "load_preset",
    "preset_arm_joints",
    "preset_joint_limits",
    "preset_joint_map",
    "preset_actuators",
    "preset_motors",
    "preset_params",
    "preset_scenario",
    "preset_path",
    "preset_thrusters",
    "preset_vehicle",
    "urdf_chain",
    "urdf_joints",
    "urdf_joints_from_xml",
    "validate_urdf_joints",
]

#: Preset names and their files in this package.
PRESETS = {"bluerov2-alpha5": "bluerov2_alpha5.toml", "bluerov2-alpha5-hinsdale": "bluerov2_alpha5_hinsdale.toml"}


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


def preset_joint_limits(name: str = "bluerov2-alpha5", *, dt: float | None = None, smooth: bool = False, width: float = 1e-3, dtype=None):
    """The preset's joint ranges (``[arm_joints] lower``, ``upper``) as the plant's joint
    stops, `uvms_jax.dynamics.JointLimits`: the file's critically damped stops
    (``limit_stiffness``, ``limit_damping``: `uvms_jax.dynamics.limit_gains` at the
    preset's ``[initial] zeta0`` for the step ``limit_dt``). With `dt` the contact frequency
    is 1 / `dt` instead (k scaled by (limit_dt / dt)^2, c by limit_dt / dt), so that RK4
    with step `dt` (up to 2.7 `dt`) integrates the stops stably.
    """
    from ..dynamics import joint_limits

    a = load_preset(name)["arm_joints"]
    s = 1.0 if dt is None else float(a["limit_dt"]) / float(dt)
    if not (s > 0 and math.isfinite(s)):
        raise ValueError(f"preset_joint_limits: dt = {dt!r}: allowed range is (0, inf) s")
    k, c = np.asarray(a["limit_stiffness"], float) * s**2, np.asarray(a["limit_damping"], float) * s
    return joint_limits(a["lower"], a["upper"], k, c, smooth=smooth, width=width, dtype=dtype)


def preset_joint_map(name: str = "bluerov2-alpha5-hinsdale"):
    """The preset's ``[joint_map]`` as a `uvms_jax.data.JointMap` (model joint angle
    ``q_i = sign_i axis_i + offset_i`` of the logged hardware axes); the identity for a preset
    without that table."""
    from ..data.logs import JOINT_AXES, JointMap

    d = load_preset(name).get("joint_map")
    if d is None:
        return JointMap()
    if tuple(d["axes"]) != JOINT_AXES:
        raise ValueError(f"preset {name!r} [joint_map] axes = {d['axes']}: must be {list(JOINT_AXES)}")
    return JointMap(tuple(float(x) for x in d["sign"]), tuple(float(x) for x in d["offset"]))


def preset_params(name: str = "bluerov2-alpha5", dtype=None, *, joint_limits: bool = True) -> UVMSParams:
    """The preset as a validated `UVMSParams`: the vehicle, the arm and the water, and the
    arm's joint ranges as the plant's joint stops where the file gives their gains
    (`preset_joint_limits`; `joint_limits` False leaves them out).

    The arm's URDF-style joints (``[arm_joints]``, mounted by ``[arm_mount]``) become a
    modified DH table (`dh_from_urdf`: the same joint axes, joint angles and tool point).
    Link i is the model's cylinder along its DH offsets with the radius giving the
    datasheet's displaced volume and one density per link giving its mass (``[arm_links]``;
    their centres of mass are not used). Link 0, fixed to the vehicle, is added to the
    vehicle's mass and buoyancy. The end effector's frame is DH frame n; the URDF tool
    frame is ``R_n @ dh_from_urdf(...).tool_rotation``.

    **Returns:** `UVMSParams` with ``vehicle_dofs`` and ``fluid`` from ``[model]``.
    """
    d = load_preset(name)
    if dtype is None:
        warn_if_float32()
    f = lambda x: jnp.asarray(x, dtype=dtype if dtype is not None else jnp.result_type(float))
    with jax.enable_x64(True):  # the table is a float64 constant whatever the run's precision
        joints, (R0, p0) = preset_arm_joints(name, dtype=np.float64)
        dh = dh_from_urdf(joints, (np.asarray(R0), np.asarray(p0)))
    links = d["arm_links"]
    m, V = np.asarray(links["mass"], float), np.asarray(links["volume"], float)
    n = len(dh.d)
    if m.shape != (n + 1,) or V.shape != (n + 1,):
        raise ValueError(f"preset {name!r} [arm_links]: mass and volume need {n + 1} entries (link 0, then one per joint)")
    a_next = np.concatenate([dh.a[1:], [0.0]])
    length = np.abs(dh.d) + np.abs(a_next)
    radius = np.sqrt(V[1:] / (math.pi * length))
    fl = d["fluid"]
    veh = preset_vehicle(name, dtype=dtype)
    m_v = float(veh.mass)
    buoyancy = float(veh.buoyancy_ratio) * m_v + fl["density"] * V[0]  # kg of water displaced
    vehicle = jax.tree_util.tree_map(f, veh.replace(mass=m_v + m[0], buoyancy_ratio=buoyancy / (m_v + m[0])))
    arm = ArmParams(
        alpha=f(dh.alpha),
        a=f(dh.a),
        d=f(dh.d),
        theta_offset=f(dh.theta_offset),
        base_position=f(dh.base_position),
        base_rpy=f(dh.base_rpy),
        tool_offset=f(dh.tool_offset),
        link_radius=f(radius),
        density=f(m[1:] / V[1:]),
        n_joints=n,
    )
    fluid = FluidParams(**{k: f(fl[k]) for k in ("density", "drag_coefficient", "added_mass_coefficient", "current", "gravity")})
    unc = UncertaintyParams(**{k: f(v) for k, v in d["uncertainty"].items()})
    model = d["model"]
    p = UVMSParams(
        vehicle=vehicle,
        arm=arm,
        fluid_params=fluid,
        uncertainty=unc,
        vehicle_dofs=tuple(model["vehicle_dofs"]),
        fluid=bool(model["fluid"]),
        n_quad=int(model.get("n_quad", 6)),
        # stops where the file gives their gains (a preset without them has no stops)
        joint_limits=preset_joint_limits(name, dtype=dtype) if joint_limits and "limit_stiffness" in d["arm_joints"] else None,
    )
    return validate_params(p)


def preset_scenario(name: str = "bluerov2-alpha5", params: UVMSParams | None = None, dtype=None):
    """The preset's task: `uvms_jax.simulation.paper_scenario` of its model with the
    preset's ``[initial] zeta0`` and ``[trajectory]`` (Eq. 42's shape scaled to the vehicle)
    and Section 4's disturbances by coordinate name.

    **Arguments:** `params`: the model (default `preset_params(name)`).
    **Returns:** a `uvms_jax.simulation.Scenario`.
    """
    from ..kinematics import paper_trajectory
    from ..simulation import paper_scenario

    d = load_preset(name)
    p = preset_params(name, dtype) if params is None else params
    if params is not None:  # the preset's zeta0 is ordered by its own coordinates
        own = tuple(preset_params(name, dtype).dof_names)
        if tuple(p.dof_names) != own:
            raise ValueError(
                f"preset_scenario({name!r}, params): params has the coordinates {list(p.dof_names)}, the preset's "
                f"[initial] zeta0 is given in its own {list(own)}; pass params of that model (preset_params({name!r}), "
                "changed as needed) or build the scenario with uvms_jax.paper_scenario(params, zeta0=...)"
            )
    sc = paper_scenario(p, dtype, zeta0=d["initial"]["zeta0"])
    return sc.replace(trajectory=pytree_from_dict(paper_trajectory(dtype), d["trajectory"], "trajectory"))


def preset_actuators(
    name: str = "bluerov2-alpha5", *, allocation: str = "box_lsq", smooth: bool = False, model_params: UVMSParams | None = None, dtype=None
) -> UVMSActuatorParams:
    """The preset's thrusters (`preset_thrusters`, with lag) and joint motors
    (`preset_motors`) for `uvms_jax.actuators.thrusters_and_motors`.

    **Arguments:** `allocation`: "clip", "redistributed" or "box_lsq"; `smooth`: the
    differentiable soft limits; `model_params`: checks T's rank on the model's free dofs.
    """
    return UVMSActuatorParams(
        preset_thrusters(name, allocation=allocation, smooth=smooth, model_params=model_params, dtype=dtype),
        preset_motors(name, smooth=smooth, dtype=dtype),
    )
