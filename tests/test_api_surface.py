"""What a new user meets first: the names of the package, their docstrings, and the small
conveniences around them (`paper_gains` of a model, `Metrics` by the tables' names, the
float32 warning, `uvms_jax.presets` after ``import uvms_jax``)."""

import importlib
import inspect
import re
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

import uvms_jax as uv

#: The public modules: their ``__all__`` (or, without one, their non-underscore names).
PUBLIC_MODULES = (
    "uvms_jax",
    "uvms_jax.kinematics",
    "uvms_jax.dynamics",
    "uvms_jax.observer",
    "uvms_jax.control",
    "uvms_jax.actuators",
    "uvms_jax.presets",
    "uvms_jax.simulation",
    "uvms_jax.integrators",
    "uvms_jax.runtime",
    "uvms_jax.results",
    "sweeps",
    "tuning",
)


def undocumented(module) -> list[str]:
    """The public functions and classes of `module` without a docstring of their own (a
    NamedTuple's generated ``Name(field, ...)`` is none; constants such as `RK4` are
    documented where they are defined, by their module)."""
    names = getattr(module, "__all__", None) or [n for n in dir(module) if not n.startswith("_")]
    bad = []
    for name in names:
        obj = getattr(module, name)
        if inspect.isclass(obj):
            doc = obj.__dict__.get("__doc__")
            if doc and re.fullmatch(rf"{re.escape(obj.__name__)}\(.*\)", doc.strip(), re.S):
                doc = None
        elif inspect.isfunction(obj):
            doc = obj.__doc__
        else:
            continue
        if not (doc and doc.strip()):
            bad.append(f"{module.__name__}.{name}")
    return bad


def test_every_public_name_has_a_docstring():
    bad = [name for m in PUBLIC_MODULES for name in undocumented(importlib.import_module(m))]
    assert not bad, "public names without a docstring:\n" + "\n".join(bad)


def test_the_docstring_check_sees_a_missing_one():
    mod = type(sys)("fake")
    exec("from typing import NamedTuple\ndef f(): pass\nclass T(NamedTuple):\n    a: int\ndef g():\n    'doc'\n", mod.__dict__)
    mod.__all__ = ["f", "T", "g"]
    assert undocumented(mod) == ["fake.f", "fake.T"]


# ------------------------------------------------------------------------------ paper_gains
def test_paper_gains_takes_the_model():
    p6 = uv.paper_params(vehicle_dofs=("x", "y", "z", "phi", "theta", "psi"))
    assert p6.n_dof == 12
    for model in (p6, uv.paper_scenario(p6)):
        g = uv.paper_gains(model)
        assert g.c1.shape == (12,) and g.rho1.shape == ()
    assert uv.paper_gains().c1.shape == (10,)  # Section 4
    assert uv.paper_gains(n=3).c1.shape == (3,)
    assert uv.paper_gains(7).c1.shape == (7,)  # a count still works positionally
    # the same Table 4 values whatever the count
    np.testing.assert_array_equal(np.asarray(uv.paper_gains(p6).c1[:10]), np.asarray(uv.paper_gains().c1))


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        ((0,), {}, "integer >= 1"),
        ((2.5,), {}, "integer >= 1"),
        ((True,), {}, "integer >= 1"),
        (("4",), {}, "integer >= 1"),
        ((10,), {"n": 10}, "not both"),
    ],
)
def test_paper_gains_refuses_bad_input(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        uv.paper_gains(*args, **kwargs)


# ------------------------------------------------------------------------------ Metrics
def test_metrics_by_the_tables_names():
    n = 10
    m = uv.Metrics(
        E_ee=jnp.arange(6.0),
        E_tau=10.0 + jnp.arange(n),
        E_d=20.0 + jnp.arange(n),
        settling=jnp.zeros(6),
        chattering=jnp.zeros(n),
    )
    assert [float(getattr(m, f"E_{k}")) for k in ("x", "y", "z", "phi", "theta", "psi")] == [0, 1, 2, 3, 4, 5]
    t = m.table()
    assert list(t)[:6] == ["E_x", "E_y", "E_z", "E_phi", "E_theta", "E_psi"]
    assert float(t["E_tau4"]) == 13.0 and float(t["E_d9"]) == 28.0 and len(t) == 6 + 2 * n
    assert "E_d1" not in m._replace(E_d=None).table()  # a controller without an observer
    batch = uv.Metrics(*(jnp.stack([x, 2 * x]) for x in m))  # leading batch axes are kept
    np.testing.assert_array_equal(np.asarray(batch.E_psi), [5.0, 10.0])
    np.testing.assert_array_equal(np.asarray(batch.table()["E_tau1"]), [10.0, 20.0])


# ------------------------------------------------------------------------------ fresh process
def test_fresh_import_presets_and_the_float32_warning():
    """In a new process: `uvms_jax.presets` is there after ``import uvms_jax``; building the
    model in JAX's float32 without having chosen it warns once (not on the second call);
    after `enable_precision` (either precision) nothing warns."""
    code = textwrap.dedent(
        """
        import warnings
        import uvms_jax as uv
        assert uv.presets.preset_params.__doc__
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            uv.paper_params(); uv.paper_params(); uv.presets.preset_params()
        assert [type(x.message).__name__ for x in w] == ["Float32Warning"], w
        assert "enable_precision('float64')" in str(w[0].message)
        assert w[0].filename == "<string>", w[0].filename  # points at the caller's line
        """
    )
    chosen = textwrap.dedent(
        """
        import warnings
        import uvms_jax as uv
        uv.enable_precision("float32")
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            uv.paper_params()
        """
    )
    env = {k: v for k, v in __import__("os").environ.items() if k != "JAX_ENABLE_X64"}
    for src in (code, chosen):
        out = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, env=env)
        assert out.returncode == 0, out.stderr[-3000:]


#: The functions about the evaluation itself: they take or return the choice.
_EVALUATION_TOOLS = {"with_evaluation", "is_recursive", "resolve_method", "calls_lapack", "batch_mode", "check_method", "chunk_batching"}


def test_no_public_function_takes_the_evaluation_as_an_argument():
    """The evaluation is one field, ``UVMSParams.evaluation`` (a closed loop sets it from
    ``Loop.evaluation``): no public function of the package takes it, or any other
    ``method`` string, as a parameter; only the functions about the choice itself do."""
    bad = []
    for m in PUBLIC_MODULES:
        module = importlib.import_module(m)
        for name in getattr(module, "__all__", None) or [n for n in dir(module) if not n.startswith("_")]:
            obj = getattr(module, name)
            if not inspect.isfunction(obj) or name in _EVALUATION_TOOLS:
                continue
            taken = {"method", "dynamics_method", "evaluation"} & set(inspect.signature(obj).parameters)
            bad += [f"{m}.{name}({p}=...)" for p in sorted(taken)]
    assert not bad, "public functions taking the evaluation as an argument:\n" + "\n".join(bad)
