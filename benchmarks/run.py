"""Run the whole benchmark suite in one process and write the results.

    python -m benchmarks.run              # full suite (about 10 min on 2 quiet CPU cores)
    python -m benchmarks.run --quick      # smoke version (small batches, short horizons)
    python benchmarks/run.py --skip profile,gradient

Sections (each can be skipped with ``--skip``):

- ``plant``: plant-only throughput, uvms_jax (float64, float32) against ``mujoco.rollout``
  (`benchmarks.bench_plant`), after checking the MuJoCo model against uvms_jax
  (`benchmarks.mujoco_model.check_model`);
- ``closed``: closed-loop throughput of the vmapped uvms_jax rollout and the NumPy
  baseline (`benchmarks.bench_closed_loop`);
- ``latency``: one 50 s case-4 rollout: compile time, run time, memory;
- ``defaults``: the default settings: `simulate_batch` against a loop of `simulate`, and one
  50 s rollout at the default step in a fresh process (and in this one);
- ``command``: ``uvms-sim`` with no options, from an empty and a warm compilation cache;
- ``gradient``: ``jax.grad`` of a record scalar w.r.t. the gains against the forward pass;
- ``profile``: XLA cost analysis and per-component timings (`benchmarks.profile_step`).

Writes ``benchmarks/results.json`` and ``benchmarks/results.md`` (``--quick``:
``results_quick.*``; ``--out PREFIX`` for other paths) with the machine description and the
speed targets marked met or missed. By default ``XLA_FLAGS`` gets
``--xla_cpu_enable_concurrency_optimized_scheduler=false`` (see `benchmarks._common`:
without it the vmapped closed loop at batch >= 256 hangs with jaxlib 0.10.2 on 2 cores);
``--xla-default`` leaves XLA's defaults. The CPU is split into one XLA device per usable
core (``--cpu-devices``) and the batched rows of the recursive form, which calls no LAPACK
routine, are sharded over them; the Jacobian form stays on one device. Timings are the best of several calls: on a shared
machine that is the least disturbed one, but every number still depends on the load, which
is recorded (``load_average_at_start``) beside them.
"""

from __future__ import annotations

import argparse
import faulthandler
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import (  # noqa: E402
    XLA_WORKAROUND,
    apply_xla_workaround,
    fmt_rate,
    machine_info,
    max_rss_mib,
    precision,
)

SECTIONS = ("plant", "closed", "latency", "defaults", "command", "gradient", "profile")
HERE = Path(__file__).resolve().parent


def _dev(r) -> str:
    """The suffix ' on N devices' for a row sharded over N > 1 devices, else ''."""
    n = r.get("devices", 1) if r else 1
    return f" on {n} devices" if n > 1 else ""


def _settings(quick: bool) -> dict:
    if quick:
        return dict(
            plant_batches=[1, 64],
            plant_dtypes=["float64", "float32"],
            mujoco_nthreads=[1, 2],
            closed_batches=[1, 16],
            closed_dtypes=["float64"],
            closed_duration=0.1,
            numpy_steps=20,
            latency_duration=5.0,
            latency_dtypes=["float64"],
            grad_duration=0.5,
            profile_batch=32,
            min_time=0.2,
            recursive_plant_batches=[64],
            recursive_closed_batches=[16],
            default_batches=[8],
            default_batch_duration=0.5,
            default_latency_duration=5.0,
        )
    return dict(
        plant_batches=[1, 64, 256, 1024],
        plant_dtypes=["float64", "float32"],
        mujoco_nthreads=[1, 2],
        closed_batches=[1, 64, 256, 1024],
        closed_dtypes=["float64", "float32"],
        closed_duration=0.2,
        numpy_steps=200,
        latency_duration=50.0,
        latency_dtypes=["float64", "float32"],
        grad_duration=10.0,
        profile_batch=256,
        min_time=1.0,
        recursive_plant_batches=[64, 256, 1024],
        recursive_closed_batches=[1024],
        default_batches=[32, 256],
        default_batch_duration=2.0,
        default_latency_duration=50.0,
    )


def plant_steps(batch: int) -> int:
    """RK4 steps per timed call: about 25 600 member-steps, between 20 and 200."""
    return int(min(200, max(20, round(25600 / batch))))


# --------------------------------------------------------------------------------------
# sections


def section_plant(cfg, log):
    import uvms_jax as U
    from benchmarks import bench_plant
    from benchmarks.mujoco_model import check_model

    with precision("float64"):
        params = U.paper_params()
        zeta_ref = bench_plant.paper_zeta0(params)
        check = check_model(params, zeta_ref)
    log(f"  MuJoCo model vs uvms_jax at zeta(0) (max rel. error): {check}")
    rows = []
    for b in cfg["plant_batches"]:
        n = plant_steps(b)
        for nt in cfg["mujoco_nthreads"]:
            r = bench_plant.run_mujoco(params, zeta_ref, b, nt, n, min_time=cfg["min_time"])
            log(f"  mujoco.rollout nthread={nt} batch={b:5d}: {fmt_rate(r['steps_per_s'])} steps/s")
            rows.append(r)
    for method, batches in (("jacobian", cfg["plant_batches"]), ("recursive", cfg["recursive_plant_batches"])):
        for dtype in cfg["plant_dtypes"]:
            for b in batches:
                r = bench_plant.run_jax(params, zeta_ref, b, dtype, plant_steps(b), min_time=cfg["min_time"], method=method)
                log(f"  uvms_jax {method} {dtype} batch={b:5d}: {fmt_rate(r['steps_per_s'])} steps/s (compile {r['compile_s']:.1f} s)")
                rows.append(r)
    return {"model_check": check, "rows": rows}


def section_closed(cfg, log):
    from benchmarks import bench_closed_loop as bc

    rows = []
    r = bc.run_numpy(cfg["numpy_steps"])
    log(f"  NumPy baseline: {fmt_rate(r['steps_per_s'])} steps/s")
    rows.append(r)
    for method, batches in (("jacobian", cfg["closed_batches"]), ("recursive", cfg["recursive_closed_batches"])):
        for dtype in cfg["closed_dtypes"]:
            for b in batches:
                r = bc.run_throughput(b, dtype, cfg["closed_duration"], min_time=cfg["min_time"], method=method)
                log(
                    f"  uvms_jax closed loop {method} {dtype} batch={b:5d}: {fmt_rate(r['steps_per_s'])} steps/s "
                    f"(compile {r['compile_s']:.1f} s, diverged {r['diverged']})"
                )
                rows.append(r)
    return {"rows": rows}


def section_latency(cfg, log):
    from benchmarks import bench_closed_loop as bc

    rows = []
    for dtype in cfg["latency_dtypes"]:
        r = bc.run_latency(dtype, cfg["latency_duration"])
        log(
            f"  {cfg['latency_duration']:g} s rollout {dtype}: run {r['run_best_s']:.3f} s, lower {r['lower_s']:.1f} s, "
            f"compile {r['compile_s']:.1f} s, XLA temp {r['memory'].get('temp_size_mib', float('nan')):.2f} MiB, "
            f"max RSS {r['max_rss_mib']:.0f} MiB"
        )
        rows.append(r)
    return {"rows": rows}


def section_defaults(cfg, log):
    from benchmarks import bench_defaults as bd

    rows = []
    for b in cfg["default_batches"]:
        r = bd.run_batching(b, cfg["default_batch_duration"], min_time=cfg["min_time"])
        log(
            f"  default settings, batch {b} ({r['method']}, {r['batching']}): simulate_batch {r['batch_best_s']:.2f} s, "
            f"Python loop of simulate {r['loop_best_s']:.2f} s: {r['ratio']:.2f}x per member (compile batched "
            f"{r['batch_compile_s']:.1f} s, single {r['single_compile_s']:.1f} s; max |zeta difference| "
            f"{r['max_abs_zeta_difference']:.1e})"
            + ("" if r["vmap_best_s"] is None else f"; vectorised {r['vmap_best_s']:.2f} s, mapped / vectorised {r['map_over_vmap']:.2f}x")
            + (
                ""
                if r.get("one_device_best_s") is None
                else f"; on one device {r['one_device_best_s']:.2f} s, {r['devices']} devices / one {r['devices_over_one']:.2f}x"
            )
        )
        rows.append(r)
    lat = bd.run_default_latency(cfg["default_latency_duration"])
    here = bd.run_default_latency(cfg["default_latency_duration"], fresh=False)
    for where, r in (("a fresh process", lat), ("this process", here)):
        log(
            f"  {r['duration_s']:g} s rollout at the default dt {r['dt_s']:g} s, {where}: run {r['run_best_s']:.3f} s, "
            f"lower {r['lower_s']:.1f} s, compile {r['compile_s']:.1f} s"
        )
    return {"batching": rows, "latency": lat, "latency_in_process": here}


def section_command(cfg, log):
    from benchmarks import bench_defaults as bd

    r = bd.run_command()
    log(
        f"  uvms-sim: cold cache {r['cold_s']:.1f} s, warm {r['warm_s']:.1f} s; one device: first {r['one_device_first_s']:.1f} s, "
        f"warm {r['one_device_warm_s']:.1f} s"
    )
    return r


def section_gradient(cfg, log):
    from benchmarks import bench_closed_loop as bc

    r = bc.run_gradient(cfg["grad_duration"])
    log(
        f"  grad/forward over {r['duration_s']:g} s: {r['ratio']:.2f} (forward {r['forward_best_s']:.3f} s, "
        f"grad {r['grad_best_s']:.3f} s; compile {r['forward_compile_s']:.1f} / {r['grad_compile_s']:.1f} s)"
    )
    return r


def section_profile(cfg, log, quick):
    from benchmarks import profile_step

    return profile_step.profile(quick=quick, batch=cfg["profile_batch"], log=log)


# --------------------------------------------------------------------------------------
# targets and the markdown report


def _find(rows, **kw):
    for r in rows:
        if all(r.get(k) == v for k, v in kw.items()):
            return r
    return None


def targets(res) -> list[dict]:
    """The speed targets, each ``{"target", "measured", "met", "margin"}``."""
    out = []
    plant = res.get("plant", {}).get("rows", [])
    closed = res.get("closed", {}).get("rows", [])
    lat = res.get("latency", {}).get("rows", [])
    mj = [r for r in plant if r["engine"] == "mujoco.rollout"]
    nt = max((r["nthread"] for r in mj), default=None)
    batches = sorted({r["batch"] for r in mj})
    big = batches[-1] if batches else None
    if big is not None:
        m = _find(mj, batch=big, nthread=nt)
        for dtype in ("float64", "float32"):
            js = [r for r in plant if r["engine"] == "uvms_jax" and r["batch"] == big and r["dtype"] == dtype]
            if js:
                j = max(js, key=lambda r: r["steps_per_s"])
                ratio = j["steps_per_s"] / m["steps_per_s"]
                out.append(
                    {
                        "target": f"plant-only batched ({dtype}, {j.get('method', 'jacobian')}{_dev(j)}, batch {big}) "
                        f">= mujoco.rollout (nthread={nt})",
                        "measured": f"{ratio:.2f}x",
                        "met": ratio >= 1.0,
                        "margin": f"{ratio / 1.0:.2f} of target",
                    }
                )
        for dtype, need in (("float64", 1.0), ("float32", 1.5)):
            cb = [r for r in closed if r["engine"] == "uvms_jax closed loop" and r["dtype"] == dtype]
            if cb:
                top = max(r["batch"] for r in cb)
                c = max((r for r in cb if r["batch"] == top), key=lambda r: r["steps_per_s"])
                m2 = _find(mj, batch=c["batch"], nthread=nt) or m
                ratio = c["steps_per_s"] / m2["steps_per_s"]
                out.append(
                    {
                        "target": f"1. closed-loop batched ({dtype}, {c.get('method', 'jacobian')}{_dev(c)}, batch {c['batch']}) "
                        f">= {need:g} x mujoco.rollout plant-only (nthread={nt}, batch {m2['batch']})",
                        "measured": f"{ratio:.3f}x",
                        "met": ratio >= need,
                        "margin": f"{ratio / need:.2f} of target",
                    }
                )
    dflt = res.get("defaults", {})
    for r in dflt.get("batching", []):
        need = 5.0 if r["batch"] <= 32 else 10.0
        out.append(
            {
                "target": f"2. default settings, batch {r['batch']}: simulate_batch per-member throughput >= {need:g} x a Python "
                f"loop of simulate ({r['method']} form)",
                "measured": f"{r['ratio']:.2f}x",
                "met": r["ratio"] >= need,
                "margin": f"{r['ratio'] / need:.2f} of target",
            }
        )
    cbig = [r for r in closed if r["engine"] == "uvms_jax closed loop" and r["dtype"] == "float64"]
    if cbig:
        c = max(cbig, key=lambda r: (r["batch"], r["steps_per_s"]))
        out.append(
            {
                "target": f"3. compile of the batched closed loop (float64, {c.get('method', 'jacobian')}, batch {c['batch']}) < 30 s",
                "measured": f"{c['compile_s']:.1f} s",
                "met": c["compile_s"] < 30.0,
                "margin": f"{30.0 / c['compile_s']:.2f} of target",
            }
        )
    lat = dflt.get("latency")
    if lat:
        comp = lat["lower_s"] + lat["compile_s"]
        out.append(
            {
                "target": "3. compile (lower + compile) of one rollout < 10 s (float64, default step, fresh process)",
                "measured": f"{comp:.1f} s",
                "met": comp < 10.0,
                "margin": f"{10.0 / comp:.2f} of target",
            }
        )
        scale = 50.0 / lat["duration_s"]
        run = lat["run_best_s"] * scale
        note = "" if scale == 1 else f" (scaled from {lat['duration_s']:g} s)"
        out.append(
            {
                "target": f"4. one 50 s case-4 rollout at the default step ({lat['dt_s']:g} s) < 1 s after compiling (fresh process)",
                "measured": f"{run:.3f} s{note}",
                "met": run < 1.0,
                "margin": f"{1.0 / run:.2f} of target",
            }
        )
    cmd = res.get("command")
    if cmd:
        for key, label, need in (("cold_s", "empty compilation cache", 30.0), ("warm_s", "second run", 10.0)):
            out.append(
                {
                    "target": f"5. uvms-sim with no arguments, {label} < {need:g} s",
                    "measured": f"{cmd[key]:.1f} s",
                    "met": cmd[key] < need,
                    "margin": f"{need / cmd[key]:.2f} of target",
                }
            )
    return out


def _md_table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def markdown(res) -> str:
    m = res["machine"]
    out = [
        "# uvms_jax benchmarks",
        "",
        f"Generated by `python -m benchmarks.run{' --quick' if res['config']['quick'] else ''}` "
        f"on {res['date']}; total wall time {res['wall_total_s']:.0f} s. "
        "Throughput = simulated RK4 steps (dt 0.005 s) per wall-clock second, summed over the batch; "
        "best of several calls. The machine's load is part of every number.",
        "",
        "## Machine",
        "",
        _md_table(
            ["", ""],
            [
                ["CPU", m["cpu"]],
                ["cores (logical / usable)", f"{m['logical_cores']} / {m['usable_cores']}"],
                ["load average at start (1, 5, 15 min)", m["load_average_at_start"]],
                ["platform", m["platform"]],
                ["Python / NumPy", f"{m['python']} / {m['numpy']}"],
                ["JAX / jaxlib", f"{m['jax']} / {m['jaxlib']} ({m['jax_backend']})"],
                ["MuJoCo", m["mujoco"]],
                ["XLA_FLAGS", f"`{m['XLA_FLAGS']}`" if m["XLA_FLAGS"] else "(none)"],
                ["commit", f"{m.get('commit')}{' + uncommitted uvms_jax changes' if m.get('uvms_jax_modified') else ''}"],
            ],
        ),
        "",
    ]
    if res.get("errors"):
        out += ["## Sections that failed", "", *[f"- `{k}`: {v}" for k, v in res["errors"].items()], ""]
    tg = res.get("targets", [])
    if tg:
        out += [
            "## Targets",
            "",
            _md_table(
                ["target", "measured", "met", "measured / target"],
                [[t["target"], t["measured"], "yes" if t["met"] else "**no**", t["margin"]] for t in tg],
            ),
            "",
        ]
    if "plant" in res:
        rows = res["plant"]["rows"]
        mj = [r for r in rows if r["engine"] == "mujoco.rollout"]
        nts = sorted({r["nthread"] for r in mj})
        nt = nts[-1] if nts else None
        header = ["batch", "steps/call"] + [f"MuJoCo nthread={t}" for t in nts]
        dtypes = [
            (d, me)
            for me in ("jacobian", "recursive")
            for d in ("float64", "float32")
            if any(r["engine"] == "uvms_jax" and r["dtype"] == d and r.get("method", "jacobian") == me for r in rows)
        ]
        for d, me in dtypes:
            ndev = max(
                r.get("devices", 1) for r in rows if r["engine"] == "uvms_jax" and r["dtype"] == d and r.get("method", "jacobian") == me
            )
            header += [f"uvms_jax {me} {d}{f' ({ndev} devices)' if ndev > 1 else ''}", f"/ MuJoCo({nt})"]
        body = []
        for b in sorted({r["batch"] for r in rows}):
            m_ = {t: _find(mj, batch=b, nthread=t) for t in nts}
            row = [b, plant_steps(b)] + [fmt_rate(m_[t]["steps_per_s"]) if m_[t] else "-" for t in nts]
            for d, me in dtypes:
                j = next(
                    (
                        r
                        for r in rows
                        if r["engine"] == "uvms_jax" and r["batch"] == b and r["dtype"] == d and r.get("method", "jacobian") == me
                    ),
                    None,
                )
                row += [
                    fmt_rate(j["steps_per_s"]) if j else "-",
                    f"{j['steps_per_s'] / m_[nt]['steps_per_s']:.2f}" if (j and m_.get(nt)) else "-",
                ]
            body.append(row)
        chk = res["plant"]["model_check"]
        out += [
            "## 1. Plant only (forward dynamics + RK4, open loop, constant tau)",
            "",
            "MuJoCo model check against uvms_jax at zeta(0), max relative error: "
            + ", ".join(f"{k} {v:.1e}" for k, v in chk.items())
            + " (rigid-body mass matrix, gravity + buoyancy; the fluid models differ, see `mujoco_model.py`).",
            "",
            _md_table(header, body),
            "",
            "Compile time of the plant scan (s): "
            + ", ".join(
                f"{r.get('method', 'jacobian')} {r['dtype']} b{r['batch']} {r['compile_s']:.1f}" for r in rows if r["engine"] == "uvms_jax"
            ),
            "",
        ]
    if "closed" in res:
        rows = res["closed"]["rows"]
        npy = _find(rows, engine="NumPy baseline closed loop")
        mj = [r for r in res.get("plant", {}).get("rows", []) if r["engine"] == "mujoco.rollout"]
        nt = max((r["nthread"] for r in mj), default=None)
        body = []
        for r in rows:
            if r["engine"] != "uvms_jax closed loop":
                continue
            m_ = _find(mj, batch=r["batch"], nthread=nt)
            body.append(
                [
                    r.get("method", "jacobian"),
                    r.get("batching", "vmap"),
                    r["dtype"],
                    r["batch"],
                    r.get("devices", 1),
                    r["steps_per_rollout"],
                    fmt_rate(r["steps_per_s"]),
                    f"{r['steps_per_s'] / m_['steps_per_s']:.3f}" if m_ else "-",
                    f"{r['steps_per_s'] / npy['steps_per_s']:.1f}" if npy else "-",
                    f"{r['compile_s']:.1f}",
                    r["diverged"],
                ]
            )
        out += [
            "## 2. Closed loop (CLIKA + ESO + case-4 control + plant, batched rollout)",
            "",
            f"NumPy baseline (`numpy_baseline.py`, one scenario, float64): **{fmt_rate(npy['steps_per_s'])} steps/s**." if npy else "",
            "",
            "Rows on more than one device: the batch sharded over the CPU split into XLA devices "
            "(`--cpu-devices`, one thread each); the Jacobian form stays on one device. Batching: `vmap` "
            "vectorised, `map` member by member (`uvms_jax.dynamics.batch_mode`, the Jacobian form on a CPU).",
            "",
            _md_table(
                [
                    "dynamics",
                    "batching",
                    "dtype",
                    "batch",
                    "devices",
                    "steps/rollout",
                    "uvms_jax steps/s",
                    f"/ MuJoCo plant-only (nthread={nt})",
                    "/ NumPy baseline",
                    "compile s",
                    "diverged",
                ],
                body,
            ),
            "",
        ]
    if "latency" in res:
        body = []
        for r in res["latency"]["rows"]:
            mem = r["memory"]
            body.append(
                [
                    r["dtype"],
                    f"{r['duration_s']:g}",
                    r["steps"],
                    f"{r['run_best_s']:.3f}",
                    fmt_rate(r["steps_per_s"]),
                    f"{r['lower_s']:.1f}",
                    f"{r['compile_s']:.1f}",
                    f"{mem.get('temp_size_mib', float('nan')):.2f}",
                    f"{mem.get('output_size_mib', float('nan')):.2f}",
                    f"{r['max_rss_mib']:.0f}",
                ]
            )
        out += [
            "## 3. Single rollout (case 4, unbatched)",
            "",
            _md_table(
                [
                    "dtype",
                    "duration s",
                    "steps",
                    "run s (best)",
                    "steps/s",
                    "lower s",
                    "compile s",
                    "XLA temp MiB",
                    "XLA output MiB",
                    "process max RSS MiB",
                ],
                body,
            ),
            "",
        ]
    if "defaults" in res:
        d = res["defaults"]
        body = [
            [
                r["batch"],
                r["method"],
                r.get("batching", "vmap"),
                f"{r['duration_s']:g}",
                f"{r['loop_best_s']:.2f}",
                f"{r['batch_best_s']:.2f}",
                f"{r['ratio']:.2f}",
                "-" if r.get("vmap_best_s") is None else f"{r['vmap_best_s']:.2f} ({r['map_over_vmap']:.2f}x)",
                r.get("devices", 1),
                "-" if r.get("one_device_best_s") is None else f"{r['one_device_best_s']:.2f} ({r['devices_over_one']:.2f}x)",
                f"{r['single_compile_s']:.1f}",
                f"{r['batch_compile_s']:.1f}",
                f"{r['max_abs_zeta_difference']:.1e}",
            ]
            for r in d.get("batching", [])
        ]
        lat = d.get("latency")
        out += [
            "## 3b. Default settings (`SimConfig()`: dt 2.5 ms, dynamics_method auto; case 4, float64)",
            "",
            "`simulate_batch` over the batch against a Python loop of `simulate` over the same members (each "
            "compiled once before the timing):",
            "",
            _md_table(
                [
                    "batch",
                    "form",
                    "batching",
                    "duration s",
                    "loop s",
                    "batched s",
                    "per-member ratio",
                    "vectorised s (its time / batched)",
                    "devices",
                    "one device s (its time / batched)",
                    "compile single s",
                    "compile batched s",
                    "max abs zeta difference",
                ],
                body,
            ),
            "",
        ]
        if lat:
            out += [
                f"One {lat['duration_s']:g} s rollout at dt {lat['dt_s']:g} s ({lat['steps']} steps), in a fresh "
                f"process (the targets' figure): run {lat['run_best_s']:.3f} s (best), lower {lat['lower_s']:.1f} s, "
                f"compile {lat['compile_s']:.1f} s."
            ]
            here = d.get("latency_in_process")
            if here:
                out += [
                    f"The same in this long-lived process, after the sections above: run {here['run_best_s']:.3f} s, "
                    f"lower {here['lower_s']:.1f} s, compile {here['compile_s']:.1f} s."
                ]
            out += [""]
    if "command" in res:
        c = res["command"]
        out += [
            "## 3c. The `uvms-sim` command (no options: four cases, 50 s, tables and figures; a subprocess)",
            "",
            _md_table(
                ["run", "wall s"],
                [
                    ["empty compilation cache", f"{c['cold_s']:.1f}"],
                    ["second run (warm cache)", f"{c['warm_s']:.1f}"],
                    ["`--cpu-devices 1`, first run on one device", f"{c['one_device_first_s']:.1f}"],
                    ["`--cpu-devices 1`, warm", f"{c['one_device_warm_s']:.1f}"],
                ],
            ),
            "",
        ]
    if "gradient" in res:
        g = res["gradient"]
        out += [
            "### Gradient (`jax.grad` of mean squared EE position error w.r.t. all gains, smooth=True, float64)",
            "",
            _md_table(
                [
                    "duration s",
                    "forward s",
                    "grad s",
                    "grad / forward",
                    "compile fwd / grad s",
                    "XLA temp MiB fwd / grad",
                    "finite",
                    "max RSS MiB",
                ],
                [
                    [
                        f"{g['duration_s']:g}",
                        f"{g['forward_best_s']:.3f}",
                        f"{g['grad_best_s']:.3f}",
                        f"{g['ratio']:.2f}",
                        f"{g['forward_compile_s']:.1f} / {g['grad_compile_s']:.1f}",
                        f"{g['forward_memory'].get('temp_size_mib', float('nan')):.2f} / "
                        f"{g['grad_memory'].get('temp_size_mib', float('nan')):.2f}",
                        g["grad_finite"],
                        f"{g['max_rss_mib']:.0f}",
                    ]
                ],
            ),
            "",
        ]
    if "profile" in res:
        p = res["profile"]
        body = [
            [
                k,
                f"{v['flops']:.3g}",
                f"{v['transcendentals']:.3g}",
                f"{v['bytes accessed']:.3g}",
                v["stablehlo_ops"],
                v["hlo_instructions"],
                v["hlo_fusions"],
                f"{v['compile_s']:.1f}",
            ]
            for k, v in p["cost_float64"].items()
        ]
        out += [
            "## 4. Profile (float64)",
            "",
            "XLA cost analysis (`jit(f).lower(...).compile().cost_analysis()`):",
            "",
            _md_table(
                ["function", "flops", "transcendentals", "bytes accessed", "StableHLO ops", "HLO instr.", "fusions", "compile s"], body
            ),
            "",
        ]
        comp = p["components_float64"]
        whole = comp.get("closed_loop_rhs (whole vector field)")
        # shares of the Jacobian-form field; the entry-wise rows are another evaluation of it
        other = ("recursive", "entrywise")
        body = [
            [
                k,
                f"{v['single_us']:.1f}",
                f"{100 * v['single_us'] / whole['single_us']:.0f} %" if whole and not any(o in k for o in other) else "-",
                f"{v['batched_us_per_member']:.2f}",
                f"{v['map_us_per_member']:.2f}" if "map_us_per_member" in v else "-",
            ]
            for k, v in comp.items()
        ]
        out += [
            f"Each part jitted alone, one evaluation (us), single and over a batch of {res['config']['profile_batch']} "
            "(vmap, and lax.map for the two vector fields):",
            "",
            _md_table(["component", "single us", "share of the Jacobian-form RHS", "vmap us / member", "lax.map us / member"], body),
            "",
        ]
    return "\n".join(out) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description="uvms_jax benchmark suite")
    ap.add_argument("--quick", action="store_true", help="smoke version: small batches, short horizons")
    ap.add_argument("--skip", default="", help=f"comma-separated sections to skip, of {','.join(SECTIONS)}")
    ap.add_argument("--out", default=None, help="output path prefix (default benchmarks/results[_quick])")
    ap.add_argument(
        "--xla-default", action="store_true", help=f"do not add {XLA_WORKAROUND} to XLA_FLAGS (batched closed loops >= 256 may hang)"
    )
    ap.add_argument(
        "--section-timeout",
        type=float,
        default=1800.0,
        help="abort the run (with Python tracebacks) if one section takes longer, s (default 1800)",
    )
    ap.add_argument(
        "--cpu-devices",
        type=int,
        default=None,
        help="split the CPU into this many XLA devices; the batched recursive rows are sharded over "
        "them (default: the usable cores; 1: one device)",
    )
    args = ap.parse_args(argv)
    if args.cpu_devices is not None and args.cpu_devices < 1:
        ap.error(f"--cpu-devices = {args.cpu_devices}: allowed range is [1, inf)")
    workaround = False if args.xla_default else apply_xla_workaround()
    from uvms_jax.runtime import force_cpu_devices, usable_cores

    force_cpu_devices(usable_cores() if args.cpu_devices is None else args.cpu_devices)
    skip = {s for s in args.skip.split(",") if s}
    bad = skip - set(SECTIONS)
    if bad:
        ap.error(f"--skip: unknown sections {sorted(bad)}; allowed {SECTIONS}")
    cfg = _settings(args.quick)
    prefix = Path(args.out) if args.out else HERE / ("results_quick" if args.quick else "results")

    t_start = time.perf_counter()
    res = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": machine_info(),
        "config": {"quick": args.quick, "skip": sorted(skip), "xla_workaround_added": workaround, **cfg},
    }
    print("machine:", json.dumps(res["machine"], indent=None))
    log = lambda s: print(s, flush=True)
    runners = {
        "plant": lambda: section_plant(cfg, log),
        "closed": lambda: section_closed(cfg, log),
        "latency": lambda: section_latency(cfg, log),
        "defaults": lambda: section_defaults(cfg, log),
        "command": lambda: section_command(cfg, log),
        "gradient": lambda: section_gradient(cfg, log),
        "profile": lambda: section_profile(cfg, log, args.quick),
    }
    prefix.parent.mkdir(parents=True, exist_ok=True)

    def write():
        res["targets"] = targets(res)
        res["max_rss_mib"] = max_rss_mib()
        res["wall_total_s"] = time.perf_counter() - t_start
        Path(f"{prefix}.json").write_text(json.dumps(res, indent=2, default=str) + "\n")
        Path(f"{prefix}.md").write_text(markdown(res))

    errors = {}
    for name in SECTIONS:
        if name in skip:
            continue
        t0 = time.perf_counter()
        log(f"[{name}]")
        # A hang inside XLA cannot be interrupted from Python: a watchdog thread dumps the
        # tracebacks and exits; the sections before this one are already written.
        faulthandler.dump_traceback_later(args.section_timeout, exit=True)
        try:
            res[name] = runners[name]()
        except Exception as err:  # keep the other sections' results
            import traceback

            traceback.print_exc()
            errors[name] = f"{type(err).__name__}: {err}"
            res["errors"] = errors
        finally:
            faulthandler.cancel_dump_traceback_later()
        log(f"  ({time.perf_counter() - t0:.0f} s, max RSS {max_rss_mib():.0f} MiB)")
        write()  # partial results survive a later failure or interruption
    print("\ntargets:")
    for t in res["targets"]:
        print(f"  [{'met ' if t['met'] else 'MISS'}] {t['target']}: {t['measured']} ({t['margin']})")
    print(f"\nwrote {prefix}.json and {prefix}.md")
    if errors:
        print(f"sections that failed: {errors}")
        sys.exit(1)
    return res


if __name__ == "__main__":
    main()
