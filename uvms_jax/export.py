"""The UVMS of a `uvms_jax.UVMSParams` as a MuJoCo model (MJCF) or a URDF.

`to_mjcf(params)` writes the same multibody system in MuJoCo's conventions; where it is the
same as uvms_jax it is so to rounding (the tests compare MuJoCo's mass matrix, restoring
forces and end-effector position with the package's at random configurations):

- generalised coordinates: ``qpos[qpos_index(params)] = zeta``. The vehicle's free
  coordinates are slides x, y, z along the earth axes, then hinges psi, theta, phi (each
  present only if it is in ``params.vehicle_dofs``), so that R = Rz(psi) Ry(theta) Rx(phi)
  as in `uvms_jax.kinematics.rzyx`; then one hinge per arm joint;
- the world frame is the paper's NED earth frame: gravity is ``[0, 0, +g]``;
- the vehicle's mass, centre of gravity and inertia about it (explicit ``<inertial>``);
- the arm: one body per modified DH frame i (``{i-1}_T_i = Rot_x(alpha) Trans_x(a)
  Rot_z(theta) Trans_z(d)`` at theta = theta_offset, the base mount folded into the first),
  a hinge about its z axis, and link i's two solid cylinders (along d_i on z_i ending at the
  frame origin, along the next row's a_i on x_i) of the link's density (one for all links
  or one per link): MuJoCo's solid-cylinder masses and inertias are those of
  `uvms_jax.dynamics.body_mass_matrices`; a site ``end_effector`` at the tool offset;
- gravity and buoyancy: MuJoCo's fluid models add no buoyancy, so it is applied with
  ``gravcomp`` (a force of gravcomp m g against gravity at the body's centre of mass). A
  link's centre of buoyancy is its centre of gravity: gravcomp = rho_water / rho_link. The
  vehicle's buoyancy B acts at r_b: when r_b differs from r_g the vehicle's mass is split
  between the vehicle body and a welded body ``buoyancy`` at r_b carrying all of B (its
  gravcomp), with the vehicle body's centre of mass and inertia chosen so that the two
  together have the vehicle's mass, r_g and inertia;
- the current is MuJoCo's ``wind`` (the velocity of the medium); the joint stops of
  ``params.joint_limits`` as the hinges' ``range`` (MuJoCo's soft limit, not the same law);
- contacts off, one motor (gear 1) per generalised coordinate: ``ctrl`` is tau_zeta.

What is *not* the same (MuJoCo has no Morison strip model):

- hydrodynamics: MuJoCo's ellipsoid fluid model (``fluidshape="ellipsoid"``) with blunt-drag
  coefficient 0.5 C_D (MuJoCo's blunt drag is ``C rho A |v| v`` against Morison's
  ``0.5 C_D rho A |v| v``), lift terms off, viscosity `FLUID_VISCOSITY`; the added mass is
  MuJoCo's potential-flow ellipsoid estimate, applied as a force (not part of ``qM``);
- the vehicle hull is an ellipsoid geom (`HULL_ASPECT`) whose volume is the displaced
  volume m / rho (the parameters give no hull shape); the vehicle's linear damping is joint
  damping on the earth-frame coordinates (uvms_jax applies it in the body frame), its
  quadratic drag comes from the fluid model and its added mass from the ellipsoid;
- the model is the *nominal* plant: `uvms_jax.UncertaintyParams` is not applied.

`to_urdf(params)` writes the rigid multibody system only (URDF has no fluid): the vehicle's
free coordinates as a chain of massless links joined by prismatic and revolute joints, the
vehicle link, and the arm's links with the same inertias as the MJCF.

Neither function imports MuJoCo.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FLUID_VISCOSITY", "HULL_ASPECT", "qpos_index", "to_mjcf", "to_urdf"]

#: Dynamic viscosity of water written into the MJCF, Pa s (about 0 for the ellipsoid model's viscous terms).
FLUID_VISCOSITY = 1.0e-3

#: Semi-axis ratios of the vehicle's hull ellipsoid (surge : sway : heave).
HULL_ASPECT = (1.0, 0.6, 0.55)

_TRANSLATIONS = ("x", "y", "z")
#: Order of the rotational vehicle joints in the exported chain, giving R = Rz(psi) Ry(theta) Rx(phi).
_ROTATIONS = ("psi", "theta", "phi")
_AXIS = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1", "phi": "1 0 0", "theta": "0 1 0", "psi": "0 0 1"}
_DAMP_INDEX = {"x": 0, "y": 1, "z": 2, "phi": 3, "theta": 4, "psi": 5}


def _f(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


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
    return _rot_z(psi) @ ry @ _rot_x(phi)


def _rpy(R) -> np.ndarray:
    """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll) (URDF's convention)."""
    R = np.asarray(R, float)
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    return np.array([math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])])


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
    """Index map with ``qpos[qpos_index(params)] = zeta`` (and the same for ``qvel``, ``qfrc``,
    ``ctrl``): the identity when the vehicle's free coordinates are translations and psi only.

    **Returns:** integer array of shape (N,).
    """
    order = _vehicle_joint_order(params.vehicle_dofs)
    veh = [order.index(name) for name in params.vehicle_dofs]
    nv = len(order)
    return np.asarray(veh + list(range(nv, nv + params.n_joints)), int)


def _per_link(x, n: int, name: str) -> np.ndarray:
    x = _f(x)
    if x.ndim == 0:
        return np.full(n, float(x))
    if x.shape != (n,):
        raise ValueError(f"arm.{name} has shape {x.shape}: expected () or ({n},)")
    return x


def _joint_range(joint_range, n: int, params=None):
    """(lower, upper) arrays of shape (n,) from None (``params.joint_limits`` if set), False
    (no range), a (lower, upper) pair or any object with ``q_min`` and ``q_max``
    (`uvms_jax.dynamics.JointLimits`)."""
    if joint_range is None:
        joint_range = getattr(params, "joint_limits", None)
    if joint_range is None or joint_range is False:
        return None
    if hasattr(joint_range, "q_min"):
        lo, hi = joint_range.q_min, joint_range.q_max
    else:
        lo, hi = joint_range
    lo, hi = np.broadcast_to(_f(lo), (n,)), np.broadcast_to(_f(hi), (n,))
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise ValueError(f"joint_range: need finite lower < upper for every joint, got {lo.tolist()} and {hi.tolist()}")
    return lo, hi


def _arm_frames(params):
    """Each DH frame's pose in its parent's frame at q = 0, link 1's in the vehicle frame."""
    arm = params.arm
    alpha, a, d, off = _f(arm.alpha), _f(arm.a), _f(arm.d), _f(arm.theta_offset)
    R_base = _rzyx(_f(arm.base_rpy))
    frames = []
    for i in range(params.n_joints):
        R = _rot_x(alpha[i]) @ _rot_z(off[i])
        p = np.array([a[i], -math.sin(alpha[i]) * d[i], math.cos(alpha[i]) * d[i]])
        if i == 0:
            p, R = _f(arm.base_position) + R_base @ p, R_base @ R
        frames.append((R, p))
    return frames


#: The shortest link segment written (m): twice MuJoCo's mjMINVAL for a geom's fromto.
MIN_SEGMENT = 2e-15


def _segments(params):
    """Link i's cylinder segments in its DH frame: (tag, from, to) for each segment whose length
    is more than 4 eps times the link's length and more than `MIN_SEGMENT`. A shorter one (a
    zero offset that a conversion left at 1e-17 m) holds less than 4 eps of the link's mass
    (or under 2e-15 m of it), and MuJoCo refuses a cylinder whose end points lie closer than
    its mjMINVAL = 1e-15 m."""
    d, a = _f(params.arm.d), _f(params.arm.a)
    a_next = np.concatenate([a[1:], [0.0]])
    segs = []
    for i in range(params.n_joints):
        s = []
        tiny = max(4.0 * np.finfo(np.float64).eps * (abs(d[i]) + abs(a_next[i])), MIN_SEGMENT)
        if abs(d[i]) > tiny:
            s.append(("d", np.array([0.0, 0.0, -d[i]]), np.zeros(3)))
        if abs(a_next[i]) > tiny:
            s.append(("a", np.zeros(3), np.array([a_next[i], 0.0, 0.0])))
        segs.append(s)
    return segs


def _vehicle_bodies(params, buoyancy: float):
    """The vehicle's inertial split (see the module docstring).

    **Returns:** ``(main, carrier)``: main = (mass, com, 3x3 inertia about com, gravcomp);
    carrier = None or (mass, position, gravcomp) of a point mass at r_b.
    """
    veh = params.vehicle
    m, r_g, r_b = float(_f(veh.mass)), _f(veh.r_g), _f(veh.r_b)
    I_c = np.diag(_f(veh.inertia))
    delta = r_b - r_g
    if buoyancy == 0.0 or not np.any(delta):
        return (m, r_g, I_c, buoyancy), None
    # A point mass alpha m at r_b and (1 - alpha) m at r_g - alpha / (1 - alpha) delta keep the
    # mass and r_g; the two offsets add alpha / (1 - alpha) m (|delta|^2 I - delta delta^T) to the
    # inertia about r_g, which the main body's inertia gives back. alpha is chosen so that this
    # is at most half the smallest principal inertia (the main body's stays positive).
    lam = float(np.min(_f(veh.inertia)))
    k = m * float(delta @ delta)
    ratio = min(1.0, 0.5 * lam / k)  # alpha / (1 - alpha)
    alpha = ratio / (1.0 + ratio)
    offset = ratio * m * (float(delta @ delta) * np.eye(3) - np.outer(delta, delta))
    main = ((1.0 - alpha) * m, r_g - ratio * delta, I_c - offset, 0.0)
    return main, (alpha * m, r_b, buoyancy / alpha)


def to_mjcf(
    params,
    *,
    timestep: float = 0.005,
    integrator: str = "RK4",
    current: bool = True,
    joint_range=None,
    model_name: str = "uvms",
) -> str:
    """MJCF text of the UVMS described by `params` (the mapping: this module's docstring).

    **Arguments:**
    - `params`: a `uvms_jax.UVMSParams` with concrete values (the paper's model, a preset's).
    - `timestep`: MuJoCo's step, s (the paper's solver step 0.005).
    - `integrator`: MuJoCo integrator name ("RK4" as uvms_jax's default).
    - `current`: set the medium's velocity (``wind``) to the current of `params`.
    - `joint_range`: None (the stops of ``params.joint_limits``, if any), False (none), a
      ``(lower, upper)`` pair of (n,) arrays in rad, or a `uvms_jax.dynamics.JointLimits`:
      written as the arm hinges' ``range`` (MuJoCo's own soft limit constraint, not the
      package's limit torque).
    - `model_name`: the ``<mujoco model=...>`` name.

    **Returns:** the MJCF string (numbers written with 17 significant digits, so they are
    read back exactly).
    """
    veh, arm, fl = params.vehicle, params.arm, params.fluid_params
    n = params.n_joints
    rho_w = float(_f(fl.density))
    rho = rho_w if params.fluid else 0.0
    g = float(_f(fl.gravity))
    mass = float(_f(veh.mass))
    lin = _f(veh.linear_damping)
    wind = _f(fl.current) if (current and params.fluid) else np.zeros(3)
    blunt = 0.5 * float(_f(fl.drag_coefficient))
    fluidcoef = f"{blunt:.6g} 0.25 1.5 0 0"  # blunt, slender, angular drag; Kutta, Magnus lift off
    density = _per_link(arm.density, n, "density")
    radius = _per_link(arm.link_radius, n, "link_radius")
    limits = _joint_range(joint_range, n, params)
    buoyancy = float(_f(veh.buoyancy_ratio)) if params.fluid else 0.0
    (m_main, c_main, I_main, gc_main), carrier = _vehicle_bodies(params, buoyancy)

    lines = []
    for name in _vehicle_joint_order(params.vehicle_dofs):
        kind = "slide" if name in _TRANSLATIONS else "hinge"
        lines.append(f'      <joint name="{name}" type="{kind}" axis="{_AXIS[name]}" damping="{-lin[_DAMP_INDEX[name]]:.17g}"/>')
    full = _vec([I_main[0, 0], I_main[1, 1], I_main[2, 2], I_main[0, 1], I_main[0, 2], I_main[1, 2]])
    lines.append(f'      <inertial pos="{_vec(c_main)}" mass="{m_main:.17g}" fullinertia="{full}"/>')
    vol = mass / rho_w
    scale = (vol / (4.0 / 3.0 * math.pi * float(np.prod(HULL_ASPECT)))) ** (1.0 / 3.0)
    lines.append(f'      <geom name="hull" type="ellipsoid" size="{_vec(np.asarray(HULL_ASPECT) * scale)}" mass="0"/>')
    if carrier is not None:
        m_c, p_c, gc_c = carrier
        lines.append(f'      <body name="buoyancy" pos="{_vec(p_c)}" gravcomp="{gc_c:.17g}">')
        lines.append(f'        <inertial pos="0 0 0" mass="{m_c:.17g}" diaginertia="0 0 0"/>')
        lines.append("      </body>")

    indent = "      "
    closes = []
    tool = _f(arm.tool_offset)
    for i, ((R, p), segs) in enumerate(zip(_arm_frames(params), _segments(params))):
        gravcomp = rho / density[i]
        lines.append(f'{indent}<body name="link{i + 1}" pos="{_vec(p)}" quat="{_vec(_quat(R))}" gravcomp="{gravcomp:.17g}">')
        indent += "  "
        rng = f' range="{limits[0][i]:.17g} {limits[1][i]:.17g}"' if limits is not None else ""
        lines.append(f'{indent}<joint name="q{i + 1}" type="hinge" axis="0 0 1"{rng}/>')
        for tag, a0, a1 in segs:
            lines.append(
                f'{indent}<geom name="link{i + 1}_{tag}" type="cylinder" size="{radius[i]:.17g}" '
                f'fromto="{_vec(a0)} {_vec(a1)}" density="{density[i]:.17g}"/>'
            )
        if i == n - 1:
            lines.append(f'{indent}<site name="end_effector" pos="{_vec(tool)}"/>')
        closes.append(indent[:-2] + "</body>")
    lines += closes[::-1]

    joints = _vehicle_joint_order(params.vehicle_dofs) + [f"q{i + 1}" for i in range(n)]
    motors = "\n".join(f'    <motor name="tau_{j}" joint="{j}" gear="1"/>' for j in joints)
    fluid_shape = "ellipsoid" if params.fluid else "none"
    body = "\n".join(lines)
    viscosity = FLUID_VISCOSITY if params.fluid else 0.0
    return f"""<mujoco model="{model_name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep:.17g}" integrator="{integrator}" gravity="0 0 {g:.17g}"
          density="{rho:.17g}" viscosity="{viscosity:.17g}" wind="{_vec(wind)}">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" fluidshape="{fluid_shape}" fluidcoef="{fluidcoef}"/>
  </default>
  <worldbody>
    <body name="vehicle" gravcomp="{gc_main:.17g}">
{body}
    </body>
  </worldbody>
  <actuator>
{motors}
  </actuator>
</mujoco>
"""


def _cylinder_inertia(m, r, a0, a1):
    """(mass, centroid, inertia about the centroid) of a solid cylinder from a0 to a1."""
    axis = a1 - a0
    L = float(np.linalg.norm(axis))
    e = axis / L
    P = np.outer(e, e)
    inertia = m * (3 * r**2 + L**2) / 12.0 * (np.eye(3) - P) + m * r**2 / 2.0 * P
    return m, 0.5 * (a0 + a1), inertia


def _urdf_inertial(m, c, inertia, indent) -> str:
    I = inertia  # noqa: E741 (the textbook's name)
    return (
        f'{indent}<inertial>\n{indent}  <origin xyz="{_vec(c)}" rpy="0 0 0"/>\n{indent}  <mass value="{m:.17g}"/>\n'
        f'{indent}  <inertia ixx="{I[0, 0]:.17g}" ixy="{I[0, 1]:.17g}" ixz="{I[0, 2]:.17g}" '
        f'iyy="{I[1, 1]:.17g}" iyz="{I[1, 2]:.17g}" izz="{I[2, 2]:.17g}"/>\n{indent}</inertial>'
    )


def to_urdf(params, *, joint_range=None, robot_name: str = "uvms") -> str:
    """URDF text of the rigid multibody system of `params` (no fluid: URDF has none).

    The vehicle's free coordinates become a chain of massless links from ``world`` joined
    by prismatic (x, y, z along the earth axes) and revolute (psi, theta, phi) joints in the
    order of `qpos_index`; then the ``vehicle`` link (its mass, r_g and inertia), and link i
    of the arm at DH frame i (revolute about z, its cylinders' combined mass, centre of mass
    and inertia, and cylinder visuals); the tool offset is a fixed ``end_effector`` link. The
    arm joints' limits are `joint_range` (as in `to_mjcf`), else the joints are
    ``type="continuous"``.

    **Returns:** the URDF string. Gravity and buoyancy are not part of a URDF.
    """
    n = params.n_joints
    density = _per_link(params.arm.density, n, "density")
    radius = _per_link(params.arm.link_radius, n, "link_radius")
    limits = _joint_range(joint_range, n, params)
    veh = params.vehicle
    out = [f'<?xml version="1.0"?>\n<robot name="{robot_name}">', '  <link name="world"/>']
    parent = "world"
    for name in _vehicle_joint_order(params.vehicle_dofs):
        kind = "prismatic" if name in _TRANSLATIONS else "revolute"
        big = 1e6 if kind == "prismatic" else 1e3 * math.pi
        out.append(f'  <link name="dof_{name}"/>')
        out.append(
            f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="dof_{name}"/>\n'
            f'    <axis xyz="{_AXIS[name]}"/>\n    <limit lower="{-big:.17g}" upper="{big:.17g}" effort="1e9" velocity="1e9"/>\n  </joint>'
        )
        parent = f"dof_{name}"
    out.append(
        '  <link name="vehicle">\n' + _urdf_inertial(float(_f(veh.mass)), _f(veh.r_g), np.diag(_f(veh.inertia)), "    ") + "\n  </link>"
    )
    out.append(f'  <joint name="vehicle_fixed" type="fixed">\n    <parent link="{parent}"/>\n    <child link="vehicle"/>\n  </joint>')
    parent = "vehicle"
    for i, ((R, p), segs) in enumerate(zip(_arm_frames(params), _segments(params))):
        parts = [
            _cylinder_inertia(density[i] * math.pi * radius[i] ** 2 * np.linalg.norm(a1 - a0), radius[i], a0, a1) for _, a0, a1 in segs
        ]
        m = sum(x[0] for x in parts)
        c = sum(x[0] * x[1] for x in parts) / m
        inertia = sum(x[2] + x[0] * (float((x[1] - c) @ (x[1] - c)) * np.eye(3) - np.outer(x[1] - c, x[1] - c)) for x in parts)
        visuals = []
        for _, a0, a1 in segs:
            L = float(np.linalg.norm(a1 - a0))
            e = (a1 - a0) / L
            rpy = np.array([0.0, 0.0, 0.0]) if e[2] != 0 else np.array([0.0, math.pi / 2, 0.0])  # z segment or x segment
            visuals.append(
                f'    <visual>\n      <origin xyz="{_vec(0.5 * (a0 + a1))}" rpy="{_vec(rpy)}"/>\n'
                f'      <geometry><cylinder radius="{radius[i]:.17g}" length="{L:.17g}"/></geometry>\n    </visual>'
            )
        out.append(f'  <link name="link{i + 1}">\n' + _urdf_inertial(m, c, inertia, "    ") + "\n" + "\n".join(visuals) + "\n  </link>")
        if limits is None:
            kind, lim = "continuous", ""
        else:
            kind = "revolute"
            lim = f'\n    <limit lower="{limits[0][i]:.17g}" upper="{limits[1][i]:.17g}" effort="1e9" velocity="1e9"/>'
        out.append(
            f'  <joint name="q{i + 1}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="link{i + 1}"/>\n'
            f'    <origin xyz="{_vec(p)}" rpy="{_vec(_rpy(R))}"/>\n    <axis xyz="0 0 1"/>{lim}\n  </joint>'
        )
        parent = f"link{i + 1}"
    out.append('  <link name="end_effector"/>')
    out.append(
        f'  <joint name="end_effector_fixed" type="fixed">\n    <parent link="{parent}"/>\n    <child link="end_effector"/>\n'
        f'    <origin xyz="{_vec(_f(params.arm.tool_offset))}" rpy="0 0 0"/>\n  </joint>'
    )
    out.append("</robot>\n")
    return "\n".join(out)
