"""uvms-tune's usage errors: each bad input is one line ``uvms-tune: error: ...`` naming the
option and what it accepts, exit status 2, before anything is compiled, with every earlier
result (and checkpoint) of the output folder unchanged and no temporary file left.

Nothing here compiles a rollout: `tuning.train.tune_case` is replaced by a function that
fails the test, and XLA's compile events are counted around each call (a positive control
shows that the counter sees a compilation). Last, the loss-curve figure of the results is
checked against the history it draws.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tuning.train
from tuning.checkpoint import save_checkpoint
from tuning.cli import main
from tuning.loss import Terms
from tuning.train import TABLE4_ALPHA2, TuneConfig

ROOT = Path(__file__).resolve().parents[1]
#: A short configuration (the options a checkpoint is made with below).
SHORT = ["--case", "4", "--steps", "4", "--batch", "2", "--train-duration", "0.5", "--train-window-start", "0.1", "--no-cache"]
SHORT_CONFIG = TuneConfig(case=4, steps=4, batch=2, train_duration=0.5, train_window_start=0.1)

#: The real `tune_case` (the autouse fixture replaces it in `tuning.train`).
TUNE_CASE = tuning.train.tune_case
_COMPILES = [0]


def _count(event, duration, **kw):
    if event == "/jax/core/compile/backend_compile_duration":
        _COMPILES[0] += 1


jax.monitoring.register_event_duration_secs_listener(_count)


@pytest.fixture(autouse=True)
def no_tuning(monkeypatch):
    """A usage error must stop the command before `tune_case`: reaching it fails the test."""

    def reached(*a, **k):
        raise AssertionError("tune_case was reached: the bad input was not refused before compiling")

    monkeypatch.setattr(tuning.train, "tune_case", reached)


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def earlier(tmp_path):
    """An output folder holding the results of an earlier run (case 2 tables and a case-4
    checkpoint made with `SHORT_CONFIG`)."""
    out = tmp_path / "out"
    (out / "case4").mkdir(parents=True)
    (out / "tuned_gains.toml").write_text("[gains_case2]\nk1 = 3.0\n")
    (out / "before_after.json").write_text(json.dumps({"cases": {"case2": {"n_scenarios": 2}}}))
    (out / "case4" / "history.json").write_text("{}")
    theta = {"k1": np.zeros(())}
    ref = Terms(pos=np.ones(2), ori=np.ones(2), effort=np.ones((2, 10)), chatter=np.ones((2, 10)), diverged=np.zeros(2, bool))
    save_checkpoint(
        out / "case4" / "checkpoint.npz",
        key=SHORT_CONFIG.training_key(),
        step=2,
        theta=theta,
        best=theta,
        opt_state=(np.zeros(()),),
        rng=np.zeros(2, np.uint32),
        ref=ref,
        meta={"history": [], "best_loss": 1.0, "best_step": 0},
        options=SHORT_CONFIG.training_options(),
    )
    return out


def _refused(argv, capsys, folder: Path, *needles):
    """Run ``main(argv)``; assert exit 2, one error line containing `needles`, nothing on
    stdout, no compilation, `folder` unchanged and free of temporary files."""
    before = _snapshot(folder) if folder.exists() else None
    n0 = _COMPILES[0]
    rc = main(argv)
    cap = capsys.readouterr()
    assert rc == 2, cap.err
    assert cap.out == ""
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("uvms-tune: error: "), cap.err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert _COMPILES[0] == n0, "something was compiled before the error"
    if before is not None:
        assert _snapshot(folder) == before
        assert not [p for p in folder.rglob("*") if ".tmp" in p.name]
    return lines[0]


def test_table4_alpha2_is_that_of_the_gains():
    from uvms_jax.control import paper_gains

    assert np.all(np.asarray(paper_gains(10).alpha2) == TABLE4_ALPHA2)


def test_the_compile_counter_sees_a_compilation():
    n0 = _COMPILES[0]
    jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0)(jnp.arange(7.0)).block_until_ready()
    assert _COMPILES[0] > n0


BAD = [
    (["--case", "5"], "--case '5'", "allowed values are 1, 2, 3, 4 or 'all'"),
    (["--case", "x"], "--case 'x'", "allowed values are 1, 2, 3, 4 or 'all'"),
    (["--case", "0", "4"], "--case '0'", "allowed values"),
    (["--alpha2-low", "1.5"], "--alpha2-low 1.5", "allowed range is [0, 1)"),
    (["--alpha2-low", "-0.1"], "--alpha2-low -0.1", "allowed range is [0, 1)"),
    (["--tune", "alpha2", "--alpha2-low", "0.96"], "--alpha2-low 0.96", f"[0, {TABLE4_ALPHA2})"),
    (["--w-effort", "-1"], "--w-effort -1.0", "allowed range is [0, inf)"),
    (["--w-orientation", "nan"], "--w-orientation nan", "allowed range is [0, inf)"),
    (["--w-chatter", "inf"], "--w-chatter inf", "allowed range is [0, inf)"),
    (["--distributions", "missing.toml"], "--distributions missing.toml", "no such file"),
    (["--case", "1", "--tune", "rho5"], "--tune rho5", "not used by case 1"),
    (["--case", "3", "--tune", "kd1"], "--tune kd1", "not used by case 3"),
    (["--case", "4", "--tune", "rho4"], "--tune rho4", "case 4 uses c1"),
    (["--tune", "c9"], "--tune 'c9'", "allowed for case 4"),
    (["--tune", "alpha1"], "--tune alpha1", "derived"),
    (["--steps", "-1"], "--steps -1", "allowed range is integers 0..inf"),
    (["--batch", "0"], "--batch 0", "allowed range is integers 1..inf"),
    (["--seed", "99999999999"], "--seed 99999999999", "0..4294967295"),
    (["--lr", "0"], "--lr 0.0", "allowed range is (0, 1]"),
    (["--train-dt", "0.03"], "--train-dt 0.03", "must divide"),
    (["--train-window-start", "20"], "--train-window-start 20.0", "allowed range is [0, train_duration = 6.0)"),
    (["--eval-dt", "-0.005"], "--eval-dt -0.005", "allowed range is (0, inf)"),
    (["--steps", "x"], "argument --steps", "invalid int value"),
    (["--train-mode", "rough"], "argument --train-mode", "invalid choice"),
    (["--preset", "bluerov3"], "--preset 'bluerov3'", "allowed values are bluerov2-alpha5"),
    (["--allocation", "clip"], "--allocation 'clip'", "only with a vehicle preset; give --preset too"),
    (["--preset", "bluerov2-alpha5", "--allocation", "pinv"], "--allocation 'pinv'", "allowed values are clip, redistributed, box_lsq"),
]


@pytest.mark.parametrize("argv, flag, allowed", BAD, ids=[" ".join(b[0]) for b in BAD])
def test_bad_option_is_refused_before_compiling(argv, flag, allowed, earlier, capsys):
    _refused(argv + ["--out", str(earlier)], capsys, earlier, flag, allowed)


OWN = ROOT / "tests" / "data" / "own_law.py"
#: A controller of one's own given wrongly: the message names --controller and what is wrong.
BAD_CONTROLLER = [
    ("own_law", "expected MODULE:FACTORY"),
    ("no_such_module_xyz:pd", "cannot import it"),
    (f"{OWN.parent / 'missing.py'}:pd", "no such file"),
    (f"{OWN}:nothing", "has no function 'nothing'"),
    (f"{OWN}:not_a_pair", "must return (Controller, gains)"),
    (f"{OWN}:raises", "raised RuntimeError: no law today"),
    (f"{OWN}:undeclared", "['zeta'] have no domain"),
    (f"{OWN}:pd_outside", "its initial gains"),
]


@pytest.mark.parametrize("spec, needle", BAD_CONTROLLER, ids=[b[1] for b in BAD_CONTROLLER])
def test_bad_controller_is_refused_before_compiling(spec, needle, earlier, capsys):
    _refused(["--controller", spec, "--out", str(earlier)], capsys, earlier, "--controller", needle)


def test_controller_in_a_config_file_must_be_a_string(tmp_path, earlier, capsys):
    f = tmp_path / "c.toml"
    f.write_text('[tune]\ncontroller = ["own_law.py", "pd"]\n')
    _refused(["--config", str(f), "--out", str(earlier)], capsys, earlier, "controller", "expected MODULE:FACTORY")


def test_controller_takes_one_case_and_its_own_gain_names(earlier, capsys):
    """The law is the user's: one case (its loop settings), and --tune names its declared gains."""
    spec = f"{OWN}:pd"
    _refused(["--controller", spec, "--case", "3", "4", "--out", str(earlier)], capsys, earlier, "--case 3 4", "give one case")
    _refused(["--controller", spec, "--tune", "c1", "--out", str(earlier)], capsys, earlier, "--tune 'c1'", "it declares kp, zeta")


def test_bad_distributions_file(tmp_path, earlier, capsys):
    f = tmp_path / "d.toml"
    f.write_text("[distributions]\ncurrent_speed = [0.5, 0.1]\n")
    _refused(
        ["--distributions", str(f), "--out", str(earlier)], capsys, earlier, f"--distributions {f}", "current_speed", "low must be <= high"
    )
    f.write_text("[distributions]\ncurrent_sped = [0.1, 0.5]\n")
    _refused(["--distributions", str(f), "--out", str(earlier)], capsys, earlier, f"--distributions {f}", "unknown key")


@pytest.mark.parametrize(
    "text, needles",
    [
        ("[tune]\ncase = 7\n", ("[tune] case = 7", "allowed values are 1, 2, 3, 4")),
        ('[tune]\ncase = "x"\n', ("[tune] case = 'x'", "allowed values")),
        ("[tune]\nlr = -1\n", ("[tune] lr = -1", "allowed range is (0, 1]")),
        ("[tune]\nw_effort = -1.0\n", ("[tune] w_effort = -1.0", "allowed range is [0, inf)")),
        ('[tune]\ncase = 1\ntune = ["rho5"]\n', ("[tune] tune = rho5", "not used by case 1")),
        ("[tune]\nstep = 7\n", ("unknown key", "'step'")),
        ('[tune]\npreset = "bluerov3"\n', ("[tune] preset = 'bluerov3'", "allowed values are bluerov2-alpha5")),
        ('[tune]\nallocation = "clip"\n', ("[tune] allocation = 'clip'", "only with a vehicle preset")),
        ('[tune]\npreset = "bluerov2-alpha5"\nallocation = "lsq"\n', ("[tune] allocation = 'lsq'", "clip, redistributed, box_lsq")),
        ("[tunes]\nsteps = 7\n", ("unknown table",)),
        ("[tune\n", ("not valid TOML",)),
    ],
)
def test_bad_config_file(text, needles, tmp_path, earlier, capsys):
    f = tmp_path / "c.toml"
    f.write_text(text)
    _refused(["--config", str(f), "--out", str(earlier)], capsys, earlier, str(f), *needles)


def test_missing_config_file(tmp_path, earlier, capsys):
    _refused(["--config", str(tmp_path / "none.toml"), "--out", str(earlier)], capsys, earlier, "--config", "no such file")
    _refused(["--config", str(tmp_path), "--out", str(earlier)], capsys, earlier, "--config", "is a folder")


def test_out_is_a_file_or_cannot_be_created(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("keep")
    _refused(["--out", str(f)], capsys, tmp_path, f"--out {f}", "is a file")
    _refused(["--out", str(f / "sub")], capsys, tmp_path, f"--out {f / 'sub'}", "cannot be created")
    assert f.read_text() == "keep"


def test_out_read_only(tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "tuned_gains.toml").write_text("[gains_case2]\nk1 = 3.0\n")
    if os.geteuid() == 0:  # root writes anywhere: make the folder's write check fail as a read-only one does
        real = Path.write_bytes

        def write_bytes(self, data):
            if self.parent == ro:
                raise PermissionError(13, "Permission denied")
            return real(self, data)

        monkeypatch.setattr(Path, "write_bytes", write_bytes)
    ro.chmod(0o555)
    try:
        _refused(["--out", str(ro)], capsys, ro, f"--out {ro}", "cannot be written", "Permission denied")
    finally:
        ro.chmod(0o755)


def test_checkpoint_of_other_options_is_refused(earlier, capsys):
    line = _refused(
        SHORT + ["--lr", "0.1", "--out", str(earlier)],
        capsys,
        earlier,
        "checkpoint.npz",
        "made with other options",
        "--lr 0.05 there, 0.1 now",
        "--fresh",
    )
    assert "--seed" not in line  # only what differs is named
    _refused(
        SHORT + ["--seed", "4", "--w-effort", "0.2", "--out", str(earlier)],
        capsys,
        earlier,
        "--seed 0 there, 4 now",
        "--w-effort 0.1 there, 0.2 now",
    )


def test_checkpoint_of_the_same_options_is_resumed(earlier, capsys):
    """The positive control of the test above: the same options get past every check (to
    `tune_case`, replaced here)."""
    with pytest.raises(AssertionError, match="tune_case was reached"):
        main(SHORT + ["--out", str(earlier)])
    # and --steps or the evaluation options may change on a resume
    with pytest.raises(AssertionError, match="tune_case was reached"):
        main(SHORT + ["--steps", "9", "--eval-batch", "3", "--out", str(earlier)])


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_damaged_checkpoint_is_named(damage, earlier, capsys):
    ck = earlier / "case4" / "checkpoint.npz"
    data = ck.read_bytes()
    ck.write_bytes({"truncate": data[: len(data) // 2], "garbage": b"not a zip file" * 10, "empty": b""}[damage])
    line = _refused(SHORT + ["--out", str(earlier)], capsys, earlier, str(ck), "damaged checkpoint", "delete it or rerun with --fresh")
    assert "Traceback" not in line


def test_unreadable_earlier_result_is_not_replaced(earlier, capsys):
    (earlier / "tuned_gains.toml").write_text("[gains_case2\n")
    _refused(SHORT + ["--out", str(earlier)], capsys, earlier, "tuned_gains.toml", "cannot be read", "--force")
    (earlier / "tuned_gains.toml").write_text("[gains_case2]\nk1 = 3.0\n")
    (earlier / "before_after.json").write_text("{not json")
    _refused(SHORT + ["--out", str(earlier)], capsys, earlier, "before_after.json", "cannot be read", "--force")


@pytest.mark.parametrize("flag", ["--fresh", "--force"])
def test_fresh_and_force_pass_a_mismatched_checkpoint(flag, earlier, capsys):
    with pytest.raises(AssertionError, match="tune_case was reached"):
        main(SHORT + ["--lr", "0.1", flag, "--out", str(earlier)])
    assert not (earlier / "case4" / "checkpoint.npz").exists()  # discarded as the case started
    assert (earlier / "tuned_gains.toml").read_text() == "[gains_case2]\nk1 = 3.0\n"  # other cases' results stay


@pytest.mark.parametrize(
    "argv, needle", [(["--case", "5"], "--case '5'"), (["--w-effort", "-1"], "--w-effort -1.0"), (["--preset", "nope"], "--preset 'nope'")]
)
def test_the_command_exits_2(argv, needle, tmp_path):
    """The process itself (``python -m tuning.cli``), not only `main`'s return value."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run(
        [sys.executable, "-m", "tuning.cli", *argv, "--out", str(tmp_path / "o")],
        check=False,
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert p.returncode == 2
    assert p.stdout == ""
    assert p.stderr.strip().splitlines() == [p.stderr.strip()] and p.stderr.startswith("uvms-tune: error: ") and needle in p.stderr
    assert not (tmp_path / "o").exists()  # refused before the output folder was made


def test_non_smooth_training_warns_once(monkeypatch, tmp_path, capsys):
    """--train-mode paper: one warning that the gradients are not those of the smoothed
    loss, however many cases run (the training itself is stopped before compiling)."""

    class Stop(Exception):
        pass

    def stop(*a, **k):
        raise Stop

    monkeypatch.setattr(tuning.train, "make_value_and_grad", stop)
    monkeypatch.setattr(tuning.train, "_WARNED", set())
    for case in (4, 2, 4):
        with pytest.raises(Stop):
            TUNE_CASE(TuneConfig(case=case, train_mode="paper"), tmp_path / f"c{case}", quiet=True)
    err = capsys.readouterr().err
    assert err.count("not those of the smoothed loss") == 1
    with pytest.raises(Stop):
        TUNE_CASE(TuneConfig(case=4), tmp_path / "smooth", quiet=True)
    assert "smoothed" not in capsys.readouterr().err


PRESET = ["--preset", "bluerov2-alpha5"]


def test_preset_options_reach_tuning(tmp_path):
    """The positive control of the preset's bad inputs: --preset alone (box_lsq, as
    uvms-sim) and with each allocation, on the command line or in the [tune] table, gets
    past every check, and the options name the model (the paper's runs keep their options,
    so their checkpoints resume)."""
    from tuning.cli import parse_args, prepare

    for extra in ([], ["--allocation", "clip"], ["--allocation", "redistributed"], ["--allocation", "box_lsq"]):
        tc = prepare(parse_args(PRESET + extra + ["--out", str(tmp_path / "o")])).configs[0]
        assert tc.preset == "bluerov2-alpha5" and tc.allocation == (extra[1] if extra else "box_lsq")
        assert {"preset", "allocation"} <= set(tc.training_options())
    assert "preset" not in TuneConfig().training_options() and TuneConfig().allocation is None
    assert TuneConfig(preset="bluerov2-alpha5").training_key() != TuneConfig().training_key()
    assert TuneConfig(preset="bluerov2-alpha5", allocation="clip").training_key() != TuneConfig(preset="bluerov2-alpha5").training_key()
    assert TuneConfig(preset="bluerov2-alpha5").training_key() == TuneConfig(preset="bluerov2-alpha5", allocation="box_lsq").training_key()


def test_preset_in_the_config_file(tmp_path):
    from tuning.cli import parse_args, prepare

    f = tmp_path / "t.toml"
    f.write_text('[tune]\npreset = "bluerov2-alpha5"\nallocation = "clip"\n')
    tc = prepare(parse_args(["--config", str(f), "--out", str(tmp_path / "o")])).configs[0]
    assert (tc.preset, tc.allocation) == ("bluerov2-alpha5", "clip")
    tc = prepare(parse_args(["--config", str(f), "--allocation", "box_lsq", "--out", str(tmp_path / "o")])).configs[0]
    assert tc.allocation == "box_lsq"  # a flag overrides the file


def test_checkpoint_without_the_preset_is_refused(earlier, capsys):
    """The case-4 checkpoint of `earlier` was made on the paper's model: --preset names
    what differs; --fresh (or --force) passes it."""
    _refused(
        SHORT + PRESET + ["--out", str(earlier)],
        capsys,
        earlier,
        "checkpoint.npz",
        "made with other options",
        "--preset None there, 'bluerov2-alpha5' now",
        "--allocation None there, 'box_lsq' now",
        "--fresh",
    )
    with pytest.raises(AssertionError, match="tune_case was reached"):
        main(SHORT + PRESET + ["--fresh", "--out", str(earlier)])


@pytest.mark.parametrize(
    "held, run, needles",
    [
        (
            '[model]\npreset = "bluerov2-alpha5"\n\n[actuators]\nallocation = "box_lsq"\n\n[gains_case4]\nk1 = 3.0\n',
            [],
            ("tuned on preset 'bluerov2-alpha5' with 'box_lsq' allocation", "this run tunes on the paper's model"),
        ),
        ("[gains_case2]\nk1 = 3.0\n", PRESET, ("tuned on the paper's model", "this run tunes on preset 'bluerov2-alpha5'")),
        (
            '[model]\npreset = "bluerov2-alpha5"\n\n[actuators]\nallocation = "clip"\n',
            PRESET,
            ("with 'clip' allocation", "with 'box_lsq' allocation"),
        ),
    ],
)
def test_results_of_another_model_are_not_merged(held, run, needles, tmp_path, capsys):
    """tuned_gains.toml holds gains of one model (the preset, its allocation, or the
    paper's): a run on another is refused, naming both, unless --force replaces them."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "tuned_gains.toml").write_text(held)
    _refused(run + ["--out", str(out)], capsys, out, f"--out {out} holds results", *needles, "--force")
    from tuning.cli import parse_args, prepare

    assert prepare(parse_args(run + ["--force", "--out", str(out)])).toml == {}  # replaced, not merged


def test_before_after_of_another_model_is_not_merged(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "before_after.json").write_text(json.dumps({"preset": "bluerov2-alpha5", "allocation": "box_lsq", "cases": {"case4": {}}}))
    _refused(["--out", str(out)], capsys, out, "tuned on preset 'bluerov2-alpha5'", "the paper's model")
    from tuning.cli import parse_args, prepare

    assert prepare(parse_args(PRESET + ["--out", str(out)])).table == {"case4": {}}  # the same model: merged


def test_loss_curve_draws_the_history(tmp_path, monkeypatch):
    """``loss_curve_caseK.png``: the loss and its normalised parts against the optimiser step
    (left), the gradient norm on a log axis (right, a zero norm drawn at the 1e-300 floor);
    the labels name them; no pyplot figure is left open."""
    import matplotlib.pyplot as plt

    import uvms_jax.plotting
    from tuning.plots import plot_loss_curve

    rng = np.random.default_rng(2)
    keys = ("loss", "pos", "ori", "effort", "chatter")
    history = [
        {"step": s, **{k: float(v) for k, v in zip(keys, rng.uniform(0.2, 1.5, 5))}, "grad_norm": float(g)}
        for s, g in enumerate([3.0, 0.5, 0.0, 2e-3])
    ]
    drawn = []
    real = uvms_jax.plotting.save_figure

    def keep(fig, path, **kw):  # the figure as drawn, before save_figure clears it
        drawn.append(
            [
                (
                    ax.get_xlabel(),
                    ax.get_ylabel(),
                    ax.get_yscale(),
                    [(line.get_xdata(), line.get_ydata(), line.get_label()) for line in ax.get_lines()],
                )
                for ax in fig.axes
            ]
        )
        return real(fig, path, **kw)

    monkeypatch.setattr(uvms_jax.plotting, "save_figure", keep)
    out = plot_loss_curve(history, tmp_path / "loss_curve_case4.png", title="case 4")
    assert out.is_file() and plt.get_fignums() == []
    ((x1, y1, s1, left), (x2, y2, s2, right)) = drawn[0]
    assert (x1, y1, s1) == ("optimiser step", "training loss and normalised parts", "linear")
    assert (x2, y2, s2) == ("optimiser step", "gradient norm (before clipping)", "log")
    steps = [h["step"] for h in history]
    assert [lab for _, _, lab in left] == ["loss", "pos / initial", "ori / initial", "effort / initial", "chatter / initial"]
    for (x, y, _), k in zip(left, keys):
        np.testing.assert_array_equal(x, steps)
        np.testing.assert_array_equal(y, [h[k] for h in history])
    ((x, y, _),) = right
    np.testing.assert_array_equal(x, steps)
    np.testing.assert_array_equal(y, [3.0, 0.5, 1e-300, 2e-3])
