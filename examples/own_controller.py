"""Your own controller on the paper's plant, vmapped over its gains and differentiated.

A PD computed-torque law, u = zeta_r_ddot - kd z1 - kp e1 - F, written as a `Controller`
(two pure functions) and put in a `Loop` (static: the pieces and the horizon); the arrays
it runs on are a `LoopParams` (scenario, gains, CLIKA gains). `uv.simulate(loop, params)`
runs it without an edit of the library. The gain sweep is one compiled `jax.vmap`; the
derivative of the loss with respect to the gain scale is `jax.grad` through the whole
rollout, printed beside a central difference.

    python examples/own_controller.py [--duration 1.0] [--dt 0.01]
"""

import argparse
from typing import NamedTuple

import jax
import jax.numpy as jnp

import uvms_jax as uv


class PDGains(NamedTuple):
    kp: jax.Array  # (N,), 1/s^2
    kd: jax.Array  # (N,), 1/s


def pd_init(gains, n, dtype=None):
    return ()  # the law has no state of its own


def pd_dynamics(gains, state, inputs):
    u = inputs.zeta_r_ddot - gains.kd * inputs.z1 - gains.kp * inputs.e1 - inputs.F
    return u, (), {"u": u}  # command, state derivative, diagnostics (Record.aux)


PD = uv.Controller(pd_init, pd_dynamics)


def pd_gains(scale, n=10):
    return PDGains(kp=scale * 100.0 * jnp.ones(n), kd=20.0 * jnp.ones(n))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.0, help="horizon, s")
    ap.add_argument("--dt", type=float, default=0.01, help="RK4 step, s")
    args = ap.parse_args(argv)
    uv.enable_precision("float64")
    loop = uv.Loop(controller=PD, duration=args.duration, dt=args.dt)
    sc, clik = uv.paper_scenario(), uv.paper_clik_gains()

    def loss(scale):  # mean squared end-effector error after the first 0.05 s
        rec = uv.simulate(loop, uv.LoopParams(sc, pd_gains(scale), clik)).record
        return jnp.mean(rec.e_E[1:] ** 2)

    scales = jnp.array([0.5, 1.0, 2.0])
    values = jax.vmap(loss)(scales)  # a gain sweep: uv.simulate compiles the batched rollout once
    value, grad = jax.value_and_grad(loss)(1.0)  # differentiated through the rollout
    h = 1e-3
    central = (loss(1.0 + h) - loss(1.0 - h)) / (2 * h)
    for s, v in zip(scales, values):
        print(f"gain scale {float(s):4.1f}: loss {float(v):.6e}")
    print(f"d loss / d scale at 1.0: {float(grad):.6e} (central difference, h = {h:g}: {float(central):.6e})")
    return {"scales": scales, "values": values, "value": value, "grad": grad, "central": central, "h": h, "loss": loss}


if __name__ == "__main__":
    main()
