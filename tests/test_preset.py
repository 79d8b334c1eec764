"""The BlueROV2 Heavy + Alpha 5 preset: its data, the rank of its thruster configuration,
its vehicle as valid parameters, and the URDF-style arm chain against an independent chain
of NumPy 4x4 homogeneous transforms."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uvms_jax as U
from uvms_jax.actuators import thruster_configuration
from uvms_jax.presets import (
    load_preset,
    preset_arm_joints,
    preset_motors,
    preset_path,
    preset_thrusters,
    preset_vehicle,
    urdf_chain,
    urdf_joints,
    urdf_joints_from_xml,
)

NAME = "bluerov2-alpha5"


def _rot_np(axis, a):
    """Rotation about a unit axis by an angle, built from the axis-angle matrix exponential
    of NumPy (eigen-free: series of the skew matrix to machine precision)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]) * a
    R, term = np.eye(3), np.eye(3)
    for k in range(1, 40):
        term = term @ K / k
        R = R + term
    return R


def _H(R=None, p=(0.0, 0.0, 0.0)):
    H = np.eye(4)
    H[:3, :3], H[:3, 3] = np.eye(3) if R is None else R, p
    return H


def _rpy_np(r, p, y):
    return _rot_np([0, 0, 1], y) @ _rot_np([0, 1, 0], p) @ _rot_np([1, 0, 0], r)


def _np_chain(xyz, rpy, axis, tool_xyz, tool_rpy, q, base=None):
    H, out = (np.eye(4) if base is None else base.copy()), []
    for x, r, a, qi in zip(xyz, rpy, axis, q):
        H = H @ _H(p=x) @ _H(_rpy_np(*r)) @ _H(_rot_np(a, qi))
        out.append(H.copy())
    out.append(H @ _H(p=tool_xyz) @ _H(_rpy_np(*tool_rpy)))
    return out


def test_preset_file_and_unknown_name():
    assert preset_path(NAME).endswith("bluerov2_alpha5.toml")
    d = load_preset(NAME)
    assert set(d) >= {"model", "vehicle", "fluid", "thrusters", "arm_mount", "arm_joints", "arm_links"}
    with pytest.raises(ValueError, match=r"^preset = 'bluerov3': must be one of \['bluerov2-alpha5'\]$"):
        preset_path("bluerov3")


def test_every_choice_carries_a_source():
    """Each table of the preset has comments naming the sources of its numbers."""
    with open(preset_path(NAME)) as f:
        text = f.read()
    for table in ("[vehicle]", "[thrusters]", "[arm_mount]", "[arm_joints]", "[arm_links]"):
        body = text.split(table, 1)[1].split("\n[", 1)[0]
        assert any(tag in body for tag in ("[P]", "[S]", "[X]")), table


def test_thruster_configuration_has_rank_six():
    p = preset_thrusters(model_params=U.paper_params(vehicle_dofs=("x", "y", "z", "phi", "theta", "psi")))
    T = np.asarray(thruster_configuration(p.positions, p.directions))
    assert T.shape == (6, 8)
    s = np.linalg.svd(T, compute_uv=False)
    assert np.linalg.matrix_rank(T) == 6 and s[-1] > 0.1
    # Horizontal thrusters give no Z force, vertical ones no X/Y force; symmetric layout:
    # equal forward thrust on the four horizontal thrusters' forward components gives no yaw.
    np.testing.assert_allclose(T[2, :4], 0, atol=1e-15)
    np.testing.assert_allclose(T[:2, 4:], 0, atol=1e-15)
    np.testing.assert_allclose(T[:, :4] @ np.array([1.0, 1.0, -1.0, -1.0]), [4 * 0.7071067811865476, 0, 0, 0, 4 * 0.085 * 0.7071067811865476, 0], atol=1e-12)
    np.testing.assert_array_equal(np.asarray(p.thrust_max), 50.0)
    np.testing.assert_array_equal(np.asarray(p.thrust_min), -40.2)
    np.testing.assert_array_equal(np.asarray(p.time_constant), 0.029)


def test_preset_vehicle_is_valid_and_signed_as_fossen():
    v = preset_vehicle(NAME)
    assert float(v.mass) == 13.5
    assert np.all(np.asarray(v.added_mass) < 0) and np.all(np.asarray(v.quadratic_damping) < 0)
    assert np.all(np.asarray(v.linear_damping) <= 0)
    np.testing.assert_allclose(float(v.buoyancy_ratio), 1000.0 * 0.0134 / 13.5, rtol=1e-15)
    base = U.paper_params(vehicle_dofs=tuple(load_preset(NAME)["model"]["vehicle_dofs"]))
    U.validate_params(base.replace(vehicle=v))


def test_preset_motors():
    m = preset_motors(NAME)
    np.testing.assert_array_equal(np.asarray(m.torque_max), [10.0, 10.0, 10.0, 0.6])
    np.testing.assert_array_equal(np.asarray(m.torque_min), [-10.0, -10.0, -10.0, -0.6])
    assert not m.lag and preset_motors(NAME, time_constant=0.01).lag


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_urdf_chain_matches_numpy_homogeneous_transforms(seed):
    d = load_preset(NAME)
    a, mnt = d["arm_joints"], d["arm_mount"]
    joints, base = preset_arm_joints(NAME)
    rng = np.random.default_rng(seed)
    q = rng.uniform(a["lower"], a["upper"])
    frames = jax.jit(lambda q: urdf_chain(joints, q, base))(jnp.asarray(q))
    ref = _np_chain(a["xyz"], a["rpy"], a["axis"], a["tool_xyz"], a["tool_rpy"], q, _H(_rpy_np(*mnt["rpy"]), mnt["position"]))
    assert len(frames) == 5
    for (R, p), H in zip(frames, ref):
        np.testing.assert_allclose(np.asarray(R), H[:3, :3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(p), H[:3, 3], rtol=0, atol=1e-12)


def test_urdf_chain_random_chain_and_known_cases():
    rng = np.random.default_rng(7)
    xyz, rpy, axis = rng.normal(size=(6, 3)) * 0.3, rng.uniform(-math.pi, math.pi, (6, 3)), rng.normal(size=(6, 3))
    tx, tr = rng.normal(size=3) * 0.1, rng.uniform(-1, 1, 3)
    q = rng.uniform(-3, 3, 6)
    j = urdf_joints(xyz, rpy, axis, tx, tr)
    for (R, p), H in zip(urdf_chain(j, jnp.asarray(q)), _np_chain(xyz, rpy, axis, tx, tr, q)):
        np.testing.assert_allclose(np.asarray(R), H[:3, :3], atol=1e-12)
        np.testing.assert_allclose(np.asarray(p), H[:3, 3], atol=1e-12)
    # A planar two-link arm: tool at (l1 cos q1 + l2 cos(q1 + q2), l1 sin q1 + l2 sin(q1 + q2), 0).
    j2 = urdf_joints([[0, 0, 0], [0.7, 0, 0]], [[0, 0, 0], [0, 0, 0]], [[0, 0, 1], [0, 0, 1]], [0.4, 0, 0])
    q1, q2 = 0.3, -1.1
    p = np.asarray(urdf_chain(j2, jnp.asarray([q1, q2]))[-1][1])
    np.testing.assert_allclose(p, [0.7 * math.cos(q1) + 0.4 * math.cos(q1 + q2), 0.7 * math.sin(q1) + 0.4 * math.sin(q1 + q2), 0], atol=1e-15)


def test_urdf_chain_gradient_matches_finite_differences():
    joints, base = preset_arm_joints(NAME)
    f = jax.jit(lambda q: jnp.sum(urdf_chain(joints, q, base)[-1][1] * jnp.asarray([1.0, -2.0, 0.5])))
    q = np.array([1.0, 1.5, 0.7, 2.0])
    g = np.asarray(jax.grad(f)(jnp.asarray(q)))
    fd = np.array([(f(jnp.asarray(q + e)) - f(jnp.asarray(q - e))) / 2e-6 for e in np.eye(4) * 1e-6])
    np.testing.assert_allclose(g, fd, rtol=1e-7, atol=1e-10)


def test_urdf_xml_reader():
    text = """<robot name="two"><link name="a"/><link name="b"/><link name="c"/>
      <joint name="j1" type="revolute"><origin xyz="0 0 0.1" rpy="0 0 0.5"/><axis xyz="0 0 1"/></joint>
      <joint name="j2" type="revolute"><origin xyz="0.2 0 0"/><axis xyz="0 1 0"/></joint>
      <joint name="tip" type="fixed"><origin xyz="0.05 0 0"/></joint></robot>"""
    j = urdf_joints_from_xml(text, ["j1", "j2"], "tip")
    np.testing.assert_array_equal(np.asarray(j.xyz), [[0, 0, 0.1], [0.2, 0, 0]])
    np.testing.assert_array_equal(np.asarray(j.rpy), [[0, 0, 0.5], [0, 0, 0]])
    np.testing.assert_array_equal(np.asarray(j.axis), [[0, 0, 1], [0, 1, 0]])
    np.testing.assert_array_equal(np.asarray(j.tool_xyz), [0.05, 0, 0])
    with pytest.raises(ValueError, match=r"^urdf: joint 'j3' not found; joints in the file: \['j1', 'j2', 'tip'\]$"):
        urdf_joints_from_xml(text, ["j1", "j3"])
    with pytest.raises(ValueError, match=r"^urdf: not valid XML"):
        urdf_joints_from_xml("<robot>", ["j1"])
    with pytest.raises(ValueError, match=r"^urdf joint j1 origin xyz = '0 0': expected three numbers$"):
        urdf_joints_from_xml(text.replace('xyz="0 0 0.1"', 'xyz="0 0"'), ["j1"])


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"axis": [[0, 0, 1], [0, 0, 0]]}, r"^arm_joints\.axis\[1\]: zero length"),
        ({"xyz": [[0, 0, 0]]}, r"^arm_joints\.rpy has shape \(2, 3\), expected \(1, 3\)"),
        ({"rpy": [[0, 0, np.nan], [0, 0, 0]]}, r"^arm_joints\.rpy = .*must be finite"),
        ({"tool_xyz": [0, 0]}, r"^arm_joints\.tool_xyz has shape \(2,\), expected \(3,\)"),
    ],
)
def test_bad_urdf_joints(kw, match):
    args = {"xyz": [[0, 0, 0], [0.1, 0, 0]], "rpy": [[0, 0, 0], [0, 0, 0]], "axis": [[0, 0, 1], [0, 1, 0]], "tool_xyz": [0, 0, 0]}
    args.update(kw)
    with pytest.raises(ValueError, match=match) as e:
        urdf_joints(args["xyz"], args["rpy"], args["axis"], args["tool_xyz"])
    assert "\n" not in str(e.value)
