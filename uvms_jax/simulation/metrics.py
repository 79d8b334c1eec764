"""Performance measures of Section 4 (Eq. 54, Tables 5-7) and two more.

All functions take a `Record` (optionally batched: leading axes are kept) and are pure
``jnp``, so they can run inside ``jit``/``vmap`` (sweeps) or on NumPy arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

__all__ = ["Metrics", "compute_metrics", "rms_window", "settling_time", "chattering_index", "EE_NAMES", "TABLE_WINDOW"]

#: End-effector error components of Table 5.
EE_NAMES = ("x", "y", "z", "phi", "theta", "psi")
#: Evaluation window (t0, t1] of Eq. (54), s.
TABLE_WINDOW = (10.0, 50.0)


class Metrics(NamedTuple):
    """Scalar summaries of one rollout.

    - `E_ee` (6,): Table 5, RMS end-effector errors over (10, 50] s (m, rad) (Eq. 54).
    - `E_tau` (N,): Table 6, RMS of the body-frame input (N, N m).
    - `E_d` (N,): Table 7, RMS of the disturbance estimation error d - d_hat (None for a
      controller whose diagnostics have no ``d_hat``).
    - `settling` (6,): time each end-effector error first enters and then stays within
      +-`band` (s; inf if it never settles).
    - `chattering` (N,): total variation of the body-frame input per second over the
      window, sum |tau_{k+1} - tau_k| / (t1 - t0) (N/s, N m/s).
    """

    E_ee: jnp.ndarray
    E_tau: jnp.ndarray
    E_d: jnp.ndarray
    settling: jnp.ndarray
    chattering: jnp.ndarray


def rms_window(t, x, window=TABLE_WINDOW):
    """sqrt(sum over samples with t in (t0, t1] of x^2 / N1) (Eq. 54); x: (..., T, k)."""
    m = ((t > window[0] + 1e-9) & (t <= window[1] + 1e-9)).astype(x.dtype)
    n1 = jnp.maximum(jnp.sum(m, -1), 1.0)
    return jnp.sqrt(jnp.sum(m[..., None] * x**2, -2) / n1[..., None])


def settling_time(t, e, band=0.01):
    """First time after which |e| stays within `band` for the rest of the record; (..., k)."""
    inside = jnp.abs(e) <= band  # (..., T, k)
    # outside_after[k] = any sample at index >= k is outside
    outside_rev = jnp.cumsum(jnp.flip(~inside, -2), -2) > 0
    outside_after = jnp.flip(outside_rev, -2)
    settled = ~outside_after  # from this index on, all inside
    idx = jnp.argmax(settled, -2)  # first such index
    ever = jnp.any(settled, -2)
    t_b = jnp.broadcast_to(t[..., :, None], e.shape)
    t_first = jnp.take_along_axis(t_b, idx[..., None, :], -2)[..., 0, :]
    return jnp.where(ever, t_first, jnp.inf)


def chattering_index(t, x, window=TABLE_WINDOW):
    """Total variation per second of x over the window; x: (..., T, k)."""
    m = (t > window[0] + 1e-9) & (t <= window[1] + 1e-9)
    pair = (m[..., 1:] & m[..., :-1]).astype(x.dtype)
    tv = jnp.sum(pair[..., None] * jnp.abs(jnp.diff(x, axis=-2)), -2)
    return tv / (window[1] - window[0])


def _field(record, name, optional=False):
    """`record`'s field by its dotted path, for a `Record` or a flat mapping of arrays
    (None when `optional` and the record has no such field, e.g. a controller without an
    observer has no ``aux.d_hat``)."""
    if isinstance(record, dict):
        if optional and name not in record:
            return None
        return jnp.asarray(record[name])
    for part in name.split("."):
        if isinstance(record, dict):
            record = record.get(part) if optional else record[part]
        else:
            record = getattr(record, part, None) if optional else getattr(record, part)
        if record is None:
            return None
    return record


def compute_metrics(record, window=TABLE_WINDOW, band=0.01) -> Metrics:
    """Tables 5-7 (Eq. 54), settling times and the chattering index of a `Record`.

    The window's upper end is clipped to the record's last sample time, so a shorter
    rollout is measured over (t0, t_end].
    """
    t, e_E, tau = _field(record, "t"), _field(record, "e_E"), _field(record, "tau")
    d_hat = _field(record, "aux.d_hat", optional=True)
    return Metrics(
        E_ee=rms_window(t, e_E, window),
        E_tau=rms_window(t, tau, window),
        E_d=None if d_hat is None else rms_window(t, _field(record, "d") - d_hat, window),
        settling=settling_time(t, e_E, band),
        chattering=chattering_index(t, tau, window),
    )
