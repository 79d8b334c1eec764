"""Multibody dynamics of the UVMS with hydrodynamics (Eqs. 12-19)."""

from ._bodies import BodyMasses, LinkGeometry, body_mass_matrices, link_geometry, rigid_body_mass
from ._multibody import (
    DYNAMICS_METHODS,
    BiasForces,
    DynamicsTerms,
    bias_forces,
    current_velocity,
    dynamics_terms,
    forward_dynamics,
    KinematicTerms,
    kinematic_terms,
    kinetic_energy,
    model_and_plant_terms,
    scale_terms,
    terms_from_kinematics,
    mass_matrix,
    plant_terms,
    potential_energy,
)
from ._recursive import BodyTerms, Frames, body_terms, frames, recursive_terms
