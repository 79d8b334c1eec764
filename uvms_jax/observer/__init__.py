"""Extended state observers: the fixed-time ESO of Eqs. (26)-(27)."""

from .eso import ESOState, eso_dynamics, eso_init

__all__ = ["ESOState", "eso_init", "eso_dynamics"]
