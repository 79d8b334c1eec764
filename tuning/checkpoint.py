"""Atomic training checkpoints: parameters, optimiser state, step, RNG and history.

A checkpoint is one ``.npz`` file written to a temporary name and renamed into place
(``os.replace``), so an interrupted write never leaves a half file. It stores

- ``key``: a hash of the training configuration; a checkpoint of another configuration is
  never loaded;
- ``step``: the number of optimiser steps taken;
- ``theta/NAME``, ``best/NAME``: the current and the best parameters (dicts of arrays);
- ``opt/I``: the leaves of the optimiser state (its tree structure comes from
  ``optimizer.init`` of the same configuration);
- ``rng``: the raw key data of the PRNG key of the run;
- ``ref/FIELD``: the loss normalisers; ``meta``: a JSON string (history, best loss, ...).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["save_checkpoint", "load_checkpoint", "config_key"]


def config_key(d: dict) -> str:
    """A short stable hash of a JSON-serialisable configuration."""
    import hashlib

    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def save_checkpoint(path, *, key: str, step: int, theta: dict, best: dict, opt_state, rng, ref, meta: dict) -> None:
    """Write a checkpoint atomically (see the module docstring)."""
    path = Path(path)
    arrays = {"key": np.asarray(key), "step": np.asarray(int(step)), "meta": np.asarray(json.dumps(meta, allow_nan=True))}
    arrays.update({f"theta/{k}": np.asarray(v) for k, v in theta.items()})
    arrays.update({f"best/{k}": np.asarray(v) for k, v in best.items()})
    for i, leaf in enumerate(jax.tree_util.tree_leaves(opt_state)):
        arrays[f"opt/{i}"] = np.asarray(leaf)
    arrays["rng"] = np.asarray(jax.random.key_data(rng)) if jnp.issubdtype(jnp.asarray(rng).dtype, jax.dtypes.prng_key) else np.asarray(rng)
    for name, v in ref._asdict().items():
        arrays[f"ref/{name}"] = np.asarray(v)
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path, *, key: str, opt_state_template, ref_type):
    """Load a checkpoint written by `save_checkpoint` for configuration `key`.

    **Arguments:**
    - `path`: the ``.npz`` file.
    - `key`: the expected configuration hash.
    - `opt_state_template`: an optimiser state of the same structure (``optimizer.init``).
    - `ref_type`: the NamedTuple class of the normalisers (``Terms``).

    **Returns:** None if the file is missing or belongs to another configuration, else a
    dict with ``step``, ``theta``, ``best``, ``opt_state``, ``rng`` (raw key data),
    ``ref`` and ``meta``.
    """
    path = Path(path)
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as z:
        if str(z["key"]) != key:
            return None
        files = z.files
        theta = {k[len("theta/"):]: z[k] for k in files if k.startswith("theta/")}
        best = {k[len("best/"):]: z[k] for k in files if k.startswith("best/")}
        leaves_t, treedef = jax.tree_util.tree_flatten(opt_state_template)
        leaves = [z[f"opt/{i}"] for i in range(len(leaves_t))]
        if f"opt/{len(leaves_t)}" in files:
            raise ValueError(f"{path}: optimiser state has more leaves than this configuration's")
        for a, b in zip(leaves, leaves_t):
            if np.shape(a) != np.shape(b):
                raise ValueError(f"{path}: optimiser state shapes differ from this configuration's")
        opt_state = jax.tree_util.tree_unflatten(
            treedef, [jnp.asarray(a, dtype=jnp.asarray(b).dtype) for a, b in zip(leaves, leaves_t)]
        )
        ref = ref_type(**{name: jnp.asarray(z[f"ref/{name}"]) for name in ref_type._fields})
        return dict(
            step=int(z["step"]),
            theta=theta,
            best=best,
            opt_state=opt_state,
            rng=np.asarray(z["rng"]),
            ref=ref,
            meta=json.loads(str(z["meta"])),
        )
