"""Controller and observer gains of Table 4 as a pytree.

Every field is a pytree leaf (differentiable, batchable with ``vmap``). Per-coordinate gains
(the diagonals of C_1..C_4, K_d1, K_p1, K_1 and the vectors alpha_2, alpha_3, beta_1, eps_1)
have shape (n,), n being the number of generalised coordinates (10 in Section 4); the others
are scalars. ``alpha_1`` is not a field: it follows from alpha_2 by Lemma 1,
``alpha_1 = alpha_2 / (2 - alpha_2)`` (Section 3.1).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._params import _is_concrete, _is_real_numbers, check_float_dtype

__all__ = [
    "Domain",
    "GAIN_DOMAINS",
    "POSITIVE",
    "UNIT",
    "PER_COORDINATE_FIELDS",
    "SCALAR_FIELDS",
    "Gains",
    "gains_from_dict",
    "gains_to_dict",
    "paper_gains",
    "validate_gains",
]

#: Fields of shape (n,), one value per generalised coordinate.
PER_COORDINATE_FIELDS = ("c1", "c2", "c3", "c4", "alpha2", "alpha3", "beta1", "eps1", "kd1", "kp1", "k1")
#: Scalar fields.
SCALAR_FIELDS = ("rho1", "rho2", "rho3", "rho4", "rho5", "gamma1", "alpha4")


@dataclasses.dataclass(frozen=True)
class Gains:
    """Gains of the NFTSM surface, the ESO, the control laws and the adaptive laws (Table 4).

    **Fields** (Table 4 value in brackets):
    - `c1`, `c2`, `c3`, `c4`: diagonals of C_1..C_4, Eqs. (20)-(21) [1, 2, 3, 4]. `c4` is not
      printed in Table 4; 4 is assumed (NOTES.md).
    - `alpha2`, `alpha3`: exponents of Eqs. (20)-(21) in (0, 1) [0.95, 0.9].
    - `beta1`: exponent of Eq. (21), >= 1 [1.1].
    - `eps1`: ESO boundary-layer width of Eq. (27) [0.02].
    - `kd1`, `kp1`: PID-ESO gains of Eq. (43) [2, 1].
    - `k1`: diagonal of K_1, Eqs. (29), (47), (49) [2].
    - `rho1`, `rho2`, `rho3`, `gamma1`: ESO gains of Eq. (26) [5, 8, 6, 1.5].
    - `rho4`: adaptive rate of delta_hat, Eqs. (31), (44), (48) [0.01].
    - `rho5`: adaptive rate of chi_hat, Eqs. (37), (51) [5].
    - `alpha4`: exponent of the fractional PI robust term, Eqs. (35)-(36), (50) [0.9].
    """

    c1: Any
    c2: Any
    c3: Any
    c4: Any
    alpha2: Any
    alpha3: Any
    beta1: Any
    eps1: Any
    kd1: Any
    kp1: Any
    k1: Any
    rho1: Any
    rho2: Any
    rho3: Any
    rho4: Any
    rho5: Any
    gamma1: Any
    alpha4: Any

    @property
    def alpha1(self):
        """``alpha_1 = alpha_2 / (2 - alpha_2)`` (Lemma 1, Section 3.1); 0.9048 for Table 4."""
        return self.alpha2 / (2.0 - self.alpha2)

    @property
    def n(self) -> int:
        """Number of generalised coordinates (the trailing length of the per-coordinate gains)."""
        return int(jnp.shape(self.c1)[-1])

    def replace(self, **kw) -> Gains:
        """A copy with the named fields replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **kw)


jax.tree_util.register_dataclass(Gains, data_fields=[f.name for f in dataclasses.fields(Gains)], meta_fields=[])

_PAPER_VALUES = {
    "c1": 1.0,
    "c2": 2.0,
    "c3": 3.0,
    "c4": 4.0,  # not printed in Table 4: assumed (NOTES.md)
    "alpha2": 0.95,
    "alpha3": 0.9,
    "beta1": 1.1,
    "eps1": 0.02,
    "kd1": 2.0,
    "kp1": 1.0,
    "k1": 2.0,
    "rho1": 5.0,
    "rho2": 8.0,
    "rho3": 6.0,
    "rho4": 0.01,
    "rho5": 5.0,
    "gamma1": 1.5,
    "alpha4": 0.9,
}


class Domain(NamedTuple):
    """The interval a gain lives in: ``(low, high)``, closed at `low` when `low_closed`
    (``high`` is open; ``math.inf`` for none). One declaration serves the checks
    (`validate_gains`, `contains`) and the tuner's unconstrained maps
    (``tuning.Parameterisation``: exp on (0, inf), low + softplus on (low, inf), a scaled
    sigmoid on a finite interval)."""

    low: float = 0.0
    high: float = math.inf
    low_closed: bool = False

    def describe(self) -> str:
        """The interval as text, e.g. ``(0, inf)``, ``[1, inf)``."""
        return f"{'[' if self.low_closed else '('}{self.low:g}, {self.high:g})"

    def contains(self, x) -> np.ndarray:
        """Element-wise membership of `x` (NumPy)."""
        x = np.asarray(x)
        return ((x >= self.low) if self.low_closed else (x > self.low)) & (x < self.high)


#: Positive gains, (0, inf).
POSITIVE = Domain(0.0)
#: The exponents in (0, 1).
UNIT = Domain(0.0, 1.0)
#: The domain of every field of `Gains` (Section 3, Table 4; Lemma 1 for alpha2): the one
#: home of the gains' ranges.
GAIN_DOMAINS = {
    **{k: POSITIVE for k in ("c1", "c2", "c3", "c4", "kd1", "kp1", "k1", "eps1")},
    **{k: POSITIVE for k in ("rho1", "rho2", "rho3", "rho4", "rho5")},
    **{k: UNIT for k in ("alpha2", "alpha3", "alpha4")},
    "beta1": Domain(1.0, low_closed=True),
    "gamma1": Domain(1.0),
}


def paper_gains(model=None, dtype=None, *, n: int | None = None) -> Gains:
    """The gains of Table 4 (with the assumed ``c4 = 4`` of NOTES.md), one value per
    generalised coordinate for the per-coordinate gains. Table 4 is shared by the four
    cases, so no case is an argument.

    **Arguments:**
    - `model`: the model the gains are for, a `UVMSParams` or a `Scenario` (their
      coordinate count is taken), or an integer coordinate count; default: the 10
      coordinates of Section 4.
    - `dtype`: floating dtype of the leaves (default: JAX's default float).
    - `n`: the coordinate count by name, instead of `model`.

    **Returns:** a `Gains`.

    **Raises:** ``ValueError`` for a count below 1, or for both `model` and `n`.
    """
    if model is not None and n is not None:
        raise ValueError(f"paper_gains: give the model or n, not both (got {type(model).__name__} and n = {n!r})")
    if n is None:
        n = 10 if model is None else model
    if hasattr(n, "params") and hasattr(n.params, "n_dof"):  # a Scenario
        n = n.params.n_dof
    elif hasattr(n, "n_dof"):  # a UVMSParams
        n = n.n_dof
    if isinstance(n, bool) or not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"paper_gains: n = {n!r}: the coordinate count must be an integer >= 1 (or pass the model, paper_gains(params))")
    n = int(n)
    # An explicit dtype makes the leaves strongly typed: a later replacement by an array of
    # the same dtype then hits the same compiled program (a weak-typed default would not).
    dtype = jnp.result_type(float) if dtype is None else check_float_dtype(dtype, "paper_gains: dtype")
    kw = {k: jnp.full((n,), _PAPER_VALUES[k], dtype=dtype) for k in PER_COORDINATE_FIELDS}
    kw.update({k: jnp.asarray(_PAPER_VALUES[k], dtype=dtype) for k in SCALAR_FIELDS})
    return Gains(**kw)


def validate_gains(g: Gains, n: int | None = None) -> Gains:
    """Check a `Gains` and raise ``ValueError`` naming the first bad field and its range.

    Checks shapes (per-coordinate gains of length `n`, scalars scalar; a common leading batch
    shape is accepted), finiteness, and the ranges of Section 3 and Table 4: c1..c4, kd1,
    kp1, k1, eps1, rho1..rho5 > 0; alpha2, alpha3, alpha4 in (0, 1); beta1 >= 1;
    gamma1 > 1. (Positive c1, c2 make ``s^2 + c2 s + c1`` Hurwitz, as Lemma 1 needs.)
    Leaves that are tracers (inside ``jit``/``vmap``/``grad``) are skipped: validation belongs
    before compilation.

    **Arguments:**
    - `g`: the gains.
    - `n`: expected number of coordinates (default: the length of ``g.c1``).

    **Returns:** `g` unchanged.
    """
    if not isinstance(g, Gains):
        raise TypeError(f"gains must be a Gains, got {type(g).__name__}")
    concrete = {f.name: np.asarray(getattr(g, f.name)) for f in dataclasses.fields(Gains) if _is_concrete(getattr(g, f.name))}
    if n is None and "c1" in concrete and concrete["c1"].ndim >= 1:
        n = concrete["c1"].shape[-1]
    batches = {}
    for name in PER_COORDINATE_FIELDS:
        if name not in concrete:
            continue
        x = concrete[name]
        if x.ndim < 1 or (n is not None and x.shape[-1] != n):
            raise ValueError(f"gains.{name} has shape {x.shape}: per-coordinate gains must have length n = {n}")
        batches[name] = x.shape[:-1]
    for name in SCALAR_FIELDS:
        if name in concrete:
            batches[name] = concrete[name].shape
    # One leading batch shape for every leaf (a stacked batch of gain sets) or none.
    counts = {}
    for b in batches.values():
        counts[b] = counts.get(b, 0) + 1
    common = max(counts, key=lambda b: (counts[b], b == ())) if counts else ()
    for name, b in batches.items():
        if b != common:
            per = name in PER_COORDINATE_FIELDS
            want = common + ((n,) if per else ())
            what = f"per-coordinate gains have shape {want}" if per else f"must be a scalar (shape {want})"
            shape = concrete[name].shape
            raise ValueError(f"gains.{name} has shape {shape}: {what} (a leading batch axis must be shared by every gain)")
    for name, x in concrete.items():
        if not np.issubdtype(x.dtype, np.number) or np.issubdtype(x.dtype, np.complexfloating):
            raise ValueError(f"gains.{name} has dtype {x.dtype}: must be real")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"gains.{name} = {x.tolist()}: must be finite")
        dom = GAIN_DOMAINS[name]
        if not np.all(dom.contains(x)):
            raise ValueError(f"gains.{name} = {x.tolist()}: allowed range is {dom.describe()}")
    return g


def gains_to_dict(g: Gains) -> dict:
    """Plain-Python form of a `Gains` (floats and lists of floats), e.g. for TOML.

    **Arguments:** `g`: the gains (concrete values).

    **Returns:** ``{field: float | list[float]}`` for every field (not the derived alpha1).
    """
    return {f.name: np.asarray(getattr(g, f.name)).tolist() for f in dataclasses.fields(Gains)}


def gains_from_dict(d: dict, n: int, base: Gains | None = None) -> Gains:
    """Build a `Gains` from a plain mapping, e.g. a TOML table; inverse of `gains_to_dict`.

    Keys not given keep the value of `base`. A scalar given for a per-coordinate field is
    broadcast to length `n`. The result is checked with `validate_gains`.

    **Arguments:**
    - `d`: ``{field: number | list of numbers}``; unknown keys raise ``ValueError``.
    - `n`: number of generalised coordinates.
    - `base`: gains to start from (default ``paper_gains(n)``); its dtype is kept.

    **Returns:** a validated `Gains`.
    """
    base = paper_gains(n) if base is None else validate_gains(base, n)
    names = PER_COORDINATE_FIELDS + SCALAR_FIELDS
    kw = {}
    for key, value in d.items():
        if key == "alpha1":
            raise ValueError(
                "gains key 'alpha1' is not a field: it is derived, alpha1 = alpha2 / (2 - alpha2) (Lemma 1); set 'alpha2' instead"
            )
        if key not in names:
            raise ValueError(f"unknown gains key {key!r}: allowed keys are {names}")
        dtype = jnp.asarray(getattr(base, key)).dtype
        per = key in PER_COORDINATE_FIELDS
        want = f"a number or a list of {n} numbers" if per else "a number"
        if not _is_real_numbers(value):
            raise ValueError(f"gains.{key} = {value!r}: expected {want}")
        try:
            x = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"gains.{key} = {value!r}: expected {want}") from err
        if per and x.ndim == 0:
            x = np.full((n,), float(x))
        if x.shape != ((n,) if per else ()):
            rule = f"per-coordinate gains must have length n = {n}" if per else "must be a scalar (shape ())"
            raise ValueError(f"gains.{key} has shape {x.shape}: {rule}; expected {want}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"gains.{key} = {x.tolist()}: must be finite")
        kw[key] = jnp.asarray(x, dtype=dtype)
    return validate_gains(base.replace(**kw), n)
