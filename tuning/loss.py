"""The tuning loss: end-effector tracking, control effort and chattering of a batch of rollouts.

Per scenario b, over the window (t0, t1] of the record (Eq. 54 style RMS, samples every
``record_dt``):

- ``pos_b = sqrt(E_x^2 + E_y^2 + E_z^2)``: RMS end-effector position error, m;
- ``ori_b = sqrt(E_phi^2 + E_theta^2 + E_psi^2)``: RMS orientation error, rad;
- ``effort_b,j = RMS(tau_j)``: RMS body-frame input per coordinate (Table 6);
- ``chatter_b,j``: total variation of tau_j per second (`compute_metrics`' chattering);

and, with the same quantities of reference gains (``ref``, normally the initial gains on
the same scenario) as normalisers,

    L_b = (pos_b / pos_ref + w_o ori_b / ori_ref) / (1 + w_o)
          + w_u mean_j(effort_b,j / effort_ref,j) + w_c mean_j(chatter_b,j / chatter_ref,j)
          + w_div [scenario diverged]

so that L = 1 + w_u + w_c at the reference gains. The batch loss is the mean of L_b over
the scenarios (`uvms_jax.dynamics.over_batch`: on a CPU one scenario after another). Square
roots use the "double where" trick, so the gradient is finite even when every error in the
window is exactly zero.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from uvms_jax import safe_sqrt
from uvms_jax.dynamics import batch_mode, over_batch, resolve_method
from uvms_jax.simulation import SimConfig, compiled_rollout, paper_loop, window_mask
from uvms_jax.simulation.metrics import chattering_index

from .errors import OptionError
from .parameterisation import Parameterisation

__all__ = [
    "LossConfig",
    "Terms",
    "batch_loss",
    "make_batch_terms",
    "make_value_and_grad",
    "rollout_terms",
    "scenario_loss",
    "unit_reference",
]


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """Weights and window of the loss (static, hashable).

    **Fields:**
    - `window`: (t0, t1] in s over which the RMS values are taken.
    - `w_orientation`: weight w_o of the orientation error against the position error (1).
    - `w_effort`: w_u, weight of the normalised RMS control effort (0.1).
    - `w_chatter`: w_c, weight of the normalised chattering (0.1).
    - `w_diverged`: penalty per diverged scenario (no gradient; 10).
    """

    window: tuple = (10.0, 15.0)
    w_orientation: float = 1.0
    w_effort: float = 0.1
    w_chatter: float = 0.1
    w_diverged: float = 10.0

    def __post_init__(self):
        object.__setattr__(self, "window", tuple(float(w) for w in self.window))
        t0, t1 = self.window
        if not 0.0 <= t0 < t1:
            raise OptionError("window", f"{self.window}: expected 0 <= t0 < t1")
        for name in ("w_orientation", "w_effort", "w_chatter", "w_diverged"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise OptionError(name, f"{v!r}: allowed range is [0, inf) (a finite weight)")


class Terms(NamedTuple):
    """Raw per-scenario quantities of the loss (leading axes: batch, if any).

    - `pos` (), `ori` (): RMS position (m) and orientation (rad) errors over the window;
    - `effort` (N,): RMS body-frame input per coordinate; `chatter` (N,): its total
      variation per second;
    - `diverged` (): bool.
    """

    pos: Any
    ori: Any
    effort: Any
    chatter: Any
    diverged: Any


def rollout_terms(cfg: SimConfig, scenario, gains, clik, window, loop=None, actuator_params=None) -> Terms:
    """Simulate one scenario and return its `Terms` (differentiable in every argument).

    **Arguments:**
    - `cfg`: `SimConfig` (static), e.g. ``smooth=True`` for training.
    - `scenario`, `gains`, `clik`: as for ``uvms_jax.simulation.rollout``.
    - `window`: (t0, t1] of the RMS values, s (clipped to the record).
    - `loop`: the `uvms_jax.simulation.ClosedLoop` (static; None: ``paper_loop(cfg)``, the
      paper's ideal inputs).
    - `actuator_params`: the parameters of the loop's actuator stage (None for the paper's
      loop), e.g. `uvms_jax.presets.preset_actuators` for ``thrusters_and_motors()``.

    **Returns:** `Terms`. ``tau`` is the body-frame input the plant receives (after the
    actuators).
    """
    loop = paper_loop(cfg) if loop is None else loop
    extra = () if actuator_params is None else (actuator_params,)
    res = compiled_rollout(cfg, loop, resolve_method(cfg.dynamics_method))(scenario, gains, clik, *extra)
    r = res.record
    m = window_mask(r.t, window).astype(r.t.dtype)
    n1 = jnp.maximum(jnp.sum(m), 1.0)
    ms = lambda x: jnp.sum(m[:, None] * x**2, 0) / n1  # mean square per component
    e2 = ms(r.e_E)
    pos = safe_sqrt(jnp.sum(e2[:3]))
    ori = safe_sqrt(jnp.sum(e2[3:]))
    effort = safe_sqrt(ms(r.tau))
    chatter = chattering_index(r.t, r.tau, window)
    return Terms(pos=pos, ori=ori, effort=effort, chatter=chatter, diverged=res.diverged)


def unit_reference(n_batch: int, n_dof: int, dtype=jnp.float64) -> Terms:
    """A reference of ones (the loss is then in raw units); shapes of a batch of `Terms`."""
    one = jnp.ones((n_batch,), dtype)
    return Terms(
        pos=one,
        ori=one,
        effort=jnp.ones((n_batch, n_dof), dtype),
        chatter=jnp.ones((n_batch, n_dof), dtype),
        diverged=jnp.zeros((n_batch,), bool),
    )


def scenario_loss(terms: Terms, ref: Terms, lc: LossConfig):
    """L_b of one scenario (see the module docstring) and its parts.

    **Returns:** ``(loss, parts)`` with parts a dict of the normalised ``track``, ``pos``,
    ``ori``, ``effort``, ``chatter`` and the ``diverged`` flag (float).
    """
    tiny = jnp.finfo(jnp.result_type(terms.pos)).tiny
    rel = lambda x, r: x / jnp.maximum(r, tiny)
    pos = rel(terms.pos, ref.pos)
    ori = rel(terms.ori, ref.ori)
    track = (pos + lc.w_orientation * ori) / (1.0 + lc.w_orientation)
    effort = jnp.mean(rel(terms.effort, ref.effort))
    chatter = jnp.mean(rel(terms.chatter, ref.chatter))
    div = terms.diverged.astype(pos.dtype)
    loss = track + lc.w_effort * effort + lc.w_chatter * chatter + lc.w_diverged * jax.lax.stop_gradient(div)
    return loss, {"track": track, "pos": pos, "ori": ori, "effort": effort, "chatter": chatter, "diverged": div}


def batch_loss(
    theta,
    base_gains,
    base_clik,
    scenarios,
    ref: Terms,
    actuator_params=None,
    *,
    cfg: SimConfig,
    param: Parameterisation,
    lc: LossConfig,
    loop=None,
):
    """Mean of `scenario_loss` over a batch of scenarios (leading axis), gains shared.

    **Arguments:**
    - `theta`: unconstrained parameters of `param`.
    - `base_gains`, `base_clik`: the gains that are not tuned.
    - `scenarios`: a batched `Scenario`.
    - `ref`: batched reference `Terms` (normalisers; `unit_reference` for raw units).
    - `actuator_params`: the actuator stage's parameters, shared by the batch (None: the
      paper's loop).
    - `cfg`, `param`, `lc`, `loop`: static configuration (`loop` as for `rollout_terms`).

    **Returns:** ``(loss, aux)``: aux holds the batch-mean parts and the raw `Terms`.
    """
    gains, clik = param.to_gains(theta, base_gains, base_clik)

    def one(sc, r):
        terms = rollout_terms(cfg, sc, gains, clik, lc.window, loop, actuator_params)
        loss, parts = scenario_loss(terms, r, lc)
        return loss, parts, terms

    losses, parts, terms = over_batch(one, (0, 0), batch_mode(resolve_method(cfg.dynamics_method)))(scenarios, ref)
    aux = {k: jnp.mean(v) for k, v in parts.items()}
    aux["terms"] = terms
    return jnp.mean(losses), aux


_CACHE: dict = {}


def _strong(tree):
    # Weakly typed leaves (e.g. ``jnp.asarray(0.5)``) would make a separate jit cache entry,
    # and so a separate compilation, from the same values with a strong dtype.
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), tree)


def _canonical(fn):
    def call(*args):
        return fn(*_strong(args))

    def compile(*args):
        # Ahead-of-time compile for these argument types; later calls reuse the executable.
        return fn.lower(*_strong(args)).compile()

    call.jitted = fn
    call.compile = compile
    return call


def make_value_and_grad(cfg: SimConfig, param: Parameterisation, lc: LossConfig, loop=None):
    """The jit-compiled ``f(theta, base_gains, base_clik, scenarios, ref, actuator_params=None)
    -> ((loss, aux), grad_theta)`` of `batch_loss` (cached per static configuration, `loop`
    included: None is the paper's); ``f.compile(*args)`` compiles it ahead of the first call
    (to time the compilation apart from the run)."""
    key = ("vg", cfg, param, lc, loop)
    if key not in _CACHE:
        f = lambda th, g, c, sc, r, ap=None: batch_loss(th, g, c, sc, r, ap, cfg=cfg, param=param, lc=lc, loop=loop)
        _CACHE[key] = _canonical(jax.jit(jax.value_and_grad(f, has_aux=True)))
    return _CACHE[key]


def make_batch_terms(cfg: SimConfig, window, loop=None):
    """The jit-compiled ``f(scenarios, gains, clik, actuator_params=None) -> Terms`` (batched
    over scenarios, gains and actuator parameters shared), e.g. for the held-out evaluation
    with the paper's functions (cached; ``f.compile(*args)`` as for `make_value_and_grad`)."""
    window = tuple(float(w) for w in window)
    key = ("terms", cfg, window, loop)
    if key not in _CACHE:
        mode = batch_mode(resolve_method(cfg.dynamics_method))
        f = lambda sc, g, c, ap=None: over_batch(lambda s: rollout_terms(cfg, s, g, c, window, loop, ap), (0,), mode)(sc)
        _CACHE[key] = _canonical(jax.jit(f))
    return _CACHE[key]
