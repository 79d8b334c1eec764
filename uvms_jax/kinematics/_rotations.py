"""Rotation matrices, Euler-angle rates and quaternions (Eqs. 3, 4, A7, A12; Section 2.2).

Names follow Fossen's MSS toolbox: `smtrx` (skew matrix), `rzyx` (zyx Euler rotation),
`tzyx` (Euler-angle rate transformation).
"""

from __future__ import annotations

import jax.numpy as jnp

from .. import _scalar as S
from .._vec import ARRAY
from ._entries import (
    euler_from_rotation_entries,
    j2_entries,
    j3_entries,
    quat_from_euler_entries,
    quat_from_rotation_entries,
    quaternion_error_entries,
    rzyx_entries,
)

__all__ = [
    "smtrx",
    "rzyx",
    "j1",
    "j2",
    "j3",
    "tzyx",
    "euler_from_rotation",
    "quat_from_rotation",
    "quat_from_euler",
    "quaternion_error",
]


def smtrx(a):
    """Skew-symmetric matrix S(a) with S(a) b = a x b (the paper's S(.)).

    **Arguments:** `a`: shape (..., 3). **Returns:** shape (..., 3, 3).
    """
    a = jnp.asarray(a)
    z = jnp.zeros_like(a[..., 0])
    return jnp.stack(
        [
            jnp.stack([z, -a[..., 2], a[..., 1]], -1),
            jnp.stack([a[..., 2], z, -a[..., 0]], -1),
            jnp.stack([-a[..., 1], a[..., 0], z], -1),
        ],
        -2,
    )


def rzyx(eta2):
    """Rotation from the vehicle frame to the earth frame, R = Rz(psi) Ry(theta) Rx(phi).

    It equals J1(eta2)^T of Eq. (3) (``{}^I R_v`` of Appendix A); the entries are those of
    `rzyx_entries`.

    **Arguments:** `eta2`: [phi, theta, psi], shape (..., 3). **Returns:** shape (..., 3, 3).
    """
    eta2 = jnp.asarray(eta2)
    return ARRAY.matrix(rzyx_entries(*S.split(eta2)), eta2[..., 0])


def j1(eta2):
    """Linear velocity transformation earth -> vehicle frame, v1 = J1 eta1_dot (Eq. 3)."""
    return jnp.swapaxes(rzyx(eta2), -1, -2)


def j2(eta2):
    """Angular velocity transformation, [p, q, r] = J2(eta2) eta2_dot (Eq. 4; `j2_entries`)."""
    eta2 = jnp.asarray(eta2)
    return ARRAY.matrix(j2_entries(eta2[..., 0], eta2[..., 1]), eta2[..., 0])


def j3(eta2):
    """Earth-frame angular velocity from Euler rates, w = J3(eta2) eta2_dot (Eq. A7).

    J3 = rzyx(eta2) @ j2(eta2) (`j3_entries`).
    """
    eta2 = jnp.asarray(eta2)
    return ARRAY.matrix(j3_entries(*S.split(eta2)), eta2[..., 0])


def tzyx(eta2):
    """Fossen's T(eta2): Euler rates from body rates, eta2_dot = T [p, q, r] (inverse of Eq. 4)."""
    eta2 = jnp.asarray(eta2)
    phi, theta = eta2[..., 0], eta2[..., 1]
    cphi, sphi = jnp.cos(phi), jnp.sin(phi)
    cth, tth = jnp.cos(theta), jnp.tan(theta)
    o, z = jnp.ones_like(phi), jnp.zeros_like(phi)
    return jnp.stack(
        [
            jnp.stack([o, sphi * tth, cphi * tth], -1),
            jnp.stack([z, cphi, -sphi], -1),
            jnp.stack([z, sphi / cth, cphi / cth], -1),
        ],
        -2,
    )


def euler_from_rotation(R):
    """Roll, pitch, yaw of a rotation matrix (Eq. A12), valid for theta != +-pi/2.

    Uses ``atan2`` for the quadrant; ``asin`` takes a clipped argument so its gradient
    stays finite.

    **Arguments:** `R`: shape (..., 3, 3). **Returns:** [phi, theta, psi], shape (..., 3).
    """
    return jnp.stack(euler_from_rotation_entries(_rows(R)), -1)


def quat_from_euler(eta2):
    """Unit quaternion [eta, eps1, eps2, eps3] of rzyx(eta2) (scalar first)."""
    eta2 = jnp.asarray(eta2)
    return jnp.stack(quat_from_euler_entries(eta2[..., 0], eta2[..., 1], eta2[..., 2]), -1)


def quat_from_rotation(R):
    """Unit quaternion [eta, eps] (scalar first, eta >= 0) of a rotation matrix.

    Shepperd's method: the branch with the largest diagonal combination is taken, so no
    square root of a small number is used (its gradient is finite). Selection between
    branches uses ``where`` on the results of all four branches, each computed from a
    ``maximum``-guarded square root (avoids NaN in the gradient of where).
    """
    return jnp.stack(quat_from_rotation_entries(_rows(R)), -1)


def _rows(R):
    """The entries R[..., i, j] as rows of a nested tuple (`_entries` form)."""
    R = jnp.asarray(R)
    return tuple(tuple(R[..., i, j] for j in range(3)) for i in range(3))


def quaternion_error(Q_r, Q_d):
    """Quaternion orientation error of the CLIKA (Section 2.2, Eq. 10).

    e_o = -[eta_r eps_d - eta_d eps_r - S(eps_d) eps_r], the sign chosen (as in the paper)
    so that e_o is "reference minus desired" like e_p = p_r - p_d.

    **Arguments:** `Q_r`, `Q_d`: unit quaternions [eta, eps] (scalar first), shape (..., 4).
    **Returns:** shape (..., 3).
    """
    Q_r, Q_d = jnp.asarray(Q_r), jnp.asarray(Q_d)
    split = lambda Q: tuple(Q[..., i] for i in range(4))
    return jnp.stack(quaternion_error_entries(split(Q_r), split(Q_d)), -1)
