"""The errors of the tuning package that a user can act on.

- `OptionError`: a bad value of one option of `tuning.train.TuneConfig` (and so of
  ``uvms-tune``); it carries the field's name, so the command can name its flag
  (``alpha2_low`` -> ``--alpha2-low``).
- `CheckpointError`: a checkpoint that cannot be resumed (damaged, or made with other
  options); the message says what to do.
"""

from __future__ import annotations

__all__ = ["CheckpointError", "OptionError", "option_flag"]


class OptionError(ValueError):
    """A bad option value: ``str(e)`` is ``"FIELD = DETAIL"``.

    **Arguments:** `field`: the `TuneConfig` field (e.g. ``"w_effort"``); `detail`: the value
    and the allowed range, e.g. ``"-1.0: allowed range is [0, inf)"``.
    """

    def __init__(self, field: str, detail: str):
        super().__init__(f"{field} = {detail}")
        self.field = field
        self.detail = detail


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed; the message names the file and what to do."""


def option_flag(field: str) -> str:
    """The ``uvms-tune`` flag of a `TuneConfig` field (``"alpha2_low"`` -> ``"--alpha2-low"``)."""
    return "--" + field.replace("_", "-")
