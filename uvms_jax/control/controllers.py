"""The four controllers of Section 4, side by side, each a pure ``(init, dynamics)`` pair.

- case 1, PID-ESO with conventional robust term: Eqs. (43)-(46).
- case 2, PID-type SMC-ESO with conventional robust term: Eqs. (47)-(48), ESO of (45)-(46).
- case 3, PID-type SMC-ESO with fractional PI robust term: Eqs. (49)-(51), (48), ESO (45)-(46).
- case 4, the proposed adaptive NFTSMC-ESO of Theorem 2: Eqs. (20)-(21), (26)-(27), (29),
  (31), (36)-(37).

Every case commands an acceleration-level input `u`; the generalised force is
``tau_zeta = M_hat_zeta u`` (the caller multiplies by the controller's model mass matrix), so
``M_hat^-1 tau_zeta = u`` in the ESO's nominal rate. All cases share one `ControllerState`
(fields a case does not use have zero time derivative), so one rollout serves all cases and
``lax.switch``/``vmap`` across cases is possible. The state is integrated by the caller's
ODE solver together with the plant; all of it starts at zero (Section 4).

``smooth=True`` replaces ``sign``, ``sig`` and the 1-norm by the smooth surrogates of
`uvms_jax._math` and forces the continuous ``sat``: a C-infinity closed loop for gradient-based
tuning. The default (``smooth=False``) is the paper's law, with finite gradients everywhere.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp

from .._math import SAT_MODES, SIGN_WIDTH, SMOOTH_DELTA, norm1, sig, sign
from ..observer.eso import ESOState, Observer, fixed_time_eso
from . import surfaces
from .gains import GAIN_DOMAINS, PER_COORDINATE_FIELDS, SCALAR_FIELDS, Domain

#: Every field of `Gains`, in the order of its definition (per coordinate, then scalar).
GAIN_FIELDS = PER_COORDINATE_FIELDS + SCALAR_FIELDS

__all__ = [
    "COMMANDS",
    "CASES",
    "CASE_NAMES",
    "ControlInputs",
    "ControllerState",
    "ControllerAux",
    "Controller",
    "make_controller",
]

#: The controller cases of Section 4.
CASES = (1, 2, 3, 4)
#: Short names of the cases.
CASE_NAMES = {
    1: "PID-ESO",
    2: "PID-SMC-ESO",
    3: "PID-SMC-ESO-FPI",
    4: "ANFTSMC-ESO",
}


class ControlInputs(NamedTuple):
    """What a controller measures at time t (each shape (n,) but `t`).

    **Fields:**
    - `e1`: position error ``zeta - zeta_r`` (Section 3).
    - `z1`: velocity error ``zeta_dot - zeta_r_dot``.
    - `zeta_r_ddot`: reference acceleration (the CLIKA's, Remark 1).
    - `F`: nominal model term of Eq. (19), ``-M_hat^-1 (C_hat + D_hat) zeta_dot - M_hat^-1
      G_hat``, evaluated with the controller's model at the measured state.
    - `t`: time, s.
    - `zeta`, `zeta_dot`: the measured generalised coordinates and velocities.
    - `zeta_r`, `zeta_r_dot`: the CLIKA's reference and its rate (Eqs. 9-11).
    """

    e1: Any
    z1: Any
    zeta_r_ddot: Any
    F: Any
    t: Any = None
    zeta: Any = None
    zeta_dot: Any = None
    zeta_r: Any = None
    zeta_r_dot: Any = None


class ControllerState(NamedTuple):
    """Everything a controller integrates; one structure for all four cases.

    **Fields:**
    - `int_sig_e1`: ``int sig(e1)^alpha1 dt`` (Eq. 24), shape (n,).
    - `int_sig_z1`: ``int sig(z1)^alpha2 dt`` (Eq. 24), shape (n,).
    - `int_sig_z2_a3`: ``int sig(z2)^alpha3 dt`` (Eq. 21), shape (n,).
    - `int_sig_z2_b1`: ``int sig(z2)^beta1 dt`` (Eq. 21), shape (n,).
    - `eso`: the `ESOState` (on z2 for case 4, Eq. 26; on z1 for cases 1-3, Eq. 45).
    - `delta_hat`: adaptive robust gain, Eqs. (31), (44), (48), shape ().
    - `chi_hat`: adaptive fractional PI weights, Eqs. (37), (51), shape (2n, n).
    - `int_sig_phi`: ``int sig(.)^alpha4 dt``, the second half of phi (Eqs. 35-36, 50):
      of s for case 4, of z2 for case 3; shape (n,).
    """

    int_sig_e1: Any
    int_sig_z1: Any
    int_sig_z2_a3: Any
    int_sig_z2_b1: Any
    eso: ESOState
    delta_hat: Any
    chi_hat: Any
    int_sig_phi: Any


class ControllerAux(NamedTuple):
    """Diagnostics returned by ``Controller.dynamics`` (shapes (n,) unless noted).

    **Fields:**
    - `s`: the sliding variable of the case: z1 for case 1 (no surface; its robust term and
      adaptive law act on z1), z2 for cases 2-3, s of Eq. (21) for case 4.
    - `z2`: z2 of Eq. (20) (equal to z1 for case 1, whose z0 integrals are not integrated).
    - `d_hat`: the ESO's disturbance estimate.
    - `z_tilde`: the ESO's output error ``z - z_hat``.
    - `delta_hat`: the adaptive gain, shape ().
    - `u_r`: the robust term (``delta_hat sign(.)`` for cases 1-2, ``chi_hat^T phi`` for 3-4).
    """

    s: Any
    z2: Any
    d_hat: Any
    z_tilde: Any
    delta_hat: Any
    u_r: Any


#: What a controller's command is: "acceleration", an acceleration-level u that the loop
#: turns into tau_zeta = M_hat u (the paper's computed-torque form, Eq. 19); "force", the
#: generalised input tau_zeta itself.
COMMANDS = ("acceleration", "force")


class Controller(NamedTuple):
    """A controller as a pure pair of functions (optax-like; gains passed, not closed over),
    with the facts the tools read from it.

    Any pair of this shape runs in the closed loop (`uvms_jax.simulation.simulate`); the
    four cases of Section 4 are instances (`make_controller`).

    **Fields:**
    - `init(gains, n, dtype=None) -> state`: the initial state (any pytree; the paper's
      cases return the all-zero `ControllerState`).
    - `dynamics(gains, state, inputs) -> (command, state_dot, aux)`: the command (see
      `command`), the state's time derivative and any pytree of diagnostics (recorded as
      ``Record.aux``).
    - `command`: "acceleration" (default: the loop applies ``tau_zeta = M_hat_zeta u``, so
      ``u = zeta_r_ddot - F - K z1`` is a computed-torque law) or "force" (the command is
      tau_zeta itself, e.g. a joint-torque PID); `COMMANDS`.
    - `gains`: the names of the gain fields the law and its observer read (empty when not
      declared): `uvms-tune` tunes only these.
    - `domains`: ``((name, Domain), ...)``, the interval each declared gain lives in
      (`uvms_jax.control.Domain`); the tuner's unconstrained maps and the checks read it
      (`domain`). A tuple of pairs, so that the controller stays hashable (a `Loop` is a
      static argument).
    """

    init: Callable[..., Any]
    dynamics: Callable[..., tuple]
    command: str = "acceleration"
    gains: tuple = ()
    domains: tuple = ()

    def domain(self, name: str) -> Domain:
        """The declared `Domain` of the gain `name`.

        **Raises:** ``ValueError`` naming the gains that declare one."""
        for key, dom in self.domains:
            if key == name:
                return dom
        raise ValueError(f"gain {name!r}: the controller declares no domain for it; it declares {[k for k, _ in self.domains]}")


def _init(gains, n: int, dtype, observer) -> ControllerState:
    """All-zero controller state (Section 4: observer and adaptive states start at zero).

    **Arguments:**
    - `gains`: a `Gains` (its dtype is used when `dtype` is None).
    - `n`: number of generalised coordinates.
    - `dtype`: floating dtype.
    - `observer`: the `Observer` whose initial state is `eso`.

    **Returns:** a `ControllerState`.
    """
    if dtype is None:
        dtype = jnp.result_type(gains.c1, 1.0)
    zeros = jnp.zeros((n,), dtype)
    return ControllerState(
        int_sig_e1=zeros,
        int_sig_z1=zeros,
        int_sig_z2_a3=zeros,
        int_sig_z2_b1=zeros,
        eso=observer.init(gains, n, dtype),
        delta_hat=jnp.zeros((), dtype),
        chi_hat=jnp.zeros((2 * n, n), dtype),
        int_sig_phi=zeros,
    )


class _Law(NamedTuple):
    """The options every law of Section 4 shares: the smooth surrogates and the observer."""

    smooth: bool
    delta: float
    width: float
    observer: Observer

    def sig(self, x, a):
        return sig(x, a, self.smooth, self.delta)

    def sign(self, x):
        return sign(x, self.smooth, self.width)

    def norm1(self, x):
        return norm1(x, self.smooth, self.delta)

    def surface_z2(self, gains, state, inputs):
        """z2 of Eq. (20) with z0 of Eq. (24), its rate z0_dot and the two sig terms (the
        derivatives of the z0 integrals)."""
        sig_e1 = self.sig(inputs.e1, gains.alpha1)
        sig_z1 = self.sig(inputs.z1, gains.alpha2)
        z0 = surfaces.z0(gains.c1, gains.c2, state.int_sig_e1, state.int_sig_z1)
        z0_dot = gains.c1 * sig_e1 + gains.c2 * sig_z1  # surfaces.z0_dot, sig values reused
        return surfaces.z2(inputs.z1, z0), z0_dot, sig_e1, sig_z1

    def finish(self, gains, state, *, u, z_obs, nominal, s_var, z2, u_r, d_int_e1, d_int_z1, d_int3, d_int4, d_phi, d_chi):
        """The observer's rate, the adaptive rate of delta_hat (Eqs. 31, 44, 48) and the
        state derivative and diagnostics every law returns."""
        eso_dot = self.observer.dynamics(gains, state.eso, z_obs, nominal)
        state_dot = ControllerState(
            int_sig_e1=d_int_e1,
            int_sig_z1=d_int_z1,
            int_sig_z2_a3=d_int3,
            int_sig_z2_b1=d_int4,
            eso=eso_dot,
            delta_hat=gains.rho4 * self.norm1(s_var),
            chi_hat=d_chi,
            int_sig_phi=d_phi,
        )
        aux = ControllerAux(s=s_var, z2=z2, d_hat=state.eso.d_hat, z_tilde=z_obs - state.eso.z_hat, delta_hat=state.delta_hat, u_r=u_r)
        return u, state_dot, aux


def _pid_eso(law: _Law):
    """Case 1, PID-ESO (Eqs. 43-46): no surface; the robust term and the adaptive law act on z1."""

    def dynamics(gains, state: ControllerState, inputs: ControlInputs):
        e1, z1, zeta_r_ddot, F = inputs.e1, inputs.z1, inputs.zeta_r_ddot, inputs.F
        zero = jnp.zeros_like(state.int_sig_e1)
        u_r = state.delta_hat * law.sign(z1)
        u = -F + zeta_r_ddot - gains.kd1 * z1 - gains.kp1 * e1 - state.eso.d_hat - u_r
        return law.finish(
            gains, state, u=u, z_obs=z1, nominal=F - zeta_r_ddot + u, s_var=z1, z2=z1, u_r=u_r,
            d_int_e1=zero, d_int_z1=zero, d_int3=zero, d_int4=zero, d_phi=zero, d_chi=jnp.zeros_like(state.chi_hat),
        )  # fmt: skip

    return dynamics, ("kd1", "kp1", "rho4")


def _pid_smc_eso(law: _Law):
    """Case 2, PID-type SMC-ESO (Eqs. 47-48), the ESO of Eqs. (45)-(46) on z1."""

    def dynamics(gains, state: ControllerState, inputs: ControlInputs):
        z1, zeta_r_ddot, F = inputs.z1, inputs.zeta_r_ddot, inputs.F
        zero = jnp.zeros_like(state.int_sig_e1)
        z2, z0_dot, sig_e1, sig_z1 = law.surface_z2(gains, state, inputs)
        u_r = state.delta_hat * law.sign(z2)
        u = -(F - zeta_r_ddot + z0_dot) - gains.k1 * z2 - state.eso.d_hat - u_r
        return law.finish(
            gains, state, u=u, z_obs=z1, nominal=F - zeta_r_ddot + u, s_var=z2, z2=z2, u_r=u_r,
            d_int_e1=sig_e1, d_int_z1=sig_z1, d_int3=zero, d_int4=zero, d_phi=zero, d_chi=jnp.zeros_like(state.chi_hat),
        )  # fmt: skip

    return dynamics, ("c1", "c2", "alpha2", "k1", "rho4")


def _pid_smc_fpi_eso(law: _Law):
    """Case 3, PID-type SMC-ESO with the fractional PI robust term (Eqs. 49-51, 48), the ESO
    on z1; delta_hat's rate (Eq. 48) is integrated as stated though u does not use it."""

    def dynamics(gains, state: ControllerState, inputs: ControlInputs):
        z1, zeta_r_ddot, F = inputs.z1, inputs.zeta_r_ddot, inputs.F
        zero = jnp.zeros_like(state.int_sig_e1)
        z2, z0_dot, sig_e1, sig_z1 = law.surface_z2(gains, state, inputs)
        phi = jnp.concatenate([z2, state.int_sig_phi])
        u_r = state.chi_hat.T @ phi
        u = -(F - zeta_r_ddot + z0_dot) - gains.k1 * z2 - state.eso.d_hat - u_r
        return law.finish(
            gains, state, u=u, z_obs=z1, nominal=F - zeta_r_ddot + u, s_var=z2, z2=z2, u_r=u_r,
            d_int_e1=sig_e1, d_int_z1=sig_z1, d_int3=zero, d_int4=zero,
            d_phi=law.sig(z2, gains.alpha4), d_chi=gains.rho5 * jnp.outer(phi, z2),
        )  # fmt: skip

    return dynamics, ("c1", "c2", "alpha2", "k1", "alpha4", "rho5")


def _anftsmc_eso(law: _Law):
    """Case 4, the adaptive NFTSMC-ESO of Theorem 2 (Eqs. 20-21, 26-27, 29, 31, 36-37), the
    ESO on z2 (Eq. 26)."""

    def dynamics(gains, state: ControllerState, inputs: ControlInputs):
        zeta_r_ddot, F = inputs.zeta_r_ddot, inputs.F
        z2, z0_dot, sig_e1, sig_z1 = law.surface_z2(gains, state, inputs)
        sig_z2_a3 = law.sig(z2, gains.alpha3)
        sig_z2_b1 = law.sig(z2, gains.beta1)
        s_var = surfaces.s(z2, gains.c3, gains.c4, state.int_sig_z2_a3, state.int_sig_z2_b1)
        phi = jnp.concatenate([s_var, state.int_sig_phi])
        u_r = state.chi_hat.T @ phi
        u = -(F - zeta_r_ddot + z0_dot + gains.c3 * sig_z2_a3 + gains.c4 * sig_z2_b1) - state.eso.d_hat - gains.k1 * s_var - u_r
        return law.finish(
            gains, state, u=u, z_obs=z2, nominal=F - zeta_r_ddot + z0_dot + u, s_var=s_var, z2=z2, u_r=u_r,
            d_int_e1=sig_e1, d_int_z1=sig_z1, d_int3=sig_z2_a3, d_int4=sig_z2_b1,
            d_phi=law.sig(s_var, gains.alpha4), d_chi=gains.rho5 * jnp.outer(phi, s_var),
        )  # fmt: skip

    return dynamics, ("c1", "c2", "c3", "c4", "alpha2", "alpha3", "beta1", "k1", "alpha4", "rho5")


#: The law of each case (`make_controller`).
_LAWS = {1: _pid_eso, 2: _pid_smc_eso, 3: _pid_smc_fpi_eso, 4: _anftsmc_eso}


@functools.cache
def make_controller(
    case: int,
    *,
    sat_mode: str = "paper",
    smooth: bool = False,
    delta: float = SMOOTH_DELTA,
    width: float = SIGN_WIDTH,
    observer: Observer | None = None,
) -> Controller:
    """Build the controller of one case of Section 4.

    Case 1 (Eqs. 43-46): ``u = -F + zeta_r_ddot - Kd1 z1 - Kp1 e1 - d_hat - delta_hat sign(z1)``,
    ``delta_hat_dot = rho4 ||z1||_1``, ESO on z1 with nominal rate ``F - zeta_r_ddot + u``.

    Case 2 (Eqs. 47-48): ``u = -(F - zeta_r_ddot + z0_dot) - K1 z2 - d_hat - delta_hat sign(z2)``,
    ``delta_hat_dot = rho4 ||z2||_1``, ESO on z1 as case 1.

    Case 3 (Eqs. 49-51, 48): ``u = -(F - zeta_r_ddot + z0_dot) - K1 z2 - d_hat - chi_hat^T phi``,
    ``phi = [z2; int sig(z2)^alpha4]``, ``chi_hat_dot = rho5 phi z2^T`` (2n x n),
    ``delta_hat_dot = rho4 ||z2||_1`` (stated in the paper though unused in u), ESO on z1.

    Case 4 (Theorem 2; Eqs. 20-21, 26-27, 29, 31, 36-37):
    ``u = -(F - zeta_r_ddot + z0_dot + C3 sig(z2)^alpha3 + C4 sig(z2)^beta1) - d_hat - K1 s
    - chi_hat^T phi``, ``phi = [s; int sig(s)^alpha4]``, ``chi_hat_dot = rho5 phi s^T``,
    ``delta_hat_dot = rho4 ||s||_1``, ESO on z2 with nominal rate
    ``F - zeta_r_ddot + z0_dot + u``. (Eq. 37 prints ``phi(s) . s``; it is the outer product
    ``phi s^T``, the only reading for which Eq. 40 holds.)

    Integrals: ``d/dt int_sig_e1 = sig(e1)^alpha1``, ``d/dt int_sig_z1 = sig(z1)^alpha2``
    (cases 2-4), ``d/dt int_sig_z2_a3 = sig(z2)^alpha3``, ``d/dt int_sig_z2_b1 =
    sig(z2)^beta1`` (case 4), ``d/dt int_sig_phi = sig(z2)^alpha4`` (case 3) or
    ``sig(s)^alpha4`` (case 4). Fields a case does not use have zero derivative. The four
    laws are four functions sharing the surface, the observer and the adaptive rate
    (`_Law`); they share one `ControllerState`, so ``lax.switch`` across the cases works.

    **Arguments:**
    - `case`: 1, 2, 3 or 4 (see `CASES`).
    - `sat_mode`: ESO saturation, "paper" (Eq. 27 as printed) or "continuous".
    - `smooth`: smooth surrogates for sign, sig and the 1-norm, and the continuous sat
      (whatever `sat_mode`).
    - `delta`: width of the smooth sig and 1-norm (default `SMOOTH_DELTA`).
    - `width`: width of the smooth sign (default `SIGN_WIDTH`).
    - `observer`: the disturbance observer the law composes (default: the fixed-time ESO
      of Eqs. 26-27, `uvms_jax.observer.fixed_time_eso(sat_mode, smooth, delta)`); any
      `Observer` whose state has a `d_hat` field.

    **Returns:** a `Controller` commanding accelerations, whose `gains` are the law's and
    its observer's, with their `domains` (`GAIN_DOMAINS`; the same arguments give the same object, so the closed loop built from
    it compiles once).
    """
    if isinstance(case, bool) or case not in CASES:
        raise ValueError(f"case = {case!r}: allowed values are {CASES}")
    if sat_mode not in SAT_MODES:
        raise ValueError(f"sat_mode = {sat_mode!r}: allowed values are {SAT_MODES}")
    obs = fixed_time_eso(sat_mode=sat_mode, smooth=smooth, delta=delta) if observer is None else observer
    dynamics, law_gains = _LAWS[int(case)](_Law(smooth, delta, width, obs))

    def init(gains, n: int, dtype=None) -> ControllerState:
        return _init(gains, n, dtype, obs)

    used = set(law_gains) | set(getattr(obs, "gains", ()))
    names = tuple(n for n in GAIN_FIELDS if n in used)
    return Controller(init, dynamics, "acceleration", names, tuple((n, GAIN_DOMAINS[n]) for n in names))
