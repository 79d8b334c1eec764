"""Reading and writing parameter pytrees as TOML (Python's ``tomllib`` reads; a small
writer emits the flat tables used here, so no extra dependency is needed).

A configuration file has one table per parameter group, each key a field name:

    [vehicle]          # VehicleParams fields
    mass = 180.0
    [arm]              # ArmParams fields (n_joints follows the DH table length)
    [fluid]            # FluidParams fields
    [uncertainty]      # UncertaintyParams fields
    [model]            # vehicle_dofs = ["x", "y", "z", "psi"], fluid = true, n_quad = 6
    [gains]            # control gains (uvms_jax.control.gains_from_dict)
    [clik], [trajectory], [disturbance], [simulation]   # see uvms_jax.simulation

Any key may be omitted (the paper's value is kept); unknown keys are errors.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from typing import Any

import jax.numpy as jnp
import numpy as np

from ._params import UVMSParams, validate_params

__all__ = [
    "load_toml",
    "dump_toml",
    "write_toml",
    "pytree_to_dict",
    "pytree_from_dict",
    "params_to_dict",
    "params_from_dict",
]

_GROUPS = {"vehicle": "vehicle", "arm": "arm", "fluid": "fluid_params", "uncertainty": "uncertainty"}
_STATIC_ARM = ("n_joints",)


def load_toml(path) -> dict:
    """Parse a TOML file into a dict (``ValueError`` naming the file on a syntax error)."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{os.fspath(path)}: not valid TOML ({e})") from None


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
                raise ValueError(f"dump_toml: table [{name}] key {k!r}: nested tables are not supported")
            lines.append(f"{k} = {_fmt(v)}")
    return "\n".join(lines).lstrip("\n") + "\n"


def write_toml(path, d: dict) -> None:
    """Write `d` as TOML atomically (temporary file, then rename)."""
    tmp = f"{os.fspath(path)}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        f.write(dump_toml(d))
    os.replace(tmp, path)


def _to_py(x):
    a = np.asarray(x)
    return a.item() if a.ndim == 0 else a.tolist()


def pytree_to_dict(obj, skip=()) -> dict:
    """Fields of a parameter dataclass as plain floats/lists."""
    return {f.name: _to_py(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.name not in skip}


def pytree_from_dict(base, d: dict, where: str, static=()):
    """Replace fields of `base` by the values in `d`; unknown keys raise ``ValueError``."""
    names = {f.name for f in dataclasses.fields(base)} - set(static)
    kw = {}
    for k, v in d.items():
        if k not in names:
            raise ValueError(f"[{where}] unknown key {k!r}; allowed keys: {sorted(names)}")
        old = getattr(base, k)
        try:
            kw[k] = jnp.asarray(v, dtype=jnp.asarray(old).dtype)
        except (TypeError, ValueError):
            raise ValueError(f"[{where}] {k} = {v!r}: expected a number or a list of numbers") from None
    return base.replace(**kw)


def params_to_dict(p: UVMSParams) -> dict:
    """`UVMSParams` as TOML-ready tables (vehicle, arm, fluid, uncertainty, model)."""
    out = {t: pytree_to_dict(getattr(p, g), skip=_STATIC_ARM) for t, g in _GROUPS.items()}
    out["model"] = {"vehicle_dofs": list(p.vehicle_dofs), "fluid": bool(p.fluid), "n_quad": int(p.n_quad)}
    return out


def params_from_dict(d: dict, base: UVMSParams | None = None) -> UVMSParams:
    """Build `UVMSParams` from tables (missing keys keep `base`, default the paper's).

    The joint count follows the length of the DH table given in ``[arm]``; the result is
    validated (``ValueError`` naming the field and its allowed range).
    """
    from ._params import paper_params

    model = dict(d.get("model", {}))
    unknown = set(model) - {"vehicle_dofs", "fluid", "n_quad"}
    if unknown:
        raise ValueError(f"[model] unknown key(s) {sorted(unknown)}; allowed: ['fluid', 'n_quad', 'vehicle_dofs']")
    if base is None:
        base = paper_params(vehicle_dofs=tuple(model.get("vehicle_dofs", ("x", "y", "z", "psi"))))
    p = base.replace(
        vehicle_dofs=tuple(model.get("vehicle_dofs", base.vehicle_dofs)),
        fluid=bool(model.get("fluid", base.fluid)),
        n_quad=int(model.get("n_quad", base.n_quad)),
    )
    for table, group in _GROUPS.items():
        if table in d:
            sub = getattr(p, group)
            new = pytree_from_dict(sub, d[table], table, static=_STATIC_ARM if table == "arm" else ())
            if table == "arm" and "d" in d[table]:
                new = new.replace(n_joints=int(np.asarray(d[table]["d"]).shape[-1]))
            p = p.replace(**{group: new})
    return validate_params(p)
