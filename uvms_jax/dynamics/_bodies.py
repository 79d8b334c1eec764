"""Per-body inertia, hydrodynamics and restoring forces, in each body's own frame.

Bodies: index 0 is the vehicle (Table 2), index i = 1..n is link i of the arm (NOTES.md):
the solid cylinder along the d_i offset on joint axis z_i, ending at the origin of DH frame
i, plus the cylinder along the next row's a_i offset along x_i, starting there. Every
6x6 matrix is about the body-frame origin, ordered [linear; angular] like Fossen's nu.

Link hydrodynamics follow Morison strip theory (McMillan, Orin & McGhee 1995; Antonelli,
*Underwater Robots*): added mass rho C_M pi r^2 per unit length on the normal velocity,
cross-flow drag 0.5 rho C_D (2 r) |v_n| v_n per unit length, buoyancy rho V g at the
centroid, no axial drag; the strip integrals use Gauss-Legendre quadrature.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from .._params import UVMSParams
from ..kinematics._rotations import smtrx

__all__ = [
    "SEGMENT_AXES",
    "LinkGeometry",
    "link_geometry",
    "rigid_body_mass",
    "body_mass_matrices",
    "segment_quadrature",
    "segment_points",
    "drag_quadrature",
    "RestoringWeights",
    "restoring_weights",
]

#: The unit axes of a link's two segments in its DH frame: segment 0 along z_i (the d_i
#: offset), segment 1 along x_i (the next row's a_i offset). Python constants, so that the
#: entry-wise evaluation drops their zeros at trace time.
SEGMENT_AXES = ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0))


class LinkGeometry(NamedTuple):
    """Cylinder segments of every link, in the link's DH frame.

    - `center`: (n, 2, 3) segment centroids (segment 0 along z_i, segment 1 along x_i).
    - `along`: (n, 2) the centroids' coordinates along their axes (center = along * axis).
    - `axis`: (n, 2, 3) unit axes (`SEGMENT_AXES`).
    - `length`: (n, 2) lengths, m.
    - `radius`: (n,) radii, m.
    """

    center: jnp.ndarray
    along: jnp.ndarray
    axis: jnp.ndarray
    length: jnp.ndarray
    radius: jnp.ndarray


def link_geometry(params: UVMSParams) -> LinkGeometry:
    """The two cylinder segments of each link from the DH table (NOTES.md)."""
    arm = params.arm
    d = jnp.asarray(arm.d)
    a_next = jnp.concatenate([jnp.asarray(arm.a)[1:], jnp.zeros((1,), d.dtype)])
    zero = jnp.zeros_like(d)
    c_d = jnp.stack([zero, zero, -0.5 * d], -1)
    c_a = jnp.stack([0.5 * a_next, zero, zero], -1)
    n = arm.n_joints
    axis = np.broadcast_to(np.asarray(SEGMENT_AXES), (n, 2, 3))
    return LinkGeometry(
        center=jnp.stack([c_d, c_a], 1),
        along=jnp.stack([-0.5 * d, 0.5 * a_next], -1),
        axis=jnp.asarray(axis, d.dtype),
        length=jnp.stack([jnp.abs(d), jnp.abs(a_next)], -1),
        radius=jnp.asarray(arm.link_radius),
    )


def rigid_body_mass(m, r_c, I_c):
    """6x6 rigid-body mass matrix about the body origin (Fossen's M_RB).

    **Arguments:** mass `m`, centre of gravity `r_c` (3,), inertia about it `I_c` (3, 3).
    **Returns:** [[m I, -m S(r_c)], [m S(r_c), I_c - m S(r_c)^2]].
    """
    S = smtrx(r_c)
    eye = jnp.eye(3, dtype=S.dtype)
    return jnp.block([[m * eye, -m * S], [m * S, I_c - m * S @ S]])


def segment_quadrature(geom: LinkGeometry, n_quad: int):
    """Gauss-Legendre points along every segment, as coordinates along its axis.

    **Returns:** ``(s, weights)``, each (n, 2, Q): the points are ``s * axis`` in the link
    frame (`SEGMENT_AXES`); the weights are in metres (summing to each segment's length).
    """
    xi, w = np.polynomial.legendre.leggauss(n_quad)
    half = 0.5 * geom.length[:, :, None]
    return geom.along[:, :, None] + half * xi, half * w


def segment_points(geom: LinkGeometry, n_quad: int):
    """`segment_quadrature`'s points as (n, 2, Q, 3) arrays in the link frame, and its weights."""
    s, w = segment_quadrature(geom, n_quad)
    return s[..., None] * geom.axis[:, :, None, :], w


def drag_quadrature(params: UVMSParams, geom: LinkGeometry):
    """The links' cross-flow drag points: `segment_quadrature` at ``params.n_quad`` points, each
    weight times 0.5 rho C_D (2 r) (the ``k`` of `_wrenches.cross_flow_drag`, kg/m).

    **Returns:** ``(s, k)``, each (n, 2, Q).
    """
    fl = params.fluid_params
    s, w = segment_quadrature(geom, params.n_quad)
    coef = 0.5 * fl.density * fl.drag_coefficient * 2.0 * geom.radius  # (n,)
    return s, coef[:, None, None] * w


def _g_matrix(p):
    """G(p) = [I, -S(p)]: velocity of a body point from the body twist, (..., 3, 6)."""
    eye = jnp.broadcast_to(jnp.eye(3, dtype=p.dtype), p.shape[:-1] + (3, 3))
    return jnp.concatenate([eye, -smtrx(p)], -1)


class BodyMasses(NamedTuple):
    """Constant body-frame matrices of all n + 1 bodies.

    - `rigid`: (n + 1, 6, 6) rigid-body mass matrices.
    - `added`: (n + 1, 6, 6) added-mass matrices (zero when the fluid is off).
    - `mass`: (n + 1,) body masses, kg; `volume`: (n + 1,) displaced volumes used for the
      links' buoyancy, m^3 (the vehicle's buoyancy is ``buoyancy_ratio * m g``).
    - `centroid`: (n + 1, 3) centre of gravity (= centre of buoyancy for the links).
    """

    rigid: jnp.ndarray
    added: jnp.ndarray
    mass: jnp.ndarray
    volume: jnp.ndarray
    centroid: jnp.ndarray

    def inertia(self):
        """M_b of every body, (n + 1, 6, 6): rigid body plus added mass (Eq. 12's M)."""
        return self.rigid + self.added


def body_mass_matrices(params: UVMSParams) -> BodyMasses:
    """Rigid-body and added-mass matrices of the vehicle and the links (Eq. 12's M).

    Vehicle: M_RB about the origin with CG r_g (Fossen) plus M_A = -diag(added_mass).
    Link segments: solid cylinders, axial inertia m r^2 / 2, normal m (3 r^2 + L^2) / 12;
    Morison added mass M_A = integral of m_a G(p)^T P_n G(p) dl with m_a = rho C_M pi r^2
    and P_n = I - e e^T the normal projector (exact for >= 2 Gauss-Legendre points).
    """
    veh, arm, fl = params.vehicle, params.arm, params.fluid_params
    geom = link_geometry(params)
    dtype = geom.length.dtype
    r = geom.radius[:, None]
    area = jnp.pi * r**2  # (n, 1)
    rho = arm.density if jnp.ndim(arm.density) == 0 else jnp.asarray(arm.density)[:, None]  # one or (n, 1)
    m_seg = rho * area * geom.length  # (n, 2)
    e = geom.axis
    eeT = e[..., :, None] * e[..., None, :]
    eye = jnp.eye(3, dtype=dtype)
    I_seg = (m_seg * (3 * r**2 + geom.length**2) / 12.0)[..., None, None] * (eye - eeT) + (m_seg * r**2 / 2.0)[..., None, None] * eeT
    S = smtrx(geom.center)
    m6 = m_seg[..., None, None]
    top = jnp.concatenate([m6 * eye, -m6 * S], -1)
    bot = jnp.concatenate([m6 * S, I_seg - m6 * S @ S], -1)
    M_links = jnp.concatenate([top, bot], -2).sum(1)  # (n, 6, 6)
    m_link = m_seg.sum(1)
    vol_link = (area * geom.length).sum(1)
    c_link = (m_seg[..., None] * geom.center).sum(1) / jnp.maximum(m_link, 1e-300)[:, None]

    I_v = jnp.diag(jnp.asarray(veh.inertia))
    M_veh = rigid_body_mass(veh.mass, jnp.asarray(veh.r_g), I_v)

    rigid = jnp.concatenate([M_veh[None], M_links], 0)
    mass = jnp.concatenate([jnp.reshape(veh.mass, (1,)), m_link])
    volume = jnp.concatenate([jnp.zeros((1,), dtype), vol_link])
    centroid = jnp.concatenate([jnp.asarray(veh.r_g)[None], c_link], 0)
    if params.fluid:
        pts, w = segment_points(geom, max(params.n_quad, 2))
        G = _g_matrix(pts)  # (n, 2, Q, 3, 6)
        Pn = (eye - eeT)[:, :, None]  # (n, 2, 1, 3, 3)
        m_a = fl.density * fl.added_mass_coefficient * area  # (n, 1)
        wq = (w * m_a[..., None])[..., None, None]
        A_links = (wq * jnp.swapaxes(G, -1, -2) @ Pn @ G).sum((1, 2))
        A_veh = -jnp.diag(jnp.asarray(veh.added_mass))
        added = jnp.concatenate([A_veh[None], A_links], 0)
    else:
        added = jnp.zeros_like(rigid)
    return BodyMasses(rigid=rigid, added=added, mass=mass, volume=volume, centroid=centroid)


class RestoringWeights(NamedTuple):
    """The magnitudes of gravity and buoyancy (N): the vehicle's `weight` W = m g and
    `buoyancy` B = (B / W) W (0 when the fluid is off), and each link's `net` weight
    (m - rho V) g, (n,), acting at its centroid (`BodyMasses.centroid`)."""

    weight: Any
    buoyancy: Any
    net: jnp.ndarray


def restoring_weights(params: UVMSParams, bm: BodyMasses) -> RestoringWeights:
    """`RestoringWeights` of the vehicle and the links (Eq. 12's g(eta), NOTES.md)."""
    veh, fl = params.vehicle, params.fluid_params
    g = fl.gravity
    weight = veh.mass * g
    rho = fl.density if params.fluid else 0.0
    return RestoringWeights(
        weight=weight,
        buoyancy=veh.buoyancy_ratio * weight if params.fluid else 0.0,
        net=(bm.mass[1:] - rho * bm.volume[1:]) * g,
    )
