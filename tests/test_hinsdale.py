"""The ``bluerov2-alpha5-hinsdale`` preset against the shipped Hinsdale 2023 logs: its map from
the hardware axes to the joint angles, checked by the vehicle's static trim."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uvms_jax.data import hinsdale_dir, list_trials, load_trial
from uvms_jax.dynamics import potential_energy
from uvms_jax.presets import load_preset, preset_joint_map, preset_params

NAME = "bluerov2-alpha5-hinsdale"


@pytest.fixture(scope="module")
def quiet_poses():
    """Measured (roll, pitch) and the hardware axes while the arm is still: baseline1 and the
    quiet time before each trial's start (at least 0.2 s of mocap)."""
    d = hinsdale_dir() / "trials"
    out = []
    for n in list_trials(d, baselines=True):
        t = load_trial(d, n)
        if n.startswith("baseline"):
            out.append((t.eta[t.mask, 3:5].mean(0), t.q[::2][t.mask].mean(0)))
        elif len(t.quiet) >= 20:
            out.append((t.quiet[:, 3:5].mean(0), t.q_quiet))
    return np.array([m for m, _ in out]), np.array([a for _, a in out])


def trim_solver(params):
    """(roll, pitch) minimising the potential energy (zero restoring moment) at joint angles
    q: Newton's method on dU/d(phi, theta) (potential_energy: gravity and buoyancy), its
    Jacobian by central differences."""

    def U(ang, q):
        return potential_energy(params, jnp.concatenate([jnp.zeros(3), ang, jnp.zeros(1), q]))

    g = jax.grad(U)
    h = 1e-4

    def H(a, q):  # central differences of the gradient (cheaper to compile than jax.hessian)
        e = h * jnp.eye(2)
        return jnp.stack([(g(a + e[j], q) - g(a - e[j], q)) / (2 * h) for j in range(2)], 1)

    def solve(q):
        a = jax.lax.fori_loop(0, 6, lambda _, a: a - jnp.linalg.solve(H(a, q), g(a, q)), jnp.zeros(2))
        return a, g(a, q)

    return jax.jit(jax.vmap(solve))


def test_preset_loads_with_sources():
    """Every table of the preset is there and the joint map has one sign and offset per axis."""
    d = load_preset(NAME)
    for k in ("vehicle", "fluid", "arm_mount", "arm_joints", "arm_links", "joint_map", "initial", "trajectory", "thrusters"):
        assert k in d, k
    jm = preset_joint_map(NAME)
    assert len(jm.sign) == 4 and len(jm.offset) == 4
    p = preset_params(NAME)
    assert p.arm.n_joints == 4 and np.all(np.abs(np.asarray(p.arm.d)) < 0.3)  # no far-off common normals


def test_static_trim_picks_the_preset_signs(quiet_poses):
    """The trim the model predicts at each still pose, against the measured one, after one
    constant offset (the mocap alignment and trim errors): the preset's signs leave the
    smallest residual of all sign choices of the base, shoulder and elbow (the wrist turns
    the axisymmetric wrist link about its own axis, which moves no weight), and explain most
    of the measured spread. Newton's residual is checked to 1e-9 N m."""
    meas, axes = quiet_poses
    jm = preset_joint_map(NAME)
    sign0, off = np.asarray(jm.sign), np.asarray(jm.offset)
    solve = trim_solver(preset_params(NAME))
    res = {}
    for s in itertools.product([1.0, -1.0], repeat=3):
        sign = np.r_[s, 1.0] * sign0
        q = sign * (axes + sign0 * off)  # a flipped axis keeps the source's zero
        pred, grad = solve(jnp.asarray(q))
        assert np.abs(np.asarray(grad)).max() < 1e-9
        r = meas - np.asarray(pred)
        res[s] = np.sqrt(((r - r.mean(0)) ** 2).mean())
    best = min(res, key=res.get)
    assert best == (1.0, 1.0, 1.0), res
    spread = np.sqrt(((meas - meas.mean(0)) ** 2).mean())
    assert res[best] < 0.3 * spread, (res[best], spread)
    others = sorted(v for k, v in res.items() if k != best)
    assert others[0] > 1.5 * res[best], res
