"""Thrusters: configuration matrix, limits, first-order thrust lag, the thruster actuator.

The vehicle part of the controller's request, ``tau_zeta_v``, is the generalised force of
the free vehicle coordinates; the body wrench of the free body axes is
``w = J^-T tau_zeta_v`` (J of `vehicle_jacobian`, Eqs. 3-5). It is allocated to thrust
commands ``u_cmd`` within the limits (`uvms_jax.actuators.allocation`); the thrusts follow
with a first-order lag ``u_dot = (u_cmd - u) / tau_lag`` and the vehicle receives
``J^T T u`` (rows of T: the free body axes), not the request.

On a model with fixed vehicle dofs (the paper's x, y, z, psi) only the rows of T of the free
body axes are allocated: the forces and moments on the fixed axes are taken by the
constraint, so the allocation neither asks for them nor cancels them.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import _scalar as S
from .._params import VEHICLE_DOF_NAMES, _pytree
from ._base import Actuator, check_limits_and_lags, free_axes, validation_error, vehicle_jacobian
from .allocation import ALLOCATIONS, allocate

__all__ = [
    "ThrusterAux",
    "ThrusterParams",
    "ThrusterState",
    "thruster_configuration",
    "thruster_params",
    "thruster_stage",
    "thrusters",
    "validate_thrusters",
]

# A thrust within this fraction of its range from a limit counts as saturated (flags).
SATURATION_TOLERANCE = 1e-3


@_pytree(static=("allocation", "n_iter", "lag", "smooth"))
class ThrusterParams:
    """m thrusters fixed to the vehicle.

    **Fields:**
    - `positions`: r_i, shape (m, 3), m, in the vehicle frame (NED body axes, origin the
      vehicle-frame origin of `VehicleParams`).
    - `directions`: d_i, shape (m, 3): the direction of positive thrust (normalised by
      `thruster_configuration`, so thrusts are in N).
    - `thrust_min`: reverse limit per thruster, N, shape (m,) (negative).
    - `thrust_max`: forward limit per thruster, N, shape (m,).
    - `time_constant`: first-order lag tau_lag per thruster, s, shape (m,).
    - `sharpness`: b of the soft clip in smooth mode, 1/N (scalar).
    - `allocation`: static method name, one of "clip", "redistributed", "box_lsq".
    - `n_iter`: static iteration count of the allocation.
    - `lag`: static; False delivers the allocated thrust at once (no state).
    - `smooth`: static; True uses the soft clip of sharpness b (differentiable everywhere).
    """

    positions: Any
    directions: Any
    thrust_min: Any
    thrust_max: Any
    time_constant: Any
    sharpness: Any
    allocation: str = "box_lsq"
    n_iter: int = 50
    lag: bool = True
    smooth: bool = False


class ThrusterState(NamedTuple):
    """The thrusts u, shape (m,), N (with lag)."""

    thrust: Any


class ThrusterAux(NamedTuple):
    """Diagnostics of the thruster stage at one instant.

    **Fields:**
    - `wrench_requested`: body wrench asked for on the free body axes, shape (k,) (N, N m).
    - `wrench_delivered`: ``T u`` on the same axes, shape (k,).
    - `thrust_command`: allocated thrusts, shape (m,), N.
    - `thrust`: delivered thrusts (after the lag), shape (m,), N.
    - `saturated`: 1.0 where the command is at a limit (within 0.1 % of the range), shape (m,).
    """

    wrench_requested: Any
    wrench_delivered: Any
    thrust_command: Any
    thrust: Any
    saturated: Any


def thruster_configuration(positions, directions):
    """Configuration matrix T (6, m) with columns ``[d_i; r_i x d_i]`` (Fossen 2011), the
    directions normalised: the body wrench is ``tau = T u``.

    **Arguments:**
    - `positions`: r_i, shape (m, 3), m.
    - `directions`: d_i, shape (m, 3), non-zero.

    **Returns:** shape (6, m), rows [X, Y, Z, K, M, N].
    """
    r = jnp.asarray(positions)
    d = jnp.asarray(directions)
    for name, x in (("positions", r), ("directions", d)):  # outside jit: a NaN or inf entry would give a NaN column
        if _concrete(x) and x.ndim == 2:
            bad = np.flatnonzero(~np.all(np.isfinite(np.asarray(x, float)), axis=-1))
            if bad.size:
                i = int(bad[0])
                raise ValueError(f"thruster_configuration: {name}[{i}] = {np.asarray(x)[i].tolist()}: every entry must be finite")
    if _concrete(d) and d.ndim == 2:  # outside jit: a zero direction would give a NaN column
        zero = np.flatnonzero(np.linalg.norm(np.asarray(d, float), axis=-1) <= 1e-12)
        if zero.size:
            raise ValueError(f"thruster_configuration: directions[{int(zero[0])}] has zero length (a thrust direction must be non-zero)")
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    return jnp.concatenate([d, jnp.cross(r, d)], -1).T


def thruster_params(
    positions,
    directions,
    thrust_min,
    thrust_max,
    time_constant=None,
    *,
    allocation: str = "box_lsq",
    n_iter: int | None = None,
    lag: bool = True,
    smooth: bool = False,
    sharpness: float = 1.0,
    model_params=None,
    dtype=None,
) -> ThrusterParams:
    """Build and validate `ThrusterParams` (limits may be scalars, broadcast to m).

    **Arguments:** the fields of `ThrusterParams`; `time_constant` None means no lag;
    `n_iter` None: 8 for "redistributed", 50 for "box_lsq"; `model_params`: a
    `UVMSParams` to check the rank of T on its free vehicle dofs; `dtype` of the leaves.

    **Returns:** a validated `ThrusterParams`.
    """
    f = lambda x: jnp.asarray(x, dtype=dtype if dtype is not None else jnp.result_type(float))
    positions = f(positions)
    m = positions.shape[0] if positions.ndim == 2 else 0
    if time_constant is None:
        time_constant, lag = 0.0, False
    if n_iter is None:
        n_iter = 8 if allocation == "redistributed" else 50
    p = ThrusterParams(
        positions=positions,
        directions=f(directions),
        thrust_min=jnp.broadcast_to(f(thrust_min), (m,)) if np.ndim(thrust_min) == 0 else f(thrust_min),
        thrust_max=jnp.broadcast_to(f(thrust_max), (m,)) if np.ndim(thrust_max) == 0 else f(thrust_max),
        time_constant=jnp.broadcast_to(f(time_constant), (m,)) if np.ndim(time_constant) == 0 else f(time_constant),
        sharpness=f(sharpness),
        allocation=allocation,
        n_iter=n_iter,
        lag=lag,
        smooth=smooth,
    )
    return validate_thrusters(p, model_params)


def _concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def validate_thrusters(p: ThrusterParams, model_params=None, where: str = "thrusters") -> ThrusterParams:
    """Check `ThrusterParams` before compiling; ``ValueError`` naming the first bad field.

    Checks: shapes (m, 3) and (m,), finite values, a non-zero length of every direction,
    ``thrust_min < thrust_max`` per thruster, time constants > 0 with lag (>= 0 without),
    sharpness > 0, the static allocation name and iteration count, and (with
    `model_params`) that T has full rank on the free vehicle axes. Tracer leaves are skipped.

    **Returns:** `p` unchanged.
    """
    if p.allocation not in ALLOCATIONS:
        raise validation_error(f"{where}.allocation = {p.allocation!r}: must be one of {list(ALLOCATIONS)}")
    if not (isinstance(p.n_iter, int) and 0 <= p.n_iter <= 10000):
        raise validation_error(f"{where}.n_iter = {p.n_iter!r}: must be an integer in [0, 10000]")
    if not _concrete(p.positions):
        return p
    r = np.asarray(p.positions)
    if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 1:
        raise validation_error(f"{where}.positions has shape {r.shape}: expected (m, 3) with m >= 1")
    m = r.shape[0]
    leaves = {
        "positions": (m, 3),
        "directions": (m, 3),
        "thrust_min": (m,),
        "thrust_max": (m,),
        "time_constant": (m,),
        "sharpness": (),
    }
    vals = {}
    for name, shape in leaves.items():
        x = getattr(p, name)
        if not _concrete(x):
            return p
        x = np.asarray(x)
        if x.shape != shape:
            raise validation_error(f"{where}.{name} has shape {x.shape}, expected {shape} (m = {m} thrusters)")
        if not np.all(np.isfinite(x)):
            raise validation_error(f"{where}.{name} = {x.tolist()}: must be finite")
        vals[name] = x
    length = np.linalg.norm(vals["directions"], axis=1)
    for i in range(m):
        if length[i] <= 1e-12:
            raise validation_error(f"{where}.directions[{i}]: zero length (a thrust direction must be a non-zero vector)")
    check_limits_and_lags(where, vals["thrust_min"], vals["thrust_max"], "thrust_min", "thrust_max", "N", vals["time_constant"], p.lag)
    if not vals["sharpness"] > 0:
        raise validation_error(f"{where}.sharpness = {float(vals['sharpness'])}: allowed range is (0, inf) 1/N")
    if model_params is not None:
        T = np.asarray(thruster_configuration(vals["positions"], vals["directions"]))
        rows = free_axes(model_params)
        rank = int(np.linalg.matrix_rank(T[rows], tol=1e-9 * max(1.0, np.abs(T).max())))
        if rank < len(rows):
            names = [VEHICLE_DOF_NAMES[i] for i in rows]
            raise validation_error(
                f"{where}: the configuration matrix T has rank {rank} on the free vehicle dofs {names}, "
                f"needs {len(rows)} (positions/directions cannot produce every free body force and moment)"
            )
    return p


def _state_init(p: ThrusterParams, dtype):
    if not p.lag:
        return ()
    return ThrusterState(thrust=jnp.zeros(jnp.shape(p.thrust_max), dtype))


def thruster_stage(p: ThrusterParams, state, request, model_params):
    """The vehicle part of the request through the thrusters.

    **Arguments:** `p`: `ThrusterParams`; `state`: `ThrusterState` or ``()`` (no lag);
    `request`: an `ActuatorRequest`; `model_params`: a `UVMSParams`.

    **Returns:** ``(tau_zeta_v (n_vehicle,), state_dot, ThrusterAux)``.
    """
    nv = model_params.n_vehicle
    J = vehicle_jacobian(model_params, request.zeta)
    tau_v = request.tau_zeta[:nv]
    w_req = S.spd_solve(J @ J.T, J @ tau_v)  # J^T w = tau_v
    T = thruster_configuration(p.positions, p.directions)[free_axes(model_params)]
    b = p.sharpness if p.smooth else None
    u_cmd = allocate(p.allocation, T, w_req, p.thrust_min, p.thrust_max, p.n_iter, b)
    if p.lag:
        u = state.thrust
        state_dot = ThrusterState(thrust=(u_cmd - u) / p.time_constant)
    else:
        u, state_dot = u_cmd, ()
    w_del = T @ u
    tol = SATURATION_TOLERANCE * (p.thrust_max - p.thrust_min)
    sat = ((u_cmd >= p.thrust_max - tol) | (u_cmd <= p.thrust_min + tol)).astype(u_cmd.dtype)
    aux = ThrusterAux(w_req, w_del, u_cmd, u, sat)
    return J.T @ w_del, state_dot, aux


@functools.cache
def thrusters() -> Actuator:
    """Thrusters on the vehicle coordinates; the joint torques pass unchanged.

    ``act_params`` is a `ThrusterParams`; the state is a `ThrusterState` (thrusts, starting
    at zero) with lag, else ``()``; aux is a `ThrusterAux`.

    **Returns:** an `Actuator`.
    """

    def init(act_params, model_params, dtype):
        return _state_init(act_params, dtype)

    def dynamics(act_params, state, request, model_params):
        tau_v, state_dot, aux = thruster_stage(act_params, state, request, model_params)
        tau = jnp.concatenate([tau_v, request.tau_zeta[model_params.n_vehicle :]])
        return tau, state_dot, aux

    return Actuator(init, dynamics)
