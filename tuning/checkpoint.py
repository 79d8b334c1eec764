"""Training checkpoints: parameters, optimiser state, step, RNG and history, in one labelled,
atomically written archive.

A checkpoint is a labelled ``.npz`` archive (`uvms_jax.files.save_npz`: written to a
temporary name and renamed into place, so an interrupted write never leaves a half file;
every array carries its axis names and unit). It stores

- ``theta/NAME``, ``best/NAME``: the current and the best unconstrained parameters;
- ``opt/I``: the leaves of the optimiser state (its tree structure comes from
  ``optimizer.init`` of the same configuration);
- ``rng``: the raw key data of the PRNG key of the run;
- ``ref/FIELD``: the loss normalisers (`tuning.loss.Terms` of the initial gains);

and, in the archive's metadata, ``key`` (a hash of the training configuration), ``options``
(the training options themselves, so a mismatch can be named), ``step``, the history and the
best loss. A checkpoint of other options is refused (`CheckpointError`), never silently
discarded; so is a damaged file.
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from uvms_jax.files import load_npz, save_npz

from .errors import CheckpointError

__all__ = ["check_checkpoint", "config_key", "load_checkpoint", "read_checkpoint_meta", "save_checkpoint"]

#: What to do with a checkpoint that cannot be resumed.
_REMEDY = "delete it or rerun with --fresh to start over"

_THETA_UNIT = "unconstrained: log of a positive gain, logit of an exponent, softplus^-1(gain - 1) of beta1, gamma1"
_REF_UNITS = {"pos": "m", "ori": "rad", "effort": "N, N m (per coordinate)", "chatter": "N/s, N m/s (per coordinate)", "diverged": "bool"}


def config_key(d: dict) -> str:
    """A short stable hash of a JSON-serialisable configuration."""
    import hashlib

    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _finite_json(x):
    # Strict JSON (the archive's header) has no NaN or inf: store them as null.
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_json(v) for v in x]
    return x


def _dims(a) -> list:
    return ["coordinate"] if np.ndim(a) == 1 else [f"axis{i}" for i in range(np.ndim(a))]


def save_checkpoint(
    path, *, key: str, step: int, theta: dict, best: dict, opt_state, rng, ref, meta: dict, options: dict | None = None
) -> None:
    """Write a checkpoint atomically (see the module docstring).

    **Arguments:** `key`: the configuration hash; `step`: optimiser steps taken; `theta`,
    `best`: parameter dicts; `opt_state`: the optimiser state; `rng`: the run's PRNG key;
    `ref`: the normalisers (`Terms`); `meta`: JSON-serialisable ``history``, ``best_loss``,
    ``best_step``; `options`: the training options (named in the error of a mismatch).
    """
    arrays, labels = {}, {}

    def put(name, a, units, dims=None):
        arrays[name] = np.asarray(a)
        labels[name] = {"dims": dims if dims is not None else _dims(a), "units": units}

    for k, v in theta.items():
        put(f"theta/{k}", v, _THETA_UNIT)
    for k, v in best.items():
        put(f"best/{k}", v, _THETA_UNIT)
    for i, leaf in enumerate(jax.tree_util.tree_leaves(opt_state)):
        put(f"opt/{i}", leaf, "optimiser state (Adam moments and counts, in the units of theta)")
    raw = jax.random.key_data(rng) if jnp.issubdtype(jnp.asarray(rng).dtype, jax.dtypes.prng_key) else rng
    put("rng", raw, "raw PRNG key data", ["word"])
    for name, v in ref._asdict().items():
        put(f"ref/{name}", v, _REF_UNITS.get(name, "-"), ["scenario"] + (["coordinate"] if np.ndim(v) == 2 else []))
    header = {"key": key, "step": int(step), "options": options, "meta": _finite_json(meta)}
    save_npz(path, arrays, labels, meta={"checkpoint": header})


def read_checkpoint_meta(path) -> dict | None:
    """The metadata of a checkpoint (``key``, ``step``, ``options``, ``meta``), or None if
    there is none at `path`.

    **Raises:** `CheckpointError` if the file is damaged (truncated, not an archive, not a
    checkpoint).
    """
    path = Path(path)
    if not path.exists():
        return None
    _arrays, meta = _read(path)
    return meta


def _read(path: Path):
    try:
        arrays, meta = load_npz(path)
        header = meta["checkpoint"]
        for k in ("key", "step", "options", "meta"):
            header[k]
        arrays = {k: np.asarray(v.data) for k, v in arrays.items()}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, TypeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path}: damaged checkpoint, cannot be read ({type(e).__name__}: {e}); {_REMEDY}") from None
    return arrays, header


def _differences(old: dict | None, new: dict) -> str:
    from .errors import option_flag

    if old is None:
        return "options not recorded"
    keys = sorted(set(old) | set(new))
    diff = [f"{option_flag(k)} {old.get(k)!r} there, {new.get(k)!r} now" for k in keys if old.get(k) != new.get(k)]
    if not diff:
        return "same options, but another package or JAX version, precision, checkpoint format or distributions file content"
    return "; ".join(diff)


def check_checkpoint(path, *, key: str, options: dict) -> dict | None:
    """Check, without loading it into JAX, that the checkpoint at `path` can resume a run
    with configuration hash `key` and training `options`.

    **Returns:** its metadata, or None if there is no checkpoint.

    **Raises:** `CheckpointError` naming what differs, or saying the file is damaged.
    """
    meta = read_checkpoint_meta(path)
    if meta is None:
        return None
    if meta["key"] != key:
        raise CheckpointError(
            f"{path}: made with other options ({_differences(meta['options'], options)}); {_REMEDY}, or rerun with its options to resume"
        )
    return meta


def load_checkpoint(path, *, key: str, opt_state_template, ref_type, options: dict | None = None, theta_template: dict | None = None):
    """Load a checkpoint written by `save_checkpoint` for configuration `key`.

    **Arguments:**
    - `path`: the ``.npz`` file.
    - `key`: the expected configuration hash.
    - `opt_state_template`: an optimiser state of the same structure (``optimizer.init``).
    - `ref_type`: the NamedTuple class of the normalisers (``Terms``).
    - `options`: the training options (to name what differs in the error of a mismatch).
    - `theta_template`: the run's parameter dict (``Parameterisation.init``): the stored
      ``theta`` and ``best`` must hold its names with its shapes.

    **Returns:** None if there is no file at `path`, else a dict with ``step``, ``theta``,
    ``best``, ``opt_state``, ``rng`` (raw key data), ``ref`` and ``meta`` (``history``,
    ``best_loss``, ``best_step``).

    **Raises:** `CheckpointError` for a damaged file or one of another configuration.
    """
    path = Path(path)
    if check_checkpoint(path, key=key, options=options or {}) is None:
        return None
    z, header = _read(path)
    files = set(z)
    theta = {k[len("theta/") :]: z[k] for k in files if k.startswith("theta/")}
    best = {k[len("best/") :]: z[k] for k in files if k.startswith("best/")}
    if theta_template is not None:
        for part, got in (("theta", theta), ("best", best)):
            if set(got) != set(theta_template):
                raise CheckpointError(f"{path}: its {part} holds {sorted(got)}, this run tunes {sorted(theta_template)}; {_REMEDY}")
            for k, v in theta_template.items():
                if np.shape(got[k]) != np.shape(v):
                    raise CheckpointError(f"{path}: its {part}/{k} has shape {np.shape(got[k])}, this run's {np.shape(v)}; {_REMEDY}")
    leaves_t, treedef = jax.tree_util.tree_flatten(opt_state_template)
    bad = f"opt/{len(leaves_t)}" in files or any(f"opt/{i}" not in files for i in range(len(leaves_t)))
    if bad or any(np.shape(z[f"opt/{i}"]) != np.shape(b) for i, b in enumerate(leaves_t)):
        raise CheckpointError(f"{path}: its optimiser state does not fit this configuration; {_REMEDY}")
    try:
        ref = ref_type(**{name: jnp.asarray(z[f"ref/{name}"]) for name in ref_type._fields})
    except KeyError as e:
        raise CheckpointError(f"{path}: damaged checkpoint, {e} missing; {_REMEDY}") from None
    opt_state = jax.tree_util.tree_unflatten(
        treedef, [jnp.asarray(z[f"opt/{i}"], dtype=jnp.asarray(b).dtype) for i, b in enumerate(leaves_t)]
    )
    meta = dict(header["meta"])
    meta["best_loss"] = math.inf if meta.get("best_loss") is None else meta["best_loss"]
    meta["history"] = [{k: (math.nan if v is None else v) for k, v in h.items()} for h in meta.get("history", [])]
    return {
        "step": int(header["step"]),
        "theta": theta,
        "best": best,
        "opt_state": opt_state,
        "rng": np.asarray(z["rng"]),
        "ref": ref,
        "meta": meta,
    }
