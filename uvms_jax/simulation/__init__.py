"""The closed-loop simulation: the loop assembled from pieces, scenario pytrees, metrics."""

from .closed_loop import (
    Actuator,
    ActuatorRequest,
    Loop,
    LoopParams,
    LoopState,
    batch_size,
    body_input,
    compile_simulate,
    ee_error,
    identity_actuator,
    init,
    loop_state_names,
    paper_loop,
    sigma_min,
    simulate,
    step,
)
from .compat import (
    ClosedLoop,
    actuated_loop,
    compiled_rollout,
    control_period,
    init_state,
    make_rollout,
    rollout,
    simulate_batch,
    vector_field,
)
from .metrics import (
    EE_NAMES,
    TABLE_WINDOW,
    Metrics,
    chattering_index,
    check_window,
    compute_metrics,
    metrics_window,
    record_field,
    rms_window,
    settling_time,
    window_mask,
)
from .scenario import (
    CONTROL_RATE_RANGE,
    DisturbanceParams,
    Scenario,
    SimConfig,
    external_disturbance,
    paper_disturbance,
    paper_scenario,
    start_on_trajectory,
    validate_config,
    validate_scenario,
    with_trajectory_table,
)
from .state import DigitalState, Hold, Record, RolloutResult, SensorBuffer, SimState, state_names
