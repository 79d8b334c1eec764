"""UVMS dynamics in the earth-fixed generalised coordinates (Eqs. 12-19).

The vehicle and the n links form one multibody system. Each body b has a constant
body-frame mass matrix M_b (rigid body plus added mass) and a body Jacobian J_b(zeta) with
V_b = J_b zeta_dot (`body_jacobians`). Projecting the Newton-Euler (Kirchhoff) equations of
every body onto zeta (Kane's method) gives Eq. (13):

    M_zeta(zeta) zeta_ddot + C_zeta zeta_dot + D_zeta zeta_dot + G_zeta(zeta) + tau_zeta,d = tau_zeta

with

- M_zeta = sum_b J_b^T M_b J_b,
- C_zeta zeta_dot = sum_b J_b^T (M_b J_b_dot zeta_dot + V_b x* (M_b V_b)) (rigid-body plus
  added-mass Coriolis/centripetal terms; ``x*`` is the wrench cross product
  [w x f; v x f + w x m], Fossen's m2c), J_b_dot zeta_dot by forward-mode differentiation,
- D_zeta zeta_dot = -sum_b J_b^T W_drag,b (vehicle linear and quadratic damping, Morison
  cross-flow drag of the links),
- G_zeta = -sum_b J_b^T W_restoring,b (gravity and buoyancy, Fossen's gvect for the vehicle).

Current (Eqs. 14-16): the plant evaluates C and D at the relative velocity
zeta_dot_c = zeta_dot - v_c (Eq. 15). Uncertainty (Eq. 17, NOTES.md): the true plant scales
M, C, D and G of this nominal model by ``params.uncertainty``; the controller's model
(the hats) is the nominal one without current.

Two evaluations of the same model, selected by the model's static field
``params.evaluation`` (read through the one predicate `uvms_jax._evaluation.is_recursive`):

- ``"jacobian"`` (default): every body Jacobian J_b as an array, J_b_dot by forward-mode AD
  (`kinematic_terms`, `terms_from_kinematics`); few, larger XLA kernels, the faster form
  for one state.
- ``"recursive"``: the outward recursion of `_recursive`, entry by entry with the
  structural zeros dropped; about a thousand tiny kernels (slow for one state on CPU) that
  ``vmap`` turns into contiguous loops over the batch, the faster form for batches (see
  the README's benchmarks). Both agree to rounding.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .. import _scalar as S
from .._evaluation import DYNAMICS_METHODS, is_recursive
from .._linalg import einsum, mv
from .._params import UVMSParams, check_state
from .._vec import ARRAY
from ..kinematics._entries import apply
from ..kinematics._forward import body_jacobians, forward_kinematics
from . import _wrenches as wr
from ._bodies import BodyMasses, body_mass_matrices, drag_quadrature, link_geometry, restoring_weights
from ._limits import plant_limit_torque
from ._recursive import BodyTerms, model_and_plant_body_terms, recursive_terms
from ._wrenches import current_entries

__all__ = [
    "BiasForces",
    "DynamicsTerms",
    "current_velocity",
    "mass_matrix",
    "bias_forces",
    "dynamics_terms",
    "KinematicTerms",
    "kinematic_terms",
    "terms_from_kinematics",
    "scale_terms",
    "model_and_plant_terms",
    "plant_terms",
    "forward_dynamics",
    "kinetic_energy",
    "potential_energy",
    "DYNAMICS_METHODS",
    "ModelOps",
    "model_and_plant_ops",
]


def _to_arrays(bt: BodyTerms, like) -> DynamicsTerms:
    """`DynamicsTerms` arrays from the entries of a `BodyTerms`."""
    e = like[0]
    return DynamicsTerms(
        S.stack(S.full_matrix(bt.M), e),
        BiasForces(S.stack(bt.coriolis, e), S.stack(bt.damping, e), S.stack(bt.restoring, e)),
    )


class BiasForces(NamedTuple):
    """The velocity and configuration dependent terms of Eq. (13), each shape (N,).

    - `coriolis`: C_zeta(zeta, zeta_dot) zeta_dot (rigid body and added mass).
    - `damping`: D_zeta(zeta, zeta_dot) zeta_dot (vehicle damping, link drag).
    - `restoring`: G_zeta(zeta) (gravity and buoyancy).
    """

    coriolis: jnp.ndarray
    damping: jnp.ndarray
    restoring: jnp.ndarray

    def total(self):
        return self.coriolis + self.damping + self.restoring


class DynamicsTerms(NamedTuple):
    """M_zeta (N, N) and the `BiasForces` from one kinematics pass."""

    mass_matrix: jnp.ndarray
    bias: BiasForces


def current_velocity(params: UVMSParams, dtype=None):
    """Generalised current velocity v_c of Eq. (14), shape (N,).

    The earth-fixed current [v_cx, v_cy, v_cz] enters the free translational vehicle
    coordinates; rotations and joints get zero (irrotational current, Remark 2).
    """
    vc = jnp.asarray(params.fluid_params.current, dtype)
    return S.stack(current_entries(params, vc), vc[0])


def _project_mass(J_b, Mb):
    """M_zeta = sum_b J_b^T M_b J_b from the body Jacobians (n+1, 6, N) and masses (n+1, 6, 6)."""
    return einsum("kai,kaj->ij", J_b, einsum("kab,kbj->kaj", Mb, J_b))


def mass_matrix(params: UVMSParams, zeta):
    """Inertia matrix M_zeta(zeta) = J^T M J of Eq. (13), rigid body plus added mass.

    **Arguments:** `params`: `UVMSParams`; `zeta`: (N,). **Returns:** (N, N), symmetric
    positive definite.
    """
    check_state(params, "zeta", zeta)
    _, J_b = body_jacobians(params, forward_kinematics(params, zeta))
    return _project_mass(J_b, body_mass_matrices(params).inertia())


def _drag_wrenches(params, V_r):
    """Body-frame damping wrenches (acting on the bodies) for relative twists V_r (n+1, 6):
    `vehicle_damping` and the links' `cross_flow_drag` at all quadrature points at once."""
    veh = params.vehicle
    W_veh = wr.vehicle_damping(jnp.asarray(veh.linear_damping), jnp.asarray(veh.quadratic_damping), V_r[0], ARRAY)
    if not params.fluid:
        return jnp.concatenate([W_veh[None], jnp.zeros_like(V_r[1:])], 0)
    geom = link_geometry(params)
    s, k = drag_quadrature(params, geom)  # (n, 2, Q) each
    e = geom.axis[:, :, None, :]
    f, m = wr.cross_flow_drag(V_r[1:, None, None, :], s[..., None] * e, e, k, ARRAY)
    W_links = jnp.concatenate([f.sum((1, 2)), m.sum((1, 2))], -1)
    return jnp.concatenate([W_veh[None], W_links], 0)


def _restoring_wrenches(params, bm, I_R_b):
    """Body-frame gravity + buoyancy wrenches (n+1, 6): `gvect` for the vehicle,
    `link_restoring` for the links."""
    veh = params.vehicle
    rw = restoring_weights(params, bm)
    down_b = I_R_b[:, 2, :]  # the earth z axis (NED: down) in each body frame
    W_veh = wr.gvect(rw.weight, rw.buoyancy, jnp.asarray(veh.r_g), jnp.asarray(veh.r_b), down_b[0], ARRAY)
    W_links = wr.link_restoring(rw.net, bm.centroid[1:], down_b[1:], ARRAY)
    return jnp.concatenate([W_veh[None], W_links], 0)


class KinematicTerms(NamedTuple):
    """One kinematics pass: frames, body Jacobians J_b (n+1, 6, N) and their time derivative
    J_b_dot along zeta_dot (forward-mode AD), shared by every velocity-dependent term."""

    kin: Any
    I_R_b: jnp.ndarray
    J_b: jnp.ndarray
    J_b_dot: jnp.ndarray


def kinematic_terms(params: UVMSParams, zeta, zeta_dot) -> KinematicTerms:
    """Frames, body Jacobians and J_b_dot = dJ_b/dzeta . zeta_dot in one pass."""

    def jac(z):
        kin = forward_kinematics(params, z)
        I_R_b, J_b = body_jacobians(params, kin)
        return J_b, (kin, I_R_b)

    J_b, J_b_dot, (kin, I_R_b) = jax.jvp(jac, (zeta,), (zeta_dot,), has_aux=True)
    return KinematicTerms(kin, I_R_b, J_b, J_b_dot)


def terms_from_kinematics(params: UVMSParams, kt: KinematicTerms, w, bm: BodyMasses | None = None) -> DynamicsTerms:
    """M_zeta and the bias terms evaluated with generalised velocity `w` (Eq. 13 or 15).

    The body Jacobians do not depend on the vehicle position, so J_b_dot along zeta_dot
    applied to w = zeta_dot - v_c equals J_b_dot along w applied to w: one kinematics pass
    serves both the nominal model (w = zeta_dot) and the plant in the current (Eq. 15).
    """
    bm = body_mass_matrices(params) if bm is None else bm
    J_b = kt.J_b
    V = mv(J_b, w)
    a_b = mv(kt.J_b_dot, w)
    Mb = bm.inertia()
    M = _project_mass(J_b, Mb)
    MV = mv(Mb, V)
    P_cor = mv(Mb, a_b) + wr.m2c_wrench(V, MV, ARRAY)
    # One projection J_b^T (...) for the three wrenches, kept apart for the BiasForces.
    W = jnp.stack([P_cor, -_drag_wrenches(params, V), -_restoring_wrenches(params, bm, kt.I_R_b)])
    cor, dmp, rst = einsum("kai,cka->ci", J_b, W)
    return DynamicsTerms(M, BiasForces(cor, dmp, rst))


def dynamics_terms(params: UVMSParams, zeta, zeta_dot, *, current: bool = False) -> DynamicsTerms:
    """M_zeta and the bias terms of Eq. (13) (or Eq. 15 with ``current=True``) in one pass.

    **Arguments:**
    - `params`: `UVMSParams`; `zeta`, `zeta_dot`: (N,).
    - `current`: evaluate C and D at the current-relative velocity zeta_dot - v_c (Eq. 15).

    Evaluated as ``params.evaluation`` says (module docstring).

    **Returns:** `DynamicsTerms` of the nominal model (no uncertainty scaling).
    """
    check_state(params, "zeta", zeta)
    check_state(params, "zeta_dot", zeta_dot)
    if is_recursive(params):
        zeta_dot = jnp.asarray(zeta_dot)
        return _to_arrays(recursive_terms(params, zeta, zeta_dot, current=current), zeta_dot)
    kt = kinematic_terms(params, zeta, zeta_dot)
    w = zeta_dot - current_velocity(params, zeta_dot.dtype) if current else zeta_dot
    return terms_from_kinematics(params, kt, w)


def scale_terms(params: UVMSParams, t: DynamicsTerms) -> DynamicsTerms:
    """The true plant's terms from the nominal ones: M, C, D, G times the uncertainty scales
    (Eq. 17, NOTES.md; `_wrenches.scale_terms`)."""
    M, cor, dmp, rst = wr.scale_terms(params.uncertainty, t.mass_matrix, *t.bias)
    return DynamicsTerms(M, BiasForces(cor, dmp, rst))


def model_and_plant_terms(model: UVMSParams, plant: UVMSParams, zeta, zeta_dot):
    """The controller's nominal terms and the true plant's terms at the same state, from one
    kinematics pass (the plant must share the model's kinematic parameters: DH table, base
    pose and vehicle dofs, and its evaluation).

    **Returns:** ``(nominal, true)`` `DynamicsTerms`.
    """
    check_state(model, "zeta", zeta)
    check_state(model, "zeta_dot", zeta_dot)
    if _recursive_pair(model, plant):
        zeta_dot = jnp.asarray(zeta_dot)
        nom, tru = model_and_plant_body_terms(model, plant, zeta, zeta_dot)
        return _to_arrays(nom, zeta_dot), _to_arrays(tru, zeta_dot)
    kt = kinematic_terms(model, zeta, zeta_dot)
    nom = terms_from_kinematics(model, kt, zeta_dot)
    tru = terms_from_kinematics(plant, kt, zeta_dot - current_velocity(plant, zeta_dot.dtype))
    return nom, scale_terms(plant, tru)


def bias_forces(params: UVMSParams, zeta, zeta_dot, *, current: bool = False) -> BiasForces:
    """C_zeta zeta_dot, D_zeta zeta_dot and G_zeta of Eq. (13) (Eq. 15 with ``current=True``).

    **Returns:** `BiasForces`, each (N,).
    """
    return dynamics_terms(params, zeta, zeta_dot, current=current).bias


def plant_terms(params: UVMSParams, zeta, zeta_dot, *, true_plant: bool = True) -> DynamicsTerms:
    """The true plant of Eq. (17) (``true_plant=True``) or the controller's nominal model.

    True plant: M, C, D, G of the nominal model each scaled by ``params.uncertainty``
    (Delta X = (scale - 1) X, NOTES.md), C and D at the current-relative velocity (Eq. 15).
    Nominal model (the hats of Eq. 19): no scaling, no current. The joint stops
    (``params.joint_limits``) are no term of Eq. 13 and are not here: `forward_dynamics`
    and `model_and_plant_ops` add their torque to the true plant.
    """
    if not true_plant:
        return dynamics_terms(params, zeta, zeta_dot, current=False)
    return scale_terms(params, dynamics_terms(params, zeta, zeta_dot, current=True))


class ModelOps(NamedTuple):
    """A model's M_zeta and bias of Eq. (13) as the two operations a closed loop needs,
    whatever the evaluation that produced them.

    - `mul(x)`: M_zeta x.
    - `accel(f)`: M_zeta^-1 (f - C zeta_dot - D zeta_dot - G); ``accel(None)`` is
      -M_zeta^-1 (C zeta_dot + D zeta_dot + G), i.e. F of Eq. (19) for the nominal model.
    """

    mul: Any
    accel: Any


def _array_ops(t: DynamicsTerms) -> ModelOps:
    """`ModelOps` of array terms: LU solves."""
    M, b = t.mass_matrix, t.bias.total()

    def accel(f):
        return -jnp.linalg.solve(M, b) if f is None else jnp.linalg.solve(M, f - b)

    return ModelOps(mul=lambda x: mv(M, x), accel=accel)


def _entry_ops(t: BodyTerms, like) -> ModelOps:
    """`ModelOps` of entry-wise terms: unrolled Cholesky solves, M never stacked into an
    array; the results are arrays of `like`'s dtype."""
    n = len(t.M)
    chol, b = S.cholesky(t.M), t.total()

    def accel(f):
        rhs = tuple(S.neg(x) for x in b) if f is None else S.vsub(S.unstack(f, n), b)
        return S.stack(S.cho_solve(chol, rhs), like)

    return ModelOps(mul=lambda x: S.stack(S.sym_mv(t.M, S.unstack(x, n)), like), accel=accel)


def with_joint_limits(ops: ModelOps, plant: UVMSParams, zeta, zeta_dot) -> ModelOps:
    """The true plant's `ModelOps` with its joint stops (`_limits`): ``accel(f)`` solves with
    f + tau_lim (``accel(None)`` with tau_lim alone); unchanged when ``plant.joint_limits``
    is None."""
    tau_lim = plant_limit_torque(plant, zeta, zeta_dot)
    if tau_lim is None:
        return ops
    accel = ops.accel
    return ops._replace(accel=lambda f: accel(tau_lim if f is None else f + tau_lim))


def _recursive_pair(model: UVMSParams, plant: UVMSParams) -> bool:
    """`is_recursive` of a model and its plant, which are evaluated in one form."""
    if model.evaluation != plant.evaluation:
        raise ValueError(
            f"model.evaluation = {model.evaluation!r}, plant.evaluation = {plant.evaluation!r}: the model and its plant are evaluated in one form; set both"
        )
    return is_recursive(model)


def _plant_ops(params: UVMSParams, zeta, zeta_dot, *, true_plant: bool) -> ModelOps:
    """`ModelOps` of the true plant (Eq. 17, with its joint stops) or of the nominal model
    (Eq. 13, ``true_plant=False``) at one state, in the evaluation ``params.evaluation``."""
    if is_recursive(params):
        t = recursive_terms(params, zeta, zeta_dot, current=true_plant, scaled=true_plant)
        ops = _entry_ops(t, jnp.asarray(zeta_dot)[0])
    else:
        ops = _array_ops(plant_terms(params, zeta, zeta_dot, true_plant=true_plant))
    return with_joint_limits(ops, params, zeta, zeta_dot) if true_plant else ops


def model_and_plant_ops(model: UVMSParams, plant: UVMSParams, zeta, zeta_dot, zeta_m=None, zeta_dot_m=None):
    """The controller's nominal model at the measured state (`zeta_m`, `zeta_dot_m`; the
    true state when None) and the true plant (Eq. 17: current, uncertainty scales, joint
    stops of ``plant.joint_limits``) at the true state, as `ModelOps`, in the evaluation of
    ``model.evaluation`` (the plant's must be the same):

    - "jacobian": `model_and_plant_terms` (one kinematics pass when the state
      is measured exactly) and LU solves;
    - "recursive": the entry-wise recursion and unrolled Cholesky solves; M is
      never stacked into an array.

    **Returns:** ``(nominal, true)`` `ModelOps`.
    """
    recursive = _recursive_pair(model, plant)
    if zeta_m is not None:  # measured state: one pass each
        nom = _plant_ops(model, zeta_m, zeta_dot_m, true_plant=False)
        return nom, _plant_ops(plant, zeta, zeta_dot, true_plant=True)
    if recursive:
        like = jnp.asarray(zeta_dot)[0]
        nom, tru = model_and_plant_body_terms(model, plant, zeta, zeta_dot)
        return _entry_ops(nom, like), with_joint_limits(_entry_ops(tru, like), plant, zeta, zeta_dot)
    nom, tru = model_and_plant_terms(model, plant, zeta, zeta_dot)
    return _array_ops(nom), with_joint_limits(_array_ops(tru), plant, zeta, zeta_dot)


def forward_dynamics(params: UVMSParams, zeta, zeta_dot, tau_zeta, tau_disturbance=None, *, true_plant: bool = True):
    """zeta_ddot from Eq. (17) (true plant) or Eq. (13) (nominal, ``true_plant=False``).

    **Arguments:**
    - `params`; `zeta`, `zeta_dot`: (N,).
    - `tau_zeta`: generalised input tau_zeta = J^T tau, (N,).
    - `tau_disturbance`: tau_zeta,d, (N,) (default zero).

    Evaluated as ``params.evaluation`` says: "jacobian" (LAPACK solve) or "recursive"
    (unrolled Cholesky solve); see the module docstring.

    **Returns:** zeta_ddot = M_zeta^-1 (tau_zeta - tau_zeta,d - C zeta_dot - D zeta_dot - G), (N,)
    (`ModelOps.accel`), plus the joint stops' tau_lim in the true plant when
    ``params.joint_limits`` is set.
    """
    for name, x in (("zeta", zeta), ("zeta_dot", zeta_dot), ("tau_zeta", tau_zeta), ("tau_disturbance", tau_disturbance)):
        if x is not None:
            check_state(params, name, x)
    f = jnp.asarray(tau_zeta)
    if tau_disturbance is not None:
        f = f - tau_disturbance
    return _plant_ops(params, zeta, zeta_dot, true_plant=true_plant).accel(f)


def kinetic_energy(params: UVMSParams, zeta, zeta_dot):
    """Kinetic energy 0.5 zeta_dot^T M_zeta zeta_dot (rigid body plus added mass), J."""
    check_state(params, "zeta", zeta)
    check_state(params, "zeta_dot", zeta_dot)
    return 0.5 * zeta_dot @ mass_matrix(params, zeta) @ zeta_dot


def potential_energy(params: UVMSParams, zeta):
    """Potential energy of gravity and buoyancy (G_zeta = dU/dzeta), J. NED: z down."""
    check_state(params, "zeta", zeta)
    kin = forward_kinematics(params, zeta)
    bm = body_mass_matrices(params)
    veh = params.vehicle
    rw = restoring_weights(params, bm)
    vehicle = (kin.I_R_v, kin.eta[:3])
    z_g = apply(vehicle, ARRAY.vector(veh.r_g), ARRAY)[2]
    z_b = apply(vehicle, ARRAY.vector(veh.r_b), ARRAY)[2]
    c_I = apply((kin.I_R_i, kin.I_p_i), bm.centroid[1:], ARRAY)  # the links' centroids, earth frame
    return -rw.weight * z_g + rw.buoyancy * z_b - jnp.sum(rw.net * c_I[:, 2])
