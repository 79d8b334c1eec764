"""Logs of a free-floating BlueROV2 + Alpha 5 (the Hinsdale 2023 format) as arrays on a grid.

A folder holds, per trial ``ID``: ``trajID_joint_states.csv[.gz]``, ``trajID_mocap.csv[.gz]``,
``trajID_imu.csv[.gz]`` and ``metadata_ID.yml`` (``start_time: s``); baselines (the arm still) are
``baselineK_*.csv[.gz]`` without metadata. `load_trial` reads one trial and

- drops repeated rows: each joint axis keeps the samples where its value changed (the logger
  repeats the last value between the axis' own updates);
- fits a cubic smoothing spline to each axis and differentiates it (the logged velocities are
  not used: they are about 0.84 x the rate of the positions);
- converts the mocap pose from the world z-up frame and forward-left-up body axes to the
  model's NED world and forward-right-down (FRD) body axes: ``R_ned = R_x(pi) R_flu R_x(pi)``,
  i.e. the quaternion (x, y, z, w) becomes (x, -y, -z, w) and the ZYX angles (phi, -theta, -psi);
- keeps the quaternions on one hemisphere, resamples positions (linear) and orientations
  (normalised linear interpolation) onto the grid, and unwraps the yaw;
- masks grid points inside a mocap gap longer than `max_gap`, in floor or surface contact
  (world height below `floor_z` or above `surface_z`), or where the mocap orientation is
  corrupt (its roll or pitch leaves the IMU's, offset by their median difference over the trial,
  by more than `corrupt_deg`);
- estimates the initial velocity by a least-squares quadratic over the first `fit_window`
  seconds of the resampled pose.

Every input defect is one `LogError` subclass with a one-line message naming the file.
"""

from __future__ import annotations

import gzip
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "LogError",
    "MissingFileError",
    "MissingColumnError",
    "EmptyLogError",
    "NonMonotonicTimeError",
    "TrialTooShortError",
    "Trial",
    "JointMap",
    "read_log",
    "list_trials",
    "load_trial",
    "load_trials",
    "trajectory_id",
    "euler_zyx",
    "JOINT_COLUMNS",
    "MOCAP_COLUMNS",
    "IMU_COLUMNS",
]

#: Joint axes of the Alpha 5 in the model's joint order (base, shoulder, elbow, wrist).
JOINT_AXES = ("axis_e", "axis_d", "axis_c", "axis_b")
JOINT_COLUMNS = ("time_secs",) + tuple(f"{a}_pos" for a in JOINT_AXES)
MOCAP_COLUMNS = ("time_secs", "x_pose", "y_pose", "z_pose", "x_ori", "y_ori", "z_ori", "w_ori")
IMU_COLUMNS = ("time_secs", "x_ori", "y_ori", "z_ori", "w_ori", "x_angvel", "y_angvel", "z_angvel")


class LogError(ValueError):
    """A log cannot be used (the message is one line naming the file and the defect)."""


class MissingFileError(LogError):
    """A trial's file is not in the folder."""


class MissingColumnError(LogError):
    """A CSV lacks a column the loader needs."""


class EmptyLogError(LogError):
    """A CSV has a header and no rows, or nothing at all."""


class NonMonotonicTimeError(LogError):
    """A CSV's ``time_secs`` decreases somewhere."""


class TrialTooShortError(LogError):
    """A trial leaves too little usable time (after its start and the masks)."""


@dataclass(frozen=True)
class JointMap:
    """Model joint angle ``q_i = sign_i * axis_i + offset_i`` of the logged hardware axes
    (`JOINT_AXES` order), rad."""

    sign: tuple = (1.0, 1.0, 1.0, 1.0)
    offset: tuple = (0.0, 0.0, 0.0, 0.0)

    def apply(self, axes):
        return np.asarray(self.sign) * np.asarray(axes) + np.asarray(self.offset)


@dataclass
class Trial:
    """One trial on a uniform grid (NED world, FRD body axes, the model's joint angles).

    - `name`: the trial id (``"_alt_001-0"``, ``"003-1"``, ``"baseline1"``).
    - `t`: (K,) grid times, s, from the trial's start (`t0` in the log's time base).
    - `eta`: (K, 6) mocap pose: x, y, z (m, NED), phi, theta, psi (rad, ZYX, yaw unwrapped).
    - `quat`: (K, 4) mocap orientation, scalar last, on one hemisphere.
    - `mask`: (K,) True where the mocap sample is usable.
    - `t_half`: (2K - 1,) the grid and its midpoints; `q`, `q_dot`, `q_ddot`: (2K - 1, n) the
      smoothed joint angles (rad) and their rates there (the stages of an RK4 step).
    - `eta_dot0`: (6,) initial rate of `eta` (m/s, rad/s).
    - `quiet`: (Q, 6) mocap pose over the quiet time before the trial's start (the arm still),
      with `q_quiet` (n,) the joint angles there; empty when there is none.
    """

    name: str
    t0: float
    t: np.ndarray
    eta: np.ndarray
    quat: np.ndarray
    mask: np.ndarray
    t_half: np.ndarray
    q: np.ndarray
    q_dot: np.ndarray
    q_ddot: np.ndarray
    eta_dot0: np.ndarray
    quiet: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    q_quiet: np.ndarray = field(default_factory=lambda: np.zeros(4))

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])


def _open_text(path: Path) -> str:
    raw = path.read_bytes()
    if path.suffix == ".gz":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as e:
            raise LogError(f"{path.name}: not a readable gzip file ({e})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise LogError(f"{path.name}: not a UTF-8 text file") from None


def read_log(path, columns) -> dict:
    """The named `columns` of a CSV log (``.csv`` or ``.csv.gz``) as float arrays.

    Rows with a non-finite entry in `columns` are dropped; exact repeats of a time stamp keep
    their first row. **Raises** `EmptyLogError`, `MissingColumnError`, `NonMonotonicTimeError`,
    `LogError` (unparsable numbers).
    """
    path = Path(path)
    text = _open_text(path)
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise EmptyLogError(f"{path.name}: empty file (no header, no rows)")
    header = [h.strip() for h in lines[0].split(",")]
    missing = [c for c in columns if c not in header]
    if missing:
        raise MissingColumnError(f"{path.name}: missing column(s) {missing} (columns in the file: {header})")
    if len(lines) < 2:
        raise EmptyLogError(f"{path.name}: header only, no rows")
    idx = [header.index(c) for c in columns]
    try:
        rows = np.array([[float(r.split(",")[i]) for i in idx] for r in lines[1:]])
    except (ValueError, IndexError) as e:
        raise LogError(f"{path.name}: unreadable row ({e})") from None
    rows = rows[np.all(np.isfinite(rows), axis=1)]
    if len(rows) == 0:
        raise EmptyLogError(f"{path.name}: no row with finite values")
    t = rows[:, columns.index("time_secs")]
    bad = np.flatnonzero(np.diff(t) < 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise NonMonotonicTimeError(f"{path.name}: time_secs decreases at row {i + 1} ({t[i - 1]!r} -> {t[i]!r})")
    keep = np.concatenate([[True], np.diff(t) > 0])
    rows = rows[keep]
    return {c: rows[:, k] for k, c in enumerate(columns)}


_TRIAL = re.compile(r"^traj(.+)_mocap\.csv(\.gz)?$")
_BASE = re.compile(r"^(baseline\d+)_mocap\.csv(\.gz)?$")


def trajectory_id(name: str) -> str:
    """The path id shared by the legs of one trajectory: ``"_alt_001-2"`` -> ``"_alt_001"``,
    ``"003-1"`` -> ``"003"``; a baseline is its own id."""
    m = re.match(r"^(_alt_)?(\d+)-\d+", name)
    return (m.group(1) or "") + m.group(2) if m else name


def list_trials(folder, *, baselines: bool = False) -> list[str]:
    """Trial ids in `folder` (those with a mocap log and a metadata file), sorted; with
    `baselines`, the ``baselineK`` logs too. **Raises** `LogError` if none is there."""
    folder = Path(folder)
    if not folder.is_dir():
        raise LogError(f"{folder}: not a folder")
    names = set()
    for p in folder.iterdir():
        m = _TRIAL.match(p.name)
        if m and (folder / f"metadata_{m.group(1)}.yml").exists():
            names.add(m.group(1))
        m = _BASE.match(p.name)
        if baselines and m:
            names.add(m.group(1))
    if not names:
        raise LogError(f"{folder}: no trial in the Hinsdale format (trajID_mocap.csv[.gz] with metadata_ID.yml)")
    return sorted(names)


def _find(folder: Path, stem: str) -> Path:
    for suffix in (".csv.gz", ".csv"):
        p = folder / (stem + suffix)
        if p.exists():
            return p
    raise MissingFileError(f"{folder / stem}.csv[.gz]: file not found")


def _start_time(folder: Path, name: str) -> float:
    if name.startswith("baseline"):
        return 0.0
    p = folder / f"metadata_{name}.yml"
    if not p.exists():
        raise MissingFileError(f"{p}: file not found")
    m = re.search(r"^start_time:\s*([-+0-9.eE]+)\s*$", p.read_text(), re.M)
    if not m:
        raise LogError(f"{p.name}: no 'start_time: <seconds>' line")
    return float(m.group(1))


def euler_zyx(quat):
    """ZYX angles (phi, theta, psi) of unit quaternions (..., 4), scalar last."""
    x, y, z, w = np.moveaxis(np.asarray(quat), -1, 0)
    phi = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    psi = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([phi, theta, psi], -1)


def _hemisphere(qs):
    """Flip signs so that consecutive quaternions have a non-negative dot product."""
    qs = np.array(qs, float)
    for i in range(1, len(qs)):
        if qs[i] @ qs[i - 1] < 0:
            qs[i] = -qs[i]
    return qs


def _flu_to_ned(quat):
    x, y, z, w = np.moveaxis(np.asarray(quat), -1, 0)
    return np.stack([x, -y, -z, w], -1)


def _joint_splines(js: dict, smoothing: float):
    from scipy.interpolate import make_smoothing_spline

    t = js["time_secs"]
    splines = []
    for a in JOINT_AXES:
        v = js[f"{a}_pos"]
        changed = np.concatenate([[True], np.diff(v) != 0])  # the axis' own updates
        tk, vk = t[changed], v[changed]
        if len(tk) < 5:  # a still axis: its few distinct values, held
            c = float(np.mean(vk))
            splines.append(lambda s, nu=0, c=c: np.full_like(np.asarray(s, float), c if nu == 0 else 0.0))
            continue
        spl = make_smoothing_spline(tk, vk, lam=smoothing)
        splines.append(lambda s, nu=0, spl=spl: spl(s, nu))
    return splines


def load_trial(
    folder,
    name: str,
    *,
    dt: float = 0.04,
    joint_map: JointMap | None = None,
    duration: float | None = None,
    start: float | None = None,
    max_gap: float = 0.1,
    floor_z: float = 0.2,
    surface_z: float = 1.22,
    corrupt_deg: float = 3.0,
    fit_window: float = 0.5,
    min_usable: float = 2.0,
    smoothing: float = 1e-4,
) -> Trial:
    """One trial of `folder` on a grid of step `dt` (s) from its ``start_time`` (or `start`, s in
    the log's time base) to the end of the shorter of its joint and mocap logs (or `duration`).

    `smoothing` is the joint splines' penalty weight (SciPy's ``make_smoothing_spline`` lam, for
    time in s: its transfer function halves at about ``(1 / lam)^(1/4) / (2 pi)`` Hz, 1.6 Hz for
    1e-4, below the arm's quintic trajectories' content and above the encoders' 22 Hz noise).
    `joint_map`: hardware axes to model joint angles (default identity). The module docstring
    gives the masks. **Raises** `LogError` subclasses (`TrialTooShortError` when fewer than
    `min_usable` seconds of the grid are unmasked, or the grid has under 3 points).
    """
    folder = Path(folder)
    jm = joint_map or JointMap()
    stem = name if name.startswith("baseline") else f"traj{name}"
    p_js, p_mc, p_imu = (_find(folder, f"{stem}_{k}") for k in ("joint_states", "mocap", "imu"))
    t_start = _start_time(folder, name) if start is None else float(start)
    js = read_log(p_js, JOINT_COLUMNS)
    mc = read_log(p_mc, MOCAP_COLUMNS)
    imu = read_log(p_imu, IMU_COLUMNS)
    tm = mc["time_secs"]
    t_end = min(js["time_secs"][-1], tm[-1])
    if duration is not None:
        t_end = min(t_end, t_start + duration)
    K = int(math.floor((t_end - t_start) / dt + 1e-9)) + 1
    if K < 3 or len(tm) < 3:
        raise TrialTooShortError(f"trial {name}: {max(t_end - t_start, 0.0):.2f} s after its start {t_start:.2f} s: too short to use")
    tg = t_start + dt * np.arange(K)
    th = t_start + 0.5 * dt * np.arange(2 * K - 1)

    # joints
    spl = _joint_splines(js, smoothing)
    axes = [np.stack([s(th, nu) for s in spl], -1) for nu in (0, 1, 2)]
    q = jm.apply(axes[0])
    sign = np.asarray(jm.sign)
    q_dot, q_ddot = sign * axes[1], sign * axes[2]

    # mocap: NED, one hemisphere, resampled
    pos = np.stack([mc["x_pose"], -mc["y_pose"], -mc["z_pose"]], -1)
    quat = _flu_to_ned(np.stack([mc[k] for k in ("x_ori", "y_ori", "z_ori", "w_ori")], -1))
    quat = _hemisphere(quat / np.linalg.norm(quat, axis=-1, keepdims=True))
    pg = np.stack([np.interp(tg, tm, pos[:, i]) for i in range(3)], -1)
    qg = np.stack([np.interp(tg, tm, quat[:, i]) for i in range(4)], -1)
    qg /= np.linalg.norm(qg, axis=-1, keepdims=True)
    ang = euler_zyx(qg)
    ang[:, 2] = np.unwrap(ang[:, 2])
    eta = np.concatenate([pg, ang], -1)

    # masks
    j = np.clip(np.searchsorted(tm, tg), 1, len(tm) - 1)
    gap = (tm[j] - tm[j - 1]) > max_gap
    inside = (tg >= tm[0]) & (tg <= tm[-1])
    height = -pg[:, 2]
    contact = (height < floor_z) | (height > surface_z)
    # corrupt orientation: mocap roll/pitch against the IMU's (both FLU ZYX angles), offset removed
    ti = imu["time_secs"]
    e_imu = euler_zyx(np.stack([imu[k] for k in ("x_ori", "y_ori", "z_ori", "w_ori")], -1))
    e_mc = euler_zyx(np.stack([mc[k] for k in ("x_ori", "y_ori", "z_ori", "w_ori")], -1))
    d = np.stack([np.interp(tm, ti, e_imu[:, i]) - e_mc[:, i] for i in (0, 1)], -1)
    d = (d + np.pi) % (2 * np.pi) - np.pi
    bad = np.any(np.abs(d - np.median(d, axis=0)) > np.radians(corrupt_deg), axis=1)
    bad_g = np.interp(tg, tm, bad.astype(float)) > 0  # a grid point next to a corrupt sample
    mask = inside & ~gap & ~contact & ~bad_g
    if mask.sum() * dt < min_usable:
        raise TrialTooShortError(
            f"trial {name}: {mask.sum() * dt:.2f} s of usable mocap on the grid (gaps, contact, corrupt orientation masked), "
            f"below {min_usable} s"
        )

    # initial velocity: quadratic least squares over the first fit_window seconds
    n_fit = max(3, int(round(fit_window / dt)) + 1)
    tt = tg[:n_fit] - tg[0]
    A = np.stack([np.ones_like(tt), tt, tt**2], -1)
    eta_dot0 = np.linalg.lstsq(A, eta[:n_fit], rcond=None)[0][1]

    # the quiet time before the start: the arm still
    qsel = (tm < t_start - 0.2) & (-pos[:, 2] > floor_z) & (-pos[:, 2] < surface_z) & ~bad
    quiet = np.concatenate([pos[qsel], euler_zyx(quat[qsel])], -1) if qsel.any() else np.zeros((0, 6))
    ts = js["time_secs"]
    jsel = ts < t_start - 0.2
    q_quiet = jm.apply(np.stack([js[f"{a}_pos"] for a in JOINT_AXES], -1)[jsel].mean(0)) if jsel.any() else q[0]

    return Trial(name, t_start, tg - t_start, eta, qg, mask, th - t_start, q, q_dot, q_ddot, eta_dot0, quiet, q_quiet)


def load_trials(folder, names=None, **kw) -> list[Trial]:
    """`load_trial` for each of `names` (default every trial in `folder`)."""
    names = list_trials(folder) if names is None else names
    return [load_trial(folder, n, **kw) for n in names]
