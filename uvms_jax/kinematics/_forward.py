"""Forward kinematics of the UVMS and its Jacobians (Section 2.1, Appendix A).

Generalised coordinates: ``zeta = [vehicle coordinates..., q_1..q_n]`` where the vehicle
coordinates are the free subset ``params.vehicle_dofs`` of eta = [x, y, z, phi, theta, psi]
(the paper: x, y, z, psi). ``eta_from_zeta`` embeds them into the full six (the fixed ones
are zero); every Jacobian here is with respect to ``zeta``.

Frame names follow the convention ``I_R_v`` = rotation from the vehicle frame to the
earth-fixed (inertial) frame; ``v_p_i`` = origin of arm frame i in the vehicle frame.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .._linalg import einsum, mm, mv
from .._params import VEHICLE_DOF_NAMES, ArmParams, UVMSParams, check_state
from .._vec import ARRAY
from ._entries import apply, arm_links, chain, dh_rows, ee_point, homogeneous, pose
from ._rotations import euler_from_rotation, j3, rzyx, smtrx

__all__ = [
    "selection_matrix",
    "select_columns",
    "eta_from_zeta",
    "arm_forward_kinematics",
    "ArmKinematics",
    "UVMSKinematics",
    "forward_kinematics",
    "ee_pose",
    "k_ee",
    "ee_jacobian",
    "ee_jacobian_euler",
    "body_jacobians",
]


def selection_matrix(params: UVMSParams) -> np.ndarray:
    """Static 0/1 matrix E, shape (6 + n, N), with [eta; q] = E zeta (fixed dofs zero).

    **Returns:** a NumPy array (a compile-time constant).
    """
    nv, n = params.n_vehicle, params.n_joints
    E = np.zeros((6 + n, nv + n))
    for k, name in enumerate(params.vehicle_dofs):
        E[VEHICLE_DOF_NAMES.index(name), k] = 1.0
    E[6:, nv:] = np.eye(n)
    return E


def eta_from_zeta(params: UVMSParams, zeta):
    """Split ``zeta`` into the full vehicle pose eta (6,) and the joint angles q (n,)."""
    zeta = jnp.asarray(zeta)
    zero = jnp.zeros((), zeta.dtype)
    dofs = list(params.vehicle_dofs)
    eta = jnp.stack([zeta[dofs.index(n)] if n in dofs else zero for n in VEHICLE_DOF_NAMES])
    return eta, zeta[params.n_vehicle :]


def select_columns(params: UVMSParams, J):
    """J (..., 6 + n) -> J E (..., N): keep the columns of the free coordinates (static)."""
    cols = [VEHICLE_DOF_NAMES.index(n) for n in params.vehicle_dofs]
    runs, start = [], cols[0]
    for a, b in zip(cols, cols[1:] + [None]):
        if b != a + 1:
            runs.append(J[..., start : a + 1])
            start = b
    return jnp.concatenate(runs + [J[..., 6:]], -1)


class ArmKinematics(NamedTuple):
    """Arm frames in the vehicle frame (Eq. A1).

    - `R`: (n, 3, 3) rotations ``v_R_i`` of frames 1..n.
    - `p`: (n, 3) origins ``v_p_i``.
    - `p_ee`: (3,) end-effector point ``v_p_E`` (frame n origin plus the tool offset).
    - `R_ee`: (3, 3) ``v_R_E`` (= frame n).
    """

    R: jnp.ndarray
    p: jnp.ndarray
    p_ee: jnp.ndarray
    R_ee: jnp.ndarray


def arm_forward_kinematics(arm: ArmParams, q) -> ArmKinematics:
    """Frames of the modified DH chain in the vehicle frame (Appendix A, Eq. A1).

    All n DH transforms are built at once as 4x4 homogeneous matrices; the chain
    (`_entries.chain`, the base mount folded into the first link) is then n small matrix
    products (few operations per call: this sits on the hot path).

    **Arguments:** `arm`: `ArmParams`; `q`: joint angles, shape (n,).
    **Returns:** `ArmKinematics`.
    """
    theta = q + arm.theta_offset
    T = ARRAY.matrix(homogeneous(*dh_rows(jnp.asarray(arm.alpha), jnp.asarray(arm.a), jnp.asarray(arm.d), theta)), theta)
    Ts = jnp.stack(chain(None, arm_links(arm, list(T), ARRAY), ARRAY))  # (n, 4, 4): v_T_i
    R_all, p_all = pose(Ts, ARRAY)
    return ArmKinematics(R=R_all, p=p_all, p_ee=ee_point(arm, (R_all[-1], p_all[-1]), ARRAY), R_ee=R_all[-1])


class UVMSKinematics(NamedTuple):
    """Everything the dynamics and the CLIKA need from one kinematics pass.

    - `eta`: (6,) full vehicle pose; `q`: (n,) joints.
    - `I_R_v`: (3, 3) vehicle-to-earth rotation (= J1^T, Eq. 3).
    - `arm`: `ArmKinematics` in the vehicle frame.
    - `I_R_i`, `I_p_i`: (n, 3, 3), (n, 3) arm frames in the earth frame.
    - `p_E`, `I_R_E`: end-effector position (A2) and rotation (A3).
    """

    eta: jnp.ndarray
    q: jnp.ndarray
    I_R_v: jnp.ndarray
    arm: ArmKinematics
    I_R_i: jnp.ndarray
    I_p_i: jnp.ndarray
    p_E: jnp.ndarray
    I_R_E: jnp.ndarray


def forward_kinematics(params: UVMSParams, zeta) -> UVMSKinematics:
    """Forward kinematics of the whole UVMS (Eqs. A2, A3).

    **Arguments:** `params`: `UVMSParams`; `zeta`: generalised coordinates, shape (N,).
    **Returns:** `UVMSKinematics` (all frames in the earth-fixed NED frame).
    """
    check_state(params, "zeta", zeta)
    eta, q = eta_from_zeta(params, zeta)
    vehicle = (rzyx(eta[3:]), eta[:3])  # I_R_v, I_p_v
    ak = arm_forward_kinematics(params.arm, q)
    # the vehicle's transform times every arm frame's, in (R, p) form: all n frames at once
    I_R_i, I_p_i = ARRAY.mm(vehicle[0], ak.R), apply(vehicle, ak.p, ARRAY)
    return UVMSKinematics(
        eta=eta, q=q, I_R_v=vehicle[0], arm=ak, I_R_i=I_R_i, I_p_i=I_p_i, p_E=apply(vehicle, ak.p_ee, ARRAY), I_R_E=I_R_i[-1]
    )


def ee_pose(params: UVMSParams, zeta):
    """End-effector pose x_E = k_ee(zeta) = [p_E, phi_E, theta_E, psi_E] (Eqs. A2, A3, A12).

    **Returns:** shape (6,); the Euler angles are valid for theta_E != +-pi/2.
    """
    kin = forward_kinematics(params, zeta)
    return jnp.concatenate([kin.p_E, euler_from_rotation(kin.I_R_E)])


#: The paper's name for `ee_pose`.
k_ee = ee_pose


def _full_jacobians(kin: UVMSKinematics, points_v, upto):
    """Earth-frame linear (at given vehicle-frame points) and angular Jacobians w.r.t. [eta; q].

    **Arguments:** `points_v`: (B, 3) points in the vehicle frame, each carried by arm frame
    ``upto[b]`` (-1: the vehicle itself). **Returns:** ``(J_v, J_w)``, each (B, 3, 6 + n).
    """
    n = kin.q.shape[0]
    I_R_v = kin.I_R_v
    J3 = j3(kin.eta[3:])
    z_v = kin.arm.R[:, :, 2]  # joint axes in the vehicle frame, (n, 3)
    o_v = kin.arm.p  # joint origins, (n, 3)
    upto = np.asarray(upto)
    mask = (np.arange(n)[None, :] <= upto[:, None]).astype(np.dtype(J3.dtype))  # (B, n) joint j moves point b
    # Arm columns (A1): linear z_j x (p_b - o_j), angular z_j, in the vehicle frame.
    lin_v = jnp.cross(z_v[None, :, :], points_v[:, None, :] - o_v[None, :, :])  # (B, n, 3)
    lin_v = lin_v * mask[:, :, None]
    ang_v = z_v[None, :, :] * mask[:, :, None]
    lin_q = einsum("ab,knb->kan", I_R_v, lin_v)
    ang_q = einsum("ab,knb->kan", I_R_v, ang_v)
    B = points_v.shape[0]
    eye = jnp.broadcast_to(jnp.eye(3, dtype=J3.dtype), (B, 3, 3))
    # Vehicle columns (A8, A9): [I, -S(I_R_v v_p) J3] and [0, J3].
    lin_eta2 = -mm(smtrx(mv(I_R_v, points_v)), J3)
    J_v = jnp.concatenate([eye, lin_eta2, lin_q], -1)
    J_w = jnp.concatenate([jnp.zeros_like(eye), jnp.broadcast_to(J3, (B, 3, 3)), ang_q], -1)
    return J_v, J_w


def ee_jacobian(params: UVMSParams, zeta, kin: UVMSKinematics | None = None):
    """Geometric Jacobian J_E of the end effector, s_E_dot = [p_E_dot; w_E] = J_E zeta_dot (Eq. A11).

    Columns of fixed vehicle coordinates are dropped (J_E of Eq. A11 times the selection
    matrix E).

    **Arguments:** `params`; `zeta` (N,); optional precomputed `kin`.
    **Returns:** shape (6, N).
    """
    check_state(params, "zeta", zeta)
    kin = forward_kinematics(params, zeta) if kin is None else kin
    n = params.n_joints
    J_v, J_w = _full_jacobians(kin, kin.arm.p_ee[None, :], [n - 1])
    J = jnp.concatenate([J_v[0], J_w[0]], 0)
    return select_columns(params, J)


def ee_jacobian_euler(params: UVMSParams, zeta):
    """Analytical Jacobian J_OE, x_E_dot = J_OE zeta_dot (Eqs. A14, A15).

    J_OE = diag(I, J3(eta_E)^-1) J_E; singular at theta_E = +-pi/2.

    **Returns:** shape (6, N).
    """
    kin = forward_kinematics(params, zeta)
    J_E = ee_jacobian(params, zeta, kin)
    eta_E = euler_from_rotation(kin.I_R_E)
    ang = jnp.linalg.solve(j3(eta_E), J_E[3:])
    return jnp.concatenate([J_E[:3], ang], 0)


def body_jacobians(params: UVMSParams, kin: UVMSKinematics):
    """Body-frame Jacobians of the vehicle and of every link frame.

    Body b's twist in its own frame, V_b = [v_b; w_b] = J_b zeta_dot, with v_b the velocity
    of the frame origin. Body 0 is the vehicle (V_0 = nu of Eq. 5), body i the frame of
    link i (DH frame i).

    **Returns:** ``(I_R_b, J_b)``: rotations (n + 1, 3, 3) and Jacobians (n + 1, 6, N).
    """
    n = params.n_joints
    pts = jnp.concatenate([jnp.zeros((1, 3), kin.arm.p.dtype), kin.arm.p], 0)
    J_v, J_w = _full_jacobians(kin, pts, np.arange(-1, n))
    I_R_b = jnp.concatenate([kin.I_R_v[None], kin.I_R_i], 0)
    J = jnp.concatenate([einsum("kba,kbn->kan", I_R_b, J_v), einsum("kba,kbn->kan", I_R_b, J_w)], 1)
    return I_R_b, select_columns(params, J)
