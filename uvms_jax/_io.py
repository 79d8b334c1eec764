"""Atomic file writes (an interrupted job never leaves a half-written result) and JSON
conversion of NumPy values; shared by uvms-sim, uvms-sweep and uvms-tune."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["atomic_savez", "atomic_write", "json_default"]


def atomic_savez(path, **arrays) -> None:
    """``np.savez`` to a temporary file in the same folder, then rename over `path`."""
    path = Path(path)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def atomic_write(path, text: str) -> None:
    """Write `text` to a temporary file in the same folder, then rename over `path`."""
    path = Path(path)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def json_default(o):
    """``json.dumps(default=...)`` for NumPy scalars and arrays."""
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))
