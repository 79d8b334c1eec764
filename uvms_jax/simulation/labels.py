"""Names and units of a rollout record's arrays, for labelled files and data frames.

A record flattened to a dict of arrays (`flatten_record`) is named by its pytree paths
joined by dots: ``"t"``, ``"zeta"``, ``"aux.d_hat"``, ``"controller.chi_hat"``,
``"controller.eso.z_hat"`` ... (older records hold ``d_hat``, ``s``, ``z2``,
``delta_hat``, ``chi_hat`` at the top level: both are understood). The last part of a name
selects its row of `FIELD_KINDS`, which gives its axes and its unit:

- per generalised coordinate (axis ``dof``, coordinate names ``params.dof_names``): the
  unit follows the coordinate, m for x, y, z and rad for the angles and joints (m/s and
  rad/s for rates, m/s^2 and rad/s^2 for accelerations, N and N m for forces);
- per end-effector component (axis ``ee``, names x, y, z, phi, theta, psi): m and rad;
- time ``t``: s; the others as listed.

`record_columns` turns a record into a dict of named 1-D arrays that ``pandas.DataFrame``
takes directly. Column names: ``"<field>.<coordinate> [<unit>]"``, e.g. ``"zeta.x [m]"``,
``"e_E.psi [rad]"``, ``"t [s]"``, ``"controller.chi_hat.int_x.q2 [mixed]"`` (rows of
chi_hat: the entries of phi = [s; int sig(s)^alpha4]; the same
``name [unit]`` convention as the CSV headers of the commands; `uvms_jax.results.split_column`
splits a name from its unit).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .._params import VEHICLE_DOF_NAMES
from ..results import column_name
from .metrics import EE_NAMES

__all__ = ["FIELD_KINDS", "UNITS", "coordinate_units", "flatten_record", "record_columns", "record_labels"]

_LINEAR = ("x", "y", "z")
#: Unit pairs (linear coordinate, angular coordinate) of each kind of quantity.
UNITS = {
    "position": ("m", "rad"),
    "velocity": ("m/s", "rad/s"),
    "acceleration": ("m/s^2", "rad/s^2"),
    "force": ("N", "N m"),
}

#: field name -> (axes after the time axis, kind or fixed unit, description).
#: Axes: "dof" (N generalised coordinates, named by ``params.dof_names``), "ee" (6 pose
#: components), "dof2" (the 2N entries of phi = [s; int sig(s)^alpha4], named
#: ``x ... q6, int_x ... int_q6``); () for a scalar per sample.
FIELD_KINDS = {
    "t": ((), "s", "sample time"),
    "x_d": (("ee",), "position", "desired end-effector pose [p, phi, theta, psi] (Eq. 42)"),
    "x_E": (("ee",), "position", "end-effector pose"),
    "e_E": (("ee",), "position", "end-effector error x_E - x_d (angles wrapped)"),
    "clik_error": (("ee",), "position", "CLIKA reconstruction error"),
    "zeta": (("dof",), "position", "generalised coordinates"),
    "zeta_r": (("dof",), "position", "CLIKA reference zeta_r"),
    "zeta_dot": (("dof",), "velocity", "generalised velocities"),
    "zeta_r_dot": (("dof",), "velocity", "reference velocities"),
    "zeta_r_ddot": (("dof",), "acceleration", "reference accelerations"),
    "tau_zeta": (("dof",), "force", "generalised input"),
    "tau": (("dof",), "force", "body-frame input J^-T tau_zeta (Table 6)"),
    "d": (("dof",), "acceleration", "true lumped disturbance (Eq. 18)"),
    "d_hat": (("dof",), "acceleration", "ESO disturbance estimate"),
    "u_r": (("dof",), "acceleration", "robust term of the control law"),
    "s": (("dof",), "velocity", "sliding variable of the case (Eqs. 20-21)"),
    "z2": (("dof",), "velocity", "z2 of Eq. (20)"),
    "z_hat": (("dof",), "velocity", "ESO estimate of the observed velocity error"),
    "z_tilde": (("dof",), "velocity", "ESO output error"),
    "delta_hat": ((), "m/s^2, rad/s^2", "adaptive robust gain, one for all coordinates (Eqs. 31, 44, 48)"),
    "chi_hat": (("dof2", "dof"), "mixed", "adaptive fractional PI weights (Eqs. 37, 51)"),
    "sigma_min": ((), "mixed", "smallest singular value of J_E(zeta_r)"),
    "int_sig_e1": (("dof",), "mixed", "integral of sig(e1)^alpha1 (Eq. 24)"),
    "int_sig_z1": (("dof",), "mixed", "integral of sig(z1)^alpha2 (Eq. 24)"),
    "int_sig_z2_a3": (("dof",), "mixed", "integral of sig(z2)^alpha3 (Eq. 21)"),
    "int_sig_z2_b1": (("dof",), "mixed", "integral of sig(z2)^beta1 (Eq. 21)"),
    "int_sig_phi": (("dof",), "mixed", "integral of sig(.)^alpha4 (Eqs. 35-36, 50)"),
    # The actuator stage (uvms_jax.actuators): axes "body" (the body axes of the free
    # vehicle coordinates), "thruster" (T1..Tm), "joint" (the joint coordinates).
    "wrench_requested": (("body",), "force", "body wrench asked of the thrusters"),
    "wrench_delivered": (("body",), "force", "body wrench T u the thrusters deliver"),
    "thrust_command": (("thruster",), "N", "allocated thrust per thruster"),
    "thrust": (("thruster",), "N", "delivered thrust per thruster (after the lag)"),
    "thrusters.saturated": (("thruster",), "1", "1 where the thrust command is at a limit"),
    "torque_requested": (("joint",), "N m", "joint torque asked of the motors"),
    "torque_command": (("joint",), "N m", "joint torque command after the limits"),
    "torque": (("joint",), "N m", "delivered joint torque (after the lag)"),
    "motors.saturated": (("joint",), "1", "1 where the joint torque command is at a limit"),
}


def _is_linear(name: str) -> bool:
    return name in _LINEAR


def coordinate_units(kind: str, names) -> list:
    """The unit of each coordinate in `names` for a kind of quantity (`UNITS`)."""
    lin, ang = UNITS[kind]
    return [lin if _is_linear(n) else ang for n in names]


def path_name(path) -> str:
    """A pytree key path as the names of its keys joined by dots (``aux.d_hat``)."""
    parts = []
    for k in path:
        for attr in ("name", "key", "idx"):
            if hasattr(k, attr):
                parts.append(str(getattr(k, attr)))
                break
    return ".".join(parts)


def flatten_record(record) -> dict:
    """A record (a `Record`, any pytree of arrays, or a nested mapping) as a flat dict of
    NumPy arrays named by their pytree paths joined by dots (``"aux.d_hat"``); empty
    sub-records (``()``) contribute nothing."""
    import jax

    leaves = jax.tree_util.tree_flatten_with_path(record)[0]
    return {path_name(path): np.asarray(leaf) for path, leaf in leaves}


def _field(name: str) -> str:
    """The `FIELD_KINDS` key of a name: its last two parts where they are a key
    (``thrusters.saturated``), else its last part."""
    parts = name.rsplit("/", 1)[-1].split(".")
    two = ".".join(parts[-2:])
    return two if two in FIELD_KINDS else parts[-1]


def _label(name: str, shape: tuple, dof_names: tuple) -> dict:
    base = _field(name)
    kind = FIELD_KINDS.get(base)
    if kind is None:  # not a known field: label its axes by position, unit unknown
        return {"dims": ["t"] + [f"axis{i}" for i in range(1, len(shape))], "coords": [None] * len(shape), "units": None}
    axes, unit, desc = kind
    nv = sum(1 for d in dof_names if d in VEHICLE_DOF_NAMES)
    lead = len(shape) - 1 - len(axes)
    if lead < 0:
        raise ValueError(f"{name}: shape {shape} has fewer axes than (t, {', '.join(axes)})")
    dims = [f"batch{i}" if lead > 1 else "batch" for i in range(lead)] + ["t", *axes]
    coords = [None] * (lead + 1)
    for ax in axes:
        if ax == "dof":
            coords.append(list(dof_names))
        elif ax == "ee":
            coords.append(list(EE_NAMES))
        elif ax == "body":
            coords.append(list(dof_names[:nv]))
        elif ax == "joint":
            coords.append(list(dof_names[nv:]))
        elif ax == "thruster":
            coords.append([f"T{i + 1}" for i in range(shape[-1])])
        else:  # the rows of phi = [s; int sig(s)^alpha4] (Eqs. 35-36)
            coords.append([*dof_names, *(f"int_{d}" for d in dof_names)])
    if unit in UNITS:
        names = {("dof",): dof_names, ("body",): dof_names[:nv]}.get(axes, EE_NAMES)
        units = coordinate_units(unit, names)
    else:
        units = unit
    return {"dims": dims, "coords": coords, "units": units, "description": desc}


def record_labels(flat, params) -> dict:
    """Labels (axes, coordinate names, units) of a flat record's arrays, for
    `uvms_jax.files.save_npz`.

    **Arguments:**
    - `flat`: ``{name: array}`` (shapes give the batch axes) or a list of names (one
      unbatched record assumed). Names may carry a ``"caseK/"`` prefix.
    - `params`: the `UVMSParams` (its ``dof_names`` name the coordinates).

    **Returns:** ``{name: {"dims", "coords", "units", "description"}}``; ``units`` is a
    list (one per coordinate) for per-coordinate fields, a string otherwise, None for a
    field not in `FIELD_KINDS`.
    """
    dof_names = tuple(params.dof_names)
    n = len(dof_names)
    out = {}
    for name in flat:
        if isinstance(flat, Mapping):
            shape = tuple(np.shape(flat[name]))
        else:
            axes = FIELD_KINDS.get(_field(name), ((),))[0]
            nv = sum(1 for d in dof_names if d in VEHICLE_DOF_NAMES)
            sizes = {"ee": 6, "dof2": 2 * n, "body": nv, "joint": n - nv, "thruster": 0}
            shape = (0,) + tuple(sizes.get(a, n) for a in axes)
        out[name] = _label(name, shape, dof_names)
    return out


def record_columns(record, params) -> dict:
    """An unbatched record as a dict of named 1-D arrays (``pandas.DataFrame(cols)``).

    **Arguments:**
    - `record`: a `Record` or a flat mapping of its arrays (time on the leading axis).
    - `params`: the `UVMSParams` of the run (coordinate names).

    **Returns:** ``{"t [s]": t, "zeta.x [m]": ..., "e_E.psi [rad]": ..., ...}``, every
    array of length T (see the module docstring for the names).
    """
    flat = record if isinstance(record, Mapping) else flatten_record(record)
    flat = {k: np.asarray(v) for k, v in flat.items()}
    if "t" not in flat or flat["t"].ndim != 1:
        shape = None if "t" not in flat else flat["t"].shape
        raise ValueError(f"record_columns: expected one unbatched record (t of shape (T,)), got t of shape {shape}")
    labels = record_labels(flat, params)
    cols = {}
    for name, x in flat.items():
        lab = labels[name]
        units = lab["units"]
        if x.ndim == 1:
            cols[column_name(name, units)] = x
            continue
        coords = lab["coords"][1:]
        for idx in np.ndindex(*x.shape[1:]):
            parts = [str(c[i]) if c is not None else str(i) for c, i in zip(coords, idx)]
            u = units[idx[0]] if isinstance(units, list) else units
            cols[column_name(f"{name}.{'.'.join(parts)}", u)] = x[(slice(None), *idx)]
    return cols
