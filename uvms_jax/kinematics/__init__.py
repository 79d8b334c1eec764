"""Kinematics of the UVMS: rotations (Eqs. 3, 4, A7, A12), forward kinematics and Jacobians
(Appendix A), and the closed-loop inverse kinematics (Eqs. 8-11)."""

from ._clik import (
    CLIK_METHODS,
    PAPER_Q0_GUESS,
    PAPER_X_E0,
    ClikGains,
    TrajectoryParams,
    clik_acceleration,
    clik_velocity,
    damped_pinv,
    desired_pose,
    desired_rates,
    paper_clik_gains,
    paper_trajectory,
    solve_ik,
    validate_clik_gains,
    validate_trajectory,
)
from ._forward import (
    ArmKinematics,
    UVMSKinematics,
    arm_forward_kinematics,
    body_jacobians,
    ee_jacobian,
    ee_jacobian_euler,
    ee_pose,
    eta_from_zeta,
    forward_kinematics,
    k_ee,
    selection_matrix,
)
from ._rotations import (
    euler_from_rotation,
    j1,
    j2,
    j3,
    quat_from_euler,
    quat_from_rotation,
    quaternion_error,
    rzyx,
    smtrx,
    tzyx,
)
