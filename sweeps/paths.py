"""Sweep distributions over any model or plant parameter, named by its tree path.

A ``[distributions]`` key with a dot names one leaf of the parameter pytrees
(`uvms_jax.UVMSParams`) of a `Scenario`:

- ``"plant.<path>"``: the true plant (``Scenario.plant_params``) only;
- ``"model.<path>"``: the controller's nominal model (``Scenario.params``, the hats of
  Eq. 19) only;
- ``"model+plant.<path>"``: both, with the same draw.

``<path>`` is the chain of attribute names that ``jax.tree_util`` key paths give
(``vehicle.mass``, ``arm.link_radius``, ``fluid_params.drag_coefficient``,
``uncertainty.mass``, ``joint_limits.q_max`` where the model has stops). The value is

- ``[low, high]``: uniform on [low, high], the draw SETS the value;
- a table ``{ dist = ..., ... }`` with ``dist`` one of

  - ``"uniform"``: ``low``, ``high``;
  - ``"normal"``: ``mean``, ``std`` (> 0), optionally ``low`` and ``high``: truncated to
    [low, high] (the truncated normal, sampled by inverse CDF, ``jax.random.truncated_normal``);
  - ``"lognormal"``: ``median`` (> 0), ``sigma`` (> 0, the standard deviation of ln x):
    x = median exp(sigma z), z standard normal; optionally truncated by ``low``/``high``;

  and optionally ``per = "leaf"`` (default: one draw for the whole leaf, every element
  gets it) or ``"element"`` (an independent draw per element of the leaf), and
  ``apply = "set"`` (default: the draw is the value) or ``"scale"`` (the draw multiplies
  the scenario's value, element by element).

Every draw must stay in the leaf's validated range (`uvms_jax.validate_params`): the
support of the distribution (after ``apply``) is checked before anything is compiled, so a
normal draw on a positive quantity (a mass) is refused unless it is truncated to a range
inside (0, inf); the extreme values are also run through `validate_params` (which
names e.g. a link of zero length). A path draw is applied after the named factors of
`sweeps.SweepDistributions`: ``set`` replaces what they give, ``scale`` multiplies it.

Scenario ``i``'s draw of the key ``k`` comes from ``fold_in(fold_in(key_i, PATH_STREAM),
crc32(k))`` with ``key_i = fold_in(key, i)``: it depends on the key's name only, not on the
other keys, and leaves the named factors' numbers as they were.
"""

from __future__ import annotations

import dataclasses
import math
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from uvms_jax import parameter_range, tree_replace, validate_params

__all__ = [
    "DISTS",
    "PATH_STREAM",
    "TARGETS",
    "PathDistribution",
    "apply_path_draws",
    "check_paths",
    "draw_paths",
    "is_path_key",
    "leaf_paths",
    "needs_separate_kinematics",
    "path_distribution",
    "path_unit",
]

#: Where a path points: the nominal model, the true plant or both (the same draw).
TARGETS = {"model": ("params",), "plant": ("plant_params",), "model+plant": ("params", "plant_params")}
DISTS = ("uniform", "normal", "lognormal")
PERS = ("leaf", "element")
APPLIES = ("set", "scale")
#: The stream of the path draws (fold_in data), apart from the named factors' split.
PATH_STREAM = 0x70617468  # "path"
_KEYS = {
    "uniform": ({"low", "high"}, set()),
    "normal": ({"mean", "std"}, {"low", "high"}),
    "lognormal": ({"median", "sigma"}, {"low", "high"}),
}
_COMMON = {"dist", "per", "apply"}
#: Arm fields the kinematics is computed from: a model-only or plant-only draw on them makes
#: the plant's kinematics differ from the model's (the rollout must then compute both).
KINEMATIC = ("alpha", "a", "d", "theta_offset", "base_position", "base_rpy", "tool_offset")
_UNITS = {
    ("vehicle", "mass"): "kg",
    ("vehicle", "inertia"): "kg m^2",
    ("vehicle", "r_g"): "m",
    ("vehicle", "r_b"): "m",
    ("vehicle", "buoyancy_ratio"): "-",
    ("vehicle", "added_mass"): "kg or kg m^2",
    ("vehicle", "linear_damping"): "kg/s or kg m^2/s",
    ("vehicle", "quadratic_damping"): "kg/m or kg m^2",
    ("arm", "alpha"): "rad",
    ("arm", "a"): "m",
    ("arm", "d"): "m",
    ("arm", "theta_offset"): "rad",
    ("arm", "base_position"): "m",
    ("arm", "base_rpy"): "rad",
    ("arm", "tool_offset"): "m",
    ("arm", "link_radius"): "m",
    ("arm", "density"): "kg/m^3",
    ("fluid_params", "density"): "kg/m^3",
    ("fluid_params", "drag_coefficient"): "-",
    ("fluid_params", "added_mass_coefficient"): "-",
    ("fluid_params", "current"): "m/s",
    ("fluid_params", "gravity"): "m/s^2",
    ("joint_limits", "q_min"): "rad",
    ("joint_limits", "q_max"): "rad",
    ("joint_limits", "stiffness"): "N m/rad",
    ("joint_limits", "damping"): "N m s/rad",
    ("joint_limits", "width"): "rad",
}


@dataclasses.dataclass(frozen=True)
class PathDistribution:
    """One path key of ``[distributions]`` (module docstring), static and hashable.

    - `key`: the key as written (``"plant.vehicle.mass"``); `target`: ``"model"``,
      ``"plant"`` or ``"model+plant"``; `path`: the leaf's names (``("vehicle", "mass")``).
    - `dist`: ``"uniform"``, ``"normal"`` or ``"lognormal"``; `args`: its parameters as
      sorted ``(name, value)`` pairs; `per`: ``"leaf"`` or ``"element"``; `apply`:
      ``"set"`` or ``"scale"``.
    """

    key: str
    target: str
    path: tuple
    dist: str = "uniform"
    args: tuple = ()
    per: str = "leaf"
    apply: str = "set"

    @property
    def params(self) -> dict:
        return dict(self.args)

    def support(self) -> tuple:
        """(low, high) of the draw: [low, high] for a uniform or truncated draw, the whole
        real line for a normal one, (0, inf) for a log-normal one."""
        a = self.params
        if self.dist == "uniform":
            return a["low"], a["high"]
        lo, hi = (-math.inf, math.inf) if self.dist == "normal" else (0.0, math.inf)
        return a.get("low", lo), a.get("high", hi)

    def to_dict(self):
        """The TOML form (``[low, high]`` for a plain uniform draw that sets the value)."""
        if self.dist == "uniform" and self.per == "leaf" and self.apply == "set":
            return [self.params["low"], self.params["high"]]
        d = {"dist": self.dist, **self.params}
        if self.per != "leaf":
            d["per"] = self.per
        if self.apply != "set":
            d["apply"] = self.apply
        return d


def is_path_key(key) -> bool:
    """A ``[distributions]`` key that names a tree path (it holds a dot)."""
    return isinstance(key, str) and "." in key


def _where(key) -> str:
    return f'distributions."{key}"'


def _number(key, name, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{_where(key)}: {name} = {v!r}: expected a number")
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"{_where(key)}: {name} = {v!r}: must be finite")
    return v


def path_distribution(key: str, value) -> PathDistribution:
    """Parse one path key and its value (``[low, high]`` or a table, module docstring);
    ``ValueError`` naming the key for a bad form (the path itself is checked by `check_paths`)."""
    target, _, rest = key.partition(".")
    if target not in TARGETS:
        raise ValueError(f"{_where(key)}: a path must start with one of {sorted(TARGETS)} (the nominal model, the true plant or both)")
    path = tuple(rest.split("."))
    if not all(path):
        raise ValueError(f"{_where(key)}: not a dotted path of field names")
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ValueError(f"{_where(key)} = {value!r}: expected [low, high] or a table {{ dist = ..., ... }}")
        value = {"dist": "uniform", "low": value[0], "high": value[1]}
    if not isinstance(value, dict):
        raise ValueError(f"{_where(key)} = {value!r}: expected [low, high] or a table {{ dist = ..., ... }}")  # noqa: TRY004
    dist = value.get("dist")
    if dist not in DISTS:
        raise ValueError(f"{_where(key)}: dist = {dist!r}: allowed values are {DISTS}")
    need, optional = _KEYS[dist]
    unknown = set(value) - need - optional - _COMMON
    if unknown:
        raise ValueError(
            f"{_where(key)}: unknown key(s) {sorted(unknown)} for dist = {dist!r}; allowed: {sorted(need | optional | _COMMON)}"
        )
    missing = need - set(value)
    if missing:
        raise ValueError(f"{_where(key)}: dist = {dist!r} needs {sorted(missing)}")
    args = {k: _number(key, k, value[k]) for k in sorted(need | optional) if k in value}
    per, apply = value.get("per", "leaf"), value.get("apply", "set")
    if per not in PERS:
        raise ValueError(f"{_where(key)}: per = {per!r}: allowed values are {PERS}")
    if apply not in APPLIES:
        raise ValueError(f"{_where(key)}: apply = {apply!r}: allowed values are {APPLIES}")
    for name in ("std", "sigma", "median"):
        if name in args and args[name] <= 0:
            raise ValueError(f"{_where(key)}: {name} = {args[name]!r}: allowed range is (0, inf)")
    if "low" in args and "high" in args and args["low"] > args["high"]:
        raise ValueError(f"{_where(key)}: low = {args['low']!r} > high = {args['high']!r}: low must be <= high")
    if dist == "lognormal" and args.get("low", 0.0) < 0:
        raise ValueError(f"{_where(key)}: low = {args['low']!r}: a log-normal draw is positive, allowed range is [0, inf)")
    if dist != "uniform" and "low" in args and "high" in args and args["low"] == args["high"]:
        raise ValueError(f"{_where(key)}: low = high = {args['low']!r}: a truncated draw needs low < high (use [v, v] to fix it)")
    return PathDistribution(key, target, path, dist, tuple(args.items()), per, apply)


def leaf_paths(tree) -> dict:
    """``{names: leaf}`` of every leaf of `tree`, the names from ``jax.tree_util`` key paths
    (attribute names of dataclasses and NamedTuples, dict keys)."""
    out = {}
    for kp, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        names = []
        for k in kp:
            if isinstance(k, jax.tree_util.GetAttrKey):
                names.append(k.name)
            elif isinstance(k, jax.tree_util.DictKey):
                names.append(str(k.key))
            else:  # a sequence index: not addressable by name
                names = None
                break
        if names is not None:
            out[tuple(names)] = leaf
    return out


def _resolve(pd: PathDistribution, params) -> np.ndarray:
    """The leaf of `params` at `pd.path`, or ``ValueError`` naming the path and the keys there."""
    leaves = leaf_paths(params)
    if pd.path in leaves:
        return np.asarray(leaves[pd.path])
    # the longest prefix that exists, and what may follow it
    for n in range(len(pd.path), -1, -1):
        head = pd.path[:n]
        if head in leaves:
            raise ValueError(f"{_where(pd.key)}: {'.'.join((pd.target, *head))} is a leaf; nothing is below it ({pd.path[n]!r})")
        nxt = sorted({p[n] for p in leaves if p[:n] == head and len(p) > n})
        if nxt:
            where = ".".join((pd.target, *head))
            if n == len(pd.path):
                raise ValueError(f"{_where(pd.key)}: {where} is a group, not a leaf; name one of its keys: {', '.join(nxt)}")
            raise ValueError(f"{_where(pd.key)}: no {pd.path[n]!r} in {where}; valid keys there: {', '.join(nxt)}")
    raise ValueError(f"{_where(pd.key)}: no such path")  # pragma: no cover (the empty prefix always has keys)


def _range_of(path) -> tuple | None:
    return parameter_range(*path) if len(path) == 2 else None


def _value_support(pd: PathDistribution, base: np.ndarray) -> tuple:
    """Smallest and largest value the draw gives, over the leaf's elements."""
    lo, hi = pd.support()
    if pd.apply == "set":
        return lo, hi
    with np.errstate(invalid="ignore"):
        ends = np.stack([np.where(base == 0, 0.0, base * lo), np.where(base == 0, 0.0, base * hi)])
    return float(np.min(ends)), float(np.max(ends))


def _fmt_spec(pd: PathDistribution) -> str:
    d = pd.to_dict()
    if isinstance(d, list):
        return f"[{d[0]:g}, {d[1]:g}]"
    return "{ " + ", ".join(f"{k} = {v!r}" for k, v in d.items()) + " }"


def _check_range(pd: PathDistribution, base: np.ndarray) -> None:
    r = _range_of(pd.path)
    if r is None:
        return
    lo_ok, hi_ok, lo_incl, desc = r
    vlo, vhi = _value_support(pd, base)
    inside = (vlo >= lo_ok if lo_incl else vlo > lo_ok) and vhi <= hi_ok
    if inside:
        return
    what = "scaled values" if pd.apply == "scale" else "draws"
    hint = ""
    if pd.dist == "normal" and not ("low" in pd.params and "high" in pd.params):
        hint = '; a normal draw is unbounded: truncate it with low and high inside that range, or use dist = "lognormal" or "uniform"'
    raise ValueError(
        f"{_where(pd.key)} = {_fmt_spec(pd)}: the {what} reach [{vlo:g}, {vhi:g}], but the allowed range of "
        f"{'.'.join(pd.path)} is {desc}{hint}"
    )


def _extremes(pd: PathDistribution, base: np.ndarray) -> list:
    """The leaf's values at the ends of a finite support (for the model's own validation)."""
    lo, hi = pd.support()
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    if pd.apply == "set":
        return [np.full(base.shape, lo), np.full(base.shape, hi)]
    return [base * lo, base * hi]


def check_paths(paths, scenario) -> None:
    """Check every path distribution against a concrete, unbatched `scenario`: the path
    exists (else the valid next keys are named), the leaf shapes agree between model and
    plant for ``"model+plant"``, and every value a draw can give is in the leaf's validated
    range (`uvms_jax.validate_params`). Raises a one-line ``ValueError`` naming the key."""
    for pd in paths:
        shapes = set()
        for side in TARGETS[pd.target]:
            params = getattr(scenario, side)
            base = _resolve(pd, params)
            shapes.add(base.shape)
            _check_range(pd, base)
            for value in _extremes(pd, base):
                try:
                    validate_params(tree_replace(params, ".".join(pd.path), jnp.asarray(value, base.dtype)))
                except ValueError as e:
                    raise ValueError(f"{_where(pd.key)} = {_fmt_spec(pd)}: at the end value {np.asarray(value).tolist()}: {e}") from None
        if len(shapes) > 1:
            raise ValueError(f"{_where(pd.key)}: the model's leaf has shape {shapes.pop()}, the plant's {shapes.pop()}; draw them apart")


def needs_separate_kinematics(paths) -> bool:
    """True when a draw changes the arm's kinematics (`KINEMATIC` fields) of the model or of
    the plant alone: the rollout must then evaluate both kinematics
    (``SimConfig.measurement_noise = True``; with zero noise levels the controller still
    measures the true state)."""
    return any(pd.target != "model+plant" and pd.path[0] == "arm" and pd.path[-1] in KINEMATIC for pd in paths)


def path_unit(key: str, apply: str = "set") -> str | None:
    """Unit of a path draw's column (``"-"`` for a scale factor; None when unknown)."""
    if apply == "scale":
        return "-"
    parts = tuple(key.split(".")[1:])
    u = _UNITS.get(parts[-2:]) if len(parts) >= 2 else None
    return u or ("-" if parts[:1] == ("uncertainty",) else None)


def _draw(pd: PathDistribution, key, shape, dtype):
    a = pd.params
    if pd.dist == "uniform":
        return a["low"] + (a["high"] - a["low"]) * jax.random.uniform(key, shape, dtype)
    if pd.dist == "normal":
        loc, scale = a["mean"], a["std"]
        f = lambda z: loc + scale * z
        lo, hi = (x if x is None else (x - loc) / scale for x in (a.get("low"), a.get("high")))
    else:
        loc, scale = a["median"], a["sigma"]
        f = lambda z: loc * jnp.exp(scale * z)
        lo = None if "low" not in a else (-math.inf if a["low"] == 0 else math.log(a["low"] / loc) / scale)
        hi = None if "high" not in a else math.log(a["high"] / loc) / scale
    if lo is None and hi is None:
        z = jax.random.normal(key, shape, dtype)
    else:
        z = jax.random.truncated_normal(key, -math.inf if lo is None else lo, math.inf if hi is None else hi, shape, dtype)
    x = f(z)
    if "low" in a or "high" in a:  # the inverse CDF may round a hair outside the bounds
        x = jnp.clip(x, a.get("low", -math.inf), a.get("high", math.inf))
    return x


def draw_paths(key_i, paths, scenario, dtype) -> dict:
    """``{key: draw}`` of one scenario (`key_i` its key): shape () per leaf, the leaf's
    shape per element (module docstring for the streams)."""
    k = jax.random.fold_in(key_i, PATH_STREAM)
    out = {}
    for pd in paths:
        shape = () if pd.per == "leaf" else np.shape(leaf_paths(getattr(scenario, TARGETS[pd.target][0]))[pd.path])
        out[pd.key] = _draw(pd, jax.random.fold_in(k, zlib.crc32(pd.key.encode())), shape, dtype)
    return out


def apply_path_draws(scenario, paths, draws: dict):
    """`scenario` (one member) with each path's draw set into, or multiplied onto, its leaf."""
    new = {}
    for pd in paths:
        for side in TARGETS[pd.target]:
            leaf = jnp.asarray(leaf_paths(getattr(scenario, side))[pd.path])
            d = draws[pd.key]
            v = d if pd.apply == "set" else leaf * d
            new[".".join((side, *pd.path))] = jnp.broadcast_to(v, leaf.shape).astype(leaf.dtype)
    return tree_replace(scenario, new) if new else scenario
