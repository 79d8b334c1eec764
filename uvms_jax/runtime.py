"""Process-level settings made by entry points (never on ``import uvms_jax``).

- `enable_precision`: float64 (or float32) for JAX; `warn_if_float32`: the one-time warning
  when float32 is in effect and nobody chose it (`paper_params` and `preset_params` call it).
- `enable_compilation_cache`: JAX's persistent compilation cache in a per-user folder, so a
  second run of a command (or of the test suite) loads its compiled programs instead of
  compiling them again. Off with the environment variable ``UVMS_JAX_NO_CACHE=1`` or the
  commands' ``--no-cache``; ``UVMS_JAX_CACHE_DIR`` moves it. Its entries are written
  atomically and a damaged one is dropped (`guard_cache_entries`).
- `usable_cores`, `force_cpu_devices`: split the CPU into one XLA device per core.
- `program_cache`, `release_programs`, `memory_mappings`: the library's caches of compiled
  programs, dropping them with JAX's own, and the count that says when. Every loaded XLA:CPU program holds memory mappings (about
  750 for a closed-loop rollout, up to 2700 for its gradient), and Linux allows 65,530 per
  process (``vm.max_map_count``): a process that keeps a hundred or so distinct programs
  loaded dies in the next load. A long session that builds many loops calls
  `release_programs` now and then (the persistent cache brings back a program needed again).
"""

from __future__ import annotations

import functools
import gc
import os
import warnings
from pathlib import Path

__all__ = [
    "PRECISIONS",
    "enable_precision",
    "warn_if_float32",
    "Float32Warning",
    "enable_compilation_cache",
    "guard_cache_entries",
    "cache_dir",
    "usable_cores",
    "check_cpu_devices",
    "force_cpu_devices",
    "program_cache",
    "release_programs",
    "memory_mappings",
]

#: The floating-point precisions of the entry points.
PRECISIONS = ("float64", "float32")


_PRECISION_CHOSEN = False  # enable_precision was called: float32, if in effect, was asked for
_FLOAT32_WARNED = False


def enable_precision(precision: str = "float64") -> None:
    """Enable float64 in JAX for ``"float64"``, or keep JAX's float32 for ``"float32"``
    (entry points and tests call this; importing the package does not). Either call
    also records that the precision was chosen, which silences `warn_if_float32`."""
    global _PRECISION_CHOSEN
    import jax

    if precision not in PRECISIONS:
        raise ValueError(f"precision = {precision!r}: allowed values are {PRECISIONS}")
    jax.config.update("jax_enable_x64", precision == "float64")
    _PRECISION_CHOSEN = True


class Float32Warning(UserWarning):
    """The process computes in float32 without having asked for it."""


def warn_if_float32() -> bool:
    """Warn once per process when JAX computes in float32 and nobody chose it: neither
    `enable_precision` was called nor ``JAX_ENABLE_X64`` set. The paper's tables and the
    suite's bounds hold in float64; float32 rounding (about 1e-7 relative) grows through
    the discontinuous sat and sign of the controllers over a 50 s rollout.

    **Returns:** True when it warned (this call), else False.
    """
    global _FLOAT32_WARNED
    import jax

    if _FLOAT32_WARNED or _PRECISION_CHOSEN or "JAX_ENABLE_X64" in os.environ or jax.config.read("jax_enable_x64"):
        return False
    _FLOAT32_WARNED = True
    warnings.warn(
        "uvms_jax is computing in float32, JAX's default: call uvms_jax.enable_precision('float64') before building "
        "parameters (as uvms-sim, uvms-sweep and uvms-tune do), or enable_precision('float32') to keep float32 "
        "and silence this warning",
        Float32Warning,
        stacklevel=3,
    )
    return True


def cache_dir() -> Path:
    """The persistent compilation cache folder: ``$UVMS_JAX_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/uvms_jax/jax`` (``~/.cache/uvms_jax/jax``)."""
    env = os.environ.get("UVMS_JAX_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "uvms_jax" / "jax"


def enable_compilation_cache(enabled: bool = True) -> Path | None:
    """Turn on JAX's persistent compilation cache: every compiled program is stored and
    reused across processes, the small ones too (the hundred or so one-operation programs of
    the eager initial-pose solve take 4 s to compile and 0.1 s to read back).

    Disabled when `enabled` is False or the environment sets ``UVMS_JAX_NO_CACHE`` to a
    non-empty value other than ``0``. A folder that cannot be created disables the cache
    (compilation still works, only slower on the next run).

    **Returns:** the cache folder in use, or None.
    """
    flag = os.environ.get("UVMS_JAX_NO_CACHE", "")
    if not enabled or (flag and flag != "0"):
        return None
    import jax

    path = cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    guard_cache_entries()
    from .reliability import remove_stale_temporaries

    remove_stale_temporaries(path, alone=False)  # entries a killed process was writing
    return path


def guard_cache_entries() -> bool:
    """Make JAX's persistent cache survive a process killed while it writes an entry.

    JAX writes an entry in place (``LRUCache.put``), so a kill leaves a truncated file that
    every later run fails to read (with a warning per program, even with ``--quiet``) and
    never replaces. Here an entry is written to a temporary file of this host and process
    (``NAME.tmp-HOST-PID``) and renamed into place, and an entry read back is first
    decompressed: one that does not decompress (truncated) is removed and counts as a miss,
    so the program is compiled and stored again. Entries of a size-bounded cache (JAX's own
    eviction, ``jax_compilation_cache_max_size``) are written by JAX as before.

    **Returns:** whether the guard is in place (False with a JAX without these internals).
    """
    try:
        from jax._src import compilation_cache as cc
        from jax._src import lru_cache
    except ImportError:  # pragma: no cover - another JAX layout
        return False
    cls = getattr(lru_cache, "LRUCache", None)
    suffix = getattr(lru_cache, "_CACHE_SUFFIX", None)
    if cls is None or suffix is None or not hasattr(cc, "decompress_executable"):
        return False
    if getattr(cls, "_uvms_guarded", False):
        return True
    get, put = cls.get, cls.put

    def guarded_get(self, key):
        val = get(self, key)
        if val is None:
            return None
        try:
            cc.decompress_executable(val)
        except Exception:  # a truncated or damaged entry: drop it, compile again
            try:
                (self.path / f"{key}{suffix}").unlink()
            except OSError:
                pass
            return None
        return val

    def guarded_put(self, key, value):
        if not key or getattr(self, "eviction_enabled", True):
            return put(self, key, value)
        from .reliability import tmp_path

        path = self.path / f"{key}{suffix}"
        if path.exists():
            return None
        tmp = tmp_path(path)
        try:
            tmp.write_bytes(value)
            os.replace(tmp, path)
        except OSError:
            try:
                tmp.unlink()
            except OSError:
                pass
        return None

    cls.get, cls.put, cls._uvms_guarded = guarded_get, guarded_put, True
    return True


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask; all cores off Linux)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def check_cpu_devices(k) -> None:
    """Raise ``ValueError`` naming ``--cpu-devices`` unless `k` is None or a device count in
    [1, usable cores] (the option of ``uvms-sim`` and ``uvms-sweep``)."""
    cores = usable_cores()
    if k is not None and not 1 <= k <= cores:
        raise ValueError(f"--cpu-devices = {k}: this machine has {cores} usable cores; allowed range is [1, {cores}]")


def force_cpu_devices(k: int) -> None:
    """Ask XLA for `k` host CPU devices (one thread each), so that sharding the batch over
    them uses `k` cores. Effective only before JAX initialises its backends; an explicit
    ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS`` wins."""
    flags = os.environ.get("XLA_FLAGS", "")
    if k > 1 and "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={k}".strip()


_PROGRAM_CACHES: list = []


def program_cache(fn):
    """``functools.cache`` for a function that builds compiled programs, registered so that
    `release_programs` can empty it."""
    cached = functools.cache(fn)
    _PROGRAM_CACHES.append(cached)
    return cached


def release_programs() -> None:
    """Drop every compiled program this process holds: the library's program caches
    (`program_cache`) and JAX's (``jax.clear_caches``), then collect them, so that their
    memory and their memory mappings are returned (module docstring). Programs needed again
    are traced again and read back from the persistent cache."""
    import jax

    for cached in _PROGRAM_CACHES:
        cached.cache_clear()
    jax.clear_caches()
    gc.collect()


def memory_mappings() -> int:
    """This process's memory mappings, the count Linux bounds by ``vm.max_map_count``
    (0 where ``/proc`` does not list them)."""
    try:
        with open(f"/proc/{os.getpid()}/maps") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0
