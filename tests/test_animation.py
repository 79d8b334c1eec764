"""`uvms_jax.plotting.animate`: the drawn geometry is the model's forward kinematics, the GIF
has one frame per drawn sample, and each bad input is refused with its name before
anything is drawn.

The geometry is compared with `forward_kinematics` computed separately (the same float64
products: equal to a few ulps of the 2 m scale); the box's edges are the hull's axes
(2 x the semi-axes) rotated, so their lengths equal 2 a_k to a few ulps.
"""

import numpy as np
import pytest
from PIL import Image

import uvms_jax as U
from uvms_jax.export import HULL_ASPECT
from uvms_jax.plotting import animate, animation_frames

EPS = np.finfo(np.float64).eps


@pytest.fixture(scope="module")
def record():
    p = U.paper_params(vehicle_dofs=("x", "y", "z", "phi", "theta", "psi"))
    T = 7
    t = np.linspace(0.0, 0.6, T)
    rng = np.random.default_rng(0)
    zeta = np.cumsum(rng.normal(scale=0.05, size=(T, p.n_dof)), 0)
    x_d = np.concatenate([np.linspace([1.0, 0.0, 0.5], [1.2, 0.3, 0.4], T), np.zeros((T, 3))], 1)
    return p, {"t": t, "zeta": zeta, "x_d": x_d}


def test_frames_are_the_forward_kinematics(record):
    """The arm's polyline is vehicle origin, base, DH frame origins, p_E; the box is centred
    on the vehicle with edges 2 a_k along the rotated body axes; x_d is the record's."""
    p, rec = record
    fr = animation_frames(rec, p)
    vol = float(p.vehicle.mass) / float(p.fluid_params.density)
    a = np.asarray(HULL_ASPECT) * (vol / (4 / 3 * np.pi * np.prod(HULL_ASPECT))) ** (1 / 3)
    for k in (0, 3, 6):
        kin = U.forward_kinematics(p, rec["zeta"][k])
        R, pos = np.asarray(kin.I_R_v), np.asarray(kin.eta[:3])
        want = np.concatenate([[pos, pos + R @ np.asarray(p.arm.base_position)], np.asarray(kin.I_p_i), [np.asarray(kin.p_E)]])
        np.testing.assert_allclose(fr["arm"][k], want, rtol=0, atol=64 * EPS * 4)
        box = fr["box"][k]
        np.testing.assert_allclose(box.mean(0), pos, rtol=0, atol=64 * EPS * 4)
        for axis in range(3):  # corners 0 and the one differing in this axis's sign
            j = 4 if axis == 0 else 2 if axis == 1 else 1
            np.testing.assert_allclose(box[j] - box[0], 2 * a[axis] * R[:, axis], rtol=0, atol=64 * EPS * 4)
    np.testing.assert_array_equal(fr["x_d"], rec["x_d"][:, :3])


def test_gif_has_one_frame_per_drawn_sample(record, tmp_path):
    """Every sample when the record is shorter than max_frames; max_frames evenly spaced
    otherwise; the frame duration is 1000 / fps ms."""
    p, rec = record
    out = animate(rec, p, tmp_path / "a.gif", fps=10, dpi=40)
    with Image.open(out) as im:
        assert im.n_frames == 7 and im.info["duration"] == 100
    out = animate(rec, p, tmp_path / "sub" / "b.gif", max_frames=3, dpi=40, title="test")
    with Image.open(out) as im:
        assert im.n_frames == 3
    assert sorted(x.name for x in tmp_path.rglob("*")) == ["a.gif", "b.gif", "sub"]  # no temporary file left


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(path="a.png"), r"suffix must be one of \['.gif', '.mp4'\]"),
        (dict(fps=0), r"fps = 0: allowed range is \(0, 100\] frames/s"),
        (dict(max_frames=1), r"max_frames = 1: must be an integer >= 2"),
        (dict(drop="zeta"), r"record: no 'zeta' series"),
        (dict(width=9), r"record: zeta has shape \(7, 9\) and t \(7,\): expected \(T, 12\)"),
    ],
)
def test_bad_input_is_named(record, tmp_path, change, match):
    p, rec = record
    rec = dict(rec)
    if "drop" in change:
        rec.pop(change["drop"])
    if "width" in change:
        rec["zeta"] = rec["zeta"][:, : change["width"]]
    kw = {k: v for k, v in change.items() if k in ("fps", "max_frames")}
    with pytest.raises(ValueError, match=match):
        animate(rec, p, tmp_path / change.get("path", "x.gif"), **kw)
    assert not list(tmp_path.iterdir())
