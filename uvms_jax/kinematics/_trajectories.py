"""Desired end-effector trajectories x_E,d(t) as values: Eq. (42), timed waypoints, a cubic
spline through poses, and a user's function.

Every kind is a frozen-dataclass pytree: which kind (and its segment shape or boundary
condition) is the tree structure, static at trace time; its numbers (times, poses, the
coefficients of Eq. 42, a function's parameters) are leaves, so ``jax.grad`` and ``jax.vmap``
reach them. All share one protocol, ``traj.pose(t) -> (6,)`` = [x, y, z, phi, theta, psi]
(m, rad; ZYX Euler angles as Eq. 42), which `uvms_jax.kinematics.desired_pose` calls; the
rates of the CLIKA (Eq. 11) and its exact acceleration (Remark 1) come from forward-mode
differentiation in t (`uvms_jax.kinematics.desired_rates`), so every kind is C^2 in t on
its span.

A time outside the waypoints' span [t_0, t_K-1] holds the nearest end pose (zero rate).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._params import _is_concrete, _pytree, _read_numbers
from ._entries import euler_from_rotation_entries
from ._rotations import quat_from_euler

__all__ = [
    "Trajectory",
    "TrajectoryParams",
    "WaypointTrajectory",
    "SplineTrajectory",
    "FunctionTrajectory",
    "TRAJECTORY_KINDS",
    "WAYPOINT_SEGMENTS",
    "SPLINE_BOUNDARIES",
    "paper_trajectory",
    "waypoint_trajectory",
    "spline_trajectory",
    "function_trajectory",
    "validate_trajectory",
    "min_jerk_phase",
    "quintic_hermite",
    "slerp",
    "quat_multiply",
    "euler_from_quat",
    "trajectory_from_dict",
    "trajectory_to_dict",
    "read_trajectory_table",
    "load_trajectory_file",
]

#: The ``[trajectory] kind`` values of a TOML file (`trajectory_from_dict`).
TRAJECTORY_KINDS = ("paper", "waypoints", "spline")
#: Segment shapes of `WaypointTrajectory`.
WAYPOINT_SEGMENTS = ("min_jerk", "quintic")
#: End conditions of `SplineTrajectory`.
SPLINE_BOUNDARIES = ("clamped", "natural")


class Trajectory:
    """The protocol of a desired end-effector trajectory: ``pose(t)`` -> (6,)
    [x, y, z, phi, theta, psi] (m, rad), differentiable in t (twice, for the CLIKA's
    acceleration) and in the trajectory's leaves."""

    def pose(self, t):  # pragma: no cover - the kinds define it
        raise NotImplementedError

    @property
    def dtype(self):
        """The floating dtype of the trajectory's leaves (JAX's default float without any)."""
        for x in jax.tree_util.tree_leaves(self):
            if jnp.issubdtype(jnp.result_type(x), jnp.floating):
                return jnp.result_type(x)
        return jnp.result_type(float)


def _f(x, dtype=None):
    return jnp.asarray(x, dtype=dtype if dtype is not None else jnp.result_type(float))


# ----------------------------------------------------------------------------------- Eq. 42
@_pytree
class TrajectoryParams(Trajectory):
    """Desired end-effector pose x_E,d(t), one sinusoid plus a ramp per component (Eq. 42).

    x_d,k(t) = offset_k + cos_amp_k cos(omega_k t) + sin_amp_k sin(omega_k t) + rate_k t
    for k in [x, y, z, phi, theta, psi] (m, rad, s).
    """

    offset: Any
    cos_amp: Any
    sin_amp: Any
    omega: Any
    rate: Any

    def pose(self, t):
        """x_E,d(t) of Eq. (42), shape (6,)."""
        wt = self.omega * t
        return self.offset + self.cos_amp * jnp.cos(wt) + self.sin_amp * jnp.sin(wt) + self.rate * t


def paper_trajectory(dtype=None) -> TrajectoryParams:
    """The trajectory of Eq. (42)."""
    w1, w2 = math.pi / 25, math.pi / 30
    return TrajectoryParams(
        offset=_f([-2.0, -1.0, -0.5, 0.0, 0.0, 0.0], dtype),
        cos_amp=_f([3.0, 0.0, 0.0, 0.0, 0.1, 0.15], dtype),
        sin_amp=_f([0.0, -5.0, 0.0, 0.2, 0.0, 0.0], dtype),
        omega=_f([w1, w1, w1, w2, w2, w2], dtype),
        rate=_f([0.0, 0.0, 0.03, 0.0, 0.0, 0.0], dtype),
    )


# ------------------------------------------------------------------------- building blocks
def min_jerk_phase(tau):
    """The minimum-jerk phase s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1] (Flash and
    Hogan, 1985): s(0) = 0, s(1) = 1, and s', s'' vanish at both ends."""
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def quintic_hermite(p0, v0, a0, p1, v1, a1, tau, h):
    """The quintic through p0 -> p1 over a segment of duration h, matching the velocities
    v0, v1 and accelerations a0, a1 at its ends (Biagiotti and Melchiorri, *Trajectory
    Planning for Automatic Machines and Robots*, Section 2.1.7), in tau = (t - t_0) / h:

    p = H0 p0 + H1 h v0 + H2 h^2 a0 + H3 h^2 a1 + H4 h v1 + H5 p1 with
    H0 = 1 - 10 tau^3 + 15 tau^4 - 6 tau^5, H1 = tau - 6 tau^3 + 8 tau^4 - 3 tau^5,
    H2 = (tau^2 - 3 tau^3 + 3 tau^4 - tau^5) / 2, H3 = (tau^3 - 2 tau^4 + tau^5) / 2,
    H4 = -4 tau^3 + 7 tau^4 - 3 tau^5, H5 = 10 tau^3 - 15 tau^4 + 6 tau^5 (the min-jerk
    phase: with zero end velocities and accelerations this is p0 + (p1 - p0) s(tau)).
    """
    t2, t3 = tau * tau, tau**3
    t4, t5 = t3 * tau, t3 * t2
    h5 = 10.0 * t3 - 15.0 * t4 + 6.0 * t5
    h1 = tau - 6.0 * t3 + 8.0 * t4 - 3.0 * t5
    h2 = 0.5 * (t2 - 3.0 * t3 + 3.0 * t4 - t5)
    h3 = 0.5 * (t3 - 2.0 * t4 + t5)
    h4 = -4.0 * t3 + 7.0 * t4 - 3.0 * t5
    return p0 + (p1 - p0) * h5 + h * (h1 * v0 + h4 * v1) + h * h * (h2 * a0 + h3 * a1)


def quat_multiply(a, b):
    """Hamilton product a (x) b of quaternions [eta, eps] (scalar first), so that
    R(a (x) b) = R(a) R(b) (Fossen, *Handbook of Marine Craft Hydrodynamics*, Section 2.2.2)."""
    a0, av = a[..., 0], a[..., 1:]
    b0, bv = b[..., 0], b[..., 1:]
    w = a0 * b0 - jnp.sum(av * bv, -1)
    v = a0[..., None] * bv + b0[..., None] * av + jnp.cross(av, bv)
    return jnp.concatenate([w[..., None], v], -1)


def _conj(q):
    return q * jnp.asarray([1.0, -1.0, -1.0, -1.0], q.dtype)


def slerp(q0, q1, s):
    """Spherical linear interpolation of unit quaternions (Shoemake, 1985) on the shorter arc:

    q(s) = q0 (x) (q0^* (x) q1)^s = [sin((1 - s) W) q0 + sin(s W) q1] / sin W, cos W = q0 . q1,

    with q1 taken on q0's hemisphere (-q1 where q0 . q1 < 0). Written as q0 (x) [cos(s W),
    v sin(s W) / |v|] with v the vector part of q0^* (x) q1 and W = atan2(|v|, w): where
    |v|^2 is below the dtype's epsilon (equal orientations) the series sin(s W) / sin W =
    s (1 + (1 - s^2) W^2 / 6), cos(s W) = 1 - s^2 W^2 / 2 is used instead (its error is
    O(W^4), below rounding), so the value and its gradient are finite everywhere (the
    "double where" trick).
    """
    q1 = jnp.where(jnp.sum(q0 * q1, -1, keepdims=True) < 0, -q1, q1)
    r = quat_multiply(_conj(q0), q1)
    w, v = r[..., 0], r[..., 1:]
    n2 = jnp.sum(v * v, -1)
    big = n2 > jnp.finfo(q0.dtype).eps
    n = jnp.sqrt(jnp.where(big, n2, 1.0))
    big_w = jnp.arctan2(n, w)
    c = jnp.where(big, jnp.cos(s * big_w), 1.0 - 0.5 * s * s * n2)
    k = jnp.where(big, jnp.sin(s * big_w) / n, s * (1.0 + (1.0 - s * s) * n2 / 6.0))
    return quat_multiply(q0, jnp.concatenate([c[..., None], k[..., None] * v], -1))


def euler_from_quat(q):
    """ZYX Euler angles [phi, theta, psi] of a unit quaternion [eta, eps]: the rotation
    matrix R = I + 2 eta S(eps) + 2 S(eps)^2 (Fossen, Eq. 2.83) and Eq. (A12)
    (`uvms_jax.kinematics.euler_from_rotation`), valid for theta != +-pi/2."""
    e0, e1, e2, e3 = (q[..., i] for i in range(4))
    R = (
        (1 - 2 * (e2 * e2 + e3 * e3), 2 * (e1 * e2 - e3 * e0), 2 * (e1 * e3 + e2 * e0)),
        (2 * (e1 * e2 + e3 * e0), 1 - 2 * (e1 * e1 + e3 * e3), 2 * (e2 * e3 - e1 * e0)),
        (2 * (e1 * e3 - e2 * e0), 2 * (e2 * e3 + e1 * e0), 1 - 2 * (e1 * e1 + e2 * e2)),
    )
    return jnp.stack(euler_from_rotation_entries(R), -1)


def _wrap(x):
    """x - 2 pi round(x / 2 pi), in [-pi, pi] (gradient 1)."""
    return x - 2 * math.pi * jnp.round(x / (2 * math.pi))


def _segment(times, t):
    """(i, tau, h): the segment [t_i, t_i+1] holding t (held at the ends: t is clamped to the
    span with ``where``, so the rate is zero outside it and t at an end keeps slope 1) and
    tau = (t - t_i) / h, h = t_i+1 - t_i."""
    t = jnp.asarray(t, times.dtype)
    tc = jnp.where(t < times[0], times[0], jnp.where(t > times[-1], times[-1], t))
    i = jnp.clip(jnp.searchsorted(times, tc, side="right") - 1, 0, times.shape[0] - 2)
    h = times[i + 1] - times[i]
    return i, (tc - times[i]) / h, h


def _aligned_quats(eta):
    """Unit quaternions of the waypoints' Euler angles, each on its predecessor's hemisphere
    (q_i . q_i+1 >= 0, so interpolation takes the shorter arc)."""
    q = quat_from_euler(eta)
    sgn = jnp.where(jnp.sum(q[:-1] * q[1:], -1) < 0, -1.0, 1.0).astype(q.dtype)
    return q * jnp.concatenate([jnp.ones((1,), q.dtype), jnp.cumprod(sgn)])[:, None]


def _unwrapped(eta, eta_i):
    """Euler angles of an interpolated rotation, shifted by whole turns to lie within pi of
    the segment's first waypoint angles eta_i (continuous across the segment's ends while
    neighbouring waypoints differ by less than pi per angle)."""
    return eta_i + _wrap(eta - eta_i)


# ------------------------------------------------------------------------------- waypoints
@_pytree(static=("segment",))
class WaypointTrajectory(Trajectory):
    """Timed waypoints joined by quintic segments.

    - Position: on [t_i, t_i+1], `quintic_hermite` of p_i -> p_i+1 with the waypoint
      velocities and accelerations; ``segment="min_jerk"``: both zero,
      p = p_i + (p_i+1 - p_i) s(tau), s the minimum-jerk phase (`min_jerk_phase`), so the
      end effector rests at every waypoint; ``"quintic"``: the given `velocities` and
      `accelerations` (`waypoint_trajectory` defaults: centred differences of the waypoints
      inside, zero at the ends; zero accelerations).
    - Orientation (both segment kinds): `slerp` from Q(eta_i) to Q(eta_i+1) on the min-jerk
      phase s(tau), so the angular velocity and acceleration are zero at every waypoint;
      returned as ZYX Euler angles (`euler_from_quat`) within pi of eta_i.

    C^2 in t on [t_0, t_K-1]; outside it the end pose is held.

    **Fields:** `times` (K,) s, strictly increasing, K >= 2; `poses` (K, 6) [x, y, z, phi,
    theta, psi] (m, rad), |theta| < pi/2; `velocities`, `accelerations` (K, 3) m/s, m/s^2
    (``None`` for min-jerk); `segment` (static): one of `WAYPOINT_SEGMENTS`. Neighbouring
    waypoints' Euler angles differ by less than pi each (`validate_trajectory`), so the
    pose at every waypoint is the waypoint as given.
    """

    times: Any
    poses: Any
    velocities: Any = None
    accelerations: Any = None
    segment: str = "min_jerk"

    def pose(self, t):
        i, tau, h = _segment(self.times, t)
        P = self.poses
        s = min_jerk_phase(tau)
        if self.segment == "quintic":
            V, A = self.velocities, self.accelerations
            p = quintic_hermite(P[i, :3], V[i], A[i], P[i + 1, :3], V[i + 1], A[i + 1], tau, h)
        else:
            p = P[i, :3] + (P[i + 1, :3] - P[i, :3]) * s
        Q = _aligned_quats(P[:, 3:])
        eta = euler_from_quat(slerp(Q[i], Q[i + 1], s))
        return jnp.concatenate([p, _unwrapped(eta, P[i, 3:])])


def waypoint_trajectory(times, poses, segment: str = "min_jerk", velocities=None, accelerations=None, dtype=None) -> WaypointTrajectory:
    """A `WaypointTrajectory` (validated: `validate_trajectory`).

    **Arguments:** `times` (K,) s; `poses` (K, 6) [x, y, z, phi, theta, psi]; `segment`:
    "min_jerk" (rest at every waypoint) or "quintic"; for "quintic", `velocities` (K, 3)
    (default: (p_i+1 - p_i-1) / (t_i+1 - t_i-1) inside, zero at the first and last
    waypoint) and `accelerations` (K, 3) (default zero); `dtype` of the leaves (default
    JAX's default float).
    """
    if segment not in WAYPOINT_SEGMENTS:
        raise ValueError(f"trajectory.segment = {segment!r}: allowed values are {WAYPOINT_SEGMENTS}")
    t, P = _f(times, dtype), _f(poses, dtype)
    if segment == "min_jerk":
        if velocities is not None or accelerations is not None:
            raise ValueError("trajectory.velocities/accelerations: only for segment = 'quintic' (min-jerk rests at each waypoint)")
        return validate_trajectory(WaypointTrajectory(t, P, None, None, segment))
    _check_waypoints(t, P, "trajectory")
    if velocities is None:
        inner = (P[2:, :3] - P[:-2, :3]) / (t[2:] - t[:-2])[:, None]
        z = jnp.zeros((1, 3), P.dtype)
        velocities = jnp.concatenate([z, inner, z])
    accelerations = jnp.zeros_like(P[:, :3]) if accelerations is None else accelerations
    return validate_trajectory(WaypointTrajectory(t, P, _f(velocities, P.dtype), _f(accelerations, P.dtype), segment))


# ---------------------------------------------------------------------------------- spline
def _spline_second_derivatives(times, Y, bc: str):
    """Second derivatives M (K, C) of the cubic spline through (t_i, Y_i) (Burden and Faires,
    *Numerical Analysis*, Section 3.5): h_i-1 M_i-1 + 2 (h_i-1 + h_i) M_i + h_i M_i+1 =
    6 (d_i - d_i-1) inside, d_i = (Y_i+1 - Y_i) / h_i; "natural": M_0 = M_K-1 = 0; "clamped"
    with zero end slopes: 2 h_0 M_0 + h_0 M_1 = 6 d_0, h_K-2 M_K-2 + 2 h_K-2 M_K-1 = -6 d_K-2.
    A dense solve (K is small), differentiable in the times and the values."""
    h = jnp.diff(times)
    d = jnp.diff(Y, axis=0) / h[:, None]
    one, zero = jnp.ones((1,), h.dtype), jnp.zeros((1,), h.dtype)
    if bc == "clamped":
        main = jnp.concatenate([2 * h[:1], 2 * (h[:-1] + h[1:]), 2 * h[-1:]])
        up, lo = h, h
        rhs = 6 * jnp.concatenate([d[:1], d[1:] - d[:-1], -d[-1:]])
    else:
        main = jnp.concatenate([one, 2 * (h[:-1] + h[1:]), one])
        up = jnp.concatenate([zero, h[1:]])
        lo = jnp.concatenate([h[:-1], zero])
        z = jnp.zeros_like(Y[:1])
        rhs = jnp.concatenate([z, 6 * (d[1:] - d[:-1]), z])
    A = jnp.diag(main) + jnp.diag(up, 1) + jnp.diag(lo, -1)
    return jnp.linalg.solve(A, rhs)


@_pytree(static=("bc",))
class SplineTrajectory(Trajectory):
    """A cubic spline through timed poses.

    - Position: the cubic spline through the waypoint positions (`_spline_second_derivatives`),
      on [t_i, t_i+1] p = (1 - tau) p_i + tau p_i+1 + h^2 / 6 [((1 - tau)^3 - (1 - tau)) M_i +
      (tau^3 - tau) M_i+1]; ``bc="clamped"`` (default): zero velocity at both ends, so holding
      the end poses outside the span keeps the rate continuous; ``"natural"``: zero second
      derivative at the ends (the rate jumps to zero where the end pose is held).
    - Orientation: the same spline through the waypoint quaternions Q(eta_i) (each on its
      predecessor's hemisphere), normalised: Q(t) = c(t) / |c(t)| (a normalised quaternion
      spline: unit norm by construction, through every waypoint orientation, C^2 where
      c != 0, its angular speed not constant); returned as ZYX Euler angles within pi of
      eta_i.

    **Fields:** `times` (K,) s, strictly increasing, K >= 2; `poses` (K, 6); `bc` (static):
    one of `SPLINE_BOUNDARIES`.
    """

    times: Any
    poses: Any
    bc: str = "clamped"

    def pose(self, t):
        i, tau, h = _segment(self.times, t)
        P = self.poses
        Y = jnp.concatenate([P[:, :3], _aligned_quats(P[:, 3:])], -1)
        M = _spline_second_derivatives(self.times, Y, self.bc)
        u = 1.0 - tau
        y = u * Y[i] + tau * Y[i + 1] + h * h / 6.0 * ((u**3 - u) * M[i] + (tau**3 - tau) * M[i + 1])
        q = y[3:] / jnp.sqrt(jnp.sum(y[3:] * y[3:]))
        return jnp.concatenate([y[:3], _unwrapped(euler_from_quat(q), P[i, 3:])])


def spline_trajectory(times, poses, bc: str = "clamped", dtype=None) -> SplineTrajectory:
    """A `SplineTrajectory` (validated: `validate_trajectory`).

    **Arguments:** `times` (K,) s; `poses` (K, 6); `bc`: "clamped" (zero end velocities) or
    "natural"; `dtype` of the leaves."""
    if bc not in SPLINE_BOUNDARIES:
        raise ValueError(f"trajectory.bc = {bc!r}: allowed values are {SPLINE_BOUNDARIES}")
    return validate_trajectory(SplineTrajectory(_f(times, dtype), _f(poses, dtype), bc))


# -------------------------------------------------------------------------------- function
@_pytree(static=("fn",))
class FunctionTrajectory(Trajectory):
    """A user's trajectory: ``pose(t) = fn(params, t)``, (6,) [x, y, z, phi, theta, psi].

    `fn` is static (part of the tree structure: pass one function defined once, a new lambda
    per call compiles again); `params` is any pytree of arrays, reached by ``jax.grad`` and
    ``jax.vmap``. The rates and the acceleration come from forward-mode differentiation of
    `fn` in t, so `fn` must be twice differentiable in t (written in ``jax.numpy``).
    """

    fn: Callable
    params: Any = None

    def pose(self, t):
        return self.fn(self.params, t)


def function_trajectory(fn: Callable, params=None) -> FunctionTrajectory:
    """A `FunctionTrajectory` of ``fn(params, t) -> (6,)`` (validated: its output at t = 0
    must be 6 finite numbers)."""
    if not callable(fn):
        raise TypeError(f"trajectory.fn: expected a callable fn(params, t) -> (6,), got {type(fn).__name__}")
    return validate_trajectory(FunctionTrajectory(fn, params))


# ------------------------------------------------------------------------------ validation
def _leaf(x, where: str, shape: tuple, min_rows=None):
    """A concrete leaf as a float64 array of trailing shape `shape` (None: any size there)."""
    a = np.asarray(x)
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.bool_):
        raise ValueError(f"{where}: expected real numbers, got dtype {a.dtype}")
    tail = a.shape[a.ndim - len(shape) :] if a.ndim >= len(shape) else None
    if tail is None or any(w is not None and w != s for w, s in zip(shape, tail)):
        want = tuple("K" if w is None else w for w in shape)
        raise ValueError(f"{where}: expected shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{where}: must be finite")
    return a.astype(float)


def _check_waypoints(times, poses, where: str):
    t = _leaf(times, f"{where}.times", (None,))
    K = t.shape[-1]
    if K < 2:
        raise ValueError(f"{where}.times: at least 2 waypoints needed, got {K}")
    if np.any(np.diff(t, axis=-1) <= 0):
        raise ValueError(f"{where}.times = {t.tolist()}: must be strictly increasing (t_0 < t_1 < ... < t_K-1)")
    P = _leaf(poses, f"{where}.poses", (K, 6))
    th = P[..., 4]
    if np.any(np.abs(th) >= math.pi / 2):
        raise ValueError(
            f"{where}.poses: pitch theta = {th.tolist()} rad; allowed range is (-pi/2, pi/2) (ZYX Euler angles are singular at +-pi/2)"
        )
    jump = np.abs(np.diff(P[..., 3:], axis=-2))
    if np.any(jump >= math.pi):
        i, k = np.argwhere(jump >= math.pi)[0][-2:]
        raise ValueError(
            f"{where}.poses: {('phi', 'theta', 'psi')[k]} changes by {float(jump.reshape(-1, *jump.shape[-2:])[0][i, k]):.6g} rad "
            f"between waypoints {i} and {i + 1}; allowed range is |change| < pi (add a waypoint between them)"
        )
    return K


def validate_trajectory(tr):
    """Raise ``ValueError`` naming the field and its allowed range (tracers are skipped; any
    leading batch axes are allowed):

    - `TrajectoryParams`: every leaf finite with shape (6,);
    - `WaypointTrajectory`, `SplineTrajectory`: ``times`` (K,), K >= 2, strictly increasing;
      ``poses`` (K, 6) finite with |theta| < pi/2 and each Euler angle changing by less than
      pi between neighbouring waypoints (so the interpolation's shorter arc ends on the
      angles as given); a quintic's ``velocities`` and
      ``accelerations`` (K, 3) finite; the segment kind or boundary condition from its list;
    - `FunctionTrajectory`: ``fn(params, 0.0)`` 6 finite numbers.

    **Returns:** `tr`.
    """
    if isinstance(tr, TrajectoryParams):
        for k in ("offset", "cos_amp", "sin_amp", "omega", "rate"):
            x = getattr(tr, k)
            if _is_concrete(x):
                _leaf(x, f"trajectory.{k}", (6,))
        return tr
    if not isinstance(tr, Trajectory):
        raise TypeError(f"trajectory: expected a trajectory (TrajectoryParams, WaypointTrajectory, ...), got {type(tr).__name__}")  # noqa: TRY004 (a wrong type)
    if not _is_concrete(tr):
        return tr
    if isinstance(tr, WaypointTrajectory):
        if tr.segment not in WAYPOINT_SEGMENTS:
            raise ValueError(f"trajectory.segment = {tr.segment!r}: allowed values are {WAYPOINT_SEGMENTS}")
        K = _check_waypoints(tr.times, tr.poses, "trajectory")
        if tr.segment == "quintic":
            for k in ("velocities", "accelerations"):
                if getattr(tr, k) is None:
                    raise ValueError(f"trajectory.{k}: a quintic segment needs ({K}, 3) values (waypoint_trajectory fills defaults)")
                _leaf(getattr(tr, k), f"trajectory.{k}", (K, 3))
        elif tr.velocities is not None or tr.accelerations is not None:
            raise ValueError("trajectory.velocities/accelerations: only for segment = 'quintic' (min-jerk rests at each waypoint)")
    elif isinstance(tr, SplineTrajectory):
        if tr.bc not in SPLINE_BOUNDARIES:
            raise ValueError(f"trajectory.bc = {tr.bc!r}: allowed values are {SPLINE_BOUNDARIES}")
        _check_waypoints(tr.times, tr.poses, "trajectory")
    elif isinstance(tr, FunctionTrajectory):
        out = jax.eval_shape(lambda p: tr.fn(p, jnp.zeros((), tr.dtype)), tr.params)
        if getattr(out, "shape", None) != (6,):
            raise ValueError(f"trajectory.fn: fn(params, t) must return shape (6,), got {getattr(out, 'shape', type(out).__name__)}")
        _leaf(tr.pose(jnp.zeros((), tr.dtype)), "trajectory.fn(params, 0)", (6,))
    return tr


# ------------------------------------------------------------------------------------ TOML
_PAPER_KEYS = ("offset", "cos_amp", "sin_amp", "omega", "rate")
_KIND_KEYS = {
    "paper": {"kind", *_PAPER_KEYS},
    "waypoints": {"kind", "segment", "times", "poses", "velocities", "accelerations"},
    "spline": {"kind", "bc", "times", "poses"},
}
#: Keys of ``[trajectory]`` read by the scenario, not by the trajectory (`trajectory_from_dict`).
SCENARIO_KEYS = ("start_on_trajectory",)


def _numbers(d: dict, key: str, where: str, shape: tuple, what: str):
    desc = f"{what} (shape {tuple('K' if s is None else s for s in shape)})"
    return _read_numbers(d[key], f"[{where}] {key}", shape, desc)


def _string(d: dict, key: str, where: str, allowed: tuple, default: str) -> str:
    v = d.get(key, default)
    if not isinstance(v, str) or v not in allowed:
        raise ValueError(f"[{where}] {key} = {v!r}: allowed values are {list(allowed)}")
    return v


def trajectory_from_dict(d: dict, base: TrajectoryParams | None = None, dtype=None, where: str = "trajectory"):
    """The trajectory of a ``[trajectory]`` table (the reader of ``uvms-sim``, ``uvms-sweep``
    and ``uvms-tune``), strictly, before anything is compiled.

    - ``kind = "paper"`` (default): Eq. (42); the keys offset, cos_amp, sin_amp, omega, rate
      (6 numbers each) replace those of `base` (default `paper_trajectory`).
    - ``kind = "waypoints"``: ``times = [...]`` (K numbers, s, strictly increasing),
      ``poses = [[x, y, z, phi, theta, psi], ...]`` (K rows), ``segment = "min_jerk"``
      (default) or ``"quintic"`` (then optionally ``velocities``, ``accelerations``: K rows
      of 3); `WaypointTrajectory`.
    - ``kind = "spline"``: ``times``, ``poses`` and ``bc = "clamped"`` (default) or
      ``"natural"``; `SplineTrajectory`.

    ``start_on_trajectory`` (`SCENARIO_KEYS`) is the scenario's and is ignored here.
    **Raises:** ``ValueError`` naming ``[where] key`` and the allowed values, shape or range.
    """
    if not isinstance(d, dict):
        raise ValueError(f"[{where}]: expected a table of keys, got {type(d).__name__} {d!r}")  # noqa: TRY004 (bad input is a ValueError everywhere)
    d = {k: v for k, v in d.items() if k not in SCENARIO_KEYS}
    kind = _string(d, "kind", where, TRAJECTORY_KINDS, "paper")
    bad = set(d) - _KIND_KEYS[kind]
    if bad:
        raise ValueError(
            f"[{where}] unknown key(s) {sorted(bad)} for kind = {kind!r}; allowed: {sorted(_KIND_KEYS[kind] | set(SCENARIO_KEYS))}"
        )
    if kind == "paper":
        from .._config import pytree_from_dict

        base = paper_trajectory(dtype) if base is None or not isinstance(base, TrajectoryParams) else base
        return pytree_from_dict(base, {k: v for k, v in d.items() if k != "kind"}, where)
    for key in ("times", "poses"):
        if key not in d:
            raise ValueError(
                f"[{where}] {key}: missing; kind = {kind!r} needs times = [t_0, ...] (s) and poses = [[x, y, z, phi, theta, psi], ...]"
            )
    times = _numbers(d, "times", where, (None,), "a list of times in s")
    K = times.shape[0]
    if K < 2:
        raise ValueError(f"[{where}] times = {times.tolist()}: at least 2 waypoints needed")
    if np.any(np.diff(times) <= 0):
        raise ValueError(f"[{where}] times = {times.tolist()}: must be strictly increasing (t_0 < t_1 < ...)")
    poses = _numbers(d, "poses", where, (K, 6), f"{K} poses [x, y, z, phi, theta, psi], one per time")
    if np.any(np.abs(poses[:, 4]) >= math.pi / 2):
        raise ValueError(f"[{where}] poses: pitch theta = {poses[:, 4].tolist()} rad; allowed range is (-pi/2, pi/2)")
    jump = np.abs(np.diff(poses[:, 3:], axis=0))
    if np.any(jump >= math.pi):
        i, k = np.argwhere(jump >= math.pi)[0]
        raise ValueError(
            f"[{where}] poses: {('phi', 'theta', 'psi')[k]} changes by {jump[i, k]:.6g} rad between rows {i} and {i + 1}; "
            "allowed range is |change| < pi (add a waypoint between them)"
        )
    if kind == "spline":
        return spline_trajectory(times, poses, _string(d, "bc", where, SPLINE_BOUNDARIES, "clamped"), dtype)
    segment = _string(d, "segment", where, WAYPOINT_SEGMENTS, "min_jerk")
    extra = {}
    for key in ("velocities", "accelerations"):
        if key in d:
            if segment != "quintic":
                raise ValueError(f"[{where}] {key}: only with segment = 'quintic' (min-jerk segments rest at every waypoint)")
            extra[key] = _numbers(d, key, where, (K, 3), f"{K} rows of 3 numbers")
    return waypoint_trajectory(times, poses, segment, dtype=dtype, **extra)


def trajectory_to_dict(tr) -> dict:
    """The ``[trajectory]`` table of a trajectory (`trajectory_from_dict` reads it back): Eq.
    (42)'s five keys (no ``kind``: the table of the paper's files), or ``kind``, ``times``,
    ``poses`` and the segment or boundary condition. **Raises:** ``ValueError`` for a
    `FunctionTrajectory` (a function has no TOML form)."""
    py = lambda x: np.asarray(x).tolist()
    if isinstance(tr, TrajectoryParams):
        return {k: py(getattr(tr, k)) for k in _PAPER_KEYS}
    if isinstance(tr, WaypointTrajectory):
        out = {"kind": "waypoints", "segment": tr.segment, "times": py(tr.times), "poses": py(tr.poses)}
        if tr.segment == "quintic":
            out.update(velocities=py(tr.velocities), accelerations=py(tr.accelerations))
        return out
    if isinstance(tr, SplineTrajectory):
        return {"kind": "spline", "bc": tr.bc, "times": py(tr.times), "poses": py(tr.poses)}
    raise ValueError(f"trajectory: a {type(tr).__name__} has no TOML form (kinds: {TRAJECTORY_KINDS})")


def read_trajectory_table(d: dict, base: TrajectoryParams | None = None, dtype=None, where: str = "trajectory"):
    """The one reader of a ``[trajectory]`` table for every command: the trajectory
    (`trajectory_from_dict`) and the scenario's ``start_on_trajectory`` flag (true: the
    CLIKA's reference, and the plant, start on the trajectory's pose at t = 0,
    `uvms_jax.simulation.start_on_trajectory`; default false). Checks only (nothing is
    compiled, no inverse kinematics).

    **Returns:** ``(trajectory, start_on_trajectory)``. **Raises:** ``ValueError`` naming
    ``[where] key``.
    """
    if not isinstance(d, dict):
        raise ValueError(f"[{where}]: expected a table of keys, got {type(d).__name__} {d!r}")  # noqa: TRY004 (bad input is a ValueError everywhere)
    start = d.get("start_on_trajectory", False)
    if not isinstance(start, bool):
        raise ValueError(f"[{where}] start_on_trajectory = {start!r}: expected true or false")  # noqa: TRY004 (bad input is a ValueError everywhere)
    return trajectory_from_dict(d, base, dtype, where), start


def load_trajectory_file(path, option: str = "--trajectory") -> dict:
    """The ``[trajectory]`` table of a TOML file, checked (`read_trajectory_table`), for a
    command that takes the trajectory from a file of its own (``uvms-tune --trajectory``). A
    ``uvms-sim`` configuration file serves: its other tables are not read here.

    **Raises:** ``ValueError`` naming `option`, the file and the key.
    """
    from .._config import load_toml

    d = load_toml(path, option)
    if "trajectory" not in d:
        raise ValueError(f"{option} {path}: no [trajectory] table (kind = 'waypoints' | 'spline' | 'paper', times, poses, ...)")
    try:
        read_trajectory_table(d["trajectory"])
    except ValueError as e:
        raise ValueError(f"{option} {path}: {e}") from None
    return d["trajectory"]
