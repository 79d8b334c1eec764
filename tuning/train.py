"""Gradient-based gain tuning through the closed-loop rollout.

`tune_case` runs one case: it draws a training batch and a held-out batch of scenarios
(`sweeps.sample_scenarios`, two independent keys from one seed), minimises the mean
`tuning.loss.batch_loss` over the training batch with optax (Adam after clipping the
gradient by its global norm; a step with a non-finite gradient is skipped), checkpoints
every few steps (resuming automatically from a checkpoint of the same training options;
one of other options is refused, `tuning.errors.CheckpointError`), and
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

With a vehicle preset (``TuneConfig.preset``, `uvms_jax.presets`) the model, its task
(`uvms_jax.presets.preset_scenario`, the base of both sampled batches) and its thrusters and
joint motors (`uvms_jax.presets.preset_actuators`) replace the paper's ideal inputs: the
training rollout runs them with their soft, differentiable limits (``smooth=True``: the
allocation, the limits and the thrust lag are C-infinity), the held-out evaluation with the
hard ones, as ``uvms-sim --preset`` does.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from uvms_jax import progress
from uvms_jax.control import CASES, gains_to_dict, paper_gains, validate_gains
from uvms_jax.kinematics import load_trajectory_file, paper_clik_gains
from uvms_jax.reliability import BudgetError, report_progress
from uvms_jax.simulation import Loop, SimConfig, actuated_loop, metrics_window, paper_scenario, validate_config, with_trajectory_table

from .checkpoint import config_key, load_checkpoint, save_checkpoint
from .errors import CheckpointError, OptionError
from .evaluate import compare, compile_batch_terms, eval_config, evaluate_terms
from .loss import LossConfig, Terms, make_value_and_grad, unit_reference
from .own import load_controller
from .parameterisation import Parameterisation, resolve_tuned
from .scenarios import load_distributions, sample_scenarios

#: Functions of the training rollout: "smooth" (the surrogates of `uvms_jax._math`, continuous
#: sat), "paper" (the paper's sig, sign and 1-norm, with their finite custom gradients, and
#: the continuous sat), "paper-sat" (everything as printed, sat of Eq. 27 included).
TRAIN_MODES = ("smooth", "paper", "paper-sat")

__all__ = [
    "CHECKPOINT_FORMAT",
    "TRAIN_MODES",
    "TuneConfig",
    "base_scenario",
    "eval_window",
    "make_optimizer",
    "model_actuators",
    "model_loop",
    "train_sim_config",
    "tune_case",
]

#: Bumped when the meaning of a checkpoint changes (part of the configuration hash).
CHECKPOINT_FORMAT = 2
#: Options that may change when a run is resumed from its checkpoint.
RESUMABLE_CHANGES = ("steps", "eval_batch", "eval_duration", "eval_dt", "checkpoint_every")
#: Generalised coordinates of the paper's UVMS (4 vehicle DOFs + 6 joints, Section 4).
N_DOF = 10
#: Largest learning rate: Adam moves each unconstrained parameter (the log of a gain) by about
#: lr per step, so lr = 1 already multiplies a gain by e per step.
MAX_LR = 1.0
#: alpha2 of Table 4 (the initial value of a tuning run).
TABLE4_ALPHA2 = 0.95
#: The thrust allocation of a preset when none is given (that of ``uvms-sim --preset``).
DEFAULT_ALLOCATION = "box_lsq"


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything one tuning run of one case depends on (defaults: the ``uvms-tune`` ones).

    **Fields:**
    - `case`: controller case 1-4 (4: the proposed ANFTSMC-ESO).
    - `steps`: optimiser steps (20). `lr`: Adam learning rate in the unconstrained
      space (0.05: about 5 % per step on a log-space gain). `clip_norm`: global-norm clip
      of the gradient before Adam (1.0).
    - `batch`: training scenarios (4); `eval_batch`: held-out scenarios (8; 0 skips the
      evaluation).
    - `train_duration` (6 s), `train_dt` (0.01 s), `train_window_start` (2 s): training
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
    - `trajectory`: TOML file whose ``[trajectory]`` table replaces the base scenario's
      trajectory (`uvms_jax.simulation.with_trajectory_table`; None: Eq. 42).
    - `preset`: a vehicle of `uvms_jax.presets.PRESETS` (None: the paper's model with ideal
      inputs); its model, task, thrusters and joint motors are tuned on.
    - `allocation`: the preset's thrust allocation, one of
      `uvms_jax.actuators.ALLOCATIONS` (None with a preset: "box_lsq", as ``uvms-sim``;
      only with a preset).
    - `controller`: None (the paper's law of `case`), or ``"MODULE:FACTORY"``, a controller
      of one's own (`tuning.own.load_controller`): its declared gains are tuned from the
      factory's initial gains in their declared domains (`tune` names them; "default":
      all), in the closed loop of `case`'s settings; `per_coordinate` and `alpha2_low`
      do not apply.

    Every field is checked on construction (nothing is compiled): a bad value raises
    `tuning.errors.OptionError` naming the field and its allowed range or values; `tune`
    may name only gains the case uses (`tuning.parameterisation.USED_GAINS`).
    """

    case: int = 4
    steps: int = 20
    lr: float = 0.05
    clip_norm: float = 1.0
    batch: int = 4
    eval_batch: int = 8
    train_duration: float = 6.0
    train_dt: float = 0.01
    train_window_start: float = 2.0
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
    trajectory: str | None = None
    preset: str | None = None
    allocation: str | None = None
    controller: str | None = None

    def __post_init__(self):
        object.__setattr__(self, "tune", (self.tune,) if isinstance(self.tune, str) else tuple(self.tune))
        self._check_preset()
        if isinstance(self.case, bool) or self.case not in CASES:
            raise OptionError("case", f"{self.case!r}: allowed values are {', '.join(map(str, CASES))}")
        for name in ("steps", "batch", "eval_batch", "checkpoint_every", "seed"):
            v = getattr(self, name)
            lo = 1 if name in ("batch", "checkpoint_every") else 0
            hi = 2**32 - 1 if name == "seed" else None
            if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
                raise OptionError(name, f"{v!r}: allowed range is integers {lo}..{hi if hi is not None else 'inf'}")
        for name in ("lr", "clip_norm", "train_duration", "train_dt", "eval_duration", "eval_dt"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise OptionError(name, f"{v!r}: allowed range is {f'(0, {MAX_LR:g}]' if name == 'lr' else '(0, inf)'}")
        if self.lr > MAX_LR:  # Adam's step is about lr on the log of each gain: e^lr per step
            raise OptionError(
                "lr", f"{self.lr!r}: allowed range is (0, {MAX_LR:g}] (a step of lr on the log of a gain multiplies it by e^lr)"
            )
        w = self.train_window_start
        if isinstance(w, bool) or not (isinstance(w, (int, float)) and 0 <= w < self.train_duration):
            raise OptionError("train_window_start", f"{w!r}: allowed range is [0, train_duration = {self.train_duration!r})")
        if self.train_mode not in TRAIN_MODES:
            raise OptionError("train_mode", f"{self.train_mode!r}: allowed values are {', '.join(TRAIN_MODES)}")
        if not isinstance(self.per_coordinate, bool):
            raise OptionError("per_coordinate", f"{self.per_coordinate!r}: expected true or false")
        tuned = self._check_controller()
        self.parameterisation(N_DOF)  # alpha2_low in [0, 1)
        a2 = TABLE4_ALPHA2
        if "alpha2" in tuned and not self.alpha2_low < a2:
            raise OptionError(
                "alpha2_low",
                f"{self.alpha2_low!r}: allowed range is [0, {a2}) when alpha2 is tuned (below the initial alpha2 = {a2} of Table 4)",
            )
        self.loss_config()  # the weights
        for field, build in (
            ("train", lambda: train_sim_config(self)),
            ("eval", lambda: eval_config(self.case, self.eval_duration, self.eval_dt)),
        ):
            try:
                validate_config(build())
            except BudgetError as e:  # the steps duration / dt: named by the duration
                name = f"{field}_duration"
                raise OptionError(name, f"{getattr(self, name)!r} (at {field}_dt = {getattr(self, field + '_dt')!r}): {e}") from None
            except ValueError as e:
                which = "dt" if "config.dt" in str(e) else "duration"
                name = f"{field}_{which}"
                raise OptionError(name, f"{getattr(self, name)!r}: {e}") from None
        self._check_budget()
        if self.trajectory is not None:
            try:
                load_trajectory_file(self.trajectory)
            except ValueError as e:
                raise OptionError("trajectory", str(e).removeprefix("--trajectory ")) from None
        if self.distributions is not None:
            try:
                load_distributions(self.distributions, None)
            except (ValueError, TypeError) as e:
                where = str(self.distributions)
                msg = str(e) if str(e).startswith(where) else f"{where}: {e}"  # file errors name it already
                raise OptionError("distributions", msg) from None

    def _check_budget(self):
        """The size rule of `uvms_jax.reliability.check_budget` for both batches, before anything is
        allocated: reverse-mode differentiation keeps, per training step and scenario, the
        four RK4 stages of the loop state (about 2 (26 + 20 N + 2 N^2) values each); the
        evaluation keeps per scenario about 64 such vectors (its metrics are accumulated)."""
        from uvms_jax.reliability import BudgetError, check_budget

        per = 2 * (26 + 20 * N_DOF + 2 * N_DOF * N_DOF)
        steps = self.train_duration / self.train_dt
        for field, args in (
            ("batch", (steps, 4 * steps, per, self.batch)),
            ("eval_batch", (self.eval_duration / self.eval_dt, 64, per, self.eval_batch)),
        ):
            try:
                check_budget(*args, option="budget", batch_option="batch")
            except BudgetError as e:
                name = field if str(e).startswith("batch") else ("train_duration" if field == "batch" else "eval_duration")
                raise OptionError(name, f"{getattr(self, name)!r}: {str(e).split(': ', 1)[1]}") from None

    def _check_preset(self):
        from uvms_jax.actuators import ALLOCATIONS
        from uvms_jax.presets import PRESETS

        if self.preset is not None and (not isinstance(self.preset, str) or self.preset not in PRESETS):
            raise OptionError("preset", f"{self.preset!r}: allowed values are {', '.join(sorted(PRESETS))}")
        if self.allocation is None:
            if self.preset is not None:
                object.__setattr__(self, "allocation", DEFAULT_ALLOCATION)
            return
        if self.preset is None:
            raise OptionError(
                "allocation",
                f"{self.allocation!r}: thrusters exist only with a vehicle preset; give --preset too ({', '.join(sorted(PRESETS))})",
            )
        if not isinstance(self.allocation, str) or self.allocation not in ALLOCATIONS:
            raise OptionError("allocation", f"{self.allocation!r}: allowed values are {', '.join(ALLOCATIONS)}")

    def _check_controller(self) -> tuple:
        """The tuned names, resolved against the case's law or the controller of one's own
        (loaded and checked here, its initial gains inside their domains)."""
        if self.controller is None:
            return resolve_tuned(self.tune, self.case)
        if not isinstance(self.controller, str):
            raise OptionError("controller", f"{self.controller!r}: expected MODULE:FACTORY (a string)")
        own = load_controller(self.controller)
        tuned = resolve_tuned(self.tune, own.controller)
        try:
            Parameterisation.for_controller(own.controller, own.gains, tuned).init(own.gains)
        except ValueError as e:
            raise OptionError("controller", f"{self.controller!r}: its initial gains: {e}") from None
        return tuned

    @property
    def name(self) -> str:
        """How messages name the run: ``case K``, or the controller's ``MODULE:FACTORY``."""
        return f"case {self.case}" if self.controller is None else self.controller

    @property
    def label(self) -> str:
        """The run's name in the output folder: ``"caseK"``, or ``"controller"`` for a
        controller of one's own (its folder, its ``[gains_controller]`` table)."""
        return f"case{self.case}" if self.controller is None else "controller"

    def own(self):
        """The `tuning.own.OwnController` of `controller` (None for the paper's laws)."""
        return None if self.controller is None else load_controller(self.controller)

    def parameterisation(self, n: int | None = None) -> Parameterisation:
        """The `Parameterisation` of this run for `n` coordinates (default that of Section 4);
        for a controller of one's own that of its declared gains and domains."""
        own = self.own()
        if own is not None:
            return Parameterisation.for_controller(own.controller, own.gains, resolve_tuned(self.tune, own.controller))
        n = N_DOF if n is None else n
        return Parameterisation(resolve_tuned(self.tune, self.case), n, self.alpha2_low, shared=not self.per_coordinate)

    def initial_gains(self, n: int, dtype=None):
        """The gains training starts from: Table 4's (`paper_gains`), or the factory's."""
        own = self.own()
        if own is None:
            return paper_gains(n, dtype)
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), own.gains)

    def loss_config(self) -> LossConfig:
        """The training `LossConfig`: window (train_window_start, train_duration] and weights."""
        return LossConfig(
            window=(self.train_window_start, self.train_duration),
            w_orientation=self.w_orientation,
            w_effort=self.w_effort,
            w_chatter=self.w_chatter,
        )

    def training_options(self) -> dict:
        """The options that determine the optimisation path (what a checkpoint must match):
        every field but `steps`, the evaluation's and the checkpoint period, so a run may be
        extended or re-evaluated from its checkpoint."""
        d = dataclasses.asdict(self)
        for k in RESUMABLE_CHANGES:
            d.pop(k)
        d["tune"] = list(d["tune"])
        if d["trajectory"] is None:  # Eq. (42): the options (and key) of its runs as before
            d.pop("trajectory")
        if d["preset"] is None:  # the paper's model: the options (and key) of its runs as before presets existed
            d.pop("preset"), d.pop("allocation")
        if d["controller"] is None:  # the paper's laws: the options (and key) of their runs as before
            d.pop("controller")
        return d

    def replace(self, **kw) -> TuneConfig:
        return dataclasses.replace(self, **kw)

    def training_key(self) -> str:
        """Hash of `training_options`, the checkpoint format, the package's and JAX's
        versions, the precision and the text of the distributions file."""
        import uvms_jax

        d = self.training_options()
        d["format"] = CHECKPOINT_FORMAT
        d["uvms_jax"] = uvms_jax.__version__
        d["jax"] = jax.__version__
        d["x64"] = bool(jax.config.jax_enable_x64)
        if d["distributions"] is not None:
            d["distributions"] = Path(d["distributions"]).read_text()
        if d.get("trajectory") is not None:
            d["trajectory"] = Path(d["trajectory"]).read_text()
        if d.get("controller") is not None:  # the law's own text: an edited law starts over
            d["controller_source"] = self.own().source
        return config_key(d)


def train_sim_config(tc: TuneConfig) -> SimConfig:
    """The training `SimConfig` (`TuneConfig.train_mode`; checkpointed scan; the record's
    diagnostics from the integrator's first stage, `SimConfig.record_from_stage`)."""
    return validate_config(
        SimConfig(
            case=tc.case,
            duration=float(tc.train_duration),
            dt=float(tc.train_dt),
            smooth=tc.train_mode == "smooth",
            sat_mode="paper" if tc.train_mode == "paper-sat" else "continuous",
            checkpoint=True,
            record_from_stage=True,
        )
    )


def base_scenario(tc: TuneConfig, dtype=None):
    """The scenario both batches are sampled around: Section 4's (`paper_scenario`), or the
    preset's task on its model (`uvms_jax.presets.preset_scenario`)."""
    if tc.preset is None:
        sc = paper_scenario(dtype=dtype)
    else:
        from uvms_jax.presets import preset_params, preset_scenario

        sc = preset_scenario(tc.preset, preset_params(tc.preset, dtype), dtype)
    return sc if tc.trajectory is None else with_trajectory_table(sc, load_trajectory_file(tc.trajectory))


def model_actuators(tc: TuneConfig, model_params, *, smooth: bool, dtype=None):
    """The actuator parameters of the rollouts: None (the paper's ideal inputs), or the
    preset's thrusters and joint motors (`uvms_jax.presets.preset_actuators`) with
    `tc.allocation`; `smooth` selects their soft, differentiable limits (training) or the
    hard ones (evaluation)."""
    if tc.preset is None:
        return None
    from uvms_jax.presets import preset_actuators

    return preset_actuators(tc.preset, allocation=tc.allocation, smooth=smooth, model_params=model_params, dtype=dtype)


def model_loop(tc: TuneConfig, cfg: SimConfig):
    """The closed loop of a rollout with `cfg`: None (`tuning.loss.rollout_terms` then uses
    ``paper_loop(cfg)``), or with a preset `uvms_jax.simulation.actuated_loop` (the loop of
    ``uvms-sim --preset``); with a controller of one's own, that loop with its controller."""
    own = tc.own()
    if own is None:
        return None if tc.preset is None else actuated_loop(cfg)
    pieces = Loop(controller=own.controller) if tc.preset is None else actuated_loop(cfg)
    return dataclasses.replace(pieces, controller=own.controller)


def eval_window(duration: float) -> tuple:
    """The held-out metrics window: the one rule of `uvms_jax.simulation.metrics_window`
    (Eq. 54's (10, 50] clipped to the rollout, else (duration / 5, duration])."""
    return metrics_window(float(duration))


def make_optimizer(lr: float, clip_norm: float):
    """Adam after clipping by global norm; a non-finite gradient skips the step."""
    return optax.apply_if_finite(optax.chain(optax.clip_by_global_norm(clip_norm), optax.adam(lr)), max_consecutive_errors=5)


def _np_dict(d):
    return {k: np.asarray(v) for k, v in d.items()}


#: The warning of a training run through the paper's non-smooth functions.
NON_SMOOTH_WARNING = (
    "warning: --train-mode {mode} trains through the paper's non-smooth functions (sign, sig and sat): "
    "their gradients are finite but are not those of the smoothed loss, and need not point downhill"
)
_WARNED: set = set()


def _stderr_log(quiet: bool) -> Callable:
    return lambda msg: progress.log(msg, quiet=quiet)


def tune_case(tc: TuneConfig, out_dir, *, log: Callable | None = None, callback: Callable | None = None, quiet: bool = False) -> dict:
    """Tune one case (see the module docstring); resumable.

    **Arguments:**
    - `tc`: `TuneConfig`.
    - `out_dir`: folder for the checkpoint ``checkpoint.npz`` (a labelled archive,
      `tuning.checkpoint`).
    - `log`: ``print``-like sink of the progress lines (default: standard error, nothing
      when `quiet`).
    - `callback`: optional ``callback(step, info)`` after every optimiser step (tests use it
      to interrupt a run).
    - `quiet`: no compile timer, progress bar or progress lines (warnings still go to `log`
      unless `quiet`).

    **Returns:** dict with ``gains``, ``clik`` (tuned, validated), ``init_gains``,
    ``init_clik``, ``history`` (list of per-step dicts), ``summary`` (before/after on the
    held-out batch, or None), ``window`` (its metrics window), ``terms_before``/
    ``terms_after``, ``best_step``, ``timing``.

    **Raises:** `tuning.errors.CheckpointError` for a damaged checkpoint or one made with
    other training options (`TuneConfig.training_options`); delete it to start over.
    """
    log = _stderr_log(quiet) if log is None else log
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    if tc.train_mode != "smooth" and tc.train_mode not in _WARNED:
        _WARNED.add(tc.train_mode)
        progress.log("uvms-tune: " + NON_SMOOTH_WARNING.format(mode=tc.train_mode))
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    base_sc = base_scenario(tc, dtype)
    n = base_sc.params.n_dof
    dist = load_distributions(tc.distributions)
    root = jax.random.PRNGKey(tc.seed)
    k_train, k_eval = jax.random.split(root)
    sim_cfg = train_sim_config(tc)
    param = tc.parameterisation(n)
    lc = tc.loss_config()
    init_gains = tc.initial_gains(n, dtype)
    init_clik = paper_clik_gains(dtype)
    theta0 = param.init(init_gains, init_clik, dtype)
    opt = make_optimizer(tc.lr, tc.clip_norm)
    vg = make_value_and_grad(sim_cfg, param, lc, model_loop(tc, sim_cfg))
    train_act = model_actuators(tc, base_sc.params, smooth=True, dtype=dtype)
    train_sc = sample_scenarios(k_train, tc.batch, base_sc, dist)
    key = tc.training_key()
    ck_path = out / "checkpoint.npz"
    on = "" if tc.preset is None else f" of {tc.preset} (smooth thrusters, {tc.allocation} allocation, and joint motors)"
    log(
        f"[{tc.name}] tuning {param.size} parameters ({', '.join(param.tuned)}) on {tc.batch} scenarios{on}, "
        f"{tc.train_duration:g} s at dt = {tc.train_dt:g} s ({tc.train_mode} functions), loss window ({lc.window[0]:g}, {lc.window[1]:g}] s"
    )
    ck = load_checkpoint(
        ck_path, key=key, opt_state_template=opt.init(theta0), ref_type=Terms, options=tc.training_options(), theta_template=theta0
    )
    timing = {}
    args_of = lambda th, r: (th, init_gains, init_clik, train_sc, r) + (() if train_act is None else (train_act,))
    if ck is not None:
        step = ck["step"]
        theta = {k: jnp.asarray(v, dtype) for k, v in ck["theta"].items()}
        best = {k: jnp.asarray(v, dtype) for k, v in ck["best"].items()}
        opt_state, ref, meta = ck["opt_state"], ck["ref"], ck["meta"]
        if not np.array_equal(
            np.asarray(ck["rng"]), np.asarray(jax.random.key_data(root) if jnp.issubdtype(root.dtype, jax.dtypes.prng_key) else root)
        ):
            raise CheckpointError(
                f"{ck_path}: its RNG state does not match --seed {tc.seed}; delete it or rerun with --fresh to start over"
            )
        history, best_loss, best_step = meta["history"], meta["best_loss"], meta["best_step"]
        log(f"[{tc.name}] resuming from {ck_path} at step {step}")
        if step <= tc.steps:
            with progress.compiling(f"{tc.name} training gradient", quiet=quiet) as info:
                vg.compile(*args_of(theta, ref))
            timing["compile_s"] = info["seconds"]
    else:
        step, theta, best, history, best_loss, best_step = 0, theta0, theta0, [], math.inf, -1
        opt_state = opt.init(theta0)
        unit = unit_reference(tc.batch, n, dtype)
        with progress.compiling(f"{tc.name} training gradient", quiet=quiet) as info:
            vg.compile(*args_of(theta0, unit))
        timing["compile_s"] = info["seconds"]
        t0 = time.perf_counter()
        (_, aux), _ = vg(*args_of(theta0, unit))
        ref = jax.block_until_ready(jax.tree_util.tree_map(jnp.asarray, aux["terms"]))
        timing["reference_s"] = time.perf_counter() - t0
        nd = int(np.sum(np.asarray(ref.diverged)))
        log(
            f"[{tc.name}] initial gains: RMS pos {float(np.mean(ref.pos)):.4g} m, ori {float(np.mean(ref.ori)):.4g} rad "
            f"(training batch mean), {nd} diverged ({timing['reference_s']:.1f} s)"
        )
        if nd:
            log(f"[{tc.name}] warning: {nd} training scenarios diverge with the initial gains; their normalisers are unreliable")
    t_loop = time.perf_counter()
    pbar = progress.bar(total=tc.steps, initial=min(step, tc.steps), desc=f"{tc.name} tuning", unit="step", quiet=quiet)
    report_progress(min(step, tc.steps), tc.steps, f"steps of {tc.name} (checkpointed)")
    try:
        while step <= tc.steps:
            t0 = time.perf_counter()
            (loss, aux), grads = vg(*args_of(theta, ref))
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
            final = step == tc.steps
            pbar.set_postfix(loss=f"{loss:.5f}", grad=f"{gnorm:.2e}", refresh=final)
            if final:  # the final parameters are evaluated, not updated
                rec["time_s"] = time.perf_counter() - t0
                if not history or history[-1]["step"] != step:
                    history.append(rec)
                break
            updates, opt_state = opt.update(grads, opt_state, theta)
            theta = optax.apply_updates(theta, updates)
            step += 1
            rec["time_s"] = time.perf_counter() - t0
            history.append(rec)
            pbar.update(1)
            if step % tc.checkpoint_every == 0 or step == tc.steps:
                meta = {"history": history, "best_loss": best_loss, "best_step": best_step}
                save_checkpoint(
                    ck_path,
                    key=key,
                    step=step,
                    theta=_np_dict(theta),
                    best=_np_dict(best),
                    opt_state=opt_state,
                    rng=root,
                    ref=ref,
                    meta=meta,
                    options=tc.training_options(),
                )
                report_progress(step, tc.steps, f"steps of {tc.name} (checkpointed)")
            if callback is not None:
                callback(step, rec)
    finally:
        pbar.close()
    timing["train_loop_s"] = time.perf_counter() - t_loop
    if history:
        h = history[-1]
        log(
            f"[{tc.name}] step {h['step']}/{tc.steps}: loss {h['loss']:.5f} (best {best_loss:.5f} at step {best_step}), "
            f"pos {h['pos']:.3f} ori {h['ori']:.3f} effort {h['effort']:.4f} chatter {h['chatter']:.3f} of the initial"
        )
    gains, clik = param.to_gains(best, init_gains, init_clik)
    gains = jax.tree_util.tree_map(jnp.asarray, gains)
    if tc.controller is None:
        gains = validate_gains(gains, n)
    result = {
        "case": tc.case,
        "gains": gains,
        "clik": clik,
        "init_gains": init_gains,
        "init_clik": init_clik,
        "tuned": param.tuned,
        "history": history,
        "best_step": best_step,
        "best_loss": best_loss,
        "summary": None,
        "window": None,
        "timing": timing,
    }
    if tc.eval_batch > 0:
        ecfg = eval_config(tc.case, tc.eval_duration, tc.eval_dt)
        eloop, eact = model_loop(tc, ecfg), model_actuators(tc, base_sc.params, smooth=False, dtype=dtype)
        window = eval_window(tc.eval_duration)
        eval_sc = sample_scenarios(k_eval, tc.eval_batch, base_sc, dist)
        log(
            f"[{tc.name}] held-out evaluation: {tc.eval_batch} scenarios, {tc.eval_duration:g} s at dt = {tc.eval_dt:g} s, "
            f"paper functions{'' if tc.preset is None else ', hard thruster and motor limits'}, window ({window[0]:g}, {window[1]:g}] s"
        )
        with progress.compiling(f"{tc.name} held-out evaluation", quiet=quiet) as info:
            compile_batch_terms(ecfg, eval_sc, init_gains, init_clik, window, eloop, eact)
        timing["eval_compile_s"] = info["seconds"]
        runs = {}
        with progress.bar(total=2, desc=f"{tc.name} held-out evaluation", unit="gain set", quiet=quiet) as eb:
            for name, (g, c) in (("before", (init_gains, init_clik)), ("after", (gains, clik))):
                t0 = time.perf_counter()
                runs[name] = evaluate_terms(ecfg, eval_sc, g, c, window, eloop, eact)
                timing[f"eval_{name}_s"] = time.perf_counter() - t0
                eb.update(1)
        summary = compare(runs["before"], runs["after"])
        result.update(summary=summary, window=window, terms_before=runs["before"], terms_after=runs["after"])
    timing["total_s"] = time.perf_counter() - t_start
    return result


def gains_table(result) -> dict:
    """The ``[gains_caseK]`` table of a `tune_case` result (all fields, TOML-ready)."""
    return gains_to_dict(result["gains"])
