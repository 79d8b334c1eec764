"""The closed loop under diffrax: the package's vector field on its own state, solved by
`diffrax.diffeqsolve` with the classical RK4 tableau, against the built-in RK4.

`uv.vector_field(loop.config(), scenario, gains, clik, loop=loop)` is the loop's f(t, y)
on the state of `uv.init(loop, params)` (a `SimState`); the built-in side steps the same
loop with `uv.step(loop, params, state)`. Two things adapt the field to diffrax:

- the paper's loop has no actuator state (``SimState.actuator == ()``), and diffrax rejects
  an empty tuple as a state leaf ("Only arrays can be treated as buffers"): the adapter hands
  diffrax ``None`` there and gives the loop back its ``()``;
- diffrax has no classical RK4 solver; a four-line `diffrax.AbstractERK` with its Butcher
  tableau is one, so both sides take the same steps and agree to rounding.

    pip install -e ".[diffrax]"
    python examples/diffrax_adapter.py [--duration 1.0] [--dt 0.0025] [--case 4]
"""

import argparse
from typing import ClassVar

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

import uvms_jax as uv


class ClassicalRK4(diffrax.AbstractERK):
    """The classical fourth-order Runge-Kutta method (the tableau of `uv.RK4`)."""

    tableau: ClassVar[diffrax.ButcherTableau] = diffrax.ButcherTableau(
        c=np.array([0.5, 0.5, 1.0]),
        b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
        b_error=np.zeros(4),
        a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
    )
    interpolation_cls: ClassVar = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms):
        return 4


def to_diffrax(y: uv.SimState) -> uv.SimState:
    """The loop's state with its empty actuator state as None (a leaf diffrax accepts)."""
    return y._replace(actuator=None) if y.actuator == () else y


def from_diffrax(y: uv.SimState) -> uv.SimState:
    """The inverse of `to_diffrax`."""
    return y._replace(actuator=()) if y.actuator is None else y


def ode_term(f) -> diffrax.ODETerm:
    """``f(t, y)`` of `uv.vector_field` as a diffrax term on the adapted state."""
    return diffrax.ODETerm(lambda t, y, args: to_diffrax(f(t, from_diffrax(y))))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.0, help="horizon, s")
    ap.add_argument("--dt", type=float, default=0.0025, help="step, s")
    ap.add_argument("--case", type=int, default=4, choices=(1, 2, 3, 4))
    args = ap.parse_args(argv)
    uv.enable_precision("float64")
    loop = uv.paper_loop(args.case, duration=args.duration, dt=args.dt)
    params = uv.LoopParams(uv.paper_scenario(), uv.paper_gains(), uv.paper_clik_gains())
    f = uv.vector_field(loop.config(), *params[:3], loop=loop)
    state0 = uv.init(loop, params)  # LoopState(i=0, x=the SimState at t = 0)
    y0 = state0.x
    n = round(args.duration / args.dt)

    @jax.jit
    def with_diffrax(y0):
        sol = diffrax.diffeqsolve(
            ode_term(f),
            ClassicalRK4(),
            t0=0.0,
            t1=n * args.dt,
            dt0=args.dt,
            y0=to_diffrax(y0),
            saveat=diffrax.SaveAt(t1=True),
            stepsize_controller=diffrax.ConstantStepSize(),
            max_steps=n,
        )
        return from_diffrax(jax.tree_util.tree_map(lambda x: x[-1], sol.ys))

    @jax.jit
    def with_builtin(state):  # the package's RK4, one `uv.step` per step
        return jax.lax.scan(lambda s, _: (uv.step(loop, params, s), None), state, None, length=n)[0].x

    a, b = with_diffrax(y0), with_builtin(state0)
    diff = max(float(jnp.max(jnp.abs(x - z))) for x, z in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))
    scale = max(float(jnp.max(jnp.abs(z))) for z in jax.tree_util.tree_leaves(b))
    print(f"{n} steps of {args.dt} s, case {args.case}: largest difference diffrax - built-in RK4 = {diff:.3e} (state scale {scale:.3g})")
    print("end-effector joints q1..q6 at t1:", np.asarray(a.zeta[4:]))
    return {"y0": y0, "diffrax": a, "builtin": b, "max_abs_diff": diff, "scale": scale, "steps": n}


if __name__ == "__main__":
    main()
