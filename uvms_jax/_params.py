"""Plant parameters of the UVMS as pytrees (Section 4, Tables 2-3, and NOTES.md).

Array values are pytree leaves (differentiable and batchable); sizes and structure
(which vehicle degrees of freedom are free, the number of joints, whether the fluid acts,
the quadrature order, the evaluation) are static fields, so Python ``if`` on them is legal under ``jit``.

``paper_params()`` carries every value of Section 4 and the defaults of NOTES.md.
``validate_params`` checks concrete values and raises ``ValueError`` naming the field and
its allowed range before anything is compiled.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._evaluation import check_method

__all__ = [
    "parameter_range",
    "VEHICLE_DOF_NAMES",
    "ArmParams",
    "FluidParams",
    "UVMSParams",
    "UncertaintyParams",
    "VehicleParams",
    "check_field_types",
    "check_float_dtype",
    "check_state",
    "paper_params",
    "tree_replace",
    "validate_params",
]

#: Names of the six vehicle coordinates eta = [x, y, z, phi, theta, psi] (Table 1).
VEHICLE_DOF_NAMES = ("x", "y", "z", "phi", "theta", "psi")


def _pytree(cls=None, *, static=()):
    """Register a frozen dataclass as a pytree; fields named in ``static`` are metadata."""

    def wrap(cls):
        cls = dataclasses.dataclass(frozen=True)(cls)
        names = [f.name for f in dataclasses.fields(cls)]
        jax.tree_util.register_dataclass(
            cls,
            data_fields=[n for n in names if n not in static],
            meta_fields=[n for n in names if n in static],
        )
        cls.replace = lambda self, **kw: dataclasses.replace(self, **kw)
        return cls

    return wrap if cls is None else wrap(cls)


@_pytree
class VehicleParams:
    """Rigid body and hydrodynamic coefficients of the vehicle (Table 2).

    Coefficients follow Fossen's SNAME sign convention (added-mass and damping
    derivatives are negative), all ordered as the six body axes [u, v, w, p, q, r].

    **Fields:**
    - `mass`: m in kg (180).
    - `inertia`: [I_x, I_y, I_z] about the centre of gravity in kg m^2. The paper gives
      I_z = 28 only; I_x = I_y = 28 are assumed (they act only with roll/pitch free).
    - `r_g`: centre of gravity in the vehicle frame, m ([0, 0, 0]).
    - `r_b`: centre of buoyancy in the vehicle frame, m (printed [0, 0, 0.04]; NOTES.md).
    - `buoyancy_ratio`: B / W (1: weight equals buoyancy).
    - `added_mass`: [X_udot, Y_vdot, Z_wdot, K_pdot, M_qdot, N_rdot] (kg, kg m^2);
      NOTES.md default -10, -110, -80 kg and N_rdot = -10; K_pdot = M_qdot = -10 assumed.
    - `linear_damping`: [X_u, Y_v, Z_w, K_p, M_q, N_r] (-80, -110, -100, -10, -10, -10).
    - `quadratic_damping`: [X_u|u|, ..., N_r|r|] (-120, -200, -150, -15, -15, -15).
    """

    mass: Any
    inertia: Any
    r_g: Any
    r_b: Any
    buoyancy_ratio: Any
    added_mass: Any
    linear_damping: Any
    quadratic_damping: Any


@_pytree(static=("n_joints",))
class ArmParams:
    """The manipulator: modified (Craig) DH table (Table 3) and solid cylindrical links.

    **Fields:**
    - `alpha`: alpha_{i-1}, rad, shape (n,).
    - `a`: a_{i-1}, m, shape (n,).
    - `d`: d_i, m, shape (n,).
    - `theta_offset`: constant offsets added to the joint angles, rad, shape (n,).
    - `base_position`: origin of frame 0 in the vehicle frame, m ([0.5, 0, 0]).
    - `base_rpy`: orientation of frame 0 in the vehicle frame (roll, pitch, yaw), rad.
    - `tool_offset`: end-effector point in frame n, m (NOTES.md: none by default).
    - `link_radius`: radius of every link cylinder, m (NOTES.md default 0.047), shape (n,).
    - `density`: link material density, kg/m^3 (2700): one value, or one per link, shape (n,).
    - `n_joints`: static joint count n.

    Link i (moved by joint i) is the cylinder along the d_i offset on joint axis i, ending
    at frame i's origin, plus the cylinder along the next row's a_i offset along x_i
    (NOTES.md). Centre of buoyancy = centre of gravity.
    """

    alpha: Any
    a: Any
    d: Any
    theta_offset: Any
    base_position: Any
    base_rpy: Any
    tool_offset: Any
    link_radius: Any
    density: Any
    n_joints: int = 6


@_pytree
class FluidParams:
    """The water and the current.

    **Fields:**
    - `density`: rho, kg/m^3 (1025.9).
    - `drag_coefficient`: C_D of the link cross-flow drag (1.05).
    - `added_mass_coefficient`: C_M of the links (0.8).
    - `current`: constant, irrotational current velocity in the earth frame, m/s
      ([0.1, 0.1, 0], Remark 2 / Eq. 14).
    - `gravity`: g, m/s^2 (9.81).
    """

    density: Any
    drag_coefficient: Any
    added_mass_coefficient: Any
    current: Any
    gravity: Any


@_pytree
class UncertaintyParams:
    """Scales of the true plant against the nominal model (Eq. 17, NOTES.md).

    The true plant uses ``scale * nominal`` for each term; the controller uses the nominal
    model (the hats). Section 4: every scale 1.1.
    """

    mass: Any
    coriolis: Any
    damping: Any
    restoring: Any


@_pytree(static=("vehicle_dofs", "fluid", "n_quad", "evaluation"))
class UVMSParams:
    """All plant parameters.

    **Fields:**
    - `vehicle`, `arm`, `fluid`, `uncertainty`: the parameter groups above.
    - `vehicle_dofs`: static tuple of the free vehicle coordinates, a subsequence of
      ("x", "y", "z", "phi", "theta", "psi"); the paper's 4-DOF vehicle is
      ("x", "y", "z", "psi"). The generalised coordinates are
      zeta = [vehicle coordinates..., q_1..q_n].
    - `fluid`: static switch; False removes added mass, drag and buoyancy everywhere
      (the rigid multibody system in vacuum with gravity).
    - `n_quad`: static Gauss-Legendre points per link segment (Morison strip integrals).
    - `joint_limits`: None (no stops, the paper's model) or a
      `uvms_jax.dynamics.JointLimits`: the joint stops of the true plant (a stiff, damped
      limit torque; the controller's nominal model ignores it).
    - `evaluation`: static, how Eq. (13) and the CLIKA of this model are evaluated:
      "jacobian" (arrays and LAPACK solves, the faster form for one state) or "recursive"
      (entry-wise Newton-Euler and unrolled Cholesky solves, the faster form under ``vmap``);
      the same numbers to rounding (`uvms_jax._evaluation`). The one field every function
      of the model reads; a closed loop sets it from ``Loop.evaluation``
      (`uvms_jax.with_evaluation` by hand).
    """

    vehicle: VehicleParams
    arm: ArmParams
    fluid_params: FluidParams
    uncertainty: UncertaintyParams
    vehicle_dofs: tuple = ("x", "y", "z", "psi")
    fluid: bool = True
    n_quad: int = 6
    joint_limits: Any = None
    evaluation: str = "jacobian"

    @property
    def n_vehicle(self) -> int:
        return len(self.vehicle_dofs)

    @property
    def n_joints(self) -> int:
        return self.arm.n_joints

    @property
    def n_dof(self) -> int:
        """Number of generalised coordinates N = n_vehicle + n_joints."""
        return self.n_vehicle + self.arm.n_joints

    @property
    def dof_names(self) -> tuple:
        return tuple(self.vehicle_dofs) + tuple(f"q{i + 1}" for i in range(self.n_joints))


def paper_params(
    vehicle_dofs: tuple = ("x", "y", "z", "psi"),
    fluid: bool = True,
    n_quad: int = 6,
    dtype=None,
) -> UVMSParams:
    """The UVMS of Section 4 with the defaults of NOTES.md.

    **Arguments:**
    - `vehicle_dofs`: free vehicle coordinates (the paper: x, y, z, psi).
    - `fluid`: False turns off added mass, drag and buoyancy.
    - `n_quad`: Gauss-Legendre points per link segment.
    - `dtype`: floating dtype of the leaves (default: JAX's default float).

    **Returns:** a validated `UVMSParams`.
    """
    _check_structure(vehicle_dofs, fluid, n_quad, "paper_params: ")
    if dtype is not None:
        check_float_dtype(dtype, "paper_params: dtype")
    else:
        from .runtime import warn_if_float32

        warn_if_float32()
    f = lambda x: jnp.asarray(x, dtype=dtype if dtype is not None else jnp.result_type(float))
    vehicle = VehicleParams(
        mass=f(180.0),
        inertia=f([28.0, 28.0, 28.0]),
        r_g=f([0.0, 0.0, 0.0]),
        # NOTES.md: the printed CB lies below CG in NED; with roll or pitch free the CB is
        # taken 0.04 m above CG so the vehicle is statically stable.
        r_b=f([0.0, 0.0, -0.04]) if ({"phi", "theta"} & set(vehicle_dofs)) else f([0.0, 0.0, 0.04]),
        buoyancy_ratio=f(1.0),
        added_mass=f([-10.0, -110.0, -80.0, -10.0, -10.0, -10.0]),
        linear_damping=f([-80.0, -110.0, -100.0, -10.0, -10.0, -10.0]),
        quadratic_damping=f([-120.0, -200.0, -150.0, -15.0, -15.0, -15.0]),
    )
    arm = ArmParams(
        alpha=f([0.0, math.pi / 2, 0.0, math.pi / 2, -math.pi / 2, -math.pi / 2]),
        a=f([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
        d=f([0.24, 0.0, 0.14, 1.28, -0.14, -0.19]),
        theta_offset=f(np.zeros(6)),
        base_position=f([0.5, 0.0, 0.0]),
        base_rpy=f([0.0, 0.0, 0.0]),
        tool_offset=f([0.0, 0.0, 0.0]),
        link_radius=f(np.full(6, 0.047)),
        density=f(2700.0),
        n_joints=6,
    )
    fluid_p = FluidParams(
        density=f(1025.9),
        drag_coefficient=f(1.05),
        added_mass_coefficient=f(0.8),
        current=f([0.1, 0.1, 0.0]),
        gravity=f(9.81),
    )
    unc = UncertaintyParams(mass=f(1.1), coriolis=f(1.1), damping=f(1.1), restoring=f(1.1))
    p = UVMSParams(
        vehicle=vehicle,
        arm=arm,
        fluid_params=fluid_p,
        uncertainty=unc,
        vehicle_dofs=tuple(vehicle_dofs),
        fluid=fluid,
        n_quad=n_quad,
    )
    validate_params(p)
    return p


# --------------------------------------------------------------------------------------
# Validation: concrete values only, before compilation.

_SHAPES = {
    ("vehicle", "mass"): (),
    ("vehicle", "inertia"): (3,),
    ("vehicle", "r_g"): (3,),
    ("vehicle", "r_b"): (3,),
    ("vehicle", "buoyancy_ratio"): (),
    ("vehicle", "added_mass"): (6,),
    ("vehicle", "linear_damping"): (6,),
    ("vehicle", "quadratic_damping"): (6,),
    ("arm", "base_position"): (3,),
    ("arm", "base_rpy"): (3,),
    ("arm", "tool_offset"): (3,),
    ("arm", "density"): (),
    ("fluid_params", "density"): (),
    ("fluid_params", "drag_coefficient"): (),
    ("fluid_params", "added_mass_coefficient"): (),
    ("fluid_params", "current"): (3,),
    ("fluid_params", "gravity"): (),
    ("uncertainty", "mass"): (),
    ("uncertainty", "coriolis"): (),
    ("uncertainty", "damping"): (),
    ("uncertainty", "restoring"): (),
}

# (group, field): (low, high, low_inclusive, description)
_RANGES = {
    ("vehicle", "mass"): (0.0, math.inf, False, "(0, inf) kg"),
    ("vehicle", "inertia"): (0.0, math.inf, False, "(0, inf) kg m^2"),
    ("vehicle", "buoyancy_ratio"): (0.0, math.inf, True, "[0, inf)"),
    ("vehicle", "added_mass"): (-math.inf, 0.0, True, "(-inf, 0] (SNAME sign: added-mass derivatives are non-positive)"),
    ("vehicle", "linear_damping"): (-math.inf, 0.0, True, "(-inf, 0] (damping derivatives are non-positive)"),
    ("vehicle", "quadratic_damping"): (-math.inf, 0.0, True, "(-inf, 0] (damping derivatives are non-positive)"),
    ("arm", "link_radius"): (0.0, math.inf, False, "(0, inf) m"),
    ("arm", "density"): (0.0, math.inf, False, "(0, inf) kg/m^3"),
    ("fluid_params", "density"): (0.0, math.inf, True, "[0, inf) kg/m^3"),
    ("fluid_params", "drag_coefficient"): (0.0, math.inf, True, "[0, inf)"),
    ("fluid_params", "added_mass_coefficient"): (0.0, math.inf, True, "[0, inf)"),
    ("fluid_params", "gravity"): (0.0, math.inf, True, "[0, inf) m/s^2"),
    ("uncertainty", "mass"): (0.0, math.inf, False, "(0, inf)"),
    ("uncertainty", "coriolis"): (0.0, math.inf, True, "[0, inf)"),
    ("uncertainty", "damping"): (0.0, math.inf, True, "[0, inf)"),
    ("uncertainty", "restoring"): (0.0, math.inf, True, "[0, inf)"),
}


def _is_concrete(tree) -> bool:
    """True when no leaf of `tree` (a single value is its own leaf) is a tracer, i.e. the
    values are known outside ``jit``/``vmap``/``grad`` and may be checked in Python."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def _read_numbers(v, label: str, shape: tuple, desc: str, shape_desc: str | None = None) -> np.ndarray:
    """A TOML value as a float64 array of `shape` (``None``: any length on that axis), or a
    one-line ``ValueError`` naming `label` (e.g. ``"[arm] d"``): "expected `desc`" for a
    value that is no array of real numbers, "has shape ...: expected `shape_desc`" (default
    `desc`) for another shape, "must be finite"."""
    if not _is_real_numbers(v):
        raise ValueError(f"{label} = {v!r}: expected {desc}")
    try:
        x = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{label} = {v!r}: expected {desc}") from None
    if x.ndim != len(shape) or any(s is not None and s != w for s, w in zip(shape, x.shape)):
        raise ValueError(f"{label} has shape {x.shape}: expected {shape_desc or desc}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{label} = {x.tolist()}: must be finite")
    return x


def _is_real_numbers(v) -> bool:
    """A real number (not a bool, not a string) or a (nested) list or array of them."""
    if isinstance(v, (bool, np.bool_, str, bytes)):
        return False
    if isinstance(v, (int, float, np.integer, np.floating)):
        return True
    if isinstance(v, (list, tuple)):
        return all(_is_real_numbers(x) for x in v)
    if isinstance(v, (np.ndarray, jax.Array)):
        dt = np.asarray(v).dtype
        return np.issubdtype(dt, np.number) and not np.issubdtype(dt, np.complexfloating)
    return False


def check_float_dtype(dtype, what: str = "dtype"):
    """Raise ``ValueError`` unless `dtype` is a real floating dtype (float32 or float64).

    **Returns:** the dtype as a ``numpy.dtype``.
    """
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"{what} = {dtype!r}: not a dtype; expected float32 or float64") from None
    if not np.issubdtype(dt, np.floating):
        raise ValueError(f"{what} = {dt.name}: not a floating dtype; expected float32 or float64")
    return dt


def _check_structure(vehicle_dofs, fluid, n_quad, prefix: str) -> None:
    if isinstance(vehicle_dofs, str) or not isinstance(vehicle_dofs, (tuple, list)) or not all(isinstance(d, str) for d in vehicle_dofs):
        raise ValueError(f"{prefix}vehicle_dofs = {vehicle_dofs!r}: expected a sequence of names from {VEHICLE_DOF_NAMES}")
    if not isinstance(fluid, (bool, np.bool_)):
        raise ValueError(f"{prefix}fluid = {fluid!r}: expected true or false (a bool)")  # noqa: TRY004 (bad input is a ValueError everywhere)
    if isinstance(n_quad, (bool, np.bool_)) or not isinstance(n_quad, (int, np.integer)):
        raise ValueError(f"{prefix}n_quad = {n_quad!r}: expected an integer in [1, 32]")  # noqa: TRY004 (bad input is a ValueError everywhere)


def check_field_types(obj, where: str = "config"):
    """Check the Python types of a dataclass's fields against the types of their defaults.

    A field whose default is a bool must be a bool; an int, an integer (not a bool); a
    float, a real number (int or float, not a bool); a str, a str. Fields without a default
    are not checked. Used for static settings such as `SimConfig`, whose values select code
    paths (``smooth="yes"`` would otherwise be true).

    **Raises:** ``ValueError`` naming ``where.field``, the value and the expected type.

    **Returns:** `obj` unchanged.
    """
    for f in dataclasses.fields(obj):
        if f.default is dataclasses.MISSING:
            continue
        v = getattr(obj, f.name)
        d = f.default
        is_bool = isinstance(v, (bool, np.bool_))
        if isinstance(d, bool):
            ok, want = is_bool, "true or false (a bool)"
        elif isinstance(d, int):
            ok, want = isinstance(v, (int, np.integer)) and not is_bool, "an integer"
        elif isinstance(d, float):
            ok, want = isinstance(v, (int, float, np.integer, np.floating)) and not is_bool, "a number"
        elif isinstance(d, str):
            ok, want = isinstance(v, str), "a string"
        else:
            continue
        if not ok:
            raise ValueError(f"{where}.{f.name} = {v!r}: expected {want}, got {type(v).__name__}")
    return obj


def check_state(params, name: str, x, *, batch: bool = False):
    """Check that a generalised-coordinate vector has shape (N,), N = ``params.n_dof``.

    Works on concrete arrays and on tracers (shapes are static), so it costs nothing at run
    time; public functions call it on their state arguments before any arithmetic.

    **Arguments:**
    - `params`: the `UVMSParams` (gives N).
    - `name`: the argument's name for the message, e.g. ``"zeta"``.
    - `x`: the array.
    - `batch`: accept leading batch axes, shape (..., N).

    **Raises:** ``ValueError`` such as ``zeta: expected shape (10,), got (9,)``.

    **Returns:** `x` unchanged.
    """
    n = params.n_dof
    shape = tuple(np.shape(x))
    ok = shape[-1:] == (n,) if batch else shape == (n,)
    if not ok:
        want = f"(..., {n})" if batch else f"({n},)"
        raise ValueError(f"{name}: expected shape {want}, got {shape}")
    dt = getattr(x, "dtype", None)
    if dt is not None and not (np.issubdtype(dt, np.floating) or np.issubdtype(dt, np.integer)):
        raise ValueError(f"{name}: expected real numbers, got dtype {dt}")
    return x


def _replace_one(tree, key: str, value, path: str):
    if isinstance(tree, dict):
        if key not in tree:
            raise ValueError(f"tree_replace: {path!r}: no key {key!r} (keys: {sorted(tree)})")
        return {**tree, key: value}
    if dataclasses.is_dataclass(tree) and not isinstance(tree, type):
        names = [f.name for f in dataclasses.fields(tree)]
        if key not in names:
            raise ValueError(f"tree_replace: {path!r}: {type(tree).__name__} has no field {key!r} (fields: {names})")
        return dataclasses.replace(tree, **{key: value})
    if hasattr(tree, "_replace") and hasattr(tree, "_fields"):
        if key not in tree._fields:
            raise ValueError(f"tree_replace: {path!r}: {type(tree).__name__} has no field {key!r} (fields: {list(tree._fields)})")
        return tree._replace(**{key: value})
    raise ValueError(f"tree_replace: {path!r}: cannot descend into a {type(tree).__name__} at {key!r}")


def _get_one(tree, key: str, path: str):
    if isinstance(tree, dict):
        if key not in tree:
            raise ValueError(f"tree_replace: {path!r}: no key {key!r} (keys: {sorted(tree)})")
        return tree[key]
    if not hasattr(tree, key):
        raise ValueError(f"tree_replace: {path!r}: {type(tree).__name__} has no field {key!r}")
    return getattr(tree, key)


def tree_replace(tree, path, value=None, /, **more):
    """A copy of `tree` with the leaf (or subtree) at a dotted `path` replaced.

    ``tree_replace(p, "vehicle.mass", 200.0)`` is
    ``p.replace(vehicle=p.vehicle.replace(mass=200.0))``. Works through frozen dataclasses
    (the parameter pytrees, `Gains`, `SimConfig`), NamedTuples and dicts. Several paths at
    once: ``tree_replace(p, {"vehicle.mass": 200.0, "fluid_params.density": 1000.0})``.

    **Arguments:**
    - `tree`: the pytree.
    - `path`: ``"a.b.c"`` or a sequence of names; or a dict ``{path: value}``.
    - `value`: the new value.

    **Raises:** ``ValueError`` naming the path and the missing field.

    **Returns:** the new tree (`tree` is not changed).
    """
    if more:
        raise TypeError("tree_replace: pass paths as a dict, e.g. {'vehicle.mass': 200.0}")
    if isinstance(path, dict):
        for k, v in path.items():
            tree = tree_replace(tree, k, v)
        return tree
    parts = path.split(".") if isinstance(path, str) else list(path)
    name = ".".join(str(p) for p in parts)
    if not parts or any(not isinstance(p, str) or not p for p in parts):
        raise ValueError(f"tree_replace: {name!r}: not a dotted path of field names")
    return _replace_path(tree, parts, value, name)


def _replace_path(tree, parts, value, name):
    if len(parts) == 1:
        return _replace_one(tree, parts[0], value, name)
    sub = _get_one(tree, parts[0], name)
    return _replace_one(tree, parts[0], _replace_path(sub, parts[1:], value, name), name)


def _check_common_batch(batches: dict) -> None:
    # A leading batch axis is legal only when every leaf has the same one (a stacked batch
    # of parameter sets, as vmap needs); one leaf with an extra axis is a shape error.
    if not batches:
        return
    counts = {}
    for b, _ in batches.values():
        counts[b] = counts.get(b, 0) + 1
    common = max(counts, key=lambda b: (counts[b], b == ()))
    for what, (b, shape) in batches.items():
        if b != common:
            expect = shape if common == () else common + shape
            raise ValueError(f"{what} has shape {b + shape}, expected {expect} (a leading batch axis must be shared by every leaf)")


def parameter_range(group: str, field: str) -> tuple | None:
    """The validated range of the model leaf ``group.field`` (e.g. ``("vehicle", "mass")``)
    that `validate_params` enforces: ``(low, high, low_inclusive, description)`` (high
    open), or None for a leaf without one (signs free, or checked otherwise)."""
    return _RANGES.get((group, field))


def validate_params(p: UVMSParams) -> UVMSParams:
    """Check a `UVMSParams` and raise ``ValueError`` naming the first bad field.

    Checks the static structure (vehicle_dofs, n_quad, joint count against the DH table),
    every leaf's shape and finiteness, and the allowed ranges (positive masses, radii,
    densities; non-positive hydrodynamic derivatives). Leaves that are tracers (inside
    ``jit``/``vmap``/``grad``) are skipped: validation belongs before compilation.
    Batched leaves are accepted when every leaf carries the same leading batch shape (a
    stacked batch of parameter sets); a single leaf with an extra axis (a list where a
    scalar belongs) is an error giving the expected shape. Leaves must be floating.

    **Returns:** `p` unchanged.
    """
    if not isinstance(p, UVMSParams):
        raise TypeError(f"params must be a UVMSParams, got {type(p).__name__}")
    _check_structure(p.vehicle_dofs, p.fluid, p.n_quad, "params.")
    check_method(p.evaluation, "params.evaluation")
    dofs = tuple(p.vehicle_dofs)
    if len(dofs) == 0 or any(d not in VEHICLE_DOF_NAMES for d in dofs) or len(set(dofs)) != len(dofs):
        raise ValueError(f"params.vehicle_dofs = {dofs!r}: must be a non-empty subsequence without repeats of {VEHICLE_DOF_NAMES}")
    if list(dofs) != [d for d in VEHICLE_DOF_NAMES if d in dofs]:
        raise ValueError(f"params.vehicle_dofs = {dofs!r}: must be in the order {VEHICLE_DOF_NAMES}")
    if not (1 <= p.n_quad <= 32):
        raise ValueError(f"params.n_quad = {p.n_quad!r}: must be an integer in [1, 32]")
    n = p.arm.n_joints
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"params.arm.n_joints = {n!r}: must be an integer >= 1")
    shapes = dict(_SHAPES)
    for name in ("alpha", "a", "d", "theta_offset", "link_radius"):
        shapes[("arm", name)] = (n,)
    # The link density is one value or one per link: told apart by the vehicle mass's batch.
    rho, mass = p.arm.density, p.vehicle.mass
    if _is_concrete(rho) and _is_concrete(mass) and np.ndim(rho) == np.ndim(mass) + 1:
        shapes[("arm", "density")] = (n,)
    batches = {}
    for (group, field), shape in shapes.items():
        x = getattr(getattr(p, group), field)
        if not _is_concrete(x):
            continue
        x = np.asarray(x)
        what = f"params.{group}.{field}"
        if x.shape[x.ndim - len(shape) :] != shape or x.ndim < len(shape):
            if group == "arm" and len(shape) == 1 and shape[0] == n:
                raise ValueError(
                    f"{what} has shape {x.shape}: the DH table must have one row per joint (n_joints = {n}), expected shape ({n},)"
                )
            raise ValueError(f"{what} has shape {x.shape}, expected {shape}")
        if not (np.issubdtype(x.dtype, np.floating)):
            raise ValueError(f"{what} has dtype {x.dtype}: expected a floating dtype (float32 or float64)")
        batches[what] = (x.shape[: x.ndim - len(shape)], shape)
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{what} = {x.tolist()}: must be finite")
        if (group, field) in _RANGES:
            lo, hi, lo_incl, desc = _RANGES[(group, field)]
            ok = (x >= lo if lo_incl else x > lo) & (x <= hi)
            if not np.all(ok):
                raise ValueError(f"{what} = {x.tolist()}: allowed range is {desc}")
    _check_common_batch(batches)
    if p.joint_limits is not None:
        from .dynamics._limits import validate_joint_limits

        validate_joint_limits(p.joint_limits, n, "params.joint_limits")
    d, a = p.arm.d, p.arm.a
    if _is_concrete(d) and _is_concrete(a):
        d, a = np.asarray(d), np.asarray(a)
        a_next = np.concatenate([a[..., 1:], np.zeros_like(a[..., :1])], -1)
        length = np.abs(d) + np.abs(a_next)
        if np.any(length <= 0):
            i = int(np.argwhere(length.reshape(-1, n) <= 0)[0, 1])
            raise ValueError(
                f"params.arm.d[{i}] and params.arm.a[{i + 1 if i + 1 < n else '-'}]: link {i + 1} has zero "
                "length (|d_i| + |a_i| must be in (0, inf) m), so it has no inertia and M_zeta is singular"
            )
    return p
