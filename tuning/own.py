"""A controller of one's own for `uvms-tune`: ``--controller MODULE:FACTORY``.

The factory is a function of no arguments returning ``(controller, gains)``: a
`uvms_jax.control.Controller` that declares the gains it reads and their domains
(``Controller.gains``, ``Controller.domains``) and its initial gains (any NamedTuple or
dataclass with those fields, arrays of shape () or (N,)). MODULE is an importable module
(``mypkg.laws``) or a Python file (``laws.py`` or ``path/to/laws.py``). The tuner trains the
declared gains through the same closed loop, loss and held-out evaluation as the paper's
cases (`tuning.train.tune_case`), in the unconstrained maps of their domains
(`tuning.Parameterisation.for_controller`).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.util
import inspect
import sys
from pathlib import Path
from typing import Any, NamedTuple

from uvms_jax.control import Controller

from .errors import OptionError

__all__ = ["OwnController", "load_controller", "gains_fields", "gains_dict"]


class OwnController(NamedTuple):
    """What a factory gave: `controller`, its initial `gains`, the `spec` it was loaded
    from and `source`, the text of the file that defines it (part of the checkpoint key:
    an edited law does not resume an old run)."""

    controller: Controller
    gains: Any
    spec: str
    source: str


def gains_fields(gains) -> tuple[str, ...]:
    """The field names of a NamedTuple or dataclass of gains (empty for anything else)."""
    if hasattr(gains, "_fields"):
        return tuple(gains._fields)
    if dataclasses.is_dataclass(gains) and not isinstance(gains, type):
        return tuple(f.name for f in dataclasses.fields(gains))
    return ()


def gains_dict(gains) -> dict:
    """``{field: float | list[float]}`` of concrete gains of any NamedTuple or dataclass
    (the TOML form, as `uvms_jax.gains_to_dict` for the paper's `Gains`)."""
    import numpy as np

    return {k: np.asarray(getattr(gains, k)).tolist() for k in gains_fields(gains)}


def _module(name: str):
    """The module of a spec: a ``.py`` file (by path) or an importable module name."""
    if name.endswith(".py"):
        path = Path(name)
        if not path.is_file():
            raise OptionError("controller", f"{name!r}: no such file")
        key = f"uvms_tune_own_{abs(hash(str(path.resolve())))}"
        spec = importlib.util.spec_from_file_location(key, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        try:
            spec.loader.exec_module(module)
        except Exception as e:  # the user's module failed to run: named, one line
            del sys.modules[key]
            raise OptionError("controller", f"{name!r}: importing it raised {type(e).__name__}: {e}") from None
        return module
    try:
        return importlib.import_module(name)
    except ImportError as e:
        raise OptionError("controller", f"{name!r}: cannot import it ({e})") from None
    except Exception as e:
        raise OptionError("controller", f"{name!r}: importing it raised {type(e).__name__}: {e}") from None


@functools.cache
def load_controller(spec: str) -> OwnController:
    """Load ``MODULE:FACTORY`` and check what the factory returns (cached per spec, so the
    same `Controller` object, a static part of the loop, serves every call).

    **Raises:** `tuning.errors.OptionError` (field ``controller``) naming what is wrong: the
    form of `spec`, a module that cannot be imported, a missing factory, a factory that
    raises or returns something else than ``(Controller, gains)``, gains without the
    declared fields, a declared gain without a domain.
    """
    if not isinstance(spec, str) or spec.count(":") != 1 or not all(spec.split(":")):
        raise OptionError("controller", f"{spec!r}: expected MODULE:FACTORY (a module name or a .py file, and a function in it)")
    mod_name, attr = spec.split(":")
    module = _module(mod_name)
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise OptionError("controller", f"{spec!r}: {mod_name} has no function {attr!r}")
    try:
        made = factory()
    except Exception as e:
        raise OptionError("controller", f"{spec!r}: {attr}() raised {type(e).__name__}: {e}") from None
    if not (isinstance(made, tuple) and len(made) == 2 and isinstance(made[0], Controller)):
        raise OptionError("controller", f"{spec!r}: {attr}() must return (Controller, gains), got {type(made).__name__}")
    controller, gains = made
    if not controller.gains:
        raise OptionError("controller", f"{spec!r}: the controller declares no gains (Controller.gains, Controller.domains)")
    fields = gains_fields(gains)
    missing = [k for k in controller.gains if k not in fields]
    if missing:
        raise OptionError("controller", f"{spec!r}: the gains have no field(s) {missing} that the controller declares")
    undeclared = [k for k in controller.gains if k not in dict(controller.domains)]
    if undeclared:
        raise OptionError("controller", f"{spec!r}: the declared gain(s) {undeclared} have no domain (Controller.domains)")
    try:
        source = Path(inspect.getsourcefile(factory)).read_text()
    except (TypeError, OSError):
        source = ""
    return OwnController(controller, gains, spec, source)
