"""Sweeps over any parameter by its tree path (``"plant.vehicle.mass" = [150, 210]``).

(a) The drawn leaves follow their distributions (sample means within 5 standard errors, the
support respected), per leaf and per element; model+plant get the same draw; a model key
leaves the plant untouched and a plant key the model. (b) The batched members equal rollouts
of the same scenarios built by hand with `uv.tree_replace`. (c) The physics of the two
sweeps: the controller's tau_zeta(0) (Eq. 19, tau = M_hat u + n_hat) is affine in the
nominal model's vehicle mass, moves only the translational rows and pushes the same plant
further; with the plant's mass varied the command at t = 0 is bitwise the same and the
heavier plant moves less; `uvms-sweep` runs both and a fixed key gives identical members.
(d) Each bad key is one line naming it and the allowed range, exit status 2, before any
compile. Short horizons (0.1 s at dt = 0.01 s) keep it quick; one compiled rollout with
records is shared by (b) and (c), one sweep program by the command's runs.
"""

import csv
import math

import jax
import numpy as np
import pytest

import sweeps
import uvms_jax as uv
from sweeps import distributions_from_dict, sample_scenarios, sample_with_factors
from sweeps.cli import main as sweep_main

pytestmark = pytest.mark.usefixtures("cpu_devices")

EPS = np.finfo(np.float64).eps
ARGV = ["--n", "4", "--chunk", "4", "--cases", "4", "--duration", "0.1", "--dt", "0.01", "--fast-compile", "--quiet", "--no-figures"]


@pytest.fixture(scope="module")
def base():
    return uv.paper_scenario()


def _draw(base, table, n, seed=0):
    d = distributions_from_dict(table)
    return sample_with_factors(jax.random.key(seed), np.arange(n), base, d)


def _mean_within(x, mean, var, what):
    x = np.asarray(x, float).ravel()
    se = math.sqrt(var / x.size)
    assert abs(x.mean() - mean) < 5 * se, (what, x.mean(), mean, se)


# ------------------------------------------------------------------------------ (a) sampling
def test_distributions_by_leaf_and_by_element(base):
    n = 400
    table = {
        "plant.vehicle.mass": [150, 210],
        "model.vehicle.r_g": {"dist": "normal", "mean": 0.01, "std": 0.002, "per": "element"},
        "model+plant.vehicle.added_mass": {"dist": "lognormal", "median": 1.0, "sigma": 0.1, "apply": "scale"},
        "plant.fluid_params.drag_coefficient": {"dist": "normal", "mean": 1.0, "std": 0.3, "low": 0.9, "high": 1.5},
    }
    f, sc = _draw(base, {"only_paths": True, **table}, n)
    # uniform [150, 210] on the plant's mass, the value set: mean 180, variance 60^2 / 12
    m = np.asarray(sc.plant_params.vehicle.mass)
    assert m.shape == (n,) and np.all((150 <= m) & (m <= 210))
    _mean_within(m, 180.0, 60.0**2 / 12, "uniform")
    np.testing.assert_array_equal(m, np.asarray(f.paths["plant.vehicle.mass"]))
    # normal per element (r_g has no bounded range): each of the 3 coordinates its own draw
    r = np.asarray(sc.params.vehicle.r_g)
    assert r.shape == (n, 3) and np.all(np.ptp(r, axis=1) > 0)
    _mean_within(r, 0.01, 0.002**2, "normal")
    z = (r.ravel() - 0.01) / 0.002  # sample variance of a normal: var 2 sigma^4 / (n - 1)
    assert abs(z.var(ddof=1) - 1.0) < 5 * math.sqrt(2.0 / (z.size - 1))
    assert abs(np.corrcoef(r[:, 0], r[:, 1])[0, 1]) < 5 / math.sqrt(n)  # independent elements
    # log-normal scale per leaf: one factor for all 6 added masses, the same for model and plant
    am = np.asarray(sc.plant_params.vehicle.added_mass) / np.asarray(base.plant_params.vehicle.added_mass)
    np.testing.assert_allclose(am, np.broadcast_to(am[:, :1], am.shape), rtol=4 * EPS)
    np.testing.assert_array_equal(np.asarray(sc.params.vehicle.added_mass), np.asarray(sc.plant_params.vehicle.added_mass))
    _mean_within(np.log(am[:, 0]), 0.0, 0.1**2, "lognormal")
    # the truncated normal stays in [0.9, 1.5]; its mean is that of the truncated law
    c = np.asarray(sc.plant_params.fluid_params.drag_coefficient)
    assert np.all((0.9 <= c) & (c <= 1.5))
    a, b = (0.9 - 1.0) / 0.3, (1.5 - 1.0) / 0.3
    phi = lambda x: math.exp(-x * x / 2) / math.sqrt(2 * math.pi)
    cdf = lambda x: 0.5 * (1 + math.erf(x / math.sqrt(2)))
    zmass = cdf(b) - cdf(a)
    mu = 1.0 + 0.3 * (phi(a) - phi(b)) / zmass
    var = 0.09 * (1 + (a * phi(a) - b * phi(b)) / zmass - ((phi(a) - phi(b)) / zmass) ** 2)
    _mean_within(c, mu, var, "truncated normal")
    # model-only keys leave the plant as it was, plant-only keys the model
    np.testing.assert_array_equal(np.asarray(sc.plant_params.vehicle.r_g), np.zeros((n, 3)))
    np.testing.assert_array_equal(np.asarray(sc.params.vehicle.mass), np.full(n, 180.0))
    np.testing.assert_array_equal(np.asarray(sc.params.fluid_params.drag_coefficient), np.full(n, 1.05))
    # only_paths: everything else is the base scenario's
    for name in ("current", "added_mass_coefficient"):
        x = np.asarray(getattr(sc.plant_params.fluid_params, name))
        np.testing.assert_array_equal(x, np.broadcast_to(getattr(base.plant_params.fluid_params, name), x.shape))
    np.testing.assert_array_equal(np.asarray(sc.zeta0), np.broadcast_to(base.zeta0, (n, 10)))


def test_path_draws_leave_the_named_factors_alone(base):
    """A path key adds its own stream: the named factors' numbers are those without it, and a
    key's draw does not depend on the other keys."""
    key = jax.random.key(5)
    d0 = sweeps.load_distributions()
    f0, s0 = sample_with_factors(key, np.arange(6), base, d0)
    d1 = distributions_from_dict({"plant.vehicle.mass": [150, 210]})
    f1, s1 = sample_with_factors(key, np.arange(6), base, d1)
    for a, b in zip(jax.tree_util.tree_leaves(f0._replace(paths=None)), jax.tree_util.tree_leaves(f1._replace(paths=None))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(s0.plant_params.vehicle.added_mass), np.asarray(s1.plant_params.vehicle.added_mass))
    assert not np.array_equal(np.asarray(s0.plant_params.vehicle.mass), np.asarray(s1.plant_params.vehicle.mass))
    d2 = distributions_from_dict({"model.vehicle.inertia": [20, 30], "plant.vehicle.mass": [150, 210]})
    f2, _ = sample_with_factors(key, np.arange(6), base, d2)
    np.testing.assert_array_equal(np.asarray(f2.paths["plant.vehicle.mass"]), np.asarray(f1.paths["plant.vehicle.mass"]))
    # per-index: a chunk drawn alone gives the same numbers
    part = sample_scenarios(key, None, base, d1, indices=np.arange(3, 6))
    np.testing.assert_array_equal(np.asarray(part.plant_params.vehicle.mass), np.asarray(s1.plant_params.vehicle.mass)[3:])


def test_toml_forms(tmp_path):
    """Quoted keys, TOML dotted keys (nested tables) and inline tables read the same."""
    quoted = tmp_path / "q.toml"
    quoted.write_text(
        '[distributions]\n"plant.vehicle.mass" = [150, 210]\n'
        '"model+plant.vehicle.added_mass" = { dist = "lognormal", median = 1.0, sigma = 0.1, apply = "scale", per = "element" }\n'
    )
    dotted = tmp_path / "d.toml"
    dotted.write_text(
        "[distributions]\nplant.vehicle.mass = [150, 210]\n"
        '"model+plant".vehicle.added_mass = { dist = "lognormal", median = 1.0, sigma = 0.1, apply = "scale", per = "element" }\n'
    )
    a, b = sweeps.load_distributions(quoted), sweeps.load_distributions(dotted)
    assert a == b and len(a.paths) == 2
    assert distributions_from_dict(a.to_dict()) == a  # to_dict is a [distributions] table
    assert "plant.vehicle.mass" not in sweeps.load_distributions().to_dict()  # no path keys: the table as before


# ------------------------------------------------------------------------------ (b), (c) rollouts
@pytest.fixture(scope="module")
def rollouts(base):
    """Model-mass and plant-mass sweeps (4 members each, only the mass varied) through one
    compiled batched rollout with records, and the same scenarios built by hand."""
    loop = uv.paper_loop(4, duration=0.1, dt=0.01, record_dt=0.01)
    params = uv.LoopParams(base, uv.paper_gains(), uv.paper_clik_gains())
    axes = uv.LoopParams(scenario=0, gains=None)
    out = {}
    for side in ("model", "plant"):
        key = f"{side}.vehicle.mass"
        f, sc = _draw(base, {"only_paths": True, key: [150, 210]}, 4, seed=1)
        m = np.asarray(f.paths[key])
        field = "params" if side == "model" else "plant_params"
        by_hand = [uv.tree_replace(base, f"{field}.vehicle.mass", jax.numpy.asarray(v)) for v in m]
        stacked = jax.tree_util.tree_map(lambda *x: jax.numpy.stack(x), *by_hand)
        fast = sweeps.FAST_COMPILE_OPTIONS
        res = uv.simulate(loop, params._replace(scenario=sc), batch_axes=axes, compiler_options=fast)
        ref = uv.simulate(loop, params._replace(scenario=stacked), batch_axes=axes, compiler_options=fast)
        out[side] = (m, res.record, ref.record)
    return out


def test_batched_members_equal_rollouts_of_the_drawn_scenarios(rollouts):
    for side, (m, rec, ref) in rollouts.items():
        assert len(set(m.tolist())) == 4
        for a, b in zip(jax.tree_util.tree_leaves(rec), jax.tree_util.tree_leaves(ref)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=side)


def test_model_mass_changes_the_command_plant_mass_changes_the_plant(rollouts):
    """Eq. 19: tau_zeta = M_hat(m) u + n_hat with M_hat affine in the model's vehicle mass m
    (it enters the translational block m I_3 only, r_g = 0) and u(0) independent of the
    model, so tau_zeta(0) is affine in m with zero slope on psi and the joints. The plant at
    rest does not enter tau_zeta(0): a plant-mass sweep commands bitwise the same, and the
    heavier plant moves less under it while a heavier model pushes the same plant further."""
    m, rec, _ = rollouts["model"]
    o = np.argsort(m)
    m, tau0 = m[o], np.asarray(rec.tau_zeta[o, 0])
    z = np.asarray(rec.zeta)[o]
    np.testing.assert_array_equal(z[:, 0], np.broadcast_to(z[0, 0], z[:, 0].shape))  # the same start
    slopes = np.diff(tau0, axis=0) / np.diff(m)[:, None]
    bound = 64 * EPS * np.abs(tau0).max() / np.diff(m).min()  # rounding of tau over the mass step
    np.testing.assert_allclose(slopes, np.broadcast_to(slopes[:1], slopes.shape), rtol=0, atol=bound)
    assert np.all(np.abs(slopes[0, :3]) > 1e3 * bound)  # x, y, z: the command changes with the model
    assert np.all(np.abs(slopes[:, 3:]) <= bound)  # psi and the joints: unchanged
    dx = np.abs(z[:, -1, 0] - z[:, 0, 0])
    assert np.all(np.diff(dx) > 0)  # a heavier model commands more force on the same plant

    m, rec, _ = rollouts["plant"]
    o = np.argsort(m)
    tau0 = np.asarray(rec.tau_zeta[o, 0])
    np.testing.assert_array_equal(tau0, np.broadcast_to(tau0[0], tau0.shape))  # the controller is blind to the plant
    z = np.asarray(rec.zeta)[o]
    dx = np.abs(z[:, -1, 0] - z[:, 0, 0])
    assert np.all(np.diff(dx) < 0)  # the same force on more mass


def _rows(folder):
    with open(folder / "per_scenario.csv") as f:
        return list(csv.DictReader(f))


def test_cli_sweeps_model_and_plant_mass(tmp_path, capsys):
    """`uvms-sweep` over the model's mass and over the plant's: the drawn masses are columns
    with their unit, the members' errors differ; a key fixed at one value gives bitwise equal
    members (only the path keys vary with only_paths)."""
    cols = {}
    for name, key, rng in (
        ("model", "model.vehicle.mass", "[150, 210]"),
        ("plant", "plant.vehicle.mass", "[150, 210]"),
        ("fixed", "plant.vehicle.mass", "[180, 180]"),
    ):
        cfg = tmp_path / f"{name}.toml"
        cfg.write_text(f'[distributions]\nonly_paths = true\n"{key}" = {rng}\n')
        out = tmp_path / name
        figures = [] if name == "model" else ["--no-figures"]
        assert sweep_main([*ARGV[:-1], *figures, "--config", str(cfg), "--out", str(out)]) == 0
        rows = _rows(out)
        assert len(rows) == 4
        mass = np.array([float(r[f"{key} [kg]"]) for r in rows])
        assert np.all((150 <= mass) & (mass <= 210))
        cols[name] = (mass, np.array([float(r["E_x [m]"]) for r in rows]), np.array([float(r["E_tau1 [N]"]) for r in rows]))
    for name in ("model", "plant"):
        mass, e_x, e_tau = cols[name]
        assert len(set(mass.tolist())) == 4
        assert np.ptp(e_x) > 1e3 * EPS * np.abs(e_x).max() and np.ptp(e_tau) > 1e3 * EPS * np.abs(e_tau).max()
    assert (tmp_path / "model" / "sweep_paths.png").stat().st_size > 0  # errors against the drawn mass
    mass, e_x, e_tau = cols["fixed"]
    assert np.all(mass == 180) and np.ptp(e_x) == 0 and np.ptp(e_tau) == 0
    # the model's mass scales the commanded surge force: its RMS grows with the model's mass
    mass, _, e_tau = cols["model"]
    assert np.all(np.diff(e_tau[np.argsort(mass)]) > 0)


# ------------------------------------------------------------------------------ (d) bad keys
BAD = [
    ('"plant.vehicle.mas" = [150, 210]', ['distributions."plant.vehicle.mas"', "no 'mas' in plant.vehicle", "mass, quadratic_damping"]),
    ('"plant.vehicle" = [150, 210]', ["plant.vehicle is a group", "added_mass"]),
    ('"plant.vehicle.mass.x" = [1, 2]', ["plant.vehicle.mass is a leaf"]),
    ('"plants.vehicle.mass" = [1, 2]', ['distributions."plants.vehicle.mass"', "'model', 'model+plant', 'plant'"]),
    ('"plant.vehicle.mass" = [-10, 210]', ['distributions."plant.vehicle.mass"', "[-10, 210]", "(0, inf) kg"]),
    ('"plant.vehicle.mass" = { dist = "normal", mean = 180, std = 5 }', ["vehicle.mass is (0, inf) kg", "truncate it with low and high"]),
    ('"model.arm.link_radius" = { dist = "uniform", low = 0.0, high = 0.05 }', ['"model.arm.link_radius"', "(0, inf) m"]),
    (
        '"plant.vehicle.added_mass" = { dist = "normal", mean = 1, std = 0.1, apply = "scale" }',
        ["scaled values reach", "(-inf, 0]"],
    ),
    ('"model+plant.arm.d" = [0, 0]', ['"model+plant.arm.d"', "zero length", "(0, inf) m"]),
    ('"plant.vehicle.mass" = { dist = "gamma", low = 1, high = 2 }', ["dist = 'gamma'", "'uniform', 'normal', 'lognormal'"]),
    ('"plant.vehicle.mass" = { dist = "normal", mean = 180, std = 0 }', ["std = 0.0", "(0, inf)"]),
    ('"plant.vehicle.mass" = { dist = "uniform", low = 1, hi = 2 }', ["unknown key(s) ['hi']", "high"]),
    ('"plant.vehicle.mass" = { dist = "uniform", low = 150, high = 210, per = "row" }', ["per = 'row'", "'leaf', 'element'"]),
    ('"plant.vehicle.mass" = [210, 150]', ["low must be <= high"]),
    ("vehicle_mass = [150, 210]", ["unknown key(s) ['vehicle_mass']", '"plant.vehicle.mass"']),
    ('"model+plant.vehicle.mass" = [150, 210]\n"model.vehicle.mass" = [150, 200]', ['"model.vehicle.mass"', "also varied by"]),
]


@pytest.mark.parametrize(("line", "needles"), BAD, ids=[b[0].split(" =")[0] for b in BAD])
def test_bad_path_keys_exit_2_before_compiling(line, needles, tmp_path, capsys, monkeypatch):
    def fail(*a, **k):
        raise AssertionError("the rollout was compiled before the input was checked")

    monkeypatch.setattr(sweeps.run, "compile_batched_rollout", fail)
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f"[distributions]\n{line}\n")
    assert sweep_main([*ARGV, "--config", str(cfg), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("uvms-sweep: error:"), err
    for n in needles:
        assert n in err, (n, err)
    assert not (tmp_path / "out").exists()


def test_a_kinematic_key_on_one_side_evaluates_both_kinematics(base):
    """A plant-only key on the DH table makes the plant's kinematics differ from the model's:
    the sweep turns on the switch that computes both (the rollout refuses the pair without it)."""
    from sweeps.run import _config_for

    table = {"only_paths": True, "plant.arm.d": {"dist": "uniform", "low": 0.99, "high": 1.01, "apply": "scale"}}
    sw = sweeps.Sweep.from_args(4, cases=(4,), chunk=4, duration=0.1, dt=0.01, distributions=distributions_from_dict(table))
    assert _config_for(sw, 4).measurement_noise
    both = sweeps.Sweep.from_args(
        4, cases=(4,), chunk=4, duration=0.1, dt=0.01, distributions=distributions_from_dict({"model+plant.arm.d": table["plant.arm.d"]})
    )
    assert not _config_for(both, 4).measurement_noise
    _, sc = _draw(base, table, 4)
    cfg = sw.job.configs[4]
    with pytest.raises(ValueError, match=r"plant_params\.arm\.d differs from scenario\.params\.arm\.d"):
        uv.simulation.validate_scenario(sc, cfg)
    uv.simulation.validate_scenario(sc, _config_for(sw, 4))
