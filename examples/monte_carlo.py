"""A Monte Carlo over the plant's model parameters, in one compiled batched rollout.

The controller keeps the paper's nominal model (`Scenario.params`); the true plant
(`Scenario.plant_params`) gets a random vehicle mass, added mass, linear damping, link drag
coefficient and link added-mass coefficient per member, each scaled by a factor drawn
uniformly from [1 - spread, 1 + spread] (the sweep's path keys, ``"plant.vehicle.mass"``
with ``apply = "scale"``; ``"model.vehicle.mass"`` would vary the controller's model). `uv.simulate` with ``batch_axes`` runs the whole
batch in one program (on a CPU the members run one after another inside it, split over the
devices it is given), and its ``reduce`` computes each member's Table 5 inside that program,
so the batch returns the metrics instead of the records.

    python examples/monte_carlo.py [--n 16] [--spread 0.3] [--duration 10] [--case 4] [--seed 0]
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import sweeps
import uvms_jax as uv

#: The plant parameters varied, each by its own factor (path keys of `sweeps.paths`).
VARIED = (
    "plant.vehicle.mass",
    "plant.vehicle.added_mass",
    "plant.vehicle.linear_damping",
    "plant.fluid_params.drag_coefficient",
    "plant.fluid_params.added_mass_coefficient",
)


def sample_plants(key, n: int, scenario, spread: float):
    """`n` copies of `scenario` with the `VARIED` plant parameters scaled by factors in
    [1 - spread, 1 + spread] (one per leaf), stacked along a leading batch axis; and the
    factors (n, k). Nothing else varies (``only_paths``)."""
    factor = {"dist": "uniform", "low": 1.0 - spread, "high": 1.0 + spread, "apply": "scale"}
    dist = sweeps.distributions_from_dict({"only_paths": True, **{path: factor for path in VARIED}})
    f, scenarios = sweeps.sample_with_factors(key, np.arange(n), scenario, dist)
    return scenarios, jnp.stack([f.paths[path] for path in VARIED], axis=1)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=16, help="members")
    ap.add_argument("--spread", type=float, default=0.3, help="relative half-width of each factor")
    ap.add_argument("--duration", type=float, default=10.0, help="horizon, s")
    ap.add_argument("--dt", type=float, default=0.0025, help="RK4 step, s")
    ap.add_argument("--case", type=int, default=4, choices=(1, 2, 3, 4))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    uv.enable_precision("float64")
    loop = uv.paper_loop(args.case, duration=args.duration, dt=args.dt)
    params = uv.LoopParams(uv.paper_scenario(), uv.paper_gains(), uv.paper_clik_gains())
    scenarios, factors = sample_plants(jax.random.PRNGKey(args.seed), args.n, params.scenario, args.spread)
    window = uv.metrics_window(args.duration)

    def table5(result, params):  # per member, inside the compiled program
        return uv.compute_metrics(result.record, window=window), result.diverged

    metrics, diverged = uv.simulate(
        loop, params._replace(scenario=scenarios), batch_axes=uv.LoopParams(scenario=0, gains=None), reduce=table5
    )
    e_pos = np.linalg.norm(np.asarray(metrics.E_ee[:, :3]), axis=1)  # RMS position error per member
    print(f"{args.n} plants, factors in [{1 - args.spread:g}, {1 + args.spread:g}], case {args.case}, window {window} s")
    print(f"diverged: {int(np.sum(diverged))} of {args.n}")
    print(
        f"RMS end-effector position error [m]: median {np.median(e_pos):.3e}, 5-95 %: {np.percentile(e_pos, 5):.3e} - {np.percentile(e_pos, 95):.3e}"
    )
    return {"scenarios": scenarios, "factors": factors, "diverged": diverged, "metrics": metrics, "window": window}


if __name__ == "__main__":
    main()
