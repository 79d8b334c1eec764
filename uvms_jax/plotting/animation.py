"""A moving picture of a rollout: the vehicle, the arm, the end effector's path and the
reference, from any record, written headless as a GIF (Pillow) or an MP4 (ffmpeg).

The pose of every body at a recorded sample is the forward kinematics of the record's
``zeta`` (Eqs. 1-8 and A1-A3: the vehicle at eta with R = Rz(psi) Ry(theta) Rx(phi), the arm
through the modified DH frames to p_E), in the earth-fixed NED frame with z drawn down. The
vehicle is drawn as the box around the hull ellipsoid of `uvms_jax.export` (its displaced
volume m / rho), the arm as the polyline vehicle origin, arm base, frame origins 1..n, p_E.

Frames are drawn with the object-oriented API on an Agg canvas (no pyplot, no display) and
passed to matplotlib's writer one by one (``writer.saving`` and ``grab_frame``).
"""

from __future__ import annotations

import math
import os
import pathlib
from typing import Any

import numpy as np
from matplotlib import animation as mpl_animation
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the "3d" projection)

from .figures import _as_dict

__all__ = ["ANIMATION_SUFFIXES", "animate", "animation_frames"]

#: File suffixes `animate` writes, and matplotlib's writer for each.
ANIMATION_SUFFIXES = {".gif": "pillow", ".mp4": "ffmpeg"}

# The 12 edges of a box, as pairs of corner indices (corners: the sign patterns of x, y, z).
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
_EDGES = [(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(_CORNERS[i] != _CORNERS[j]) == 1]


def _hull_half_sizes(params) -> np.ndarray:
    from ..export import HULL_ASPECT

    veh, fl = params.vehicle, params.fluid_params
    vol = float(np.asarray(veh.mass)) / float(np.asarray(fl.density))
    scale = (vol / (4.0 / 3.0 * math.pi * float(np.prod(HULL_ASPECT)))) ** (1.0 / 3.0)
    return np.asarray(HULL_ASPECT) * scale


def animation_frames(record: Any, params) -> dict[str, np.ndarray]:
    """What `animate` draws at every recorded sample, in the earth frame (m).

    **Arguments:** `record`: a `uvms_jax.simulation.Record` or a dict with ``t`` (T,) and
    ``zeta`` (T, N), optionally ``x_d`` (T, 6) (the reference) and ``x_E``; `params`: the
    `UVMSParams` of the run (its kinematics).

    **Returns:** ``{"t": (T,), "arm": (T, n + 3, 3), "box": (T, 8, 3), "p_E": (T, 3),
    "x_d": (T, 3) or absent}``: the arm's polyline, the vehicle box's corners, the end
    effector and the reference position.
    """
    import jax

    from ..kinematics import forward_kinematics

    rec = _as_dict(record)
    for key in ("t", "zeta"):
        if key not in rec:
            raise ValueError(f"record: no {key!r} series; an animation needs t (T,) and zeta (T, N)")
    t, zeta = np.asarray(rec["t"], float), np.asarray(rec["zeta"], float)
    if zeta.ndim != 2 or zeta.shape[1] != params.n_dof or t.shape != zeta.shape[:1]:
        raise ValueError(f"record: zeta has shape {zeta.shape} and t {t.shape}: expected (T, {params.n_dof}) and (T,) for this model")
    if len(t) < 2:
        raise ValueError(f"record: {len(t)} sample(s): an animation needs at least 2")
    kin = jax.jit(jax.vmap(lambda z: forward_kinematics(params, z)))(zeta)
    pos, R = np.asarray(kin.eta)[:, :3], np.asarray(kin.I_R_v)
    base = pos + np.einsum("tij,j->ti", R, np.asarray(params.arm.base_position, float))
    arm = np.concatenate([pos[:, None], base[:, None], np.asarray(kin.I_p_i), np.asarray(kin.p_E)[:, None]], 1)
    box = pos[:, None] + np.einsum("tij,kj->tki", R, _CORNERS * _hull_half_sizes(params))
    out = {"t": t, "arm": arm, "box": box, "p_E": np.asarray(kin.p_E)}
    if "x_d" in rec:
        out["x_d"] = np.asarray(rec["x_d"], float)[:, :3]
    return out


def animate(
    record: Any,
    params,
    path,
    *,
    fps: float = 20.0,
    max_frames: int = 200,
    dpi: int = 90,
    title: str | None = None,
    quiet: bool = True,
) -> pathlib.Path:
    """Write an animation of a rollout (module docstring): the vehicle box, the arm, the end
    effector's path so far (solid) and the whole reference path x_d (dashed) with the
    current reference point, the time in the title.

    **Arguments:**
    - `record`, `params`: as `animation_frames`.
    - `path`: output file, ``.gif`` (Pillow) or ``.mp4`` (needs ffmpeg on the PATH); its
      folder is created; written to a temporary file and renamed.
    - `fps`: frames per second of the file, in (0, 100]; `max_frames`: at most this many
      frames, >= 2, evenly spaced over the record (every sample when it has fewer);
      `dpi`: resolution; `title`: text above the time.
    - `quiet`: no progress bar (rate and ETA) on standard error.

    **Returns:** the path written.
    """
    from .. import progress
    from ..files import ResultWriteError

    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if suffix not in ANIMATION_SUFFIXES:
        raise ValueError(f"animation path {str(path)!r}: suffix must be one of {sorted(ANIMATION_SUFFIXES)}")
    if not (isinstance(fps, (int, float)) and 0 < fps <= 100):
        raise ValueError(f"fps = {fps!r}: allowed range is (0, 100] frames/s")
    if isinstance(max_frames, bool) or not isinstance(max_frames, (int, np.integer)) or max_frames < 2:
        raise ValueError(f"max_frames = {max_frames!r}: must be an integer >= 2")
    writer_name = ANIMATION_SUFFIXES[suffix]
    if not mpl_animation.writers.is_available(writer_name):
        raise ValueError(f"animation path {str(path)!r}: matplotlib's {writer_name!r} writer is not available here; write a .gif")
    fr = animation_frames(record, params)
    T = len(fr["t"])
    idx = np.unique(np.round(np.linspace(0, T - 1, min(T, int(max_frames)))).astype(int))

    fig = Figure(figsize=(6.4, 5.4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    pts = [fr["arm"].reshape(-1, 3), fr["box"].reshape(-1, 3)] + ([fr["x_d"]] if "x_d" in fr else [])
    allp = np.concatenate(pts)
    lo, hi = allp.min(0), allp.max(0)
    mid, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) * 1.05 + 1e-3
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] + half, mid[2] - half)  # NED: down is down
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (north) [m]")
    ax.set_ylabel("y (east) [m]")
    ax.set_zlabel("z (down) [m]")
    if "x_d" in fr:
        xd = fr["x_d"]
        ax.plot(xd[:, 0], xd[:, 1], xd[:, 2], color="k", ls="--", lw=0.9, label="reference $x_d$")
        (ref_pt,) = ax.plot([], [], [], "kx", ms=7)
    else:
        ref_pt = None
    edges = [ax.plot([], [], [], color="tab:blue", lw=1.2)[0] for _ in _EDGES]
    edges[0].set_label("vehicle")
    (arm_line,) = ax.plot([], [], [], "-o", color="tab:orange", lw=2.0, ms=3, label="arm")
    (path_line,) = ax.plot([], [], [], color="tab:red", lw=1.2, label="end effector $p_E$")
    ax.legend(loc="upper left", fontsize=8)
    head = (title + "\n") if title else ""

    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}{path.suffix}")
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = mpl_animation.writers[writer_name](fps=fps)
    bar = progress.bar(total=len(idx), desc=f"animation {path.name}", unit="frame", quiet=quiet)
    try:
        with writer.saving(fig, str(tmp), dpi):
            for k in idx:
                box, arm = fr["box"][k], fr["arm"][k]
                for line, (i, j) in zip(edges, _EDGES):
                    line.set_data_3d(box[[i, j], 0], box[[i, j], 1], box[[i, j], 2])
                arm_line.set_data_3d(arm[:, 0], arm[:, 1], arm[:, 2])
                pe = fr["p_E"][: k + 1]
                path_line.set_data_3d(pe[:, 0], pe[:, 1], pe[:, 2])
                if ref_pt is not None:
                    ref_pt.set_data_3d(fr["x_d"][k : k + 1, 0], fr["x_d"][k : k + 1, 1], fr["x_d"][k : k + 1, 2])
                ax.set_title(f"{head}t = {fr['t'][k]:.2f} s", fontsize=10)
                writer.grab_frame()
                bar.update(1)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise ResultWriteError(f"{path}: not written ({e.strerror or e})") from e
    finally:
        bar.close()
        tmp.unlink(missing_ok=True)
        fig.clear()
    return path
