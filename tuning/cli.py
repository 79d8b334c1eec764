"""``uvms-tune``: gradient-based tuning of the controller gains through the rollout.

    uvms-tune                          # case 4, defaults of tuning/default.toml, results in ./tune_out/
    uvms-tune --case 2 4 --steps 60 --out run1
    uvms-tune --case all --tune default exponents clik
    uvms-tune --preset bluerov2-alpha5 --allocation box_lsq --out rov   # the BlueROV2 Heavy + Alpha 5

Training: Adam (gradient clipped by global norm) on the mean loss of a batch of sampled
scenarios (`sweeps` distributions), smooth surrogates, a shorter horizon and a coarser step.
Evaluation: the Table 4 gains and the tuned gains on a separate held-out batch (another
key), with the paper's non-smooth functions, 50 s and 5 ms step.

``--preset NAME`` (`uvms_jax.presets`) tunes on a real vehicle instead of the paper's model:
its model and task are the base of both batches, and its thrusters (``--allocation``) and
joint motors act between the controller and the plant, with soft differentiable limits in
training and the hard ones in the evaluation (as ``uvms-sim --preset``).

Outputs in OUT: ``tuned_gains.toml`` (``[gains_caseK]`` tables, accepted by
``uvms-sim --config`` and ``uvms-sweep --gains``, with ``[model] preset`` and ``[actuators]
allocation`` after ``--preset``; cases tuned earlier into the same folder on the same model
are kept), ``loss_curve_caseK.png``, ``before_after.json`` / ``.csv`` (units in the CSV headers,
the metrics window in every row; the tables are also printed on standard output),
``caseK/history.json`` and ``caseK/checkpoint.npz``. A checkpoint is written every
``--checkpoint-every`` steps; rerun the same command (``--steps``, the evaluation options and
output-only options may change) to resume an interrupted run. A checkpoint made with other
training options is refused unless ``--fresh`` (or ``--force``) starts over; so are earlier
results in OUT tuned on another model (replaced with ``--force``). Progress goes
to standard error (``--quiet`` silences it); standard output carries only the final tables.

Every usage error (an option out of range, an unreadable file, an output folder that cannot
be written, a checkpoint that cannot be resumed) is one line ``uvms-tune: error: ...`` on
standard error and exit status 2, before anything is compiled. A result file that cannot be
written later is named, with exit status 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from uvms_jax import progress, runtime

from .errors import CheckpointError, OptionError, option_flag
from .train import TuneConfig

_D = TuneConfig()

#: Keys of a [tune] table (TuneConfig fields; "case" may be a number, a list or "all").
CONFIG_KEYS = tuple(f.name for f in dataclasses.fields(TuneConfig))


class UsageError(ValueError):
    """A usage error of ``uvms-tune`` (printed as one line, exit status 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # One line (no usage block): the message names the option and what it accepts.
        self.exit(2, f"{self.prog}: error: {message}\n")


def parse_cases(values, where: str = "--case") -> list:
    """Case numbers from ``--case`` values (numbers 1-4 or "all"); `UsageError` otherwise."""
    values = [values] if isinstance(values, (str, int)) else list(values)
    if [str(v) for v in values] == ["all"]:
        return [1, 2, 3, 4]
    out = []
    for v in values:
        ok = isinstance(v, int) and not isinstance(v, bool) or isinstance(v, str) and v.strip().isdigit()
        c = int(v) if ok else None
        if c not in (1, 2, 3, 4):
            raise UsageError(f"{where} {v!r}: allowed values are 1, 2, 3, 4 or 'all'")
        if c not in out:
            out.append(c)
    return out


def build_parser():
    ap = _Parser(prog="uvms-tune", description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--config", type=Path, default=None, help="TOML file with a [tune] table of these options (see tuning/default.toml)")
    ap.add_argument("--case", nargs="+", default=[str(_D.case)], help="controller case(s) 1-4, or 'all'")
    ap.add_argument("--steps", type=int, default=_D.steps, help="optimiser steps per case")
    ap.add_argument("--lr", type=float, default=_D.lr, help="Adam learning rate (unconstrained space: log gains, logits)")
    ap.add_argument("--clip-norm", type=float, default=_D.clip_norm, help="clip the gradient to this global norm before Adam")
    ap.add_argument("--batch", type=int, default=_D.batch, help="training scenarios (batched)")
    ap.add_argument("--eval-batch", type=int, default=_D.eval_batch, help="held-out scenarios (0: no evaluation)")
    ap.add_argument("--train-duration", type=float, default=_D.train_duration, help="training horizon, s")
    ap.add_argument("--train-dt", type=float, default=_D.train_dt, help="training RK4 step, s (must divide 0.05)")
    ap.add_argument("--train-window-start", type=float, default=_D.train_window_start, help="loss window (t0, train-duration], s")
    ap.add_argument(
        "--train-mode",
        choices=("smooth", "paper", "paper-sat"),
        default=_D.train_mode,
        help="training functions: smooth surrogates, the paper's (continuous sat) or all as printed",
    )
    ap.add_argument("--eval-duration", type=float, default=_D.eval_duration, help="evaluation horizon, s (the paper's)")
    ap.add_argument("--eval-dt", type=float, default=_D.eval_dt, help="evaluation RK4 step, s")
    ap.add_argument("--seed", type=int, default=_D.seed, help="seed of the training and held-out batches (0 .. 2^32 - 1)")
    ap.add_argument(
        "--tune",
        nargs="+",
        default=list(_D.tune),
        help="gains to tune: names (c1 ... alpha4, clik_k_p, clik_k_o) that the case uses, or groups: default (the case's "
        "law gains and the ESO rates), exponents, eso, clik (a group gives the members the case uses)",
    )
    ap.add_argument(
        "--per-coordinate",
        action=argparse.BooleanOptionalAction,
        default=_D.per_coordinate,
        help="tune per-coordinate gains coordinate by coordinate, or one value per gain for all coordinates",
    )
    ap.add_argument("--alpha2-low", type=float, default=_D.alpha2_low, help="alpha2 is tuned in (alpha2-low, 1) (Lemma 1)")
    ap.add_argument("--w-orientation", type=float, default=_D.w_orientation, help="weight of the orientation error vs position")
    ap.add_argument("--w-effort", type=float, default=_D.w_effort, help="w_u, weight of the normalised RMS control effort")
    ap.add_argument("--w-chatter", type=float, default=_D.w_chatter, help="w_c, weight of the normalised chattering")
    ap.add_argument("--checkpoint-every", type=int, default=_D.checkpoint_every, help="steps between checkpoints")
    ap.add_argument(
        "--distributions", type=Path, default=None, help="TOML file whose [distributions] table overrides those of sweeps/default.toml"
    )
    ap.add_argument(
        "--trajectory",
        type=Path,
        default=None,
        help="TOML file whose [trajectory] table (kind = waypoints | spline | paper, as uvms-sim --config reads it) "
        "replaces the scenarios' Eq. (42) trajectory",
    )
    ap.add_argument(
        "--preset",
        default=_D.preset,
        help="tune on this vehicle (uvms_jax.presets: bluerov2-alpha5) with its thrusters and joint motors; default: the paper's model",
    )
    ap.add_argument(
        "--allocation",
        default=_D.allocation,
        help="thrust allocation of the preset: clip, redistributed or box_lsq (default box_lsq; only with --preset)",
    )
    ap.add_argument(
        "--controller",
        default=_D.controller,
        metavar="MODULE:FACTORY",
        help="tune a controller of your own: FACTORY() in MODULE (a module name or a .py file) returns (Controller, gains); "
        "its declared gains are tuned in their declared domains (--tune names them), in the loop of --case's settings",
    )
    ap.add_argument("--out", type=Path, default=Path("tune_out"), help="output folder")
    ap.add_argument(
        "--fresh",
        "--force",
        dest="fresh",
        action="store_true",
        help="discard the checkpoints of the cases run (also those made with other options) and start over; "
        "results in OUT tuned on another model (preset, allocation) are replaced, not merged",
    )
    ap.add_argument("--no-plot", action="store_true", help="skip the loss-curve PNG")
    ap.add_argument("--quiet", action="store_true", help="no progress on standard error (errors and warnings still)")
    ap.add_argument(
        "--no-cache", action="store_true", help="do not use JAX's persistent compilation cache (also: environment UVMS_JAX_NO_CACHE=1)"
    )
    return ap


def _tune_kwargs(d: dict) -> dict:
    """TuneConfig keyword arguments from parsed options or a [tune] table (without case)."""
    kw = {k: d[k] for k in CONFIG_KEYS if k in d and k != "case"}
    if "tune" in kw:
        kw["tune"] = (kw["tune"],) if isinstance(kw["tune"], str) else tuple(kw["tune"])
    for k in ("distributions", "trajectory"):
        if kw.get(k) is not None:
            kw[k] = str(kw[k])
    return kw


def config_defaults(path) -> dict:
    """Parser defaults from the [tune] table of a TOML file, validated (``ValueError``
    naming the file, the key and its allowed range)."""
    from uvms_jax import load_toml

    path = Path(path)
    d = load_toml(path, "--config")
    if set(d) - {"tune"}:
        raise ValueError(f"{path}: unknown table(s) {sorted(set(d) - {'tune'})}; expected a [tune] table")
    if not isinstance(d.get("tune", {}), dict):
        raise ValueError(f"{path}: [tune] must be a table of keys, got {type(d['tune']).__name__} {d['tune']!r}")  # noqa: TRY004
    t = dict(d.get("tune", {}))
    bad = set(t) - set(CONFIG_KEYS)
    if bad:
        raise ValueError(f"{path}: [tune] unknown key(s) {sorted(bad)}; allowed: {sorted(CONFIG_KEYS)}")
    cases = [_D.case]
    if "case" in t:
        c = t["case"]
        try:
            cases = parse_cases(c, where=f"{path}: [tune] case =")
        except UsageError as e:
            raise ValueError(str(e)) from None
        t["case"] = [str(x) for x in c] if isinstance(c, list) else [str(c)]
    for c in cases:
        try:
            TuneConfig(case=c, **_tune_kwargs(t))
        except OptionError as e:
            raise ValueError(f"{path}: [tune] {e}") from None
        except TypeError as e:
            raise ValueError(f"{path}: [tune] {e}") from None
    if "tune" in t and isinstance(t["tune"], str):
        t["tune"] = [t["tune"]]
    for k in ("distributions", "trajectory"):
        if t.get(k) is not None:
            t[k] = Path(t[k])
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
        except ValueError as e:
            ap.error(str(e))
    return ap.parse_args(argv)


@dataclasses.dataclass
class Plan:
    """What a run will do, checked before anything is compiled."""

    configs: list
    out: Path
    toml: dict  # tuned_gains.toml as it is (merged into)
    table: dict  # before_after.json's cases as they are (merged into)
    lock: Any = None  # the output folder's `uvms_jax.reliability.FolderLock`, held until the run ends


def _read_previous(path: Path, read, fresh: bool) -> dict:
    if not path.exists():
        return {}
    try:
        return read(path)
    except (OSError, ValueError) as e:
        if fresh:
            return {}
        raise UsageError(f"{path}: an earlier result that cannot be read ({e}); move it away or rerun with --force to replace it") from None


def prepare(args) -> Plan:
    """Check every option, the output folder, the checkpoints and the earlier results of the
    output folder; `UsageError` (one line) on the first problem. Compiles nothing."""
    from uvms_jax.files import check_output_dir

    cases = parse_cases(args.case)
    if args.controller is not None and len(cases) > 1:
        raise UsageError(f"--case {' '.join(map(str, cases))}: with --controller give one case (its loop settings; the law is yours)")
    configs = []
    for c in cases:
        try:
            configs.append(TuneConfig(case=c, **_tune_kwargs(vars(args))))
        except OptionError as e:
            raise UsageError(f"{option_flag(e.field)} {e.detail}") from None
    from uvms_jax.reliability import FolderBusy, FolderLock, exists, remove_if_empty, remove_stale_temporaries

    existed = exists(args.out)
    try:
        out = check_output_dir(args.out, "--out")
        lock = FolderLock(out, "uvms-tune").acquire()
    except (ValueError, FolderBusy) as e:
        raise UsageError(str(e)) from None
    try:
        remove_stale_temporaries(out, alone=lock.alone)
        for tc in configs:
            remove_stale_temporaries(out / tc.label, alone=lock.alone)
        return _prepare(args, configs, out, lock)
    except BaseException:
        lock.release()
        remove_if_empty(out, existed)
        raise


def _prepare(args, configs, out, lock) -> Plan:
    from uvms_jax import load_toml

    from .checkpoint import check_checkpoint

    if not args.fresh:
        for tc in configs:
            try:
                check_checkpoint(out / tc.label / "checkpoint.npz", key=tc.training_key(), options=tc.training_options())
            except CheckpointError as e:
                raise UsageError(str(e)) from None
    toml = _read_previous(out / "tuned_gains.toml", load_toml, args.fresh)
    doc = _read_previous(out / "before_after.json", lambda p: dict(json.loads(p.read_text())), args.fresh)
    model = model_tables(configs[0])
    held = [m for m in ((_model_of_toml(toml) if toml else model), (_model_of_doc(doc) if doc else model)) if m != model]
    if held:  # earlier results of another model are not merged with these
        if not args.fresh:
            held = _describe(held[0])
            raise UsageError(
                f"--out {out} holds results tuned on {held}, this run tunes on {_describe(model)}; "
                "choose another --out or rerun with --force to replace them"
            )
        toml, doc = {}, {}
    return Plan(configs=configs, out=out, toml=toml, table=dict(doc.get("cases", {})), lock=lock)


def model_tables(tc: TuneConfig) -> dict:
    """The tables of ``tuned_gains.toml`` that name the model the gains were tuned on:
    ``{"model": {"preset": ...}, "actuators": {"allocation": ...}}`` with a preset (read by
    `uvms_jax.cli.job.SimJob.from_args`), ``{}`` for the paper's model."""
    if tc.preset is None:
        return {}
    return {"model": {"preset": tc.preset}, "actuators": {"allocation": tc.allocation}}


def _model_of_toml(toml: dict) -> dict:
    preset = (toml.get("model") or {}).get("preset")
    if preset is None:
        return {}
    return {"model": {"preset": preset}, "actuators": {"allocation": (toml.get("actuators") or {}).get("allocation", "box_lsq")}}


def _model_of_doc(doc: dict) -> dict:
    if doc.get("preset") is None:
        return {}
    return {"model": {"preset": doc["preset"]}, "actuators": {"allocation": doc.get("allocation")}}


def _describe(model: dict) -> str:
    if not model:
        return "the paper's model"
    return f"preset {model['model']['preset']!r} with {model['actuators']['allocation']!r} allocation"


def main(argv=None, *, callback=None) -> int:
    """Entry point of ``uvms-tune``; returns the exit status (0, 1: a result file could not
    be written, 2: a usage error, reported before anything is compiled; 130 after Ctrl-C,
    with one line saying how many steps were checkpointed).

    **Arguments:** `argv`: arguments (default ``sys.argv[1:]``); `callback`: passed to
    `tuning.train.tune_case` (tests use it to interrupt a run).
    """
    from uvms_jax.reliability import run_command

    return run_command("uvms-tune", lambda intr: _main(argv, callback), hard_exit=argv is None)


def _main(argv, callback) -> int:
    try:
        args = parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a usage error (2, already printed)
        return e.code if isinstance(e.code, int) else 2
    runtime.enable_precision("float64")
    try:
        plan = prepare(args)
    except UsageError as e:
        print(f"uvms-tune: error: {e}", file=sys.stderr)
        return 2
    from uvms_jax.files import ResultWriteError

    try:
        return _run(args, plan, callback)
    except ResultWriteError as e:
        print(f"uvms-tune: error: {e}", file=sys.stderr)
        return 1
    except CheckpointError as e:  # a checkpoint that passed the header check but does not fit
        print(f"uvms-tune: error: {e}", file=sys.stderr)
        return 2
    finally:
        plan.lock.release()


def _run(args, plan: Plan, callback) -> int:
    from uvms_jax import gains_to_dict
    from uvms_jax.files import atomic_write, json_default

    from .evaluate import format_table, write_table
    from .own import gains_dict
    from .train import tune_case

    runtime.enable_compilation_cache(not args.no_cache)
    out, toml, table = plan.out, dict(plan.toml), dict(plan.table)
    model = model_tables(plan.configs[0])
    toml.update(model)
    extra = {"preset": plan.configs[0].preset, "allocation": plan.configs[0].allocation}
    log = lambda msg: progress.log(msg, quiet=args.quiet)
    t0 = time.perf_counter()
    done, clik_cases = [], []
    for tc in plan.configs:
        case_dir = out / tc.label
        ck = case_dir / "checkpoint.npz"
        if args.fresh and ck.exists():
            ck.unlink()
        res = tune_case(tc, case_dir, log=log, callback=callback, quiet=args.quiet)
        if tc.controller is None:
            toml[f"gains_case{tc.case}"] = gains_to_dict(res["gains"])
        else:
            toml["controller"] = {"factory": tc.controller}
            toml["gains_controller"] = gains_dict(res["gains"])
        if any(t.startswith("clik_") for t in res["tuned"]):
            clik_cases.append(tc.case)
            toml["clik"] = {f.name: _plain(getattr(res["clik"], f.name)) for f in dataclasses.fields(res["clik"])}
        history = {
            "units": {
                "loss": "-",
                "track": "-",
                "pos": "- (of the initial)",
                "ori": "- (of the initial)",
                "effort": "- (of the initial)",
                "chatter": "- (of the initial)",
                "grad_norm": "-",
                "diverged": "fraction",
                "time_s": "s",
            },
            "window": list(tc.loss_config().window),
            "history": res["history"],
            "best_step": res["best_step"],
            "best_loss": res["best_loss"],
            "tuned": list(res["tuned"]),
            "options": tc.training_options(),
            "timing": res["timing"],
        }
        atomic_write(case_dir / "history.json", json.dumps(history, indent=1, allow_nan=True, default=json_default))
        if not args.no_plot and res["history"]:
            from .plots import plot_loss_curve

            plot_loss_curve(
                res["history"],
                out / f"loss_curve_{tc.label}.png",
                f"uvms-tune {tc.name}{'' if tc.preset is None else ' on ' + tc.preset}: training loss",
            )
        if res["summary"] is not None:
            table[tc.label] = {
                **res["summary"],
                "window": list(res["window"]),
                "best_step": res["best_step"],
                "options": {**dataclasses.asdict(tc), "tune": list(tc.tune)},
                "timing": res["timing"],
            }
            done.append((tc, res))
        # Written after every case, so finished cases survive an interruption of a later one.
        _write_toml(out / "tuned_gains.toml", toml)
        if table:
            files = write_table(out / "before_after", table, extra)
    if len(clik_cases) > 1:
        log(f"uvms-tune: note: the CLIKA gains are shared by all cases in uvms-sim; [clik] holds case {clik_cases[-1]}'s")
    log(
        f"wrote {out / 'tuned_gains.toml'}"
        + (f", {', '.join(str(f) for f in files)}" if table else "")
        + f"; total {time.perf_counter() - t0:.0f} s"
    )
    for tc, res in done:
        w = res["window"]
        before = "Table 4 gains" if tc.controller is None else "initial gains"
        print(format_table(res["summary"], f"{tc.name}: held-out batch, before ({before}) / after (tuned, step {res['best_step']})", w))
        print()
    print(f"tuned gains: {out / 'tuned_gains.toml'}")
    return 0


def _write_toml(path: Path, d: dict) -> None:
    """`uvms_jax.write_toml` (atomic); a failed write removes its temporary file and names
    the result (`uvms_jax.files.ResultWriteError`)."""
    from uvms_jax import write_toml
    from uvms_jax.files import ResultWriteError

    try:
        write_toml(path, d)
    except OSError as e:
        for tmp in path.parent.glob(f"{path.name}.tmp*"):
            tmp.unlink(missing_ok=True)
        raise ResultWriteError(f"{path}: not written ({e.strerror or e})") from e


def _plain(x):
    import numpy as np

    a = np.asarray(x)
    return a.item() if a.ndim == 0 else a.tolist()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
