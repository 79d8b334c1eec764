"""The integration step of the paper's simulation: halving it moves Table 5 by little.

The README states that halving the default RK4 step (2.5 ms) changes every Table 5 entry
by at most 2.5 %, case 3's E_y being the largest change. This test runs case 3, the most
sensitive case, over the full 50 s at both steps (`benchmarks/step_check.py` does all four
cases).
"""

import numpy as np
import pytest

import uvms_jax as uv


@pytest.mark.slow
def test_halving_the_step_moves_table5_by_at_most_2_5_percent(paper):
    sc, g, c = paper
    E = {}
    for dt in (0.0025, 0.00125):
        res = uv.simulate(uv.SimConfig(case=3, dt=dt), sc, g, c)
        assert not bool(res.diverged)
        E[dt] = np.asarray(uv.compute_metrics(res.record).E_ee)
    rel = np.abs(E[0.00125] / E[0.0025] - 1.0)
    assert rel.max() <= 0.025, dict(zip(uv.simulation.EE_NAMES, rel))
    assert int(np.argmax(rel)) == 1  # E_y, as the README says
    assert rel.max() > 1e-4  # the two runs differ: the check is not vacuous
