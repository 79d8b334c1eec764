"""The paper's closed loop written plainly in NumPy, one scenario at a time: the baseline.

Same model and same equations as uvms_jax (Section 4, the four controllers, quaternion
CLIKA, RK4 at 0.005 s), written the way a careful researcher would write them in NumPy:
float64 arrays, vectorised over the bodies and the quadrature points where that is natural,
a Python loop down the DH chain, constants (DH terms, body mass matrices, quadrature points)
computed once.

- forward kinematics of the modified DH chain (Eqs. A1-A3) and the geometric Jacobians of
  the end effector (A11) and of every body frame;
- the multibody dynamics of `uvms_jax.dynamics._multibody` (Kane's method): body masses
  ``M_b`` (rigid plus Morison added mass), ``M = sum_b J_b^T M_b J_b``,
  ``C zeta_dot = sum_b J_b^T (M_b J_b_dot zeta_dot + V_b x* M_b V_b)``, vehicle damping and
  Morison cross-flow drag by Gauss-Legendre quadrature, gravity and buoyancy; the true plant
  at the current-relative velocity with the 10 % uncertainty scales of Eq. (17); one
  kinematics pass per stage serves the model and the plant (as in uvms_jax);
- the quaternion CLIKA of Eq. (10) with ``zeta_r_ddot`` as its time derivative along the
  CLIKA (Remark 1);
- the four controllers of Section 4, each commanding an acceleration u with
  ``tau_zeta = M_hat u``: case 1, PID-ESO (Eqs. 43-46); case 2, PID-type SMC-ESO
  (Eqs. 47-48); case 3, PID-type SMC-ESO with the fractional PI robust term (Eqs. 49-51,
  48); case 4, the adaptive NFTSMC-ESO of Theorem 2 (Eqs. 20-21, 29, 31, 36-37);
- the fixed-time ESO with the paper's ``sat`` (Eqs. 26-27 on z2 for case 4, Eqs. 45-46 on
  z1 for cases 1-3), the external disturbance ``tau_zeta,d = -M_hat d_zeta(t)``.

Derivatives. uvms_jax takes two derivatives by forward-mode AD: ``J_b_dot zeta_dot`` (the
Coriolis term) and ``zeta_r_ddot``. Here both are taken by the *complex-step* method,
``f'(x) v = Im f(x + i h v) / h`` with ``h = 1e-20``: for functions that are analytic in
their real arguments (the kinematics and the CLIKA law are; branch choices are made on real
parts) it is exact to rounding, with none of the cancellation error of finite differences,
so the baseline is compared with uvms_jax at a tolerance near machine precision
(``tests/test_numpy_baseline.py``). It costs one complex evaluation per derivative, about
what one extra real evaluation costs here (NumPy is call-overhead bound at these sizes),
i.e. no more than a central finite difference's two evaluations.

Only what the benchmark and its tests need is here: ``sat_mode="paper"``, no measurement
noise, no divergence guard.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["NumpyUVMS", "NumpyClosedLoop", "COMPLEX_STEP"]

#: Complex-step size h of ``Im f(x + i h v) / h``.
COMPLEX_STEP = 1e-20

_VEHICLE_DOF_NAMES = ("x", "y", "z", "phi", "theta", "psi")


# --------------------------------------------------------------------------------------
# Rotations (complex-safe: only + - * / cos sin sqrt; branches on real parts)


def smtrx(a):
    """Skew matrix S(a), a of shape (..., 3) -> (..., 3, 3)."""
    z = np.zeros_like(a[..., 0])
    return np.stack(
        [
            np.stack([z, -a[..., 2], a[..., 1]], -1),
            np.stack([a[..., 2], z, -a[..., 0]], -1),
            np.stack([-a[..., 1], a[..., 0], z], -1),
        ],
        -2,
    )


def rzyx(phi, theta, psi):
    """R = Rz(psi) Ry(theta) Rx(phi), vehicle to earth (Eq. 3)."""
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    return np.array(
        [
            [cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth],
            [spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi],
            [-sth, cth * sphi, cth * cphi],
        ]
    )


def j3(theta, psi):
    """Earth-frame angular velocity from Euler rates, w = J3 eta2_dot (Eq. A7)."""
    cth, sth = np.cos(theta), np.sin(theta)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    z = 0.0 * cth
    return np.array([[cpsi * cth, -spsi, z], [spsi * cth, cpsi, z], [-sth, z, z + 1.0]])


def quat_from_euler(e):
    """Unit quaternion [eta, eps] of rzyx(e)."""
    cr, sr = np.cos(0.5 * e[0]), np.sin(0.5 * e[0])
    cp, sp = np.cos(0.5 * e[1]), np.sin(0.5 * e[1])
    cy, sy = np.cos(0.5 * e[2]), np.sin(0.5 * e[2])
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_from_rotation(R):
    """Unit quaternion (scalar first, eta >= 0) of R, Shepperd's branch (as uvms_jax)."""
    r00, r11, r22 = R[0, 0], R[1, 1], R[2, 2]
    tr = r00 + r11 + r22
    k = int(np.argmax(np.real([tr, r00, r11, r22])))
    # uvms_jax guards the square root with maximum(x, 1e-12); only the chosen branch's is
    # evaluated here, whose argument is >= 1.
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + r00 - r11 - r22)
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + r11 - r00 - r22)
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r22 - r00 - r11)
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    return -q if np.real(q[0]) < 0 else q


def cross(a, b):
    """a x b over the last axis (broadcasting); written out, ``np.cross`` is several times
    slower on these small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def quaternion_error(Q_r, Q_d):
    """e_o = -(eta_r eps_d - eta_d eps_r - eps_d x eps_r) (Section 2.2, Eq. 10)."""
    return -(Q_r[0] * Q_d[1:] - Q_d[0] * Q_r[1:] - cross(Q_d[1:], Q_r[1:]))


def _cross_star(V, P):
    """Wrench cross product [w x f; v x f + w x m] for twists V = [v; w], P = [f; m]."""
    v, w, f, m = V[:, :3], V[:, 3:], P[:, :3], P[:, 3:]
    return np.concatenate([cross(w, f), cross(v, f) + cross(w, m)], -1)


# --------------------------------------------------------------------------------------
# The model


class NumpyUVMS:
    """Kinematics and dynamics of one `UVMSParams` (nominal model or true plant) in NumPy.

    **Arguments:** `params`: a `uvms_jax.UVMSParams` (its values are copied to float64).
    """

    def __init__(self, params):
        f = lambda x: np.array(x, dtype=np.float64)
        arm, fl, unc = params.arm, params.fluid_params, params.uncertainty
        self.fluid = bool(params.fluid)
        self.nv, self.n = params.n_vehicle, params.n_joints
        self.N = self.nv + self.n
        n = self.n
        self.veh_idx = np.array([_VEHICLE_DOF_NAMES.index(d) for d in params.vehicle_dofs])
        # Columns of the full [eta; q] Jacobians kept for zeta (the selection matrix E).
        self.cols = np.concatenate([self.veh_idx, 6 + np.arange(n)])
        # Current velocity in zeta (Eq. 14): translations only.
        cur = f(fl.current)
        self.v_c = np.zeros(self.N)
        for k, name in enumerate(params.vehicle_dofs):
            i = _VEHICLE_DOF_NAMES.index(name)
            if i < 3:
                self.v_c[k] = cur[i]
        # DH constants.
        alpha, a, d = f(arm.alpha), f(arm.a), f(arm.d)
        self.offset = f(arm.theta_offset)
        self.ca, self.sa = np.cos(alpha), np.sin(alpha)
        self.p_dh = np.stack([a, -self.sa * d, self.ca * d], -1)  # frame i origin in frame i-1
        b = f(arm.base_rpy)
        self.R_base = rzyx(b[0], b[1], b[2])
        self.base = f(arm.base_position)
        self.tool = f(arm.tool_offset)
        # body b moves with joints j <= b - 1 (body 0: the vehicle).
        self.body_mask = (np.arange(n)[None, :] <= np.arange(-1, n)[:, None]).astype(float)
        self._body_masses(params)
        self.unc = tuple(float(f(x)) for x in (unc.mass, unc.coriolis, unc.damping, unc.restoring))

    def _body_masses(self, params):
        """Body-frame mass matrices (rigid + added), restoring data and quadrature points."""
        f = lambda x: np.array(x, dtype=np.float64)
        veh, arm, fl = params.vehicle, params.arm, params.fluid_params
        n = self.n
        d = f(arm.d)
        a_next = np.concatenate([f(arm.a)[1:], [0.0]])
        r = f(arm.link_radius)
        zero = np.zeros(n)
        center = np.stack([np.stack([zero, zero, -0.5 * d], -1), np.stack([0.5 * a_next, zero, zero], -1)], 1)
        axis = np.broadcast_to(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]), (n, 2, 3))
        length = np.stack([np.abs(d), np.abs(a_next)], -1)  # (n, 2)
        area = np.pi * r[:, None] ** 2
        m_seg = f(arm.density) * area * length
        eeT = axis[..., :, None] * axis[..., None, :]
        eye = np.eye(3)
        I_seg = (m_seg * (3 * r[:, None] ** 2 + length**2) / 12.0)[..., None, None] * (eye - eeT) + (m_seg * r[:, None] ** 2 / 2.0)[
            ..., None, None
        ] * eeT
        S = smtrx(center)
        m6 = m_seg[..., None, None]
        M_links = np.concatenate([np.concatenate([m6 * eye, -m6 * S], -1), np.concatenate([m6 * S, I_seg - m6 * S @ S], -1)], -2).sum(1)
        m_link = m_seg.sum(1)
        vol_link = (area * length).sum(1)
        c_link = (m_seg[..., None] * center).sum(1) / np.maximum(m_link, 1e-300)[:, None]
        mass, r_g = float(f(veh.mass)), f(veh.r_g)
        Sg = smtrx(r_g)
        M_veh = np.block([[mass * eye, -mass * Sg], [mass * Sg, np.diag(f(veh.inertia)) - mass * Sg @ Sg]])
        rigid = np.concatenate([M_veh[None], M_links], 0)
        xi, w = np.polynomial.legendre.leggauss(params.n_quad)
        half = 0.5 * length
        self.pts = center[:, :, None, :] + (half[:, :, None, None] * xi[None, None, :, None]) * axis[:, :, None, :]
        self.w = half[:, :, None] * w[None, None, :]
        self.axis = axis[:, :, None, :]
        rho = f(fl.density)
        if self.fluid:
            xa, wa = np.polynomial.legendre.leggauss(max(params.n_quad, 2))
            pa = center[:, :, None, :] + (half[:, :, None, None] * xa[None, None, :, None]) * axis[:, :, None, :]
            wa = half[:, :, None] * wa[None, None, :]
            G = np.concatenate([np.broadcast_to(eye, pa.shape[:-1] + (3, 3)), -smtrx(pa)], -1)  # (n, 2, Q, 3, 6)
            Pn = (eye - eeT)[:, :, None]
            m_a = rho * f(fl.added_mass_coefficient) * area
            wq = (wa * m_a[..., None])[..., None, None]
            added = np.concatenate([(-np.diag(f(veh.added_mass)))[None], (wq * np.swapaxes(G, -1, -2) @ Pn @ G).sum((1, 2))], 0)
        else:
            added = np.zeros_like(rigid)
        self.Mb = rigid + added
        # Drag: per-point coefficient 0.5 rho C_D (2 r) times the quadrature weight.
        self.drag_w = (0.5 * rho * f(fl.drag_coefficient) * 2.0 * r)[:, None, None] * self.w
        self.lin, self.quad = f(veh.linear_damping), f(veh.quadratic_damping)
        g = float(f(fl.gravity))
        self.W = mass * g
        self.B = float(f(veh.buoyancy_ratio)) * self.W if self.fluid else 0.0
        self.r_g, self.r_b = r_g, f(veh.r_b)
        self.net = (m_link - (rho if self.fluid else 0.0) * vol_link) * g
        self.centroid = c_link

    # ---------------------------------------------------------------- kinematics
    def forward_kinematics(self, zeta):
        """Vehicle pose, arm frames in the vehicle frame (A1) and the vehicle rotation.

        **Returns:** ``(eta, I_R_v, R, p, p_ee)`` with R (n, 3, 3) and p (n, 3) the frames
        ``v_R_i``, ``v_p_i``.
        """
        eta = np.zeros(6, zeta.dtype)
        eta[self.veh_idx] = zeta[: self.nv]
        q = zeta[self.nv :]
        I_R_v = rzyx(eta[3], eta[4], eta[5])
        R, p = self.R_base, self.base
        Rs = np.empty((self.n, 3, 3), zeta.dtype)
        ps = np.empty((self.n, 3), zeta.dtype)
        for i in range(self.n):
            th = q[i] + self.offset[i]
            ct, st = np.cos(th), np.sin(th)
            ca, sa = self.ca[i], self.sa[i]
            R_i = np.array([[ct, -st, 0.0], [st * ca, ct * ca, -sa], [st * sa, ct * sa, ca]])
            p = p + R @ self.p_dh[i]
            R = R @ R_i
            Rs[i], ps[i] = R, p
        return eta, I_R_v, Rs, ps, p + R @ self.tool

    def _jacobians(self, eta, I_R_v, Rs, ps, points, mask):
        """Earth-frame linear (at vehicle-frame points) and angular Jacobians w.r.t. zeta.

        **Returns:** ``(J_v, J_w)``, each (B, 3, N).
        """
        z_v = Rs[:, :, 2]
        lin = cross(z_v[None], points[:, None, :] - ps[None]) * mask[:, :, None]  # (B, n, 3)
        ang = z_v[None] * mask[:, :, None]
        J3 = j3(eta[4], eta[5])
        B = points.shape[0]
        J_v = np.empty((B, 3, 6 + self.n), points.dtype)
        J_w = np.empty((B, 3, 6 + self.n), points.dtype)
        J_v[:, :, :3] = np.eye(3)
        J_v[:, :, 3:6] = -smtrx(points @ I_R_v.T) @ J3
        J_v[:, :, 6:] = np.swapaxes(lin @ I_R_v.T, 1, 2)
        J_w[:, :, :3] = 0.0
        J_w[:, :, 3:6] = J3
        J_w[:, :, 6:] = np.swapaxes(ang @ I_R_v.T, 1, 2)
        return J_v[:, :, self.cols], J_w[:, :, self.cols]

    def body_jacobians(self, kin):
        """Rotations I_R_b (n + 1, 3, 3) and body Jacobians J_b (n + 1, 6, N), V_b = J_b zeta_dot."""
        eta, I_R_v, Rs, ps, _ = kin
        pts = np.concatenate([np.zeros((1, 3), ps.dtype), ps], 0)
        J_v, J_w = self._jacobians(eta, I_R_v, Rs, ps, pts, self.body_mask)
        I_R_b = np.concatenate([I_R_v[None], I_R_v @ Rs], 0)
        R_T = np.swapaxes(I_R_b, 1, 2)
        return I_R_b, np.concatenate([R_T @ J_v, R_T @ J_w], 1)

    def ee_jacobian(self, kin):
        """Geometric Jacobian J_E (6, N) of the end effector (Eq. A11)."""
        eta, I_R_v, Rs, ps, p_ee = kin
        J_v, J_w = self._jacobians(eta, I_R_v, Rs, ps, p_ee[None], np.ones((1, self.n)))
        return np.concatenate([J_v[0], J_w[0]], 0)

    # ---------------------------------------------------------------- dynamics
    def kinematic_terms(self, zeta, zeta_dot):
        """Body rotations I_R_b, Jacobians J_b and J_b_dot = (d J_b / d zeta) . zeta_dot.

        One complex-step pass: ``J_b(zeta + i h zeta_dot)`` has real part J_b and imaginary
        part h J_b_dot (to rounding).
        """
        I_R_b, J_c = self.body_jacobians(self.forward_kinematics(zeta + (1j * COMPLEX_STEP) * zeta_dot))
        return I_R_b.real, J_c.real, J_c.imag / COMPLEX_STEP

    def dynamics(self, zeta, zeta_dot, *, true_plant: bool, kt=None):
        """M_zeta (N, N) and the total bias C zeta_dot + D zeta_dot + G (N,).

        ``true_plant=True``: Eq. (17), C and D at zeta_dot - v_c, each term scaled by the
        uncertainty; else the nominal model of Eq. (13) (the hats). `kt`: the
        `kinematic_terms` at (zeta, zeta_dot), to share one pass between the model and the
        plant: J_b does not depend on the vehicle position, so J_b_dot along zeta_dot equals
        J_b_dot along the current-relative zeta_dot - v_c (v_c moves x, y, z only).
        """
        I_R_b, J_b, J_dot = self.kinematic_terms(zeta, zeta_dot) if kt is None else kt
        w = zeta_dot - self.v_c if true_plant else zeta_dot
        V, a_b = J_b @ w, J_dot @ w
        Mb = self.Mb
        J_T = np.swapaxes(J_b, 1, 2)
        M = (J_T @ Mb @ J_b).sum(0)
        MV = (Mb @ V[:, :, None])[:, :, 0]
        P_cor = (Mb @ a_b[:, :, None])[:, :, 0] + _cross_star(V, MV)
        W_d = self._drag(V)
        W_g = self._restoring(I_R_b)
        if true_plant:
            s_m, s_c, s_d, s_g = self.unc
            M = s_m * M
            P = s_c * P_cor - s_d * W_d - s_g * W_g
        else:
            P = P_cor - W_d - W_g
        return M, (J_T @ P[:, :, None])[:, :, 0].sum(0)

    def _drag(self, V):
        """Damping wrenches on the bodies (n + 1, 6): vehicle damping, Morison drag."""
        nu = V[0]
        W = np.zeros_like(V)
        W[0] = (self.lin + self.quad * np.abs(nu)) * nu
        if not self.fluid:
            return W
        Vl = V[1:, None, None, :]
        v_pt = Vl[..., :3] + cross(Vl[..., 3:], self.pts)  # (n, 2, Q, 3)
        e = self.axis
        v_n = v_pt - np.sum(v_pt * e, -1, keepdims=True) * e
        speed = np.sqrt(np.sum(v_n * v_n, -1))
        force = -(self.drag_w * speed)[..., None] * v_n
        W[1:, :3] = force.sum((1, 2))
        W[1:, 3:] = cross(self.pts, force).sum((1, 2))
        return W

    def _restoring(self, I_R_b):
        """Gravity and buoyancy wrenches (n + 1, 6) in the body frames (NED, z down)."""
        down = I_R_b[:, 2, :]  # earth z axis in each body frame
        W = np.empty((self.n + 1, 6))
        f_g, f_b = self.W * down[0], -self.B * down[0]
        W[0, :3] = f_g + f_b
        W[0, 3:] = cross(self.r_g, f_g) + cross(self.r_b, f_b)
        f = self.net[:, None] * down[1:]
        W[1:, :3] = f
        W[1:, 3:] = cross(self.centroid, f)
        return W


# --------------------------------------------------------------------------------------
# The closed loop


class NumpyClosedLoop:
    """The closed loop of Section 4 with one of its four controllers on one scenario,
    integrated by RK4.

    State vector y (flat, float64): zeta, zeta_dot, zeta_r (N each), the controller's
    int sig(e1)^a1, int sig(z1)^a2, int sig(z2)^a3, int sig(z2)^b1, the ESO's z_hat and d_hat
    (N each), delta_hat (1), chi_hat (2N x N), int sig(.)^a4 (N: of z2 for case 3, of s for
    case 4); all controller states start at zero. One layout for every case: the states a case
    does not use keep a zero derivative.

    **Arguments:** `scenario`: a `uvms_jax.Scenario` (unbatched); `gains`: `Gains`;
    `clik`: `ClikGains`; `case`: the controller, 1, 2, 3 or 4 (Section 4).
    """

    CASES = (1, 2, 3, 4)

    def __init__(self, scenario, gains, clik, case: int = 4):
        if isinstance(case, bool) or case not in self.CASES:
            raise ValueError(f"case = {case!r}: allowed values are {self.CASES}")
        self.case = int(case)
        f = lambda x: np.array(x, dtype=np.float64)
        self.nom = NumpyUVMS(scenario.params)
        self.plant = NumpyUVMS(scenario.plant_params)
        # One kinematics pass serves model and plant when they share the kinematic
        # parameters (as uvms_jax's `model_and_plant_terms` does).
        same = lambda a, b: all(
            np.array_equal(getattr(a, k), getattr(b, k)) for k in ("offset", "p_dh", "ca", "sa", "R_base", "base", "tool")
        )
        self.shared_kinematics = same(self.nom, self.plant) and tuple(self.nom.veh_idx) == tuple(self.plant.veh_idx)
        N = self.N = self.nom.N
        tr, dist = scenario.trajectory, scenario.disturbance
        self.traj = tuple(f(x) for x in (tr.offset, tr.cos_amp, tr.sin_amp, tr.omega, tr.rate))
        self.dist = tuple(f(x) for x in (dist.amplitude, dist.omega, dist.phase))
        self.K = np.concatenate([f(clik.k_p), f(clik.k_o)])
        self.lam2 = float(f(clik.damping)) ** 2
        self.g = {
            k: f(getattr(gains, k))
            for k in (
                "c1",
                "c2",
                "c3",
                "c4",
                "alpha2",
                "alpha3",
                "beta1",
                "eps1",
                "kd1",
                "kp1",
                "k1",
                "rho1",
                "rho2",
                "rho3",
                "rho4",
                "rho5",
                "gamma1",
                "alpha4",
            )
        }
        self.g["alpha1"] = self.g["alpha2"] / (2.0 - self.g["alpha2"])
        sizes = [
            ("zeta", N),
            ("zeta_dot", N),
            ("zeta_r", N),
            ("int_e1", N),
            ("int_z1", N),
            ("int_a3", N),
            ("int_b1", N),
            ("z_hat", N),
            ("d_hat", N),
            ("delta_hat", 1),
            ("chi_hat", 2 * N * N),
            ("int_phi", N),
        ]
        self.slices, i = {}, 0
        for name, size in sizes:
            self.slices[name] = slice(i, i + size)
            i += size
        self.size = i
        # The controller's part of y (every state after zeta_r), as recorded by `simulate`.
        self.slices["controller"] = slice(self.slices["int_e1"].start, i)
        self._zero = np.zeros(N)
        self._zero_chi = np.zeros(2 * N * N)
        self.y0 = np.zeros(i)
        self.y0[self.slices["zeta"]] = f(scenario.zeta0)
        self.y0[self.slices["zeta_dot"]] = f(scenario.zeta_dot0)
        self.y0[self.slices["zeta_r"]] = f(scenario.zeta_r0)

    # ---------------------------------------------------------------- CLIKA
    def desired(self, t):
        """x_d(t) of Eq. (42) and its rate (complex-safe in t)."""
        off, ca, sa, w, rate = self.traj
        c, s = np.cos(w * t), np.sin(w * t)
        return off + ca * c + sa * s + rate * t, w * (sa * c - ca * s) + rate

    def clik_velocity(self, zeta_r, t):
        """zeta_r_dot = J_E^+ (s_d_dot - K e) of Eq. (10) and the error e (6,)."""
        m = self.nom
        x_d, x_d_dot = self.desired(t)
        kin = m.forward_kinematics(zeta_r)
        eta, I_R_v, Rs, _, p_ee = kin
        J = m.ee_jacobian(kin)
        p_E = eta[:3] + I_R_v @ p_ee
        I_R_E = I_R_v @ Rs[-1]
        e = np.concatenate([p_E - x_d[:3], quaternion_error(quat_from_rotation(I_R_E), quat_from_euler(x_d[3:]))])
        v = np.concatenate([x_d_dot[:3], j3(x_d[4], x_d[5]) @ x_d_dot[3:]])
        JJt = J @ J.T + self.lam2 * np.eye(6)
        return np.linalg.solve(JJt, J).T @ (v - self.K * e), e

    def clik_acceleration(self, zeta_r, t):
        """zeta_r_dot, zeta_r_ddot = d/dt f(zeta_r(t), t) (complex step along (zeta_r_dot, 1)), e."""
        zr_dot, e = self.clik_velocity(zeta_r, t)
        h = COMPLEX_STEP
        zr_c, _ = self.clik_velocity(zeta_r + (1j * h) * zr_dot, t + 1j * h)
        return zr_dot, zr_c.imag / h, e

    # ---------------------------------------------------------------- loop
    @staticmethod
    def _sig(x, a):
        return np.abs(x) ** a * np.sign(x)

    def _control(self, y, e1, z1, zr_ddot, F):
        """The controller of `case`: the commanded acceleration u, the time derivative of
        the controller's part of y (as a list of pieces, in the order of y), and the
        diagnostics s, z2, z_tilde, u_r.

        Each case, with ``z0_dot = C1 sig(e1)^a1 + C2 sig(z1)^a2`` (Eq. 24) and
        ``z2 = z1 + C1 int sig(e1)^a1 + C2 int sig(z1)^a2`` (Eq. 20):

        - 1 (Eqs. 43-46): no surface; ``u = zeta_r_ddot - F - Kd1 z1 - Kp1 e1 - d_hat -
          delta_hat sign(z1)``, ``delta_hat_dot = rho4 ||z1||_1``; s = z2 = z1;
        - 2 (Eqs. 47-48): ``u = -(F - zeta_r_ddot + z0_dot) - K1 z2 - d_hat - delta_hat
          sign(z2)``, ``delta_hat_dot = rho4 ||z2||_1``; s = z2;
        - 3 (Eqs. 49-51, 48): as 2 with the robust term ``chi_hat^T phi``,
          ``phi = [z2; int sig(z2)^a4]``, ``chi_hat_dot = rho5 phi z2^T``; delta_hat as 2
          (it does not enter u);
        - 4 (Theorem 2): ``s = z2 + C3 int sig(z2)^a3 + C4 int sig(z2)^b1`` (Eq. 21),
          ``u = -(F - zeta_r_ddot + z0_dot + C3 sig(z2)^a3 + C4 sig(z2)^b1) - d_hat - K1 s -
          chi_hat^T phi`` (Eqs. 29, 36), ``phi = [s; int sig(s)^a4]``,
          ``chi_hat_dot = rho5 phi s^T`` (Eq. 37), ``delta_hat_dot = rho4 ||s||_1`` (Eq. 31).

        The ESO (Eqs. 26-27 / 45-46) observes z2 with the nominal rate
        ``F - zeta_r_ddot + z0_dot + u`` in case 4, z1 with ``F - zeta_r_ddot + u`` in cases
        1-3: ``z_hat_dot = nominal + rho1 sig(z~)^(1/2) + rho2 sig(z~)^gamma1 + d_hat``,
        ``d_hat_dot = rho3 sat(z~)``, ``z~ = z - z_hat``.
        """
        S, g, N, case = self.slices, self.g, self.N, self.case
        d_hat = y[S["d_hat"]]
        zero, zero_chi = self._zero, self._zero_chi
        if case == 1:
            z2 = s = z1
            u_r = y[S["delta_hat"]][0] * np.sign(z1)
            u = zr_ddot - F - g["kd1"] * z1 - g["kp1"] * e1 - d_hat - u_r
            d_int = (zero, zero, zero, zero)
            d_chi, d_phi = zero_chi, zero
        else:
            sig_e1 = self._sig(e1, g["alpha1"])
            sig_z1 = self._sig(z1, g["alpha2"])
            z2 = z1 + g["c1"] * y[S["int_e1"]] + g["c2"] * y[S["int_z1"]]
            z0_dot = g["c1"] * sig_e1 + g["c2"] * sig_z1
            if case == 4:
                sig_a3 = self._sig(z2, g["alpha3"])
                sig_b1 = self._sig(z2, g["beta1"])
                s = z2 + g["c3"] * y[S["int_a3"]] + g["c4"] * y[S["int_b1"]]
                phi = np.concatenate([s, y[S["int_phi"]]])
                u_r = y[S["chi_hat"]].reshape(2 * N, N).T @ phi
                u = -(F - zr_ddot + z0_dot + g["c3"] * sig_a3 + g["c4"] * sig_b1) - d_hat - g["k1"] * s - u_r
                d_int = (sig_e1, sig_z1, sig_a3, sig_b1)
                d_chi, d_phi = (g["rho5"] * np.outer(phi, s)).ravel(), self._sig(s, g["alpha4"])
            else:
                s = z2
                if case == 2:
                    u_r = y[S["delta_hat"]][0] * np.sign(z2)
                    d_chi, d_phi = zero_chi, zero
                else:
                    phi = np.concatenate([z2, y[S["int_phi"]]])
                    u_r = y[S["chi_hat"]].reshape(2 * N, N).T @ phi
                    d_chi, d_phi = (g["rho5"] * np.outer(phi, z2)).ravel(), self._sig(z2, g["alpha4"])
                u = -(F - zr_ddot + z0_dot) - g["k1"] * z2 - d_hat - u_r
                d_int = (sig_e1, sig_z1, zero, zero)
        if case == 4:
            z_tilde, nominal = z2 - y[S["z_hat"]], F - zr_ddot + z0_dot + u
        else:
            z_tilde, nominal = z1 - y[S["z_hat"]], F - zr_ddot + u
        z_hat_dot = nominal + g["rho1"] * self._sig(z_tilde, 0.5) + g["rho2"] * self._sig(z_tilde, g["gamma1"]) + d_hat
        sat = np.where(np.abs(z_tilde) <= g["eps1"], np.tanh(z_tilde / g["eps1"]), np.sign(z_tilde))
        dc = [*d_int, z_hat_dot, g["rho3"] * sat, [g["rho4"] * np.sum(s * np.sign(s))], d_chi, d_phi]
        return u, dc, dict(s=s, z2=z2, z_tilde=z_tilde, u_r=u_r)

    def rhs(self, t, y):
        """Time derivative of the closed-loop state and the diagnostics at (t, y).

        **Returns:** ``(y_dot, aux)``, aux a dict of the `uvms_jax.Record` fields zeta_r_dot,
        zeta_r_ddot, tau_zeta, d (Eq. 18), clik_error, and of its controller diagnostics
        d_hat, s, z2, z_tilde, u_r, delta_hat; and the plant's acceleration zeta_ddot.
        """
        S = self.slices
        zeta, zeta_dot, zeta_r = y[S["zeta"]], y[S["zeta_dot"]], y[S["zeta_r"]]
        zr_dot, zr_ddot, e_clik = self.clik_acceleration(zeta_r, t)
        kt = self.nom.kinematic_terms(zeta, zeta_dot) if self.shared_kinematics else None
        M_hat, b_hat = self.nom.dynamics(zeta, zeta_dot, true_plant=False, kt=kt)
        F = -np.linalg.solve(M_hat, b_hat)  # Eq. (19), nominal model
        u, dc, caux = self._control(y, zeta - zeta_r, zeta_dot - zr_dot, zr_ddot, F)
        tau_zeta = M_hat @ u
        M, b = self.plant.dynamics(zeta, zeta_dot, true_plant=True, kt=kt)
        amp, om, ph = self.dist
        rhs = tau_zeta + M_hat @ (amp * np.sin(om * t + ph)) - b  # tau_zeta,d = -M_hat d_zeta
        zeta_ddot = np.linalg.solve(M, rhs)
        dy = np.concatenate([zeta_dot, zeta_ddot, zr_dot, *dc])
        aux = dict(
            zeta_r_dot=zr_dot,
            zeta_r_ddot=zr_ddot,
            tau_zeta=tau_zeta,
            zeta_ddot=zeta_ddot,
            d=zeta_ddot - F - u,
            clik_error=e_clik,
            d_hat=y[S["d_hat"]].copy(),
            delta_hat=y[S["delta_hat"]][0],
            **caux,
        )
        return dy, aux

    def step(self, t, y, h):
        """One classical RK4 step; also returns the diagnostics of its first stage."""
        k1, aux = self.rhs(t, y)
        k2, _ = self.rhs(t + 0.5 * h, y + (0.5 * h) * k1)
        k3, _ = self.rhs(t + 0.5 * h, y + (0.5 * h) * k2)
        k4, _ = self.rhs(t + h, y + h * k3)
        return y + h * (k1 / 6.0 + k2 / 3.0 + k3 / 3.0 + k4 / 6.0), aux

    def simulate(self, duration: float, dt: float = 0.005, record_dt: float = 0.05, *, inject=None) -> dict:
        """Integrate from t = 0 and record every `record_dt` (as uvms_jax's `Record`).

        `inject`: None, or an array of the state's size added to y after every step (a
        probe of how the loop carries a difference that enters at every step, as rounding
        does).

        **Returns:** a dict of arrays with a leading axis of ``round(duration / record_dt) + 1``
        samples: "t", "zeta", "zeta_dot", "zeta_r", "controller" (the state at t; "controller"
        the controller's part of y, in the order of ``ravel_pytree`` of uvms_jax's
        `ControllerState`) and the diagnostics of `rhs` at (t, y(t)).
        """
        k = int(round(record_dt / dt))
        n_rec = int(round(duration / record_dt)) + 1
        S = self.slices
        rec = {}
        y = self.y0.copy()
        for r in range(n_rec):
            for j in range(k if r < n_rec - 1 else 1):  # the last sample needs one step only
                t = (r * k + j) * dt
                y_new, aux = self.step(t, y, dt)
                if j == 0:
                    aux = dict(t=t, **{key: y[S[key]].copy() for key in ("zeta", "zeta_dot", "zeta_r", "controller")}, **aux)
                    for key, v in aux.items():
                        rec.setdefault(key, []).append(v)
                y = y_new if inject is None else y_new + inject
        return {key: np.asarray(v) for key, v in rec.items()}

    def steps_per_second(self, n_steps: int, dt: float = 0.005) -> float:
        """Wall-clock throughput of `n_steps` RK4 steps from the initial state."""
        y = self.y0.copy()
        t0 = time.perf_counter()
        for i in range(n_steps):
            y, _ = self.step(i * dt, y, dt)
        wall = time.perf_counter() - t0
        if not np.all(np.isfinite(y)):
            raise FloatingPointError("NumPy baseline diverged")
        return n_steps / wall
