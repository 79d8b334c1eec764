"""An MJCF model of the UVMS generated from `UVMSParams`, for the MuJoCo comparison.

What is the same as uvms_jax (checked by `check_model`, to machine precision):

- generalised coordinates: qpos = zeta = [x, y, z, psi, q1..q6] for the paper's 4-DOF
  vehicle (slide x, slide y, slide z, then hinge z in one body, so the slides move along the
  earth axes and R = Rz(psi)); other subsets of (x, y, z, phi, theta, psi) are built as slides
  then hinges psi, theta, phi (R = Rz Ry Rx), with `qpos_index` mapping zeta to qpos;
- the world frame is the paper's NED earth frame: gravity is ``[0, 0, +g]``;
- the vehicle's mass, centre of gravity and inertia (an explicit ``<inertial>``);
- the arm: one body per DH frame i (``{i-1}_T_i = Rot_x(alpha) Trans_x(a) Rot_z(theta)
  Trans_z(d)`` at theta = theta_offset), a hinge about its z axis, and link i's two solid
  cylinders (along d_i on z_i ending at the frame origin, along the next row's a_i on x_i),
  density 2700: MuJoCo's solid-cylinder masses and inertias are those of
  `uvms_jax.dynamics._bodies.body_mass_matrices`, so the rigid-body mass matrix is the same;
- gravity and buoyancy: MuJoCo's fluid models add no buoyancy, so it is applied with
  ``gravcomp``: the vehicle ``buoyancy_ratio`` (B = W), each link rho_water / rho_link. For a
  link the centre of buoyancy is its centre of gravity, so this is exact; for the vehicle it
  acts at the CG, not at r_b, which changes nothing with roll and pitch fixed (4-DOF);
- the current is MuJoCo's ``wind`` (the velocity of the medium), ``[0.1, 0.1, 0]`` m/s;
- contacts off, integrator RK4, timestep 0.005 s, one motor (gear 1) per generalised
  coordinate: ``ctrl`` is tau_zeta.

What is *not* the same (the benchmark compares cost, not trajectories):

- hydrodynamics: MuJoCo's ellipsoid fluid model (``fluidshape="ellipsoid"``, water density
  1025.9, viscosity 1e-3 Pa s, i.e. about 0) instead of the Morison strip model (C_D 1.05,
  C_M 0.8). The blunt-drag coefficient is set to 0.5 C_D (MuJoCo's blunt drag is
  ``C rho A |v| v`` against Morison's ``0.5 C_D rho A |v| v``), lift terms off; the added mass
  is MuJoCo's potential-flow ellipsoid estimate, applied as a force;
- the vehicle hull is an ellipsoid geom whose volume is the displaced volume m / rho (the
  paper gives no hull shape); its linear damping is joint damping on the earth-frame slides
  (uvms_jax applies it in the body frame) and its quadratic drag comes from the fluid model;
- the model is the *nominal* plant: the 10 % uncertainty of Eq. (17) is a uniform scale and
  costs nothing.

Importing this module does not import MuJoCo; `build_model` does.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "FLUID_VISCOSITY",
    "qpos_index",
    "mjcf_from_params",
    "build_model",
    "check_model",
]

#: Dynamic viscosity of water, Pa s (about 0 for the ellipsoid model's viscous terms).
FLUID_VISCOSITY = 1.0e-3

#: Semi-axis ratios of the vehicle's hull ellipsoid (surge : sway : heave).
HULL_ASPECT = (1.0, 0.6, 0.55)

_TRANSLATIONS = ("x", "y", "z")
#: MJCF order of the rotational vehicle joints, giving R = Rz(psi) Ry(theta) Rx(phi).
_ROTATIONS = ("psi", "theta", "phi")
_AXIS = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1", "phi": "1 0 0", "theta": "0 1 0", "psi": "0 0 1"}


def _vec(x) -> str:
    return " ".join(f"{float(v):.17g}" for v in np.ravel(x))


def _rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rzyx(rpy):
    phi, theta, psi = (float(v) for v in rpy)
    cy, sy = math.cos(theta), math.sin(theta)
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rx = _rot_x(phi)
    return _rot_z(psi) @ ry @ rx


def _quat(R) -> np.ndarray:
    """Unit quaternion [w, x, y, z] of a rotation matrix (Shepperd)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    k = int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    return q if q[0] >= 0 else -q


def _vehicle_joint_order(vehicle_dofs) -> list[str]:
    dofs = tuple(vehicle_dofs)
    return [d for d in _TRANSLATIONS if d in dofs] + [d for d in _ROTATIONS if d in dofs]


def qpos_index(params) -> np.ndarray:
    """Index map with ``qpos[qpos_index(params)] = zeta`` (the identity for the 4-DOF vehicle).

    **Returns:** integer array of shape (N,).
    """
    order = _vehicle_joint_order(params.vehicle_dofs)
    veh = [order.index(name) for name in params.vehicle_dofs]
    nv = len(order)
    return np.asarray(veh + list(range(nv, nv + params.n_joints)), int)


def mjcf_from_params(params, *, timestep: float = 0.005, integrator: str = "RK4", current: bool = True) -> str:
    """MJCF text of the UVMS described by `params` (see the module docstring for the mapping).

    **Arguments:**
    - `params`: a `uvms_jax.UVMSParams` (concrete values; float32 or float64 leaves).
    - `timestep`: MuJoCo's step, s (the paper's solver step 0.005).
    - `integrator`: MuJoCo integrator name ("RK4" to match uvms_jax).
    - `current`: set the medium's velocity (``wind``) to the current of `params`.

    **Returns:** the MJCF string.
    """
    f = lambda x: np.asarray(x, dtype=np.float64)
    veh, arm, fl = params.vehicle, params.arm, params.fluid_params
    n = params.n_joints
    rho = float(f(fl.density)) if params.fluid else 0.0
    g = float(f(fl.gravity))
    mass = float(f(veh.mass))
    lin = f(veh.linear_damping)
    wind = f(fl.current) if (current and params.fluid) else np.zeros(3)
    blunt = 0.5 * float(f(fl.drag_coefficient))
    fluidcoef = f"{blunt:.6g} 0.25 1.5 0 0"  # blunt, slender, angular drag; Kutta, Magnus lift off

    # Vehicle: joints, inertial, hull ellipsoid of volume m / rho.
    lines = []
    damp_index = {"x": 0, "y": 1, "z": 2, "phi": 3, "theta": 4, "psi": 5}
    for name in _vehicle_joint_order(params.vehicle_dofs):
        kind = "slide" if name in _TRANSLATIONS else "hinge"
        lines.append(f'      <joint name="{name}" type="{kind}" axis="{_AXIS[name]}" damping="{-lin[damp_index[name]]:.17g}"/>')
    I_v = f(veh.inertia)
    lines.append(f'      <inertial pos="{_vec(f(veh.r_g))}" mass="{mass:.17g}" diaginertia="{_vec(I_v)}"/>')
    vol = mass / float(f(fl.density))
    scale = (vol / (4.0 / 3.0 * math.pi * float(np.prod(HULL_ASPECT)))) ** (1.0 / 3.0)
    hull = np.asarray(HULL_ASPECT) * scale
    lines.append(f'      <geom name="hull" type="ellipsoid" size="{_vec(hull)}" mass="0"/>')

    # Arm: body i = DH frame i at theta_i = theta_offset_i.
    alpha, a, d = f(arm.alpha), f(arm.a), f(arm.d)
    off, r = f(arm.theta_offset), f(arm.link_radius)
    a_next = np.concatenate([a[1:], [0.0]])
    R_base = _rzyx(f(arm.base_rpy))
    gravcomp_link = rho / float(f(arm.density))
    density = float(f(arm.density))
    indent = "      "
    closes = []
    for i in range(n):
        R_dh = _rot_x(alpha[i]) @ _rot_z(off[i])
        p_dh = np.array([a[i], -math.sin(alpha[i]) * d[i], math.cos(alpha[i]) * d[i]])
        if i == 0:
            p_dh = f(arm.base_position) + R_base @ p_dh
            R_dh = R_base @ R_dh
        lines.append(f'{indent}<body name="link{i + 1}" pos="{_vec(p_dh)}" quat="{_vec(_quat(R_dh))}" gravcomp="{gravcomp_link:.17g}">')
        indent += "  "
        lines.append(f'{indent}<joint name="q{i + 1}" type="hinge" axis="0 0 1"/>')
        if abs(d[i]) > 0:
            lines.append(
                f'{indent}<geom name="link{i + 1}_d" type="cylinder" size="{r[i]:.17g}" '
                f'fromto="0 0 {-d[i]:.17g} 0 0 0" density="{density:.17g}"/>'
            )
        if abs(a_next[i]) > 0:
            lines.append(
                f'{indent}<geom name="link{i + 1}_a" type="cylinder" size="{r[i]:.17g}" '
                f'fromto="0 0 0 {a_next[i]:.17g} 0 0" density="{density:.17g}"/>'
            )
        closes.append(indent[:-2] + "</body>")
    lines += closes[::-1]

    joints = [name for name in _vehicle_joint_order(params.vehicle_dofs)] + [f"q{i + 1}" for i in range(n)]
    motors = "\n".join(f'    <motor name="tau_{j}" joint="{j}" gear="1"/>' for j in joints)
    buoy = float(f(veh.buoyancy_ratio)) if params.fluid else 0.0
    fluid_shape = "ellipsoid" if params.fluid else "none"
    body = "\n".join(lines)
    return f"""<mujoco model="uvms_han2021">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep:.17g}" integrator="{integrator}" gravity="0 0 {g:.17g}"
          density="{rho:.17g}" viscosity="{FLUID_VISCOSITY if params.fluid else 0.0:.17g}" wind="{_vec(wind)}">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" fluidshape="{fluid_shape}" fluidcoef="{fluidcoef}"/>
  </default>
  <worldbody>
    <body name="vehicle" gravcomp="{buoy:.17g}">
{body}
    </body>
  </worldbody>
  <actuator>
{motors}
  </actuator>
</mujoco>
"""


def build_model(params, **kwargs):
    """Compile `mjcf_from_params(params, **kwargs)` into a ``mujoco.MjModel``."""
    import mujoco

    return mujoco.MjModel.from_xml_string(mjcf_from_params(params, **kwargs))


def check_model(params, zeta) -> dict:
    """Compare the MuJoCo model with uvms_jax at one configuration (zero velocity).

    Checks the end-effector position (frame n origin, no tool offset), the rigid-body mass
    matrix (uvms_jax with ``fluid=False``: MuJoCo's fluid added mass is a force, not part of
    qM) and the gravity-plus-buoyancy forces G_zeta (uvms_jax's nominal restoring term
    against MuJoCo's ``qfrc_bias - qfrc_gravcomp`` with the current off).

    **Arguments:** `params`: `UVMSParams`; `zeta`: (N,) configuration.
    **Returns:** ``{"ee_position", "mass_matrix", "restoring"}``: max relative errors.
    """
    import mujoco

    import uvms_jax as U

    zeta = np.asarray(zeta, np.float64)
    m = build_model(params, current=False)
    dat = mujoco.MjData(m)
    idx = qpos_index(params)
    dat.qpos[idx] = zeta
    mujoco.mj_forward(m, dat)
    M_mj = np.zeros((m.nv, m.nv))
    if hasattr(dat, "qM"):  # older MuJoCo: mj_fullM(m, dst, qM)
        mujoco.mj_fullM(m, M_mj, dat.qM)
    else:  # MuJoCo 4.x: mj_fullM(m, d, dst)
        mujoco.mj_fullM(m, dat, M_mj)
    M_mj = M_mj[np.ix_(idx, idx)]
    G_mj = (dat.qfrc_bias - dat.qfrc_gravcomp)[idx]
    p_mj = dat.xpos[m.body(f"link{params.n_joints}").id]

    rigid = params.replace(fluid=False)
    M_ref = np.asarray(U.mass_matrix(rigid, zeta))
    G_ref = np.asarray(U.bias_forces(params, zeta, np.zeros_like(zeta)).restoring)
    kin = U.forward_kinematics(params, zeta)
    p_ref = np.asarray(kin.I_p_i[-1])

    rel = lambda x, y: float(np.max(np.abs(x - y)) / max(np.max(np.abs(y)), 1e-300))
    return {"ee_position": rel(p_mj, p_ref), "mass_matrix": rel(M_mj, M_ref), "restoring": rel(G_mj, G_ref)}
