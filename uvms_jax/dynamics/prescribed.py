"""Prescribed joint motion: the free-floating vehicle under an arm that follows given q(t).

Partition Eq. (13) into the vehicle rows v (the free vehicle coordinates) and the joint rows q:

    [M_vv M_vq] [eta_ddot]   [n_v]   [tau_v]
    [M_qv M_qq] [q_ddot  ] + [n_q] = [tau_q],     n = C zeta_dot + D zeta_dot + G.

With q, q_dot, q_ddot given, the vehicle rows alone fix the vehicle's accelerations,

    eta_ddot = M_vv^-1 (tau_v - M_vq q_ddot - n_v),

and the joint rows give the torques the arm needed, tau_q = M_qv eta_ddot + M_qq q_ddot + n_q
(inverse dynamics). M and n come from `uvms_jax.dynamics.dynamics_terms` in the model's
evaluation (``params.evaluation``, "jacobian" or "recursive"), so everything here is pure and works under
``jit``, ``vmap`` and ``grad``.

`prescribed_rollout` integrates the vehicle state (eta, eta_dot) over a uniform grid with a
fixed-step `uvms_jax.integrators.Integrator` (RK4 by default) under a joint motion sampled on
the grid and its midpoints (`JointMotion`: the stages of an RK4 step fall on these instants).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._params import UVMSParams
from ..integrators import RK4, Integrator
from ._multibody import dynamics_terms

__all__ = [
    "JointMotion",
    "PrescribedResult",
    "vehicle_acceleration",
    "prescribed_accelerations",
    "prescribed_vector_field",
    "prescribed_rollout",
]


class JointMotion(NamedTuple):
    """Joint angles and rates on the half-step grid ``t_k = t0 + k dt / 2``, k = 0 .. 2K - 2
    (the K grid points and their midpoints): `q`, `q_dot`, `q_ddot` each (2K - 1, n); `t0`,
    `dt` scalars (s)."""

    t0: jnp.ndarray
    dt: jnp.ndarray
    q: jnp.ndarray
    q_dot: jnp.ndarray
    q_ddot: jnp.ndarray

    def at(self, t):
        """(q, q_dot, q_ddot) at time `t`, which must be a grid point or a midpoint."""
        k = jnp.clip(jnp.round((t - self.t0) / (0.5 * self.dt)).astype(jnp.int32), 0, self.q.shape[0] - 1)
        return self.q[k], self.q_dot[k], self.q_ddot[k]


class PrescribedResult(NamedTuple):
    """`prescribed_rollout` output on the K grid points: `eta`, `eta_dot` (K, n_vehicle)."""

    eta: jnp.ndarray
    eta_dot: jnp.ndarray


def _split(params: UVMSParams, eta, eta_dot, q, q_dot, q_ddot, current: bool):
    nv = params.n_vehicle
    zeta = jnp.concatenate([jnp.asarray(eta), jnp.asarray(q)])
    zeta_dot = jnp.concatenate([jnp.asarray(eta_dot), jnp.asarray(q_dot)])
    t = dynamics_terms(params, zeta, zeta_dot, current=current)
    M, n = t.mass_matrix, t.bias.total()
    return nv, M, n, jnp.asarray(q_ddot)


def prescribed_accelerations(params: UVMSParams, eta, eta_dot, q, q_dot, q_ddot, tau_v=None, *, current: bool = False):
    """Vehicle accelerations and joint torques under prescribed joint motion (module docstring).

    **Arguments:**
    - `params`: `UVMSParams` (the nominal model: no uncertainty scaling).
    - `eta`, `eta_dot`: (n_vehicle,) the free vehicle coordinates and their rates.
    - `q`, `q_dot`, `q_ddot`: (n_joints,) the prescribed joint motion.
    - `tau_v`: (n_vehicle,) generalised vehicle force (default zero: thrusters off).
    - `current`: C and D at the current-relative velocity (Eq. 15).

    **Returns:** ``(eta_ddot, tau_q)``: (n_vehicle,) and (n_joints,).
    """
    nv, M, n, q_ddot = _split(params, eta, eta_dot, q, q_dot, q_ddot, current)
    f = -n[:nv] - M[:nv, nv:] @ q_ddot
    if tau_v is not None:
        f = f + jnp.asarray(tau_v)
    eta_ddot = jnp.linalg.solve(M[:nv, :nv], f)
    tau_q = M[nv:, :nv] @ eta_ddot + M[nv:, nv:] @ q_ddot + n[nv:]
    return eta_ddot, tau_q


def vehicle_acceleration(params: UVMSParams, eta, eta_dot, q, q_dot, q_ddot, tau_v=None, *, current: bool = False):
    """eta_ddot = M_vv^-1 (tau_v - M_vq q_ddot - n_v), (n_vehicle,) (`prescribed_accelerations`)."""
    return prescribed_accelerations(params, eta, eta_dot, q, q_dot, q_ddot, tau_v, current=current)[0]


def prescribed_vector_field(params: UVMSParams, motion: JointMotion, tau_v=None, *, current: bool = False):
    """The vector field ``f(t, (eta, eta_dot)) -> (eta_dot, eta_ddot)`` of the free-floating
    vehicle under `motion` (t on the grid or its midpoints), for an `Integrator`."""

    def f(t, y):
        eta, eta_dot = y
        q, q_dot, q_ddot = motion.at(t)
        return eta_dot, vehicle_acceleration(params, eta, eta_dot, q, q_dot, q_ddot, tau_v, current=current)

    return f


def prescribed_rollout(
    params: UVMSParams,
    eta0,
    eta_dot0,
    motion: JointMotion,
    tau_v=None,
    *,
    integrator: Integrator = RK4,
    current: bool = False,
) -> PrescribedResult:
    """Integrate the vehicle from ``(eta0, eta_dot0)`` at ``motion.t0`` over the K grid points of
    `motion` (a ``lax.scan`` of `integrator` steps of ``motion.dt``).

    **Returns:** `PrescribedResult` with the K states, the first being the initial one.
    """
    n_steps = (motion.q.shape[0] - 1) // 2
    f = prescribed_vector_field(params, motion, tau_v, current=current)
    dt = jnp.asarray(motion.dt)
    y0 = (jnp.asarray(eta0), jnp.asarray(eta_dot0))

    def body(y, k):
        y1 = integrator.step(f, motion.t0 + k * dt, y, dt)
        return y1, y1

    _, (eta, eta_dot) = jax.lax.scan(body, y0, jnp.arange(n_steps, dtype=dt.dtype))
    return PrescribedResult(jnp.concatenate([y0[0][None], eta]), jnp.concatenate([y0[1][None], eta_dot]))
