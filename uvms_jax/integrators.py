"""Fixed-step integrators for pytree-valued ODEs ``dy/dt = f(t, y)``, passed as values.

An `Integrator` is a name and a pure ``step(f, t, y, h) -> y(t + h)``; the closed loop
(`uvms_jax.simulation.ClosedLoop`) takes one as a value, so another method needs no edit
of the library. A method whose first stage evaluates ``f(t, y)`` (every explicit
Runge-Kutta method) may also offer ``step(f, t, y, h, has_aux=True)``: then ``f`` returns
``(dy, aux)`` and the step returns ``(y_next, aux)`` with the diagnostics of that first
evaluation (diffrax's ``has_aux``), which spares the closed loop a separate evaluation for
its record; such an `Integrator` says so with ``has_aux=True``. `explicit_rk` builds one
from a Butcher tableau (diffrax's ``ButcherTableau`` in miniature); `RK4` (the default),
`HEUN` and `EULER` are instances.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ._evaluation import batched_like

__all__ = ["Integrator", "ButcherTableau", "explicit_rk", "rk4_step", "RK4", "HEUN", "EULER"]


class Integrator(NamedTuple):
    """A fixed-step method: `name` and ``step(f, t, y, h) -> y_next``; `has_aux`: the step
    also takes ``has_aux=True`` (module docstring)."""

    name: str
    step: Callable
    has_aux: bool = False


class ButcherTableau(NamedTuple):
    """An explicit Runge-Kutta method: ``k_i = f(t + c_i h, y + h sum_j a[i][j] k_j)``,
    ``y_next = y + h sum_i b_i k_i`` (a strictly lower triangular)."""

    a: Any
    b: Any
    c: Any


def _axpy(a, x, y):
    """``y + a x`` leafwise."""
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def explicit_rk(name: str, tableau: ButcherTableau) -> Integrator:
    """An `Integrator` from a Butcher tableau (stages unrolled; c[0] = 0, so the first
    stage is ``f(t, y)`` and the step offers ``has_aux``)."""
    a, b, c = tableau
    if c[0] != 0.0:
        raise ValueError(f"explicit_rk: c[0] = {c[0]!r}: an explicit method's first stage is at t (c[0] = 0)")

    def step(f, t, y, h, has_aux=False):
        ks, aux0 = [], None
        for i in range(len(b)):
            y_i = y
            for j, aij in enumerate(a[i][:i]):
                if aij:
                    y_i = _axpy(aij * h, ks[j], y_i)
            k = f(t + c[i] * h, y_i)
            k, aux = k if has_aux else (k, None)
            aux0 = aux if i == 0 else aux0
            ks.append(k)
        acc = jax.tree_util.tree_map(lambda *k: sum(bi * ki for bi, ki in zip(b, k) if bi), *ks)
        y_next = _axpy(h, acc, y)
        return (y_next, aux0) if has_aux else y_next

    return Integrator(name, step, has_aux=True)


def rk4_step(f, t, y, h, has_aux=False):
    """One step of the classical fourth-order Runge-Kutta method.

    The four stages run as a ``lax.scan`` (each stage needs only the previous one), so the
    vector field is traced once, which keeps compilation short.

    **Arguments:**
    - `f`: vector field ``f(t, y) -> dy``, where ``dy`` has the pytree structure of `y`
      (with `has_aux`: ``f(t, y) -> (dy, aux)``).
    - `t`: time at the start of the step; `y`: state pytree at `t`; `h`: step size.

    **Returns:** the state pytree at ``t + h``; with `has_aux`, ``(state, aux)`` with the
    aux of the first stage, ``f(t, y)``.
    """
    dtype = jnp.result_type(h)
    a_stage = jnp.asarray([0.0, 0.5, 0.5, 1.0], dtype)
    b_stage = jnp.asarray([1.0, 2.0, 2.0, 1.0], dtype) / 6.0

    def stage(carry, ab):
        k_prev, acc = carry
        a, b = ab
        y_i = jax.tree_util.tree_map(lambda yi, ki: yi + (a * h) * ki, y, k_prev)
        k = f(t + a * h, y_i)
        k, aux = k if has_aux else (k, None)
        acc = jax.tree_util.tree_map(lambda s, ki: s + b * ki, acc, k)
        return (k, acc), aux

    zeros = batched_like(jax.tree_util.tree_map(jnp.zeros_like, y), y)  # one batching round under vmap
    (_, acc), auxs = jax.lax.scan(stage, (zeros, zeros), (a_stage, b_stage))
    y_next = jax.tree_util.tree_map(lambda yi, s: yi + h * s, y, acc)
    return (y_next, jax.tree_util.tree_map(lambda x: x[0], auxs)) if has_aux else y_next


#: The classical fourth-order Runge-Kutta method (the default of the closed loop).
RK4 = Integrator("rk4", rk4_step, has_aux=True)
#: Heun's second-order method (explicit trapezoid).
HEUN = explicit_rk("heun", ButcherTableau(a=((), (1.0,)), b=(0.5, 0.5), c=(0.0, 1.0)))
#: The explicit Euler method (first order).
EULER = explicit_rk("euler", ButcherTableau(a=((),), b=(1.0,), c=(0.0,)))
