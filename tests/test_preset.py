"""The BlueROV2 Heavy + Alpha 5 preset: its data, the rank of its thruster configuration,
its vehicle as valid parameters, and the URDF-style arm chain against an independent chain
of NumPy 4x4 homogeneous transforms."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_matches_central_difference, central_difference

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
    with pytest.raises(ValueError, match=r"^preset = 'bluerov3': must be one of \['bluerov2-alpha5', 'bluerov2-alpha5-hinsdale'\]$"):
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
    np.testing.assert_allclose(
        T[:, :4] @ np.array([1.0, 1.0, -1.0, -1.0]), [4 * 0.7071067811865476, 0, 0, 0, 4 * 0.085 * 0.7071067811865476, 0], atol=1e-12
    )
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
    np.testing.assert_allclose(
        p, [0.7 * math.cos(q1) + 0.4 * math.cos(q1 + q2), 0.7 * math.sin(q1) + 0.4 * math.sin(q1 + q2), 0], atol=1e-15
    )


def test_urdf_chain_gradient_matches_finite_differences():
    """The gradient of a tool-position component in the joint angles against central
    differences (steps 1e-4 and 5e-5 rad) within their error estimate
    (`conftest.central_difference`), at most 1e-3 of the gradient's largest component."""
    joints, base = preset_arm_joints(NAME)
    f = jax.jit(lambda q: jnp.sum(urdf_chain(joints, q, base)[-1][1] * jnp.asarray([1.0, -2.0, 0.5])))
    q = np.array([1.0, 1.5, 0.7, 2.0])
    g = np.asarray(jax.grad(f)(jnp.asarray(q)))
    cd = central_difference(lambda v: float(f(jnp.asarray(v))), q, list(np.eye(4)), 1e-4)
    assert_matches_central_difference("d tool / dq", g, cd, scale=np.abs(cd.value).max())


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


# ------------------------------------------------- the URDF arm as the model's DH table


def _dh_arm(dh):
    """`ArmParams` of a `DHArm` (unit radii and density: kinematics only)."""
    from uvms_jax._params import ArmParams

    n = len(dh.d)
    f = jnp.asarray
    return ArmParams(
        alpha=f(dh.alpha),
        a=f(dh.a),
        d=f(dh.d),
        theta_offset=f(dh.theta_offset),
        base_position=f(dh.base_position),
        base_rpy=f(dh.base_rpy),
        tool_offset=f(dh.tool_offset),
        link_radius=f(np.full(n, 0.02)),
        density=f(1000.0),
        n_joints=n,
    )


def _chains():
    """The preset's arm and random chains with skew, parallel, intersecting and coincident
    axes: ``(xyz, rpy, axis, tool_xyz, tool_rpy, base 4x4)``."""
    j, (R0, p0) = preset_arm_joints(NAME)
    base = _H(np.asarray(R0), np.asarray(p0))
    out = [tuple(np.asarray(x) for x in (j.xyz, j.rpy, j.axis, j.tool_xyz, j.tool_rpy)) + (base,)]
    rng = np.random.default_rng(3)
    for kind in ("skew", "parallel", "intersecting", "coincident"):
        n = 5
        xyz, rpy = rng.normal(size=(n, 3)) * 0.2, rng.uniform(-math.pi, math.pi, (n, 3))
        axis = rng.normal(size=(n, 3))
        if kind == "parallel":  # joints 2-4 about parallel axes (zero rotations between them)
            rpy[2:4] = 0.0
            axis[1:4] = axis[1]
        if kind == "intersecting":  # joint 3's origin on joint 2's axis line: the axes meet
            rpy[2] = 0.0
            xyz[2] = 0.13 * axis[1] / np.linalg.norm(axis[1])
        if kind == "coincident":  # joints 2 and 3 on one line
            rpy[2] = 0.0
            axis[2] = axis[1]
            xyz[2] = -0.2 * axis[1] / np.linalg.norm(axis[1])
        out.append(
            (xyz, rpy, axis, rng.normal(size=3) * 0.1, rng.uniform(-1, 1, 3), _H(_rpy_np(*rng.uniform(-1, 1, 3)), rng.normal(size=3) * 0.1))
        )
    return out


@pytest.mark.parametrize("k", range(5))
def test_dh_from_urdf_equals_numpy_chain(k):
    """The DH table of a URDF chain gives, at random joint angles, the same joint axes
    (lines and directions), the same tool point and the same tool frame (up to the constant
    `tool_rotation`) as an independent chain of NumPy 4x4 transforms, to 1e-12."""
    from uvms_jax.kinematics import arm_forward_kinematics
    from uvms_jax.presets import dh_from_urdf

    xyz, rpy, axis, tx, tr, base = _chains()[k]
    dh = dh_from_urdf(urdf_joints(xyz, rpy, axis, tx, tr), (base[:3, :3], base[:3, 3]))
    arm = _dh_arm(dh)
    fk = jax.jit(lambda q: arm_forward_kinematics(arm, q))
    rng = np.random.default_rng(10 + k)
    for _ in range(4):
        q = rng.uniform(-3, 3, len(xyz))
        H = _np_chain(xyz, rpy, axis, tx, tr, q, base=base)
        ak = fk(jnp.asarray(q))
        for i in range(len(xyz)):
            z_urdf = H[i][:3, :3] @ (axis[i] / np.linalg.norm(axis[i]))
            z_dh = np.asarray(ak.R[i])[:, 2]
            np.testing.assert_allclose(z_dh, z_urdf, atol=1e-12)
            np.testing.assert_allclose(np.cross(H[i][:3, 3] - np.asarray(ak.p[i]), z_urdf), 0.0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(ak.p_ee), H[-1][:3, 3], atol=1e-12)
        np.testing.assert_allclose(np.asarray(ak.R_ee) @ dh.tool_rotation, H[-1][:3, :3], atol=1e-12)


def test_preset_model_links_and_vehicle():
    """The preset model: the arm's links have the datasheet's masses and displaced volumes
    (links 1-4 as cylinders), link 0 adds to the vehicle, the arm mounts where the file says."""
    from uvms_jax.dynamics import body_mass_matrices
    from uvms_jax.presets import preset_params

    p = preset_params(NAME)
    d = load_preset(NAME)
    bm = body_mass_matrices(p)
    np.testing.assert_allclose(np.asarray(bm.mass[1:]), d["arm_links"]["mass"][1:], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(bm.volume[1:]), d["arm_links"]["volume"][1:], rtol=1e-12)
    m_v = d["vehicle"]["mass"] + d["arm_links"]["mass"][0]
    np.testing.assert_allclose(float(p.vehicle.mass), m_v, rtol=1e-15)
    buoyant = d["vehicle"]["buoyancy_ratio"] * d["vehicle"]["mass"] + d["fluid"]["density"] * d["arm_links"]["volume"][0]
    np.testing.assert_allclose(float(p.vehicle.buoyancy_ratio) * m_v, buoyant, rtol=1e-12)
    assert p.vehicle_dofs == ("x", "y", "z", "phi", "theta", "psi") and p.n_joints == 4
    np.testing.assert_allclose(np.asarray(p.arm.base_position), d["arm_mount"]["position"], atol=1e-15)


def test_per_link_density_is_validated():
    from uvms_jax.presets import preset_params

    p = preset_params(NAME)
    with pytest.raises(ValueError, match=r"^params\.arm\.density = .*: allowed range is \(0, inf\) kg/m\^3$"):
        U.validate_params(p.replace(arm=p.arm.replace(density=p.arm.density.at[2].set(-1.0))))
    with pytest.raises(ValueError, match=r"params\.arm\.density has shape \(3,\)"):
        U.validate_params(p.replace(arm=p.arm.replace(density=p.arm.density[:3])))


# ------------------------------------------------- uvms-sim --preset: thrusters in the loop


def test_sim_preset_runs_thrusters_in_the_loop(tmp_path, capsys):
    """``uvms-sim --preset``: case 4 by default through the preset's thrusters and motors.
    The delivered thrusts stay within their limits and start at zero (lag); the delivered
    body wrench is T u, T built here from the file's positions and directions; the joint
    torques stay within their limits; every actuator array is labelled with its unit; the
    thrust and motor figures are written; no paper value stands beside a preset's; the joint
    stops' time at a limit is reported per joint, and ``--animate`` writes the GIF."""
    import json

    from PIL import Image

    from uvms_jax.cli.sim import main
    from uvms_jax.files import load_npz

    out = tmp_path / "run"
    # 0.5 s at 5 ms: the held-out evaluation of the preset in test_tuning.py, one compiled program
    rc = main(["--preset", NAME, "--duration", "0.5", "--dt", "0.005", "--out", str(out), "--quiet", "--animate"])
    assert rc == 0
    doc = json.loads((out / "tables.json").read_text())
    assert doc["preset"] == NAME and doc["paper"] is None and list(doc["table5"]) == ["case4"]
    # the preset's joint stops: reported per joint; its task stays inside the joint ranges
    stops = doc["joint_limits"]["case4"]
    assert sorted(stops) == sorted(f"joint_limits.{f}.q{i}" for f in ("time_at_limit", "max_penetration") for i in range(1, 5))
    assert all(e["value"] == 0.0 for e in stops.values())
    with Image.open(out / "animation_case4.gif") as im:  # every record sample (0.05 s) of the 0.5 s run
        assert im.n_frames == 11
    arr, _ = load_npz(out / "timeseries_case4.npz")
    d = load_preset(NAME)["thrusters"]
    u = arr["actuator.thrusters.thrust"]
    assert u.units == "N" and u.coords[-1] == [f"T{i}" for i in range(1, 9)]
    assert np.all(u.data <= np.asarray(d["thrust_max"]) + 1e-9) and np.all(u.data >= np.asarray(d["thrust_min"]) - 1e-9)
    np.testing.assert_array_equal(u.data[0], 0.0)
    assert np.abs(u.data).max() > 5.0  # the thrusters do work
    pos, dirs = np.asarray(d["positions"]), np.asarray(d["directions"])
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    T = np.vstack([dirs.T, np.cross(pos, dirs).T])
    w = arr["actuator.thrusters.wrench_delivered"]
    assert w.units == ["N", "N", "N", "N m", "N m", "N m"]
    np.testing.assert_allclose(w.data, u.data @ T.T, atol=1e-9)
    tq = arr["actuator.motors.torque"]
    assert tq.units == "N m" and tq.coords[-1] == ["q1", "q2", "q3", "q4"]
    assert np.all(np.abs(tq.data) <= np.asarray(load_preset(NAME)["arm_joints"]["torque_max"]) + 1e-9)
    assert (out / "figA_thrust.png").stat().st_size > 10_000
    assert (out / "figA_joint_motor_torque.png").stat().st_size > 10_000


def test_preset_model_in_float32():
    """With float64 off the preset's model is float32, its DH table computed in float64
    first (the row check of dh_from_urdf would fail on float32 arithmetic)."""
    from uvms_jax.presets import preset_params

    p64 = preset_params(NAME)
    with jax.enable_x64(False):
        p32 = preset_params(NAME)
        assert p32.arm.d.dtype == jnp.float32 and p32.vehicle.mass.dtype == jnp.float32
        for name in ("alpha", "a", "d", "theta_offset", "base_position", "link_radius", "density"):
            np.testing.assert_allclose(
                np.asarray(getattr(p32.arm, name), float), np.asarray(getattr(p64.arm, name)), rtol=1e-6, atol=1e-7, err_msg=name
            )
