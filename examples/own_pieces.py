"""A loop of your own pieces: a PD law with a linear extended state observer, a first-order
actuator lag and the explicit midpoint method, through `uv.simulate`, vmapped and differentiated.

    python examples/own_pieces.py [--duration 1.0] [--dt 0.01]
"""

import argparse
from typing import NamedTuple

import jax
import jax.numpy as jnp

import uvms_jax as uv


class Gains(NamedTuple):
    kp: jax.Array  # 1/s^2
    kd: jax.Array  # 1/s
    l1: jax.Array  # observer gains on z1 (1/s, 1/s^2): poles at the roots of s^2 + l1 s + l2
    l2: jax.Array


def law(g, x, inp):  # x = (z1_hat, d_hat), the observer of z1_dot = F + u + d - zeta_r_ddot
    u, err = inp.zeta_r_ddot - inp.F - g.kd * inp.z1 - g.kp * inp.e1 - x[1], inp.z1 - x[0]
    return u, (inp.F + u - inp.zeta_r_ddot + x[1] + g.l1 * err, g.l2 * err), {"d_hat": x[1]}


def lag(tau_s, a, request, model):  # the plant receives tau_zeta through a lag of tau_s seconds
    return a, (request.tau_zeta - a) / tau_s, ()


def midpoint(f, t, y, h, has_aux=False):  # has_aux: f returns (dy, aux); aux of the first stage
    step = lambda y, d, s: jax.tree_util.tree_map(lambda y, d: y + s * d, y, d)
    k1, aux = f(t, y) if has_aux else (f(t, y), None)
    k2 = f(t + h / 2, step(y, k1, h / 2))
    return (step(y, k2[0], h), aux) if has_aux else step(y, k2, h)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.0, help="horizon, s")
    ap.add_argument("--dt", type=float, default=0.01, help="step, s")
    args = ap.parse_args(argv)
    uv.enable_precision("float64")
    ctl = uv.Controller(lambda g, n, dtype=None: (jnp.zeros(n, dtype), jnp.zeros(n, dtype)), law)
    act = uv.Actuator(lambda tau_s, model, dtype: jnp.zeros(model.n_dof, dtype), lag)
    loop = uv.Loop(ctl, act, uv.Integrator("midpoint", midpoint, has_aux=True), duration=args.duration, dt=args.dt)
    sc, clik, one = uv.start_on_trajectory(uv.paper_scenario()), uv.paper_clik_gains(), jnp.ones(10)

    def loss(kp):  # mean squared end-effector error
        g = Gains(kp * one, 8.0 * one, 40.0 * one, 400.0 * one)
        return jnp.mean(uv.simulate(loop, uv.LoopParams(sc, g, clik, jnp.asarray(0.02))).record.e_E ** 2)

    values, grads = jax.vmap(jax.value_and_grad(loss))(jnp.array([9.0, 16.0, 25.0]))  # one program
    print(f"loss at kp = 9, 16, 25: {values}; d loss / d kp: {grads}")
    return {"loop": loop, "loss": loss, "values": values, "grads": grads, "scenario": sc}


if __name__ == "__main__":
    main()
