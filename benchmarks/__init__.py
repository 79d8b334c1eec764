"""Benchmarks of uvms_jax against MuJoCo and a plain NumPy closed loop.

One command runs everything on one machine and writes `results.json` and `results.md`
beside this file:

    python -m benchmarks.run            # full suite (a few minutes on 2 CPU cores)
    python -m benchmarks.run --quick    # smoke version (short horizons, small batches)

- `benchmarks.mujoco_model`: an MJCF model of the same UVMS, generated from `UVMSParams`.
- `benchmarks.numpy_baseline`: the paper's closed loop (CLIKA, multibody dynamics, ESO,
  case-4 controller, RK4) written plainly in NumPy, checked against uvms_jax in
  ``tests/test_numpy_baseline.py``.
- `benchmarks.profile_step`: XLA cost analysis and per-component timings of one step.

Importing this package imports neither JAX settings nor MuJoCo; every module enables what it
needs in its entry point.
"""
