"""Multibody dynamics of the UVMS with hydrodynamics (Eqs. 12-19).

The body-level terms (Kirchhoff Coriolis, vehicle damping, cross-flow drag, restoring
forces, current, uncertainty scaling) are written once (`_wrenches`); `_multibody` projects
them in array form, `_recursive` entry by entry (`uvms_jax._evaluation`). The true plant's
joint stops are `_limits`.
"""

from .._evaluation import (
    AUTO_BATCH,
    BATCH_MODES,
    DYNAMICS_METHODS,
    batch_mesh,
    batch_mode,
    batched_like,
    calls_lapack,
    is_recursive,
    over_batch,
    place_on_mesh,
    resolve_method,
    sharded_over_batch,
    with_evaluation,
)
from ._bodies import SEGMENT_AXES, BodyMasses, LinkGeometry, body_mass_matrices, link_geometry, rigid_body_mass
from ._limits import (
    LIMIT_FREQUENCY_RATIO,
    JointLimitMetrics,
    JointLimits,
    joint_limit_columns,
    joint_limit_metrics,
    joint_limit_torque,
    joint_limits,
    limit_flags,
    limit_gains,
    penetration,
    penetration_bound,
    plant_limit_torque,
    validate_joint_limits,
)
from ._multibody import (
    BiasForces,
    DynamicsTerms,
    KinematicTerms,
    ModelOps,
    bias_forces,
    current_velocity,
    dynamics_terms,
    forward_dynamics,
    kinematic_terms,
    kinetic_energy,
    mass_matrix,
    model_and_plant_ops,
    model_and_plant_terms,
    plant_terms,
    potential_energy,
    scale_terms,
    terms_from_kinematics,
)
from .prescribed import (
    JointMotion,
    PrescribedResult,
    prescribed_accelerations,
    prescribed_rollout,
    prescribed_vector_field,
    vehicle_acceleration,
)
