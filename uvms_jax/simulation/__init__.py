"""The closed-loop simulation: the loop assembled from pieces, scenario pytrees, metrics."""

from .closed_loop import (
    Actuator,
    ActuatorRequest,
    ClosedLoop,
    Record,
    RolloutResult,
    SimState,
    body_input,
    compiled_rollout,
    ee_error,
    identity_actuator,
    init_state,
    make_rollout,
    paper_loop,
    rollout,
    sigma_min,
    simulate,
    simulate_batch,
    state_names,
    step,
    vector_field,
)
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
