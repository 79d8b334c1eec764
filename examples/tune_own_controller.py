"""Tuning a controller of your own by gradient descent through the closed loop (optax).

The law is a PD computed-torque controller with one stiffness and one damping gain for the
vehicle's coordinates and one of each for the arm's joints (four numbers). They are tuned in
log space, so every step gives positive gains, by Adam on the mean squared end-effector
error of one rollout, with `jax.value_and_grad` through `uv.simulate(loop, params)`: the
gains are a field of `uv.LoopParams`, so the gradient reaches them.

    python examples/tune_own_controller.py [--steps 10] [--lr 0.1] [--duration 2.0] [--dt 0.01]
"""

import argparse
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

import uvms_jax as uv


class SplitPDGains(NamedTuple):
    kp: jax.Array  # (N,), 1/s^2
    kd: jax.Array  # (N,), 1/s


def split_pd():
    """The law as a `Controller`: u = zeta_r_ddot - kd z1 - kp e1 - F, no state."""

    def dynamics(gains, state, inputs):
        u = inputs.zeta_r_ddot - gains.kd * inputs.z1 - gains.kp * inputs.e1 - inputs.F
        return u, (), {}

    return uv.Controller(lambda gains, n, dtype=None: (), dynamics)


def gains_from_theta(theta, n_vehicle: int, n: int) -> SplitPDGains:
    """theta = log [kp_vehicle, kp_arm, kd_vehicle, kd_arm] -> per-coordinate gains."""
    k = jnp.exp(theta)
    vehicle = jnp.arange(n) < n_vehicle
    return SplitPDGains(kp=jnp.where(vehicle, k[0], k[1]), kd=jnp.where(vehicle, k[2], k[3]))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10, help="Adam steps")
    ap.add_argument("--lr", type=float, default=0.1, help="learning rate (in log space)")
    ap.add_argument("--duration", type=float, default=2.0, help="horizon, s")
    ap.add_argument("--dt", type=float, default=0.01, help="RK4 step, s")
    args = ap.parse_args(argv)
    uv.enable_precision("float64")
    loop = uv.Loop(controller=split_pd(), duration=args.duration, dt=args.dt)
    sc, clik = uv.paper_scenario(), uv.paper_clik_gains()
    p = sc.params
    n_vehicle = len(p.vehicle_dofs)

    @jax.jit
    def loss_and_grad(theta):
        def loss(theta):
            rec = uv.simulate(loop, uv.LoopParams(sc, gains_from_theta(theta, n_vehicle, p.n_dof), clik)).record
            return jnp.mean(rec.e_E[1:] ** 2)

        return jax.value_and_grad(loss)(theta)

    theta = jnp.log(jnp.array([25.0, 25.0, 10.0, 10.0]))
    opt = optax.adam(args.lr)
    state = opt.init(theta)
    losses = []
    for i in range(args.steps):
        value, grad = loss_and_grad(theta)
        losses.append(float(value))
        updates, state = opt.update(grad, state)
        theta = optax.apply_updates(theta, updates)
        print(f"step {i:3d}: loss {float(value):.6e}")
    final, _ = loss_and_grad(theta)
    kp_v, kp_a, kd_v, kd_a = (float(x) for x in jnp.exp(theta))
    print(f"loss {losses[0]:.6e} -> {float(final):.6e}; kp vehicle {kp_v:.3g}, arm {kp_a:.3g}; kd vehicle {kd_v:.3g}, arm {kd_a:.3g}")
    return {"losses": losses, "final": float(final), "theta": theta}


if __name__ == "__main__":
    main()
