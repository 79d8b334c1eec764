"""The closed-loop simulation of Section 4: scenario pytrees, the rollout and metrics."""

from .rollout import Record, RolloutResult, SimState, body_input, closed_loop_rhs, ee_error, make_rollout, rollout, state_names
from .scenario import (
    DisturbanceParams,
    Scenario,
    SimConfig,
    external_disturbance,
    paper_disturbance,
    paper_scenario,
    validate_config,
    validate_scenario,
)
from .metrics import EE_NAMES, TABLE_WINDOW, Metrics, chattering_index, compute_metrics, rms_window, settling_time
