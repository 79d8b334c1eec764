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
        (lambda p: p.replace(fluid_params=p.fluid_params.replace(density=jnp.asarray(float("nan")))), r"params\.fluid_params\.density.*finite"),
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
    q3 = params_from_dict({"arm": {"alpha": [0, 1.5, 0], "a": [0, 0, 1], "d": [0.2, 0, 0.1],
                                   "theta_offset": [0, 0, 0], "link_radius": [0.04] * 3}})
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
