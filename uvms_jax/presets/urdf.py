"""Joints placed as a URDF places them: origin (xyz, rpy) in the parent frame, then a
rotation by the joint angle about an axis of the child frame.

Joint i's frame in the base frame is

    H_i = H_{i-1} Trans(xyz_i) Rot(rpy_i) Rot(axis_i, q_i),      H_0 = the base pose,

with ``Rot(rpy) = R_z(yaw) R_y(pitch) R_x(roll)`` (URDF's fixed-axis roll-pitch-yaw, the same
matrix as `uvms_jax.kinematics.rzyx`) and ``Rot(axis, q)`` by Rodrigues' formula
``I + sin q S(a) + (1 - cos q) S(a)^2`` (a the unit axis, S of `uvms_jax.kinematics.smtrx`).
This general placement covers tables that a (modified) DH table cannot write directly.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._params import _pytree
from ..actuators._base import validation_error
from ..kinematics import rzyx, smtrx

__all__ = ["URDFJoints", "axis_rotation", "urdf_chain", "urdf_joints", "urdf_joints_from_xml", "validate_urdf_joints"]


@_pytree
class URDFJoints:
    """A serial chain of revolute joints, URDF-style.

    **Fields:**
    - `xyz`: joint origins in the parent frame, m, shape (n, 3).
    - `rpy`: origin rotations (roll, pitch, yaw), rad, shape (n, 3).
    - `axis`: rotation axes in the joint frame, shape (n, 3) (normalised when used).
    - `tool_xyz`, `tool_rpy`: a fixed joint after the last one (the tool point), shape (3,).
    """

    xyz: Any
    rpy: Any
    axis: Any
    tool_xyz: Any
    tool_rpy: Any


def urdf_joints(xyz, rpy, axis, tool_xyz=(0.0, 0.0, 0.0), tool_rpy=(0.0, 0.0, 0.0), *, dtype=None, where="arm_joints"):
    """Build and validate `URDFJoints` from nested lists or arrays."""
    f = lambda x: jnp.asarray(x, dtype=dtype if dtype is not None else jnp.result_type(float))
    j = URDFJoints(f(xyz), f(rpy), f(axis), f(tool_xyz), f(tool_rpy))
    return validate_urdf_joints(j, where)


def validate_urdf_joints(j: URDFJoints, where: str = "arm_joints") -> URDFJoints:
    """Shapes (n, 3) and (3,), finite values and non-zero axes; ``ValueError`` naming the field.

    **Returns:** `j` unchanged.
    """
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(j)):
        return j
    n = np.shape(j.xyz)[0] if np.ndim(j.xyz) == 2 else None
    for name, shape in (("xyz", (n, 3)), ("rpy", (n, 3)), ("axis", (n, 3)), ("tool_xyz", (3,)), ("tool_rpy", (3,))):
        x = np.asarray(getattr(j, name))
        if n is None or n < 1 or x.shape != shape:
            raise validation_error(f"{where}.{name} has shape {x.shape}, expected {shape if n else '(n, 3), n >= 1'}")
        if not np.all(np.isfinite(x)):
            raise validation_error(f"{where}.{name} = {x.tolist()}: must be finite")
    length = np.linalg.norm(np.asarray(j.axis), axis=1)
    for i in range(n):
        if length[i] <= 1e-12:
            raise validation_error(f"{where}.axis[{i}]: zero length (a joint axis must be a non-zero vector)")
    return j


def axis_rotation(axis, q):
    """Rotation by angle q about the axis (normalised), Rodrigues' formula.

    **Arguments:** `axis`: shape (3,); `q`: scalar, rad. **Returns:** shape (3, 3).
    """
    a = jnp.asarray(axis)
    K = smtrx(a / jnp.linalg.norm(a))
    return jnp.eye(3, dtype=K.dtype) + jnp.sin(q) * K + (1.0 - jnp.cos(q)) * (K @ K)


def urdf_chain(joints: URDFJoints, q, base=None) -> list:
    """Frames of a URDF-style chain (module docstring).

    **Arguments:**
    - `joints`: a `URDFJoints` with n joints.
    - `q`: joint angles, shape (n,), rad.
    - `base`: optional ``(R, p)``, the pose of the chain's base frame (default identity).

    **Returns:** a list of n + 1 pairs ``(R (3, 3), p (3,))``: the frames of joints 1..n
    after their rotation, then the tool frame, each in the base's parent frame.
    """
    q = jnp.asarray(q)
    dtype = jnp.result_type(q, joints.xyz)
    if base is None:
        R, p = jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype)
    else:
        R, p = jnp.asarray(base[0], dtype), jnp.asarray(base[1], dtype)
    out = []
    for i in range(joints.xyz.shape[0]):
        p = p + R @ joints.xyz[i]
        R = R @ rzyx(joints.rpy[i]) @ axis_rotation(joints.axis[i], q[i])
        out.append((R, p))
    out.append((R @ rzyx(joints.tool_rpy), p + R @ joints.tool_xyz))
    return out


def _floats(text, what, default):
    if text is None:
        return list(default)
    try:
        v = [float(x) for x in text.split()]
    except ValueError:
        v = []
    if len(v) != 3:
        raise validation_error(f"{what} = {text!r}: expected three numbers")
    return v


def urdf_joints_from_xml(text: str, joint_names, tool_joint: str | None = None, *, dtype=None) -> URDFJoints:
    """Read the named joints (in chain order) from the text of a URDF file.

    Reads each ``<joint name=...>``'s ``<origin xyz rpy>`` and ``<axis xyz>`` (URDF defaults:
    zero origin, axis (1, 0, 0)); `tool_joint` names a fixed joint giving the tool frame.

    **Returns:** validated `URDFJoints` (``ValueError`` naming a missing joint or bad field).
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise validation_error(f"urdf: not valid XML ({e})") from None
    found = {j.get("name"): j for j in root.iter("joint")}

    def origin(name):
        if name not in found:
            raise validation_error(f"urdf: joint {name!r} not found; joints in the file: {sorted(found)}")
        o = found[name].find("origin")
        xyz = _floats(None if o is None else o.get("xyz"), f"urdf joint {name} origin xyz", (0, 0, 0))
        rpy = _floats(None if o is None else o.get("rpy"), f"urdf joint {name} origin rpy", (0, 0, 0))
        return xyz, rpy

    xyz, rpy, axis = [], [], []
    for name in joint_names:
        x, r = origin(name)
        a = found[name].find("axis")
        xyz.append(x)
        rpy.append(r)
        axis.append(_floats(None if a is None else a.get("xyz"), f"urdf joint {name} axis", (1, 0, 0)))
    tx, tr = origin(tool_joint) if tool_joint is not None else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    return urdf_joints(xyz, rpy, axis, tx, tr, dtype=dtype, where="urdf")
