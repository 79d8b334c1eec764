"""Joint position limits of the plant: a stiff, damped unilateral spring at each joint stop.

The limit is a penalty (Kelvin-Voigt) contact, the usual compliant joint stop of multibody
simulators (MuJoCo's soft constraints, Drake's joint limits in its continuous plant): with
the penetrations s_hi = q - q_max and s_lo = q_min - q of joint i,

    tau_lim,i = -k_i (r(s_hi) - r(s_lo)) - c_i (g(s_hi) + g(s_lo)) q_dot_i

a torque on the joint coordinate only, added to the true plant's generalised input
(Eq. 17: M_zeta zeta_ddot + ... = tau_zeta + tau_lim). The controller's nominal model does
not know the stops (the hats of Eq. 19 are unchanged).

- hard mode: r(s) = max(s, 0), g(s) = [s > 0]: exactly zero inside [q_min, q_max];
- smooth mode (``smooth=True``, for gradients): the C^1 ramp r(s) = s^2 / (2 w) on
  [0, w], s - w / 2 beyond, and the smoothstep gate g(s) = x^2 (3 - 2 x), x = clip(s / w,
  0, 1); still exactly zero inside the range, differentiable everywhere.

Stiffness and damping (`limit_gains`): the joint with effective inertia m_i =
1 / (M_zeta^-1)_ii is a critically damped oscillator in contact, k_i = m_i omega^2,
c_i = 2 m_i omega, with omega = ratio / dt. Its eigenvalue -omega (double) lies inside
RK4's real stability interval (-2.785 / dt, 0) for ratio < 2.785; the default ratio 1
leaves room for the coupling between joints and the change of m_i with the configuration.
A joint pushed by a torque T and meeting the stop at speed v penetrates at most

    T / k_i + v / (e omega)         (`penetration_bound`)

(the static deflection plus the critically damped overshoot max_t v t exp(-omega t)); a
joint whose inertia grows beyond m_i during the run is under-damped, and `penetration_bound`
adds the step response's overshoot.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._params import _pytree

__all__ = [
    "JointLimits",
    "JointLimitMetrics",
    "LIMIT_FREQUENCY_RATIO",
    "joint_limits",
    "joint_limit_columns",
    "joint_limit_metrics",
    "joint_limit_torque",
    "limit_flags",
    "limit_gains",
    "penetration",
    "penetration_bound",
    "plant_limit_torque",
    "validate_joint_limits",
]

#: omega dt of the default contact oscillator (RK4 is stable for a real eigenvalue up to 2.785).
LIMIT_FREQUENCY_RATIO = 1.0


@_pytree(static=("smooth",))
class JointLimits:
    """Joint position limits of the plant (module docstring).

    **Fields:**
    - `q_min`, `q_max`: the stops per joint, rad, shape (n,).
    - `stiffness`: k per joint, N m/rad, shape (n,).
    - `damping`: c per joint, N m s/rad, shape (n,).
    - `width`: w of the smooth mode's ramp, rad (scalar).
    - `smooth`: static; True uses the C^1 ramp and the smoothstep gate.
    """

    q_min: Any
    q_max: Any
    stiffness: Any
    damping: Any
    width: Any
    smooth: bool = False


class JointLimitMetrics(NamedTuple):
    """**Fields:**
    - `time_at_limit`: fraction of the time each joint is beyond a stop, (n,) (1).
    - `max_penetration`: the largest distance beyond a stop per joint, rad, (n,).
    """

    time_at_limit: Any
    max_penetration: Any


def _ramp_gate(s, smooth: bool, width):
    if not smooth:
        return jnp.maximum(s, 0.0), (s > 0).astype(s.dtype)
    w = width
    r = jnp.where(s <= 0, 0.0, jnp.where(s < w, s * s / (2 * w), s - 0.5 * w))
    x = jnp.clip(s / w, 0.0, 1.0)
    return r, x * x * (3.0 - 2.0 * x)


def joint_limit_torque(limits: JointLimits, q, q_dot):
    """tau_lim of the module docstring, shape (n,), N m, for joint angles `q` and rates
    `q_dot` (n,)."""
    q, q_dot = jnp.asarray(q), jnp.asarray(q_dot)
    r_hi, g_hi = _ramp_gate(q - limits.q_max, limits.smooth, limits.width)
    r_lo, g_lo = _ramp_gate(limits.q_min - q, limits.smooth, limits.width)
    return -limits.stiffness * (r_hi - r_lo) - limits.damping * (g_hi + g_lo) * q_dot


def plant_limit_torque(params, zeta, zeta_dot):
    """The generalised force of ``params.joint_limits`` on zeta, shape (N,) (zero on the
    vehicle's coordinates), or None when the plant has no limits."""
    lim = getattr(params, "joint_limits", None)
    if lim is None:
        return None
    nv = params.n_vehicle
    zeta, zeta_dot = jnp.asarray(zeta), jnp.asarray(zeta_dot)
    tau = joint_limit_torque(lim, zeta[nv:], zeta_dot[nv:])
    return jnp.concatenate([jnp.zeros((nv,), tau.dtype), tau])


def penetration(limits: JointLimits, q):
    """Distance beyond the nearer stop, max(q - q_max, q_min - q, 0), rad, shape of `q`
    (leading axes allowed)."""
    q = jnp.asarray(q)
    return jnp.maximum(jnp.maximum(q - limits.q_max, limits.q_min - q), 0.0)


def limit_flags(limits: JointLimits, q):
    """1.0 where a joint is beyond a stop (penetration > 0), else 0.0; shape of `q`."""
    return (penetration(limits, q) > 0).astype(jnp.asarray(q).dtype)


def joint_limit_metrics(limits: JointLimits, q, t) -> JointLimitMetrics:
    """Time at a limit and largest penetration of a joint-angle series `q` (T, n) sampled
    at `t` (T,) (trapezoidal in time, as the thrusters' saturation fraction)."""
    from ..actuators.metrics import saturation_fraction

    q = jnp.asarray(q)
    return JointLimitMetrics(saturation_fraction(limit_flags(limits, q), jnp.asarray(t)), jnp.max(penetration(limits, q), axis=0))


def joint_limit_columns(metrics: JointLimitMetrics, joint_names) -> dict:
    """``{"joint_limits.time_at_limit.q1": (value, "1"), "joint_limits.max_penetration.q1":
    (value, "rad"), ...}``: named columns of `JointLimitMetrics`."""
    out = {}
    for field, unit in (("time_at_limit", "1"), ("max_penetration", "rad")):
        v = jnp.asarray(getattr(metrics, field))
        for i, name in enumerate(joint_names):
            out[f"joint_limits.{field}.{name}"] = (v[..., i], unit)
    return out


def penetration_bound(limits: JointLimits, torque, speed, effective_inertia):
    """The deepest penetration of a joint of inertia m pushed into its stop by a constant
    |torque| T and meeting it at |speed| v, rad, per joint: with omega = sqrt(k / m) and the
    damping ratio z = c / (2 sqrt(k m)), the step response's peak T / k (1 + exp(-pi z /
    sqrt(1 - z^2))) plus the impulse response's peak v / omega exp(-z / sqrt(1 - z^2)
    atan(sqrt(1 - z^2) / z)) for z < 1; T / k + v / (e omega) for z >= 1 (critical and
    over-damped). Pass the largest m the joint has over the run for a bound that holds.
    """
    k, c, m = np.asarray(limits.stiffness, float), np.asarray(limits.damping, float), np.asarray(effective_inertia, float)
    omega = np.sqrt(k / m)
    z = c / (2.0 * np.sqrt(k * m))
    under = z < 1
    r = np.sqrt(np.where(under, 1.0 - z * z, 1.0))
    overshoot = np.where(under, np.exp(-math.pi * z / r), 0.0)
    impulse = np.where(under, np.exp(-z / r * np.arctan2(r, z)), math.exp(-1.0))
    return np.abs(torque) / k * (1.0 + overshoot) + np.abs(speed) / omega * impulse


def limit_gains(params, zeta, dt: float, *, ratio: float = LIMIT_FREQUENCY_RATIO):
    """Stiffness and damping of critically damped stops for an integrator step `dt`
    (module docstring): k_i = m_i omega^2, c_i = 2 m_i omega, omega = ratio / dt, with m_i =
    1 / (M^-1)_ii of the true plant (M_zeta times ``params.uncertainty.mass``) at `zeta`.

    **Returns:** ``(stiffness, damping, effective_inertia)``, numpy arrays of shape (n,).
    """
    from ._multibody import mass_matrix

    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"limit_gains: dt = {dt!r}: allowed range is (0, inf) s")
    if not (0 < ratio < 2.785):
        raise ValueError(f"limit_gains: ratio = {ratio!r}: allowed range is (0, 2.785) (RK4's real stability bound)")
    M = np.asarray(jax.jit(mass_matrix)(params.replace(joint_limits=None), jnp.asarray(zeta)), np.float64)
    M = M * float(np.asarray(params.uncertainty.mass))
    m = 1.0 / np.diag(np.linalg.inv(M))[params.n_vehicle :]
    omega = ratio / dt
    return m * omega**2, 2.0 * m * omega, m


def joint_limits(
    q_min, q_max, stiffness, damping, *, smooth: bool = False, width: float = 1e-3, n_joints: int | None = None, dtype=None
) -> JointLimits:
    """Build and validate `JointLimits` (scalars broadcast to `n_joints`, default the length
    of `q_min`). For gains matched to an integrator step, see `limit_gains`.

    **Returns:** a validated `JointLimits`.
    """
    dt = dtype if dtype is not None else jnp.result_type(float)
    if n_joints is None:
        n_joints = max(int(np.size(x)) for x in (q_min, q_max, stiffness, damping))
    full = lambda x: jnp.broadcast_to(jnp.asarray(x, dt), (n_joints,)) if np.ndim(x) == 0 else jnp.asarray(x, dt)
    lim = JointLimits(full(q_min), full(q_max), full(stiffness), full(damping), jnp.asarray(width, dt), bool(smooth))
    return validate_joint_limits(lim, n_joints)


def _bad(message: str) -> ValueError:
    return ValueError(" ".join(message.split()))


def validate_joint_limits(lim: JointLimits, n_joints: int, where: str = "joint_limits") -> JointLimits:
    """Check `JointLimits` for an arm of `n_joints` before compiling; ``ValueError`` naming
    the first bad field: shapes (n,), finite values, q_min < q_max, stiffness in (0, inf),
    damping in [0, inf), width in (0, inf), smooth a bool. Tracer leaves are skipped.

    **Returns:** `lim` unchanged.
    """
    if not isinstance(lim, JointLimits):
        raise _bad(f"{where}: expected a JointLimits, got {type(lim).__name__}")
    if not isinstance(lim.smooth, (bool, np.bool_)):
        raise _bad(f"{where}.smooth = {lim.smooth!r}: expected true or false (a bool)")
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(lim)):
        return lim
    v = {f: np.asarray(getattr(lim, f)) for f in ("q_min", "q_max", "stiffness", "damping", "width")}
    for f in ("q_min", "q_max", "stiffness", "damping"):
        if v[f].shape[-1:] != (n_joints,):
            raise _bad(f"{where}.{f} has shape {v[f].shape}: expected ({n_joints},), one value per joint")
    for f, x in v.items():
        if not np.all(np.isfinite(x)):
            raise _bad(f"{where}.{f} = {x.tolist()}: must be finite")
    for i in range(n_joints):
        if not np.all(v["q_min"][..., i] < v["q_max"][..., i]):
            raise _bad(
                f"{where}.q_min[{i}] = {v['q_min'][..., i].tolist()} >= {where}.q_max[{i}] = {v['q_max'][..., i].tolist()}: min must be below max (rad)"
            )
    for f, lo_incl, unit in (("stiffness", False, "N m/rad"), ("damping", True, "N m s/rad"), ("width", False, "rad")):
        ok = v[f] >= 0 if lo_incl else v[f] > 0
        if not np.all(ok):
            rng = "[0, inf)" if lo_incl else "(0, inf)"
            raise _bad(f"{where}.{f} = {v[f].tolist()}: allowed range is {rng} {unit}")
    return lim
