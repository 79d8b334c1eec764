"""Gradient-based tuning of the UVMS controller gains through the rollout (issue 5).

    from tuning import Parameterisation, LossConfig, TuneConfig, tune_case

- `Parameterisation`: unconstrained pytree <-> valid `Gains` (log space, sigmoid, softplus).
- `LossConfig`, `batch_loss`, `make_value_and_grad`: the batched, differentiable loss.
- `TuneConfig`, `tune_case`: the resumable optax training loop with held-out evaluation.
- `uvms-tune` (`tuning.cli.main`): the command line.
"""

from .checkpoint import load_checkpoint, save_checkpoint
from .evaluate import compare, eval_config, evaluate_terms, format_table
from .loss import LossConfig, Terms, batch_loss, make_batch_terms, make_value_and_grad, rollout_terms, scenario_loss, unit_reference
from .parameterisation import GROUPS, TUNABLE, Parameterisation, default_tuned, resolve_tuned, theta_like
from .train import TuneConfig, eval_window, make_optimizer, train_sim_config, tune_case

__all__ = [
    "Parameterisation",
    "TUNABLE",
    "GROUPS",
    "default_tuned",
    "resolve_tuned",
    "theta_like",
    "LossConfig",
    "Terms",
    "rollout_terms",
    "scenario_loss",
    "batch_loss",
    "make_value_and_grad",
    "make_batch_terms",
    "unit_reference",
    "TuneConfig",
    "tune_case",
    "make_optimizer",
    "train_sim_config",
    "eval_window",
    "eval_config",
    "evaluate_terms",
    "compare",
    "format_table",
    "save_checkpoint",
    "load_checkpoint",
]
