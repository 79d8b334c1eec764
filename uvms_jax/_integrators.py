"""Generic fixed-step integrators for pytree-valued ODEs ``dy/dt = f(t, y)``."""

from __future__ import annotations

import jax

__all__ = ["rk4_step"]


def _axpy(a, x, y):
    """``y + a x`` leafwise."""
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def rk4_step(f, t, y, h):
    """One step of the classical fourth-order Runge-Kutta method.

    **Arguments:**
    - `f`: vector field ``f(t, y) -> dy``, where ``dy`` has the pytree structure of `y`.
    - `t`: time at the start of the step.
    - `y`: state pytree at `t`.
    - `h`: step size.

    **Returns:** the state pytree at ``t + h``.
    """
    k1 = f(t, y)
    k2 = f(t + h / 2, _axpy(h / 2, k1, y))
    k3 = f(t + h / 2, _axpy(h / 2, k2, y))
    k4 = f(t + h, _axpy(h, k3, y))
    return jax.tree_util.tree_map(
        lambda yi, a, b, c, d: yi + (h / 6) * (a + 2 * b + 2 * c + d), y, k1, k2, k3, k4
    )
