"""Actuator metrics over a time series of the actuator aux (leading axis: time).

Integrals and time fractions use the trapezoidal rule on the sample times ``t``, so they do
not depend on a uniform sampling.

The energy proxy is ``E = integral of sum_i |u_i|^1.5 dt`` (units N^1.5 s): by momentum
theory the ideal power of a propeller producing thrust u is ``|u|^1.5 / sqrt(2 rho A)``, so
E is proportional to the energy the thrusters draw, up to their efficiency and disc area.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from .combined import UVMSActuatorAux
from .joint_motors import MotorAux
from .thrusters import ThrusterAux

__all__ = [
    "ENERGY_EXPONENT",
    "METRIC_UNITS",
    "actuator_metric_columns",
    "MotorMetrics",
    "ThrusterMetrics",
    "actuator_metrics",
    "energy_proxy",
    "motor_metrics",
    "peak_abs",
    "rms_error",
    "saturation_fraction",
    "thruster_metrics",
    "time_average",
    "time_integral",
]

#: The exponent of the energy proxy, integral of sum |u_i|^ENERGY_EXPONENT dt.
ENERGY_EXPONENT = 1.5


class ThrusterMetrics(NamedTuple):
    """**Fields:**
    - `saturation_fraction`: fraction of the time each thruster's command is at a limit, (m,).
    - `peak_thrust`: max |u_i| over time, N, (m,).
    - `wrench_error_rms`: RMS over time of requested - delivered wrench per free body axis, (k,) (N, N m).
    - `energy_proxy`: integral of sum |u_i|^1.5 dt, N^1.5 s (scalar).
    """

    saturation_fraction: Any
    peak_thrust: Any
    wrench_error_rms: Any
    energy_proxy: Any


class MotorMetrics(NamedTuple):
    """**Fields:**
    - `saturation_fraction`: fraction of the time each joint's request is beyond a limit, (n,).
    - `peak_torque`: max |tau_i| delivered, N m, (n,).
    - `torque_error_rms`: RMS over time of requested - delivered torque, N m, (n,).
    """

    saturation_fraction: Any
    peak_torque: Any
    torque_error_rms: Any


def _weights(t):
    """Trapezoidal weights of the samples t (T,), summing to t[-1] - t[0]."""
    t = jnp.asarray(t)
    dt = jnp.diff(t)
    z = jnp.zeros((1,), t.dtype)
    return 0.5 * (jnp.concatenate([dt, z]) + jnp.concatenate([z, dt]))


def time_integral(x, t):
    """Trapezoidal integral over time of x (T, ...) sampled at t (T,). **Returns:** shape (...)."""
    w = _weights(t)
    return jnp.tensordot(w, jnp.asarray(x), axes=(0, 0))


def time_average(x, t):
    """Time average of x (T, ...) over [t_0, t_-1] (trapezoidal). **Returns:** shape (...)."""
    return time_integral(x, t) / (t[-1] - t[0])


def saturation_fraction(flags, t):
    """Fraction of the time a flag (T, k) of 0/1 floats is set. **Returns:** shape (k,)."""
    return time_average(flags, t)


def peak_abs(x):
    """max over time of |x| (T, k). **Returns:** shape (k,)."""
    return jnp.max(jnp.abs(x), axis=0)


def rms_error(requested, delivered, t):
    """sqrt(time average of (requested - delivered)^2), per component. **Returns:** shape (k,)."""
    e = jnp.asarray(requested) - jnp.asarray(delivered)
    return jnp.sqrt(time_average(e * e, t))


def energy_proxy(u, t, exponent: float = ENERGY_EXPONENT):
    """integral of sum_i |u_i|^exponent dt of thrusts u (T, m) (module docstring).

    **Returns:** a scalar (N^exponent s).
    """
    return time_integral(jnp.sum(jnp.abs(u) ** exponent, axis=-1), t)


def thruster_metrics(aux: ThrusterAux, t) -> ThrusterMetrics:
    """Metrics of a `ThrusterAux` time series sampled at t (T,)."""
    return ThrusterMetrics(
        saturation_fraction=saturation_fraction(aux.saturated, t),
        peak_thrust=peak_abs(aux.thrust),
        wrench_error_rms=rms_error(aux.wrench_requested, aux.wrench_delivered, t),
        energy_proxy=energy_proxy(aux.thrust, t),
    )


def motor_metrics(aux: MotorAux, t) -> MotorMetrics:
    """Metrics of a `MotorAux` time series sampled at t (T,)."""
    return MotorMetrics(
        saturation_fraction=saturation_fraction(aux.saturated, t),
        peak_torque=peak_abs(aux.torque),
        torque_error_rms=rms_error(aux.torque_requested, aux.torque, t),
    )


def actuator_metrics(aux, t):
    """Metrics of any actuator aux of this package sampled at t (T,).

    **Returns:** `ThrusterMetrics`, `MotorMetrics`, a dict ``{"thrusters": ..., "motors": ...}``
    for the combined actuator, or ``()`` for the identity actuator.
    """
    if isinstance(aux, UVMSActuatorAux):
        return {"thrusters": thruster_metrics(aux.thrusters, t), "motors": motor_metrics(aux.motors, t)}
    if isinstance(aux, ThrusterAux):
        return thruster_metrics(aux, t)
    if isinstance(aux, MotorAux):
        return motor_metrics(aux, t)
    if aux == ():
        return ()
    raise TypeError(f"actuator_metrics: unknown aux type {type(aux).__name__}")


#: Unit of each metric field ("1": a fraction of the time).
METRIC_UNITS = {
    "saturation_fraction": "1",
    "peak_thrust": "N",
    "wrench_error_rms": "force",  # N on the linear body axes, N m on the angular ones
    "energy_proxy": "N^1.5 s",
    "peak_torque": "N m",
    "torque_error_rms": "N m",
}


def actuator_metric_columns(metrics, body_axes=("x", "y", "z", "phi", "theta", "psi"), joint_names=None) -> dict:
    """The metrics of `actuator_metrics` as named columns, one per component.

    **Arguments:** `metrics`: `ThrusterMetrics`, `MotorMetrics`, the combined dict or ``()``
    (leading batch axes allowed); `body_axes`: names of the free body axes (the wrench
    error's components); `joint_names`: names of the joints (default q1..qn).

    **Returns:** ``{name: (values, unit)}`` with names such as
    ``"thrusters.saturation_fraction.T3"``, ``"thrusters.wrench_error_rms.psi"``,
    ``"thrusters.energy_proxy"``, ``"motors.peak_torque.q2"``; empty for ``()``.
    """
    if isinstance(metrics, dict):
        parts = metrics.items()
    elif isinstance(metrics, ThrusterMetrics):
        parts = [("thrusters", metrics)]
    elif isinstance(metrics, MotorMetrics):
        parts = [("motors", metrics)]
    else:
        return {}
    out = {}
    for group, m in parts:
        for field, v in m._asdict().items():
            v = jnp.asarray(v)
            unit = METRIC_UNITS[field]
            if group == "motors":
                names = list(joint_names) if joint_names is not None else [f"q{i + 1}" for i in range(v.shape[-1])]
            elif field == "wrench_error_rms":
                names = list(body_axes)
            elif field in ("saturation_fraction", "peak_thrust"):
                names = [f"T{i + 1}" for i in range(v.shape[-1])]
            else:
                out[f"{group}.{field}"] = (v, unit)
                continue
            for i, name in enumerate(names):
                u = ("N" if name in ("x", "y", "z") else "N m") if unit == "force" else unit
                out[f"{group}.{field}.{name}"] = (v[..., i], u)
    return out
