"""Unconstrained parameters <-> valid controller gains (and optionally CLIKA gains).

Gradient-based tuning works on an unconstrained pytree ``theta`` (a dict of arrays, one per
tuned gain); `Parameterisation.to_gains` maps any finite ``theta`` to a `Gains` that
`uvms_jax.control.validate_gains` accepts:

- positive gains (c1..c4, kd1, kp1, k1, eps1, rho1..rho5, the CLIKA k_p, k_o):
  ``g = exp(theta)``, theta = log g;
- alpha3, alpha4 in (0, 1): ``g = sigmoid(theta)``;
- alpha2 in (`alpha2_low`, 1): ``g = lo + (1 - lo) sigmoid(theta)``. Lemma 1 asks for
  alpha2 in (1 - theta_1, 1) with a "sufficiently small" theta_1 that the paper does not
  give; ``alpha2_low = 0.8`` keeps Table 4's 0.95 well inside. alpha1 = alpha2 / (2 - alpha2)
  stays derived (Section 3.1);
- beta1 >= 1 and gamma1 > 1: ``g = 1 + softplus(theta)``.

The map of each gain follows from its declared `uvms_jax.control.Domain` (the one home of
the ranges: `GAIN_DOMAINS` for Table 4's gains, `Controller.domains` for a controller of
one's own, `Parameterisation.for_controller`): (0, inf) by exp, (low, inf) and [low, inf)
by low + softplus, a finite (low, high) by low + (high - low) sigmoid.

Each theta is clipped to a finite interval before the map (`LOG_BOUNDS`, `LOGIT_BOUNDS`),
so even extreme or huge optimiser steps give gains strictly inside their ranges in float32
and float64 (``exp``/``sigmoid``/``softplus`` would otherwise round to 0, 1 or inf). Inside
the interval the map is exact (theta = log g, logit, ...), so `from_gains` inverts it; beyond
it the gradient is zero (the parameter stops at the bound, still valid).

Per-coordinate gains (the diagonals of C_1..C_4, K_1, ...) are tuned either per coordinate
(theta of shape (n,)) or, with ``shared=True``, as one value for all n coordinates (theta of
shape (); the gain stays a uniform diagonal, as in Table 4). The gains not tuned keep the
values of the `base` gains.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from uvms_jax.control import (
    CASE_NAMES,
    CASES,
    GAIN_DOMAINS,
    PER_COORDINATE_FIELDS,
    POSITIVE,
    SCALAR_FIELDS,
    Controller,
    Domain,
    Gains,
    make_controller,
    paper_gains,
)
from uvms_jax.kinematics import ClikGains, paper_clik_gains

from .errors import OptionError

__all__ = [
    "ALPHA2_LOW",
    "CLIK_NAMES",
    "GROUPS",
    "LOGIT_BOUNDS",
    "LOG_BOUNDS",
    "TUNABLE",
    "USED_GAINS",
    "Parameterisation",
    "default_tuned",
    "resolve_tuned",
    "theta_like",
]

#: Names of the tunable CLIKA gains (K_E = diag(K_p, K_o), Eq. 10), 3 values each.
CLIK_NAMES = ("clik_k_p", "clik_k_o")
#: Every name `Parameterisation` accepts.
TUNABLE = PER_COORDINATE_FIELDS + SCALAR_FIELDS + CLIK_NAMES


#: theta interval of the log-space gains: exp(-20) = 2e-9, exp(20) = 4.9e8.
LOG_BOUNDS = (-20.0, 20.0)
#: theta interval of the sigmoid/softplus maps: sigmoid(12) = 1 - 6e-6 stays below 1 in
#: float32; 1 + softplus(-12) = 1 + 6e-6 stays above 1 in float32.
LOGIT_BOUNDS = (-12.0, 12.0)
#: Default lower end of alpha2 (Lemma 1: alpha2 in (1 - theta_1, 1), theta_1 small).
ALPHA2_LOW = 0.8

#: Named groups for the ``--tune`` option (the case-dependent "default" is `default_tuned`).
GROUPS = {
    "exponents": ("alpha2", "alpha3", "beta1", "alpha4", "gamma1"),
    "eso": ("rho1", "rho2", "rho3", "gamma1", "eps1"),
    "clik": CLIK_NAMES,
}


def _used_gains(case: int) -> tuple[str, ...]:
    """The gains that act in a case's closed loop, in `TUNABLE` order: the ones its controller
    declares (`uvms_jax.control.Controller.gains`: the law's, the adaptive rates that enter
    it, the ESO's) and the CLIKA's (Eq. 10)."""
    used = set(make_controller(case).gains) | set(CLIK_NAMES)
    return tuple(n for n in TUNABLE if n in used)


#: The gains that act in each case (read from its controller, `_used_gains`). alpha2 stands
#: for alpha1 too (alpha1 = alpha2 / (2 - alpha2)). rho4 acts only in cases 1-2 (delta_hat
#: enters their law, not that of cases 3-4); rho5 only in cases 3-4 (chi_hat).
USED_GAINS = {case: _used_gains(case) for case in CASES}


def default_tuned(case: int) -> tuple[str, ...]:
    """The gains tuned by default for a case: the gains of the case's control law, plus the
    ESO's rho1..rho3 and the adaptive rates its law uses.

    - case 1 (Eqs. 43-46): kd1, kp1, rho1..rho4;
    - case 2 (Eqs. 47-48): c1, c2, k1, rho1..rho4;
    - case 3 (Eqs. 49-51): c1, c2, k1, rho1, rho2, rho3, rho5;
    - case 4 (Theorem 2): c1..c4, k1, rho1, rho2, rho3, rho5.

    rho4 (the delta_hat rate) is left out for cases 3 and 4: delta_hat does not enter their
    control law, so its gradient is exactly zero. Exponents, eps1 and the CLIKA gains are
    opt-in (`GROUPS`).
    """
    eso = ("rho1", "rho2", "rho3")
    return {
        1: ("kd1", "kp1") + eso + ("rho4",),
        2: ("c1", "c2", "k1") + eso + ("rho4",),
        3: ("c1", "c2", "k1") + eso + ("rho5",),
        4: ("c1", "c2", "c3", "c4", "k1") + eso + ("rho5",),
    }[int(case)]


def resolve_tuned(names, case) -> tuple[str, ...]:
    """Expand group names ("default", "exponents", "eso", "clik") and check the names.

    A gain named explicitly that the case does not use (`USED_GAINS`, e.g. rho5 in case 1)
    is refused: its gradient is exactly zero and tuning it would only rewrite its value. A
    group contributes the members that the case uses.

    **Arguments:** `names`: iterable of gain names and/or group names; `case`: 1-4, or a
    `Controller` of one's own (its declared `Controller.gains`; "default" is all of them).

    **Returns:** the tuned names, in `TUNABLE` order, without duplicates.

    **Raises:** `tuning.errors.OptionError` (field ``tune``) naming the bad name and the
    allowed ones.
    """
    if isinstance(case, Controller):
        return _resolve_declared(names, case)
    used = USED_GAINS[int(case)]
    if isinstance(names, str):
        names = (names,)
    out = set()
    for name in names:
        if name == "default":
            out.update(default_tuned(case))
        elif name in GROUPS:
            out.update(n for n in GROUPS[name] if n in used)
        elif name == "alpha1":
            raise OptionError("tune", "alpha1: cannot be tuned, it is derived, alpha1 = alpha2 / (2 - alpha2) (Lemma 1); tune alpha2")
        elif name in TUNABLE and name not in used:
            raise OptionError("tune", f"{name}: not used by case {case} ({CASE_NAMES[int(case)]}); case {case} uses {', '.join(used)}")
        elif name in TUNABLE:
            out.add(name)
        else:
            raise OptionError(
                "tune",
                f"{name!r}: unknown gain; allowed for case {case}: {', '.join(used)} and the groups {', '.join(('default',) + tuple(GROUPS))}",
            )
    if not out:
        raise OptionError("tune", f"{list(names)}: no gain of case {case} to tune; case {case} uses {', '.join(used)}")
    return tuple(n for n in TUNABLE if n in out)


def _resolve_declared(names, controller: Controller) -> tuple[str, ...]:
    """`resolve_tuned` for a controller of one's own: its declared gains."""
    used = tuple(controller.gains)
    names = (names,) if isinstance(names, str) else tuple(names)
    out = set()
    for name in names:
        if name == "default":
            out.update(used)
        elif name in GROUPS:
            out.update(n for n in GROUPS[name] if n in used)
        elif name in used:
            out.add(name)
        else:
            raise OptionError("tune", f"{name!r}: not a gain the controller declares; it declares {', '.join(used) or 'none'}")
    if not out:
        raise OptionError("tune", f"{list(names)}: no declared gain of the controller to tune; it declares {', '.join(used) or 'none'}")
    return tuple(n for n in used if n in out)


def _logit(p):
    return np.log(p) - np.log1p(-p)


def _softplus_inv(y):
    # log(exp(y) - 1), stable for large y
    return y + np.log(-np.expm1(-y))


@dataclasses.dataclass(frozen=True)
class Parameterisation:
    """Static description of which gains are tuned and how (hashable: a jit static arg).

    **Fields:**
    - `tuned`: names of the tuned gains (fields of `Gains`, or "clik_k_p", "clik_k_o").
    - `n`: number of generalised coordinates (10 in Section 4).
    - `alpha2_low`: lower end of alpha2's interval (default `ALPHA2_LOW`).
    - `shared`: tune each per-coordinate gain as one value for all coordinates.
    - `domains`: ``((name, Domain), ...)`` of gains that are not Table 4's (a controller of
      one's own, `Controller.domains`); Table 4's take `GAIN_DOMAINS`, the CLIKA's (0, inf).
    - `shapes`: ``((name, shape), ...)``, the shape of each gain of `domains`.
    """

    tuned: tuple = default_tuned(4)
    n: int = 10
    alpha2_low: float = ALPHA2_LOW
    shared: bool = False
    domains: tuple = ()
    shapes: tuple = ()

    @classmethod
    def for_controller(cls, controller: Controller, gains: Any, tuned=None) -> Parameterisation:
        """The parameterisation of a controller's declared gains (`Controller.gains`, with
        their `Controller.domains`), shaped like the leaves of `gains` (any NamedTuple or
        dataclass with those fields, e.g. a law of one's own): ``tuned`` (default: every
        declared gain) are tuned, elementwise."""
        names = tuple(controller.gains if tuned is None else tuned)
        undeclared = [k for k in names if k not in dict(controller.domains)]
        if undeclared:
            raise ValueError(f"Parameterisation.for_controller: {undeclared} have no declared domain (Controller.domains)")
        shapes = tuple((k, tuple(np.shape(getattr(gains, k)))) for k in names)
        n = max((sh[-1] for _, sh in shapes if sh), default=1)
        return cls(tuned=names, n=int(n), domains=tuple(controller.domains), shapes=shapes)

    def __post_init__(self):
        object.__setattr__(self, "tuned", tuple(self.tuned))
        allowed = TUNABLE + tuple(k for k, _ in self.domains if k not in TUNABLE)
        bad = [t for t in self.tuned if t not in allowed]
        if bad:
            raise ValueError(f"Parameterisation.tuned: unknown name(s) {bad}; allowed: {allowed}")
        if len(set(self.tuned)) != len(self.tuned):
            raise ValueError(f"Parameterisation.tuned = {self.tuned}: duplicate names")
        a = self.alpha2_low
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not 0.0 <= a < 1.0:
            raise OptionError("alpha2_low", f"{a!r}: allowed range is [0, 1)")

    # -- shapes -------------------------------------------------------------------------
    def shape(self, name: str) -> tuple:
        if name in dict(self.shapes):
            return dict(self.shapes)[name]
        if name in PER_COORDINATE_FIELDS:
            return () if self.shared else (self.n,)
        if name in CLIK_NAMES:
            return (3,)
        return ()

    @property
    def size(self) -> int:
        """Number of scalar unknowns."""
        return int(sum(np.prod(self.shape(t), dtype=int) for t in self.tuned))

    # -- elementwise maps ---------------------------------------------------------------
    def domain(self, name: str) -> Domain:
        """The interval the gain `name` is mapped onto: its declared `Domain`, alpha2's
        narrowed to (`alpha2_low`, 1) (Lemma 1)."""
        if name in dict(self.domains):
            return dict(self.domains)[name]
        if name in CLIK_NAMES:
            return POSITIVE
        if name == "alpha2":
            return Domain(self.alpha2_low, 1.0)
        return GAIN_DOMAINS[name]

    def _forward(self, name, theta):
        d = self.domain(name)
        if d.high == math.inf and d.low == 0.0 and not d.low_closed:
            return jnp.exp(jnp.clip(theta, *LOG_BOUNDS))
        th = jnp.clip(theta, *LOGIT_BOUNDS)
        if d.high == math.inf:
            return d.low + jax.nn.softplus(th)
        return d.low + (d.high - d.low) * jax.nn.sigmoid(th)

    def _inverse(self, name, g):
        g = np.asarray(g, np.float64)
        d = self.domain(name)
        if d.high == math.inf and d.low == 0.0 and not d.low_closed:
            if np.any(g <= 0):
                raise ValueError(f"{name} = {g.tolist()}: must be > 0 to be tuned in log space")
            return np.clip(np.log(g), *LOG_BOUNDS)
        inside = (g > d.low) & (g < d.high)
        if not np.all(inside):
            why = " (alpha2_low)" if name == "alpha2" else ""
            raise ValueError(f"{name} = {g.tolist()}: the parameterisation needs {name} in ({d.low:g}, {d.high:g}){why}")
        if d.high == math.inf:
            th = _softplus_inv(g - d.low)
        else:
            th = _logit((g - d.low) / (d.high - d.low))
        return np.clip(th, *LOGIT_BOUNDS)

    # -- public maps ----------------------------------------------------------------------
    def to_gains(self, theta: dict, base: Gains, base_clik: ClikGains | None = None):
        """Map unconstrained parameters to gains (differentiable, jit/vmap-able).

        **Arguments:**
        - `theta`: ``{name: array}`` for every name in `tuned` (shapes: (n,) per-coordinate,
          or () if `shared`; () scalar; (3,) CLIKA).
        - `base`: `Gains` supplying every gain that is not tuned.
        - `base_clik`: `ClikGains` supplying the CLIKA gains (default the paper's).

        **Returns:** ``(gains, clik)``: a `Gains` inside the ranges of `validate_gains` and a
        `ClikGains`.
        """
        missing = [t for t in self.tuned if t not in theta]
        if missing:
            raise ValueError(f"theta lacks {missing}")
        dtype = _dtype(base)
        clik = paper_clik_gains(dtype) if base_clik is None else base_clik
        kw, ck = {}, {}
        for name in self.tuned:
            v = self._forward(name, jnp.asarray(theta[name], dtype))
            if name in CLIK_NAMES:
                ck[name[len("clik_") :]] = v
            elif name in dict(self.shapes):
                kw[name] = jnp.broadcast_to(v, jnp.shape(getattr(base, name)))
            elif name in PER_COORDINATE_FIELDS:
                kw[name] = jnp.broadcast_to(v, (self.n,))
            else:
                kw[name] = v
        gains = _replace(base, kw) if kw else base
        if ck:
            clik = clik.replace(**ck)
        return gains, clik

    def from_gains(self, gains: Gains, clik: ClikGains | None = None) -> dict:
        """Unconstrained parameters of concrete gains (inverse of `to_gains`, NumPy float64).

        Values outside a map's interval raise ``ValueError``; values beyond the clip bounds
        are clipped (their image is then the bound's).
        """
        clik = paper_clik_gains() if clik is None else clik
        out = {}
        for name in self.tuned:
            g = getattr(clik, name[len("clik_") :]) if name in CLIK_NAMES else getattr(gains, name)
            g = np.asarray(g, np.float64)
            if self.shared and name in PER_COORDINATE_FIELDS and name not in dict(self.shapes) and g.ndim:
                if not np.all(g == g.flat[0]):
                    raise ValueError(f"{name} = {g.tolist()}: shared tuning needs the same value on every coordinate")
                g = g.flat[0]
            g = np.broadcast_to(g, self.shape(name))
            out[name] = self._inverse(name, g)
        return out

    def init(self, gains: Gains | None = None, clik: ClikGains | None = None, dtype=None) -> dict:
        """theta of `gains` (default the paper's Table 4) as JAX arrays of `dtype`."""
        gains = paper_gains(self.n) if gains is None else gains
        dtype = dtype if dtype is not None else _dtype(gains)
        return {k: jnp.asarray(v, dtype) for k, v in self.from_gains(gains, clik).items()}


def _dtype(gains):
    """The floating dtype of a gains pytree (its first leaf's, at least float)."""
    return jnp.result_type(jax.tree_util.tree_leaves(gains)[0], 1.0)


def _replace(gains, kw: dict):
    """`gains` with the fields of `kw` replaced: ``replace`` (`Gains`), ``_replace``
    (a NamedTuple) or `dataclasses.replace`."""
    if hasattr(gains, "replace"):
        return gains.replace(**kw)
    if hasattr(gains, "_replace"):
        return gains._replace(**kw)
    return dataclasses.replace(gains, **kw)


def theta_like(p: Parameterisation, values: Any, dtype=None) -> dict:
    """A theta dict of `p` from a flat vector (in `p.tuned` order), e.g. random tests."""
    values = np.asarray(values, np.float64).ravel()
    if values.size != p.size:
        raise ValueError(f"expected {p.size} values, got {values.size}")
    out, i = {}, 0
    for name in p.tuned:
        shp = p.shape(name)
        k = int(np.prod(shp, dtype=int))
        out[name] = jnp.asarray(values[i : i + k].reshape(shp), dtype)
        i += k
    return out
