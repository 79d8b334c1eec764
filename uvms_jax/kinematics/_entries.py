"""Forward kinematics, the end-effector Jacobian and the CLIKA law written entry by entry.

The same quantities as `_forward` and `_clik` (Eqs. A2, A3, A11, 8-11), held as tuples of
scalar arrays (`uvms_jax._scalar`): the known zeros of the DH rotations, of the joint axes
and of the fixed vehicle coordinates are dropped at trace time, the 6x6 solve of the
pseudo-inverse is an unrolled Cholesky factorisation, and under ``vmap`` every entry is one
contiguous (batch,) array. Used when a model's ``evaluation`` is "recursive" (`uvms_jax.UVMSParams`);
`clik_velocity` of such a model is the public entry.

The chain of the arm's frames (`arm_mount`, `arm_links`, `chain`, `pose`, `ee_point`) is
the one home of the forward kinematics' composition: written against a vector namespace
(`uvms_jax._vec`), it serves the array form (`_forward`) and the recursive dynamics too.
"""

from __future__ import annotations

import jax.numpy as jnp

from .. import _scalar as S
from .._params import VEHICLE_DOF_NAMES, UVMSParams
from .._vec import ENTRIES

__all__ = [
    "CLIK_LAWS",
    "cs",
    "rzyx_entries",
    "j2_entries",
    "j3_entries",
    "vehicle_entries",
    "dh_rows",
    "dh_entries",
    "homogeneous",
    "pose",
    "apply",
    "arm_mount",
    "arm_links",
    "chain",
    "ee_point",
    "ee_entries",
    "quat_from_rotation_entries",
    "quat_from_euler_entries",
    "euler_from_rotation_entries",
    "quaternion_error_entries",
]

#: The CLIKA laws: Eq. (10) ("quaternion") and Eq. (9) ("euler").
CLIK_LAWS = ("quaternion", "euler")


def cs(x):
    """(cos x, sin x), structural (1.0, 0.0) for a structural zero."""
    if S.is_zero(x):
        return 1.0, 0.0
    return jnp.cos(x), jnp.sin(x)


def rzyx_entries(phi, theta, psi):
    """Rows of Rz(psi) Ry(theta) Rx(phi) (`rzyx`, Eq. 3's J1^T)."""
    cf, sf = cs(phi)
    ct, st = cs(theta)
    cp, sp = cs(psi)
    m = S.mul
    return (
        (m(cp, ct), S.add(S.neg(m(sp, cf)), m(m(cp, st), sf)), S.add(m(sp, sf), m(m(cp, cf), st))),
        (m(sp, ct), S.add(m(cp, cf), m(m(sf, st), sp)), S.add(S.neg(m(cp, sf)), m(m(st, sp), cf))),
        (S.neg(st), m(ct, sf), m(ct, cf)),
    )


def vehicle_entries(params: UVMSParams, x):
    """The six vehicle entries [x, y, z, phi, theta, psi] of a generalised vector (pose or
    rate), structural 0.0 for the fixed coordinates."""
    dofs = list(params.vehicle_dofs)
    return tuple(x[dofs.index(n)] if n in dofs else 0.0 for n in VEHICLE_DOF_NAMES)


def dh_rows(alpha, a, d, theta):
    """The modified (Craig) DH transform from frame i-1 to frame i (Table 3),
    ``{i-1}_T_i = Rot_x(alpha_{i-1}) Trans_x(a_{i-1}) Rot_z(theta_i) Trans_z(d_i)``, as the
    rows of {i-1}_R_i and the entries of {i-1}_p_i. Elementwise: the arguments may be
    scalars (one joint) or arrays (all joints at once)."""
    ca, sa = jnp.cos(alpha), jnp.sin(alpha)
    c, s = jnp.cos(theta), jnp.sin(theta)
    return ((c, -s, 0.0), (s * ca, c * ca, -sa), (s * sa, c * sa, ca)), (a, -sa * d, ca * d)


def dh_entries(arm, q):
    """The homogeneous DH transform of every joint (rows, `homogeneous`): `dh_rows` of each
    row of the DH table at joint angles q (n,)."""
    n = arm.n_joints
    alpha, a, d = S.unstack(arm.alpha, n), S.unstack(arm.a, n), S.unstack(arm.d, n)
    theta = S.unstack(q + arm.theta_offset, n)
    return [homogeneous(*dh_rows(alpha[j], a[j], d[j], theta[j])) for j in range(n)]


# The chain of frames, one product of 4x4 homogeneous transforms H = [[R, p], [0, 1]] per
# link: one kernel per link in the array form (`_forward`, ARRAY), and in the entry-wise ones
# (`ee_entries`, `uvms_jax.dynamics._recursive`, ENTRIES) the constant row's zeros and one drop
# out, so that a product costs what R R' and p + R p' cost.


def homogeneous(R, p):
    """The rows of [[R, p], [0, 0, 0, 1]] from the rows of R and the entries of p (entries
    of any shape, e.g. one per joint)."""
    return tuple(tuple(r) + (pc,) for r, pc in zip(R, p)) + ((0.0, 0.0, 0.0, 1.0),)


def pose(H, ops=ENTRIES):
    """``(R, p)``: the rotation and origin of a homogeneous transform H."""
    return ops.block(H, slice(3), slice(3)), ops.block(H, slice(3), 3)


def apply(T, x, ops=ENTRIES):
    """The point x of frame T = (R, p) in T's parent frame: p + R x."""
    R, p = T
    return ops.add(p, ops.mv(R, x))


def arm_mount(arm, ops=ENTRIES):
    """The arm's base frame in the vehicle frame, homogeneous: `ArmParams.base_rpy` (Z-Y-X
    Euler angles, `rzyx_entries`) and `base_position`."""
    rpy = jnp.asarray(arm.base_rpy)
    return ops.matrix(homogeneous(rzyx_entries(*S.split(rpy)), S.split(arm.base_position)), rpy[..., 0])


def arm_links(arm, dh, ops=ENTRIES):
    """The parent-to-child transforms of arm frames 1..n from the homogeneous DH transforms
    {i-1}_T_i (`dh_entries`): the first becomes frame 1 in the vehicle frame, the base
    mount (`arm_mount`) times {0}_T_1."""
    return [ops.mm(arm_mount(arm, ops), dh[0]), *dh[1:]]


def chain(start, links, ops=ENTRIES):
    """The frames start T_1, start T_1 T_2, ... of a chain of homogeneous parent-to-child
    transforms, each materialised once (`_vec` barrier); `start` None: the frames in the
    parent frame of the first link."""
    frames, H = [], start
    for U in links:
        H = ops.barrier(U if H is None else ops.mm(H, U))
        frames.append(H)
    return frames


def ee_point(arm, frame_n, ops=ENTRIES):
    """The end-effector point: the tool offset (`ArmParams.tool_offset`) of frame n = (R, p)."""
    return apply(frame_n, ops.vector(arm.tool_offset), ops)


def j2_entries(phi, theta):
    """Rows of J2(eta2) (Eq. 4), [p, q, r] = J2 eta2_dot."""
    cf, sf = cs(phi)
    ct, st = cs(theta)
    return ((1.0, 0.0, S.neg(st)), (0.0, cf, S.mul(ct, sf)), (0.0, S.neg(sf), S.mul(ct, cf)))


def j3_entries(phi, theta, psi):
    """Rows of J3(eta2) (Eq. A7), w = J3 eta2_dot in the earth frame."""
    del phi
    ct, st = cs(theta)
    cp, sp = cs(psi)
    return ((S.mul(cp, ct), S.neg(sp), 0.0), (S.mul(sp, ct), cp, 0.0), (S.neg(st), 0.0, 1.0))


def ee_entries(params: UVMSParams, zeta):
    """End-effector position p_E (A2), rotation I_R_E (A3, rows) and the geometric Jacobian
    J_E (A11, six rows of N entries: [p_E_dot; w_E] = J_E zeta_dot) at zeta.

    The chain is composed in the earth frame (`chain` from the vehicle pose (I_R_v, eta1)):
    I_R_i = I_R_{i-1} R_i, I_p_i = I_p_{i-1} + I_R_{i-1} p_i; the joint columns are
    [z_i x (p_E - o_i); z_i], the vehicle's [e_k; 0] and [-(p_E - eta1) x J3_k; J3_k] (A8, A9).
    """
    arm = params.arm
    nv = params.n_vehicle
    eta = vehicle_entries(params, zeta)
    J3 = j3_entries(*eta[3:])
    start = homogeneous(rzyx_entries(*eta[3:]), eta[:3])
    frames = [pose(H) for H in chain(start, arm_links(arm, dh_entries(arm, zeta[nv:])))]
    axes = [tuple(row[2] for row in R) for R, _ in frames]
    origins = [p for _, p in frames]
    R = frames[-1][0]
    p_E = ee_point(arm, frames[-1])
    r = S.vsub(p_E, eta[:3])
    cols = []
    for name in params.vehicle_dofs:
        i = VEHICLE_DOF_NAMES.index(name)
        if i < 3:
            cols.append(tuple(1.0 if r_ == i else 0.0 for r_ in range(3)) + (0.0, 0.0, 0.0))
        else:
            w = tuple(J3[r_][i - 3] for r_ in range(3))
            cols.append(tuple(S.neg(x) for x in S.cross(r, w)) + w)
    for z, o in zip(axes, origins):
        cols.append(S.cross(z, S.vsub(p_E, o)) + z)
    J = tuple(tuple(col[row] for col in cols) for row in range(6))
    return S.barrier((p_E, R, J))


def quat_from_rotation_entries(R):
    """`quat_from_rotation` (Shepperd's method, eta >= 0) on the rows of R."""
    r00, r11, r22 = R[0][0], R[1][1], R[2][2]
    tr = r00 + r11 + r22

    def guard(x):
        return jnp.sqrt(jnp.maximum(x, 1e-12))

    d21, d02, d10 = R[2][1] - R[1][2], R[0][2] - R[2][0], R[1][0] - R[0][1]
    s01, s02, s12 = R[0][1] + R[1][0], R[0][2] + R[2][0], R[1][2] + R[2][1]
    s0 = 2.0 * guard(1.0 + tr)
    s1 = 2.0 * guard(1.0 + r00 - r11 - r22)
    s2 = 2.0 * guard(1.0 + r11 - r00 - r22)
    s3 = 2.0 * guard(1.0 + r22 - r00 - r11)
    branches = (
        (0.25 * s0, d21 / s0, d02 / s0, d10 / s0),
        (d21 / s1, 0.25 * s1, s01 / s1, s02 / s1),
        (d02 / s2, s01 / s2, 0.25 * s2, s12 / s2),
        (d10 / s3, s02 / s3, s12 / s3, 0.25 * s3),
    )
    # argmax over (tr, r00, r11, r22), first maximum on ties (as jnp.argmax)
    k0 = (tr >= r00) & (tr >= r11) & (tr >= r22)
    k1 = ~k0 & (r00 >= r11) & (r00 >= r22)
    k2 = ~k0 & ~k1 & (r11 >= r22)
    q = tuple(jnp.where(k0, b0, jnp.where(k1, b1, jnp.where(k2, b2, b3))) for b0, b1, b2, b3 in zip(*branches))
    sign = jnp.where(q[0] < 0, -1.0, 1.0).astype(q[0].dtype)
    return tuple(sign * x for x in q)


def quat_from_euler_entries(phi, theta, psi):
    """`quat_from_euler`: the unit quaternion [eta, eps] of rzyx(phi, theta, psi)."""
    cr, sr = jnp.cos(0.5 * phi), jnp.sin(0.5 * phi)
    cp, sp = jnp.cos(0.5 * theta), jnp.sin(0.5 * theta)
    cy, sy = jnp.cos(0.5 * psi), jnp.sin(0.5 * psi)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quaternion_error_entries(Q_r, Q_d):
    """`quaternion_error`: e_o = -(eta_r eps_d - eta_d eps_r - eps_d x eps_r) (Eq. 10), with
    Q_d taken on Q_r's hemisphere (Q_d and -Q_d are one rotation: where Q_r . Q_d < 0, -Q_d),
    so that e_o measures the shorter rotation (Siciliano et al., *Robotics*, Section 3.7.3).
    Without this, e_o changes sign where the two quaternions straddle eta = 0, as they do for
    orientations about pi from the identity."""
    dot = S.add(S.mul(Q_r[0], Q_d[0]), S.dot(Q_r[1:], Q_d[1:]))
    Q_d = tuple(jnp.where(dot < 0, S.neg(x), x) for x in Q_d)
    cx = S.cross(Q_d[1:], Q_r[1:])
    return tuple(-(Q_r[0] * ed - Q_d[0] * er - c) for ed, er, c in zip(Q_d[1:], Q_r[1:], cx))


def euler_from_rotation_entries(R):
    """`euler_from_rotation` (Eq. A12) on the rows of R."""
    psi = jnp.arctan2(R[1][0], R[0][0])
    theta = jnp.arcsin(jnp.clip(-R[2][0], -1.0 + 1e-12, 1.0 - 1e-12))
    phi = jnp.arctan2(R[2][1], R[2][2])
    return phi, theta, psi
