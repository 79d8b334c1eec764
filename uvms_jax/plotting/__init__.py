"""Figures of Section 4 from recorded rollouts (NumPy in, PNG out).

Import this subpackage explicitly (``from uvms_jax.plotting import plot_all``): it imports
matplotlib, which ``import uvms_jax`` never does.
"""

from .animation import ANIMATION_SUFFIXES, animate, animation_frames
from .figures import (
    ACTUATOR_FIGURE_FILES,
    CASE_COLORS,
    CASE_LABELS,
    FIGURE_FILES,
    fig_adaptive,
    fig_disturbance,
    fig_disturbance_error,
    fig_ee_error,
    fig_ee_path_3d,
    fig_ee_pose,
    fig_joint_error,
    fig_joint_torque,
    fig_motor_torque,
    fig_sigma_min,
    fig_thrust,
    fig_vehicle_error,
    fig_vehicle_input,
    fig_vehicle_pose,
    plot_actuators,
    plot_all,
    save_figure,
)

__all__ = [
    "ANIMATION_SUFFIXES",
    "animate",
    "animation_frames",
    "ACTUATOR_FIGURE_FILES",
    "fig_motor_torque",
    "fig_thrust",
    "plot_actuators",
    "CASE_COLORS",
    "CASE_LABELS",
    "FIGURE_FILES",
    "fig_adaptive",
    "fig_disturbance",
    "fig_disturbance_error",
    "fig_ee_error",
    "fig_ee_path_3d",
    "fig_ee_pose",
    "fig_joint_error",
    "fig_joint_torque",
    "fig_sigma_min",
    "fig_vehicle_error",
    "fig_vehicle_input",
    "fig_vehicle_pose",
    "plot_all",
    "save_figure",
]
