"""The log loader (`uvms_jax.data.logs`): named errors, repeated rows, smoothing and
differentiation, frames, hemispheres, masks, initial velocities and the shipped subset."""

import gzip
from pathlib import Path

import numpy as np
import pytest

from uvms_jax.data import (
    EmptyLogError,
    LogError,
    MissingColumnError,
    MissingFileError,
    NonMonotonicTimeError,
    TrialTooShortError,
    euler_zyx,
    hinsdale_dir,
    list_trials,
    load_trial,
    trajectory_id,
)

JOINT_HEADER = "time_secs,axis_a_pos,axis_b_pos,axis_c_pos,axis_d_pos,axis_e_pos"
MOCAP_HEADER = "time_secs,x_pose,y_pose,z_pose,x_ori,y_ori,z_ori,w_ori"
IMU_HEADER = "time_secs,x_ori,y_ori,z_ori,w_ori,x_angvel,y_angvel,z_angvel"
W = 2 * np.pi * 0.2  # rad/s: the synthetic joint motion (0.2 Hz, within the arm's trajectories' content)
AMP = 0.5  # rad


def quat_zyx(r, p, y):
    """Scalar-last quaternion of ZYX angles."""
    cr, sr, cp, sp, cy, sy = np.cos(r / 2), np.sin(r / 2), np.cos(p / 2), np.sin(p / 2), np.cos(y / 2), np.sin(y / 2)
    return np.stack(
        [sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], -1
    )


def joint_truth(t):
    return AMP * np.sin(W * t)


def write_csv(path: Path, header: str, rows, gz=True):
    text = header + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + ("\n" if len(rows) else "")
    if gz:
        path.with_name(path.name + ".gz").write_bytes(gzip.compress(text.encode()))
    else:
        path.write_text(text)


def make_trial(folder: Path, name="001-0", *, T=12.0, start=2.0, repeat=True, mocap=None, imu_rp=None, gz=True):
    """A synthetic trial: every joint axis 0.5 sin(0.4 pi t) updated at 22 Hz and logged at 55 Hz
    (each update logged at its instant and repeated in the rows between updates, as the
    real logger does, when `repeat`); a mocap pose at 99 Hz
    (`mocap(t)` -> (pos FLU (n, 3), rpy FLU (n, 3)), default: still); the IMU reading the same roll
    and pitch (plus `imu_rp(t)` if given)."""
    folder.mkdir(parents=True, exist_ok=True)
    t_upd = np.arange(0.0, T, 1 / 22)
    v = joint_truth(t_upd)
    if repeat:
        t_log = np.union1d(t_upd, np.arange(0.0, T, 1 / 55))
        k = np.searchsorted(t_upd, t_log, side="right") - 1
        t_js, v_js = t_log, v[k]
    else:
        t_js, v_js = t_upd, v
    write_csv(folder / f"traj{name}_joint_states.csv", JOINT_HEADER, np.stack([t_js, 0 * v_js + 0.0013, v_js, v_js, v_js, v_js], -1), gz)
    tm = np.arange(0.0, T, 1 / 99)
    if mocap is None:
        pos, rpy = np.tile([1.0, 0.5, 0.6], (len(tm), 1)), np.tile([0.05, 0.03, 1.0], (len(tm), 1))
    else:
        pos, rpy = mocap(tm)
    qm = quat_zyx(*rpy.T)
    write_csv(folder / f"traj{name}_mocap.csv", MOCAP_HEADER, np.concatenate([tm[:, None], pos, qm], -1), gz)
    ti = np.arange(0.0, T, 1 / 20)
    rpy_i = np.stack([np.interp(ti, tm, rpy[:, i]) for i in range(3)], -1) + np.array([0.01, -0.01, 1.3])
    if imu_rp is not None:
        rpy_i[:, :2] += imu_rp(ti)
    write_csv(
        folder / f"traj{name}_imu.csv", IMU_HEADER, np.concatenate([ti[:, None], quat_zyx(*rpy_i.T), 0 * ti[:, None] + np.zeros(3)], -1), gz
    )
    (folder / f"metadata_{name}.yml").write_text(f"start_time: {start}\n")
    return folder


# --- named errors ------------------------------------------------------------------------


def test_missing_column_is_named(tmp_path):
    d = make_trial(tmp_path)
    p = d / "traj001-0_mocap.csv.gz"
    text = gzip.decompress(p.read_bytes()).decode().replace("z_pose", "zz_pose", 1)
    p.write_bytes(gzip.compress(text.encode()))
    with pytest.raises(MissingColumnError, match=r"traj001-0_mocap.csv.gz: missing column\(s\) \['z_pose'\]"):
        load_trial(d, "001-0")


@pytest.mark.parametrize("content", ["", JOINT_HEADER + "\n"])
def test_empty_file_is_named(tmp_path, content):
    d = make_trial(tmp_path)
    p = d / "traj001-0_joint_states.csv.gz"
    p.write_bytes(gzip.compress(content.encode()))
    with pytest.raises(EmptyLogError, match="traj001-0_joint_states.csv.gz: (empty file|header only)"):
        load_trial(d, "001-0")


def test_non_monotonic_time_is_named(tmp_path):
    d = make_trial(tmp_path, gz=False)
    p = d / "traj001-0_imu.csv"
    lines = p.read_text().splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(NonMonotonicTimeError, match="traj001-0_imu.csv: time_secs decreases at row"):
        load_trial(d, "001-0")


def test_too_short_trial_is_named(tmp_path):
    d = make_trial(tmp_path, T=12.0, start=11.95)
    with pytest.raises(TrialTooShortError, match="trial 001-0: .* too short"):
        load_trial(d, "001-0")
    # long enough on the clock, but the vehicle sits above the surface limit throughout
    d2 = make_trial(tmp_path / "b", mocap=lambda t: (np.tile([1.0, 0.0, 1.25], (len(t), 1)), np.zeros((len(t), 3))))
    with pytest.raises(TrialTooShortError, match="usable mocap"):
        load_trial(d2, "001-0")


def test_missing_file_and_foreign_folder_are_named(tmp_path):
    d = make_trial(tmp_path)
    (d / "traj001-0_imu.csv.gz").unlink()
    with pytest.raises(MissingFileError, match="traj001-0_imu.csv\\[.gz\\]: file not found"):
        load_trial(d, "001-0")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "data.csv").write_text("a,b\n1,2\n")
    with pytest.raises(LogError, match="no trial in the Hinsdale format"):
        list_trials(tmp_path / "other")
    d2 = make_trial(tmp_path / "gz")
    p = d2 / "traj001-0_mocap.csv.gz"
    p.write_bytes(b"not gzip")
    with pytest.raises(LogError, match="not a readable gzip file"):
        load_trial(d2, "001-0")


# --- joints --------------------------------------------------------------------------------


def test_repeated_rows_are_dropped(tmp_path):
    """The loader drops the repeats, so the log with each update repeated gives the same spline
    as the log of the updates alone (to rounding: the same data in, the same solve)."""
    a = load_trial(make_trial(tmp_path / "rep", repeat=True), "001-0", duration=9.0)
    b = load_trial(make_trial(tmp_path / "upd", repeat=False), "001-0", duration=9.0)
    for x, y in ((a.q, b.q), (a.q_dot, b.q_dot), (a.q_ddot, b.q_ddot)):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * np.abs(y).max())


def test_joint_rates_of_the_smoothing_spline(tmp_path):
    """q, q_dot and q_ddot against the sampled sinusoid's exact values, away from the ends (1 s).

    The smoothing spline's transfer function is 1 / (1 + lam w^4) (lam = 1e-4 s^4), so at w it
    shrinks the k-th derivative's amplitude A w^k by lam w^4 A w^k. The 22 Hz sampling adds the
    error of a cubic spline through the samples, C_k h^(4-k) max|f^(4)| with C = 5/384, 1/24, 3/8
    (Hall and Meyer's bounds for k = 0, 1, 2), h = 1/22 s, max|f^(4)| = A w^4. The bound is twice
    the sum."""
    tr = load_trial(make_trial(tmp_path), "001-0")
    t = tr.t_half + tr.t0
    inner = (t > 1.0) & (t < t[-1] - 1.0)
    lam, h = 1e-4, 1 / 22
    for k, x in enumerate((tr.q, tr.q_dot, tr.q_ddot)):
        exact = AMP * W**k * np.sin(W * t + k * np.pi / 2)
        bound = 2 * (lam * W**4 * AMP * W**k + (5 / 384, 1 / 24, 3 / 8)[k] * h ** (4 - k) * AMP * W**4)
        err = np.abs(x[inner, 1] - exact[inner]).max()
        assert err < bound, (k, err, bound)


# --- frames, hemisphere, masks, initial velocity --------------------------------------------


def test_mocap_frames_to_ned(tmp_path):
    """A pose in the world z-up frame with forward-left-up body axes becomes NED / FRD:
    (x, -y, -z) and ZYX angles (phi, -theta, -psi), to float64 rounding of the interpolation."""
    rpy = np.array([0.1, 0.2, 0.7])
    pos = np.array([1.0, 0.4, 0.6])
    mc = lambda t: (np.tile(pos, (len(t), 1)), np.tile(rpy, (len(t), 1)))
    tr = load_trial(make_trial(tmp_path, mocap=mc), "001-0")
    np.testing.assert_allclose(tr.eta[:, :3], np.tile([1.0, -0.4, -0.6], (len(tr.t), 1)), atol=1e-12)
    np.testing.assert_allclose(tr.eta[:, 3:], np.tile([0.1, -0.2, -0.7], (len(tr.t), 1)), atol=1e-12)
    np.testing.assert_allclose(euler_zyx(tr.quat), tr.eta[:, 3:], atol=1e-12)


def test_hemisphere_and_yaw_unwrapped(tmp_path):
    """A yaw ramp through +-pi, logged with the quaternion's sign flipped on every other row,
    comes out as one continuous quaternion track and an unwrapped yaw (NED: -psi_FLU)."""
    rate = 0.5

    def mc(t):
        return np.tile([1.0, 0.0, 0.6], (len(t), 1)), np.stack([0 * t, 0 * t, 2.5 + rate * t], -1)

    d = make_trial(tmp_path, mocap=mc, gz=False)
    p = d / "traj001-0_mocap.csv"
    lines = p.read_text().splitlines()
    for i in range(2, len(lines), 2):
        v = lines[i].split(",")
        lines[i] = ",".join(v[:4] + [repr(-float(x)) for x in v[4:]])
    p.write_text("\n".join(lines) + "\n")
    tr = load_trial(d, "001-0")
    assert np.all(np.sum(tr.quat[1:] * tr.quat[:-1], -1) > 0.99)
    psi = tr.eta[:, 5]
    assert abs(np.angle(np.exp(1j * (psi[0] + 2.5 + rate * tr.t0)))) < 1e-9
    np.testing.assert_allclose(np.diff(psi), -rate * tr.dt, atol=1e-9)


def test_masks_gaps_contact_and_corrupt_orientation(tmp_path):
    """A 0.3 s mocap gap, a stretch above the surface limit and a 20-degree orientation fault
    (the IMU disagrees) are masked; the rest of the grid is not."""

    fault = lambda t: np.where((t > 8.5) & (t < 9.5), np.radians(20), 0.0)

    def mc(t):
        z = np.where((t > 6.0) & (t < 7.0), 1.25, 0.6)
        rpy = np.tile([0.05, 0.03, 1.0], (len(t), 1))
        rpy[:, 1] += fault(t)
        return np.stack([0 * t + 1.0, 0 * t, z], -1), rpy

    imu = lambda t: np.stack([0 * t, -np.interp(t, np.arange(0.0, 12.0, 1 / 99), fault(np.arange(0.0, 12.0, 1 / 99)))], -1)
    d = make_trial(tmp_path, mocap=mc, imu_rp=imu, gz=False)
    p = d / "traj001-0_mocap.csv"
    lines = p.read_text().splitlines()
    tm = np.array([float(ln.split(",")[0]) for ln in lines[1:]])
    keep = [lines[0]] + [ln for ln, t in zip(lines[1:], tm) if not (4.0 < t < 4.3)]
    p.write_text("\n".join(keep) + "\n")
    tr = load_trial(d, "001-0")
    t = tr.t + tr.t0
    for lo, hi in ((4.05, 4.25), (6.05, 6.95), (8.55, 9.45)):
        assert not tr.mask[(t > lo) & (t < hi)].any(), (lo, hi)
    clean = ~(((t > 3.9) & (t < 4.4)) | ((t > 5.9) & (t < 7.1)) | ((t > 8.4) & (t < 9.6)))
    assert tr.mask[clean].all()


def test_initial_velocity_of_a_linear_motion(tmp_path):
    """A pose moving at constant rates: the quadratic fit returns those rates (exact for a linear
    signal) up to the interpolation's error: the orientation is interpolated along the chord
    between quaternions, which leaves the straight line of the ZYX angles by at most theta^2
    (theta = |rate| h, h = 1/99 s the mocap step); the fitted slope moves by at most that times
    the sum of the least-squares slope weights. NED: y, z, theta and psi change sign."""
    v = np.array([0.02, -0.01, 0.025, 0.01, 0.02, -0.03])

    def mc(t):
        return np.array([1.0, 0.0, 0.5]) + v[:3] * t[:, None], np.array([0.0, 0.0, 1.0]) + v[3:] * t[:, None]

    tr = load_trial(make_trial(tmp_path, mocap=mc), "001-0")
    tt = tr.t[: int(round(0.5 / tr.dt)) + 1]
    weights = np.linalg.pinv(np.stack([np.ones_like(tt), tt, tt**2], -1))[1]
    bound = (np.linalg.norm(v[3:]) / 99) ** 2 * np.abs(weights).sum() + 1e-12
    err = np.abs(tr.eta_dot0 - v * np.array([1, -1, -1, 1, -1, -1]))
    assert np.all(err[:3] < 1e-12) and np.all(err[3:] < bound), (err, bound)


def test_trajectory_ids():
    assert trajectory_id("_alt_001-2") == "_alt_001"
    assert trajectory_id("003-1") == "003"
    assert trajectory_id("baseline1") == "baseline1"


# --- the shipped subset ----------------------------------------------------------------------


def test_shipped_subset_loads():
    """The subset in the package: at most 8 MB, with the source's LICENSE and README; every
    trial loads with more than half of its grid usable and its arm moving."""
    root = Path(str(hinsdale_dir()))
    size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    assert size <= 8e6
    assert "Hannah Kolano" in (root / "LICENSE").read_text()
    assert "18d9b2f5e9b687c535b6d69f70860fe6a9fff270" in (root / "README.md").read_text()
    names = list_trials(root / "trials")
    assert len(names) >= 10
    for n in names[:3] + names[-3:]:
        tr = load_trial(root / "trials", n, dt=0.1)
        assert tr.mask.mean() > 0.5
        assert np.abs(tr.q_dot).max() > 0.05  # rad/s: the arm moves
