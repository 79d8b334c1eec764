"""Extended state observers: the fixed-time ESO of Eqs. (26)-(27)."""

from .eso import ESOState, Observer, eso_dynamics, eso_init, fixed_time_eso

__all__ = ["ESOState", "Observer", "eso_init", "eso_dynamics", "fixed_time_eso"]
