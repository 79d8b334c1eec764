"""The simulated world of Section 4 as pytrees, and the static rollout configuration."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from .._params import UVMSParams, _pytree, paper_params, validate_params
from ..kinematics._clik import (
    CLIK_LAWS,
    PAPER_Q0_GUESS,
    PAPER_X_E0,
    desired_pose,
    paper_trajectory,
    solve_ik,
)
from ..kinematics._forward import ee_pose
from ..kinematics._trajectories import Trajectory, read_trajectory_table, validate_trajectory

__all__ = [
    "DisturbanceParams",
    "PAPER_DISTURBANCE",
    "paper_disturbance",
    "external_disturbance",
    "Scenario",
    "paper_scenario",
    "start_on_trajectory",
    "with_trajectory_table",
    "SimConfig",
    "CONTROL_RATE_RANGE",
    "validate_scenario",
    "validate_config",
    "check_config_budget",
]


@_pytree
class DisturbanceParams:
    """External disturbance accelerations d_zeta,k(t) = amplitude_k sin(omega_k t + phase_k).

    Section 4 lists d_zeta1..10 (m/s^2, rad/s^2); cosines have phase pi/2. They enter the
    plant as the generalised force tau_zeta,d = -M_hat_zeta d_zeta(t) (NOTES.md, Eq. 19).
    """

    amplitude: Any
    omega: Any
    phase: Any


#: Section 4's external disturbance accelerations by coordinate name: (amplitude, phase) of
#: amplitude sin(pi t / 15 + phase) (m/s^2, rad/s^2; the cosines have phase pi / 2).
PAPER_DISTURBANCE = {
    "x": (0.2, 0.0),
    "y": (0.15, math.pi / 2),
    "z": (0.2, 0.0),
    "psi": (0.15, math.pi / 2),
    "q1": (0.1, 0.0),
    "q2": (0.12, math.pi / 2),
    "q3": (0.12, 0.0),
    "q4": (0.11, math.pi / 2),
    "q5": (0.1, 0.0),
    "q6": (0.1, math.pi / 2),
}
#: Coordinates the paper holds fixed (roll and pitch, Section 4): no external disturbance.
PAPER_UNDISTURBED = ("phi", "theta")


def paper_disturbance(params: UVMSParams | None = None, dtype=None) -> DisturbanceParams:
    """d_zeta of Section 4 (sin/cos of pi t / 15), keyed by coordinate name
    (`PAPER_DISTURBANCE`), for the coordinates of `params` (default `paper_params()`).

    Roll and pitch, which the paper holds at zero, get no disturbance; a coordinate the
    paper does not name (a joint beyond q6) raises ``ValueError``: pass a
    `DisturbanceParams` of your own for such a model.
    """
    p = paper_params() if params is None else params
    f = lambda x: jnp.asarray(x, dtype=dtype if dtype is not None else jnp.result_type(float))
    unknown = [n for n in p.dof_names if n not in PAPER_DISTURBANCE and n not in PAPER_UNDISTURBED]
    if unknown:
        raise ValueError(
            f"paper_disturbance: Section 4 gives no disturbance for coordinate(s) {unknown}; "
            "pass disturbance=DisturbanceParams(amplitude, omega, phase) for this model"
        )
    amp = [PAPER_DISTURBANCE.get(n, (0.0, 0.0))[0] for n in p.dof_names]
    ph = [PAPER_DISTURBANCE.get(n, (0.0, 0.0))[1] for n in p.dof_names]
    return DisturbanceParams(amplitude=f(amp), omega=f(np.full(p.n_dof, math.pi / 15)), phase=f(ph))


def external_disturbance(dist: DisturbanceParams, t):
    """d_zeta(t), shape (N,)."""
    return dist.amplitude * jnp.sin(dist.omega * t + dist.phase)


@_pytree
class Scenario:
    """One simulated world: the plant, the task, the disturbance and the initial state.

    **Fields:**
    - `params`: `UVMSParams` of the controller's nominal model (the hats of Eq. 19) and of
      the CLIKA.
    - `plant_params`: `UVMSParams` of the true plant; its `uncertainty` scales M, C, D, G
      (Eq. 17) and it sees the current. `paper_scenario` uses the same values as `params`;
      a robustness sweep perturbs this one only (added masses, drag, ...).
    - `trajectory`: the desired end-effector trajectory, any kind of
      `uvms_jax.kinematics.Trajectory` (`TrajectoryParams`: Eq. 42; `WaypointTrajectory`,
      `SplineTrajectory`, `FunctionTrajectory`).
    - `disturbance`: `DisturbanceParams`.
    - `zeta0`, `zeta_dot0`: initial state, (N,); zeta_r(0) = `zeta_r0` (NOTES.md: zeta(0)).
    - `zeta_r0`: initial CLIKA state, (N,).
    - `noise_zeta`, `noise_zeta_dot`: standard deviations of the measurement noise the
      controller sees on zeta and zeta_dot, (N,) (zero: none). Noise is drawn per
      integration step from `noise_seed` and held over the step (with a digital
      controller, `SimConfig.control_rate`: per control sample).
    - `noise_seed`: integer seed (a leaf so scenarios can be batched).
    """

    params: UVMSParams
    plant_params: UVMSParams
    trajectory: Trajectory
    disturbance: DisturbanceParams
    zeta0: Any
    zeta_dot0: Any
    zeta_r0: Any
    noise_zeta: Any
    noise_zeta_dot: Any
    noise_seed: Any


def paper_scenario(
    params: UVMSParams | None = None, dtype=None, *, zeta0=None, x_E0=PAPER_X_E0, q_guess=None, disturbance: DisturbanceParams | None = None
) -> Scenario:
    """Section 4: Eq. (42), d_zeta by coordinate name (`paper_disturbance`), zeta(0) from
    the inverse kinematics of the initial pose (-0.09, 0.4, -1.19 m, 0, 0, 0) with the
    vehicle at the origin (NOTES.md).

    For another model: the joints are solved by inverse kinematics of `x_E0` for the given
    arm, starting from `q_guess` (default: NOTES.md's q(0) for a 6-joint arm, zeros
    otherwise); an arm that cannot reach the pose raises ``ValueError`` asking for `zeta0`
    (or another `x_E0` / `q_guess`). `zeta0` (N,) skips the inverse kinematics;
    `disturbance` replaces the paper's.
    """
    p = paper_params(dtype=dtype) if params is None else params
    dt = jnp.asarray(p.vehicle.mass).dtype if dtype is None else dtype
    n = p.n_dof
    if zeta0 is None:
        if q_guess is None:
            q_guess = PAPER_Q0_GUESS if p.n_joints == 6 else np.zeros(p.n_joints)
        if np.shape(q_guess) != (p.n_joints,):
            raise ValueError(f"paper_scenario: q_guess has shape {np.shape(q_guess)}, expected ({p.n_joints},)")
        try:
            z0 = solve_ik(p, x_E0, q_guess)
        except ValueError as e:
            raise ValueError(
                f"paper_scenario: the initial end-effector pose {tuple(np.asarray(x_E0, float).round(6).tolist())} is not reached "
                f"from q_guess {tuple(np.round(np.asarray(q_guess, float), 4).tolist())} ({e}); pass zeta0=({n},) or a reachable "
                "x_E0 / q_guess"
            ) from None
    else:
        z0 = np.asarray(zeta0, float)
        if z0.shape != (n,):
            raise ValueError(f"paper_scenario: zeta0 has shape {z0.shape}, expected ({n},)")
    z0 = jnp.asarray(z0, dt)
    zeros = jnp.zeros((n,), dt)
    return Scenario(
        params=p,
        plant_params=p,
        trajectory=paper_trajectory(dt),
        disturbance=paper_disturbance(p, dt) if disturbance is None else disturbance,
        zeta0=z0,
        zeta_dot0=zeros,
        zeta_r0=z0,
        noise_zeta=zeros,
        noise_zeta_dot=zeros,
        noise_seed=jnp.asarray(0, jnp.uint32),
    )


def start_on_trajectory(scenario: Scenario, *, plant: bool = True, iters: int = 50) -> Scenario:
    """The scenario with the CLIKA's reference starting on its trajectory: zeta_r(0) solved
    so that the end effector of zeta_r(0) is at x_E,d(0) (`desired_pose` of the scenario's
    trajectory at t = 0), for losses over a short horizon that should measure the
    controller, not the CLIKA's convergence from a distant start.

    The vehicle's x, y, z (those of its coordinates) are first translated by p_d(0) - p_E
    (a translation of the vehicle translates the end effector by the same vector, the arm
    keeps its posture); then the joints are solved by `solve_ik` (Newton on the pose error,
    the vehicle held) from those of zeta_r(0), to its tolerance (max(1e-12, 10 eps) per
    component).

    **Arguments:** `scenario`: an unbatched `Scenario`; `plant`: True (default): the plant
    starts there too (zeta(0) = zeta_r(0), the paper's convention, NOTES.md); False: only
    the reference moves, and the controller starts with the error zeta(0) - zeta_r(0).
    **Returns:** the `Scenario` with the new `zeta_r0` (and `zeta0`).
    **Raises:** ``ValueError`` when the pose is not reached (naming it).
    """
    sc = scenario
    validate_trajectory(sc.trajectory)
    p = sc.params
    zr = np.asarray(sc.zeta_r0, float)
    if zr.shape != (p.n_dof,):
        raise ValueError(f"start_on_trajectory: scenario.zeta_r0 has shape {zr.shape}, expected ({p.n_dof},) (one scenario, not a batch)")
    x0 = np.asarray(desired_pose(sc.trajectory, jnp.zeros((), sc.trajectory.dtype)), float)
    nv = p.n_vehicle
    zv = zr[:nv].copy()
    dp = x0[:3] - np.asarray(ee_pose(p, jnp.asarray(zr, sc.trajectory.dtype)), float)[:3]
    for k, name in enumerate(p.vehicle_dofs):
        if name in ("x", "y", "z"):
            zv[k] += dp[("x", "y", "z").index(name)]
    try:
        z = solve_ik(p, x0, zr[nv:], vehicle=zv, iters=iters)
    except ValueError as e:
        raise ValueError(
            f"start_on_trajectory: the trajectory's pose at t = 0 {tuple(np.round(x0, 6).tolist())} is not reached from "
            f"zeta_r0 with the vehicle moved by {tuple(np.round(dp, 6).tolist())} m ({e})"
        ) from None
    z = jnp.asarray(z, jnp.asarray(sc.zeta_r0).dtype)
    return sc.replace(zeta_r0=z, zeta0=z if plant else sc.zeta0)


def with_trajectory_table(scenario: Scenario, table: dict, where: str = "trajectory") -> Scenario:
    """`scenario` with the trajectory of a ``[trajectory]`` table (`read_trajectory_table`:
    ``kind = "paper"`` keys replace those of the scenario's Eq. 42 trajectory; "waypoints"
    and "spline" replace it) and, with ``start_on_trajectory = true``, its reference and
    plant started on it (`start_on_trajectory`). **Raises:** ``ValueError`` naming the key."""
    dtype = jnp.asarray(scenario.zeta0).dtype
    traj, start = read_trajectory_table(table, scenario.trajectory, dtype, where)
    sc = scenario.replace(trajectory=traj)
    return start_on_trajectory(sc) if start else sc


#: Allowed control rates of the digital controller, Hz (`SimConfig.control_rate`).
CONTROL_RATE_RANGE = (100.0, 1000.0)


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static settings of a closed-loop rollout (hashable: one compilation per config).

    **Fields:**
    - `case`: controller case 1-4 (Section 4).
    - `duration`: simulated time, s (50).
    - `dt`: fixed RK4 step, s; must divide `record_dt` (default 0.0025: halving it changes
      every Table 5 entry by less than 5 %, while at 0.005 s two entries move by 5.0-5.3 %;
      see the README).
    - `record_dt`: sampling period of the record, s (0.05, as the paper's N1 = 800).
    - `clik_method`: "quaternion" (Eq. 10) or "euler" (Eq. 9).
    - `sat_mode`: the ESO's sat, "paper" (Eq. 27 as printed) or "continuous" (NOTES.md).
    - `smooth`: smooth surrogates of sign, sig and the 1-norm (for differentiation).
    - `divergence_threshold`: a state component beyond this magnitude counts as diverged.
    - `checkpoint`: rematerialise each record interval in the reverse pass (bounded memory
      gradients of long rollouts).
    - `measurement_noise`: add the scenario's measurement noise to what the controller
      sees. Off (default), the controller measures the true state and the model and the
      plant share one kinematics pass (the plant must then have the model's DH table and
      base pose; `validate_scenario` checks it).
    - `dynamics_method`: how the model, the plant and the CLIKA are evaluated
      (`uvms_jax.dynamics.DYNAMICS_METHODS`): "jacobian" (arrays: the faster form for one
      member) or "recursive" (entry by entry: faster per member in large vmapped batches,
      longer to compile); "auto" (default) picks by the number of members simulated
      together (`uvms_jax.dynamics.resolve_method`). Both give the same numbers to
      rounding.
    - `control_rate`: None (default): the continuous loop of the paper. A rate in Hz, from
      `CONTROL_RATE_RANGE` (100-1000): a digital controller, evaluated once per control
      period T = 1 / control_rate on the sample taken at the period's start, its command
      held (zero-order hold), its state and the CLIKA reference advanced by forward Euler
      at T; T must be a whole number of steps `dt` (`uvms_jax.simulation.closed_loop`).
    - `sensor_delay`: the samples reach the controller this many control periods late, a
      whole number >= 0 (default 0; needs `control_rate`).
    - `record_from_stage`: True (default): the continuous loop's record takes its
      diagnostics (tau_zeta, d, the CLIKA's terms, the controller's and the actuator's aux)
      from the integrator's first stage, which is the vector field at the sample
      (`Integrator.has_aux`): one copy of the field in the compiled program (about a
      quarter less compile time). False: the field is evaluated once more per sample (the
      program of the first releases; the same values to rounding, Tables 5-7 within 3e-5
      relative). The recursive form always records from the stage, and the digital loop
      always records its held sample, so the field matters only for the continuous
      Jacobian form.
    """

    case: int = 4
    duration: float = 50.0
    dt: float = 0.0025
    record_dt: float = 0.05
    clik_method: str = "quaternion"
    sat_mode: str = "paper"
    smooth: bool = False
    divergence_threshold: float = 1e6
    checkpoint: bool = True
    measurement_noise: bool = False
    dynamics_method: str = "auto"
    control_rate: float | None = None
    sensor_delay: int = 0
    record_from_stage: bool = True

    @property
    def steps_per_period(self) -> int:
        """Integration steps per control period (digital loop; 0 for the continuous one)."""
        if self.control_rate is None:
            return 0
        return int(round(1.0 / (self.control_rate * self.dt)))

    @property
    def steps_per_record(self) -> int:
        return int(round(self.record_dt / self.dt))

    @property
    def n_records(self) -> int:
        """Samples at t = 0, record_dt, ..., duration."""
        return int(round(self.duration / self.record_dt)) + 1


def validate_config(cfg: SimConfig) -> SimConfig:
    """Raise ``ValueError`` naming the bad field and its allowed range (first the Python
    types of the fields, `uvms_jax._params.check_field_types`)."""
    from .._math import SAT_MODES
    from .._params import check_field_types

    _validate_digital(cfg)
    check_field_types(cfg, "config")
    from ..control import CASES

    if isinstance(cfg.case, bool) or cfg.case not in CASES:
        raise ValueError(f"config.case = {cfg.case!r}: allowed values are {CASES}")
    for name in ("duration", "dt", "record_dt", "divergence_threshold"):
        v = getattr(cfg, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"config.{name} = {v!r}: allowed range is (0, inf)")
    check_config_budget(cfg)
    k = cfg.record_dt / cfg.dt
    if abs(k - round(k)) > 1e-9 * k or round(k) < 1:
        raise ValueError(f"config.dt = {cfg.dt!r}: must divide config.record_dt = {cfg.record_dt!r} into a whole number of steps")
    m = cfg.duration / cfg.record_dt
    if abs(m - round(m)) > 1e-9 * max(m, 1):
        raise ValueError(f"config.duration = {cfg.duration!r}: must be a whole multiple of config.record_dt = {cfg.record_dt!r}")
    if cfg.clik_method not in CLIK_LAWS:
        raise ValueError(f"config.clik_method = {cfg.clik_method!r}: allowed values are {CLIK_LAWS}")
    if cfg.sat_mode not in SAT_MODES:
        raise ValueError(f"config.sat_mode = {cfg.sat_mode!r}: allowed values are {SAT_MODES}")
    from .._evaluation import LOOP_EVALUATIONS

    if cfg.dynamics_method not in LOOP_EVALUATIONS:
        raise ValueError(f"config.dynamics_method = {cfg.dynamics_method!r}: allowed values are {LOOP_EVALUATIONS}")
    if cfg.control_rate is not None:
        k = 1.0 / (cfg.control_rate * cfg.dt)
        if abs(k - round(k)) > 1e-9 * k or round(k) < 1:
            raise ValueError(
                f"config.control_rate = {cfg.control_rate!r} Hz: its period {1.0 / cfg.control_rate:.6g} s must be a "
                f"whole number of steps config.dt = {cfg.dt!r} s"
            )
    return cfg


def check_config_budget(cfg: SimConfig, n_dof: int | None = None, batch: int = 1, itemsize: int = 8) -> int:
    """The size rule of one run (`uvms_jax.reliability.check_budget`), before anything is allocated:
    at most ``MAX_STEPS`` RK4 steps ``duration / dt`` per rollout (a ``dt`` of ``5e-324``
    gives ``inf`` steps, refused), and the record (``duration / record_dt + 1`` samples) and
    the sensor ring buffer (``sensor_delay`` samples of the state) of `batch` members within
    the memory budget. Without `n_dof` the per-sample size is a lower bound (the pose
    signals, 4 x 6 values + 2), so only what is too large for any model is refused; with it,
    the estimate of ``uvms_jax.cli.job.record_bytes``. A sensor delay at least as long as
    the run (the controller would never see a measurement) is refused too.

    **Returns:** the planned bytes. **Raises:** ``ValueError`` naming the fields.
    """
    from ..reliability import MAX_STEPS, BudgetError, check_budget

    n_steps = cfg.duration / cfg.dt
    if not n_steps <= MAX_STEPS:
        raise BudgetError(
            f"config.duration = {cfg.duration:g} s at config.dt = {cfg.dt:g} s: {n_steps:.3g} RK4 steps, over the budget "
            f"of {MAX_STEPS:.3g} steps per rollout; allowed range is (0, {MAX_STEPS * cfg.dt:.6g}] s at this step "
            f"(or config.dt >= {cfg.duration / MAX_STEPS:.3g} s)"
        )
    n_rec = cfg.duration / cfg.record_dt + 1
    per_sample = 26 if n_dof is None else 2 * (26 + 20 * n_dof + 2 * n_dof * n_dof)
    ring = float(cfg.sensor_delay) * (2 * (n_dof or 1)) * 2
    if cfg.sensor_delay and cfg.control_rate is not None and cfg.sensor_delay / cfg.control_rate >= cfg.duration:
        raise ValueError(
            f"config.sensor_delay = {cfg.sensor_delay!r} control periods ({cfg.sensor_delay / cfg.control_rate:.6g} s at "
            f"{cfg.control_rate:g} Hz) is not shorter than config.duration = {cfg.duration!r} s: the controller would never "
            f"see a measurement; allowed range is 0 .. {max(math.ceil(cfg.duration * cfg.control_rate) - 1, 0)}"
        )
    where = "config.duration/config.dt/config.record_dt" + ("/config.sensor_delay" if cfg.sensor_delay else "")
    return check_budget(n_steps, n_rec, per_sample, batch, extra_values=ring, itemsize=itemsize, option=where)


def _validate_digital(cfg: SimConfig) -> None:
    """The digital controller's fields (`control_rate`, `sensor_delay`), named with their ranges."""
    lo, hi = CONTROL_RATE_RANGE
    r = cfg.control_rate
    if r is not None and (
        isinstance(r, (bool, np.bool_))
        or not isinstance(r, (int, float, np.integer, np.floating))
        or not (math.isfinite(r) and lo <= r <= hi)
    ):
        raise ValueError(f"config.control_rate = {r!r}: allowed range is [{lo:g}, {hi:g}] Hz, or None for the continuous loop")
    k = cfg.sensor_delay
    if isinstance(k, (bool, np.bool_)) or not isinstance(k, (int, np.integer)) or k < 0:
        raise ValueError(f"config.sensor_delay = {k!r}: allowed range is the whole numbers 0, 1, 2, ... (control periods)")
    if k and r is None:
        raise ValueError(
            f"config.sensor_delay = {k!r}: a sensor delay needs config.control_rate (allowed range "
            f"[{lo:g}, {hi:g}] Hz); the continuous loop allows only 0"
        )


def validate_scenario(sc: Scenario, cfg: SimConfig | None = None) -> Scenario:
    """Validate the parameters and the shapes of a (possibly batched) scenario.

    With `cfg` and ``cfg.measurement_noise`` off, also check that the plant shares the
    model's kinematic parameters (the rollout then computes the kinematics once)."""
    validate_params(sc.params)
    validate_params(sc.plant_params)
    n = sc.params.n_dof
    if (sc.plant_params.n_dof, sc.plant_params.vehicle_dofs) != (n, sc.params.vehicle_dofs):
        raise ValueError("scenario.plant_params: must have the same degrees of freedom as scenario.params")
    for name in ("zeta0", "zeta_dot0", "zeta_r0", "noise_zeta", "noise_zeta_dot"):
        x = getattr(sc, name)
        if isinstance(x, jnp.ndarray) or isinstance(x, np.ndarray):
            x = np.asarray(x)
            if x.shape[-1:] != (n,):
                raise ValueError(f"scenario.{name} has shape {x.shape}, expected (..., {n})")
            if not np.all(np.isfinite(x)):
                raise ValueError(f"scenario.{name}: must be finite")
    if cfg is not None and not cfg.measurement_noise:
        for name in ("alpha", "a", "d", "theta_offset", "base_position", "base_rpy", "tool_offset"):
            a, b = getattr(sc.params.arm, name), getattr(sc.plant_params.arm, name)
            if not np.array_equal(np.asarray(a), np.asarray(b)):
                raise ValueError(
                    f"scenario.plant_params.arm.{name} differs from scenario.params.arm.{name}: the plant "
                    "must share the model's kinematics unless config.measurement_noise is on"
                )
    for name in ("noise_zeta", "noise_zeta_dot"):
        if np.any(np.asarray(getattr(sc, name)) < 0):
            raise ValueError(f"scenario.{name}: allowed range is [0, inf)")
    for name in ("amplitude", "omega", "phase"):
        x = np.asarray(getattr(sc.disturbance, name))
        if x.shape[-1:] != (n,):
            raise ValueError(f"scenario.disturbance.{name}: expected shape (..., {n}), got {x.shape}")
        if not np.issubdtype(x.dtype, np.number) or not np.all(np.isfinite(x)):
            raise ValueError(f"scenario.disturbance.{name}: must be finite real numbers, got {x.tolist()}")
    return sc
