"""Monte Carlo robustness sweeps of the UVMS controllers (GitHub issue 4).

    from sweeps import load_distributions, sample_scenarios, batched_rollout, run_sweep

- `SweepDistributions` / `load_distributions`: how the plant, the current, the disturbance,
  the initial state and the measurement noise vary (defaults: ``sweeps/default.toml``).
- `sample_scenarios(key, n, base_scenario, dist)`: a batched `Scenario`, pure JAX.
- `batched_rollout(cfg, scenarios, gains, clik, *, mesh=None)`: one compiled vmapped
  (optionally sharded) rollout returning per-scenario `Metrics` and `Health`.
- `run_sweep(...)`: N scenarios x cases in resumable chunks, with tables and figures
  (the ``uvms-sweep`` command).
"""

from .batch import Health, batch_mesh, batched_rollout, compiled_batched_rollout, sweep_window
from .run import FAST_COMPILE_OPTIONS, Sweep, metric_columns, run_sweep, summarize
from .sampling import (
    ScenarioFactors,
    SweepDistributions,
    apply_factors,
    distributions_from_dict,
    factor_columns,
    load_distributions,
    sample_factors,
    sample_scenarios,
    sample_with_factors,
    validate_distributions,
)

__all__ = [
    "SweepDistributions",
    "ScenarioFactors",
    "load_distributions",
    "distributions_from_dict",
    "validate_distributions",
    "sample_factors",
    "apply_factors",
    "sample_scenarios",
    "sample_with_factors",
    "factor_columns",
    "Health",
    "batched_rollout",
    "compiled_batched_rollout",
    "batch_mesh",
    "sweep_window",
    "Sweep",
    "run_sweep",
    "summarize",
    "metric_columns",
    "FAST_COMPILE_OPTIONS",
]
