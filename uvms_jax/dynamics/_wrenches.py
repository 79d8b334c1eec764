"""The body-level terms of the UVMS model, each written once (Fossen's names).

Every function here acts on one body (or on many at once) and is written against a
namespace of vector operations (`uvms_jax._vec`): the two evaluations of Eq. (13) call the
same functions with their own representation,

- the array evaluation (`_multibody`) with `ARRAY`: vectors are arrays whose leading axes
  carry the bodies (and the quadrature points), e.g. the twists of all links as one
  (n, 6) array;
- the entry-wise recursion (`_recursive`) with `ENTRIES`: one body at a time, vectors as
  tuples of entries, the segment axes and the fixed vehicle coordinates as Python
  constants, so their structural zeros cost nothing at trace time.

Wrenches are body-frame [force; moment] about the body origin, the sign that of a wrench
acting ON the body (Fossen's SNAME convention: damping derivatives are negative).
"""

from __future__ import annotations

import jax

from .. import _scalar as S
from .._math import safe_sqrt
from .._params import VEHICLE_DOF_NAMES, UVMSParams
from .._vec import ENTRIES

__all__ = [
    "m2c_wrench",
    "vehicle_damping",
    "cross_flow_drag",
    "gvect",
    "link_restoring",
    "scale_terms",
    "current_entries",
]


def m2c_wrench(V, P, ops=ENTRIES):
    """The Kirchhoff Coriolis-centripetal wrench V x* P = [w x f; v x f + w x m] with
    P = M V the body's momentum (Fossen's m2c(M, nu) nu, rigid body plus added mass;
    Eq. 13's C).

    **Arguments:** `V` = (v, w) twist and `P` = (f, m) momentum, 6-vectors; `ops`: the
    vector representation (`uvms_jax._vec`). **Returns:** the wrench C(V) V, a 6-vector.
    """
    v, w = ops.lin(V), ops.ang(V)
    f, m = ops.lin(P), ops.ang(P)
    return ops.cat(ops.cross(w, f), ops.add(ops.cross(v, f), ops.cross(w, m)))


def vehicle_damping(linear, quadratic, nu, ops=ENTRIES):
    """Linear plus quadratic vehicle damping acting on the vehicle,
    (D_l + D_q |nu|) nu with Fossen's negative derivatives (Table 2).

    **Arguments:** `linear`, `quadratic`: [X_u, ...], [X_u|u|, ...] (6-vectors); `nu`: the
    current-relative body twist. **Returns:** the damping wrench (6-vector).
    """
    return ops.mul(ops.add(linear, ops.mul(quadratic, ops.abs(nu))), nu)


def cross_flow_drag(V, p, e, k, ops=ENTRIES):
    """Morison cross-flow drag at points p of a cylindrical segment with unit axis e
    (Fossen's crossFlowDrag in strip form, NOTES.md): dF = -0.5 rho C_D (2 r) |v_n| v_n dl
    on the point velocity normal to the segment, no axial drag.

    **Arguments:**
    - `V`: the body's current-relative twist (6-vector).
    - `p`: the points in the body frame (3-vectors); `e`: the segment's unit axis.
    - `k`: 0.5 rho C_D (2 r) times each point's quadrature weight, kg/m.

    **Returns:** ``(f, m)``: the drag force and its moment p x f about the body origin at
    each point (the caller sums them over the points).
    """
    v, w = ops.lin(V), ops.ang(V)
    v_n = ops.normal_part(ops.add(v, ops.cross(w, p)), e)
    speed = safe_sqrt(ops.dot(v_n, v_n))  # |v_n| with a finite gradient at rest
    f = ops.scale(S.mul(S.neg(k), speed), v_n)
    return f, ops.cross(p, f)


def gvect(weight, buoyancy, r_g, r_b, down, ops=ENTRIES):
    """Restoring wrench of gravity and buoyancy on the vehicle (Fossen's gvect, with the
    sign of a wrench acting on the body): f_g = W down, f_b = -B down,
    [f_g + f_b; r_g x f_g + r_b x f_b].

    **Arguments:** `weight` W, `buoyancy` B (N); `r_g`, `r_b` (3-vectors, m); `down`: the
    earth's z axis (NED) in the body frame.
    """
    f_g = ops.scale(weight, down)
    f_b = ops.scale(S.neg(buoyancy), down)
    return ops.cat(ops.add(f_g, f_b), ops.add(ops.cross(r_g, f_g), ops.cross(r_b, f_b)))


def link_restoring(net_weight, centroid, down, ops=ENTRIES):
    """Gravity minus buoyancy on a link whose centre of buoyancy is its centre of gravity:
    f = (m - rho V) g down at the centroid c, [f; c x f].

    **Arguments:** `net_weight` (m - rho V) g, N; `centroid` (3-vector, m); `down`.
    """
    f = ops.scale(net_weight, down)
    return ops.cat(f, ops.cross(centroid, f))


def scale_terms(uncertainty, mass, coriolis, damping, restoring):
    """The true plant's terms from the nominal ones (Eq. 17, NOTES.md): M, C, D and G each
    multiplied by its uncertainty scale. Each term may be an array or nested entries.

    **Returns:** ``(mass, coriolis, damping, restoring)`` scaled.
    """

    def scale(s, x):
        return jax.tree_util.tree_map(lambda e: S.mul(s, e), x)

    u = uncertainty
    return scale(u.mass, mass), scale(u.coriolis, coriolis), scale(u.damping, damping), scale(u.restoring, restoring)


def current_entries(params: UVMSParams, vc=None):
    """v_c of Eq. (14) as entries (structural zeros on rotations and joints); `vc` the
    earth-frame current (default ``params.fluid_params.current``)."""
    vc = params.fluid_params.current if vc is None else vc
    out = [0.0] * params.n_dof
    for k, name in enumerate(params.vehicle_dofs):
        i = VEHICLE_DOF_NAMES.index(name)
        if i < 3:
            out[k] = vc[i]
    return out
