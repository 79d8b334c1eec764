"""The loop as a static `Loop` and its data (`LoopParams`): `init`/`step` against `simulate`,
the continuous and the digital loop from the one step (`_advance`), an external action
against an independent RK4 step of `forward_dynamics`, and the errors of each bad input."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_trees_close

import uvms_jax as uv
from uvms_jax.simulation.scenario import external_disturbance

# The steps of `step` and of `simulate` are compiled as two programs: equal to float64
# rounding, grown over a few steps (about 1e3 ulps of the state's scale).
ROUNDING = 1e3 * np.finfo(np.float64).eps


@pytest.fixture(scope="module")
def world():
    sc = uv.paper_scenario()
    return sc, uv.paper_gains(sc.params.n_dof), uv.paper_clik_gains()


def _steps(loop, params, n):
    state = uv.init(loop, params)
    for _ in range(n):
        state = uv.step(loop, params, state)
    return state


@pytest.mark.parametrize("control_rate", [None, 100.0])
def test_step_is_simulate(world, control_rate):
    """``init`` then ``step`` k times reaches the state `simulate` records at t = k dt (k = 20), for
    the continuous loop and the digital one (both are `_advance`, one function)."""
    sc, g, ck = world
    loop = uv.paper_loop(4, duration=0.1, dt=0.0025, record_dt=0.05, control_rate=control_rate)
    params = uv.LoopParams(sc, g, ck)
    rec = uv.simulate(loop, params).record
    state = _steps(loop, params, 20)  # t = 0.05 s, the record's sample 1
    assert int(state.i) == 20
    for name in ("zeta", "zeta_dot", "zeta_r"):
        a, b = np.asarray(getattr(state.x, name)), np.asarray(getattr(rec, name)[1])
        np.testing.assert_allclose(a, b, rtol=ROUNDING, atol=ROUNDING * np.abs(b).max(), err_msg=name)
    # the digital loop holds its command over the period: the recorded tau_zeta is the held sample
    if control_rate is not None:
        np.testing.assert_allclose(np.asarray(state.x.hold.zeta_m), np.asarray(state.x.zeta), rtol=ROUNDING, atol=ROUNDING)


def test_config_form_is_loop_form(world):
    """``simulate(cfg, scenario, gains, clik)`` runs the program of
    ``simulate(paper_loop(cfg.case, ...), LoopParams(...))``: bitwise the same record."""
    sc, g, ck = world
    cfg = uv.SimConfig(case=3, duration=0.2, dt=0.01)
    old = uv.simulate(cfg, sc, g, ck)
    new = uv.simulate(uv.paper_loop(3, duration=0.2, dt=0.01), uv.LoopParams(sc, g, ck))
    assert_trees_close(old, new, rtol=0.0, atol=0.0)
    assert uv.paper_loop(cfg) == uv.Loop.from_config(cfg)
    assert uv.Loop.from_config(cfg).config() == dataclasses.replace(cfg, case=4)


def test_action_steps_the_plant(world):
    """A loop without a controller steps the plant under an external action, held over the
    step: one RK4 step of ``forward_dynamics`` on the plant (with the scenario's
    disturbance, tau_zeta,d = -M_hat d_zeta) gives the same state."""
    sc, _, _ = world
    loop = uv.Loop(dt=0.01, evaluation="jacobian")
    params = uv.LoopParams(sc)
    state = uv.init(loop, params)
    action = jnp.linspace(-20.0, 20.0, sc.params.n_dof)
    new = uv.step(loop, params, state, action)

    def f(t, z, zd):
        tau = action + uv.mass_matrix(sc.params, z) @ external_disturbance(sc.disturbance, t)
        return zd, uv.forward_dynamics(sc.plant_params, z, zd, tau)

    h, z, zd = 0.01, jnp.asarray(sc.zeta0), jnp.asarray(sc.zeta_dot0)
    k1 = f(0.0, z, zd)
    k2 = f(h / 2, z + h / 2 * k1[0], zd + h / 2 * k1[1])
    k3 = f(h / 2, z + h / 2 * k2[0], zd + h / 2 * k2[1])
    k4 = f(h, z + h * k3[0], zd + h * k3[1])
    z1 = z + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
    zd1 = zd + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    assert int(new.i) == 1
    np.testing.assert_allclose(np.asarray(new.x.zeta), np.asarray(z1), rtol=ROUNDING, atol=ROUNDING)
    np.testing.assert_allclose(np.asarray(new.x.zeta_dot), np.asarray(zd1), rtol=ROUNDING, atol=ROUNDING)
    # differentiable in the action: a nonzero Jacobian of the new velocity
    J = jax.jacobian(lambda a: uv.step(loop, params, state, a).x.zeta_dot)(action)
    assert np.all(np.isfinite(np.asarray(J))) and np.abs(np.diag(np.asarray(J))).min() > 0.0


def test_bad_loop_inputs_are_named(world):
    sc, g, ck = world
    params = uv.LoopParams(sc, g, ck)
    loop = uv.paper_loop(4, duration=0.1, dt=0.01)
    with pytest.raises(ValueError, match="controller is None"):
        uv.simulate(uv.Loop(duration=0.1, dt=0.01), params)
    with pytest.raises(ValueError, match="give the action"):
        uv.step(uv.Loop(duration=0.1, dt=0.01), params, uv.init(uv.Loop(dt=0.01), params))
    with pytest.raises(ValueError, match="batch_axes"):
        uv.simulate(loop, params, batch_axes=(0, 0))
    with pytest.raises(ValueError, match="batch_axes"):
        uv.simulate(loop, params, batch_axes=uv.LoopParams(None, None, None, None))
    with pytest.raises(TypeError, match="simulate"):
        uv.simulate(loop, params, g)
    with pytest.raises(ValueError) as e:
        uv.simulate(dataclasses.replace(loop, dt=-0.01), params)
    assert "dt" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ValueError) as e:
        uv.simulate(loop, params._replace(gains=g.replace(c1=-1.0)))
    assert "c1" in str(e.value)
