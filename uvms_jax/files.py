"""Result files shared by uvms-sim, uvms-sweep and uvms-tune.

- Atomic writes: a result is written to a temporary file in the same folder and renamed
  over its path, so an interrupted job never leaves a half-written file; a write that fails
  removes its temporary file and raises `ResultWriteError` naming the result.
- Labelled archives: `save_npz` stores, beside the arrays, one JSON header (``_labels``)
  with each array's axis names, coordinate names and unit; `load_npz` returns them as
  `Labelled` arrays.
- `check_output_dir`: an output folder that can be created and written, checked before
  anything is compiled.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "ResultWriteError",
    "Labelled",
    "atomic_write",
    "atomic_savez",
    "save_npz",
    "load_npz",
    "json_default",
    "check_output_dir",
    "LABELS_KEY",
]

#: Name of the JSON header entry inside a labelled NPZ archive.
LABELS_KEY = "_labels"


class ResultWriteError(OSError):
    """A result file could not be written (the message names the file and the reason)."""


class Labelled(NamedTuple):
    """An array with its labels.

    - `data`: the NumPy array.
    - `dims`: one name per axis (e.g. ``("t", "coordinate")``).
    - `coords`: per axis, the names of its entries (or None: an index axis such as time).
    - `units`: the unit of the values (per coordinate when a list).
    """

    data: np.ndarray
    dims: tuple
    coords: tuple
    units: Any


def _tmp_path(path: Path, suffix: str = "") -> Path:
    from .reliability import tmp_path

    return tmp_path(path, suffix)


def _replace(tmp: Path, path: Path, write) -> None:
    try:
        write(tmp)
        os.replace(tmp, path)
    except OSError as e:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise ResultWriteError(f"{path}: not written ({e.strerror or e})") from e


def atomic_savez(path, **arrays) -> None:
    """``np.savez`` to a temporary file in the same folder (``NAME.tmp-HOST-PID.npz``), then
    rename over `path`."""
    path = Path(path)
    _replace(_tmp_path(path, ".npz"), path, lambda tmp: np.savez(tmp, **arrays))


def atomic_write(path, text: str) -> None:
    """Write `text` to a temporary file in the same folder (``NAME.tmp-HOST-PID``), then
    rename over `path`."""
    path = Path(path)
    _replace(_tmp_path(path), path, lambda tmp: tmp.write_text(text))


def save_npz(path, arrays: dict, labels: dict, meta: dict | None = None) -> None:
    """Write a labelled NPZ archive atomically.

    **Arguments:**
    - `arrays`: name -> array.
    - `labels`: name -> ``{"dims": [...], "coords": [list or None per axis], "units": ...}``
      (every array must have one; ``coords`` may be omitted).
    - `meta`: any JSON-serialisable information stored with them (configuration, window).
    """
    missing = sorted(set(arrays) - set(labels))
    if missing:
        raise ValueError(f"save_npz: no labels for {missing}")
    header = {"arrays": {k: labels[k] for k in arrays}, "meta": meta or {}}
    blob = np.asarray(json.dumps(header, default=json_default, allow_nan=False))
    atomic_savez(path, **{LABELS_KEY: blob}, **{k: np.asarray(v) for k, v in arrays.items()})


def load_npz(path, *, remedy: str = "rerun the command with --force to recompute it") -> tuple[dict, dict]:
    """Read a labelled NPZ archive written by `save_npz`.

    The archive is checked before its data is read (`uvms_jax.reliability.read_npz`: a regular file,
    its expanded size bounded, every member an array) and after (the label header a JSON
    object naming arrays that are there).

    **Returns:** ``(arrays, meta)``: name -> `Labelled`, and the stored metadata.

    **Raises:** ``ValueError`` (`uvms_jax.reliability.DamagedFile` for a damaged archive: one line
    naming the file and `remedy`), also for an archive without labels.
    """
    from .reliability import DamagedFile, read_npz

    path = Path(path)
    z = read_npz(path, remedy=remedy)
    if LABELS_KEY not in z:
        raise ValueError(f"{path}: no labels in this archive (not written by uvms_jax)")

    def bad(why):
        return DamagedFile(f"{path}: damaged ({why}); {remedy}")

    try:
        header = json.loads(str(z[LABELS_KEY]))
    except ValueError:
        raise bad("its label header is not JSON") from None
    if not isinstance(header, dict) or not isinstance(header.get("arrays"), dict) or not isinstance(header.get("meta", {}), dict):
        raise bad("its label header is not a table of arrays")
    out = {}
    for k, lab in header["arrays"].items():
        if k not in z:
            raise bad(f"no {k!r} in it")
        if not isinstance(lab, dict):
            raise bad(f"the labels of {k!r} are not a table")
        data = z[k]
        dims = tuple(lab.get("dims") or ())
        coords = tuple(lab.get("coords") or [None] * data.ndim)
        out[k] = Labelled(data, dims, coords, lab.get("units"))
    return out, header.get("meta", {})


def json_default(o):
    """``json.dumps(default=...)`` for NumPy scalars and arrays."""
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))


def check_output_dir(path, option: str = "--out") -> Path:
    """Create `path` if needed and prove it writable by creating and removing a small file.

    **Raises:** ``ValueError`` (one line, naming `option`) when `path` is a file, cannot be
    created, or cannot be written.
    """
    path = Path(path)
    try:
        if path.exists() and not path.is_dir():
            raise ValueError(f"{option} {path}: is a file, not a folder")
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(
            f"{option} {str(path)[:240]}{'...' if len(str(path)) > 240 else ''}: cannot be created ({e.strerror or e})"
        ) from None
    probe = _tmp_path(path / ".write_check")
    try:
        probe.write_bytes(b"0" * 4096)
    except OSError as e:
        raise ValueError(f"{option} {path}: cannot be written ({e.strerror or e})") from None
    finally:
        try:
            probe.unlink()
        except OSError:
            pass
    return path
