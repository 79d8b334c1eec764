"""Reading and writing parameter pytrees as TOML (Python's ``tomllib`` reads; a small
writer emits the flat tables used here, so no extra dependency is needed).

A configuration file has one table per parameter group, each key a field name:

    [vehicle]          # VehicleParams fields
    mass = 180.0
    [arm]              # ArmParams fields (n_joints follows the DH table length)
    [fluid]            # FluidParams fields
    [uncertainty]      # UncertaintyParams fields
    [model]            # vehicle_dofs = ["x", "y", "z", "psi"], fluid = true, n_quad = 6
    [joint_limits]     # the plant's joint stops (uvms_jax.dynamics.JointLimits): q_min, q_max,
                       # stiffness, damping (one per joint), width, smooth; enabled = false removes them
    [gains]            # control gains (uvms_jax.control.gains_from_dict)
    [clik], [trajectory], [disturbance], [simulation]   # see uvms_jax.simulation

Any key may be omitted (the paper's value is kept); unknown keys are errors.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib

import jax.numpy as jnp
import numpy as np

from ._params import (
    VEHICLE_DOF_NAMES,
    UVMSParams,
    _is_real_numbers,
    _read_numbers,
    tree_replace,
    validate_params,
)
from .files import atomic_write

__all__ = [
    "PARAM_TABLES",
    "dump_toml",
    "load_toml",
    "params_from_dict",
    "params_to_dict",
    "pytree_from_dict",
    "pytree_to_dict",
    "write_toml",
]

_GROUPS = {"vehicle": "vehicle", "arm": "arm", "fluid": "fluid_params", "uncertainty": "uncertainty"}
_STATIC_ARM = ("n_joints",)


def load_toml(path, option: str | None = None) -> dict:
    """Parse a TOML file into a dict.

    A missing file, a folder, a FIFO or device, a file over ``uvms_jax.reliability.MAX_INPUT_BYTES``,
    one that is not UTF-8 text, an unreadable file or a syntax error raises a one-line
    ``ValueError`` naming the file (and `option`, the command-line option that gave it).
    """
    from .reliability import check_input_file

    name = f"{option} {os.fspath(path)}" if option else os.fspath(path)
    # A regular file of bounded size, UTF-8 text: a FIFO or /dev/zero is refused before any read.
    check_input_file(path, option or "file")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{name}: not valid TOML ({e})") from None
    except OSError as e:
        raise ValueError(f"{name}: cannot be read ({e.strerror or e})") from None


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, int):
        return str(v)
    v = float(v)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


def dump_toml(d: dict) -> str:
    """Serialise a dict of tables (nested one level, values scalars or lists) to TOML."""
    lines = []
    top = {k: v for k, v in d.items() if not isinstance(v, dict)}
    for k, v in top.items():
        lines.append(f"{k} = {_fmt(v)}")
    for name, table in d.items():
        if not isinstance(table, dict):
            continue
        lines.append("")
        lines.append(f"[{name}]")
        for k, v in table.items():
            if isinstance(v, dict):
                raise ValueError(f"dump_toml: table [{name}] key {k!r}: nested tables are not supported")  # noqa: TRY004 (bad input is a ValueError everywhere)
            lines.append(f"{k} = {_fmt(v)}")
    return "\n".join(lines).lstrip("\n") + "\n"


def write_toml(path, d: dict) -> None:
    """Write `d` as TOML atomically (`uvms_jax.files.atomic_write`: temporary file, then
    rename; a failed write removes it and raises `ResultWriteError` naming `path`)."""
    atomic_write(path, dump_toml(d))


def _to_py(x):
    a = np.asarray(x)
    return a.item() if a.ndim == 0 else a.tolist()


def pytree_to_dict(obj, skip=()) -> dict:
    """Fields of a parameter dataclass as plain floats/lists."""
    return {f.name: _to_py(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.name not in skip}


def _check_table(d, where: str) -> dict:
    if not isinstance(d, dict):
        raise ValueError(f"[{where}]: expected a table of keys, got {type(d).__name__} {d!r}")  # noqa: TRY004 (bad input is a ValueError everywhere)
    return d


def pytree_from_dict(base, d: dict, where: str, static=(), shapes=None):
    """Replace fields of `base` by the values in `d`, strictly.

    Each value must be a real number or a list of them (not a bool or a string), of exactly
    the shape of the field it replaces (or ``shapes[name]``), and finite; the leaf keeps the
    dtype of `base`'s leaf. Unknown keys raise too.

    **Raises:** ``ValueError`` naming ``[where] key`` and the expected shape or type.
    """
    _check_table(d, where)
    names = {f.name for f in dataclasses.fields(base)} - set(static)
    shapes = shapes or {}
    kw = {}
    for k, v in d.items():
        if k not in names:
            raise ValueError(f"[{where}] unknown key {k!r}; allowed keys: {sorted(names)}")
        old = jnp.asarray(getattr(base, k))
        want = tuple(shapes.get(k, old.shape))
        desc = "a number" if want == () else f"{want[0]} numbers" if len(want) == 1 else f"an array of shape {want}"
        x = _read_numbers(v, f"[{where}] {k}", want, desc, f"{desc} (shape {want})")
        kw[k] = jnp.asarray(x, dtype=old.dtype)
    return base.replace(**kw)


def params_to_dict(p: UVMSParams) -> dict:
    """`UVMSParams` as TOML-ready tables (vehicle, arm, fluid, uncertainty, model)."""
    out = {t: pytree_to_dict(getattr(p, g), skip=_STATIC_ARM) for t, g in _GROUPS.items()}
    out["model"] = {"vehicle_dofs": list(p.vehicle_dofs), "fluid": bool(p.fluid), "n_quad": int(p.n_quad)}
    if p.joint_limits is not None:
        out["joint_limits"] = {**pytree_to_dict(p.joint_limits, skip=("smooth",)), "smooth": bool(p.joint_limits.smooth)}
    return out


#: The tables `params_from_dict` reads.
PARAM_TABLES = ("model", *_GROUPS, "joint_limits")
_LIMIT_KEYS = ("q_min", "q_max", "stiffness", "damping")


def _joint_limits_from_dict(d: dict, base, n: int):
    """The ``[joint_limits]`` table on top of `base` (a `JointLimits` or None): missing keys
    keep the base's values; without a base q_min, q_max, stiffness and damping are needed
    (width defaults to 1e-3 rad, smooth to false); ``enabled = false`` removes the stops."""
    from .dynamics._limits import joint_limits, validate_joint_limits

    d = dict(_check_table(d, "joint_limits"))
    enabled = d.pop("enabled", True)
    if not isinstance(enabled, bool):
        raise ValueError(f"[joint_limits] enabled = {enabled!r}: expected true or false")  # noqa: TRY004 (bad input is a ValueError everywhere)
    if not enabled:
        if d:
            raise ValueError(f"[joint_limits] enabled = false: no other key allowed, got {sorted(d)}")
        return None
    smooth = d.pop("smooth", base.smooth if base is not None else False)
    if not isinstance(smooth, bool):
        raise ValueError(f"[joint_limits] smooth = {smooth!r}: expected true or false")  # noqa: TRY004 (bad input is a ValueError everywhere)
    if base is None:
        missing = [k for k in _LIMIT_KEYS if k not in d]
        if missing:
            raise ValueError(f"[joint_limits] missing key(s) {missing}: the model has no joint stops to start from")
        for k in _LIMIT_KEYS:
            v = d[k]
            if not _is_real_numbers(v) or np.shape(v) != (n,):
                raise ValueError(f"[joint_limits] {k} = {v!r}: expected {n} numbers, one per joint")
        base = joint_limits(*(np.asarray(d.pop(k), float) for k in _LIMIT_KEYS), n_joints=n)
    lim = pytree_from_dict(base, d, "joint_limits", static=("smooth",)).replace(smooth=smooth)
    return validate_joint_limits(lim, n, "[joint_limits]")


_PER_JOINT = ("alpha", "a", "d", "theta_offset", "link_radius")


def params_from_dict(d: dict, base: UVMSParams | None = None) -> UVMSParams:
    """Build `UVMSParams` from tables (missing keys keep `base`, default the paper's).

    Reads the tables ``[model]``, ``[vehicle]``, ``[arm]``, ``[fluid]``,
    ``[uncertainty]`` and ``[joint_limits]`` (the plant's joint stops); any other table is an error (pass a job file's other tables
    elsewhere, e.g. ``{k: d[k] for k in PARAM_TABLES if k in d}``). Types and shapes are
    strict (`pytree_from_dict`): ``fluid`` a bool, ``n_quad`` an integer, ``vehicle_dofs``
    a list of names, every array the shape of the field. The joint count follows the
    length of the DH table given in ``[arm]``; the result is validated (``ValueError``
    naming the field and its allowed range).
    """
    from ._params import paper_params

    if not isinstance(d, dict):
        raise ValueError(f"parameters: expected a mapping of tables, got {type(d).__name__}")  # noqa: TRY004 (bad input is a ValueError everywhere)
    unknown = sorted(set(d) - set(PARAM_TABLES))
    if unknown:
        raise ValueError(f"unknown table(s) {unknown}; allowed: {sorted(PARAM_TABLES)}")
    model = dict(_check_table(d.get("model", {}), "model"))
    bad = set(model) - {"vehicle_dofs", "fluid", "n_quad"}
    if bad:
        raise ValueError(f"[model] unknown key(s) {sorted(bad)}; allowed: ['fluid', 'n_quad', 'vehicle_dofs']")
    dofs = model.get("vehicle_dofs", base.vehicle_dofs if base is not None else ("x", "y", "z", "psi"))
    if isinstance(dofs, str) or not isinstance(dofs, (list, tuple)) or not all(isinstance(x, str) for x in dofs):
        raise ValueError(f"[model] vehicle_dofs = {dofs!r}: expected a list of names from {VEHICLE_DOF_NAMES}")
    fluid = model.get("fluid", base.fluid if base is not None else True)
    if not isinstance(fluid, bool):
        raise ValueError(f"[model] fluid = {fluid!r}: expected true or false")  # noqa: TRY004 (bad input is a ValueError everywhere)
    n_quad = model.get("n_quad", base.n_quad if base is not None else 6)
    if isinstance(n_quad, bool) or not isinstance(n_quad, int):
        raise ValueError(f"[model] n_quad = {n_quad!r}: expected an integer in [1, 32]")  # noqa: TRY004 (bad input is a ValueError everywhere)
    if base is None:
        base = paper_params(vehicle_dofs=tuple(dofs))
    p = tree_replace(base, {"vehicle_dofs": tuple(dofs), "fluid": fluid, "n_quad": n_quad})
    for table, group in _GROUPS.items():
        if table not in d:
            continue
        sub = _check_table(d[table], table)
        shapes = None
        if table == "arm" and "d" in sub:
            if not _is_real_numbers(sub["d"]) or np.ndim(sub["d"]) != 1:
                raise ValueError(f"[arm] d = {sub['d']!r}: expected a list of numbers, one per joint")
            n = len(sub["d"])
            shapes = {k: (n,) for k in _PER_JOINT}
            arm = getattr(p, group)
            stale = [
                k for k in (*_PER_JOINT, "density") if k not in sub and np.ndim(getattr(arm, k)) == 1 and np.shape(getattr(arm, k))[0] != n
            ]
            if stale:
                raise ValueError(
                    f"[arm] d has {n} rows, the model's arm has {arm.n_joints} joints: give {', '.join(stale)} "
                    f"with {n} rows too (one per joint), or d with {arm.n_joints}"
                )
        new = pytree_from_dict(getattr(p, group), sub, table, static=_STATIC_ARM if table == "arm" else (), shapes=shapes)
        if shapes is not None:
            new = tree_replace(new, "n_joints", len(sub["d"]))
        p = tree_replace(p, group, new)
    if "joint_limits" in d:
        p = p.replace(joint_limits=_joint_limits_from_dict(d["joint_limits"], p.joint_limits, p.n_joints))
    return validate_params(p)
