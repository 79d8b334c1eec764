"""Monte Carlo robustness sweeps and gain grids of the UVMS controllers.

    from sweeps import load_distributions, sample_scenarios, batched_rollout, run_sweep, load_sweep

- `SweepDistributions` / `load_distributions`: how the plant, the current, the disturbance,
  the initial state and the measurement noise vary (defaults: ``sweeps/default.toml``).
  Keys that name a tree path (``"plant.vehicle.mass" = [150, 210]``, ``"model.<path>"``,
  ``"model+plant.<path>"``; `sweeps.paths`) vary any leaf of the model or of the plant.
- `sample_scenarios(key, n, base_scenario, dist)`: a batched `Scenario`, pure JAX.
- `batched_rollout(cfg, scenarios, gains, clik, *, in_axes=(0, None, None), mesh=None)`:
  one compiled vmapped (optionally sharded) rollout returning per-member `Metrics`,
  `Health` and the actuator metrics (with a preset's thrusters); scenarios, gains or both
  batched.
- `stack_gains(list_of_Gains)`, `gain_grid(base, {"rho1": values, ...})`: batched gains.
- `run_sweep(...)`: N scenarios (x a gain grid) x cases in resumable chunks, with tables
  and figures (the ``uvms-sweep`` command); `merge_sweeps` joins the parts of a sweep
  split over processes; `load_sweep(folder)` reads the results back with names and units.
"""

import uvms_jax  # noqa: F401  (first: its start-up Ctrl-C handler is in place before JAX is imported)

from .batch import (
    SCENARIO_AXES,
    Health,
    SweepMetrics,
    batch_mesh,
    batched_rollout,
    sweep_window,
)
from .grid import GAIN_NAMES, gain_grid, parse_grid_spec, stack_gains
from .run import (
    FAST_COMPILE_OPTIONS,
    Sweep,
    SweepConflict,
    SweepResults,
    diverged_members,
    load_sweep,
    merge_sweeps,
    metric_columns,
    run_sweep,
    summarize,
)
from .sampling import (
    PathDistribution,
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
    "FAST_COMPILE_OPTIONS",
    "GAIN_NAMES",
    "SCENARIO_AXES",
    "Health",
    "PathDistribution",
    "ScenarioFactors",
    "Sweep",
    "SweepConflict",
    "SweepDistributions",
    "SweepResults",
    "apply_factors",
    "batch_mesh",
    "batched_rollout",
    "SweepMetrics",
    "distributions_from_dict",
    "diverged_members",
    "factor_columns",
    "gain_grid",
    "load_distributions",
    "load_sweep",
    "merge_sweeps",
    "metric_columns",
    "parse_grid_spec",
    "run_sweep",
    "sample_factors",
    "sample_scenarios",
    "sample_with_factors",
    "stack_gains",
    "summarize",
    "sweep_window",
    "validate_distributions",
]
