"""Multibody dynamics of the UVMS with hydrodynamics (Eqs. 12-19)."""

from ._bodies import BodyMasses, LinkGeometry, body_mass_matrices, link_geometry, rigid_body_mass
from ._multibody import (
    BiasForces,
    DynamicsTerms,
    bias_forces,
    current_velocity,
    dynamics_terms,
    forward_dynamics,
    kinetic_energy,
    mass_matrix,
    plant_terms,
    potential_energy,
)
