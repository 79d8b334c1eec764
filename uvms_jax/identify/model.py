"""Identification of a free-floating vehicle-manipulator from logged trials, by gradient
through the prescribed-motion rollout (`uvms_jax.dynamics.prescribed`).

**Parameters** (`parameter_specs`; the preset's values are the prior, each bounded to a
physical box and optimised in units of its `scale`):

- ``net_buoyancy``: B - W of the vehicle without the arm's links, N (up positive);
- ``r_b``: the centre of buoyancy in the vehicle frame, m (NED body axes);
- ``wet_weight``: each arm link's mass minus the water it displaces, kg (its density
  ``(w + rho V) / V``, the volume kept);
- ``linear_damping``, ``quadratic_damping``, ``added_mass``: magnitudes per axis (the model
  stores Fossen's negative derivatives, Fossen 2011, Eq. 6.23 and 7.7);
- ``mocap_align``: roll and pitch of the motion-capture body frame in the vehicle frame, rad
  (``R_meas = R(eta) R_align``, ``R_align = R_z(0) R_y(theta_a) R_x(phi_a)``);
- ``marker``: the motion-capture origin in the vehicle frame, m (``p_meas = p + R(eta) r_m``);
- ``v0``: per-trial initial rates of eta (m/s, rad/s), prior the loader's estimate.

**Loss** (`window_loss`): multiple shooting over non-overlapping windows of each trial. Every
window starts from the measured pose (corrected by the alignment and marker parameters) and,
for a trial's first window, from the identified initial rates, for the others from the
rates fitted to the measured pose (least-squares quadratic over the window's first 0.5 s).
Each window is integrated by RK4 under the logged joint motion. The residuals are roll and
pitch (weight 1 per ``sigma_angle``), the yaw change and the position change since the
window's start (weights `w_yaw`, `w_pos`), over unmasked samples only. Short windows keep the
slow yaw drift and the net-buoyancy ascent (2.5 cm/s) from dominating: each contributes only
what it changes within a window, while roll and pitch, which the restoring moments and the
arm set, are matched everywhere; a weak quadratic pull toward the prior (``prior_weight`` in
scale units) keeps the parameters the data cannot pin down at their prior.

**Replay** (`replay`): one rollout per trial from its start over its whole length (the
evaluation of ``uvms-identify --evaluate``), batched by padding to the longest trial.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..dynamics.prescribed import JointMotion, prescribed_rollout
from ..integrators import RK4
from ..kinematics import euler_from_rotation, rzyx

__all__ = [
    "ParamSpec",
    "parameter_specs",
    "Windows",
    "Replays",
    "make_windows",
    "make_replays",
    "build_params",
    "window_loss",
    "replay",
    "replay_errors",
    "residuals",
    "LossConfig",
    "GLOBAL_NAMES",
]

GLOBAL_NAMES = (
    "net_buoyancy",
    "r_b",
    "wet_weight",
    "linear_damping",
    "quadratic_damping",
    "added_mass",
    "mocap_align",
    "marker",
)


@dataclass(frozen=True)
class ParamSpec:
    """One parameter group: `prior`, `lower`, `upper`, `scale` (arrays of one shape), `unit`
    per entry and entry `labels`."""

    name: str
    prior: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    scale: np.ndarray
    unit: tuple
    labels: tuple


AXES = ("x", "y", "z", "phi", "theta", "psi")


def parameter_specs(params) -> dict:
    """The global parameter groups of `params` (a `UVMSParams`, the prior), in `GLOBAL_NAMES`
    order (module docstring)."""
    v, a, fl = params.vehicle, params.arm, params.fluid_params
    g, rho = float(fl.gravity), float(fl.density)
    m = float(v.mass)
    net = (float(v.buoyancy_ratio) - 1.0) * m * g
    V = np.pi * np.asarray(a.link_radius) ** 2 * _link_lengths(a)
    wet = (np.asarray(a.density) - rho) * V
    r_b = np.asarray(v.r_b, float)
    lin, quad, add = (0.0 - np.asarray(x, float) + 0.0 for x in (v.linear_damping, v.quadratic_damping, v.added_mass))
    tr_rot = lambda t, r: np.array([t] * 3 + [r] * 3, float)
    lin_u, quad_u = ("N s/m",) * 3 + ("N m s",) * 3, ("N s^2/m^2",) * 3 + ("N m s^2",) * 3
    add_u = ("kg",) * 3 + ("kg m^2",) * 3
    n = len(wet)
    specs = [
        ParamSpec("net_buoyancy", np.array([net]), np.array([net - 15.0]), np.array([net + 15.0]), np.array([1.0]), ("N",), ("B - W",)),
        ParamSpec("r_b", r_b, r_b - 0.03, r_b + 0.03, np.full(3, 0.003), ("m",) * 3, ("x", "y", "z")),
        ParamSpec(
            "wet_weight",
            wet,
            np.zeros(n),
            np.maximum(3 * wet, 0.1),
            np.full(n, 0.02),
            ("kg",) * n,
            tuple(f"link {i + 1}" for i in range(n)),
        ),
        ParamSpec("linear_damping", lin, np.zeros(6), tr_rot(60.0, 5.0), tr_rot(5.0, 0.2), lin_u, AXES),
        ParamSpec("quadratic_damping", quad, np.zeros(6), tr_rot(400.0, 10.0), tr_rot(30.0, 0.5), quad_u, AXES),
        ParamSpec("added_mass", add, np.zeros(6), tr_rot(40.0, 1.0), tr_rot(3.0, 0.05), add_u, AXES),
        ParamSpec("mocap_align", np.zeros(2), np.full(2, -0.05), np.full(2, 0.05), np.full(2, 0.003), ("rad",) * 2, ("phi", "theta")),
        ParamSpec("marker", np.zeros(3), np.full(3, -0.3), np.full(3, 0.3), np.full(3, 0.02), ("m",) * 3, ("x", "y", "z")),
    ]
    return {s.name: s for s in specs}


def _link_lengths(arm, xp=np):
    """The model's cylinder lengths |d_i| + |a_{i+1}| (`uvms_jax.presets.preset_params`)."""
    a = xp.asarray(arm.a)
    return xp.abs(xp.asarray(arm.d)) + xp.abs(xp.concatenate([a[1:], xp.zeros(1)]))


V0_LOWER = np.array([-0.1, -0.1, -0.1, -0.2, -0.2, -0.2])
V0_SCALE = np.array([0.005, 0.005, 0.005, 0.01, 0.01, 0.01])


def build_params(prior, theta: dict):
    """`prior` (`UVMSParams`) with the global parameters `theta` (group name -> array)."""
    v, a, fl = prior.vehicle, prior.arm, prior.fluid_params
    m = v.mass
    ratio = 1.0 + theta["net_buoyancy"][0] / (m * fl.gravity)
    V = jnp.pi * a.link_radius**2 * _link_lengths(a, jnp)
    density = (theta["wet_weight"] + fl.density * V) / V
    veh = v.replace(
        buoyancy_ratio=ratio,
        r_b=theta["r_b"],
        linear_damping=-theta["linear_damping"],
        quadratic_damping=-theta["quadratic_damping"],
        added_mass=-theta["added_mass"],
    )
    return prior.replace(vehicle=veh, arm=a.replace(density=density))


def _align(theta):
    return rzyx(jnp.concatenate([theta["mocap_align"], jnp.zeros(1)]))


def _measured(theta, eta):
    """Roll, pitch, yaw and position the motion capture would report for vehicle poses
    `eta` (..., 6): ``R(eta) R_align`` and ``p + R(eta) r_m``."""
    R = rzyx(eta[..., 3:6])
    ang = euler_from_rotation(R @ _align(theta))
    pos = eta[..., :3] + R @ theta["marker"]
    return ang, pos


def _true_pose(theta, eta_meas):
    """The vehicle pose whose measurement is `eta_meas` (`_measured`'s inverse)."""
    R = rzyx(eta_meas[..., 3:6]) @ _align(theta).T
    ang = euler_from_rotation(R)
    pos = eta_meas[..., :3] - R @ theta["marker"]
    return jnp.concatenate([pos, ang], -1)


class Windows(NamedTuple):
    """Stacked shooting windows (W windows of S steps): `eta` (W, S+1, 6) measured poses,
    `mask` (W, S+1), `q`, `q_dot`, `q_ddot` (W, 2S+1, n), `v_data` (W, 6) fitted initial
    rates, `first` (W,) True for a trial's first window, `trial` (W,) the trial's index."""

    eta: jnp.ndarray
    mask: jnp.ndarray
    q: jnp.ndarray
    q_dot: jnp.ndarray
    q_ddot: jnp.ndarray
    v_data: jnp.ndarray
    first: jnp.ndarray
    trial: jnp.ndarray


def _rates_at(t, eta, k, n_fit):
    sl = slice(k, k + n_fit)
    tt = t[sl] - t[k]
    A = np.stack([np.ones_like(tt), tt, tt**2], -1)
    return np.linalg.lstsq(A, eta[sl], rcond=None)[0][1]


def make_windows(trials, window: float, *, min_fraction: float = 0.5, fit_window: float = 0.5) -> Windows:
    """Cut `trials` (`uvms_jax.data.Trial`, one grid step) into windows of `window` seconds.

    A window is kept when its first sample is unmasked and at least `min_fraction` of its
    samples are. **Raises** ``ValueError`` when no window is kept.
    """
    dt = trials[0].dt
    S = int(round(window / dt))
    n_fit = max(3, int(round(fit_window / dt)) + 1)
    out = {k: [] for k in Windows._fields}
    for i, tr in enumerate(trials):
        K = len(tr.t)
        for k0 in range(0, K - S, S):
            m = tr.mask[k0 : k0 + S + 1]
            if not m[0] or m.mean() < min_fraction or not tr.mask[k0 : k0 + n_fit].all():
                continue
            out["eta"].append(tr.eta[k0 : k0 + S + 1])
            out["mask"].append(m)
            for name in ("q", "q_dot", "q_ddot"):
                out[name].append(getattr(tr, name)[2 * k0 : 2 * (k0 + S) + 1])
            out["v_data"].append(_rates_at(tr.t, tr.eta, k0, n_fit))
            out["first"].append(k0 == 0)
            out["trial"].append(i)
    if not out["eta"]:
        raise ValueError(f"no usable {window} s window in the trials (first sample and {min_fraction:.0%} of samples unmasked)")
    return Windows(*(jnp.asarray(np.asarray(out[k])) for k in Windows._fields))


@dataclass(frozen=True)
class LossConfig:
    """Residual weights: `sigma_angle` rad, `sigma_pos` m, `w_yaw`, `w_pos` (relative to roll
    and pitch), `prior_weight` (per squared scale unit), the grid step `dt` s."""

    dt: float = 0.05
    sigma_angle: float = float(np.radians(1.0))
    sigma_pos: float = 0.02
    w_yaw: float = 0.1
    w_pos: float = 0.1
    prior_weight: float = 1e-3


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def _rollout_measured(prior, theta, eta_meas0, v0, q, q_dot, q_ddot, dt):
    params = build_params(prior, theta)
    eta0 = _true_pose(theta, eta_meas0)
    motion = JointMotion(jnp.asarray(0.0), jnp.asarray(dt), q, q_dot, q_ddot)
    res = prescribed_rollout(params, eta0, v0, motion, integrator=RK4)
    return _measured(theta, res.eta)


def residuals(prior, theta, v0, win: Windows, cfg: LossConfig):
    """Weighted residuals (W, S+1, 6): roll, pitch, yaw change, position change (3), zero
    where masked (``jnp.where``, so a NaN in a masked sample never reaches the gradient)."""
    v_start = jnp.where(win.first[:, None], v0[win.trial], win.v_data)

    def one(eta, v, q, qd, qdd):
        ang, pos = _rollout_measured(prior, theta, eta[0], v, q, qd, qdd, cfg.dt)
        return ang, pos

    ang, pos = jax.vmap(one)(win.eta, v_start, win.q, win.q_dot, win.q_ddot)
    m = win.mask[..., None]
    meas = jnp.where(m, win.eta, win.eta[:, :1])  # masked samples: any finite value
    e_rp = _wrap(ang[..., :2] - meas[..., 3:5])
    e_yaw = _wrap((ang[..., 2] - ang[:, :1, 2]) - (meas[..., 5] - meas[:, :1, 5]))[..., None]
    e_pos = (pos - pos[:, :1]) - (meas[..., :3] - meas[:, :1, :3])
    r = jnp.concatenate(
        [e_rp / cfg.sigma_angle, np.sqrt(cfg.w_yaw) * e_yaw / cfg.sigma_angle, np.sqrt(cfg.w_pos) * e_pos / cfg.sigma_pos], -1
    )
    return jnp.where(m, r, 0.0)


def window_loss(prior, theta, v0, win: Windows, cfg: LossConfig, specs: dict | None = None):
    """Mean squared weighted residual per unmasked sample (`residuals`) plus the prior pull
    ``prior_weight * sum(((theta - prior) / scale)^2)`` when `specs` is given."""
    r = residuals(prior, theta, v0, win, cfg)
    loss = jnp.sum(r**2) / jnp.maximum(jnp.sum(win.mask), 1)
    if specs is not None:
        for k, s in specs.items():
            loss = loss + cfg.prior_weight * jnp.sum(((theta[k] - s.prior) / s.scale) ** 2)
    return loss


class Replays(NamedTuple):
    """Whole trials padded to K samples: `eta` (T, K, 6), `mask` (T, K), `q`, `q_dot`,
    `q_ddot` (T, 2K-1, n), `v0` (T, 6), `length` (T,) samples."""

    eta: jnp.ndarray
    mask: jnp.ndarray
    q: jnp.ndarray
    q_dot: jnp.ndarray
    q_ddot: jnp.ndarray
    v0: jnp.ndarray
    length: np.ndarray


def make_replays(trials) -> Replays:
    """Pad `trials` to the longest: the joints hold their last value, the mask is False."""
    K = max(len(t.t) for t in trials)
    out = {k: [] for k in Replays._fields}
    for tr in trials:
        n = len(tr.t)
        pad = K - n
        out["eta"].append(np.concatenate([tr.eta, np.repeat(tr.eta[-1:], pad, 0)]))
        out["mask"].append(np.concatenate([tr.mask, np.zeros(pad, bool)]))
        out["q"].append(np.concatenate([tr.q, np.repeat(tr.q[-1:], 2 * pad, 0)]))
        for k in ("q_dot", "q_ddot"):
            x = getattr(tr, k)
            out[k].append(np.concatenate([x, np.zeros((2 * pad, x.shape[1]))]))
        out["v0"].append(tr.eta_dot0)
        out["length"].append(n)
    arrs = {k: jnp.asarray(np.asarray(v)) for k, v in out.items() if k != "length"}
    return Replays(**arrs, length=np.asarray(out["length"]))


def replay(prior, theta, rep: Replays, dt: float, v0=None):
    """Measured-frame roll, pitch, yaw (T, K, 3) and position (T, K, 3) of every trial
    replayed from its first sample (initial rates `v0`, default the loader's)."""
    v = rep.v0 if v0 is None else v0
    return jax.vmap(lambda e, v_, q, qd, qdd: _rollout_measured(prior, theta, e[0], v_, q, qd, qdd, dt))(
        rep.eta, v, rep.q, rep.q_dot, rep.q_ddot
    )


def replay_errors(ang, pos, eta, mask):
    """Per-trial errors of a replay against the measured poses `eta` (T, K, 6) where `mask`:
    squared-error sums and sample counts, as NumPy, for RMS roll, pitch, yaw change (rad) and
    position change (m, Euclidean)."""
    ang, pos, eta, mask = (np.asarray(x) for x in (ang, pos, eta, mask))
    wrap = lambda a: np.arctan2(np.sin(a), np.cos(a))
    e_roll = wrap(ang[..., 0] - eta[..., 3])
    e_pitch = wrap(ang[..., 1] - eta[..., 4])
    e_yaw = wrap((ang[..., 2] - ang[:, :1, 2]) - (eta[..., 5] - eta[:, :1, 5]))
    e_pos = np.linalg.norm((pos - pos[:, :1]) - (eta[..., :3] - eta[:, :1, :3]), axis=-1)
    sq = lambda e: np.where(mask, e**2, 0.0).sum(1)
    return {"roll": sq(e_roll), "pitch": sq(e_pitch), "yaw_change": sq(e_yaw), "position_change": sq(e_pos), "n": mask.sum(1)}
