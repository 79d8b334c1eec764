"""Gain domains: each controller declares the interval of every gain it reads
(`Controller.domains`, `uvms_jax.control.Domain`), `validate_gains` checks Table 4's gains
against the same declarations, and the tuner's unconstrained maps follow them
(`tuning.Parameterisation`), for the paper's laws and for a controller of one's own.
"""

import math
import re
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_matches_central_difference, central_difference

import uvms_jax as uv
from tuning import Parameterisation, resolve_tuned
from tuning.errors import OptionError
from tuning.parameterisation import LOG_BOUNDS, LOGIT_BOUNDS
from uvms_jax.control import (
    GAIN_DOMAINS,
    POSITIVE,
    UNIT,
    Controller,
    Domain,
    Gains,
    make_controller,
    paper_gains,
    pid_torque,
    validate_gains,
)


def test_every_gain_field_has_one_domain_and_each_law_declares_its_own():
    assert set(GAIN_DOMAINS) == {f for f in Gains.__dataclass_fields__}
    for case in (1, 2, 3, 4):
        ctrl = make_controller(case)
        assert [k for k, _ in ctrl.domains] == list(ctrl.gains)
        assert all(dom == GAIN_DOMAINS[k] for k, dom in ctrl.domains)
        assert hash(ctrl) == hash(make_controller(case))  # still a static piece of a Loop
        with pytest.raises(ValueError, match="declares no domain"):
            ctrl.domain("not_a_gain")
    pid = pid_torque()
    assert pid.domain("kp") == POSITIVE and pid.domain("ki") == Domain(0.0, low_closed=True)
    assert [Domain(1.0, low_closed=True).describe(), GAIN_DOMAINS["gamma1"].describe(), UNIT.describe()] == [
        "[1, inf)",
        "(1, inf)",
        "(0, 1)",
    ]


@pytest.mark.parametrize("name", sorted(GAIN_DOMAINS))
def test_validate_gains_refuses_each_domains_boundary(name):
    """At the boundary of each declared domain (the open end, or just below the closed one)
    the gain is refused with a message naming it and the declared interval; just inside it
    is accepted."""
    dom = GAIN_DOMAINS[name]
    g = paper_gains(10)
    shape = np.shape(getattr(g, name))
    outside = np.nextafter(dom.low, -math.inf) if dom.low_closed else dom.low
    with pytest.raises(ValueError, match=rf"gains\.{name} = .*allowed range is {re.escape(dom.describe())}"):
        validate_gains(g.replace(**{name: jnp.full(shape, outside)}))
    inside = dom.low if dom.low_closed else np.nextafter(dom.low, math.inf)
    validate_gains(g.replace(**{name: jnp.full(shape, inside)}))
    if dom.high < math.inf:
        with pytest.raises(ValueError, match=name):
            validate_gains(g.replace(**{name: jnp.full(shape, dom.high)}))


def test_paper_maps_follow_the_declared_domains():
    """The maps of Table 4's gains, read from their domains: exp on (0, inf), 1 + softplus
    on beta1's [1, inf) and gamma1's (1, inf), sigmoid on (0, 1), alpha2's narrowed
    (alpha2_low, 1); the same formulas written out here give the same floats, and every
    theta, however large, lands strictly inside the domain."""
    p = Parameterisation(tuple(GAIN_DOMAINS), 10, shared=True)
    th = np.linspace(-40.0, 40.0, 41)
    for name in p.tuned:
        g = np.asarray(p._forward(name, jnp.asarray(th)))
        clip_log, clip_logit = np.clip(th, *LOG_BOUNDS), np.clip(th, *LOGIT_BOUNDS)
        sig = np.asarray(jax.nn.sigmoid(jnp.asarray(clip_logit)))
        want = {
            "beta1": 1.0 + np.asarray(jax.nn.softplus(jnp.asarray(clip_logit))),
            "gamma1": 1.0 + np.asarray(jax.nn.softplus(jnp.asarray(clip_logit))),
            "alpha2": p.alpha2_low + (1.0 - p.alpha2_low) * sig,
            "alpha3": sig,
            "alpha4": sig,
        }.get(name, np.asarray(jnp.exp(jnp.asarray(clip_log))))
        np.testing.assert_array_equal(g, want, err_msg=name)
        assert np.all(p.domain(name).contains(g)), name
        validate_gains(paper_gains(10).replace(**{name: jnp.broadcast_to(jnp.asarray(g[-1]), np.shape(getattr(paper_gains(10), name)))}))


class KGains(NamedTuple):
    """A law of one's own: stiffness (1/s^2, per coordinate), damping ratio in (0, 2)."""

    kp: jax.Array
    zeta: jax.Array


def damped_pd() -> Controller:
    """u = zeta_r_ddot - 2 zeta sqrt(kp) z1 - kp e1 - F, no state; its two gains declared."""

    def dynamics(gains, state, inputs):
        u = inputs.zeta_r_ddot - 2.0 * gains.zeta * jnp.sqrt(gains.kp) * inputs.z1 - gains.kp * inputs.e1 - inputs.F
        return u, (), {}

    return Controller(
        lambda gains, n, dtype=None: (), dynamics, gains=("kp", "zeta"), domains=(("kp", POSITIVE), ("zeta", Domain(0.0, 2.0)))
    )


def test_a_controller_of_ones_own_is_parameterised_from_its_declarations():
    ctrl = damped_pd()
    base = KGains(kp=jnp.full((10,), 4.0), zeta=jnp.asarray(0.9))
    p = Parameterisation.for_controller(ctrl, base)
    assert p.tuned == ("kp", "zeta") and p.shape("kp") == (10,) and p.shape("zeta") == ()
    assert resolve_tuned(["default"], ctrl) == ("kp", "zeta") and resolve_tuned(["zeta"], ctrl) == ("zeta",)
    with pytest.raises(OptionError, match="not a gain the controller declares; it declares kp, zeta"):
        resolve_tuned(["c1"], ctrl)
    with pytest.raises(ValueError, match="no declared domain"):
        Parameterisation.for_controller(ctrl._replace(domains=(("kp", POSITIVE),)), base)
    theta = p.init(base)
    gains, _ = p.to_gains(theta, base)
    assert isinstance(gains, KGains)
    np.testing.assert_allclose(np.asarray(gains.kp), 4.0, rtol=4 * np.finfo(float).eps)
    np.testing.assert_allclose(float(gains.zeta), 0.9, rtol=4 * np.finfo(float).eps)
    far, _ = p.to_gains({"kp": jnp.full((10,), 1e3), "zeta": jnp.asarray(-1e3)}, base)
    assert np.all(POSITIVE.contains(np.asarray(far.kp))) and Domain(0.0, 2.0).contains(float(far.zeta))
    with pytest.raises(ValueError, match=r"zeta = 2.5: the parameterisation needs zeta in \(0, 2\)"):
        p.from_gains(base._replace(zeta=jnp.asarray(2.5)))


def test_gradient_through_the_declared_maps_matches_central_differences():
    """d loss / d theta through the declared maps and the law of one's own (its command at
    fixed inputs, the quantity a rollout's gradient chains through) against central
    differences (`conftest.central_difference`)."""
    ctrl = damped_pd()
    n = 10
    rng = np.random.default_rng(4)
    inputs = uv.ControlInputs(*(jnp.asarray(rng.normal(size=n)) for _ in range(4)))
    base = KGains(kp=jnp.asarray(rng.uniform(1.0, 9.0, n)), zeta=jnp.asarray(0.9))
    p = Parameterisation.for_controller(ctrl, base)

    @jax.jit
    def loss(theta):
        gains, _ = p.to_gains(theta, base)
        u, _, _ = ctrl.dynamics(gains, (), inputs)
        return jnp.sum(u**2)

    theta = p.init(base)
    value, grad = jax.value_and_grad(loss)(theta)
    dirs = [
        {"kp": jnp.zeros(n), "zeta": jnp.asarray(1.0)},
        {"kp": jnp.asarray(rng.normal(size=n)) / math.sqrt(n), "zeta": jnp.asarray(0.0)},
    ]
    ad = [float(jnp.sum(grad["kp"] * d["kp"]) + grad["zeta"] * d["zeta"]) for d in dirs]
    assert all(a != 0.0 for a in ad)
    cd = central_difference(lambda th: float(loss(th)), theta, dirs, 1e-3, f0=float(value))
    assert_matches_central_difference(["d loss / d theta_zeta", "d loss / d theta_kp"], ad, cd, rel_bound_max=1e-6)
