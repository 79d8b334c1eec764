"""Your own controller on a waypoint trajectory, differentiated with respect to a waypoint.

The PD computed-torque law of ``own_controller.py`` (u = zeta_r_ddot - kd z1 - kp e1 - F)
tracks timed waypoints of the end effector joined by minimum-jerk segments (position and
orientation; the orientation by slerp on the min-jerk phase), instead of Eq. (42). The
scenario starts the CLIKA's reference and the plant on the trajectory's first pose
(`uv.start_on_trajectory`), so the loss over a short horizon measures the tracking, not the
convergence from a distant start. The trajectory is a value in the scenario; its waypoints
are leaves, so `jax.grad` of the loss reaches them: the derivative with respect to the
middle waypoint's x is printed beside a central difference.

    python examples/waypoint_trajectory.py [--duration 2.0] [--dt 0.01]
"""

import argparse
from typing import NamedTuple

import jax
import jax.numpy as jnp

import uvms_jax as uv

#: Waypoints [x, y, z, phi, theta, psi] (m, rad) near the paper's initial end-effector pose,
#: reached at TIMES (s).
TIMES = (0.0, 1.0, 2.0)
POSES = (
    (-0.09, 0.4, -1.19, 0.0, 0.0, 0.0),
    (0.05, 0.55, -1.1, 0.0, 0.05, 0.1),
    (0.15, 0.5, -1.0, 0.0, 0.0, 0.2),
)


class PDGains(NamedTuple):
    kp: jax.Array  # (N,), 1/s^2
    kd: jax.Array  # (N,), 1/s


def pd_dynamics(gains, state, inputs):
    u = inputs.zeta_r_ddot - gains.kd * inputs.z1 - gains.kp * inputs.e1 - inputs.F
    return u, (), {"u": u}


PD = uv.Controller(lambda g, n, dtype=None: (), pd_dynamics)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0, help="horizon, s")
    ap.add_argument("--dt", type=float, default=0.01, help="RK4 step, s")
    args = ap.parse_args(argv)
    uv.enable_precision("float64")
    traj = uv.waypoint_trajectory(TIMES, POSES, segment="min_jerk")
    sc = uv.start_on_trajectory(uv.paper_scenario().replace(trajectory=traj))
    loop = uv.Loop(controller=PD, duration=args.duration, dt=args.dt)
    gains = PDGains(kp=100.0 * jnp.ones(10), kd=20.0 * jnp.ones(10))
    clik = uv.paper_clik_gains()

    def loss(x1):  # mean squared end-effector error, the middle waypoint's x = x1
        tr = traj.replace(poses=traj.poses.at[1, 0].set(x1))
        rec = uv.simulate(loop, uv.LoopParams(sc.replace(trajectory=tr), gains, clik)).record
        return jnp.mean(rec.e_E**2)

    x1 = traj.poses[1, 0]
    value, grad = jax.jit(jax.value_and_grad(loss))(x1)
    rec = uv.simulate(loop, uv.LoopParams(sc, gains, clik)).record
    h = 1e-4
    central = (loss(x1 + h) - loss(x1 - h)) / (2 * h)
    print(f"end-effector error at t = 0: {float(jnp.max(jnp.abs(rec.e_E[0]))):.2e} (m, rad; started on the trajectory)")
    print(f"max |e_E| over {args.duration:g} s: {float(jnp.max(jnp.abs(rec.e_E))):.3e} (m, rad)")
    print(f"loss (mean squared e_E): {float(value):.6e}")
    print(f"d loss / d x_1 (middle waypoint's x): {float(grad):.6e} 1/m (central difference, h = {h:g} m: {float(central):.6e})")
    return {"value": value, "grad": grad, "central": central, "loss": loss, "x1": x1, "record": rec, "scenario": sc}


if __name__ == "__main__":
    main()
