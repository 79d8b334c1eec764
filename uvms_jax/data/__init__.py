"""Measured data: logs of a real vehicle (`uvms_jax.data.logs`) and the shipped subset of the
Hinsdale 2023 trials (`HINSDALE_DIR`, see its README and LICENSE)."""

from importlib import resources

from .logs import (
    EmptyLogError,
    JointMap,
    LogError,
    MissingColumnError,
    MissingFileError,
    NonMonotonicTimeError,
    Trial,
    TrialTooShortError,
    euler_zyx,
    list_trials,
    load_trial,
    load_trials,
    read_log,
    trajectory_id,
)


def hinsdale_dir():
    """The folder of the shipped Hinsdale 2023 subset (a path)."""
    return resources.files(__package__).joinpath("hinsdale2023")
