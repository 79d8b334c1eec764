"""The desired end-effector pose and rates of a trajectory (Eq. 42 or another kind,
`uvms_jax.kinematics._trajectories`) and the closed-loop inverse kinematics (Eqs. 8-11)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .. import _scalar as S
from .._evaluation import is_recursive
from .._linalg import mm, mv
from .._params import UVMSParams, _is_concrete, _pytree, check_state
from .._vec import ARRAY, ENTRIES
from ._entries import (
    CLIK_LAWS,
    ee_entries,
    euler_from_rotation_entries,
    j3_entries,
    quat_from_euler_entries,
    quat_from_rotation_entries,
    quaternion_error_entries,
)
from ._forward import ee_jacobian, ee_jacobian_euler, ee_pose, forward_kinematics
from ._rotations import euler_from_rotation, j3, quat_from_euler, quat_from_rotation, quaternion_error
from ._trajectories import Trajectory, TrajectoryParams, paper_trajectory, validate_trajectory

__all__ = [
    "TrajectoryParams",
    "paper_trajectory",
    "desired_pose",
    "desired_rates",
    "ClikGains",
    "paper_clik_gains",
    "validate_clik_gains",
    "validate_trajectory",
    "CLIK_LAWS",
    "damped_pinv",
    "clik_law",
    "clik_velocity",
    "clik_acceleration",
    "solve_ik",
    "PAPER_Q0_GUESS",
    "PAPER_X_E0",
]

#: Initial end-effector pose of Section 4, [x, y, z, phi, theta, psi] (m, rad).
PAPER_X_E0 = (-0.09, 0.4, -1.19, 0.0, 0.0, 0.0)
#: Joint angles solving the initial pose with the vehicle at the origin (NOTES.md).
PAPER_Q0_GUESS = (-0.5958, -1.0361, -0.2336, 0.0, 1.2697, 0.5958)


def desired_pose(traj: Trajectory, t):
    """x_E,d(t) = [p_d, eta_d] of any trajectory kind (`Trajectory.pose`; Eq. 42 for
    `TrajectoryParams`), shape (6,)."""
    return traj.pose(t)


def desired_rates(traj: Trajectory, t):
    """Desired pose, its rate and the twist s_E,d_dot = [p_d_dot, J3(eta_d) eta_d_dot] (Eq. 11).

    **Returns:** ``(x_d, x_d_dot, s_d_dot)``, each (6,); rates by forward-mode AD in t.
    """
    t = jnp.asarray(t, traj.dtype)
    x_d, x_d_dot = jax.jvp(lambda s: desired_pose(traj, s), (t,), (jnp.ones_like(t),))
    w_d = mv(j3(x_d[3:]), x_d_dot[3:])
    return x_d, x_d_dot, jnp.concatenate([x_d_dot[:3], w_d])


@_pytree
class ClikGains:
    """CLIKA gains K_E = diag(K_p, K_o) (Eqs. 9, 10) and the pseudo-inverse damping.

    - `k_p`, `k_o`: (3,) positive diagonal gains, 1/s (NOTES.md default 1.0).
    - `damping`: lambda >= 0 of J^T (J J^T + lambda^2 I)^-1 (0: the paper's pseudo-inverse).
    """

    k_p: Any
    k_o: Any
    damping: Any


def _check_leaves(obj, where: str, shapes: dict, positive=(), nonnegative=()):
    """Shapes, finiteness and signs of the concrete leaves of a small gain pytree."""
    for name, shape in shapes.items():
        x = getattr(obj, name)
        if not _is_concrete(x):
            continue
        a = np.asarray(x)
        if a.shape[-len(shape) :] != shape if shape else False:
            raise ValueError(f"{where}.{name}: expected shape {shape}, got {a.shape}")
        if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.bool_):
            raise ValueError(f"{where}.{name}: expected real numbers, got dtype {a.dtype}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{where}.{name}: must be finite")
        if name in positive and np.any(a <= 0):
            raise ValueError(f"{where}.{name} = {a.tolist()}: allowed range is (0, inf)")
        if name in nonnegative and np.any(a < 0):
            raise ValueError(f"{where}.{name} = {a.tolist()}: allowed range is [0, inf)")


def validate_clik_gains(g: ClikGains) -> ClikGains:
    """Raise ``ValueError`` naming the field: k_p, k_o (3,) positive; damping >= 0 (any
    leading batch axes allowed); tracers are skipped."""
    _check_leaves(g, "clik", {"k_p": (3,), "k_o": (3,), "damping": ()}, positive=("k_p", "k_o"), nonnegative=("damping",))
    return g


def paper_clik_gains(dtype=None) -> ClikGains:
    """The CLIKA gains of Section 4 (Eqs. 9-11): K_E = diag(K_p, K_o) with K_p = K_o = I
    (1/s; the paper gives no value, NOTES.md takes 1.0, with which the reference reaches
    0.01 m in about 5 s) and no damping of the pseudo-inverse (Eq. 8's J^+ exactly).

    **Arguments:** `dtype`: floating dtype of the leaves (default: JAX's default float).

    **Returns:** a `ClikGains`.
    """
    f = lambda x: jnp.asarray(x, dtype=dtype if dtype is not None else jnp.result_type(float))
    return ClikGains(k_p=f([1.0, 1.0, 1.0]), k_o=f([1.0, 1.0, 1.0]), damping=f(0.0))


def damped_pinv(J, damping=0.0):
    """Right pseudo-inverse J^T (J J^T + lambda^2 I)^-1 (Eq. 8's J^+ for lambda = 0)."""
    JJt = mm(J, J.T) + (damping**2) * jnp.eye(J.shape[0], dtype=J.dtype)
    return jnp.linalg.solve(JJt, J).T


class _ArrayKinematics:
    """The CLIKA's kinematics as arrays (`forward_kinematics`, `ee_jacobian`, LU solve)."""

    ops = ARRAY

    @staticmethod
    def ee(params, zeta):
        kin = forward_kinematics(params, zeta)
        return kin.p_E, kin.I_R_E, ee_jacobian(params, zeta, kin)

    vector = staticmethod(lambda x: x)
    orientation_error = staticmethod(lambda R, eta: quaternion_error(quat_from_rotation(R), quat_from_euler(eta)))
    euler = staticmethod(euler_from_rotation)
    j3 = staticmethod(j3)
    solve = staticmethod(jnp.linalg.solve)

    @staticmethod
    def split(x):
        return tuple(x[i] for i in range(x.shape[0]))

    @staticmethod
    def rows(J, extra):
        return jnp.concatenate([J, jnp.stack(extra)], 0)


class _EntryKinematics:
    """The CLIKA's kinematics entry by entry (`ee_entries`, unrolled Cholesky solve)."""

    ops = ENTRIES
    ee = staticmethod(ee_entries)
    vector = staticmethod(lambda x: S.unstack(x, x.shape[0]))

    @staticmethod
    def orientation_error(R, eta):
        return quaternion_error_entries(quat_from_rotation_entries(R), quat_from_euler_entries(*eta))

    euler = staticmethod(euler_from_rotation_entries)

    @staticmethod
    def j3(eta):
        return j3_entries(*eta)

    @staticmethod
    def solve(rows, b):
        return S.cho_solve(S.cholesky(S.barrier(rows)), b)

    split = staticmethod(tuple)

    @staticmethod
    def rows(J, extra):
        return tuple(J) + S.barrier(tuple(extra))


def clik_law(kin, ev, K, damping, x_d, x_d_dot, law: str):
    """The CLIKA law (Eqs. 9-11), written once for both evaluations `ev` of the kinematics.

    - ``law="quaternion"`` (Eq. 10): zeta_r_dot = J_E^+ (s_E,d_dot - K_E e_bar_E),
      e_bar_E = [p_E - p_d; e_o,Quat], s_E,d_dot = [p_d_dot; J3(eta_d) eta_d_dot] (Eq. 11);
    - ``law="euler"`` (Eq. 9): zeta_r_dot = J_OE^+ (x_E,d_dot - K_E (x_E - x_d)) with
      J_OE = diag(I, J3(eta_E)^-1) J_E (A14) from the closed-form inverse of J3;

    J^+ r = J^T (J J^T + lambda^2 I)^-1 r (lambda = 0: the paper's pseudo-inverse).

    **Arguments:** `kin`: ``(p_E, I_R_E, J_E)`` in the evaluation's representation; `K`:
    [K_p; K_o]; `damping`: lambda; `x_d`, `x_d_dot`: desired pose and rate.
    **Returns:** ``(zeta_r_dot, e)``.
    """
    ops = ev.ops
    p_E, R_E, J = kin
    if law == "quaternion":
        e = ops.cat(ops.sub(p_E, x_d[:3]), ev.orientation_error(R_E, x_d[3:]))
        v = ops.cat(x_d_dot[:3], ops.mv(ev.j3(x_d[3:]), x_d_dot[3:]))
    else:  # "euler"
        eta_E = ev.euler(R_E)
        e = ops.sub(ops.cat(p_E, eta_E), x_d)
        v = x_d_dot
        # J_OE = diag(I, J3(eta_E)^-1) J_E (A14) with the closed-form inverse of J3
        _, theta, psi = ev.split(eta_E)
        ct, st = jnp.cos(theta), jnp.sin(theta)
        cp, sp = jnp.cos(psi), jnp.sin(psi)
        wx, wy, wz = J[3], J[4], J[5]
        phi_r = ops.scale(1.0 / ct, ops.add(ops.scale(cp, wx), ops.scale(sp, wy)))
        theta_r = ops.sub(ops.scale(cp, wy), ops.scale(sp, wx))
        psi_r = ops.add(wz, ops.scale(st, phi_r))
        J = ev.rows(J[:3], (phi_r, theta_r, psi_r))
    y = ev.solve(ops.gram(J, damping), ops.sub(v, ops.mul(K, e)))
    return ops.mtv(J, y), e


def clik_velocity(params: UVMSParams, gains: ClikGains, zeta_r, x_d, x_d_dot, *, law: str = "quaternion"):
    """Reference velocity zeta_r_dot of the CLIKA (`clik_law`, Eqs. 9-11).

    - ``law="quaternion"`` (Eq. 10): zeta_r_dot = J_E^+ (s_E,d_dot - K_E e_bar_E) with
      e_bar_E = [p_E,r - p_E,d; e_o,Quat] and s_E,d_dot = [p_d_dot; J3(eta_d) eta_d_dot]
      (Eq. 11).
    - ``law="euler"`` (Eq. 9): zeta_r_dot = J_OE^+ (x_E,d_dot - K_E (x_E,r - x_E,d)).

    **Arguments:** `params`; `gains`: `ClikGains`; `zeta_r`: (N,); `x_d`, `x_d_dot`: desired
    pose and its rate, (6,). The kinematics are evaluated as ``params.evaluation`` says:
    "jacobian" (arrays, one LU solve) or "recursive" (entry by entry, unrolled Cholesky
    solve); same values to rounding.
    **Returns:** ``(zeta_r_dot, e)``: (N,) and the reconstruction error used, (6,).
    """
    check_state(params, "zeta_r", zeta_r)
    for name, x in (("x_d", x_d), ("x_d_dot", x_d_dot)):
        if np.shape(x) != (6,):
            raise ValueError(f"{name}: expected shape (6,), got {np.shape(x)}")
    if law not in CLIK_LAWS:
        raise ValueError(f"law = {law!r}: allowed values are {CLIK_LAWS}")
    ev = _EntryKinematics if is_recursive(params) else _ArrayKinematics
    K = ev.vector(jnp.concatenate([gains.k_p, gains.k_o]))
    zr_dot, e = clik_law(ev.ee(params, zeta_r), ev, K, gains.damping, ev.vector(x_d), ev.vector(x_d_dot), law)
    if ev is _EntryKinematics:
        like = jnp.asarray(zeta_r)[0]
        return S.stack(zr_dot, like), S.stack(e, like)
    return zr_dot, e


def clik_acceleration(params: UVMSParams, gains: ClikGains, traj: Trajectory, zeta_r, t, *, law: str = "quaternion"):
    """zeta_r_dot and its exact time derivative zeta_r_ddot along the CLIKA (Remark 1).

    zeta_r_ddot = d/dt f(zeta_r(t), t) with f the CLIKA law, computed by forward-mode
    differentiation along (zeta_r_dot, 1), not by finite differences: the law is evaluated
    once (`jax.linearize`) and its linearisation applied to (zeta_r_dot, 1), so the Gram
    matrix is factorised once. `law` and the evaluation: as in `clik_velocity`.

    **Returns:** ``(zeta_r_dot, zeta_r_ddot, e)``.
    """
    t = jnp.asarray(t, zeta_r.dtype)

    def f(z, s):
        x_d, x_d_dot, _ = desired_rates(traj, s)
        return clik_velocity(params, gains, z, x_d, x_d_dot, law=law)

    (zr_dot, e), f_lin = jax.linearize(f, zeta_r, t)
    # the tangent in the reference's dtype (a float32 model runs in float32 with x64 enabled too)
    zr_ddot, _ = f_lin(jnp.asarray(zr_dot, zeta_r.dtype), jnp.ones_like(t))
    return zr_dot, zr_ddot, e


def solve_ik(params: UVMSParams, x_target, q_guess, vehicle=None, *, iters: int = 50, tol: float = 1e-12):
    """Joint angles placing the end effector at `x_target` with the vehicle held fixed.

    Newton iterations on the Euler-angle pose error with the arm columns of J_OE (A15), in
    float64 NumPy driven by the JAX functions (run once, before any rollout).

    **Arguments:** `x_target`: [p, eta] (6,); `q_guess`: (n,); `vehicle`: the vehicle
    coordinates of zeta (default zeros). **Returns:** zeta (N,) as a NumPy array.
    """
    nv = params.n_vehicle
    eps = float(jnp.finfo(jnp.asarray(params.arm.d).dtype).eps)
    if not (isinstance(iters, (int, np.integer)) and iters >= 1):
        raise ValueError(f"solve_ik: iters = {iters!r}: allowed range is integers >= 1")
    if not tol > 0:
        raise ValueError(f"solve_ik: tol = {tol!r}: allowed range is (0, inf)")
    tol = max(tol, 10 * eps)
    given = {"x_target": (x_target, 6), "q_guess": (q_guess, params.n_joints)}
    if vehicle is not None:
        given["vehicle"] = (vehicle, nv)
    for name, (x, n) in given.items():
        a = np.asarray(x, float)
        if a.shape != (n,):
            raise ValueError(f"solve_ik: {name} has shape {a.shape}, expected ({n},)")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"solve_ik: {name} = {a.tolist()}: every entry must be finite")
    zv = np.zeros(nv) if vehicle is None else np.asarray(vehicle, float)
    q = np.asarray(q_guess, float).copy()
    x_target = np.asarray(x_target, float)
    for _ in range(iters):
        z = np.concatenate([zv, q])
        err = np.asarray(ee_pose(params, z)) - x_target
        err[3:] = (err[3:] + np.pi) % (2 * np.pi) - np.pi
        if np.max(np.abs(err)) < tol:
            break
        J = np.asarray(ee_jacobian_euler(params, z))[:, nv:]
        q = q - np.linalg.lstsq(J, err, rcond=None)[0]
    z = np.concatenate([zv, q])
    err = np.asarray(ee_pose(params, z)) - x_target
    if np.max(np.abs(err)) > max(1e-8, 1e3 * eps):
        raise ValueError(f"solve_ik: no solution near q_guess (pose error {np.max(np.abs(err)):.3g})")
    return z
