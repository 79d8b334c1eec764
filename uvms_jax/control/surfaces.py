"""Sliding surfaces of the NFTSMC, Eqs. (20), (21) and (24).

The integrals ``int sig(.)^a dt`` are controller states, integrated by the caller's ODE
solver together with the plant (their derivatives come from `controllers`); these functions
take them as arguments. Gains are the diagonals of the C_i matrices (shape (n,)); all
products are elementwise.
"""

from __future__ import annotations

from .._math import SMOOTH_DELTA, sig

__all__ = ["z0", "z2", "s", "z0_dot"]


def z0(c1, c2, int_sig_e1, int_sig_z1):
    """Auxiliary term ``z0 = C1 int sig(e1)^alpha1 dt + C2 int sig(z1)^alpha2 dt``, Eq. (24).

    **Arguments:**
    - `c1`, `c2`: diagonals of C_1, C_2, shape (n,).
    - `int_sig_e1`: ``int_0^t sig(e1)^alpha1 dt``, shape (n,).
    - `int_sig_z1`: ``int_0^t sig(z1)^alpha2 dt``, shape (n,).

    **Returns:** `z0`, shape (n,).
    """
    return c1 * int_sig_e1 + c2 * int_sig_z1


def z2(z1, z0):
    """Auxiliary sliding variable ``z2 = z1 + z0``, Eq. (20) written with Eq. (24).

    **Arguments:**
    - `z1`: velocity error ``zeta_dot - zeta_r_dot``, shape (n,).
    - `z0`: the term of Eq. (24), shape (n,).

    **Returns:** `z2`, shape (n,).
    """
    return z1 + z0


def s(z2, c3, c4, int_sig_z2_a3, int_sig_z2_b1):
    """NFTSM variable ``s = z2 + C3 int sig(z2)^alpha3 dt + C4 int sig(z2)^beta1 dt``, Eq. (21).

    **Arguments:**
    - `z2`: the variable of Eq. (20), shape (n,).
    - `c3`, `c4`: diagonals of C_3, C_4, shape (n,).
    - `int_sig_z2_a3`: ``int_0^t sig(z2)^alpha3 dt``, shape (n,).
    - `int_sig_z2_b1`: ``int_0^t sig(z2)^beta1 dt``, shape (n,).

    **Returns:** `s`, shape (n,).
    """
    return z2 + c3 * int_sig_z2_a3 + c4 * int_sig_z2_b1


def z0_dot(c1, c2, e1, z1, alpha1, alpha2, *, smooth: bool = False, delta: float = SMOOTH_DELTA):
    """Time derivative of Eq. (24), ``z0_dot = C1 sig(e1)^alpha1 + C2 sig(z1)^alpha2``.

    **Arguments:**
    - `c1`, `c2`: diagonals of C_1, C_2, shape (n,).
    - `e1`: position error ``zeta - zeta_r``, shape (n,).
    - `z1`: velocity error, shape (n,).
    - `alpha1`, `alpha2`: exponents, shape (n,) (alpha1 from Lemma 1).
    - `smooth`, `delta`: use the smooth ``sig`` of `uvms_jax._math.sig`.

    **Returns:** `z0_dot`, shape (n,).
    """
    return c1 * sig(e1, alpha1, smooth, delta) + c2 * sig(z1, alpha2, smooth, delta)
