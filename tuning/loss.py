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
the scenarios (by `uvms_jax.simulation.simulate`'s batching rule: on a CPU one scenario after another). Square
roots use the "double where" trick, so the gradient is finite even when every error in the
window is exactly zero.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from uvms_jax import safe_sqrt
from uvms_jax.simulation import Loop, LoopParams, SimConfig, compile_simulate, simulate, window_mask
from uvms_jax.simulation.metrics import chattering_index

from .errors import OptionError
from .parameterisation import Parameterisation

__all__ = [
    "LossConfig",
    "RolloutTerms",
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


@dataclasses.dataclass(frozen=True)
class RolloutTerms:
    """The reduction of one rollout to its `Terms` over `window` (`uvms_jax.simulation.simulate`'s
    ``reduce``; static, hashable)."""

    window: tuple

    def __call__(self, res, params=None) -> Terms:
        r = res.record
        m = window_mask(r.t, self.window).astype(r.t.dtype)
        n1 = jnp.maximum(jnp.sum(m), 1.0)
        ms = lambda x: jnp.sum(m[:, None] * x**2, 0) / n1  # mean square per component
        e2 = ms(r.e_E)
        pos = safe_sqrt(jnp.sum(e2[:3]))
        ori = safe_sqrt(jnp.sum(e2[3:]))
        effort = safe_sqrt(ms(r.tau))
        chatter = chattering_index(r.t, r.tau, self.window)
        return Terms(pos=pos, ori=ori, effort=effort, chatter=chatter, diverged=res.diverged)


def rollout_terms(cfg: SimConfig, scenario, gains, clik, window, loop=None, actuator_params=None, *, batched: bool = False) -> Terms:
    """Simulate one scenario and return its `Terms` (differentiable in every argument).

    **Arguments:**
    - `cfg`: `SimConfig` (static), e.g. ``smooth=True`` for training.
    - `scenario`, `gains`, `clik`: as for ``uvms_jax.simulation.rollout``.
    - `window`: (t0, t1] of the RMS values, s (clipped to the record).
    - `loop`: the `uvms_jax.simulation.ClosedLoop` (static; None: ``paper_loop(cfg)``, the
      paper's ideal inputs).
    - `actuator_params`: the parameters of the loop's actuator stage (None for the paper's
      loop), e.g. `uvms_jax.presets.preset_actuators` for ``thrusters_and_motors()``.
    - `batched`: the scenarios carry a leading batch axis (gains, CLIKA gains and actuator
      parameters shared): the batch runs by `simulate`'s one batching rule.

    **Returns:** `Terms` (with a leading batch axis when batched). ``tau`` is the body-frame
    input the plant receives (after the actuators).
    """
    sim = Loop.from_config(cfg, loop)
    params = LoopParams(scenario, gains, clik, actuator_params)
    axes = LoopParams(0, None, None, None) if batched else None
    # one device: a batch inside the training gradient is not split
    return simulate(sim, params, batch_axes=axes, reduce=RolloutTerms(tuple(float(w) for w in window)), devices=jax.local_devices()[:1])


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
    terms = rollout_terms(cfg, scenarios, gains, clik, lc.window, loop, actuator_params, batched=True)
    losses, parts = jax.vmap(lambda t, r: scenario_loss(t, r, lc))(terms, ref)
    aux = {k: jnp.mean(v) for k, v in parts.items()}
    aux["terms"] = terms
    return jnp.mean(losses), aux


def _strong(tree):
    # Weakly typed leaves (e.g. ``jnp.asarray(0.5)``) would make a separate jit cache entry,
    # and so a separate compilation, from the same values with a strong dtype.
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), tree)


@functools.partial(jax.jit, static_argnames=("cfg", "param", "lc", "loop"))
def _value_and_grad(theta, base_gains, base_clik, scenarios, ref, actuator_params=None, *, cfg, param, lc, loop=None):
    f = lambda th: batch_loss(th, base_gains, base_clik, scenarios, ref, actuator_params, cfg=cfg, param=param, lc=lc, loop=loop)
    return jax.value_and_grad(f, has_aux=True)(theta)


def make_value_and_grad(cfg: SimConfig, param: Parameterisation, lc: LossConfig, loop=None):
    """The jit-compiled ``f(theta, base_gains, base_clik, scenarios, ref, actuator_params=None)
    -> ((loss, aux), grad_theta)`` of `batch_loss` for this static configuration (`loop`
    included: None is the paper's; JAX's jit cache keeps one program per configuration);
    ``f.compile(*args)`` compiles it ahead of the first call (to time the compilation apart
    from the run)."""
    static = dict(cfg=cfg, param=param, lc=lc, loop=loop)

    def call(*args):
        return _value_and_grad(*_strong(args), **static)

    call.compile = lambda *args: _value_and_grad.lower(*_strong(args), **static).compile()
    return call


def make_batch_terms(cfg: SimConfig, window, loop=None):
    """``f(scenarios, gains, clik, actuator_params=None) -> Terms``, batched over scenarios
    (gains and actuator parameters shared): `rollout_terms` with ``batched=True``, compiled
    by `simulate` once per configuration; ``f.compile(*args)`` compiles it ahead of the
    first call and returns the compiled function (as for `make_value_and_grad`)."""
    sim = Loop.from_config(cfg, loop)
    reduce = RolloutTerms(tuple(float(w) for w in window))
    axes = LoopParams(0, None, None, None)

    def call(scenarios, gains, clik, actuator_params=None):
        return rollout_terms(cfg, scenarios, gains, clik, window, loop, actuator_params, batched=True)

    def compile(scenarios, gains, clik, actuator_params=None):
        run = compile_simulate(
            sim, LoopParams(scenarios, gains, clik, actuator_params), batch_axes=axes, reduce=reduce, devices=jax.local_devices()[:1]
        )
        return lambda scenarios, gains, clik, actuator_params=None: run(LoopParams(scenarios, gains, clik, actuator_params))

    call.compile = compile
    return call
