"""The closed loop's data: its state (`SimState`, and `DigitalState` with the digital
controller's `Hold` and `SensorBuffer`), its record (`Record`) and a rollout's result
(`RolloutResult`), with `state_names` naming the components the divergence guard reports.
The loop itself (`Loop`, `init`, `step`, `simulate`) is `closed_loop`."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import numpy as np

from .labels import path_name

__all__ = ["SimState", "Hold", "SensorBuffer", "DigitalState", "Record", "RolloutResult", "state_names"]


class SimState(NamedTuple):
    """The augmented closed-loop state: plant, CLIKA reference, controller, actuators."""

    zeta: Any
    zeta_dot: Any
    zeta_r: Any
    controller: Any
    actuator: Any = ()


class Hold(NamedTuple):
    """What one control sample computes and the zero-order hold keeps over its period.

    - `tau_zeta`: the commanded generalised input M_hat(zeta_m) u, held (the actuator
      stage's request); `u`: the commanded acceleration (Eq. 19's u);
    - `zeta_r_dot`, `zeta_r_ddot`, `clik_error`: the CLIKA at the sample (Eqs. 9-11);
    - `controller_dot`: the controller state's derivative at the sample (the Euler step
      taken at the next sample);
    - `zeta_m`, `zeta_dot_m`: the measurement the controller used (noisy, delayed);
    - `aux`: the controller's diagnostics at the sample.
    """

    tau_zeta: Any
    u: Any
    zeta_r_dot: Any
    zeta_r_ddot: Any
    clik_error: Any
    controller_dot: Any
    zeta_m: Any
    zeta_dot_m: Any
    aux: Any


class SensorBuffer(NamedTuple):
    """The sensor delay line: the last K samples, oldest first, each (K, N)."""

    zeta: Any
    zeta_dot: Any


class DigitalState(NamedTuple):
    """The state of the loop with a digital controller (``cfg.control_rate`` set).

    - `zeta`, `zeta_dot`, `actuator`: the plant and the actuators (continuous, integrated
      with ``dt``);
    - `zeta_r`, `controller`: the CLIKA reference and the controller's state at the last
      sample instant t_k (advanced by forward Euler at t_k+1, from `hold`);
    - `hold`: the `Hold` of the last sample;
    - `sensor`: the `SensorBuffer` of the last K = ``cfg.sensor_delay`` samples, oldest
      first (``()`` without delay).
    """

    zeta: Any
    zeta_dot: Any
    zeta_r: Any
    controller: Any
    actuator: Any
    hold: Any
    sensor: Any


class Record(NamedTuple):
    """Time series sampled every ``record_dt`` (leading axis: samples at t = 0 ... duration).

    - `t`; `x_d`, `x_E`: desired and actual end-effector pose [p, phi, theta, psi] (6,);
      `e_E`: x_E - x_d with angle differences wrapped to (-pi, pi];
    - `zeta`, `zeta_dot`, `zeta_r`, `zeta_r_dot`, `zeta_r_ddot`: (N,);
    - `tau_zeta`: the generalised input the plant receives; `tau`: its body-frame form
      J^-T tau_zeta (Table 6);
    - `d`: the true lumped disturbance (Eq. 18);
    - `sigma_min`: smallest singular value of J_E(zeta_r) (CLIKA conditioning);
    - `clik_error`: the CLIKA reconstruction error (6,);
    - `controller`: the controller's state (for the paper's cases a `ControllerState`: the
      adaptive chi_hat is ``controller.chi_hat``);
    - `aux`: the controller's diagnostics (for the paper's cases a `ControllerAux`: the
      ESO estimate ``aux.d_hat``, the sliding variable ``aux.s``, ``aux.z2``, ...);
    - `actuator`: the actuator stage's diagnostics (``()`` for the identity).

    With a digital controller (`DigitalState`) `zeta_r`, `zeta_r_dot`, `zeta_r_ddot`,
    `clik_error`, `controller` and `aux` are those of the last control sample at or before
    `t`, `tau_zeta` is the held command through the actuators, and `d` is Eq. (18) with the
    held u and F at the true state.
    """

    t: Any
    x_d: Any
    x_E: Any
    e_E: Any
    zeta: Any
    zeta_dot: Any
    zeta_r: Any
    zeta_r_dot: Any
    zeta_r_ddot: Any
    tau_zeta: Any
    tau: Any
    d: Any
    sigma_min: Any
    clik_error: Any
    controller: Any
    aux: Any
    actuator: Any


class RolloutResult(NamedTuple):
    """A rollout's record and its health.

    - `record`: `Record`.
    - `diverged`: bool; `fail_time`: time of the first failing step, s (-1 if none);
      `fail_index`: index into `state_names(...)` of the first bad component (-1 if none).
      After a failure the state is frozen, so the record stays finite; a state that is not
      finite from the start gives a record of zeros, flagged diverged at t = 0.
    """

    record: Record
    diverged: Any
    fail_time: Any
    fail_index: Any


def state_names(state, dof_names=None) -> list[str]:
    """Names of the flattened components of a pytree (e.g. a `SimState`, or its shapes from
    ``jax.eval_shape``), in the order of ``ravel_pytree``: the pytree path, and an index
    per entry, with the coordinate names (`dof_names`) on every axis of length N.

    E.g. ``zeta[psi]``, ``controller.eso.d_hat[q3]``, ``controller.chi_hat[q1,x]``.
    """
    names = []
    n = None if dof_names is None else len(dof_names)
    for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0]:
        base = path_name(path)
        shape = tuple(np.shape(leaf))
        if not shape:
            names.append(base)
            continue
        for idx in np.ndindex(*shape):
            labels = [dof_names[i] if n is not None and size == n else str(i) for i, size in zip(idx, shape)]
            names.append(f"{base}[{','.join(labels)}]")
    return names
