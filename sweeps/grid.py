"""Gain grids: every combination of a few gains' values, as one batched `Gains`.

A grid is a mapping from field names of `uvms_jax.control.Gains` to 1-D arrays of values.
`gain_grid` forms the Cartesian product (the first name varies slowest) and stacks the
resulting gain sets along a leading axis, so a batched rollout with the gains batched
(``in_axes=(None or 0, 0, None)``, see `sweeps.batched_rollout`) runs every grid point in
one compiled program. A per-coordinate gain (``c1``, ``k1``, ...) set by a grid takes the
same value on every coordinate.

Specifications as the command line and the ``[grid]`` table read them (`parse_grid_spec`):

- ``"2:10:8"``: 8 values from 2 to 10, equally spaced (``numpy.linspace``);
- ``"log:1e-4:0.02:7"``: 7 values from 1e-4 to 0.02, equally spaced in log (``numpy.geomspace``);
- ``"1,2,5"`` or a TOML list ``[1, 2, 5]``: these values; a single number: one value.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np

from uvms_jax.control import Gains, validate_gains

__all__ = ["GAIN_NAMES", "MAX_GRID_POINTS", "gain_grid", "grid_from_dict", "parse_grid_args", "parse_grid_spec", "stack_gains"]

#: Most points a grid may have (one axis's count, and the product of the counts): each
#: point is at least one rollout, and its gains are stored for every point at once.
MAX_GRID_POINTS = 10**6

#: The names a grid may vary: the fields of `Gains`.
GAIN_NAMES = tuple(f.name for f in dataclasses.fields(Gains))


def stack_gains(gains_list) -> Gains:
    """Stack gain sets along a new leading axis (for a rollout vmapped over the gains).

    **Arguments:**
    - `gains_list`: a non-empty sequence of `Gains` with the same shapes.

    **Returns:** one `Gains` whose every leaf has a leading axis of length ``len(gains_list)``.
    """
    gains_list = list(gains_list)
    if not gains_list:
        raise ValueError("stack_gains: got no gain sets")
    for g in gains_list:
        if not isinstance(g, Gains):
            raise TypeError(f"stack_gains: expected Gains, got {type(g).__name__}")
    return jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *gains_list)


def _check_name(name: str, where: str) -> None:
    if name not in GAIN_NAMES:
        raise ValueError(f"{where} {name!r}: not a gain; allowed names are the fields of Gains: {', '.join(GAIN_NAMES)}")


def _number(text, name: str, where: str) -> float:
    if isinstance(text, bool):
        raise ValueError(f"{where} {name} = {text!r}: expected a number")  # noqa: TRY004 - a bad input value: one-line usage error
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{where} {name}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{where} {name} = {text!r}: values must be finite")
    return v


def parse_grid_spec(name: str, spec, where: str = "--grid") -> np.ndarray:
    """The values of one grid axis from its specification (see the module docstring).

    **Arguments:**
    - `name`: the gain's name (a field of `Gains`).
    - `spec`: ``"start:stop:count"``, ``"log:start:stop:count"``, ``"v1,v2,..."``, a
      number, or a list of numbers.
    - `where`: how the error messages name the source (``--grid``, ``[grid]``).

    **Returns:** a float64 array of the values (at least one).

    **Raises:** ``ValueError`` (one line, naming the gain) for an unknown name, a count
    below 1, an empty range (start = stop with more than one value), a log range that
    does not stay positive, or values that are not finite numbers.
    """
    _check_name(name, where)
    if isinstance(spec, (list, tuple)):
        vals = [_number(v, name, where) for v in spec]
    elif isinstance(spec, (int, float)) and not isinstance(spec, bool):
        vals = [_number(spec, name, where)]
    elif isinstance(spec, str):
        parts = spec.strip().split(":")
        log = parts[0].strip().lower() == "log"
        if log:
            parts = parts[1:]
        if len(parts) == 3:
            start, stop = (_number(p, name, where) for p in parts[:2])
            try:
                count = int(parts[2])
            except ValueError:
                raise ValueError(f"{where} {name}={spec}: count {parts[2]!r} is not an integer") from None
            if count < 1:
                raise ValueError(f"{where} {name}={spec}: count = {count}: allowed range is [1, inf)")
            if count > MAX_GRID_POINTS:  # refused before the values are formed
                raise ValueError(
                    f"{where} {name}={spec}: count = {count}: at most {MAX_GRID_POINTS} grid points; allowed range is [1, {MAX_GRID_POINTS}]"
                )
            if count > 1 and start == stop:
                raise ValueError(f"{where} {name}={spec}: empty range (start = stop = {start:g}) for {count} values")
            if log and (start <= 0 or stop <= 0):
                raise ValueError(f"{where} {name}={spec}: a log range needs start and stop in (0, inf)")
            vals = (np.geomspace if log else np.linspace)(start, stop, count).tolist()
        elif len(parts) == 1 and not log:
            vals = [_number(v, name, where) for v in parts[0].split(",") if v.strip()]
        else:
            raise ValueError(f"{where} {name}={spec}: expected start:stop:count, log:start:stop:count or v1,v2,...")
    else:
        raise ValueError(f"{where} {name} = {spec!r}: expected start:stop:count, log:start:stop:count, a number or a list")  # noqa: TRY004
    if not vals:
        raise ValueError(f"{where} {name}={spec}: empty range (no values)")
    return np.asarray(vals, np.float64)


def parse_grid_args(items) -> dict:
    """``{name: values}`` from command-line items ``NAME=SPEC`` (``--grid rho1=2:10:8 c1=0.5:2:4``)."""
    grid = {}
    for item in items:
        name, sep, spec = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--grid {item!r}: expected NAME=start:stop:count (e.g. rho1=2:10:8)")
        if name in grid:
            raise ValueError(f"--grid {name}: given twice")
        grid[name] = parse_grid_spec(name, spec)
    return grid


def grid_from_dict(d: dict, where: str = "[grid]") -> dict:
    """``{name: values}`` from a ``[grid]`` TOML table (values as in `parse_grid_spec`)."""
    return {name: parse_grid_spec(name, spec, where) for name, spec in d.items()}


def gain_grid(base: Gains, values: dict, *, validate: bool = True) -> tuple[Gains, dict]:
    """Every combination of the given gains' values, stacked.

    **Arguments:**
    - `base`: the `Gains` the grid starts from (unbatched); its other fields are shared.
    - `values`: ``{name: 1-D values}`` for fields of `Gains` (``{"rho1": [2, 5, 10]}``);
      a per-coordinate gain takes each value on every coordinate. The product runs over
      the names in order, the first varying slowest.
    - `validate`: check every grid point against the ranges of `validate_gains`.

    **Returns:** ``(gains, table)``: a `Gains` whose leaves all have a leading axis of
    length G (the number of combinations), and ``{name: (G,) array}`` of each point's values.
    """
    if not values:
        raise ValueError("gain_grid: no gains to vary")
    axes = {}
    for name, v in values.items():
        _check_name(name, "grid:")
        a = np.asarray(v, np.float64).reshape(-1)
        if a.size == 0:
            raise ValueError(f"grid {name}: empty range (no values)")
        axes[name] = a
    n_pts = math.prod(len(a) for a in axes.values())  # counted before the product is formed
    if n_pts > MAX_GRID_POINTS:
        sizes = " x ".join(f"{len(a)} {k}" for k, a in axes.items())
        raise ValueError(f"grid: {sizes} = {n_pts:.3g} points; allowed at most {MAX_GRID_POINTS} grid points")
    combos = np.asarray(list(itertools.product(*axes.values())), np.float64).reshape(-1, len(axes))
    table = {name: combos[:, j] for j, name in enumerate(axes)}
    n_pts = combos.shape[0]
    leaves = {}
    for f in dataclasses.fields(Gains):
        leaf = jnp.asarray(getattr(base, f.name))
        if f.name in table:
            col = jnp.asarray(table[f.name], leaf.dtype)
            leaves[f.name] = jnp.broadcast_to(col.reshape((n_pts,) + (1,) * leaf.ndim), (n_pts, *leaf.shape))
        else:
            leaves[f.name] = jnp.broadcast_to(leaf, (n_pts, *leaf.shape))
    if validate:  # each value on its own, so the message names the gain and the value
        for name, vals in axes.items():
            leaf = jnp.asarray(getattr(base, name))
            for v in vals:
                try:
                    validate_gains(base.replace(**{name: jnp.full(leaf.shape, v, leaf.dtype)}))
                except ValueError as e:
                    raise ValueError(f"grid {name} = {v:g}: {str(e).rsplit(': ', 1)[-1]}") from None
    return Gains(**leaves), table
