"""Gradient-based tuning of the UVMS controller gains through the rollout.

    from tuning import Parameterisation, LossConfig, TuneConfig, tune_case

- `Parameterisation`: unconstrained pytree <-> valid `Gains` (log space, sigmoid, softplus).
- `LossConfig`, `batch_loss`, `make_value_and_grad`: the batched, differentiable loss.
- `TuneConfig`, `tune_case`: the resumable optax training loop with held-out evaluation;
  `OptionError` names a bad option, `CheckpointError` a checkpoint that cannot be resumed.
- `USED_GAINS`: the gains that act in each case (only those can be tuned).
- `uvms-tune` (`tuning.cli.main`): the command line; ``--preset`` tunes on a vehicle of
  `uvms_jax.presets` with its thrusters and joint motors in the loop, ``--controller
  MODULE:FACTORY`` a controller of one's own (`load_controller`).
"""

import uvms_jax  # noqa: F401  (first: its start-up Ctrl-C handler is in place before JAX is imported)

from .checkpoint import check_checkpoint, load_checkpoint, save_checkpoint
from .errors import CheckpointError, OptionError
from .evaluate import compare, eval_config, evaluate_terms, format_table
from .loss import (
    LossConfig,
    Terms,
    batch_loss,
    make_batch_terms,
    make_value_and_grad,
    rollout_terms,
    scenario_loss,
    unit_reference,
)
from .own import OwnController, load_controller
from .parameterisation import (
    GROUPS,
    TUNABLE,
    USED_GAINS,
    Parameterisation,
    default_tuned,
    resolve_tuned,
    theta_like,
)
from .train import TuneConfig, eval_window, make_optimizer, train_sim_config, tune_case

__all__ = [
    "GROUPS",
    "TUNABLE",
    "USED_GAINS",
    "CheckpointError",
    "LossConfig",
    "OptionError",
    "OwnController",
    "Parameterisation",
    "Terms",
    "TuneConfig",
    "batch_loss",
    "check_checkpoint",
    "compare",
    "default_tuned",
    "eval_config",
    "eval_window",
    "evaluate_terms",
    "format_table",
    "load_checkpoint",
    "load_controller",
    "make_batch_terms",
    "make_optimizer",
    "make_value_and_grad",
    "resolve_tuned",
    "rollout_terms",
    "save_checkpoint",
    "scenario_loss",
    "theta_like",
    "train_sim_config",
    "tune_case",
    "unit_reference",
]
