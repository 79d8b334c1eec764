"""The loss curve of a tuning run (matplotlib, imported only here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_loss_curve"]


def plot_loss_curve(history: list, path, title: str = "") -> Path:
    """Plot loss and its normalised parts against the optimiser step; write a PNG atomically (a failed
    write removes its temporary file and raises `uvms_jax.files.ResultWriteError`).

    **Arguments:**
    - `history`: list of dicts with ``step``, ``loss``, ``pos``, ``ori``, ``effort``,
      ``chatter``, ``grad_norm`` (as `tuning.train.tune_case` returns).
    - `path`: PNG file; `title`: figure title.

    **Returns:** the path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    step = np.array([h["step"] for h in history])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax1.plot(step, [h["loss"] for h in history], "k-o", ms=3, label="loss")
    for key, style in (("pos", "C0-"), ("ori", "C1-"), ("effort", "C2--"), ("chatter", "C3--")):
        ax1.plot(step, [h[key] for h in history], style, label=f"{key} / initial")
    ax1.set_xlabel("optimiser step")
    ax1.set_ylabel("training loss and normalised parts")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.semilogy(step, [max(h["grad_norm"], 1e-300) for h in history], "k-")
    ax2.set_xlabel("optimiser step")
    ax2.set_ylabel("gradient norm (before clipping)")
    ax2.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    from uvms_jax.plotting import save_figure

    try:
        return save_figure(fig, path, dpi=110)  # atomic: a failed write leaves no file
    finally:
        plt.close(fig)
