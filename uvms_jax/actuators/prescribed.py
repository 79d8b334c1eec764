"""Prescribed joint motion as the loop's actuator stage: the arm's joints follow a given
q(t), and the free-floating vehicle answers under the coupled dynamics.

The stage delivers the vehicle rows the controller asks for, tau_v, and on the joint rows
the torques tau_q that give the plant (Eq. 17, through ``ActuatorRequest.plant``) the joint
acceleration

    a_q = q_ddot_d + 2 omega (q_dot_d - q_dot) + omega^2 (q_d - q)

(the prescribed acceleration with a critically damped correction of bandwidth omega, which
holds the integrated joints on the prescribed ones; omega = 0: the feedforward alone). The
plant's response is affine in the force, ``zeta_ddot(tau) = zeta_ddot(0) + M^-1 tau``, so
tau_q solves the joint block of M^-1 (a principal block of an SPD matrix):

    (M^-1)_qq tau_q = a_q - zeta_ddot_q([tau_v, 0]).

These are the torques of the inverse dynamics of `uvms_jax.dynamics.prescribed_accelerations`
(the vehicle rows of Eq. 13 with the joint accelerations given), reached here through the
plant's forward dynamics in either evaluation, with the current, the uncertainty scales and
the disturbance of the loop. The stage's parameters are a `uvms_jax.dynamics.JointMotion`
sampled on the loop's half-step grid (``motion.dt = loop.dt``, ``motion.t0 = 0``: the
stages of an RK4 step fall on its samples), so ``grad`` and ``vmap`` reach the motion.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from .. import _scalar as S
from .._evaluation import is_recursive
from ._base import Actuator

__all__ = ["prescribed_joints"]


@functools.cache
def prescribed_joints(omega: float = 0.0) -> Actuator:
    """The actuator stage of prescribed joint motion (module docstring).

    **Arguments:**
    - `omega`: the correction's bandwidth, rad/s, in [0, inf) (0: feedforward only).

    **Returns:** an `Actuator` whose parameters are a `JointMotion` on the loop's grid, with
    state ``()`` and aux ``{"tau_q": (n_joints,)}``, the joint torques the arm needed (N m).
    Needs the loop's ``ActuatorRequest.plant``.
    """
    omega = float(omega)
    if not omega >= 0.0 or omega == float("inf"):
        raise ValueError(f"prescribed_joints: omega = {omega}: allowed range is [0, inf) rad/s")

    def init(motion, model_params, dtype):
        return ()

    def dynamics(motion, state, request, model_params):
        if request.plant is None:
            raise ValueError("prescribed_joints: the request carries no plant (ActuatorRequest.plant): run it inside a loop")
        nv = model_params.n_vehicle
        q_d, q_dot_d, q_ddot_d = motion.at(request.t)
        q, q_dot = request.zeta[nv:], request.zeta_dot[nv:]
        a_q = q_ddot_d + 2.0 * omega * (q_dot_d - q_dot) + omega**2 * (q_d - q)
        tau_v = request.tau_zeta[:nv]

        def joint_accel(tau_q):
            return request.plant(jnp.concatenate([tau_v, tau_q]))[nv:]

        zero = jnp.zeros_like(q)
        a0, minv_qq = joint_accel(zero), jax.jacfwd(joint_accel)(zero)
        if is_recursive(model_params):
            tau_q = S.spd_solve(minv_qq, a_q - a0)
        else:
            tau_q = jnp.linalg.solve(minv_qq, a_q - a0)
        return jnp.concatenate([tau_v, tau_q]), (), {"tau_q": tau_q}

    return Actuator(init, dynamics)
