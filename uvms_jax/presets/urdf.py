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

import math
import xml.etree.ElementTree as ET
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._params import _pytree
from ..actuators._base import validation_error
from ..kinematics import euler_from_rotation, rzyx, smtrx
from ..kinematics._entries import dh_rows

__all__ = [
    "DHArm",
    "URDFJoints",
    "dh_from_urdf",
    "axis_rotation",
    "urdf_chain",
    "urdf_joints",
    "urdf_joints_from_xml",
    "validate_urdf_joints",
]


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


class DHArm(NamedTuple):
    """A URDF-style chain written as a modified (Craig) DH table (`dh_from_urdf`).

    - `alpha`, `a`, `d`, `theta_offset`: the table (Table 3's columns), shape (n,) each
      (rad, m, m, rad); joint i's angle is ``theta_i = q_i + theta_offset_i``.
    - `base_position`, `base_rpy`: DH frame 0 in the parent frame of the chain's base (m,
      rad; ``rzyx(base_rpy)`` is its rotation).
    - `tool_offset`: the tool point in DH frame n, m (3,).
    - `tool_rotation`: the tool frame's rotation in DH frame n, (3, 3): the URDF tool frame
      is ``R_n tool_rotation`` at every q.
    """

    alpha: np.ndarray
    a: np.ndarray
    d: np.ndarray
    theta_offset: np.ndarray
    base_position: np.ndarray
    base_rpy: np.ndarray
    tool_offset: np.ndarray
    tool_rotation: np.ndarray


def _unit(v):
    return v / np.linalg.norm(v)


def _perpendicular(z, hint):
    """A unit vector normal to z: `hint` with its z component removed, else any normal."""
    for h in (hint, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        v = h - (h @ z) * z
        if np.linalg.norm(v) > 1e-9:
            return _unit(v)
    raise AssertionError("unreachable: x and y cannot both be parallel to z")


def dh_from_urdf(joints: URDFJoints, base=None, tol: float = 1e-9) -> DHArm:
    """The modified DH table of a URDF-style chain of revolute joints (exact, any placement).

    Every serial chain of revolute joints has one: joint axis i is the z axis of DH frame
    i; frame i's origin is the foot on axis i of the common normal to axis i + 1, and x_i
    runs along that normal (Craig, *Introduction to Robotics*, Section 3.4). Where the
    normal is not unique the choice keeps d_i = 0 (parallel axes) or takes x_i = z_i x
    z_{i+1} (intersecting axes). Frame 0 shares axis 1 and its origin is the foot of the
    chain's base origin on it; frame n's origin is the foot of the tool point on axis n.
    Joint i turns by q_i about the URDF axis, so the joint angles are the URDF's:
    ``theta_offset`` makes q = 0 the URDF's zero pose.

    Computed in float64 NumPy at q = 0 (a compile-time constant, as the DH table is);
    every row is checked by rebuilding its transform (``ValueError`` past 1e-9).

    **Arguments:** `joints`: `URDFJoints` (n joints); `base`: ``(R, p)``, the chain base's
    pose in the parent frame (default identity); `tol`: lengths and sines below it count as
    zero (m).

    **Returns:** `DHArm`.
    """
    with jax.enable_x64(True):  # float64 whatever the precision JAX runs in
        return _dh_from_urdf(joints, base, tol)


def _dh_from_urdf(joints: URDFJoints, base, tol: float) -> DHArm:
    validate_urdf_joints(joints)
    xyz, rpy, axis = (np.asarray(getattr(joints, k), float) for k in ("xyz", "rpy", "axis"))
    n = xyz.shape[0]
    R = np.eye(3) if base is None else np.asarray(base[0], float)
    p = np.zeros(3) if base is None else np.asarray(base[1], float)
    p_base = p.copy()
    P, Z = [], []
    for i in range(n):
        p = p + R @ xyz[i]
        R = R @ np.asarray(rzyx(rpy[i]))
        P.append(p)
        Z.append(_unit(R @ axis[i]))
    p_tool = p + R @ np.asarray(joints.tool_xyz, float)
    R_tool = R @ np.asarray(rzyx(np.asarray(joints.tool_rpy, float)))

    # Origins O_i and x axes X_i of DH frames 1..n (index i - 1), feet F_i of x_{i-1} on axis i.
    origin, X = [None] * n, [None] * n
    foot = P[0] + ((p_base - P[0]) @ Z[0]) * Z[0]  # frame 0's origin = F_1
    O0 = foot
    for i in range(n - 1):
        za, zb, Pa, Pb = Z[i], Z[i + 1], P[i], P[i + 1]
        c = np.cross(za, zb)
        s = np.linalg.norm(c)
        w = Pb - Pa
        if s > tol:  # skew or intersecting: the unique common normal
            Oa = Pa + (np.cross(w, zb) @ c) / s**2 * za
            Fb = Pb + (np.cross(w, za) @ c) / s**2 * zb
        else:  # parallel: the normal through F_i, so that d_i = 0
            Oa = foot
            Fb = Pb + ((Oa - Pb) @ zb) * zb
        v = Fb - Oa
        if np.linalg.norm(v) > tol:
            X[i] = _unit(v)
        elif s > tol:
            X[i] = c / s
        else:  # the same line: keep the previous x
            X[i] = _perpendicular(za, X[i - 1] if i else _perpendicular(za, np.array([1.0, 0.0, 0.0])))
        origin[i] = Oa
        foot = Fb
    zn = Z[-1]
    origin[-1] = P[-1] + ((p_tool - P[-1]) @ zn) * zn
    off = p_tool - origin[-1]
    X[-1] = _unit(off) if np.linalg.norm(off) > tol else _perpendicular(zn, X[-2] if n > 1 else np.array([1.0, 0.0, 0.0]))

    def frame(o, x, z):
        H = np.eye(4)
        H[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
        H[:3, 3] = o
        return H

    Hs = [frame(O0, X[0], Z[0])] + [frame(origin[i], X[i], Z[i]) for i in range(n)]
    alpha, a, d, theta = (np.zeros(n) for _ in range(4))
    for i in range(n):
        T = np.linalg.solve(Hs[i], Hs[i + 1])  # {i}_T_{i+1}
        alpha[i] = math.atan2(-T[1, 2], T[2, 2])
        theta[i] = math.atan2(-T[0, 1], T[0, 0])
        a[i] = T[0, 3]
        d[i] = -T[1, 3] * math.sin(alpha[i]) + T[2, 3] * math.cos(alpha[i])
        (R_rows, p_dh) = dh_rows(alpha[i], a[i], d[i], theta[i])
        T_dh = np.eye(4)
        T_dh[:3, :3] = np.array([[float(x) for x in row] for row in R_rows])
        T_dh[:3, 3] = [float(x) for x in p_dh]
        if np.max(np.abs(T_dh - T)) > 1e-9:
            raise ValueError(f"dh_from_urdf: joint {i + 1} has no DH row (residual {np.max(np.abs(T_dh - T)):.3g})")
    R0 = Hs[0][:3, :3]
    rpy0 = np.asarray(euler_from_rotation(R0))
    if np.max(np.abs(np.asarray(rzyx(rpy0)) - R0)) > 1e-9:
        raise ValueError("dh_from_urdf: DH frame 0 is at pitch +-pi/2 in the base frame (no roll-pitch-yaw)")
    Rn = Hs[-1][:3, :3]
    return DHArm(
        alpha=alpha,
        a=a,
        d=d,
        theta_offset=theta,
        base_position=O0,
        base_rpy=rpy0,
        tool_offset=Rn.T @ off,
        tool_rotation=Rn.T @ R_tool,
    )
