"""``uvms-tune``: gradient-based tuning of the controller gains through the rollout (issue 5).

    uvms-tune                          # case 4, defaults of tuning/default.toml, results in ./tune_out/
    uvms-tune --case 2 4 --steps 60 --out run1
    uvms-tune --case all --tune default exponents clik

Training: Adam (gradient clipped by global norm) on the mean loss of a batch of sampled
scenarios (`sweeps` distributions), smooth surrogates, a shorter horizon and a coarser step.
Evaluation: the Table 4 gains and the tuned gains on a separate held-out batch (another
key), with the paper's non-smooth functions, 50 s and 5 ms step.

Outputs in OUT: ``tuned_gains.toml`` (``[gains_caseK]`` tables, accepted by
``uvms-sim --config`` and ``uvms-sweep --gains``), ``loss_curve_caseK.png``,
``before_after.json`` / ``.csv`` (and the table printed), ``caseK/history.json`` and
``caseK/checkpoint.npz``. A checkpoint is written every ``--checkpoint-every`` steps; rerun
the same command (any ``--steps``, evaluation options or output-only options may change) to
resume an interrupted run; ``--fresh`` starts over.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from uvms_jax import runtime

from .train import TuneConfig

_D = TuneConfig()


def _cases(values):
    if values == ["all"]:
        return [1, 2, 3, 4]
    out = []
    for v in values:
        try:
            c = int(v)
        except ValueError:
            raise SystemExit(f"uvms-tune: error: --case {v!r}: give case numbers 1-4 or 'all'") from None
        if c not in (1, 2, 3, 4):
            raise SystemExit(f"uvms-tune: error: --case {c}: allowed values are 1, 2, 3, 4 or 'all'")
        if c not in out:
            out.append(c)
    return out


def build_parser():
    ap = argparse.ArgumentParser(prog="uvms-tune", description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--config", type=Path, default=None, help="TOML file with a [tune] table of these options (see tuning/default.toml)")
    ap.add_argument("--case", nargs="+", default=[str(_D.case)], help="controller case(s) 1-4, or 'all'")
    ap.add_argument("--steps", type=int, default=_D.steps, help="optimiser steps per case")
    ap.add_argument("--lr", type=float, default=_D.lr, help="Adam learning rate (unconstrained space: log gains, logits)")
    ap.add_argument("--clip-norm", type=float, default=_D.clip_norm, help="clip the gradient to this global norm before Adam")
    ap.add_argument("--batch", type=int, default=_D.batch, help="training scenarios (vmapped)")
    ap.add_argument("--eval-batch", type=int, default=_D.eval_batch, help="held-out scenarios (0: no evaluation)")
    ap.add_argument("--train-duration", type=float, default=_D.train_duration, help="training horizon, s")
    ap.add_argument("--train-dt", type=float, default=_D.train_dt, help="training RK4 step, s (must divide 0.05)")
    ap.add_argument("--train-window-start", type=float, default=_D.train_window_start, help="loss window (t0, train-duration], s")
    ap.add_argument("--train-mode", choices=("smooth", "paper", "paper-sat"), default=_D.train_mode,
                    help="training functions: smooth surrogates, the paper's (continuous sat) or all as printed")
    ap.add_argument("--eval-duration", type=float, default=_D.eval_duration, help="evaluation horizon, s (the paper's 50)")
    ap.add_argument("--eval-dt", type=float, default=_D.eval_dt, help="evaluation RK4 step, s (the default 0.005)")
    ap.add_argument("--seed", type=int, default=_D.seed, help="seed of the training and held-out batches")
    ap.add_argument(
        "--tune", nargs="+", default=list(_D.tune),
        help="gains to tune: names (c1 ... alpha4, clik_k_p, clik_k_o) or groups: default (the case's law gains and "
        "the ESO rates), exponents, eso, clik",
    )
    ap.add_argument("--per-coordinate", action=argparse.BooleanOptionalAction, default=_D.per_coordinate,
                    help="tune per-coordinate gains coordinate by coordinate (default: one value per gain for all coordinates)")
    ap.add_argument("--alpha2-low", type=float, default=_D.alpha2_low, help="alpha2 is tuned in (alpha2-low, 1) (Lemma 1)")
    ap.add_argument("--w-orientation", type=float, default=_D.w_orientation, help="weight of the orientation error vs position")
    ap.add_argument("--w-effort", type=float, default=_D.w_effort, help="w_u, weight of the normalised RMS control effort")
    ap.add_argument("--w-chatter", type=float, default=_D.w_chatter, help="w_c, weight of the normalised chattering")
    ap.add_argument("--checkpoint-every", type=int, default=_D.checkpoint_every, help="steps between checkpoints")
    ap.add_argument("--distributions", type=Path, default=None, help="TOML [distributions] table (default sweeps/default.toml)")
    ap.add_argument("--out", type=Path, default=Path("tune_out"), help="output folder")
    ap.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint and start over")
    ap.add_argument("--no-plot", action="store_true", help="skip the loss-curve PNG")
    ap.add_argument(
        "--compile-cache", type=Path, default=None,
        help="JAX persistent compilation cache folder (default OUT/.jax_cache; 'none' disables)",
    )
    return ap


def _write_json(path, doc):
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, allow_nan=True))
    tmp.replace(path)


#: Keys of a [tune] table (TuneConfig fields; "case" may be a number, a list or "all").
CONFIG_KEYS = tuple(f.name for f in dataclasses.fields(TuneConfig))


def config_defaults(path) -> dict:
    """Parser defaults from the [tune] table of a TOML file (``ValueError`` on unknown keys)."""
    from uvms_jax._config import load_toml

    d = load_toml(path)
    if set(d) - {"tune"}:
        raise ValueError(f"{path}: unknown table(s) {sorted(set(d) - {'tune'})}; expected a [tune] table")
    t = dict(d.get("tune", {}))
    bad = set(t) - set(CONFIG_KEYS)
    if bad:
        raise ValueError(f"{path}: [tune] unknown key(s) {sorted(bad)}; allowed: {sorted(CONFIG_KEYS)}")
    if "case" in t:
        c = t["case"]
        t["case"] = [str(x) for x in c] if isinstance(c, list) else [str(c)]
    if "tune" in t and isinstance(t["tune"], str):
        t["tune"] = [t["tune"]]
    if t.get("distributions") is not None:
        t["distributions"] = Path(t["distributions"])
    return t


def parse_args(argv=None):
    """Parse the command line; a ``--config`` file supplies defaults that flags override."""
    ap = build_parser()
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", type=Path, default=None)
    known, _ = pre.parse_known_args(argv)
    if known.config is not None:
        try:
            ap.set_defaults(**config_defaults(known.config))
        except (ValueError, OSError) as e:
            ap.error(str(e))
    return ap.parse_args(argv)


def main(argv=None, *, callback=None) -> int:
    """Entry point of ``uvms-tune``; returns the exit status.

    **Arguments:** `argv`: arguments (default ``sys.argv[1:]``); `callback`: passed to
    `tuning.train.tune_case` (tests use it to interrupt a run).
    """
    args = parse_args(argv)
    runtime.enable_precision("float64")
    import jax

    from uvms_jax._config import write_toml
    from uvms_jax.control import gains_to_dict
    from uvms_jax._config import pytree_to_dict

    from .evaluate import write_table
    from .train import tune_case

    cases = _cases(args.case)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    cache = args.compile_cache if args.compile_cache is not None else out / ".jax_cache"
    if str(cache).lower() != "none" and jax.config.jax_compilation_cache_dir is None:
        jax.config.update("jax_compilation_cache_dir", str(cache))
    try:
        configs = [
            TuneConfig(
                case=c, steps=args.steps, lr=args.lr, clip_norm=args.clip_norm, batch=args.batch, eval_batch=args.eval_batch,
                train_duration=args.train_duration, train_dt=args.train_dt, train_window_start=args.train_window_start, train_mode=args.train_mode, per_coordinate=args.per_coordinate,
                eval_duration=args.eval_duration, eval_dt=args.eval_dt, seed=args.seed, tune=tuple(args.tune),
                alpha2_low=args.alpha2_low, w_orientation=args.w_orientation, w_effort=args.w_effort, w_chatter=args.w_chatter,
                checkpoint_every=args.checkpoint_every, distributions=None if args.distributions is None else str(args.distributions),
            )
            for c in cases
        ]
    except ValueError as e:
        print(f"uvms-tune: error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    toml, summaries, timing, clik_cases = {}, {}, {}, []
    for tc in configs:
        case_dir = out / f"case{tc.case}"
        if args.fresh and (case_dir / "checkpoint.npz").exists():
            (case_dir / "checkpoint.npz").unlink()
        res = tune_case(tc, case_dir, log=lambda *a, **k: print(*a, **k, flush=True), callback=callback)
        toml[f"gains_case{tc.case}"] = gains_to_dict(res["gains"])
        if any(t.startswith("clik_") for t in res["tuned"]):
            clik_cases.append(tc.case)
            toml["clik"] = pytree_to_dict(res["clik"])
        _write_json(case_dir / "history.json", dict(history=res["history"], best_step=res["best_step"], best_loss=res["best_loss"], tuned=list(res["tuned"]), timing=res["timing"]))
        if not args.no_plot and res["history"]:
            from .plots import plot_loss_curve

            plot_loss_curve(res["history"], out / f"loss_curve_case{tc.case}.png", f"uvms-tune case {tc.case}: training loss")
        if res["summary"] is not None:
            summaries[f"case{tc.case}"] = res["summary"]
        timing[f"case{tc.case}"] = res["timing"]
        # Written after every case, so finished cases survive an interruption of a later one.
        write_toml(out / "tuned_gains.toml", toml)
    if len(clik_cases) > 1:
        print(f"uvms-tune: note: the CLIKA gains are shared by all cases in uvms-sim; [clik] holds case {clik_cases[-1]}'s", flush=True)
    if summaries:
        files = write_table(out / "before_after", summaries, extra=dict(options={k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}, timing=timing))
        print(f"wrote {', '.join(str(f) for f in files)}", flush=True)
    print(f"wrote {out / 'tuned_gains.toml'}; total {time.perf_counter() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
