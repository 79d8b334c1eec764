"""Random scenarios for Monte Carlo robustness sweeps: distributions and sampling.

`SweepDistributions` says how each factor of a `Scenario` varies (defaults in
``sweeps/default.toml``). `sample_factors` draws the factors of scenarios with given indices
from a PRNG key, `apply_factors` turns them into a batched `Scenario`, and
`sample_scenarios` does both. Scenario ``i`` is drawn from ``fold_in(key, i)`` only, so the
numbers do not depend on how a sweep is cut into chunks.

The named factors perturb only the true plant (``Scenario.plant_params``); the controller's
nominal model (``Scenario.params``, the hats of Eq. 19) keeps the paper's values. Keys that
name a tree path (``"plant.vehicle.mass"``, ``"model.vehicle.mass"``,
``"model+plant.vehicle.added_mass"``; `sweeps.paths`) vary any leaf of either.
"""

from __future__ import annotations

import dataclasses
import math
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from uvms_jax import load_toml, tree_replace
from uvms_jax.simulation import Scenario

from .paths import (
    PathDistribution,
    apply_path_draws,
    check_paths,
    draw_paths,
    is_path_key,
    path_distribution,
)

__all__ = [
    "ZETA_R0_MODES",
    "PathDistribution",
    "ScenarioFactors",
    "SweepDistributions",
    "apply_factors",
    "distributions_from_dict",
    "factor_columns",
    "load_distributions",
    "load_sweep_file",
    "sample_factors",
    "sample_scenarios",
    "sample_with_factors",
    "validate_distributions",
]

ZETA_R0_MODES = ("nominal", "initial")

# Range fields: name -> (kind, unit). kind "scale": a multiplicative factor, must stay > 0;
# "nonneg": lower bound >= 0; "any": any finite range.
_RANGE_FIELDS = {
    "current_speed": ("nonneg", "m/s"),
    "current_heading": ("any", "rad"),
    "uncertainty_mass": ("scale", ""),
    "uncertainty_coriolis": ("scale", ""),
    "uncertainty_damping": ("scale", ""),
    "uncertainty_restoring": ("scale", ""),
    "added_mass_scale": ("scale", ""),
    "drag_scale": ("scale", ""),
    "disturbance_amplitude_scale": ("scale", ""),
    "disturbance_omega_scale": ("scale", ""),
    "disturbance_phase_offset": ("any", "rad"),
    "zeta0_vehicle_offset": ("any", "m, rad"),
    "zeta0_joint_offset": ("any", "rad"),
}
_STD_FIELDS = ("noise_zeta", "noise_zeta_dot")


@dataclasses.dataclass(frozen=True)
class SweepDistributions:
    """How the factors of a scenario vary in a sweep (static and hashable).

    Each range field is a pair ``(low, high)``; the factor is drawn uniformly from it,
    independently per scenario (and per term or component where the field says so).
    ``low == high`` fixes the factor. Defaults: ``sweeps/default.toml``.

    **Fields:**
    - `current_speed` (m/s) [0, 0.3] and `current_heading` (rad, from x towards y)
      [0, 2 pi): the plant's constant horizontal current (Eq. 14), earth frame, z = 0.
    - `uncertainty_mass`, `uncertainty_coriolis`, `uncertainty_damping`,
      `uncertainty_restoring` [0.7, 1.3]: absolute scales of the plant's M, C, D, G
      (Eq. 17; the paper fixes 1.1).
    - `added_mass_scale` [0.7, 1.3]: multiplies each of ``vehicle.added_mass`` (6 terms) and
      ``fluid.added_mass_coefficient``, one draw per term.
    - `drag_scale` [0.7, 1.3]: multiplies each of ``vehicle.linear_damping`` (6),
      ``vehicle.quadratic_damping`` (6) and ``fluid.drag_coefficient``, one draw per term.
    - `disturbance_amplitude_scale` [0.5, 1.5], `disturbance_omega_scale` [0.8, 1.2]:
      multiply each component's amplitude and frequency of d_zeta(t); one draw per component.
    - `disturbance_phase_offset` (rad) [-pi, pi]: added to each component's phase.
    - `zeta0_vehicle_offset` (m; rad for angles) and `zeta0_joint_offset` (rad)
      [-0.05, 0.05]: added to each coordinate of zeta(0) (the inverse-kinematics solution).
    - `zeta_r0`: ``"nominal"`` keeps zeta_r(0) at the inverse-kinematics solution (the offset
      is an initial tracking error); ``"initial"`` sets zeta_r(0) = the perturbed zeta(0).
    - `noise_zeta`, `noise_zeta_dot`: fixed standard deviations of the measurement noise on
      every coordinate (0: none); each scenario gets its own random ``noise_seed``.
    - `paths`: `PathDistribution` s, one per key that names a tree path
      (``"plant.vehicle.mass" = [150, 210]``; `sweeps.paths`); applied after the factors above.
    - `only_paths`: True: the factors above are not applied (the scenario keeps its
      plant scales, current, disturbance and initial state; the noise levels still apply),
      so only the path keys vary.
    """

    current_speed: tuple = (0.0, 0.3)
    current_heading: tuple = (0.0, 2.0 * math.pi)
    uncertainty_mass: tuple = (0.7, 1.3)
    uncertainty_coriolis: tuple = (0.7, 1.3)
    uncertainty_damping: tuple = (0.7, 1.3)
    uncertainty_restoring: tuple = (0.7, 1.3)
    added_mass_scale: tuple = (0.7, 1.3)
    drag_scale: tuple = (0.7, 1.3)
    disturbance_amplitude_scale: tuple = (0.5, 1.5)
    disturbance_omega_scale: tuple = (0.8, 1.2)
    disturbance_phase_offset: tuple = (-math.pi, math.pi)
    zeta0_vehicle_offset: tuple = (-0.05, 0.05)
    zeta0_joint_offset: tuple = (-0.05, 0.05)
    zeta_r0: str = "nominal"
    noise_zeta: float = 0.0
    noise_zeta_dot: float = 0.0
    paths: tuple = ()
    only_paths: bool = False

    def replace(self, **kw) -> SweepDistributions:
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict:
        """Plain-Python form (lists for ranges), as written to TOML and hashed: a
        ``[distributions]`` table (`distributions_from_dict` reads it back). The path keys
        and `only_paths` appear only when given, so a sweep without them hashes as before."""
        d = {}
        for f in dataclasses.fields(self):
            if f.name in ("paths", "only_paths"):
                continue
            v = getattr(self, f.name)
            d[f.name] = list(v) if isinstance(v, tuple) else v
        if self.only_paths:
            d["only_paths"] = True
        d.update({pd.key: pd.to_dict() for pd in self.paths})
        return d


def validate_distributions(dist: SweepDistributions) -> SweepDistributions:
    """Raise ``ValueError`` naming the first bad field and its allowed range.

    Ranges must be pairs of finite numbers with low <= high; scale factors must have
    low > 0 (a scale must stay positive); `current_speed` low >= 0; noise standard
    deviations finite and >= 0; `zeta_r0` one of ``ZETA_R0_MODES``.
    """
    if not isinstance(dist, SweepDistributions):
        raise TypeError(f"distributions must be a SweepDistributions, got {type(dist).__name__}")
    for name, (kind, unit) in _RANGE_FIELDS.items():
        v = getattr(dist, name)
        u = f" {unit}" if unit else ""
        try:
            lo, hi = (float(x) for x in v)
        except (TypeError, ValueError):
            raise ValueError(f"distributions.{name} = {v!r}: expected a pair [low, high] of numbers") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"distributions.{name} = {[lo, hi]}: bounds must be finite")
        if lo > hi:
            raise ValueError(f"distributions.{name} = {[lo, hi]}: low must be <= high")
        if kind == "scale" and lo <= 0:
            raise ValueError(f"distributions.{name} = {[lo, hi]}: a scale factor must stay positive, allowed range is (0, inf)")
        if kind == "nonneg" and lo < 0:
            raise ValueError(f"distributions.{name} = {[lo, hi]}: allowed range is [0, inf){u}")
    for name in _STD_FIELDS:
        v = getattr(dist, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ValueError(f"distributions.{name} = {v!r}: a standard deviation, allowed range is [0, inf)")
    if dist.zeta_r0 not in ZETA_R0_MODES:
        raise ValueError(f"distributions.zeta_r0 = {dist.zeta_r0!r}: allowed values are {ZETA_R0_MODES}")
    if not isinstance(dist.only_paths, bool):
        raise ValueError(f"distributions.only_paths = {dist.only_paths!r}: expected true or false")  # noqa: TRY004
    if not isinstance(dist.paths, tuple) or not all(isinstance(pd, PathDistribution) for pd in dist.paths):
        raise ValueError("distributions.paths: expected a tuple of PathDistribution (give path keys through distributions_from_dict)")
    keys = [pd.key for pd in dist.paths]
    if len(set(keys)) != len(keys):
        raise ValueError(f"distributions: a path key is given twice ({sorted(k for k in set(keys) if keys.count(k) > 1)})")
    leaves = {}
    for pd in dist.paths:  # one leaf varied by two keys (e.g. model.x and model+plant.x) is ambiguous
        for side in ("model", "plant"):
            if side in pd.target.split("+"):
                other = leaves.setdefault((side, pd.path), pd.key)
                if other != pd.key:
                    raise ValueError(
                        f'distributions."{pd.key}": {side}.{".".join(pd.path)} is also varied by "{other}"; give one key per leaf'
                    )
    return dist


def _flatten_paths(d: dict, prefix: str = "") -> dict:
    """Path keys of a ``[distributions]`` table: quoted (``"plant.vehicle.mass" = ...``) or
    written as TOML dotted keys (``plant.vehicle.mass = ...``, parsed as nested tables)."""
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict) and "dist" not in v:
            out.update(_flatten_paths(v, name + "."))
        else:
            out[name] = v
    return out


def distributions_from_dict(d: dict, base: SweepDistributions | None = None) -> SweepDistributions:
    """`base` (default: the defaults) with the keys of `d` replaced; validated."""
    base = SweepDistributions() if base is None else base
    names = {f.name for f in dataclasses.fields(SweepDistributions)} - {"paths"}
    nested = {k: v for k, v in d.items() if k not in names and isinstance(v, dict) and "dist" not in v}
    d = {**{k: v for k, v in d.items() if k not in nested}, **_flatten_paths(nested)}
    unknown = {k for k in d if k not in names and not is_path_key(k)}
    if unknown:
        raise ValueError(
            f"[distributions] unknown key(s) {sorted(unknown)}; allowed keys: {sorted(names)}, or a parameter by its path "
            '("plant.vehicle.mass", "model.arm.link_radius", "model+plant.vehicle.added_mass")'
        )
    paths = {pd.key: pd for pd in base.paths}
    paths.update({k: path_distribution(k, v) for k, v in d.items() if is_path_key(k)})
    kw = {"paths": tuple(paths.values())}
    for k, v in d.items():
        if is_path_key(k):
            continue
        if k in _RANGE_FIELDS:
            if not (isinstance(v, (list, tuple)) and len(v) == 2):
                raise ValueError(f"distributions.{k} = {v!r}: expected a pair [low, high] of numbers")
            try:
                kw[k] = (float(v[0]), float(v[1]))
            except (TypeError, ValueError):
                raise ValueError(f"distributions.{k} = {v!r}: expected a pair [low, high] of numbers") from None
        elif k in _STD_FIELDS:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"distributions.{k} = {v!r}: expected a number")
            kw[k] = float(v)
        else:
            kw[k] = v
    return validate_distributions(base.replace(**kw))


def load_distributions(path=None, option: str | None = "--config") -> SweepDistributions:
    """The defaults of ``sweeps/default.toml``, overridden by the file at `path` if given.

    A file holds a ``[distributions]`` table (keys: the fields of `SweepDistributions`)
    and optionally a ``[grid]`` table (read by `load_sweep_file`); unknown tables or keys
    raise ``ValueError`` (naming `option`, the command-line option that gave the file).
    """
    return load_sweep_file(path, option)[0]


def load_sweep_file(path=None, option: str | None = "--config") -> tuple[SweepDistributions, dict]:
    """``(distributions, grid)`` of a sweep file: the ``[distributions]`` table over
    ``sweeps/default.toml`` and the ``[grid]`` table (``{gain: values}``, `sweeps.grid`;
    empty without one). A missing file or a folder raises a one-line ``ValueError``."""
    from .grid import grid_from_dict

    text = resources.files("sweeps").joinpath("default.toml")
    with resources.as_file(text) as p:
        dist = distributions_from_dict(_table(load_toml(p), p))
    grid = {}
    if path is not None:
        path = Path(path)
        d = load_toml(path, option)
        dist = distributions_from_dict(_table(d, path), base=dist)
        if not isinstance(d.get("grid", {}), dict):
            raise ValueError(f'{path}: grid must be a table ([grid] with gain = "start:stop:count" lines)')
        grid = grid_from_dict(d.get("grid", {}))
    return dist, grid


def load_study_file(path, tables, study_keys, option: str = "--config") -> dict:
    """A study's TOML file: only the given `tables` (one of them ``study``), and in
    ``[study]`` only `study_keys` (``ValueError`` naming the unknown ones and the allowed).

    **Returns:** the parsed file, its ``study`` table as a plain dict (empty if absent).
    """
    d = load_toml(path, option)
    bad = set(d) - set(tables)
    if bad:
        raise ValueError(f"{option} {path}: unknown table(s) {sorted(bad)}; allowed: {sorted(tables)}")
    for name in tables:
        if name in d and not isinstance(d[name], dict):
            raise ValueError(f"{option} {path}: [{name}] must be a table of keys, got {type(d[name]).__name__} {d[name]!r}")  # noqa: TRY004 (bad input is a ValueError everywhere)
    d["study"] = dict(d.get("study", {}))
    bad = set(d["study"]) - set(study_keys)
    if bad:
        raise ValueError(f"[study] unknown key(s) {sorted(bad)}; allowed: {sorted(study_keys)}")
    return d


def _table(d: dict, path) -> dict:
    unknown = set(d) - {"distributions", "grid"}
    if unknown:
        raise ValueError(f"{Path(path)}: unknown table(s) or key(s) {sorted(unknown)}; expected [distributions] and [grid] tables")
    t = d.get("distributions", {})
    if not isinstance(t, dict):
        raise ValueError(f"{Path(path)}: [distributions] must be a table of keys, got {type(t).__name__} {t!r}")  # noqa: TRY004
    return t


class ScenarioFactors(NamedTuple):
    """The random factors of scenarios (leading axis: scenarios).

    - `current_speed`, `current_heading`: (); the plant's current is
      speed * [cos heading, sin heading, 0] m/s.
    - `uncertainty`: (4,), plant scales of M, C, D, G.
    - `added_mass_scale`: (7,), the 6 vehicle added masses, then C_M.
    - `drag_scale`: (13,), 6 linear, 6 quadratic vehicle damping terms, then C_D.
    - `amplitude_scale`, `omega_scale`, `phase_offset`: (N,), per disturbance component.
    - `zeta0_offset`: (N,); `noise_seed`: () uint32.
    - `paths`: ``{key: draw}`` of the path keys (`sweeps.paths`): () per leaf, the leaf's
      shape per element; the value set, or the factor of ``apply = "scale"``.
    """

    current_speed: Any
    current_heading: Any
    uncertainty: Any
    added_mass_scale: Any
    drag_scale: Any
    amplitude_scale: Any
    omega_scale: Any
    phase_offset: Any
    zeta0_offset: Any
    noise_seed: Any
    paths: Any = None


def _sample_one(key, n_vehicle: int, n_joints: int, dist: SweepDistributions, dtype) -> ScenarioFactors:
    """All factors of one scenario from one key: a single draw of uniforms on [0, 1), mapped
    affinely onto each field's [low, high] (one threefry call keeps compilation short)."""
    n = n_vehicle + n_joints
    fields = [  # (name, size, bounds)
        ("current_speed", 1, dist.current_speed),
        ("current_heading", 1, dist.current_heading),
        ("uncertainty_mass", 1, dist.uncertainty_mass),
        ("uncertainty_coriolis", 1, dist.uncertainty_coriolis),
        ("uncertainty_damping", 1, dist.uncertainty_damping),
        ("uncertainty_restoring", 1, dist.uncertainty_restoring),
        ("added_mass_scale", 7, dist.added_mass_scale),
        ("drag_scale", 13, dist.drag_scale),
        ("amplitude_scale", n, dist.disturbance_amplitude_scale),
        ("omega_scale", n, dist.disturbance_omega_scale),
        ("phase_offset", n, dist.disturbance_phase_offset),
        ("zeta0_vehicle", n_vehicle, dist.zeta0_vehicle_offset),
        ("zeta0_joint", n_joints, dist.zeta0_joint_offset),
    ]
    k_u, k_seed = jax.random.split(key)
    u = jax.random.uniform(k_u, (sum(f[1] for f in fields),), dtype)
    lo = np.concatenate([np.full(size, b[0]) for _, size, b in fields])
    hi = np.concatenate([np.full(size, b[1]) for _, size, b in fields])
    x = jnp.asarray(lo, dtype) + jnp.asarray(hi - lo, dtype) * u
    v, start = {}, 0
    for name, size, _ in fields:
        v[name] = x[start : start + size]
        start += size
    return ScenarioFactors(
        current_speed=v["current_speed"][0],
        current_heading=v["current_heading"][0],
        uncertainty=jnp.concatenate([v[f"uncertainty_{t}"] for t in ("mass", "coriolis", "damping", "restoring")]),
        added_mass_scale=v["added_mass_scale"],
        drag_scale=v["drag_scale"],
        amplitude_scale=v["amplitude_scale"],
        omega_scale=v["omega_scale"],
        phase_offset=v["phase_offset"],
        zeta0_offset=jnp.concatenate([v["zeta0_vehicle"], v["zeta0_joint"]]),
        noise_seed=jax.random.bits(k_seed, (), jnp.uint32),
    )


def sample_factors(key, indices, base_scenario: Scenario, dist: SweepDistributions) -> ScenarioFactors:
    """The factors of the scenarios with the given indices.

    **Arguments:**
    - `key`: a PRNG key (``jax.random.key`` or ``PRNGKey``); scenario ``i`` uses
      ``fold_in(key, i)`` only.
    - `indices`: integer array (m,) of scenario indices.
    - `base_scenario`: an unbatched `Scenario` (sizes and dtype are read from it).
    - `dist`: `SweepDistributions` (validate it first: `validate_distributions`).

    **Returns:** `ScenarioFactors` with leading axis m.
    """
    p = base_scenario.params
    dtype = jnp.asarray(base_scenario.zeta0).dtype

    def one(i):
        k = jax.random.fold_in(key, i)
        f = _sample_one(k, p.n_vehicle, p.n_joints, dist, dtype)
        return f._replace(paths=draw_paths(k, dist.paths, base_scenario, dtype))

    return jax.vmap(one)(jnp.asarray(indices, jnp.uint32))


def apply_factors(base_scenario: Scenario, factors: ScenarioFactors, dist: SweepDistributions) -> Scenario:
    """The batched `Scenario` of `factors` (leading axis as `factors`): the perturbed plant,
    disturbance, initial state and noise, then the path draws (`sweeps.paths`); every leaf
    gets the batch axis (the controller's nominal `params`, unchanged without ``model``
    paths, are broadcast along it)."""

    def one(f: ScenarioFactors) -> Scenario:
        sc = _named(f) if not dist.only_paths else _noise_only(f)
        return apply_path_draws(sc, dist.paths, f.paths or {})

    def _noise_only(f: ScenarioFactors) -> Scenario:
        ones = jnp.ones_like(base_scenario.zeta0)
        new = {"noise_zeta": dist.noise_zeta * ones, "noise_zeta_dot": dist.noise_zeta_dot * ones, "noise_seed": f.noise_seed}
        return tree_replace(base_scenario, new)

    def _named(f: ScenarioFactors) -> Scenario:
        sc = base_scenario
        pp = sc.plant_params
        dtype = jnp.asarray(sc.zeta0).dtype
        cur = f.current_speed * jnp.stack([jnp.cos(f.current_heading), jnp.sin(f.current_heading), jnp.zeros((), dtype)])
        v, fp = pp.vehicle, pp.fluid_params
        d = sc.disturbance
        zeta0 = sc.zeta0 + f.zeta0_offset
        ones = jnp.ones_like(sc.zeta0)
        return tree_replace(
            sc,
            {
                "plant_params.vehicle.added_mass": v.added_mass * f.added_mass_scale[:6],
                "plant_params.vehicle.linear_damping": v.linear_damping * f.drag_scale[:6],
                "plant_params.vehicle.quadratic_damping": v.quadratic_damping * f.drag_scale[6:12],
                "plant_params.fluid_params.current": cur.astype(jnp.asarray(fp.current).dtype),
                "plant_params.fluid_params.added_mass_coefficient": fp.added_mass_coefficient * f.added_mass_scale[6],
                "plant_params.fluid_params.drag_coefficient": fp.drag_coefficient * f.drag_scale[12],
                "plant_params.uncertainty.mass": f.uncertainty[0],
                "plant_params.uncertainty.coriolis": f.uncertainty[1],
                "plant_params.uncertainty.damping": f.uncertainty[2],
                "plant_params.uncertainty.restoring": f.uncertainty[3],
                "disturbance.amplitude": d.amplitude * f.amplitude_scale,
                "disturbance.omega": d.omega * f.omega_scale,
                "disturbance.phase": d.phase + f.phase_offset,
                "zeta0": zeta0,
                "zeta_r0": zeta0 if dist.zeta_r0 == "initial" else sc.zeta_r0,
                "noise_zeta": dist.noise_zeta * ones,
                "noise_zeta_dot": dist.noise_zeta_dot * ones,
                "noise_seed": f.noise_seed,
            },
        )

    return jax.vmap(one)(factors)


def sample_scenarios(key, n, base_scenario: Scenario, dist: SweepDistributions, *, indices=None) -> Scenario:
    """Draw `n` random scenarios around `base_scenario` (pure JAX; jit-able with `n` static).

    **Arguments:**
    - `key`: PRNG key; scenario ``i`` is drawn from ``fold_in(key, i)`` alone, so any subset
      (a chunk) can be drawn by itself with `indices` and gives the same numbers.
    - `n`: number of scenarios (indices 0 .. n-1), ignored when `indices` is given.
    - `base_scenario`: an unbatched `Scenario` (e.g. ``paper_scenario()``).
    - `dist`: `SweepDistributions`.
    - `indices`: optional integer array of scenario indices to draw instead.

    **Returns:** a `Scenario` whose leaves all have a leading axis of length n (or
    ``len(indices)``), ready for a batched rollout.
    """
    idx = jnp.arange(n) if indices is None else indices
    _check_base(base_scenario, dist)
    return _with_factors_jit(key, jnp.asarray(idx, jnp.uint32), base_scenario, dist)[1]


def _check_base(base_scenario: Scenario, dist: SweepDistributions) -> None:
    """The path keys against the concrete base scenario (`sweeps.paths.check_paths`)."""
    if dist.paths and not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(base_scenario)):
        check_paths(dist.paths, base_scenario)


def _with_factors(key, idx, base_scenario, dist):
    f = sample_factors(key, idx, base_scenario, dist)
    return f, apply_factors(base_scenario, f, dist)


# Jitted once per (sizes, dtypes, dist): eager op-by-op sampling costs seconds of dispatch.
_with_factors_jit = jax.jit(_with_factors, static_argnums=3, compiler_options={"xla_backend_optimization_level": 0})


def sample_with_factors(key, indices, base_scenario: Scenario, dist: SweepDistributions):
    """``(factors, scenarios)`` of the scenarios with the given indices (jit-compiled):
    `sample_factors` and `apply_factors` in one call, as the sweep runner uses them."""
    _check_base(base_scenario, dist)
    return _with_factors_jit(key, jnp.asarray(indices, jnp.uint32), base_scenario, dist)


def factor_columns(factors: ScenarioFactors) -> dict:
    """Scalar summaries of the factors per scenario (NumPy), for tables and correlation:
    current speed/heading, the four uncertainty scales, mean added-mass and drag scales,
    mean disturbance amplitude and frequency scales (``disturbance_severity`` is the mean
    amplitude scale), the largest initial offset and the noise seed; then each path key's
    draw (`path_columns`)."""
    f = {k: np.asarray(v) for k, v in factors._asdict().items() if k != "paths"}
    cols = {
        "current_speed": f["current_speed"],
        "current_heading": f["current_heading"],
        "unc_mass": f["uncertainty"][:, 0],
        "unc_coriolis": f["uncertainty"][:, 1],
        "unc_damping": f["uncertainty"][:, 2],
        "unc_restoring": f["uncertainty"][:, 3],
        "added_mass_scale_mean": f["added_mass_scale"].mean(-1),
        "drag_scale_mean": f["drag_scale"].mean(-1),
        "disturbance_severity": f["amplitude_scale"].mean(-1),
        "disturbance_omega_scale_mean": f["omega_scale"].mean(-1),
        "zeta0_offset_max": np.abs(f["zeta0_offset"]).max(-1),
        "noise_seed": f["noise_seed"].astype(np.int64),
    }
    cols.update(path_columns(factors.paths or {}))
    return cols


def path_columns(draws: dict) -> dict:
    """One column per path key drawn per leaf (named as the key), one per element
    (``key[j]``, flat index j) for a draw per element."""
    out = {}
    for k, v in draws.items():
        v = np.asarray(v)
        if v.ndim == 1:
            out[k] = v
        else:
            flat = v.reshape(len(v), -1)
            out.update({f"{k}[{j}]": flat[:, j] for j in range(flat.shape[1])})
    return out
