"""The MJCF model of the UVMS for the MuJoCo comparison: `uvms_jax.export.to_mjcf`.

What is the same as uvms_jax and what is not (MuJoCo's ellipsoid fluid model instead of the
Morison strips, the hull ellipsoid, the nominal plant without the uncertainty scales) is
the exporter's module docstring; `check_model` proves here, at one configuration, that the
rigid-body mass matrix, the gravity-buoyancy forces and the end-effector position equal
uvms_jax's to rounding. The benchmark's settings: contacts off, RK4, dt 0.005 s, the
current [0.1, 0.1, 0] m/s as MuJoCo's ``wind``.

Importing this module does not import MuJoCo; `build_model` does.
"""

from __future__ import annotations

import numpy as np

from uvms_jax.export import FLUID_VISCOSITY, HULL_ASPECT, qpos_index, to_mjcf

__all__ = [
    "FLUID_VISCOSITY",
    "HULL_ASPECT",
    "qpos_index",
    "mjcf_from_params",
    "build_model",
    "check_model",
]


def mjcf_from_params(params, *, timestep: float = 0.005, integrator: str = "RK4", current: bool = True) -> str:
    """`uvms_jax.export.to_mjcf` with the benchmark's settings (the model name
    ``uvms_han2021``)."""
    return to_mjcf(params, timestep=timestep, integrator=integrator, current=current, model_name="uvms_han2021")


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
