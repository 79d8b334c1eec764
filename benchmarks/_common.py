"""Shared helpers of the benchmarks: machine description, timing, precision, memory."""

from __future__ import annotations

import contextlib
import os
import platform
import resource
import statistics
import time

import numpy as np

__all__ = [
    "XLA_WORKAROUND",
    "apply_xla_workaround",
    "batch_sharding",
    "machine_info",
    "time_call",
    "precision",
    "cast_floats",
    "max_rss_mib",
    "fmt_rate",
]


#: XLA flag the suite sets by default. With jaxlib 0.10.2 on a 2-core CPU the vmapped
#: closed-loop rollout at batch >= 256 hangs in its first execution (every XLA worker thread
#: parked on a condition variable, the caller waiting for the result; reproduced 4 times,
#: batch 64 runs). Turning the concurrency-optimised thunk scheduler off avoids it (batch
#: 256 and 1024 ran); ``--xla_cpu_multi_thread_eigen=false`` or
#: ``--xla_cpu_use_xnnpack=false`` alone do not.
XLA_WORKAROUND = "--xla_cpu_enable_concurrency_optimized_scheduler=false"


def apply_xla_workaround() -> bool:
    """Append `XLA_WORKAROUND` to ``XLA_FLAGS`` unless the flag is already set; must run
    before JAX initialises its CPU backend. **Returns:** whether the flag was added."""
    import sys

    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_enable_concurrency_optimized_scheduler" in flags:
        return False
    if "jax" in sys.modules:
        import jax._src.xla_bridge as xb

        if getattr(xb, "_backends", None):
            raise RuntimeError("apply_xla_workaround: JAX's backend is already initialised")
    os.environ["XLA_FLAGS"] = (flags + " " + XLA_WORKAROUND).strip()
    return True


def batch_sharding(batch: int):
    """``(batched, replicated)`` `NamedSharding` pair over all devices (mesh axis
    ``"batch"``), or None with one device or a batch that does not divide evenly."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devs = jax.devices()
    if len(devs) < 2 or batch % len(devs):
        return None
    mesh = Mesh(np.array(devs), ("batch",))
    return NamedSharding(mesh, PartitionSpec("batch")), NamedSharding(mesh, PartitionSpec())


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_state() -> dict:
    """Commit of the checkout and whether uvms_jax has uncommitted changes (read-only git)."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "uvms_jax"], cwd=root, capture_output=True, text=True, timeout=10
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "uvms_jax_modified": None}
    return {"commit": head or None, "uvms_jax_modified": bool(dirty)}


def machine_info() -> dict:
    """CPU model, core counts, load, and the versions of Python, NumPy, JAX and MuJoCo."""
    import jax
    import jaxlib

    try:
        import mujoco

        mj = mujoco.__version__
    except ImportError:  # the `bench` extra is not installed
        mj = None
    from uvms_jax.runtime import usable_cores

    affinity = usable_cores()
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {
        "cpu": _cpu_model(),
        "logical_cores": os.cpu_count(),
        "usable_cores": affinity,
        "load_average_at_start": load,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "mujoco": mj,
        "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
        **_git_state(),
    }


def time_call(fn, *, min_time: float = 1.0, min_reps: int = 3, max_reps: int = 1000, warmup: bool = True) -> dict:
    """Wall-clock time of ``fn()`` (which must block until its result is ready).

    ``fn`` is called once to warm up (not timed; skip with ``warmup=False`` when the caller
    has just run it), then repeatedly until both `min_reps` calls and `min_time` seconds
    have passed.

    **Returns:** ``{"best", "median", "reps"}`` in seconds per call. The tables use the best
    call: on a shared machine it is the least disturbed one.
    """
    if warmup:
        fn()
    times = []
    start = time.perf_counter()
    while len(times) < max_reps and (len(times) < min_reps or time.perf_counter() - start < min_time):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"best": min(times), "median": statistics.median(times), "reps": len(times)}


@contextlib.contextmanager
def precision(dtype: str):
    """Run JAX in float64 (``jax_enable_x64`` on) or float32 (off) inside the block.

    float32 runs with x64 *off*: with x64 on, uvms_jax promotes float32 leaves to float64
    where it meets NumPy float64 constants (and ``jax.jvp`` then refuses mixed dtypes).
    """
    import jax

    if dtype not in ("float64", "float32"):
        raise ValueError(f"dtype = {dtype!r}: allowed values are ('float64', 'float32')")
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", dtype == "float64")
    try:
        yield np.dtype(dtype)
    finally:
        jax.config.update("jax_enable_x64", old)


def cast_floats(tree, dtype):
    """Cast every floating leaf of a pytree to `dtype` (integer leaves, e.g. seeds, kept)."""
    import jax
    import jax.numpy as jnp

    def cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(cast, tree)


def max_rss_mib() -> float:
    """Peak resident set size of this process so far, MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def fmt_rate(x) -> str:
    """Steps per second, compact: 572, 5370, 4.78e4."""
    if x is None:
        return "-"
    if x >= 1e4:
        m, e = f"{x:.3e}".split("e")
        return f"{m}e{int(e)}"
    return f"{x:.0f}" if x >= 100 else f"{x:.3g}"
