"""The terms of Eq. (13) by a recursion over the bodies, written entry by entry.

Same model as the Jacobian form of `_multibody` (Kane's projection of every body's
Kirchhoff equations, M_zeta = sum_b J_b^T M_b J_b and the bias
sum_b J_b^T (M_b a_b + V_b x* M_b V_b - W_drag,b - W_restoring,b)), organised as the
outward pass of the recursive Newton-Euler algorithm (Featherstone, *Rigid Body Dynamics
Algorithms*, Sec. 5.3, in body coordinates and Fossen's [linear; angular] order):

    V_i = X_i V_{i-1} + S_i q_dot_i                       (body twist of link i)
    a_i = X_i a_{i-1} + V_i x S_i q_dot_i                  (its rate at zeta_ddot = 0)
    J_i = X_i J_{i-1} + S_i e_i                            (its Jacobian columns)

with X_i the twist transform from frame i-1 to DH frame i (w_i = R^T w, v_i = R^T (v + w x p))
and S_i = [0; e_z]. The vehicle starts it: V_0 = [J1(eta2) p_dot; J2(eta2) eta2_dot]
(Eqs. 3-4). Every quantity is a tuple of scalars (`uvms_jax._scalar`), with the known zeros
of the joint axes, of the DH rotations and of the fixed vehicle coordinates removed at
trace time; only the Jacobian columns a body actually has (the vehicle's and its own
joints') are carried. One outward pass of the kinematics serves the nominal model and the
true plant (the plant's twists are those of zeta_dot - v_c, Eq. 15).
"""

from __future__ import annotations

from typing import NamedTuple

from .. import _scalar as S
from .._params import VEHICLE_DOF_NAMES, UVMSParams
from ..kinematics._entries import arm_links, dh_entries, j2_entries, pose
from ..kinematics._entries import rzyx_entries as _rzyx
from ..kinematics._entries import vehicle_entries as _vehicle_entries
from . import _wrenches as wr
from ._bodies import SEGMENT_AXES, body_mass_matrices, drag_quadrature, link_geometry, restoring_weights
from ._wrenches import current_entries

__all__ = [
    "Frames",
    "BodyTerms",
    "frames",
    "body_terms",
    "recursive_terms",
    "model_and_plant_body_terms",
]


class Frames(NamedTuple):
    """The configuration-dependent part of the recursion (entries as tuples of scalars).

    - `R`, `p`: per body b >= 1, the rotation from the parent frame to frame b (rows) and
      the origin of b in the parent frame; for b = 0 the vehicle's I_R_v and eta1.
    - `J2`: rows of J2(eta2) (Eq. 4), the vehicle's angular velocity from the Euler rates.
    - `eta2`: (phi, theta, psi) entries (structural 0.0 for fixed coordinates).
    - `down`: per body, the earth z axis (NED down) in the body frame.
    - `cols`: per body, ``[(k, column)]``: the zeta index and the 6-entry Jacobian column.
    """

    R: list
    p: list
    J2: tuple
    eta2: tuple
    down: list
    cols: list


def _xform(R, p, V):
    """Twist V = (v, w) of the parent frame expressed in the child frame (R, p)."""
    v, w = V[:3], V[3:]
    return S.mtv(R, S.vadd(v, S.cross(w, p))) + S.mtv(R, w)


def frames(params: UVMSParams, zeta) -> Frames:
    """Frames, the earth's down axis in every body and the body Jacobian columns at zeta."""
    arm = params.arm
    nv = params.n_vehicle
    eta = _vehicle_entries(params, zeta)
    phi, theta, psi = eta[3:]
    R_v = _rzyx(phi, theta, psi)
    # J2 (Eq. 4): w = J2 eta2_dot; its columns are the vehicle's angular Jacobian columns.
    J2 = j2_entries(phi, theta)
    cols0 = []
    for k, name in enumerate(params.vehicle_dofs):
        i = VEHICLE_DOF_NAMES.index(name)
        if i < 3:  # v = J1 p_dot = R^T p_dot: column = row i of R_v
            cols0.append((k, tuple(R_v[i]) + (0.0, 0.0, 0.0)))
        else:
            cols0.append((k, (0.0, 0.0, 0.0) + tuple(J2[r][i - 3] for r in range(3))))
    R_v, J2, cols0 = S.barrier((R_v, J2, cols0))
    Rs, ps, downs, cols = [R_v], [eta[:3]], [tuple(R_v[2])], [cols0]

    # frame 1 in the vehicle frame (the base mount, then the first DH row), then {i-1}_T_i
    for j, H in enumerate(arm_links(arm, dh_entries(arm, zeta[nv:]))):
        R, p = S.barrier(pose(H))
        Rs.append(R)
        ps.append(p)
        col = [(k, _xform(R, p, c6)) for k, c6 in cols[-1]]
        col.append((nv + j, (0.0, 0.0, 0.0, 0.0, 0.0, 1.0)))
        down, col = S.barrier((S.mtv(R, downs[-1]), col))
        downs.append(down)
        cols.append(col)
    return Frames(R=Rs, p=ps, J2=J2, eta2=(phi, theta, psi), down=downs, cols=cols)


def _twists(params: UVMSParams, fr: Frames, w):
    """Body twists V_b and their rates a_b (at zeta_ddot = 0) for generalised velocity w."""
    n, nv = params.n_joints, params.n_vehicle
    rate = _vehicle_entries(params, w)
    R_v = fr.R[0]
    v = S.mtv(R_v, rate[:3])
    om = S.mv(fr.J2, rate[3:])
    # a_0 = d/dt [J1 p_dot; J2 eta2_dot] at p_ddot = eta2_ddot = 0:
    # J1_dot p_dot = -w x v (R_dot = R S(w)); J2_dot eta2_dot by differentiating Eq. (4)'s
    # J2(phi, theta) eta2_dot along (phi_dot, theta_dot) (`j2_entries`, as the array form's
    # J_b_dot differentiates its J2).
    w_dot = S.rate(lambda e: S.mv(j2_entries(*e), rate[3:]), fr.eta2[:2], rate[3:5])
    V = [v + om]
    A = [tuple(S.neg(x) for x in S.cross(om, v)) + w_dot]
    V[0], A[0] = S.barrier((V[0], A[0]))
    qd = S.unstack(w[nv:], n)
    for j in range(n):
        R, p = fr.R[j + 1], fr.p[j + 1]
        Vj = list(_xform(R, p, V[-1]))
        Vj[5] = S.add(Vj[5], qd[j])
        Aj = list(_xform(R, p, A[-1]))
        # + V_j x S q_dot with S = [0; e_z]: [v x e_z; w x e_z] q_dot
        Aj[0] = S.add(Aj[0], S.mul(Vj[1], qd[j]))
        Aj[1] = S.sub(Aj[1], S.mul(Vj[0], qd[j]))
        Aj[3] = S.add(Aj[3], S.mul(Vj[4], qd[j]))
        Aj[4] = S.sub(Aj[4], S.mul(Vj[3], qd[j]))
        Vj, Aj = S.barrier((tuple(Vj), tuple(Aj)))
        V.append(Vj)
        A.append(Aj)
    return V, A


def _body_matrices(params: UVMSParams):
    bm = body_mass_matrices(params)
    Mb = bm.inertia()
    nb = params.n_joints + 1
    return bm, [[[Mb[b, r, c] for c in range(6)] for r in range(6)] for b in range(nb)]


def _drag(params: UVMSParams, V):
    """Damping wrenches acting on every body: `vehicle_damping`, and the links'
    `cross_flow_drag` point by point (Gauss-Legendre over the two segments, `_bodies`),
    with the segment axes as Python constants."""
    veh = params.vehicle
    out = [wr.vehicle_damping(S.unstack(veh.linear_damping, 6), S.unstack(veh.quadratic_damping, 6), V[0])]
    if not params.fluid:
        return out + [(0.0,) * 6] * params.n_joints
    s, k = drag_quadrature(params, link_geometry(params))  # (n, 2, Q) each
    for j in range(params.n_joints):
        total = (0.0,) * 6
        for seg, e in enumerate(SEGMENT_AXES):
            for q in range(params.n_quad):
                p = S.vscale(s[j, seg, q], e)  # the point on the segment's axis
                f, m = wr.cross_flow_drag(V[j + 1], p, e, k[j, seg, q])
                total = S.vadd(total, f + m)
        out.append(S.barrier(total))
    return out


def _restoring(params: UVMSParams, bm, down):
    """Gravity + buoyancy wrenches acting on every body (`gvect`, `link_restoring`)."""
    veh = params.vehicle
    rw = restoring_weights(params, bm)
    out = [wr.gvect(rw.weight, rw.buoyancy, S.unstack(veh.r_g, 3), S.unstack(veh.r_b, 3), down[0])]
    for j in range(params.n_joints):
        out.append(wr.link_restoring(rw.net[j], S.unstack(bm.centroid[j + 1], 3), down[j + 1]))
    return out


class BodyTerms(NamedTuple):
    """M_zeta (rows of the lower triangle) and C zeta_dot, D zeta_dot, G as entry tuples."""

    M: list
    coriolis: tuple
    damping: tuple
    restoring: tuple

    def total(self):
        """C zeta_dot + D zeta_dot + G, entry by entry (`BiasForces.total`)."""
        return tuple(S.add(S.add(c, d), g) for c, d, g in zip(self.coriolis, self.damping, self.restoring))


def body_terms(params: UVMSParams, fr: Frames, w, *, scaled=False) -> BodyTerms:
    """Mass matrix and bias entries of Eq. (13) with generalised velocity w (Eq. 15 for the
    plant, w = zeta_dot - v_c); the true plant's uncertainty scales applied if `scaled`."""
    N = params.n_dof
    bm, Mb = _body_matrices(params)
    V, A = _twists(params, fr, w)
    W_drag = _drag(params, V)
    W_rst = _restoring(params, bm, fr.down)
    M = [[0.0] * (i + 1) for i in range(N)]
    cor, dmp, rst = [0.0] * N, [0.0] * N, [0.0] * N
    for b, cols in enumerate(fr.cols):
        Mbb = Mb[b]
        MV = S.mv(Mbb, V[b])
        P = S.vadd(S.mv(Mbb, A[b]), wr.m2c_wrench(V[b], MV))
        MJ = [S.mv(Mbb, c6) for _, c6 in cols]
        P, MJ = S.barrier((P, MJ))
        for x, (k, c6) in enumerate(cols):
            cor[k] = S.add(cor[k], S.dot(c6, P))
            dmp[k] = S.sub(dmp[k], S.dot(c6, W_drag[b]))
            rst[k] = S.sub(rst[k], S.dot(c6, W_rst[b]))
            for y in range(x + 1):
                kk, ll = max(k, cols[y][0]), min(k, cols[y][0])
                M[kk][ll] = S.add(M[kk][ll], S.dot(c6, MJ[y]))
        M, cor, dmp, rst = S.barrier((M, cor, dmp, rst))
    if scaled:
        M, cor, dmp, rst = wr.scale_terms(params.uncertainty, M, cor, dmp, rst)
    return BodyTerms(M, tuple(cor), tuple(dmp), tuple(rst))


def recursive_terms(params: UVMSParams, zeta, zeta_dot, *, current: bool = False, scaled: bool = False, fr=None):
    """`BodyTerms` at (zeta, zeta_dot): the nominal model, or with ``current`` the velocity
    terms at zeta_dot - v_c (Eq. 15), with ``scaled`` the uncertainty scales (Eq. 17)."""
    fr = frames(params, zeta) if fr is None else fr
    w = S.unstack(zeta_dot, params.n_dof)
    if current:
        w = S.vsub(w, current_entries(params))
    return body_terms(params, fr, w, scaled=scaled)


def model_and_plant_body_terms(model: UVMSParams, plant: UVMSParams, zeta, zeta_dot):
    """The controller's nominal `BodyTerms` and the true plant's (current-relative velocity,
    uncertainty scales) from one pass of the frames (shared kinematic parameters)."""
    fr = frames(model, zeta)
    w = S.unstack(zeta_dot, model.n_dof)
    nom = body_terms(model, fr, w)
    tru = body_terms(plant, fr, S.vsub(w, current_entries(plant)), scaled=True)
    return nom, tru
