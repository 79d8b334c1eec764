"""Fixed-time extended state observer, Eqs. (25)-(28) (and Eqs. 45-46 for cases 1-3).

An optax-like pure pair: `eso_init` builds the state, `eso_dynamics` returns its time
derivative; the caller integrates it with its ODE solver. The gains are an argument (not
closed over), so ``grad`` and ``vmap`` reach them.

The observed variable `z` is ``z2`` of Eq. (20) for the proposed controller (Eq. 26) and
``z1 = zeta_dot - zeta_r_dot`` for cases 1-3 (Eq. 45). Its model is
``z_dot = nominal_rate + d`` with the lumped disturbance ``d`` as extended state (Eq. 25).
Eq. (26) writes the left-hand side as the derivative of the error ``z_tilde``; it is the
derivative of the observer state ``z_hat`` (NOTES.md: only then does Eq. 28 follow), so the
states integrated here are ``z_hat`` and ``d_hat``, with ``z_tilde = z - z_hat``.

What the equations give inside the boundary layer of Eq. (27) (``|z_tilde| < eps1``, where
``sat ~ z_tilde / eps1`` and the z_tilde dynamics are quasi-static,
``rho1 sig(z_tilde)^(1/2) ~ d_tilde``), checked in ``tests/test_observer.py``:

- constant d: ``d_tilde_dot = -k d_tilde |d_tilde|`` with ``k = rho3 / (eps1 rho1^2)``
  (12 /s for Table 4), so ``|d_tilde| ~ 1 / (k t)``: algebraic, not fixed-time, decay;
- ``d = A sin(w t)``: a floor with peak ``rho1 sqrt(z*) + rho2 z*^gamma1``,
  ``z* = eps1 artanh(A w / rho3)`` (about ``rho1 sqrt(eps1 A w / rho3)``; NOTES.md);
- the ``sig(.)^(1/2)`` term is stiff near ``z_tilde = 0`` (linearised rate
  ``rho1^2 / (2 |d_tilde|)``): an explicit fixed step h resolves the observer only while
  ``|d_tilde| > rho1^2 h / 5.6`` (RK4), about 4.5e-3 for h = 1e-3 s; below that it chatters
  at the step scale.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax.numpy as jnp

from .._math import SAT_MODES, SMOOTH_DELTA, sat, sig

__all__ = ["ESOState", "Observer", "eso_init", "eso_dynamics", "fixed_time_eso"]


class ESOState(NamedTuple):
    """State of the ESO (each of shape (n,)).

    **Fields:**
    - `z_hat`: estimate of the observed variable (z2 in Eq. 26, z1 in Eq. 45).
    - `d_hat`: estimate of the lumped disturbance d of Eq. (19).
    """

    z_hat: Any
    d_hat: Any


def eso_init(n: int, dtype=None, z_hat0=None) -> ESOState:
    """Initial ESO state: zeros, as in Section 4 ("all of the initial values ... zeros").

    **Arguments:**
    - `n`: number of observed coordinates.
    - `dtype`: floating dtype (default: JAX's default float).
    - `z_hat0`: optional initial ``z_hat`` (e.g. the measured z at t = 0), shape (n,).

    **Returns:** an `ESOState`.
    """
    zeros = jnp.zeros((n,), dtype=dtype)
    z_hat = zeros if z_hat0 is None else jnp.broadcast_to(jnp.asarray(z_hat0, dtype=zeros.dtype), (n,))
    return ESOState(z_hat=z_hat, d_hat=zeros)


def eso_dynamics(
    gains,
    state: ESOState,
    z,
    nominal_rate,
    *,
    sat_mode: str = "paper",
    smooth: bool = False,
    delta: float = SMOOTH_DELTA,
) -> ESOState:
    """Time derivative of the ESO state, Eqs. (26)-(27) (Eqs. 45-46 with ``z = z1``).

    ``z_tilde = z - z_hat``;
    ``z_hat_dot = nominal_rate + rho1 sig(z_tilde)^(1/2) + rho2 sig(z_tilde)^gamma1 + d_hat``;
    ``d_hat_dot = rho3 sat(z_tilde, eps1)``.

    **Arguments:**
    - `gains`: a `uvms_jax.control.Gains` (uses rho1, rho2, rho3, gamma1, eps1).
    - `state`: the current `ESOState`.
    - `z`: the measured observed variable, shape (n,).
    - `nominal_rate`: the known part of ``z_dot``: ``F - zeta_r_ddot + z0_dot + u`` for
      ``z = z2`` (Eq. 25), ``F - zeta_r_ddot + u`` for ``z = z1`` (Eq. 45), where
      ``u = M_hat^-1 tau_zeta``; shape (n,).
    - `sat_mode`: "paper" (Eq. 27 as printed) or "continuous" (``tanh(z/eps)``).
    - `smooth`: smooth ``sig`` surrogates, and the continuous ``sat`` whatever `sat_mode`.
    - `delta`: width of the smooth ``sig``.

    **Returns:** the `ESOState` time derivative ``(z_hat_dot, d_hat_dot)``.
    """
    mode = "continuous" if smooth else sat_mode
    z_tilde = z - state.z_hat
    z_hat_dot = (
        nominal_rate + gains.rho1 * sig(z_tilde, 0.5, smooth, delta) + gains.rho2 * sig(z_tilde, gains.gamma1, smooth, delta) + state.d_hat
    )
    d_hat_dot = gains.rho3 * sat(z_tilde, gains.eps1, mode)
    return ESOState(z_hat=z_hat_dot, d_hat=d_hat_dot)


class Observer(NamedTuple):
    """An observer as a pure pair (optax-like; gains passed, not closed over).

    **Fields:**
    - `init(gains, n, dtype=None) -> state`: the initial state (zeros, Section 4); the
      argument order of every piece's ``init`` (`uvms_jax.control.Controller.init`).
    - `dynamics(gains, state, z, nominal_rate) -> state_dot`: the state's time derivative
      for the measured observed variable `z` and the known part of its rate.
    - `gains`: the names of the gain fields it reads (a controller that composes it
      declares them with its own, `uvms_jax.control.Controller.gains`).
    """

    init: Any
    dynamics: Any
    gains: tuple = ()


@functools.cache
def fixed_time_eso(*, sat_mode: str = "paper", smooth: bool = False, delta: float = SMOOTH_DELTA) -> Observer:
    """The fixed-time ESO of Eqs. (26)-(27) as an `Observer` (`eso_init`, `eso_dynamics`
    with these options). The same options give the same object, so a closed loop built
    from it compiles once."""
    if sat_mode not in SAT_MODES:
        raise ValueError(f"sat_mode = {sat_mode!r}: allowed values are {SAT_MODES}")

    def dynamics(gains, state, z, nominal_rate):
        return eso_dynamics(gains, state, z, nominal_rate, sat_mode=sat_mode, smooth=smooth, delta=delta)

    def init(gains, n, dtype=None):
        return eso_init(n, dtype)

    return Observer(init=init, dynamics=dynamics, gains=("eps1", "rho1", "rho2", "rho3", "gamma1"))
