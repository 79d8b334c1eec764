"""The integration step of the paper's simulation: halving it moves Table 5 by little.

The README states that halving the default RK4 step (2.5 ms to 1.25 ms) changes every
Table 5 entry by less than 3 %, the most case 3's E_y, every other entry by less than
1.1 %. This test runs the four cases over the full 50 s at 1.25 ms and compares their
Table 5 with the default step's, the stored reference of `test_tables.py` (which checks
that the default step still gives it, within RTOL). `benchmarks/step_check.py` runs both
steps and prints every change.

Module time: four compilations and 50 s rollouts at 1.25 ms.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import uvms_jax as uv
from uvms_jax.simulation import EE_NAMES
from uvms_jax.simulation.metrics import metrics_window

REFERENCE = Path(__file__).parent / "data" / "tables_reference.json"
#: The stored entries' band (`test_tables.RTOL`): the default step's Table 5 on this CPU
#: lies within it of the stored one, the half step's rounding is of the same size.
RTOL = 1e-3
CASES = (1, 2, 3, 4)


@pytest.mark.slow
def test_halving_the_step_moves_table5_by_less_than_3_percent(paper):
    """Every Table 5 entry of the four cases at dt / 2 against dt: the change is the RK4
    truncation error of the default step (plus the sign terms' switching at another step).
    The bounds are the README's: each clears the measured change by more than the 2 RTOL
    (the stored entry's band and the half step's rounding) the comparison can carry."""
    ref = json.loads(REFERENCE.read_text())
    h = ref["header"]
    assert (h["duration"], h["dt"], tuple(h["window"])) == (50.0, uv.SimConfig().dt, metrics_window(50.0)), h
    sc, g, c = paper
    change = {}
    for case in CASES:
        cfg = dataclasses.replace(uv.SimConfig(case=case), dt=uv.SimConfig().dt / 2)
        res = uv.simulate(cfg, sc, g, c)
        assert not bool(res.diverged), (case, float(res.fail_time))
        E = np.asarray(uv.compute_metrics(res.record, window=metrics_window(cfg.duration)).E_ee)
        for name, v in zip(EE_NAMES, E):
            change[f"case {case} E_{name}"] = abs(float(v) / ref["table5"][f"case{case}"][f"E_{name}"] - 1.0)
    largest = max(change, key=change.get)
    assert change[largest] < 0.03, change
    assert largest == "case 3 E_y", change
    assert all(v < 0.011 for k, v in change.items() if k != largest), change
    # The largest change is truncation, far beyond the band: the check is not vacuous.
    assert change[largest] > 10 * RTOL, change
