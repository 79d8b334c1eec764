"""``uvms-identify``: fit the free-floating model to logged trials by gradient through the
rollout, or replay any folder of trials with given parameters.

    uvms-identify [--data DIR] [--out OUT]                 # identify (default: the shipped subset)
    uvms-identify --evaluate PARAMS --data DIR --out OUT   # replay every usable trial in DIR

Identification (`uvms_jax.identify.model`): the trials split into train and held-out by
trajectory id (legs ``-k`` of one ``NNN`` share a path; by default every third id in sorted
order, from the third, is held out, or ``--held-out``), Adam (optax) on the multiple-shooting
loss over the train trials' windows, vmapped over the windows, the parameters projected onto
their bounds after every step. The run saves a checkpoint every ``--checkpoint-every``
iterations and resumes from it when started again with the same options and ``--out``. It
writes in OUT:

- ``params.json`` (the identified parameters, per-trial initial rates, the options) and
  ``params.csv`` (name, entry, unit, prior, lower, upper, identified);
- ``history.csv`` (iteration, loss);
- ``errors.json`` / ``errors.csv``: per-trial and overall RMS roll, pitch, yaw-change (deg)
  and position-change (m) errors of whole-trial replays against mocap, for the prior, the
  identified model and the source's simulation (``reference_sim``, where the data folder's
  parent has it), on the train and held-out trials;
- ``figures/ID.png``: simulated against measured roll, pitch, yaw change, position change.

``--evaluate PARAMS`` (a ``params.json``, or ``prior`` for the preset) writes
``errors.json`` (overall ``roll_rmse_deg``, ``pitch_rmse_deg``, ...), ``errors.csv`` and the
figures for the trials of ``--data``. Bad options, a folder in another format, a damaged log
or a trial with no usable window are one-line errors with exit status 2 before anything
compiles; files already in OUT are replaced only with ``--force``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..data.logs import LogError, list_trials, load_trial, trajectory_id
from ..files import atomic_write, check_output_dir, json_default
from ..runtime import program_cache

PRESET = "bluerov2-alpha5-hinsdale"
OUTPUTS = ("params.json", "params.csv", "history.csv", "errors.json", "errors.csv")
DEFAULT_EXCLUDE = "009-1,003-0-test"


def _parser():
    p = argparse.ArgumentParser(prog="uvms-identify", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", help="folder of trials in the Hinsdale format (default: the shipped subset)")
    p.add_argument("--out", default="identify_out", help="output folder (default identify_out)")
    p.add_argument("--evaluate", metavar="PARAMS", help="replay the trials with PARAMS (a params.json, or 'prior') instead of fitting")
    p.add_argument("--iterations", type=int, default=120, help="Adam iterations (1-100000, default 120)")
    p.add_argument("--lr", type=float, default=0.1, help="Adam step in scale units (0 < lr <= 10, default 0.1)")
    p.add_argument("--window", type=float, default=4.0, help="shooting window, s (0.5-60, default 4)")
    p.add_argument("--dt", type=float, default=0.1, help="grid and RK4 step, s (0.01-0.2, default 0.1)")
    p.add_argument("--held-out", default=None, help="comma-separated trajectory ids held out (default: every third id)")
    p.add_argument("--exclude", default=DEFAULT_EXCLUDE, help=f"comma-separated trial ids left out (default {DEFAULT_EXCLUDE})")
    p.add_argument("--checkpoint-every", type=int, default=10, help="iterations between checkpoints (1-10000, default 10)")
    p.add_argument("--no-figures", action="store_true", help="skip the per-trial figures")
    p.add_argument("--force", action="store_true", help="replace the outputs already in --out")
    p.add_argument("--quiet", action="store_true", help="no progress on standard error")
    return p


def _error(msg) -> int:
    print("uvms-identify: error: " + " ".join(str(msg).split()), file=sys.stderr)
    return 2


def _check_ranges(a) -> None:
    checks = [
        ("--iterations", a.iterations, 1, 100000),
        ("--lr", a.lr, 1e-12, 10.0),
        ("--window", a.window, 0.5, 60.0),
        ("--dt", a.dt, 0.01, 0.2),
        ("--checkpoint-every", a.checkpoint_every, 1, 10000),
    ]
    for name, v, lo, hi in checks:
        if not (np.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"{name} = {v}: must be in [{lo}, {hi}]")
    if a.window < 5 * a.dt:
        raise ValueError(f"--window = {a.window}: must be at least 5 steps of --dt = {a.dt}")


def _data_dir(a) -> Path:
    if a.data is None:
        from ..data import hinsdale_dir

        return Path(str(hinsdale_dir())) / "trials"
    return Path(a.data)


def _reference_dir(data: Path) -> Path | None:
    for d in (data.parent / "reference_sim", data / "reference_sim"):
        if d.is_dir():
            return d
    return None


def _load(a, data: Path, quiet: bool):
    from ..presets import preset_joint_map
    from ..progress import log

    names = list_trials(data)
    excl = {s.strip() for s in a.exclude.split(",") if s.strip()}
    names = [n for n in names if n not in excl]
    if not names:
        raise LogError(f"--data {data}: no trial left after --exclude {a.exclude}")
    jm = preset_joint_map(PRESET)
    log(f"loading {len(names)} trials from {data}", quiet=quiet)
    return [load_trial(data, n, dt=a.dt, joint_map=jm) for n in names]


def _split(a, trials):
    ids = sorted({trajectory_id(t.name) for t in trials})
    if a.held_out is None:
        held = set(ids[2::3])
    else:
        held = {s.strip() for s in a.held_out.split(",") if s.strip()}
        unknown = sorted(held - set(ids))
        if unknown:
            raise ValueError(f"--held-out {a.held_out}: unknown trajectory id(s) {unknown} (ids in the data: {ids})")
    train = [t for t in trials if trajectory_id(t.name) not in held]
    test = [t for t in trials if trajectory_id(t.name) in held]
    if not train:
        raise ValueError(f"--held-out {a.held_out}: leaves no train trial")
    return train, test


def _read_reference(ref_dir: Path | None, trial):
    """The source's simulated pose on the trial's grid (NED, as the measured one) or None."""
    if ref_dir is None:
        return None
    from ..data.logs import read_log

    p = next((ref_dir / f"{trial.name}{s}" for s in (".csv.gz", ".csv") if (ref_dir / f"{trial.name}{s}").exists()), None)
    if p is None:
        return None
    cols = ("time_secs",) + tuple(f"qs{i}" for i in range(1, 7))
    r = read_log(p, cols)
    t = r["time_secs"]
    # the source's FLU angles and z-up world: roll, -pitch, -yaw; x, -y, -z
    sign = {"qs1": 1, "qs2": -1, "qs3": -1, "qs4": 1, "qs5": -1, "qs6": -1}
    tg = trial.t + trial.t0  # the source's simulation runs in the logs' time base
    x = {k: np.interp(tg, t, sign[k] * (np.unwrap(r[k]) if k == "qs3" else r[k])) for k in sign}
    ang = np.stack([x["qs1"], x["qs2"], x["qs3"]], -1)
    pos = np.stack([x["qs4"], x["qs5"], x["qs6"]], -1)
    inside = (tg >= t[0]) & (tg <= t[-1])
    return ang, pos, inside


def _rms_table(sums, names, model, split):
    rows = []
    for i, n in enumerate(names):
        c = max(int(sums["n"][i]), 1)
        rows.append(
            {
                "trial": n,
                "trajectory": trajectory_id(n),
                "split": split[n],
                "model": model,
                "samples": int(sums["n"][i]),
                "roll_rmse_deg": float(np.degrees(np.sqrt(sums["roll"][i] / c))),
                "pitch_rmse_deg": float(np.degrees(np.sqrt(sums["pitch"][i] / c))),
                "yaw_change_rmse_deg": float(np.degrees(np.sqrt(sums["yaw_change"][i] / c))),
                "position_change_rmse_m": float(np.sqrt(sums["position_change"][i] / c)),
            }
        )
    return rows


def _pooled(sums, idx):
    n = max(int(np.sum(sums["n"][idx])), 1)
    return {
        "trials": int(len(idx)),
        "samples": int(np.sum(sums["n"][idx])),
        "roll_rmse_deg": float(np.degrees(np.sqrt(np.sum(sums["roll"][idx]) / n))),
        "pitch_rmse_deg": float(np.degrees(np.sqrt(np.sum(sums["pitch"][idx]) / n))),
        "yaw_change_rmse_deg": float(np.degrees(np.sqrt(np.sum(sums["yaw_change"][idx]) / n))),
        "position_change_rmse_m": float(np.sqrt(np.sum(sums["position_change"][idx]) / n)),
    }


def _figure(path, trial, mask, curves, dt):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 7))
    FigureCanvasAgg(fig)
    axs = fig.subplots(4, 1, sharex=True)
    t = trial.t
    meas = trial.eta

    def series(ang, pos):
        return [
            np.degrees(ang[:, 0]),
            np.degrees(ang[:, 1]),
            np.degrees(ang[:, 2] - ang[0, 2]),
            np.linalg.norm(pos - pos[0], axis=-1),
        ]

    m_series = series(meas[:, 3:], meas[:, :3])
    labels = ["roll (deg)", "pitch (deg)", "yaw change (deg)", "|position change| (m)"]
    for k, ax in enumerate(axs):
        y = np.where(mask, m_series[k], np.nan)
        ax.plot(t, y, "k.", ms=2, label="mocap (measured)")
        for name, (ang, pos, style) in curves.items():
            ax.plot(t, series(ang, pos)[k], style, lw=1.2, label=name)
        ax.set_ylabel(labels[k])
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8, ncol=4, loc="best")
    axs[-1].set_xlabel("time from the trial's start (s)")
    fig.suptitle(f"trial {trial.name}: replay from its first sample (dt = {dt} s, RK4)")
    fig.savefig(path, dpi=90)


def _evaluate(prior, models: dict, trials, split, ref_dir, out: Path, dt, figures: bool, quiet: bool):
    """Replay every trial under each model (name -> (theta, v0 or None)); write errors and
    figures. **Returns:** the errors dict."""
    import jax

    from ..progress import compiling
    from .model import make_replays, replay, replay_errors

    rep = make_replays(trials)
    names = [t.name for t in trials]
    eta, mask = np.asarray(rep.eta), np.asarray(rep.mask)
    result, rows, replays = {}, [], {}
    run = jax.jit(lambda th: replay(prior, th, rep, dt))
    for model, theta in models.items():
        with compiling(f"replay ({model})", quiet=quiet):
            ang, pos = (np.asarray(x) for x in run(theta))
        replays[model] = (ang, pos)
        sums = replay_errors(ang, pos, eta, mask)
        rows += _rms_table(sums, names, model, split)
        result[model] = _block(sums, names, split)
    # the source's simulation where it exists, on the same samples
    ref = {t.name: _read_reference(ref_dir, t) for t in trials}
    have = [i for i, t in enumerate(trials) if ref[t.name] is not None]
    if have:
        K = eta.shape[1]
        ang = np.zeros((len(trials), K, 3))
        pos = np.zeros((len(trials), K, 3))
        m_ref = np.zeros_like(mask)
        for i in have:
            a_, p_, inside = ref[trials[i].name]
            n = len(a_)
            ang[i, :n], pos[i, :n] = a_, p_
            m_ref[i, :n] = mask[i, :n] & inside
        sums = replay_errors(ang, pos, eta, m_ref)
        sums = {k: v[have] for k, v in sums.items()}
        sub = [names[i] for i in have]
        rows += _rms_table(sums, sub, "reference_sim", split)
        result["reference_sim"] = _block(sums, sub, split)
        # the other models on the reference's trials, for a like-for-like comparison
        for model in models:
            s = replay_errors(*replays[model], eta, m_ref)
            result[model]["on_reference_trials"] = _block({k: v[have] for k, v in s.items()}, sub, split)
    first = next(iter(models))
    doc = {
        "units": {"roll_rmse_deg": "deg", "pitch_rmse_deg": "deg", "yaw_change_rmse_deg": "deg", "position_change_rmse_m": "m"},
        "definition": "RMS over the unmasked mocap samples of whole-trial replays from each trial's first sample",
        "dt_s": dt,
        **{k: v for k, v in result[first]["all"].items()},
        "models": result,
    }
    atomic_write(out / "errors.json", json.dumps(doc, indent=1, default=json_default, allow_nan=False))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    atomic_write(out / "errors.csv", buf.getvalue())
    if figures:
        fdir = out / "figures"
        fdir.mkdir(exist_ok=True)
        styles = ["C0-", "C3-", "C2--"]
        for i, t in enumerate(trials):
            n = len(t.t)
            curves = {m: (replays[m][0][i, :n], replays[m][1][i, :n], styles[k % 3]) for k, m in enumerate(models)}
            if ref[t.name] is not None:
                a_, p_, _ = ref[t.name]
                curves["reference_sim (source)"] = (a_, p_, "C1:")
            _figure(fdir / f"{t.name}.png", t, t.mask, curves, dt)
    return doc


def _block(sums, names, split):
    idx = {s: [i for i, n in enumerate(names) if split[n] == s] for s in ("train", "held_out")}
    out = {"all": _pooled(sums, list(range(len(names))))}
    for s, ix in idx.items():
        if ix:
            out[s] = _pooled(sums, ix)
    return out


def _theta_from_file(path: Path, specs):
    try:
        d = json.loads(path.read_text())
        theta = {k: np.asarray(d["parameters"][k], float) for k in specs}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"--evaluate {path}: not a params.json written by uvms-identify ({e})") from None
    for k, s in specs.items():
        if theta[k].shape != s.prior.shape or not np.all(np.isfinite(theta[k])):
            raise ValueError(f"--evaluate {path}: parameter {k} has shape {theta[k].shape}, expected {s.prior.shape}, finite")
    return theta


def _write_params(out: Path, specs, theta, v0, train, options, history):
    params = {k: np.asarray(theta[k]).tolist() for k in specs}
    doc = {
        "preset": PRESET,
        "parameters": params,
        "units": {k: list(s.unit) for k, s in specs.items()},
        "initial_rates": {t.name: np.asarray(v0[i]).tolist() for i, t in enumerate(train)},
        "initial_rates_units": ["m/s"] * 3 + ["rad/s"] * 3,
        "options": options,
        "final_loss": history[-1][1] if history else None,
    }
    atomic_write(out / "params.json", json.dumps(doc, indent=1, default=json_default, allow_nan=False))
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["parameter", "entry", "unit", "prior", "lower", "upper", "identified"])
    for k, s in specs.items():
        for j in range(len(s.prior)):
            w.writerow(
                [k, s.labels[j], s.unit[j], f"{s.prior[j]:.6g}", f"{s.lower[j]:.6g}", f"{s.upper[j]:.6g}", f"{float(theta[k][j]):.6g}"]
            )
    atomic_write(out / "params.csv", buf.getvalue())


def _fit(a, prior, specs, train, out: Path, quiet: bool):
    import jax
    import jax.numpy as jnp
    import optax

    from ..files import atomic_savez
    from ..progress import bar, compiling, log
    from ..reliability import DamagedFile, read_npz, report_progress
    from .model import V0_LOWER, V0_SCALE, LossConfig, make_windows

    win = make_windows(train, a.window)
    used = set(np.asarray(win.trial).tolist())
    lost = [t.name for i, t in enumerate(train) if i not in used]
    if lost:
        raise ValueError(f"trial(s) {lost}: no usable {a.window} s window (pass them to --exclude or shorten --window)")
    cfg = LossConfig(dt=a.dt)
    v_prior = np.stack([t.eta_dot0 for t in train])
    scale = {k: jnp.asarray(s.scale) for k, s in specs.items()}
    scale["v0"] = jnp.asarray(V0_SCALE)
    lo = {k: jnp.asarray((s.lower - s.prior) / s.scale) for k, s in specs.items()}
    hi = {k: jnp.asarray((s.upper - s.prior) / s.scale) for k, s in specs.items()}
    lo["v0"], hi["v0"] = jnp.asarray(V0_LOWER / V0_SCALE), jnp.asarray(-V0_LOWER / V0_SCALE)
    base = {k: jnp.asarray(s.prior) for k, s in specs.items()}
    base["v0"] = jnp.asarray(v_prior)

    pulls = {k: _Pull(jnp.asarray(s_.prior), jnp.asarray(s_.scale)) for k, s_ in specs.items()}
    data = _FitData(prior, win, base, scale, lo, hi, pulls)
    opt = optax.adam(a.lr)
    adam = _adam_step()

    def step(u, s):
        return adam(u, s, data, cfg=cfg, lr=a.lr)

    u = {k: jnp.zeros_like(base[k]) for k in base}
    s = opt.init(u)
    it0, history = 0, []
    ck = out / "checkpoint.npz"
    key = _options_key(a, train)
    leaves, tdef = jax.tree_util.tree_flatten((u, s))
    if ck.exists():
        remedy = "delete it (the fit starts over) or use --force"
        z = read_npz(ck, remedy=remedy, fields={"key": (), "iteration": (), "history": (-1, 2)})
        if str(z["key"]) == key:
            for i, x in enumerate(leaves):
                if f"leaf{i}" not in z or np.shape(z[f"leaf{i}"]) != np.shape(x):
                    raise DamagedFile(f"{ck}: damaged (leaf{i} missing or of another shape than {np.shape(x)}); {remedy}")
            (u, s) = jax.tree_util.tree_unflatten(tdef, [jnp.asarray(z[f"leaf{i}"]) for i in range(len(leaves))])
            it0 = int(z["iteration"])
            history = [(int(i), float(v)) for i, v in z["history"].tolist()]
            log(f"resuming from {ck} at iteration {it0}", quiet=quiet)
    report_progress(it0, a.iterations, "iterations (checkpointed)")
    log(
        f"fitting {sum(s_.prior.size for s_ in specs.values()) + v_prior.size} parameters to {len(train)} train trials ({win.eta.shape[0]} windows of {a.window} s)",
        quiet=quiet,
    )
    if it0 < a.iterations:
        with compiling("the loss and its gradient", quiet=quiet):
            u1, s1, val = step(u, s)
            jax.block_until_ready(val)
        u, s = u1, s1
        history.append((it0, float(val)))
        it = it0 + 1
        with bar(total=a.iterations, initial=it, desc="Adam", unit="it", quiet=quiet) as pb:
            while it < a.iterations:
                u, s, val = step(u, s)
                history.append((it, float(val)))
                it += 1
                pb.update(1)
                pb.set_postfix(loss=f"{float(val):.4g}")
                if it % a.checkpoint_every == 0 or it == a.iterations:
                    leaves = jax.tree_util.tree_leaves((u, s))
                    atomic_savez(
                        ck,
                        key=np.asarray(key),
                        iteration=np.asarray(it),
                        history=np.asarray(history),
                        **{f"leaf{i}": np.asarray(x) for i, x in enumerate(leaves)},
                    )
                    report_progress(it, a.iterations, "iterations (checkpointed)")
    th, v0 = _unpack(data, u)
    return {k: np.asarray(v) for k, v in th.items()}, np.asarray(v0), history


class _Pull(NamedTuple):
    """A parameter's prior and scale, for the prior pull of `window_loss`."""

    prior: Any
    scale: Any


class _FitData(NamedTuple):
    """The arrays a fit step reads: the prior model, the windows, the unconstrained map
    (theta = base + scale u, u clipped to [lo, hi]) and the prior pulls."""

    prior: Any
    win: Any
    base: dict
    scale: dict
    lo: dict
    hi: dict
    pulls: dict


def _unpack(d: _FitData, u):
    th = {k: d.base[k] + d.scale[k] * u[k] for k in u}
    return {k: th[k] for k in d.pulls}, th["v0"]


@program_cache
def _adam_step():
    """One Adam step of the fit, ``step(u, s, data, *, cfg, lr) -> (u, s, loss)``: one
    jitted function for every fit of the process, the data an argument (a second fit of
    the same shapes, e.g. a resumed one, reuses its trace)."""
    import jax
    import jax.numpy as jnp
    import optax

    from .model import window_loss

    def step(u, s, d: _FitData, *, cfg, lr):
        def loss(u):
            th, v0 = _unpack(d, u)
            return window_loss(d.prior, th, v0, d.win, cfg, d.pulls)

        val, g = jax.value_and_grad(loss)(u)
        upd, s = optax.adam(lr).update(g, s, u)
        u = optax.apply_updates(u, upd)
        return {k: jnp.clip(u[k], d.lo[k], d.hi[k]) for k in u}, s, val

    return jax.jit(step, static_argnames=("cfg", "lr"))


def _options_key(a, train):
    """The checkpoint's key: the options that shape the fit and the package version (a
    checkpoint of other options or another version starts the fit over)."""
    from ..reliability import stable_key

    d = {"data": [t.name for t in train], "window": a.window, "dt": a.dt, "lr": a.lr, "held_out": a.held_out, "exclude": a.exclude}
    return stable_key(d)


def main(argv=None) -> int:
    """Entry point of ``uvms-identify``; returns the exit status (130 after Ctrl-C, with one
    line saying how many checkpointed iterations were done)."""
    from ..reliability import run_command

    return run_command("uvms-identify", lambda intr: _main(argv), hard_exit=argv is None)


def _main(argv) -> int:
    from ..reliability import FolderBusy, FolderLock, exists, remove_if_empty

    a = _parser().parse_args(argv)
    lock, existed = None, exists(a.out)
    try:
        _check_ranges(a)
        data = _data_dir(a)
        out = Path(a.out)
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out}: is a file, not a folder")
        made = [n for n in OUTPUTS if (out / n).exists()]
        if made and not a.force:
            if a.evaluate is None and (out / "checkpoint.npz").exists() and not (out / "params.json").exists():
                pass  # an unfinished run: resume
            else:
                raise ValueError(f"--out {out}: holds {made} already; pass --force to replace them or choose another folder")
        if a.evaluate is not None and a.evaluate != "prior" and not Path(a.evaluate).is_file():
            raise ValueError(f"--evaluate {a.evaluate}: no such file (a params.json of uvms-identify, or 'prior')")
        check_output_dir(out)
        lock = FolderLock(out, "uvms-identify").acquire()
        trials = _load(a, data, a.quiet)
    except (ValueError, LogError, FolderBusy) as e:
        if lock is not None:
            lock.release()
            remove_if_empty(out, existed)
        return _error(e)
    try:
        return _identify(a, data, out, trials)
    finally:
        lock.release()


def _identify(a, data: Path, out: Path, trials) -> int:
    from ..runtime import enable_precision

    enable_precision("float64")
    from ..presets import preset_params
    from .model import parameter_specs

    prior = preset_params(PRESET)
    specs = parameter_specs(prior)
    ref_dir = _reference_dir(data)
    prior_theta = {k: s.prior for k, s in specs.items()}
    t_start = time.perf_counter()
    try:
        if a.evaluate is not None:
            theta = prior_theta if a.evaluate == "prior" else _theta_from_file(Path(a.evaluate), specs)
            split = {t.name: "evaluated" for t in trials}
            doc = _evaluate(prior, {"evaluated": theta}, trials, split, ref_dir, out, a.dt, not a.no_figures, a.quiet)
        else:
            train, test = _split(a, trials)
            split = {t.name: "train" for t in train} | {t.name: "held_out" for t in test}
            theta, v0, history = _fit(a, prior, specs, train, out, a.quiet)
            options = {k: getattr(a, k) for k in ("window", "dt", "lr", "iterations", "held_out", "exclude")}
            options["train"] = [t.name for t in train]
            options["held_out_trials"] = [t.name for t in test]
            hb = io.StringIO()
            csv.writer(hb).writerows([("iteration", "loss (mean squared weighted residual, 1)")] + [(i, f"{v:.8g}") for i, v in history])
            atomic_write(out / "history.csv", hb.getvalue())
            _write_params(out, specs, theta, v0, train, options, history)
            doc = _evaluate(
                prior, {"identified": theta, "prior": prior_theta}, trials, split, ref_dir, out, a.dt, not a.no_figures, a.quiet
            )
    except (ValueError, LogError) as e:
        return _error(e)
    m = doc["models"]
    for name, blk in m.items():
        for s in ("train", "held_out", "all"):
            if s in blk:
                b = blk[s]
                print(
                    f"{name:14s} {s:9s} trials {b['trials']:3d}  roll RMSE {b['roll_rmse_deg']:.3f} deg  pitch RMSE {b['pitch_rmse_deg']:.3f} deg  yaw change {b['yaw_change_rmse_deg']:.3f} deg  position change {b['position_change_rmse_m']:.3f} m"
                )
    print(f"wall time {time.perf_counter() - t_start:.0f} s; outputs in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
