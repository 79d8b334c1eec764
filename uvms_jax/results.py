"""Reading the results of ``uvms-sim``, ``uvms-sweep`` and ``uvms-tune`` with their labels.

`load_results(folder)` reads every labelled NPZ archive (`uvms_jax.files.save_npz`), every
CSV whose header names carry units (``name [unit]``) and every JSON document of a result
folder, and returns them with names, units and the run's configuration:

    res = uvms_jax.load_results("uvms_out")
    z = res.arrays["timeseries_case4"]["zeta"]     # a Labelled: data, dims, coords, units
    z.coords[1], z.units                            # ("x", ..., "q6"), ["m", ..., "rad"]
    res.config["simulation"]["duration"]
    import pandas as pd; pd.DataFrame(res.tables["per_scenario"].columns)
"""

from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .files import LABELS_KEY, Labelled, atomic_write, load_npz
from .reliability import MAX_ARCHIVE_BYTES, MAX_INPUT_BYTES, DamagedFile, check_input_file, read_npz

__all__ = ["Labelled", "Results", "Table", "column_name", "load_results", "split_column", "to_xarray", "write_record_csv"]

_UNIT_RE = re.compile(r"^(?P<name>.*?)\s*\[(?P<unit>[^\[\]]*)\]\s*$")


def column_name(name: str, unit) -> str:
    """``"name [unit]"`` (just `name` when `unit` is None): the column naming of every CSV
    and data frame of this package."""
    return name if unit is None else f"{name} [{unit}]"


def split_column(header: str) -> tuple:
    """Split ``"name [unit]"`` into ``(name, unit)``; ``(header, None)`` without a unit."""
    m = _UNIT_RE.match(header.strip())
    return (m["name"], m["unit"]) if m else (header.strip(), None)


class Table(NamedTuple):
    """A CSV table: `columns` maps the full header (``"E_x [m]"``) to a 1-D array (floats
    where every entry parses, strings otherwise); `names` and `units` map it to its parts."""

    columns: dict
    names: dict
    units: dict


class Results(NamedTuple):
    """What `load_results` found in a folder.

    - `arrays`: file stem -> {array name -> `uvms_jax.files.Labelled`}.
    - `meta`: file stem -> the metadata stored in that archive.
    - `tables`: CSV stem -> `Table`.
    - `documents`: JSON stem -> the parsed document (``tables.json``, ``sweep_config.json``, ...).
    - `config`: the run's configuration (the ``config`` entry of a document or archive), or {}.
    - `unlabelled`: NPZ files without labels (not read).
    """

    arrays: dict
    meta: dict
    tables: dict
    documents: dict
    config: dict
    unlabelled: list


def _read_csv(path: Path) -> Table:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return Table({}, {}, {})
    header, body = rows[0], rows[1:]
    columns, names, units = {}, {}, {}
    for j, h in enumerate(header):
        vals = [r[j] if j < len(r) else "" for r in body]
        try:
            arr: Any = np.asarray([float(v) if v != "" else np.nan for v in vals])
        except ValueError:
            arr = np.asarray(vals)
        columns[h] = arr
        names[h], units[h] = split_column(h)
    return Table(columns, names, units)


#: The record's internal states that `write_record_csv` leaves to the NPZ archive by
#: default: the controller's own states and its diagnostics (hundreds of columns: chi_hat
#: alone is 2 N x N).
CSV_SKIP = ("controller", "aux")


def write_record_csv(path, record, params, skip=CSV_SKIP) -> Path:
    """One unbatched record as a labelled CSV: a header of ``name.coordinate [unit]``
    columns (`uvms_jax.record_columns`, e.g. ``t [s]``, ``zeta.x [m]``, ``tau.q1 [N m]``),
    one row per sample, every value with 17 significant digits (float64 read back exactly).
    The fields whose top-level name is in `skip` stay out (default `CSV_SKIP`). Written
    atomically; `load_results` reads it back as a `Table`.

    **Returns:** `path`."""
    from .simulation.labels import record_columns

    cols = {k: v for k, v in record_columns(record, params).items() if k.split(" ")[0].split(".")[0] not in skip}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for row in zip(*(np.asarray(v) for v in cols.values())):
        w.writerow([f"{float(x):.17g}" for x in row])
    path = Path(path)
    atomic_write(path, buf.getvalue())
    return path


def load_results(folder) -> Results:
    """Load a result folder of any of the three commands.

    **Arguments:** `folder`: the command's ``--out`` folder.

    **Returns:** `Results` (labelled arrays, CSV tables with units, JSON documents, the
    configuration).

    **Raises:** ``ValueError`` when `folder` is not a folder or holds no result, and
    ``uvms_jax.reliability.DamagedFile`` (a ``ValueError``) naming a damaged file: not an archive,
    a flipped byte, an archive whose arrays would expand over the size limit, a FIFO or
    device under a result's name.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"load_results: {folder} is not a folder")
    arrays, meta, tables, docs, unlabelled = {}, {}, {}, {}, []
    config: dict = {}
    remedy = "rerun the command with --force to write it again"
    for path in sorted(folder.glob("*.npz")):
        if ".tmp" in path.name:
            continue
        # a regular file, its arrays' expanded size bounded, its labels there, before anything is read
        if LABELS_KEY not in read_npz(path, remedy=remedy, names_only=True):
            unlabelled.append(path.name)
            continue
        arrays[path.stem], meta[path.stem] = load_npz(path, remedy=remedy)
        if not config and isinstance(meta[path.stem].get("config"), dict):
            config = meta[path.stem]["config"]
    for path in sorted(folder.glob("*.csv")):
        if ".tmp" in path.name:
            continue
        try:
            check_input_file(path, "load_results", max_bytes=MAX_ARCHIVE_BYTES)
            tables[path.stem] = _read_csv(path)
        except (OSError, ValueError, csv.Error) as e:
            raise DamagedFile(f"load_results: {path} is damaged ({e}); {remedy}") from None
    for path in sorted(folder.glob("*.json")):
        if ".tmp" in path.name:
            continue
        try:
            check_input_file(path, "load_results", max_bytes=MAX_INPUT_BYTES * 16)
            docs[path.stem] = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise DamagedFile(f"load_results: {path} is damaged ({e}); {remedy}") from None
        d = docs[path.stem]
        if isinstance(d, dict) and isinstance(d.get("config"), dict):
            config = d["config"]
    if not (arrays or tables or docs):
        raise ValueError(f"load_results: {folder} holds no labelled result (NPZ, CSV or JSON)")
    return Results(arrays, meta, tables, docs, config, unlabelled)


def to_xarray(results, stem: str | None = None):
    """A result folder's labelled archives as ``xarray.Dataset`` objects (xarray is an
    optional dependency: ``pip install -e ".[xarray]"``).

    Each array becomes a variable with its axis names as dimensions, its entry names
    (``x`` .. ``q6``) as coordinates and its unit as the ``units`` attribute (a list where
    the unit differs per coordinate); a one-axis array named after its own axis (``t``)
    becomes that axis' coordinate. An axis name used with another length or other entry
    names in the same archive is renamed ``ARRAY.AXIS``. The archive's metadata (window,
    configuration) is the dataset's ``meta`` attribute.

    **Arguments:**
    - `results`: a `Results` (`load_results`) or a folder.
    - `stem`: one archive's file stem (e.g. ``"timeseries_case4"``); default: all.

    **Returns:** a ``Dataset`` for `stem`, else ``{stem: Dataset}``.

    **Raises:** ``ImportError`` naming the extra when xarray is missing; ``KeyError``
    naming the archives when `stem` is not one of them.
    """
    try:
        import xarray as xr
    except ImportError as e:
        raise ImportError('to_xarray needs xarray: pip install xarray (or the extra: pip install -e ".[xarray]")') from e
    if not isinstance(results, Results):
        results = load_results(results)
    if stem is not None and stem not in results.arrays:
        raise KeyError(f"to_xarray: no archive {stem!r}; the folder holds {sorted(results.arrays)}")
    out = {}
    for s in [stem] if stem is not None else list(results.arrays):
        axes: dict = {}  # dimension -> (length, entry names)
        variables, coords = {}, {}
        for name, a in results.arrays[s].items():
            dims = []
            for k, dim in enumerate(a.dims):
                key = (a.data.shape[k], None if a.coords[k] is None else tuple(a.coords[k]))
                if axes.setdefault(dim, key) != key:
                    dim = f"{name}.{dim}"
                    axes.setdefault(dim, key)
                if key[1] is not None:
                    coords[dim] = list(key[1])
                dims.append(dim)
            attrs = {} if a.units is None else {"units": a.units if isinstance(a.units, str) else list(a.units)}
            var = xr.Variable(dims, a.data, attrs)
            if a.data.ndim == 1 and dims == [name]:
                coords[name] = var
            else:
                variables[name] = var
        out[s] = xr.Dataset(variables, coords=coords, attrs={"source": s, "meta": results.meta.get(s, {})})
    return out[stem] if stem is not None else out
