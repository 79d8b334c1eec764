"""Performance measures of Section 4 (Eq. 54, Tables 5-7) and two more.

All functions take a `Record` (optionally batched: leading axes are kept) or the same
record flattened to a mapping of arrays (``"t"``, ``"e_E"``, ``"tau"``, ``"d"`` and
``"aux.d_hat"``, or ``"d_hat"`` at the top level, as in files written by ``uvms-sim``), and
are pure ``jnp``, so they can run inside ``jit``/``vmap``/``grad`` (sweeps, tuning) or on
NumPy arrays.

The window rule (one for every command and function, `metrics_window`): Eq. (54)'s
(10, 50] s clipped to the record, ``(10, min(50, duration)]``; for runs of 10 s or less,
where that window would be empty, ``(duration / 5, duration]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._math import safe_sqrt

__all__ = [
    "EE_NAMES",
    "TABLE_WINDOW",
    "Metrics",
    "chattering_index",
    "check_window",
    "compute_metrics",
    "metrics_window",
    "record_field",
    "window_mask",
    "rms_window",
    "settling_time",
]

#: End-effector error components of Table 5.
EE_NAMES = ("x", "y", "z", "phi", "theta", "psi")
#: Evaluation window (t0, t1] of Eq. (54), s.
TABLE_WINDOW = (10.0, 50.0)
# Sample times are multiples of record_dt computed in floating point: compare with slack.
_EPS = 1e-9


class Metrics(NamedTuple):
    """Scalar summaries of one rollout.

    - `E_ee` (6,): Table 5, RMS end-effector errors over the window (m, rad) (Eq. 54).
    - `E_tau` (N,): Table 6, RMS of the body-frame input (N, N m).
    - `E_d` (N,): Table 7, RMS of the disturbance estimation error d - d_hat (None for a
      controller whose diagnostics hold no ``d_hat``).
    - `settling` (6,): time each end-effector error first enters and then stays within
      +-`band` (s; inf if it never settles).
    - `chattering` (N,): total variation of the body-frame input per second over the
      window, sum |tau_{k+1} - tau_k| / (t1 - t0) (N/s, N m/s).

    Named access beside the vectors, as the tables name the entries: ``m.E_x`` ..
    ``m.E_psi`` are the components of `E_ee` (``m.E_ee[..., 0]`` .. ``[..., 5]``, so a
    batch of metrics gives a batch of each), and `table` gives Tables 5-7 as
    ``{"E_x": ..., "E_tau1": ..., "E_d1": ...}``.
    """

    E_ee: jnp.ndarray
    E_tau: jnp.ndarray
    E_d: jnp.ndarray
    settling: jnp.ndarray
    chattering: jnp.ndarray

    @property
    def E_x(self):
        """Table 5's E_x: RMS end-effector x error over the window, m."""
        return self.E_ee[..., 0]

    @property
    def E_y(self):
        """Table 5's E_y: RMS end-effector y error over the window, m."""
        return self.E_ee[..., 1]

    @property
    def E_z(self):
        """Table 5's E_z: RMS end-effector z error over the window, m."""
        return self.E_ee[..., 2]

    @property
    def E_phi(self):
        """Table 5's E_phi: RMS end-effector roll error over the window, rad."""
        return self.E_ee[..., 3]

    @property
    def E_theta(self):
        """Table 5's E_theta: RMS end-effector pitch error over the window, rad."""
        return self.E_ee[..., 4]

    @property
    def E_psi(self):
        """Table 5's E_psi: RMS end-effector yaw error over the window, rad."""
        return self.E_ee[..., 5]

    def table(self) -> dict:
        """Tables 5-7 by the tables' names: ``E_x`` .. ``E_psi`` (m, rad), ``E_tau1`` ..
        ``E_tauN`` (N, N m) and, where the controller estimates a disturbance, ``E_d1`` ..
        ``E_dN``; each value keeps any leading batch axes."""
        out = {f"E_{k}": self.E_ee[..., i] for i, k in enumerate(EE_NAMES)}
        out.update({f"E_tau{j + 1}": self.E_tau[..., j] for j in range(self.E_tau.shape[-1])})
        if self.E_d is not None:
            out.update({f"E_d{j + 1}": self.E_d[..., j] for j in range(self.E_d.shape[-1])})
        return out


def metrics_window(duration: float, start: float | None = None, end: float | None = None) -> tuple:
    """The metrics window (t0, t1] of a record of `duration` seconds.

    The rule: Eq. (54)'s (10, 50] s clipped to the record, ``(10, min(50, duration)]``;
    for runs of 10 s or less ``(duration / 5, duration]``, so the window always holds
    samples. `start` and `end` replace t0 and t1.

    **Arguments:**
    - `duration`: the record's last sample time, s.
    - `start`, `end`: optional t0, t1, s.

    **Returns:** ``(t0, t1)`` as floats.

    **Raises:** ``ValueError`` naming ``window`` unless ``0 <= t0 < t1 <= duration``.
    """
    if isinstance(duration, bool) or not isinstance(duration, (int, float, np.floating, np.integer)):
        raise ValueError(f"duration = {duration!r}: expected a number of seconds in (0, inf)")  # noqa: TRY004 (one error type for bad input)
    duration = float(duration)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r}: allowed range is (0, inf) s")
    if duration > TABLE_WINDOW[0]:
        t0, t1 = TABLE_WINDOW[0], min(TABLE_WINDOW[1], duration)
    else:
        t0, t1 = duration / 5.0, duration
    t0 = t0 if start is None else float(start)
    t1 = t1 if end is None else float(end)
    if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 < t1 <= duration * (1 + _EPS)):
        raise ValueError(f"window = ({t0!r}, {t1!r}]: allowed range is 0 <= t0 < t1 <= duration = {duration:g} s")
    return (t0, t1)


def check_window(t, window) -> tuple:
    """Check a window (t0, t1] against sample times `t` (..., T) and return it as floats.

    Reversed or non-finite bounds raise whether `t` is concrete or traced; against concrete
    times, a window outside the record (t0 before the first sample, t1 after the last) or
    one holding no sample raises too.

    **Raises:** ``ValueError`` naming ``window`` and the allowed range.
    """
    try:
        t0, t1 = (float(w) for w in window)
    except (TypeError, ValueError):
        raise ValueError(f"window = {window!r}: expected two numbers (t0, t1) with t0 < t1") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and t0 < t1):
        raise ValueError(f"window = ({t0!r}, {t1!r}]: expected finite t0 < t1")
    if isinstance(t, jax.core.Tracer):
        return (t0, t1)
    tt = np.asarray(t)
    if tt.size == 0:
        raise ValueError("window: the record holds no samples")
    first, last = float(tt.min()), float(tt.max())
    slack = _EPS * max(1.0, abs(last))
    if t0 < first - slack or t1 > last + slack:
        raise ValueError(f"window = ({t0:g}, {t1:g}]: outside the record; allowed range is {first:g} <= t0 < t1 <= {last:g} s")
    inside = (tt > t0 + _EPS) & (tt <= t1 + _EPS)
    if not np.all(np.any(inside, axis=-1)):
        raise ValueError(f"window = ({t0:g}, {t1:g}]: holds no sample of the record (samples {first:g} ... {last:g} s); widen it")
    return (t0, t1)


def record_field(record, name: str):
    """One field of a record: a `Record` (``record.name`` or ``record.aux.name``) or a flat
    mapping (``"name"`` or ``"aux.name"``); for the estimate ``d_hat`` also
    ``controller.eso.d_hat``.

    **Raises:** ``KeyError`` naming the field when the record has none of them.
    """
    candidates = (name, f"aux.{name}", f"controller.{name}", f"controller.eso.{name}")
    if isinstance(record, Mapping):
        for k in candidates:
            if k in record:
                return record[k]
        raise KeyError(f"record has no field {name!r} (keys: {sorted(record)})")
    for path in candidates:
        obj = record
        try:
            for part in path.split("."):
                obj = getattr(obj, part)
        except AttributeError:
            continue
        return obj
    raise KeyError(f"record has no field {name!r}")


def window_mask(t, window):
    """The samples of Eq. (54)'s window: t in (t0, t1] (bool, the shape of `t`)."""
    return (t > window[0] + _EPS) & (t <= window[1] + _EPS)


def rms_window(t, x, window=TABLE_WINDOW):
    """sqrt(sum over samples with t in (t0, t1] of x^2 / N1) (Eq. 54); x: (..., T, k).

    Gradient-safe at x = 0 (`safe_sqrt`). The window is not checked here
    (`compute_metrics` does).
    """
    m = window_mask(t, window).astype(x.dtype)
    n1 = jnp.maximum(jnp.sum(m, -1), 1.0)
    return safe_sqrt(jnp.sum(m[..., None] * x**2, -2) / n1[..., None])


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
    m = window_mask(t, window)
    pair = (m[..., 1:] & m[..., :-1]).astype(x.dtype)
    tv = jnp.sum(pair[..., None] * jnp.abs(jnp.diff(x, axis=-2)), -2)
    return tv / (window[1] - window[0])


def compute_metrics(record, window=None, band=0.01) -> Metrics:
    """Tables 5-7 (Eq. 54), settling times and the chattering index of a record.

    **Arguments:**
    - `record`: a `Record` or a flat mapping of its arrays (see the module docstring).
    - `window`: (t0, t1] in s; default `metrics_window` of the record's last sample time
      (needs concrete times: inside ``jit``, pass ``metrics_window(cfg.duration)``).
    - `band`: settling band (m, rad).

    **Returns:** `Metrics`.

    **Raises:** ``ValueError`` naming ``window`` when it is reversed, lies outside the
    record or holds no sample (checked on concrete times; traced times are checked for a
    reversed window only).
    """
    t = jnp.asarray(record_field(record, "t"))
    if window is None:
        if isinstance(record_field(record, "t"), jax.core.Tracer):
            raise ValueError("window: required for a traced record; pass window=metrics_window(cfg.duration)")
        window = metrics_window(float(np.max(np.asarray(t))))
    window = check_window(record_field(record, "t"), window)
    e_E, tau = record_field(record, "e_E"), record_field(record, "tau")
    d = record_field(record, "d")
    try:
        d_hat = record_field(record, "d_hat")
    except KeyError:  # a controller without a disturbance observer: no Table 7
        d_hat = None
    return _metrics(t, e_E, tau, d, d_hat, window, float(band))


@partial(jax.jit, static_argnames=("window", "band"))
def _metrics(t, e_E, tau, d, d_hat, window, band):
    # One compiled program (on concrete records, eager evaluation would compile each
    # primitive separately); inlined when called inside another transformation.
    return Metrics(
        E_ee=rms_window(t, e_E, window),
        E_tau=rms_window(t, tau, window),
        E_d=None if d_hat is None else rms_window(t, d - d_hat, window),
        settling=settling_time(t, e_E, band),
        chattering=chattering_index(t, tau, window),
    )
