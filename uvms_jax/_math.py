"""Gradient-safe elementwise functions of the control law (Section 2.4, Eq. 27).

The paper's controllers and observer are built from ``sig(x)^a = |x|^a sign(x)``, ``sign``,
the saturation of Eq. (27) and the 1-norm. Written naively their gradients are infinite or
NaN at ``x = 0`` (``|x|^(a-1)`` with ``a < 1``) or zero almost everywhere (``sign``). Here
every function

- has a *paper* form that is exactly the printed function, with a gradient that is finite at
  every input (``jax.custom_jvp`` plus the "double where" trick, commented where it is done);
- has a *smooth* form (``smooth=True``): a C-infinity surrogate for gradient-based tuning,
  controlled by a documented width (`SMOOTH_DELTA`, `SIGN_WIDTH`) that can be overridden.

All functions are pure ``jax.numpy`` and work under ``jit``, ``vmap`` and ``grad``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = [
    "SMOOTH_DELTA",
    "SIGN_WIDTH",
    "SAT_MODES",
    "sig",
    "sign",
    "sat",
    "norm1",
    "safe_sqrt",
]

#: Default width `delta` of the smooth ``sig`` and ``norm1`` surrogates: below ``|x| ~ delta``
#: the surrogate of ``sig(x)^a`` is linear with slope ``delta^(a-1)``; above it the relative
#: difference from ``|x|^a sign(x)`` is about ``(1 - a) delta^2 / (2 x^2)``.
SMOOTH_DELTA = 1e-3

#: Default width of the smooth sign, ``tanh(x / width)``.
SIGN_WIDTH = 1e-2

#: Modes of `sat`: "paper" is Eq. (27) as printed (discontinuous at ``|z| = eps``);
#: "continuous" is ``tanh(z / eps)`` everywhere (NOTES.md).
SAT_MODES = ("paper", "continuous")


def _float_args(*xs):
    dtype = jnp.result_type(*xs, 1.0)
    return tuple(jnp.asarray(x, dtype) for x in xs)


@jax.custom_jvp
def _sig(x, a):
    return jnp.abs(x) ** a * jnp.sign(x)


@_sig.defjvp
def _sig_jvp(primals, tangents):
    x, a = primals
    x_dot, a_dot = tangents
    out = _sig(x, a)
    ax = jnp.abs(x)
    nonzero = x != 0
    # Double where: the inner where keeps log and the negative power away from x = 0, so that
    # neither the value nor its own derivative (grad of grad) is inf/NaN there.
    tiny = jnp.sqrt(jnp.finfo(ax.dtype).tiny)
    ax_safe = jnp.where(nonzero, jnp.maximum(ax, tiny), 1.0)
    # d/dx sig(x)^a = a |x|^(a-1): infinite at x = 0 for a < 1. Defined there as 1 for a == 1
    # (the true slope) and 0 otherwise (the true slope for a > 1; a finite convention, like
    # the zero slope of sign, for a < 1). Below sqrt(finfo.tiny) the slope is evaluated at
    # sqrt(finfo.tiny) so that it stays finite for every a in (0, 1).
    d_x = jnp.where(nonzero, a * ax_safe ** (a - 1.0), jnp.where(a == 1.0, 1.0, 0.0))
    # d/da sig(x)^a = |x|^a log|x| sign(x) -> 0 as x -> 0 for a > 0.
    d_a = jnp.where(nonzero, ax_safe**a * jnp.log(ax_safe) * jnp.sign(x), 0.0)
    return out, d_x * x_dot + d_a * a_dot


def sig(x, a, smooth: bool = False, delta: float = SMOOTH_DELTA):
    """The paper's ``sig(x)^a = |x|^a sign(x)``, elementwise (Section 2.4).

    The paper form has a finite gradient everywhere: at ``x = 0`` its slope in ``x`` is
    defined as 1 when ``a == 1`` and 0 otherwise (the exact slope, ``+inf``, for ``a < 1``
    is replaced by the zero convention of ``sign``); its slope in ``a`` is 0 there.
    The smooth form is ``x (x^2 + delta^2)^((a - 1) / 2)`` (computed with ``hypot``), which
    is C-infinity, odd, equals ``sig(x)^a`` for ``|x| >> delta`` and is linear with slope
    ``delta^(a-1)`` for ``|x| << delta``.

    **Arguments:**
    - `x`: array.
    - `a`: exponent, an array broadcasting with `x` (per-coordinate exponents), ``a > 0``.
    - `smooth`: use the smooth surrogate (for gradient-based tuning).
    - `delta`: width of the smooth surrogate (default `SMOOTH_DELTA`); ignored if not smooth.

    **Returns:** array of the broadcast shape of `x` and `a`.
    """
    x, a = _float_args(x, a)
    if smooth:
        return x * jnp.hypot(x, jnp.asarray(delta, x.dtype)) ** (a - 1.0)
    return _sig(x, a)


def sign(x, smooth: bool = False, width: float = SIGN_WIDTH):
    """The signum function of the robust terms (Eqs. 30, 43, 47), elementwise.

    The paper form is ``jnp.sign`` (value 0 at 0, gradient 0 everywhere: finite). The smooth
    form is ``tanh(x / width)``.

    **Arguments:**
    - `x`: array.
    - `smooth`: use ``tanh(x / width)``.
    - `width`: width of the smooth sign (default `SIGN_WIDTH`); ignored if not smooth.

    **Returns:** array like `x`.
    """
    (x,) = _float_args(x)
    if smooth:
        return jnp.tanh(x / jnp.asarray(width, x.dtype))
    return jnp.sign(x)


def sat(z, eps, mode: str = "paper"):
    """Saturation function of the ESO, Eq. (27) (and Eq. 46, read with its missing `eps`).

    ``mode="paper"``: ``tanh(z / eps)`` for ``|z| <= eps`` and ``sign(z)`` for ``|z| > eps``,
    as printed; it jumps from ``tanh(1) = 0.76`` to 1 at ``|z| = eps``.
    ``mode="continuous"``: ``tanh(z / eps)`` everywhere (NOTES.md; for gradient work).
    Both have finite gradients in `z` and `eps` everywhere (``eps > 0``): the ``where`` picks
    between two branches whose derivatives are both finite.

    **Arguments:**
    - `z`: array (the observer error).
    - `eps`: boundary-layer width ``eps_1 > 0``, broadcasting with `z`.
    - `mode`: one of `SAT_MODES`.

    **Returns:** array of the broadcast shape of `z` and `eps`.
    """
    if mode not in SAT_MODES:
        raise ValueError(f"sat mode = {mode!r}: allowed values are {SAT_MODES}")
    z, eps = _float_args(z, eps)
    t = jnp.tanh(z / eps)
    if mode == "continuous":
        return t
    return jnp.where(jnp.abs(z) <= eps, t, jnp.sign(z))


def norm1(x, smooth: bool = False, delta: float = SMOOTH_DELTA, axis: int = -1):
    """The 1-norm ``||x||_1 = sum |x_i|`` of the adaptive laws (Eqs. 31, 44, 48).

    The paper form is written ``sum(x sign(x))``: its gradient is ``sign(x)``, which is 0 (not
    ``jnp.abs``'s 1) at ``x_i = 0``, finite everywhere. The smooth form is
    ``sum(sqrt(x^2 + delta^2) - delta)``, which is 0 at 0 and C-infinity.

    **Arguments:**
    - `x`: array; the norm is taken along `axis`.
    - `smooth`: use the smooth surrogate.
    - `delta`: width of the smooth surrogate (default `SMOOTH_DELTA`).
    - `axis`: axis to reduce (default the last).

    **Returns:** array with `axis` removed.
    """
    (x,) = _float_args(x)
    if smooth:
        d = jnp.asarray(delta, x.dtype)
        return jnp.sum(jnp.hypot(x, d) - d, axis=axis)
    return jnp.sum(x * jnp.sign(x), axis=axis)


def safe_sqrt(x):
    """sqrt(x) for x >= 0 with a finite gradient at 0.

    Double where: sqrt'(0) is infinite; sqrt is evaluated at 1 where x == 0 and 0 returned
    there, so the value is exact and the gradient is 0 (not NaN) at x == 0.
    """
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)
