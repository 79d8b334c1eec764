"""Parameter pytrees: validation errors name the field and range; TOML round trip."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uvms_jax._config import load_toml, params_from_dict, params_to_dict, write_toml
from uvms_jax._params import paper_params, validate_params


def test_paper_values():
    p = paper_params()
    assert p.n_dof == 10 and p.dof_names[:4] == ("x", "y", "z", "psi")
    assert float(p.vehicle.mass) == 180.0 and float(p.fluid_params.density) == 1025.9
    np.testing.assert_allclose(p.arm.d, [0.24, 0, 0.14, 1.28, -0.14, -0.19])
    np.testing.assert_allclose(p.arm.alpha, [0, math.pi / 2, 0, math.pi / 2, -math.pi / 2, -math.pi / 2])
    np.testing.assert_allclose(p.vehicle.added_mass[:3], [-10, -110, -80])
    assert paper_params(vehicle_dofs=("x", "y", "z", "phi", "theta", "psi")).n_dof == 12


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda p: p.replace(vehicle=p.vehicle.replace(mass=jnp.asarray(-1.0))), r"params\.vehicle\.mass.*\(0, inf\)"),
        (lambda p: p.replace(arm=p.arm.replace(link_radius=jnp.full(6, -0.01))), r"params\.arm\.link_radius.*\(0, inf\)"),
        (
            lambda p: p.replace(fluid_params=p.fluid_params.replace(density=jnp.asarray(float("nan")))),
            r"params\.fluid_params\.density.*finite",
        ),
        (lambda p: p.replace(arm=p.arm.replace(d=jnp.zeros(5))), r"params\.arm\.d.*one row per joint"),
        (lambda p: p.replace(vehicle=p.vehicle.replace(linear_damping=jnp.ones(6))), r"linear_damping.*\(-inf, 0\]"),
        (lambda p: p.replace(vehicle=p.vehicle.replace(inertia=jnp.ones(2))), r"params\.vehicle\.inertia has shape"),
        (lambda p: p.replace(vehicle_dofs=("x", "roll")), r"params\.vehicle_dofs"),
        (lambda p: p.replace(n_quad=0), r"params\.n_quad"),
        (lambda p: p.replace(arm=p.arm.replace(d=jnp.asarray([0.24, 0, 0.14, 1.28, -0.14, 0.0]))), r"link 6 has zero"),
    ],
)
def test_invalid_params_rejected(change, match):
    with pytest.raises(ValueError, match=match):
        validate_params(change(paper_params()))


def test_validation_skips_tracers():
    p = paper_params()
    out = jax.jit(lambda m: validate_params(p.replace(vehicle=p.vehicle.replace(mass=m))).vehicle.mass * 2)(jnp.asarray(3.0))
    assert float(out) == 6.0


def test_toml_round_trip(tmp_path):
    p = paper_params(vehicle_dofs=("x", "y", "z", "phi", "theta", "psi"))
    d = params_to_dict(p)
    d["vehicle"]["mass"] = 200.0
    d["arm"]["link_radius"] = [0.05] * 6
    path = tmp_path / "p.toml"
    write_toml(path, d)
    q = params_from_dict(load_toml(path))
    assert q.vehicle_dofs == p.vehicle_dofs
    assert float(q.vehicle.mass) == 200.0
    np.testing.assert_allclose(q.arm.link_radius, 0.05)
    np.testing.assert_allclose(q.arm.d, p.arm.d)
    # a shorter DH table changes the joint count
    q3 = params_from_dict(
        {"arm": {"alpha": [0, 1.5, 0], "a": [0, 0, 1], "d": [0.2, 0, 0.1], "theta_offset": [0, 0, 0], "link_radius": [0.04] * 3}}
    )
    assert q3.n_joints == 3 and q3.n_dof == 7


def test_toml_errors(tmp_path):
    with pytest.raises(ValueError, match=r"\[vehicle\] unknown key 'masss'"):
        params_from_dict({"vehicle": {"masss": 1.0}})
    with pytest.raises(ValueError, match=r"params\.vehicle\.mass"):
        params_from_dict({"vehicle": {"mass": 0.0}})
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle\nmass = 1")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_toml(bad)


def _random_params(seed):
    """Every field of `UVMSParams` drawn at random inside its allowed range."""
    import dataclasses

    from uvms_jax._params import _RANGES, VEHICLE_DOF_NAMES

    rng = np.random.default_rng(seed)
    dofs = tuple(d for d in VEHICLE_DOF_NAMES if rng.random() < 0.6) or ("z",)
    n = int(rng.integers(2, 8))
    p = paper_params(vehicle_dofs=dofs, fluid=bool(rng.integers(2)), n_quad=int(rng.integers(1, 33)))
    groups = {}
    for group in ("vehicle", "arm", "fluid_params", "uncertainty"):
        sub = getattr(p, group)
        kw = {}
        for f in dataclasses.fields(sub):
            if f.name == "n_joints":
                continue
            shape = np.shape(getattr(sub, f.name))
            if group == "arm" and f.name in ("alpha", "a", "d", "theta_offset", "link_radius"):
                shape = (n,)
            lo, hi, _, _ = _RANGES.get((group, f.name), (-2.0, 2.0, True, ""))
            lo, hi = max(lo, -50.0), min(hi, 50.0)
            x = rng.uniform(lo, hi, size=shape)
            if lo == 0.0:
                x = x + 1e-3  # strictly inside (0, ...)
            if group == "arm" and f.name == "d":
                x = np.where(np.abs(x) < 1e-2, 0.1, x)  # every link has a length
            kw[f.name] = jnp.asarray(x)
        if group == "arm":
            kw["n_joints"] = n
        groups[group] = sub.replace(**kw)
    return validate_params(p.replace(**groups))


@pytest.mark.parametrize("seed", range(5))
def test_toml_round_trip_every_field_random(tmp_path, seed):
    p = _random_params(seed)
    path = tmp_path / "p.toml"
    write_toml(path, params_to_dict(p))
    q = params_from_dict(load_toml(path))
    assert (q.vehicle_dofs, q.fluid, q.n_quad, q.n_joints) == (p.vehicle_dofs, p.fluid, p.n_quad, p.n_joints)
    pl, pt = jax.tree_util.tree_flatten_with_path(p)
    ql, qt = jax.tree_util.tree_flatten_with_path(q)
    assert pt == qt
    for (path_p, a), (_, b) in zip(pl, ql):
        # bit for bit: every float is written with repr and read back exactly
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=jax.tree_util.keystr(path_p))
    # and the file changes when any one field changes (nothing is dropped on the way)
    d = params_to_dict(p)
    d["fluid"]["gravity"] = float(d["fluid"]["gravity"]) + 0.5
    assert float(params_from_dict(d).fluid_params.gravity) == float(p.fluid_params.gravity) + 0.5


def test_write_toml_is_atomic(tmp_path, monkeypatch):
    import os

    from uvms_jax import files
    from uvms_jax.files import ResultWriteError

    path = tmp_path / "p.toml"
    path.write_text("earlier = 1\n")

    def fail(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "replace", fail)
    with pytest.raises(ResultWriteError, match=r"p\.toml: not written \(No space left on device\)"):
        write_toml(path, params_to_dict(paper_params()))
    assert path.read_text() == "earlier = 1\n"
    assert sorted(os.listdir(tmp_path)) == ["p.toml"]
