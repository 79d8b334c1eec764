"""Process-level settings made by entry points (never on ``import uvms_jax``)."""

from __future__ import annotations


def enable_precision(precision: str = "float64") -> None:
    """Enable float64 in JAX for ``"float64"`` (entry points and tests call this)."""
    import jax

    if precision not in ("float64", "float32"):
        raise ValueError(f"precision = {precision!r}: allowed values are ('float64', 'float32')")
    jax.config.update("jax_enable_x64", precision == "float64")
