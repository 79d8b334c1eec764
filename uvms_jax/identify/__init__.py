"""Identification of the free-floating vehicle-manipulator from logged trials by gradient
through the prescribed-motion rollout (`uvms_jax.identify.model`; the command
``uvms-identify``, `uvms_jax.identify.cli`)."""

from .model import (
    GLOBAL_NAMES,
    LossConfig,
    ParamSpec,
    Replays,
    Windows,
    build_params,
    make_replays,
    make_windows,
    parameter_specs,
    replay,
    replay_errors,
    residuals,
    window_loss,
)

__all__ = [
    "GLOBAL_NAMES",
    "LossConfig",
    "ParamSpec",
    "Replays",
    "Windows",
    "build_params",
    "make_replays",
    "make_windows",
    "parameter_specs",
    "replay",
    "replay_errors",
    "residuals",
    "window_loss",
]
