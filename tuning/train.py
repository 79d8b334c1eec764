"""Gradient-based gain tuning through the closed-loop rollout (GitHub issue 5).

`tune_case` runs one case: it draws a training batch and a held-out batch of scenarios
(`sweeps.sample_scenarios`, two independent keys from one seed), minimises the mean
`tuning.loss.batch_loss` over the training batch with optax (Adam after clipping the
gradient by its global norm; a step with a non-finite gradient is skipped), checkpoints
every few steps (resuming automatically from a checkpoint of the same configuration), and
evaluates the initial and the tuned gains on the held-out batch with the paper's non-smooth
functions, 50 s and 5 ms step.

Training uses the smooth surrogates (``SimConfig(smooth=True)``: tanh sign, hypot-based sig
and 1-norm, continuous sat), which make the closed loop C-infinity, on a shorter horizon and
a coarser step than the evaluation (defaults `TuneConfig`); the training batch is drawn once
(the loss is normalised per scenario by the initial gains' values on it). The gradients of
the paper's functions are finite but useless for descent (``train_mode="paper"``: gradient
norms of 1e2..1e5 from sig(.)^(1/2) and the step-scale chattering of the ESO; the loss does
not decrease), hence the surrogates.

By default each per-coordinate gain is tuned as one value for all coordinates
(``per_coordinate=False``): tuned coordinate by coordinate, the smooth-trained gains lower the
position error on the held-out batch too, but raise the orientation error there (the
per-coordinate optimum of the surrogate model does not carry over to the paper's
functions), while uniform gains carry over.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from uvms_jax.control import CASES, gains_to_dict, paper_gains, validate_gains
from uvms_jax.kinematics import paper_clik_gains
from uvms_jax.simulation import SimConfig, paper_scenario, validate_config

from .checkpoint import config_key, load_checkpoint, save_checkpoint
from .evaluate import compare, eval_config, evaluate_terms, format_table
from .loss import LossConfig, Terms, make_value_and_grad, unit_reference
from .parameterisation import Parameterisation, resolve_tuned
from .scenarios import load_distributions, sample_scenarios

#: Functions of the training rollout: "smooth" (the surrogates of `uvms_jax._math`, continuous
#: sat), "paper" (the paper's sig, sign and 1-norm, with their finite custom gradients, and
#: the continuous sat), "paper-sat" (everything as printed, sat of Eq. 27 included).
TRAIN_MODES = ("smooth", "paper", "paper-sat")

__all__ = ["TRAIN_MODES", "TuneConfig", "tune_case", "make_optimizer", "train_sim_config", "eval_window", "CHECKPOINT_FORMAT"]

#: Bumped when the meaning of a checkpoint changes (part of the configuration hash).
CHECKPOINT_FORMAT = 1


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything one tuning run of one case depends on (defaults: the ``uvms-tune`` ones).

    **Fields:**
    - `case`: controller case 1-4 (4: the proposed ANFTSMC-ESO).
    - `steps`: optimiser steps (20). `lr`: Adam learning rate in the unconstrained
      space (0.05: about 5 % per step on a log-space gain). `clip_norm`: global-norm clip
      of the gradient before Adam (1.0).
    - `batch`: training scenarios (8); `eval_batch`: held-out scenarios (8; 0 skips the
      evaluation).
    - `train_duration` (15 s), `train_dt` (0.01 s), `train_window_start` (10 s): training
      horizon, RK4 step and loss window (t0, train_duration].
    - `eval_duration` (50 s), `eval_dt` (0.005 s): the held-out evaluation (window
      (10, 50] s of Eq. 54; shorter evaluations use (duration / 5, duration]).
    - `train_mode`: functions of the training rollout, one of `TRAIN_MODES` ("smooth").
    - `per_coordinate`: tune the per-coordinate gains coordinate by coordinate (False: one
      value per gain for all coordinates, `Parameterisation.shared`).
    - `seed`: seeds both batches (independent keys split from it).
    - `tune`: gain names or groups (`tuning.parameterisation.resolve_tuned`; "default").
    - `alpha2_low`: lower end of alpha2 (Lemma 1).
    - `w_orientation`, `w_effort`, `w_chatter`: loss weights (`tuning.loss.LossConfig`).
    - `checkpoint_every`: steps between checkpoints (5).
    - `distributions`: TOML file of scenario distributions (None: ``sweeps/default.toml``).
    """

    case: int = 4
    steps: int = 20
    lr: float = 0.05
    clip_norm: float = 1.0
    batch: int = 8
    eval_batch: int = 8
    train_duration: float = 15.0
    train_dt: float = 0.01
    train_window_start: float = 10.0
    train_mode: str = "smooth"
    per_coordinate: bool = False
    eval_duration: float = 50.0
    eval_dt: float = 0.005
    seed: int = 0
    tune: tuple = ("default",)
    alpha2_low: float = 0.8
    w_orientation: float = 1.0
    w_effort: float = 0.1
    w_chatter: float = 0.1
    checkpoint_every: int = 5
    distributions: str | None = None

    def __post_init__(self):
        object.__setattr__(self, "tune", tuple(self.tune))
        if isinstance(self.case, bool) or self.case not in CASES:
            raise ValueError(f"case = {self.case!r}: allowed values are {CASES}")
        for name in ("steps", "batch", "eval_batch", "checkpoint_every"):
            v = getattr(self, name)
            lo = 1 if name in ("batch", "checkpoint_every") else 0
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{name} = {v!r}: must be an integer >= {lo}")
        for name in ("lr", "clip_norm", "train_duration", "train_dt", "eval_duration", "eval_dt"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: allowed range is (0, inf)")
        if not (0 <= self.train_window_start < self.train_duration):
            raise ValueError(
                f"train_window_start = {self.train_window_start!r}: allowed range is [0, train_duration = {self.train_duration})"
            )
        if self.train_mode not in TRAIN_MODES:
            raise ValueError(f"train_mode = {self.train_mode!r}: allowed values are {TRAIN_MODES}")
        resolve_tuned(self.tune, self.case)
        train_sim_config(self)
        validate_config(eval_config(self.case, self.eval_duration, self.eval_dt))

    def replace(self, **kw) -> "TuneConfig":
        return dataclasses.replace(self, **kw)

    def training_key(self) -> str:
        """Hash of what determines the optimisation path (not `steps`, the evaluation or
        the checkpoint period: a run may be extended or re-evaluated from its checkpoint)."""
        d = dataclasses.asdict(self)
        for k in ("steps", "eval_batch", "eval_duration", "eval_dt", "checkpoint_every"):
            d.pop(k)
        d["format"] = CHECKPOINT_FORMAT
        d["jax"] = jax.__version__
        d["x64"] = bool(jax.config.jax_enable_x64)
        if d["distributions"] is not None:
            d["distributions"] = Path(d["distributions"]).read_text()
        return config_key(d)


def train_sim_config(tc: TuneConfig) -> SimConfig:
    """The training `SimConfig` (`TuneConfig.train_mode`; checkpointed scan)."""
    return validate_config(
        SimConfig(
            case=tc.case, duration=float(tc.train_duration), dt=float(tc.train_dt), smooth=tc.train_mode == "smooth",
            sat_mode="paper" if tc.train_mode == "paper-sat" else "continuous", checkpoint=True,
        )
    )


def eval_window(duration: float) -> tuple:
    """(10, duration] for rollouts longer than 10 s (Eq. 54: (10, 50]), else (duration/5, duration]."""
    t0 = 10.0 if duration > 10.0 else duration / 5.0
    return (t0, float(duration))


def make_optimizer(lr: float, clip_norm: float):
    """Adam after clipping by global norm; a non-finite gradient skips the step."""
    return optax.apply_if_finite(optax.chain(optax.clip_by_global_norm(clip_norm), optax.adam(lr)), max_consecutive_errors=5)


def _np_dict(d):
    return {k: np.asarray(v) for k, v in d.items()}


def tune_case(tc: TuneConfig, out_dir, *, log: Callable = print, callback: Callable | None = None) -> dict:
    """Tune one case (see the module docstring); resumable.

    **Arguments:**
    - `tc`: `TuneConfig`.
    - `out_dir`: folder for the checkpoint ``checkpoint.npz`` and ``history.json``.
    - `log`: ``print``-like progress sink.
    - `callback`: optional ``callback(step, info)`` after every optimiser step (tests use it
      to interrupt a run).

    **Returns:** dict with ``gains``, ``clik`` (tuned, validated), ``init_gains``,
    ``init_clik``, ``history`` (list of per-step dicts), ``summary`` (before/after on the
    held-out batch, or None), ``terms_before``/``terms_after``, ``best_step``, ``timing``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    base_sc = paper_scenario(dtype=dtype)
    n = base_sc.params.n_dof
    dist = load_distributions(tc.distributions)
    root = jax.random.PRNGKey(tc.seed)
    k_train, k_eval = jax.random.split(root)
    sim_cfg = train_sim_config(tc)
    param = Parameterisation(resolve_tuned(tc.tune, tc.case), n, tc.alpha2_low, shared=not tc.per_coordinate)
    lc = LossConfig(window=(tc.train_window_start, tc.train_duration), w_orientation=tc.w_orientation, w_effort=tc.w_effort, w_chatter=tc.w_chatter)
    init_gains = paper_gains(n, dtype)
    init_clik = paper_clik_gains(dtype)
    theta0 = param.init(init_gains, init_clik, dtype)
    opt = make_optimizer(tc.lr, tc.clip_norm)
    vg = make_value_and_grad(sim_cfg, param, lc)
    train_sc = sample_scenarios(k_train, tc.batch, base_sc, dist)
    key = tc.training_key()
    ck_path = out / "checkpoint.npz"
    log(
        f"[case {tc.case}] tuning {param.size} parameters ({', '.join(param.tuned)}) on {tc.batch} scenarios, "
        f"{tc.train_duration:g} s at dt = {tc.train_dt:g} s ({tc.train_mode} functions), loss window ({lc.window[0]:g}, {lc.window[1]:g}] s"
    )
    ck = load_checkpoint(ck_path, key=key, opt_state_template=opt.init(theta0), ref_type=Terms)
    timing = {}
    if ck is not None:
        step = ck["step"]
        theta = {k: jnp.asarray(v, dtype) for k, v in ck["theta"].items()}
        best = {k: jnp.asarray(v, dtype) for k, v in ck["best"].items()}
        opt_state, ref, meta = ck["opt_state"], ck["ref"], ck["meta"]
        if not np.array_equal(np.asarray(ck["rng"]), np.asarray(root)):
            raise ValueError(f"{ck_path}: RNG state does not match the seed of this configuration")
        history, best_loss, best_step = meta["history"], meta["best_loss"], meta["best_step"]
        log(f"[case {tc.case}] resuming from {ck_path} at step {step}")
    else:
        step, theta, best, history, best_loss, best_step = 0, theta0, theta0, [], math.inf, -1
        opt_state = opt.init(theta0)
        log(f"[case {tc.case}] compiling the training gradient and evaluating the initial gains ...")
        t0 = time.perf_counter()
        (_, aux), _ = vg(theta0, init_gains, init_clik, train_sc, unit_reference(tc.batch, n, dtype))
        ref = jax.block_until_ready(jax.tree_util.tree_map(jnp.asarray, aux["terms"]))
        timing["first_gradient_s"] = time.perf_counter() - t0
        nd = int(np.sum(np.asarray(ref.diverged)))
        log(
            f"[case {tc.case}] initial gains: RMS pos {float(np.mean(ref.pos)):.4g} m, ori {float(np.mean(ref.ori)):.4g} rad "
            f"(training batch mean), {nd} diverged; compile + first gradient {timing['first_gradient_s']:.1f} s"
        )
        if nd:
            log(f"[case {tc.case}] warning: {nd} training scenarios diverge with the initial gains; their normalisers are unreliable")
    t_loop = time.perf_counter()
    steps_done_here = 0
    while step <= tc.steps:
        t0 = time.perf_counter()
        (loss, aux), grads = vg(theta, init_gains, init_clik, train_sc, ref)
        loss = float(loss)
        gnorm = float(optax.tree.norm(grads))
        rec = {
            "step": step,
            "loss": loss,
            "grad_norm": gnorm,
            **{k: float(aux[k]) for k in ("track", "pos", "ori", "effort", "chatter", "diverged")},
        }
        if math.isfinite(loss) and loss < best_loss:
            best_loss, best_step, best = loss, step, theta
        if step == tc.steps:  # the final parameters are evaluated, not updated
            rec["time_s"] = time.perf_counter() - t0
            if not history or history[-1]["step"] != step:
                history.append(rec)
            log(_progress(tc, rec, time.perf_counter() - t_start))
            break
        updates, opt_state = opt.update(grads, opt_state, theta)
        theta = optax.apply_updates(theta, updates)
        step += 1
        steps_done_here += 1
        rec["time_s"] = time.perf_counter() - t0
        history.append(rec)
        log(_progress(tc, rec, time.perf_counter() - t_start))
        if step % tc.checkpoint_every == 0 or step == tc.steps:
            meta = dict(history=history, best_loss=best_loss, best_step=best_step)
            save_checkpoint(ck_path, key=key, step=step, theta=_np_dict(theta), best=_np_dict(best), opt_state=opt_state, rng=root, ref=ref, meta=meta)
        if callback is not None:
            callback(step, rec)
    timing["train_loop_s"] = time.perf_counter() - t_loop
    gains, clik = param.to_gains(best, init_gains, init_clik)
    gains = validate_gains(jax.tree_util.tree_map(jnp.asarray, gains), n)
    result = dict(
        case=tc.case,
        gains=gains,
        clik=clik,
        init_gains=init_gains,
        init_clik=init_clik,
        tuned=param.tuned,
        history=history,
        best_step=best_step,
        best_loss=best_loss,
        summary=None,
        timing=timing,
    )
    if tc.eval_batch > 0:
        ecfg = eval_config(tc.case, tc.eval_duration, tc.eval_dt)
        window = eval_window(tc.eval_duration)
        eval_sc = sample_scenarios(k_eval, tc.eval_batch, base_sc, dist)
        log(
            f"[case {tc.case}] held-out evaluation: {tc.eval_batch} scenarios, {tc.eval_duration:g} s at dt = {tc.eval_dt:g} s, "
            f"paper functions, window ({window[0]:g}, {window[1]:g}] s ..."
        )
        t0 = time.perf_counter()
        before = evaluate_terms(ecfg, eval_sc, init_gains, init_clik, window)
        t1 = time.perf_counter()
        after = evaluate_terms(ecfg, eval_sc, gains, clik, window)
        t2 = time.perf_counter()
        timing["eval_before_s"], timing["eval_after_s"] = t1 - t0, t2 - t1
        summary = compare(before, after)
        result.update(summary=summary, terms_before=before, terms_after=after)
        log(format_table(summary, f"[case {tc.case}] held-out batch, before (Table 4 gains) / after (tuned, step {best_step})"))
    timing["total_s"] = time.perf_counter() - t_start
    return result


def _progress(tc, rec, elapsed):
    return (
        f"[case {tc.case}] step {rec['step']:>4d}/{tc.steps}  loss {rec['loss']:.5f}  |grad| {rec['grad_norm']:.3e}  "
        f"pos {rec['pos']:.3f} ori {rec['ori']:.3f} effort {rec['effort']:.4f} chatter {rec['chatter']:.3f}  "
        f"div {rec['diverged']:.2f}  {rec['time_s']:.1f} s/step  t {elapsed:.0f} s"
    )


def gains_table(result) -> dict:
    """The ``[gains_caseK]`` table of a `tune_case` result (all fields, TOML-ready)."""
    return gains_to_dict(result["gains"])
