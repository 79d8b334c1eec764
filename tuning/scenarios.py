"""Training and held-out scenarios: the Monte Carlo sampler of `sweeps`.

`sample_scenarios(key, n, base_scenario, dist)` and `load_distributions(path=None)` are
those of `sweeps.sampling` (defaults ``sweeps/default.toml``: the true plant, the current,
the disturbance and the initial state vary; the controller's nominal model does not).
Training and evaluation draw from two independent keys split from one seed, so the
held-out batch shares no scenario with the training batch.
"""

from __future__ import annotations

from sweeps.sampling import SweepDistributions, load_distributions, sample_scenarios

__all__ = ["SweepDistributions", "load_distributions", "sample_scenarios"]
