"""The scripts of ``examples/``, each run through its ``main(argv)`` at a short horizon, and
what each one demonstrates checked against an independent computation:

- own controller: the gradient through the rollout against central differences at two
  step sizes (the error bound is their disagreement, the truncation of the larger);
- own pieces (observer, actuator, integrator): vmap against one rollout per gain, the
  gradient against central differences;
- Monte Carlo: the factors inside their interval, the controller's model untouched, the
  plants different;
- tuning a controller of one's own: Adam lowers the loss it reports;
- BlueROV2 preset: every peak thrust within the thrusters' limits;
- diffrax: its solve of the package's vector field with the classical RK4 tableau against
  the built-in RK4 to 1e-10 of the state's scale.
"""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

import uvms_jax as uv

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"examples_{name}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


TESTED = ("own_controller", "own_pieces", "monte_carlo", "tune_own_controller", "bluerov2_preset", "diffrax_adapter")
#: Examples run by the test file of their subject (waypoint_trajectory: tests/test_trajectories.py).
TESTED_ELSEWHERE = ("waypoint_trajectory",)


def test_every_example_is_run_here():
    assert sorted(p.stem for p in EXAMPLES.glob("*.py")) == sorted(TESTED + TESTED_ELSEWHERE)


@pytest.mark.slow
def test_own_pieces_vmapped_and_differentiated(capsys):
    """A user's controller with its own observer, actuator stage and integrator: the vmapped
    losses equal one rollout per gain to 1e-10 (the members run the same program); the
    gradient matches central differences within their error estimate; the pieces act (the
    lag delivers nothing at t = 0, the observer's estimate leaves zero)."""
    from conftest import assert_matches_central_difference, central_difference

    mod = load("own_pieces")
    out = mod.main(["--duration", "0.5", "--dt", "0.01"])
    assert "d loss / d kp" in capsys.readouterr().out
    loss = out["loss"]
    for kp, v in zip((9.0, 16.0, 25.0), np.asarray(out["values"])):
        assert float(v) == pytest.approx(float(loss(kp)), rel=1e-10, abs=0)
    cd = central_difference(lambda kp: float(loss(float(kp))), np.float64(16.0), [np.ones(())], 1e-2, noise_ulps=2.0**10)
    assert_matches_central_difference("d loss / d kp", np.asarray(out["grads"])[1:2], cd)
    one = np.ones(10)
    g = mod.Gains(16.0 * one, 8.0 * one, 40.0 * one, 400.0 * one)
    rec = uv.simulate(out["loop"], uv.LoopParams(out["scenario"], g, uv.paper_clik_gains(), np.asarray(0.02))).record
    assert np.all(np.asarray(rec.tau_zeta[0]) == 0) and np.any(np.asarray(rec.tau_zeta[-1]) != 0)
    assert np.all(np.asarray(rec.aux["d_hat"][0]) == 0) and np.any(np.asarray(rec.aux["d_hat"][-1]) != 0)


@pytest.mark.slow
def test_own_controller_vmapped_and_differentiated(capsys):
    # the loop of test_closed_loop and the README (1 s at 10 ms): the same programs, shared
    # through the compilation cache
    out = load("own_controller").main(["--duration", "1.0", "--dt", "0.01"])
    assert "d loss / d scale" in capsys.readouterr().out
    values = np.asarray(out["values"])
    assert values.shape == (3,) and np.all(np.isfinite(values))
    assert float(out["value"]) == pytest.approx(float(values[1]), rel=1e-10)  # the vmapped member at scale 1
    # central differences at h and 2h: their disagreement bounds the truncation of the
    # one at h (O(h^2), a quarter of the one at 2h) plus rounding
    loss, h = out["loss"], out["h"]
    d1 = (loss(1.0 + h) - loss(1.0 - h)) / (2 * h)
    d2 = (loss(1.0 + 2 * h) - loss(1.0 - 2 * h)) / (4 * h)
    bound = abs(float(d1 - d2)) + 1e-10 * abs(float(loss(1.0))) / h
    assert abs(float(out["grad"]) - float(d1)) <= bound + 1e-12, (float(out["grad"]), float(d1), bound)


@pytest.mark.slow
def test_monte_carlo_over_model_parameters(capsys):
    mod = load("monte_carlo")
    out = mod.main(["--n", "2", "--spread", "0.3", "--duration", "0.2", "--dt", "0.01"])
    assert "diverged: 0 of 2" in capsys.readouterr().out
    f = np.asarray(out["factors"])
    assert f.shape == (2, len(mod.VARIED)) and np.all((f >= 0.7) & (f <= 1.3))
    sc, base = out["scenarios"], uv.paper_scenario()
    # the controller's model is the nominal one for every member; the plants carry the factors
    np.testing.assert_array_equal(np.asarray(sc.params.vehicle.mass), np.full(2, float(base.params.vehicle.mass)))
    np.testing.assert_allclose(np.asarray(sc.plant_params.vehicle.mass), f[:, 0] * float(base.plant_params.vehicle.mass), rtol=1e-15)
    e = np.asarray(out["metrics"].E_ee)
    assert e.shape == (2, 6) and np.all(np.isfinite(e)) and not np.array_equal(e[0], e[1])


@pytest.mark.slow
def test_tuning_a_controller_of_ones_own(capsys):
    out = load("tune_own_controller").main(["--steps", "2", "--lr", "0.1", "--duration", "0.2", "--dt", "0.01"])
    assert "loss" in capsys.readouterr().out
    assert len(out["losses"]) == 2 and all(math.isfinite(v) for v in out["losses"])
    assert out["final"] < out["losses"][0]


@pytest.mark.slow
def test_bluerov2_preset_with_thrusters(capsys):
    out = load("bluerov2_preset").main(["--duration", "0.2", "--dt", "0.005"])
    assert "diverged: False" in capsys.readouterr().out
    assert out["params"].n_dof == 10 and len(out["params"].vehicle_dofs) == 6
    th = out["actuator_params"].thrusters
    peaks = np.array([float(v) for k, (v, _) in out["actuators"].items() if k.startswith("thrusters.peak_thrust.")])
    limit = np.maximum(np.asarray(th.thrust_max), -np.asarray(th.thrust_min))  # |thrust| allowed, per thruster
    assert peaks.size == 8 and np.all(peaks <= limit * (1 + 1e-12)), (peaks, limit)


@pytest.mark.slow
def test_diffrax_matches_the_builtin_rk4(capsys):
    pytest.importorskip("diffrax", reason='diffrax is not installed (pip install -e ".[diffrax]")')
    out = load("diffrax_adapter").main(["--duration", "0.1", "--dt", "0.0025"])
    assert "largest difference" in capsys.readouterr().out
    assert out["steps"] == 40
    assert out["max_abs_diff"] <= 1e-10 * out["scale"]
    # the comparison is of two moved states, not of two copies of the initial one
    moved = np.max(np.abs(np.asarray(out["builtin"].zeta) - np.asarray(out["y0"].zeta)))
    assert moved > 1e3 * out["max_abs_diff"] and np.all(np.isfinite(np.asarray(out["diffrax"].zeta)))
