"""The closed loop of Section 4 (Fig. 3) as one jit-compiled, vmap-able rollout.

Per integration step the augmented state (plant zeta, zeta_dot; CLIKA zeta_r; controller
and observer states) is advanced by one RK4 step of

    zeta_r_dot, zeta_r_ddot = CLIKA(zeta_r, t)                       (Eqs. 10/9, Remark 1)
    F = -M_hat^-1 (C_hat zeta_dot + D_hat zeta_dot + G_hat)          (Eq. 19, nominal model)
    u, controller_dot = controller(e1, z1, zeta_r_ddot, F)           (Eqs. 20-51)
    tau_zeta = M_hat u
    zeta_ddot = true plant(tau_zeta, tau_zeta,d = -M_hat d_zeta(t))  (Eq. 17 with current)

inside ``jax.lax.scan``; the record is sampled every ``record_dt``. The true lumped
disturbance of Eq. (18) is recorded as d = zeta_ddot - F - u.

Divergence: after every step the new state is checked (finite and below
``divergence_threshold``); the first failing step freezes the state, so a batch member that
diverges never turns the others' numbers into NaN, and the result says when and which state
component failed.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .._linalg import eigvalsh_jacobi, mm, mv
from ..control import ControlInputs, ControllerState, Gains, make_controller, validate_gains
from .. import _scalar as S
from ..dynamics._multibody import model_and_plant_terms, plant_terms
from ..dynamics._recursive import model_and_plant_body_terms, recursive_terms, sym_mv
from ..kinematics._clik import ClikGains, clik_acceleration, desired_pose
from ..kinematics._forward import ee_jacobian, forward_kinematics, selection_matrix
from ..kinematics._rotations import euler_from_rotation, j1, j2
from .scenario import Scenario, SimConfig, external_disturbance, validate_config, validate_scenario

__all__ = [
    "SimState",
    "Record",
    "RolloutResult",
    "closed_loop_rhs",
    "rollout",
    "make_rollout",
    "state_names",
    "body_input",
    "ee_error",
]


class SimState(NamedTuple):
    """The augmented closed-loop state."""

    zeta: Any
    zeta_dot: Any
    zeta_r: Any
    controller: ControllerState


class Record(NamedTuple):
    """Time series sampled every ``record_dt`` (leading axis: samples at t = 0 ... duration).

    - `t`; `x_d`, `x_E`: desired and actual end-effector pose [p, phi, theta, psi] (6,);
      `e_E`: x_E - x_d with angle differences wrapped to (-pi, pi];
    - `zeta`, `zeta_dot`, `zeta_r`, `zeta_r_dot`, `zeta_r_ddot`: (N,);
    - `tau_zeta`: generalised input; `tau`: body-frame input J^-T tau_zeta (Table 6);
    - `d`, `d_hat`: true lumped disturbance (Eq. 18) and its ESO estimate;
    - `s`: the case's sliding variable; `z2`: Eq. (20);
    - `delta_hat` (), `chi_hat` (2N, N): adaptive parameters;
    - `sigma_min`: smallest singular value of J_E(zeta_r) (CLIKA conditioning);
    - `clik_error`: the CLIKA reconstruction error (6,).
    """

    t: Any
    x_d: Any
    x_E: Any
    e_E: Any
    zeta: Any
    zeta_dot: Any
    zeta_r: Any
    zeta_r_dot: Any
    zeta_r_ddot: Any
    tau_zeta: Any
    tau: Any
    d: Any
    d_hat: Any
    s: Any
    z2: Any
    delta_hat: Any
    chi_hat: Any
    sigma_min: Any
    clik_error: Any


class RolloutResult(NamedTuple):
    """A rollout's record and its health.

    - `record`: `Record`.
    - `diverged`: bool; `fail_time`: time of the first failing step, s (-1 if none);
      `fail_index`: index into `state_names(...)` of the first bad component (-1 if none).
      After a failure the state is frozen, so the record stays finite.
    """

    record: Record
    diverged: Any
    fail_time: Any
    fail_index: Any


def state_names(n_dof: int, dof_names=None) -> list[str]:
    """Names of the flattened `SimState` components, for divergence reports."""
    names = list(dof_names) if dof_names is not None else [str(i) for i in range(n_dof)]
    out = [f"zeta[{k}]" for k in names] + [f"zeta_dot[{k}]" for k in names] + [f"zeta_r[{k}]" for k in names]
    ctrl = [
        ("controller.int_sig_e1", n_dof),
        ("controller.int_sig_z1", n_dof),
        ("controller.int_sig_z2_a3", n_dof),
        ("controller.int_sig_z2_b1", n_dof),
        ("controller.eso.z_hat", n_dof),
        ("controller.eso.d_hat", n_dof),
        ("controller.delta_hat", 0),
        ("controller.chi_hat", 2 * n_dof * n_dof),
        ("controller.int_sig_phi", n_dof),
    ]
    for name, size in ctrl:
        if size == 0:
            out.append(name)
        elif name == "controller.chi_hat":
            out += [f"{name}[{i // n_dof},{i % n_dof}]" for i in range(size)]
        else:
            out += [f"{name}[{k}]" for k in names]
    return out


def body_input(params, zeta, tau_zeta, *, lapack: bool = True):
    """Body-frame input tau with tau_zeta = J^T tau (Eq. 13, J of Eq. 5 on the free dofs).

    ``lapack=False`` solves the normal equations (J J^T) tau = J tau_zeta by the unrolled
    Cholesky factorisation instead of an LU call (J is invertible; same values to rounding).
    """
    eta = jnp.asarray(selection_matrix(params), zeta.dtype) @ zeta
    eta2 = eta[3:6]
    n = params.n_joints
    Jf = jnp.zeros((6 + n, 6 + n), zeta.dtype)
    Jf = Jf.at[:3, :3].set(j1(eta2)).at[3:6, 3:6].set(j2(eta2)).at[6:, 6:].set(jnp.eye(n, dtype=zeta.dtype))
    E = jnp.asarray(selection_matrix(params), zeta.dtype)
    J = E.T @ Jf @ E  # rows: body velocities of the free dofs
    if not lapack:
        return S.spd_solve(mm(J, J.T), mv(J, tau_zeta))
    return jnp.linalg.solve(J.T, tau_zeta)


def sigma_min(params, zeta_r, *, lapack: bool = True):
    """Smallest singular value of J_E(zeta_r) (Eq. 8), the distance to a kinematic singularity.

    ``lapack=False`` takes sqrt(lambda_min(J_E J_E^T)) by Jacobi rotations
    (`eigvalsh_jacobi`) instead of an SVD call; the square loses the relative accuracy of
    the smallest values in float32.
    """
    J = ee_jacobian(params, zeta_r)
    if lapack:
        return jnp.linalg.svd(J, compute_uv=False)[-1]
    return jnp.sqrt(jnp.maximum(eigvalsh_jacobi(mm(J, J.T))[..., 0], 0.0))


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def ee_error(x_E, x_d):
    """End-effector pose error x_E - x_d, angles wrapped to (-pi, pi] (Tables 5, Eq. 54)."""
    e = x_E - x_d
    return jnp.concatenate([e[..., :3], _wrap(e[..., 3:])], -1)


def calls_lapack(method: str) -> bool:
    """Whether a rollout with ``SimConfig.dynamics_method = method`` calls LAPACK routines.

    The Jacobian form ("auto", "jacobian") solves with LU and takes sigma_min from an SVD;
    the recursive form calls no LAPACK routine anywhere. Batched LAPACK calls split over
    XLA's thread pool, and on a CPU split into several devices those splits can wait on
    each other for ever (seen with jaxlib 0.10.2), so only LAPACK-free rollouts are safe to
    shard there at any batch size.
    """
    return method != "recursive"


def _method(cfg: SimConfig) -> str:
    """The dynamics evaluation of `cfg` ("auto" is "jacobian", see `SimConfig`)."""
    return "jacobian" if cfg.dynamics_method == "auto" else cfg.dynamics_method


def closed_loop_rhs(cfg: SimConfig, scenario: Scenario, gains: Gains, clik: ClikGains, t, y: SimState, noise=None, *, method=None):
    """Time derivative of the closed-loop state and the diagnostics at (t, y).

    `method`: "jacobian" or "recursive" evaluation of the dynamics (default: from
    ``cfg.dynamics_method``); "recursive" also evaluates the CLIKA entry by entry
    (``clik_acceleration(..., entrywise=True)``).

    **Returns:** ``(y_dot, aux)`` with aux a dict of the quantities recorded in `Record`.
    """
    method = _method(cfg) if method is None else method
    p = scenario.params
    ctrl = make_controller(cfg.case, sat_mode=cfg.sat_mode, smooth=cfg.smooth)
    zr_dot, zr_ddot, e_clik = clik_acceleration(
        p, clik, scenario.trajectory, y.zeta_r, t, method=cfg.clik_method, entrywise=method == "recursive"
    )
    zeta_m, zeta_dot_m = y.zeta, y.zeta_dot
    if noise is not None:
        zeta_m, zeta_dot_m = zeta_m + noise[0], zeta_dot_m + noise[1]
    plant = _entry_dynamics if method == "recursive" else _array_dynamics
    F, m_hat, true_accel = plant(scenario, y, zeta_m, zeta_dot_m, shared=noise is None)
    inputs = ControlInputs(e1=zeta_m - y.zeta_r, z1=zeta_dot_m - zr_dot, zeta_r_ddot=zr_ddot, F=F)
    u, c_dot, caux = ctrl.dynamics(gains, y.controller, inputs)
    tau_zeta = m_hat(u)
    d_zeta = external_disturbance(scenario.disturbance, t)
    zeta_ddot = true_accel(tau_zeta + m_hat(d_zeta))  # tau_zeta,d = -M_hat d_zeta
    y_dot = SimState(zeta=y.zeta_dot, zeta_dot=zeta_ddot, zeta_r=zr_dot, controller=c_dot)
    aux = dict(
        zeta_r_dot=zr_dot,
        zeta_r_ddot=zr_ddot,
        tau_zeta=tau_zeta,
        d=zeta_ddot - F - u,  # Eq. (18)
        d_hat=caux.d_hat,
        s=caux.s,
        z2=caux.z2,
        delta_hat=caux.delta_hat,
        clik_error=e_clik,
    )
    return y_dot, aux


def _array_dynamics(scenario, y, zeta_m, zeta_dot_m, *, shared):
    """The model and plant terms of the closed loop in array form (``method="jacobian"``).

    **Returns:** ``(F, m_hat, true_accel)``: F of Eq. (19), ``x -> M_hat x`` and
    ``f -> M^-1 (f - C - D - G)`` of the true plant (Eq. 17).
    """
    if shared:
        # The controller measures the true state: one kinematics pass serves both models.
        nom, tru = model_and_plant_terms(scenario.params, scenario.plant_params, y.zeta, y.zeta_dot)
    else:
        nom = plant_terms(scenario.params, zeta_m, zeta_dot_m, true_plant=False)
        tru = plant_terms(scenario.plant_params, y.zeta, y.zeta_dot, true_plant=True)
    M_hat = nom.mass_matrix
    F = -jnp.linalg.solve(M_hat, nom.bias.total())
    b_true = tru.bias.total()
    return F, (lambda x: mv(M_hat, x)), (lambda f: jnp.linalg.solve(tru.mass_matrix, f - b_true))


def _entry_dynamics(scenario, y, zeta_m, zeta_dot_m, *, shared):
    """`_array_dynamics` entry by entry (``method="recursive"``, `dynamics._recursive`):
    M_hat and M are used through their unrolled Cholesky factors and products, never
    stacked into arrays."""
    p = scenario.params
    n = p.n_dof
    if shared:
        nom, tru = model_and_plant_body_terms(p, scenario.plant_params, y.zeta, y.zeta_dot)
    else:
        nom = recursive_terms(p, zeta_m, zeta_dot_m)
        tru = recursive_terms(scenario.plant_params, y.zeta, y.zeta_dot, current=True, scaled=True)

    like = y.zeta_dot[0]
    F = S.stack(S.vscale(-1.0, S.cho_solve(S.cholesky(nom.M), nom.total())), like)
    chol_true, b_true = S.cholesky(tru.M), tru.total()

    def m_hat(x):
        return S.stack(sym_mv(nom.M, S.unstack(x, n)), like)

    def true_accel(f):
        return S.stack(S.cho_solve(chol_true, S.vsub(S.unstack(f, n), b_true)), like)

    return F, m_hat, true_accel


def _initial_state(cfg, scenario, gains):
    ctrl = make_controller(cfg.case, sat_mode=cfg.sat_mode, smooth=cfg.smooth)
    dtype = jnp.asarray(scenario.zeta0).dtype
    return SimState(
        zeta=jnp.asarray(scenario.zeta0),
        zeta_dot=jnp.asarray(scenario.zeta_dot0),
        zeta_r=jnp.asarray(scenario.zeta_r0),
        controller=ctrl.init(gains, scenario.params.n_dof, dtype),
    )


def _rollout(cfg: SimConfig, scenario: Scenario, gains: Gains, clik: ClikGains, method: str = "jacobian") -> RolloutResult:
    p = scenario.params
    y0 = _initial_state(cfg, scenario, gains)
    dtype = y0.zeta.dtype
    h = jnp.asarray(cfg.dt, dtype)
    k_steps = cfg.steps_per_record
    thr = jnp.asarray(cfg.divergence_threshold, dtype)
    use_noise = cfg.measurement_noise
    lapack = calls_lapack(method)
    key = jax.random.PRNGKey(scenario.noise_seed)

    def noise_at(step):
        if not use_noise:
            return None
        k1, k2 = jax.random.split(jax.random.fold_in(key, step))
        n = p.n_dof
        return (
            scenario.noise_zeta * jax.random.normal(k1, (n,), dtype),
            scenario.noise_zeta_dot * jax.random.normal(k2, (n,), dtype),
        )

    def f(t, y, noise):
        return closed_loop_rhs(cfg, scenario, gains, clik, t, y, noise, method=method)

    # RK4 as a scan over its four stages: the closed-loop vector field is traced once,
    # which keeps compilation short. The steps return no diagnostics (which would be
    # written out at every stage and step); the record evaluates the field once more at
    # its sample time, which is stage 1 of the step that starts there.
    a_stage = jnp.asarray([0.0, 0.5, 0.5, 1.0], dtype)
    b_stage = jnp.asarray([1.0, 2.0, 2.0, 1.0], dtype) / 6.0

    def rk4(t, y, noise):
        def stage(c, ab):
            k_prev, acc = c
            a, b = ab
            y_i = jax.tree_util.tree_map(lambda yi, ki: yi + (a * h) * ki, y, k_prev)
            k, _ = f(t + a * h, y_i, noise)
            acc = jax.tree_util.tree_map(lambda s_, ki: s_ + b * ki, acc, k)
            return (k, acc), None

        zeros = jax.tree_util.tree_map(jnp.zeros_like, y)
        (_, acc), _ = jax.lax.scan(stage, (zeros, zeros), (a_stage, b_stage))
        return jax.tree_util.tree_map(lambda yi, s_: yi + h * s_, y, acc)

    def guarded_step(carry, _):
        y, step, alive, fail_step, fail_idx = carry
        t = step.astype(dtype) * h
        y_new = rk4(t, y, noise_at(step))
        flat, _ = ravel_pytree(y_new)
        bad = ~jnp.isfinite(flat) | (jnp.abs(flat) > thr)
        ok = ~jnp.any(bad)
        newly = alive & ~ok
        fail_step = jnp.where(newly, step + 1, fail_step)
        fail_idx = jnp.where(newly, jnp.argmax(bad).astype(jnp.int32), fail_idx)
        keep = alive & ok
        y_next = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), y_new, y)
        return (y_next, step + 1, keep, fail_step, fail_idx), None

    def record_interval(carry, _):
        y, step = carry[0], carry[1]
        t = step.astype(dtype) * h
        _, aux = f(t, y, noise_at(step))  # the diagnostics at the sample time t
        carry, _ = jax.lax.scan(guarded_step, carry, None, length=k_steps)
        kin = forward_kinematics(scenario.plant_params, y.zeta)
        x_E = jnp.concatenate([kin.p_E, euler_from_rotation(kin.I_R_E)])
        x_d = desired_pose(scenario.trajectory, t)
        rec = Record(
            t=t,
            x_d=x_d,
            x_E=x_E,
            e_E=ee_error(x_E, x_d),
            zeta=y.zeta,
            zeta_dot=y.zeta_dot,
            zeta_r=y.zeta_r,
            zeta_r_dot=aux["zeta_r_dot"],
            zeta_r_ddot=aux["zeta_r_ddot"],
            tau_zeta=aux["tau_zeta"],
            tau=body_input(p, y.zeta, aux["tau_zeta"], lapack=lapack),
            d=aux["d"],
            d_hat=aux["d_hat"],
            s=aux["s"],
            z2=aux["z2"],
            delta_hat=aux["delta_hat"],
            chi_hat=y.controller.chi_hat,
            sigma_min=sigma_min(p, y.zeta_r, lapack=lapack),
            clik_error=aux["clik_error"],
        )
        return carry, rec

    body = jax.checkpoint(record_interval) if cfg.checkpoint else record_interval
    carry0 = (y0, jnp.asarray(0, jnp.int32), jnp.asarray(True), jnp.asarray(-1, jnp.int32), jnp.asarray(-1, jnp.int32))
    carry, rec = jax.lax.scan(body, carry0, None, length=cfg.n_records)
    _, _, alive, fail_step, fail_idx = carry
    # A failure after the last sample is not part of the rollout.
    last = (cfg.n_records - 1) * k_steps
    diverged = (~alive) & (fail_step <= last)
    fail_time = jnp.where(diverged, fail_step.astype(dtype) * h, -1.0)
    return RolloutResult(rec, diverged, fail_time, jnp.where(diverged, fail_idx, -1))


_JITTED = {}


def make_rollout(cfg: SimConfig, *, batch: bool = False):
    """A jit-compiled rollout ``f(scenario, gains, clik) -> RolloutResult`` for `cfg`.

    With ``batch=True`` the function is vmapped over a leading axis of all three arguments
    (use ``jax.vmap`` yourself with ``in_axes`` to batch only some of them).
    """
    validate_config(cfg)
    key = (cfg, batch)
    if key not in _JITTED:
        method = _method(cfg)
        fn = lambda sc, g, c: _rollout(cfg, sc, g, c, method)
        _JITTED[key] = jax.jit(jax.vmap(fn) if batch else fn)
    return _JITTED[key]


def rollout(cfg: SimConfig, scenario: Scenario, gains: Gains, clik: ClikGains) -> RolloutResult:
    """Simulate the closed loop of Section 4 for one scenario (validated, then jit-compiled).

    **Arguments:**
    - `cfg`: `SimConfig` (static: case, duration, step, modes).
    - `scenario`: `Scenario`; `gains`: `Gains` (Table 4); `clik`: `ClikGains`.

    **Returns:** `RolloutResult`. Call ``make_rollout(cfg)`` for the compiled function
    itself (for ``vmap``/``grad``); this wrapper validates its inputs first.
    """
    validate_config(cfg)
    validate_scenario(scenario, cfg)
    validate_gains(gains, scenario.params.n_dof)
    return make_rollout(cfg)(scenario, gains, clik)
