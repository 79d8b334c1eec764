"""Where the time of one uvms_jax step goes: XLA cost analysis, HLO size, component timings.

    python -m benchmarks.profile_step [--quick] [--batch 256]

Prints, for one closed-loop RK4 step and one plant-only RK4 step (and for the vector fields
inside them), ``jax.jit(f).lower(...).compile().cost_analysis()`` (flops, transcendentals,
bytes accessed) and the size of the program (StableHLO ops before, HLO instructions after
XLA's optimisation, the most frequent opcodes). XLA counts a while loop's body once, so the
RK4 steps written as a four-stage ``lax.scan`` (as the rollout does) report about one stage;
the unrolled plant step (`uvms_jax._integrators.rk4_step`) reports all four.

Then it times each part of the closed-loop vector field jitted alone, on one scenario and
vmapped over a batch: the CLIKA with its derivative (`clik_acceleration`), the nominal and
true-plant dynamics (`plant_terms`), the two linear solves, the case-4 controller with the
ESO, the kinematics pieces, and the whole `vector_field`. Each timing is the body of a
``lax.scan`` of many iterations whose input depends on the iteration counter (so nothing is
hoisted and no per-call dispatch is counted); parameters and gains are arguments, not
constants (nothing is constant-folded that a parameter sweep could not batch).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import re
import time

import numpy as np

from ._common import precision

__all__ = ["cost_report", "component_timings", "profile", "main"]


_BOOKKEEPING = {"parameter", "constant", "bitcast", "tuple", "get-tuple-element"}


def _opcode(line: str):
    """Opcode of one HLO instruction line (``%x = TYPE opcode(...)``), or None."""
    m = re.match(r"\s*(?:ROOT\s+)?%[\w.\-]+\s*=\s*", line)
    if not m:
        return None
    rest = line[m.end() :]
    if rest.startswith("("):  # tuple type: skip to its matching parenthesis
        depth = 0
        for i, ch in enumerate(rest):
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0:
                rest = rest[i + 1 :]
                break
    else:
        rest = rest.split(" ", 1)[1] if " " in rest else ""
    m = re.match(r"\s*([a-z][\w\-]*)\(", rest)
    return m.group(1) if m else None


def _hlo_counts(lowered, compiled) -> dict:
    """Program size: StableHLO ops before optimisation; HLO instructions after it, all
    computations (fused ones included), and the most frequent non-bookkeeping opcodes."""
    n_shlo = len(re.findall(r"\bstablehlo\.[a-z_]+", lowered.as_text()))
    ops = collections.Counter()
    for line in compiled.as_text().splitlines():
        op = _opcode(line)
        if op:
            ops[op] += 1
    work = collections.Counter({k: v for k, v in ops.items() if k not in _BOOKKEEPING})
    return {
        "stablehlo_ops": n_shlo,
        "hlo_instructions": int(sum(ops.values())),
        "hlo_fusions": int(ops.get("fusion", 0)),
        "hlo_while_loops": int(ops.get("while", 0)),
        "hlo_top_opcodes": dict(work.most_common(10)),
    }


def _cost(compiled) -> dict:
    ca = compiled.cost_analysis()
    if isinstance(ca, (list, tuple)):
        ca = ca[0] if ca else {}
    ca = ca or {}
    return {k: float(ca.get(k, float("nan"))) for k in ("flops", "transcendentals", "bytes accessed")}


def _analyse(fn, *args) -> dict:
    import jax

    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    return {"lower_s": t1 - t0, "compile_s": t2 - t1, **_cost(compiled), **_hlo_counts(lowered, compiled)}


def _context(dtype):
    """Paper scenario, gains, a generic closed-loop state and the configuration."""
    import jax
    import jax.numpy as jnp

    import uvms_jax as U
    from uvms_jax.simulation import init_state

    from .bench_closed_loop import DT, _setup

    sc, gains, clik = _setup(dtype)
    cfg = U.SimConfig(case=4, dt=DT)
    y = init_state(cfg, sc, gains)
    rng = np.random.default_rng(1)
    # a generic state: nonzero velocities, errors and observer/adaptive states
    y = jax.tree_util.tree_map(lambda x: x + jnp.asarray(0.02 * rng.standard_normal(x.shape), x.dtype), y)
    return cfg, sc, gains, clik, y


def _steps(cfg):
    """The RK4 steps: closed loop (the rollout's stage-scan form) and plant only."""
    import jax.numpy as jnp

    from uvms_jax import forward_dynamics
    from uvms_jax.integrators import rk4_step
    from uvms_jax.simulation import vector_field

    from .bench_plant import _rk4_scan

    def cl_rhs(ctx, t, y):
        sc, gains, clik = ctx
        return vector_field(cfg, sc, gains, clik)(t, y)

    def cl_step(ctx, t, y):
        h = jnp.asarray(cfg.dt, t.dtype)
        return _rk4_scan(lambda s, x: cl_rhs(ctx, s, x), t, y, h)

    def plant_rhs(params, z, zd, tau):
        return forward_dynamics(params, z, zd, tau, true_plant=True)

    def plant_step(params, z, zd, tau, *, unrolled=False):
        h = jnp.asarray(cfg.dt, z.dtype)
        f = lambda s, x: (x[1], plant_rhs(params, x[0], x[1], tau))
        return (rk4_step if unrolled else _rk4_scan)(f, 0.0 * h, (z, zd), h)

    return cl_rhs, cl_step, plant_rhs, plant_step


def cost_report(dtype: str = "float64", *, quick: bool = False, log=print) -> dict:
    """XLA cost analysis and HLO size of the closed-loop and plant-only steps and fields."""
    import jax.numpy as jnp

    with precision(dtype) as dt:
        cfg, sc, gains, clik, y = _context(dt)
        cl_rhs, cl_step, plant_rhs, plant_step = _steps(cfg)
        t = jnp.asarray(0.3, dt)
        ctx = (sc, gains, clik)
        tau = jnp.zeros_like(y.zeta)
        p = sc.plant_params
        out = {}
        items = [
            ("closed-loop RK4 step (stage scan: counts ~1 stage)", cl_step, (ctx, t, y)),
            ("vector_field (one evaluation)", cl_rhs, (ctx, t, y)),
            ("plant-only RK4 step (stage scan: counts ~1 stage)", plant_step, (p, y.zeta, y.zeta_dot, tau)),
            ("plant-only RK4 step (unrolled rk4_step: 4 stages)", lambda *a: plant_step(*a, unrolled=True), (p, y.zeta, y.zeta_dot, tau)),
            ("forward_dynamics (plant RHS, one evaluation)", plant_rhs, (p, y.zeta, y.zeta_dot, tau)),
        ]
        if quick:  # the two vector fields only
            items = [items[1], items[4]]
        for name, fn, args in items:
            r = _analyse(fn, *args)
            out[name] = r
            log(
                f"  {name}:\n    flops {r['flops']:.4g}, transcendentals {r['transcendentals']:.4g}, "
                f"bytes accessed {r['bytes accessed']:.4g}; StableHLO ops {r['stablehlo_ops']}, "
                f"HLO instructions {r['hlo_instructions']} (fusions {r['hlo_fusions']}, while {r['hlo_while_loops']}); "
                f"compile {r['compile_s']:.1f} s\n    top opcodes {r['hlo_top_opcodes']}"
            )
    return out


def _loop_time(fn, dyn, ctx, *, batch: int | None, n_iter: int, min_time: float, mode: str = "vmap") -> float:
    """Seconds per call of ``fn(*dyn, ctx)``; with `batch`, of the batch of `batch` members,
    batched by ``jax.vmap`` (``mode="vmap"``) or looped over by ``lax.map`` (``"map"``)."""
    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    from ._common import time_call

    flat0, unravel = ravel_pytree(dyn)
    eps = jnp.asarray(1e-7, flat0.dtype)

    def one(x, ctx):
        return fn(*unravel(x), ctx)

    if batch is None:
        f = one
    elif mode == "vmap":
        f = jax.vmap(one, in_axes=(0, None))
    else:
        f = lambda xs, ctx: jax.lax.map(lambda x: one(x, ctx), xs)
    x0 = flat0 if batch is None else jnp.broadcast_to(flat0, (batch,) + flat0.shape)

    def loop(x0, ctx):
        def body(acc, i):
            out = f(x0 + eps * i.astype(x0.dtype), ctx)
            leaves = [jnp.sum(v) for v in jax.tree_util.tree_leaves(out) if jnp.issubdtype(v.dtype, jnp.floating)]
            return acc + sum(leaves), None

        acc, _ = jax.lax.scan(body, jnp.zeros((), x0.dtype), jnp.arange(n_iter))
        return acc

    compiled = jax.jit(loop).lower(x0, ctx).compile()
    tm = time_call(lambda: jax.block_until_ready(compiled(x0, ctx)), min_time=min_time)
    return tm["best"] / n_iter


def _model_and_plant(model, plant, zeta, zeta_dot):
    """Nominal and true-plant terms as the closed loop computes them (one shared kinematics
    pass where uvms_jax has `model_and_plant_terms`, else two `plant_terms` calls)."""
    from uvms_jax.dynamics import model_and_plant_terms

    return model_and_plant_terms(model, plant, zeta, zeta_dot)


def _model_and_plant_precomputed(model, plant, bm_model, bm_plant, zeta, zeta_dot):
    """What-if: `model_and_plant_terms` with the constant body mass matrices computed once,
    outside the vector field (uvms_jax recomputes them from the parameters at every call)."""
    from uvms_jax import dynamics as mbd

    kt = mbd.kinematic_terms(model, zeta, zeta_dot)
    nom = mbd.terms_from_kinematics(model, kt, zeta_dot, bm_model)
    tru = mbd.terms_from_kinematics(plant, kt, zeta_dot - mbd.current_velocity(plant, zeta_dot.dtype), bm_plant)
    return nom, mbd.scale_terms(plant, tru)


def _depends(params, x):
    """`params` with a zero that depends on `x` added to one leaf: keeps a parameter-only
    computation inside the timing loop (XLA would hoist it out otherwise)."""
    return params.replace(arm=params.arm.replace(density=params.arm.density + 0.0 * x))


def component_timings(
    dtype: str = "float64", *, batch: int = 256, n_iter: int = 100, min_time: float = 0.5, quick: bool = False, log=print
) -> dict:
    """Per-evaluation time of each part of the closed-loop vector field, single and batched.

    Besides the parts of the field: ``body_mass_matrices`` (constant, but recomputed from the
    parameters at every call) and a *what-if* -- the model and plant terms with those
    matrices computed once -- and, for the two vector fields, the batch looped over by
    ``lax.map`` instead of ``vmap``.

    **Returns:** ``{name: {"single_us", "batched_us_per_member"[, "map_us_per_member"]}}``.
    """
    import jax.numpy as jnp

    import uvms_jax as U
    from uvms_jax.control import ControlInputs, make_controller
    from uvms_jax.dynamics import model_and_plant_terms, plant_terms
    from uvms_jax.kinematics import body_jacobians
    from uvms_jax.simulation import vector_field

    with precision(dtype) as dt:
        cfg, sc, gains, clik, y = _context(dt)
        ctrl = make_controller(4)
        t = jnp.asarray(0.3, dt)
        M0 = U.mass_matrix(sc.params, y.zeta)
        inputs = ControlInputs(e1=y.zeta - y.zeta_r, z1=y.zeta_dot, zeta_r_ddot=0.1 * y.zeta, F=0.1 * y.zeta_dot)
        parts = {
            "vector_field (whole vector field)": (lambda t, y, c: vector_field(cfg, c[0], c[1], c[2])(t, y), (t, y), (sc, gains, clik)),
            "vector_field, dynamics_method='recursive'": (
                lambda t, y, c: vector_field(dataclasses.replace(cfg, dynamics_method="recursive"), c[0], c[1], c[2])(t, y),
                (t, y),
                (sc, gains, clik),
            ),
            "clik_acceleration evaluation='recursive'": (
                lambda zr, t, c: U.clik_acceleration(U.with_evaluation(c[0].params, "recursive"), c[1], c[0].trajectory, zr, t),
                (y.zeta_r, t),
                (sc, clik),
            ),
            "model_and_plant_terms evaluation='recursive'": (
                lambda z, zd, c: model_and_plant_terms(U.with_evaluation(c[0], "recursive"), U.with_evaluation(c[1], "recursive"), z, zd),
                (y.zeta, y.zeta_dot),
                (sc.params, sc.plant_params),
            ),
            "clik_acceleration (CLIKA + its jvp)": (
                lambda zr, t, c: U.clik_acceleration(c[0].params, c[1], c[0].trajectory, zr, t),
                (y.zeta_r, t),
                (sc, clik),
            ),
            "model_and_plant_terms (both, shared kinematics)": (
                lambda z, zd, c: _model_and_plant(c[0], c[1], z, zd),
                (y.zeta, y.zeta_dot),
                (sc.params, sc.plant_params),
            ),
            "plant_terms nominal (M_hat, bias)": (
                lambda z, zd, p: plant_terms(p, z, zd, true_plant=False),
                (y.zeta, y.zeta_dot),
                sc.params,
            ),
            "plant_terms true (M, bias, current)": (
                lambda z, zd, p: plant_terms(p, z, zd, true_plant=True),
                (y.zeta, y.zeta_dot),
                sc.plant_params,
            ),
            "2 linear solves (N x N)": (lambda M, b, _: (jnp.linalg.solve(M, b), jnp.linalg.solve(1.1 * M, b)), (M0, y.zeta_dot), ()),
            "controller case 4 + ESO": (lambda st, inp, g: ctrl.dynamics(g, st, inp), (y.controller, inputs), gains),
            "forward_kinematics + ee_jacobian": (lambda z, p: U.ee_jacobian(p, z), (y.zeta_r,), sc.params),
            "forward_kinematics + body_jacobians": (lambda z, p: body_jacobians(p, U.forward_kinematics(p, z)), (y.zeta,), sc.params),
            "forward_dynamics (plant-only RHS)": (
                lambda z, zd, p: U.forward_dynamics(p, z, zd, jnp.zeros_like(z)),
                (y.zeta, y.zeta_dot),
                sc.plant_params,
            ),
        }
        from uvms_jax import dynamics as mbd
        from uvms_jax.dynamics import body_mass_matrices

        parts["body_mass_matrices x 2 (model, plant)"] = (
            lambda z, c: (body_mass_matrices(_depends(c[0], z[0])), body_mass_matrices(_depends(c[1], z[0]))),
            (y.zeta,),
            (sc.params, sc.plant_params),
        )
        if all(hasattr(mbd, k) for k in ("kinematic_terms", "terms_from_kinematics", "scale_terms")):
            bms = (body_mass_matrices(sc.params), body_mass_matrices(sc.plant_params))
            parts["what-if: model_and_plant_terms, masses precomputed"] = (
                lambda z, zd, c: _model_and_plant_precomputed(*c, z, zd),
                (y.zeta, y.zeta_dot),
                (sc.params, sc.plant_params) + bms,
            )
        if quick:  # the whole field and its three main parts
            keep = ("vector_field", "clik_acceleration", "model_and_plant_terms", "controller")  # both forms
            parts = {k: v for k, v in parts.items() if k.startswith(keep)}
        # lax.map over the batch (the single-member program in a loop) against vmap
        with_map = () if quick else ("vector_field (whole", "forward_dynamics")
        out = {}
        log(f"  {'component':52s} {'single [us]':>12s} {f'vmap {batch} [us/member]':>22s} {'lax.map [us/member]':>20s}")
        for name, (fn, dyn, ctx) in parts.items():
            s = _loop_time(fn, dyn, ctx, batch=None, n_iter=n_iter, min_time=min_time)
            b = _loop_time(fn, dyn, ctx, batch=batch, n_iter=max(2, n_iter // 20), min_time=min_time)
            out[name] = {"single_us": s * 1e6, "batched_us_per_member": b * 1e6 / batch}
            line = f"  {name:52s} {s * 1e6:12.1f} {b * 1e6 / batch:22.2f}"
            if name.startswith(with_map) and with_map:
                m = _loop_time(fn, dyn, ctx, batch=batch, n_iter=max(2, n_iter // 20), min_time=min_time, mode="map")
                out[name]["map_us_per_member"] = m * 1e6 / batch
                line += f" {m * 1e6 / batch:20.2f}"
            log(line)
    return out


def profile(*, quick: bool = False, batch: int = 256, log=print) -> dict:
    """Both reports, in float64."""
    out = {"cost_float64": None, "components_float64": None}
    log("XLA cost analysis, float64")
    out["cost_float64"] = cost_report("float64", quick=quick, log=log)
    log(f"component timings, float64 (batch {batch})")
    out["components_float64"] = component_timings(
        "float64", batch=batch, n_iter=20 if quick else 100, min_time=0.1 if quick else 0.5, quick=quick, log=log
    )
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer iterations, batch 32")
    ap.add_argument("--batch", type=int, default=None, help="batch size of the batched timings (default 256)")
    ap.add_argument("--xla-default", action="store_true", help="do not add the XLA workaround flag (see _common)")
    args = ap.parse_args(argv)
    if not args.xla_default:
        from ._common import apply_xla_workaround

        apply_xla_workaround()
    batch = args.batch or (32 if args.quick else 256)
    profile(quick=args.quick, batch=batch)


if __name__ == "__main__":
    main()
