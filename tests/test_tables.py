"""Tables 5-7 of Section 4 against a stored reference, and the README's claims about the
four cases (with `test_step.py`, the step halving, the tables' independent checks).

The four cases run as ``uvms-sim`` runs them by default (`uvms_jax.cli.job`: the
program of `SimConfig(case=c)` with every other field at its default, on `paper_scenario`,
`paper_gains` and `paper_clik_gains`, and `compute_metrics` over `metrics_window` of the
50 s record, the (10, 50] s window of Eq. 54). Each entry of Tables 5-7, each settling
time and each chattering index is compared with ``tests/data/tables_reference.json``
(``tests/data/README.md`` says how it is regenerated and when a change may move it).

The band, ``RTOL`` = 1e-3 relative, absorbs the rounding of another x86 CPU: the same
code's tables differ between CPUs, and with XLA's fusion emitters off, by about 1e-4
relative; a change of the model, the controller or the integrator moves entries by far
more (halving the step moves Table 5 by up to 2.5 %). A claim derived from two entries (a
ratio, a spread) inherits twice the band, and the README states each one with at least
that margin.

Module time: four compilations and 50 s rollouts (the cases at the default 2.5 ms).
"""

import json
from pathlib import Path

import numpy as np
import pytest

import uvms_jax as uv
from uvms_jax.simulation import EE_NAMES
from uvms_jax.simulation.metrics import metrics_window, settling_time
from uvms_jax.simulation.paper_values import PAPER_TABLES

pytestmark = pytest.mark.slow

REFERENCE = Path(__file__).parent / "data" / "tables_reference.json"
#: Relative band of every stored entry (see the module docstring).
RTOL = 1e-3
CASES = (1, 2, 3, 4)
DEFAULT = uv.SimConfig()
#: The settling band of `compute_metrics` (m, rad) and the README's statement.
BAND = 0.01
#: Relative perturbation of the end-effector error near the band that a settling time is
#: held against: rounding moves the error sample by sample far more than the RMS entries
#: (XLA's fusion emitters off, which moves the rounding as another CPU would, moved case
#: 3's E_y by 1.4e-3 of the band at one sample near it), so 5e-3.
SETTLE_EPS = 5e-3
#: Slack of comparisons between sample times (multiples of record_dt in floating point).
T_EPS = 1e-9


def _names(table, n_dof=10):
    if table == "table5":
        return [f"E_{k}" for k in EE_NAMES]
    return [f"E_{'tau' if table == 'table6' else 'd'}{j + 1}" for j in range(n_dof)]


@pytest.fixture(scope="module")
def reference():
    return json.loads(REFERENCE.read_text())


def _run(paper, case):
    sc, g, c = paper
    cfg = uv.SimConfig(case=case)  # uvms-sim's configuration of the case, every field at its default
    res = uv.simulate(cfg, sc, g, c)
    assert not bool(res.diverged), (case, float(res.fail_time))
    m = uv.compute_metrics(res.record, window=metrics_window(cfg.duration))
    out = {k: np.asarray(v) for k, v in m._asdict().items()}
    out["t"], out["e_E"] = np.asarray(res.record.t), np.asarray(res.record.e_E)
    return out


@pytest.fixture(scope="module")
def runs(paper):
    """The four cases with the defaults (dt = 2.5 ms): metrics and the end-effector error."""
    return {case: _run(paper, case) for case in CASES}


def _tables(run):
    return {"table5": run["E_ee"], "table6": run["E_tau"], "table7": run["E_d"]}


def test_reference_is_the_default_job(reference):
    """The stored reference was made by the job the tests run: when a default changes, the
    reference must be regenerated (tests/data/README.md), not compared across settings."""
    h = reference["header"]
    assert (h["duration"], h["dt"], h["record_dt"], h["precision"]) == (DEFAULT.duration, DEFAULT.dt, DEFAULT.record_dt, "float64"), h
    assert tuple(h["window"]) == metrics_window(DEFAULT.duration) == (10.0, 50.0), h
    for key in ("table5", "table6", "table7", "settling_time", "chattering"):
        assert list(reference[key]) == [f"case{c}" for c in CASES], key


def test_tables_5_to_7_match_the_reference(runs, reference):
    """Every entry of Tables 5-7 of the four cases within RTOL of the stored one."""
    bad = []
    for case in CASES:
        for table, values in _tables(runs[case]).items():
            ref = reference[table][f"case{case}"]
            assert list(ref) == _names(table), (table, list(ref))
            for name, v in zip(_names(table), values):
                rel = abs(float(v) / ref[name] - 1.0)
                if not rel <= RTOL:
                    bad.append(f"case {case} {table} {name}: {float(v):.6g} vs stored {ref[name]:.6g} ({rel:.2e} relative)")
    assert not bad, f"{len(bad)} entries outside {RTOL:g} relative (regenerate only with a reason, tests/data/README.md):\n" + "\n".join(
        bad
    )


def _settling_bracket(run, eps=SETTLE_EPS):
    """The settling times any record within `eps` x BAND of this one (sample by sample,
    near the band) can have: the band widened by eps settles no later, narrowed by eps no
    earlier (settling time is monotone in the band). Returns (earliest, latest), (6,) each."""
    t, e = run["t"], run["e_E"]
    return (np.asarray(settling_time(t, e, BAND * (1 + eps))), np.asarray(settling_time(t, e, BAND * (1 - eps))))


def _within(value, lo, hi):
    return lo - T_EPS <= value <= hi + T_EPS


def test_settling_times(runs, reference):
    """The settling times (+-0.01 m, rad) of the stored reference and of the README.

    A settling time is the first sample time (the record every 0.05 s) after which the
    error stays in the band, so rounding that moves an error across the band edge moves it
    by one sample, or by more when it removes or adds a late excursion. The tolerance is
    therefore not a time but the band: a value is held when it lies between the settling
    times of this run's error in the band widened and narrowed by SETTLE_EPS (any record
    whose error differs from this one's by less than SETTLE_EPS x 0.01 settles in between:
    the settling time is monotone in the band). Here that is the sample itself or a
    neighbour."""
    lo, hi = {}, {}
    for case in CASES:
        lo[case], hi[case] = _settling_bracket(runs[case])
        t_now = runs[case]["settling"]
        ref = reference["settling_time"][f"case{case}"]
        for k, name in enumerate(EE_NAMES):
            stored = ref[f"t_{name}"]
            stored = np.inf if stored is None else stored
            assert _within(stored, lo[case][k], hi[case][k]), (case, name, stored, t_now[k], lo[case][k], hi[case][k])
    # README: case 4 at 4.8, 5.1, 4.25 s (x, y, z) and 1.65, 4.0, 5.65 s (phi, theta, psi)
    for k, v in enumerate((4.8, 5.1, 4.25, 1.65, 4.0, 5.65)):
        assert _within(v, lo[4][k], hi[4][k]), (EE_NAMES[k], v, lo[4][k], hi[4][k])
    # README: cases 2 and 3 at 3.5-7.3 s except pitch (36.2 s) and case 3's roll (14.35 s)
    theta, phi = EE_NAMES.index("theta"), EE_NAMES.index("phi")
    for case in (2, 3):
        assert _within(36.2, lo[case][theta], hi[case][theta]), (case, lo[case][theta], hi[case][theta])
        for k in range(6):
            if k == theta or (case, k) == (3, phi):
                continue
            assert 3.5 - T_EPS <= lo[case][k] and hi[case][k] <= 7.3 + T_EPS, (case, EE_NAMES[k], lo[case][k], hi[case][k])
    assert _within(14.35, lo[3][phi], hi[3][phi]), (lo[3][phi], hi[3][phi])
    # README: case 1 never stays inside on any axis, even in the widened band
    assert np.all(np.isinf(lo[1])), lo[1]


def test_chattering_indices(runs, reference):
    """Each input's chattering index (total variation per second over the window) within
    RTOL of the stored one; the README's sums (156.5, 131.2, 48.1, 48.0 for cases 1-4),
    printed to 0.1, within half a unit of that digit plus the band."""
    readme = {1: 156.5, 2: 131.2, 3: 48.1, 4: 48.0}
    for case in CASES:
        tv = runs[case]["chattering"]
        ref = reference["chattering"][f"case{case}"]
        stored = np.asarray([ref[f"TV_tau{j + 1}"] for j in range(len(tv))])
        np.testing.assert_allclose(tv, stored, rtol=RTOL, atol=0, err_msg=f"case {case}")
        total = float(tv.sum())
        assert abs(total - readme[case]) <= 0.05 + RTOL * total, (case, total)


def test_what_reproduces(runs):
    """The README's "What reproduces and what does not", each at the bound it states; a
    ratio or spread of entries that may each move by RTOL may move by 2 RTOL, and every
    bound clears the measured value by more than that."""
    E = {c: runs[c]["E_ee"] for c in CASES}
    # Case 1 is 7.8-37x cases 2-3 and 110-490x case 4 in every Table 5 entry.
    r23 = np.concatenate([E[1] / E[2], E[1] / E[3]])
    r4 = E[1] / E[4]
    assert 7.8 <= r23.min() and r23.max() <= 37.0, r23
    assert 110.0 <= r4.min() and r4.max() <= 490.0, r4
    # ... against the paper's 7.8-306x (its printed values: no band).
    P = {c: np.asarray([PAPER_TABLES["table5"][f"case{c}"][f"E_{k}"] for k in EE_NAMES], float) for c in CASES}
    rp = np.concatenate([P[1] / P[c] for c in (2, 3, 4)])
    assert (round(rp.min(), 1), round(rp.max())) == (7.8, 306), rp
    # Absolute magnitudes: cases 1-3 are 2.2-60x the paper's Table 5; case 4's position errors
    # 0.07-0.12 x 1e-3 m (the paper's 0.007-0.35), its orientation errors 6.5-14x the paper's.
    ours_paper = np.concatenate([E[c] / P[c] for c in (1, 2, 3)])
    assert 2.15 <= ours_paper.min() and ours_paper.max() < 60.5, ours_paper
    assert 0.065 <= 1e3 * E[4][:3].min() and 1e3 * E[4][:3].max() < 0.125, E[4][:3]
    assert (round(1e3 * P[4][:3].min(), 3), round(1e3 * P[4][:3].max(), 2)) == (0.007, 0.35)
    r_o = E[4][3:] / P[4][3:]
    assert 6.45 <= r_o.min() and r_o.max() < 14.5, r_o
    # Table 7: ours 29-108 x 1e-3 against the paper's 0.14-6.3 x 1e-3.
    T7 = np.stack([runs[c]["E_d"] for c in CASES]) * 1e3
    assert 28.5 <= T7.min() and T7.max() < 108.5, T7
    p7 = [v for c in CASES for v in PAPER_TABLES["table7"][f"case{c}"].values() if v is not None]
    assert (round(1e3 * min(p7), 2), round(1e3 * max(p7), 1)) == (0.14, 6.3)
    # Case 4 has the smallest entry of each column, orientation and position.
    for k, name in enumerate(EE_NAMES):
        others = min(E[c][k] for c in (1, 2, 3))
        assert E[4][k] * (1 + 2 * RTOL) < others, (name, E[4][k], others)
    # ... its orientation errors printed as 0.27, 0.41, 0.22 x 1e-3 rad (half a unit of the last digit)
    for v, k in zip((0.27, 0.41, 0.22), (3, 4, 5)):
        assert abs(1e3 * E[4][k] - v) <= 0.005 + RTOL * v, (EE_NAMES[k], 1e3 * E[4][k])
    # ... while the paper has case 2 ahead in E_x and case 3 in E_y.
    paper = {c: PAPER_TABLES["table5"][f"case{c}"] for c in CASES}
    assert min(CASES, key=lambda c: paper[c]["E_x"]) == 2 and min(CASES, key=lambda c: paper[c]["E_y"]) == 3
    # Chattering: 48 for cases 3 and 4 (within 0.5 % of each other), 131-157 for cases 1-2.
    tv = {c: float(runs[c]["chattering"].sum()) for c in CASES}
    assert all(47.5 <= tv[c] < 48.5 for c in (3, 4)), tv
    assert abs(tv[3] / tv[4] - 1.0) <= 0.005, tv
    assert all(130.5 <= tv[c] < 157.5 for c in (1, 2)), tv
    # Average control efforts: heave 376.6-377.0 N within 0.3 %; E_tau1-8 within 2.5 %;
    # the two smallest joint torques (E_tau9, E_tau10) up to 30 %.
    T6 = np.stack([runs[c]["E_tau"] for c in CASES])
    spread = T6.max(0) / T6.min(0) - 1.0
    heave = T6[:, 2]
    assert 376.55 - RTOL * 377 <= heave.min() and heave.max() <= 377.05 + RTOL * 377, heave
    assert spread[2] <= 0.003, spread[2]
    assert spread[:8].max() <= 0.025, spread[:8]
    assert spread[8:].max() <= 0.30, spread[8:]
