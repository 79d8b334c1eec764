"""The BlueROV2 Heavy with a Reach Alpha 5 (`uvms_jax.presets`), driven through its eight
thrusters and its joint motors.

The preset's model, task and actuators come from ``uvms_jax/presets/bluerov2_alpha5.toml``;
the loop is the paper's controller (case 4 by default, Table 4's gains) with the thrusters'
allocation, thrust limits and lag and the joint motors' torque limits between the command and
the plant (`uvms_jax.actuators.thrusters_and_motors` as the `Loop`'s actuator, its
parameters the `LoopParams`' actuator field). Prints Table 5 and the actuators' metrics
(time at a limit, peak thrust, RMS wrench error, energy proxy).

    python examples/bluerov2_preset.py [--duration 10] [--allocation box_lsq|redistributed|clip] [--case 4]
"""

import argparse

import numpy as np

import uvms_jax as uv
from uvms_jax.actuators import actuator_metric_columns, actuator_metrics, thrusters_and_motors
from uvms_jax.presets import preset_actuators, preset_params, preset_scenario


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="horizon, s")
    ap.add_argument("--dt", type=float, default=0.0025, help="RK4 step, s")
    ap.add_argument("--allocation", default="box_lsq", choices=("box_lsq", "redistributed", "clip"))
    ap.add_argument("--case", type=int, default=4, choices=(1, 2, 3, 4))
    args = ap.parse_args(argv)
    uv.enable_precision("float64")
    p = preset_params()  # 6-DOF vehicle + the Alpha 5's joints
    sc = preset_scenario(params=p)
    act = preset_actuators(allocation=args.allocation, model_params=p)
    loop = uv.Loop(controller=uv.make_controller(args.case), actuator=thrusters_and_motors(), duration=args.duration, dt=args.dt)
    res = uv.simulate(loop, uv.LoopParams(sc, uv.paper_gains(p), uv.paper_clik_gains(), act))
    m = uv.compute_metrics(res.record)
    cols = actuator_metric_columns(actuator_metrics(res.record.actuator, res.record.t), p.vehicle_dofs, p.dof_names[p.n_vehicle :])
    print(f"{p.n_dof} DOF ({', '.join(p.dof_names)}), case {args.case}, {args.duration:g} s, allocation {args.allocation}")
    print("diverged:", bool(res.diverged))
    print("Table 5 [m, rad]:", np.asarray(m.E_ee))
    for name in ("thrusters.energy_proxy", *[k for k in cols if k.startswith("thrusters.peak_thrust.")]):
        value, unit = cols[name]
        print(f"{name}: {float(value):.4g} {unit}")
    return {"params": p, "actuator_params": act, "result": res, "metrics": m, "actuators": cols}


if __name__ == "__main__":
    main()
