"""A controller of one's own for the uvms-tune tests: a PD computed-torque law with a
stiffness per coordinate and one damping ratio, declaring both gains and their domains."""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

import uvms_jax as uv


class KGains(NamedTuple):
    kp: jnp.ndarray  # (N,), 1/s^2
    zeta: jnp.ndarray  # damping ratio, in (0, 2)


def _dynamics(gains, state, inputs):
    u = inputs.zeta_r_ddot - 2 * gains.zeta * jnp.sqrt(gains.kp) * inputs.z1 - gains.kp * inputs.e1 - inputs.F
    return u, (), {}


LAW = uv.Controller(
    lambda g, n, dtype=None: (),
    _dynamics,
    gains=("kp", "zeta"),
    domains=(("kp", uv.control.POSITIVE), ("zeta", uv.control.Domain(0.0, 2.0))),
)


def pd():
    """The law and its initial gains (kp 4 1/s^2 on the ten coordinates, zeta 0.9; NumPy
    arrays: building them compiles nothing)."""
    return LAW, KGains(kp=np.full(10, 4.0), zeta=np.asarray(0.9))


def pd_outside():
    """Initial gains outside the declared domain (zeta = 3)."""
    return LAW, KGains(kp=np.full(10, 4.0), zeta=np.asarray(3.0))


def undeclared():
    """A law that declares a gain without a domain."""
    return LAW._replace(domains=(("kp", uv.control.POSITIVE),)), KGains(kp=np.full(10, 4.0), zeta=np.asarray(0.9))


def not_a_pair():
    return LAW


def raises():
    raise RuntimeError("no law today")
