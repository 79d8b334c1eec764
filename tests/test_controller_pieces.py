"""Controllers as values with their own facts: the gains each law declares are exactly those
its command depends on, a controller commanding forces drives the plant as one commanding
the equivalent accelerations does, and the force-level PID baseline commands its formula."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uvms_jax as uv
from uvms_jax.control import COMMANDS, ControlInputs, Controller, make_controller
from uvms_jax.control.gains import PER_COORDINATE_FIELDS, SCALAR_FIELDS
from uvms_jax.simulation import closed_loop


@pytest.mark.parametrize("case", uv.CASES)
def test_declared_gains_are_those_the_law_reads(case):
    """A gain acts in the closed loop when it moves the command now or after the controller's
    state has moved (Euler steps of its rate: rho5 reaches u through chi_hat in one, rho1
    through z_hat and then d_hat in two; three are taken). At a
    generic state of the smooth law, perturbing a declared gain moves one of the two commands
    and perturbing any other field of `Gains` moves neither (rho4 drives delta_hat, which the
    laws of cases 3 and 4 do not use)."""
    n = 10
    ctl = make_controller(case, smooth=True)
    g = uv.paper_gains(n)
    rng = np.random.default_rng(case)
    st = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=np.shape(x))), ctl.init(g, n))
    inp = ControlInputs(*[jnp.asarray(rng.normal(size=n)) for _ in range(4)], t=0.3)

    def commands(g):  # the command now and after 1, 2, 3 Euler steps of the state
        out, x = [], st
        for _ in range(4):
            u, rate, _ = ctl.dynamics(g, x, inp)
            out.append(u)
            x = jax.tree_util.tree_map(lambda x, dx: x + 0.1 * dx, x, rate)
        return out

    f = jax.jit(commands)
    ref = f(g)
    for name in PER_COORDINATE_FIELDS + SCALAR_FIELDS:
        bumped = f(g.replace(**{name: getattr(g, name) * 1.01}))
        moved = any(not np.array_equal(a, b) for a, b in zip(ref, bumped))
        assert moved == (name in ctl.gains), (case, name, ctl.gains)
    assert ctl.command == "acceleration"


def test_force_command_equals_the_equivalent_acceleration(paper):
    """A controller commanding tau_zeta = M_hat(zeta) c drives the loop's field exactly as one
    commanding the acceleration c (the loop applies M_hat c): same tau_zeta, plant
    acceleration and Eq. (18) disturbance, to the rounding of one LU solve."""
    sc, g, clik = paper
    p = sc.params
    cfg = uv.SimConfig(case=4, duration=0.1, dt=0.01)
    c = jnp.linspace(-1.0, 1.0, p.n_dof)
    M0 = uv.mass_matrix(p, jnp.asarray(sc.zeta0))
    init = make_controller(4).init
    acc = Controller(init, lambda gg, s, i: (c, jax.tree_util.tree_map(jnp.zeros_like, s), {}))
    force = Controller(init, lambda gg, s, i: (M0 @ c, jax.tree_util.tree_map(jnp.zeros_like, s), {}), command="force")
    y0 = uv.init_state(cfg, sc, g)
    out = {}
    for name, ctl in (("acc", acc), ("force", force)):
        loop = uv.Loop.from_config(dataclasses.replace(cfg, dynamics_method="jacobian"), uv.ClosedLoop(controller=ctl))
        out[name] = closed_loop._field(loop, uv.LoopParams(sc, g, clik), 0.0, y0)
    (dy_a, aux_a), (dy_f, aux_f) = out["acc"], out["force"]
    scale = float(jnp.max(jnp.abs(dy_a.zeta_dot)))
    cond = float(np.linalg.cond(np.asarray(M0)))
    tol = 100 * cond * np.finfo(float).eps
    np.testing.assert_allclose(aux_f["tau_zeta"], aux_a["tau_zeta"], rtol=0, atol=tol * float(jnp.max(jnp.abs(aux_a["tau_zeta"]))))
    np.testing.assert_allclose(dy_f.zeta_dot, dy_a.zeta_dot, rtol=0, atol=tol * scale)
    np.testing.assert_allclose(aux_f["d"], aux_a["d"], rtol=0, atol=tol * scale)


def test_unknown_command_is_refused_by_name(paper):
    sc, g, clik = paper
    bad = make_controller(4)._replace(command="torque")
    with pytest.raises(
        ValueError, match=r"loop.controller.command = 'torque': allowed values are " + str(COMMANDS).replace("(", r"\(").replace(")", r"\)")
    ):
        uv.simulate(uv.SimConfig(case=4, duration=0.1, dt=0.01), sc, g, clik, loop=uv.ClosedLoop(controller=bad))


def test_pid_baseline_commands_its_formula(paper):
    """The force-level PID in a short closed loop: at every record sample the commanded
    tau_zeta is -(Kp e1 + Ki int e1 + Kd z1) of the recorded state, reference and integral
    (the record takes the field at the sample, so the identity holds to rounding)."""
    sc, _, clik = paper
    # gains scaled to the mass matrix's diagonal (natural frequency 2 rad/s, damping 1), so
    # the 10 ms step resolves every coordinate, the wrist's small inertia included
    m = np.diag(np.asarray(uv.mass_matrix(sc.params, jnp.asarray(sc.zeta0))))
    wn = 2.0
    kp, ki, kd = m * wn**2, m * wn**3 / 10, 2 * m * wn
    gains = uv.PIDGains(kp=jnp.asarray(kp), ki=jnp.asarray(ki), kd=jnp.asarray(kd))
    res = uv.simulate(uv.SimConfig(case=4, duration=0.5, dt=0.01), sc, gains, clik, loop=uv.ClosedLoop(controller=uv.pid_torque()))
    assert not bool(res.diverged)
    r = res.record
    e1, z1 = np.asarray(r.zeta - r.zeta_r), np.asarray(r.zeta_dot - r.zeta_r_dot)
    want = -(kp * e1 + ki * np.asarray(r.controller.int_e1) + kd * z1)
    np.testing.assert_allclose(np.asarray(r.tau_zeta), want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    assert np.abs(np.asarray(r.controller.int_e1[-1])).max() > 0  # the integral moved
