"""uvms-sweep's refusals: each bad input a one-line error naming the option, exit status 2,
before the rollout is compiled, with no earlier result or temporary file changed."""

from pathlib import Path

import pytest

import sweeps
from sweeps import Sweep, run_sweep
from sweeps.cli import main as sweep_main
from uvms_jax.runtime import usable_cores

COMMON = {"cases": (4,), "duration": 1.0, "dt": 0.01, "fast_compile": True}
ARGV = ["--n", "8", "--chunk", "8", "--cases", "4", "--duration", "1", "--dt", "0.01", "--fast-compile", "--quiet", "--no-figures"]

pytestmark = pytest.mark.usefixtures("cpu_devices")


@pytest.fixture
def no_compile(monkeypatch):
    """Make any compile of the batched rollout fail the test."""

    def fail(*a, **k):
        raise AssertionError("the rollout was compiled before the input was checked")

    monkeypatch.setattr(sweeps.run, "compile_batched_rollout", fail)


@pytest.fixture(scope="module")
def earlier(tmp_path_factory):
    """A finished sweep (seed 0) whose files must survive every refused command."""
    out = tmp_path_factory.mktemp("earlier")
    assert sweep_main([*ARGV, "--out", str(out)]) == 0
    return out


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder): (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(folder.rglob("*")) if p.is_file()}


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("uvms-sweep: error:"), err
    for n in needles:
        assert n in err, (n, err)
    return err


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


BAD = [
    (["--n", "0"], ["--n = 0", "[1, inf)"]),
    (["--chunk", "0"], ["--chunk = 0", "[1, inf)"]),
    (["--chunk", "6"], ["chunk = 6", "multiple of the 4 devices"]),
    (["--seed", str(2**32)], ["--seed = 4294967296", "[0, 4294967295]"]),
    (["--seed", "-1"], ["--seed = -1"]),
    (
        ["--cpu-devices", str(usable_cores() + 1)],
        [f"--cpu-devices = {usable_cores() + 1}", f"this machine has {usable_cores()} usable cores"],
    ),
    (["--cases", "7"], ["7 is not a case"]),
    (["--range", "4:8"], ["--range 4:8", "multiples of the chunk size 8"]),
    (["--range", "0:16"], ["--range 0:16", "STOP <= 8"]),
    (["--range", "8:0"], ["--range 8:0", "0 <= START < STOP"]),
    (["--duration", "-1"], ["duration = -1.0"]),
    (["--max-chunks", "-1"], ["--max-chunks = -1"]),
    (["--shard", "2/2"], ["--shard 2/2", "0 <= I < K"]),
    (["--shard", "x"], ["--shard 'x'"]),
    (["--figures"], ["--figures: only with --merge"]),
    (["--config", "{tmp}/missing.toml"], ["--config", "missing.toml", "no such file"]),
    (["--config", "{tmp}"], ["--config", "is a folder"]),
    (["--gains", "{tmp}/missing.toml"], ["--gains", "missing.toml", "no such file"]),
    (["--config", "{lowhigh}"], ["distributions.current_speed", "low must be <= high"]),
    (["--config", "{nan}"], ["distributions.drag_scale", "finite"]),
    (["--config", "{unknown}"], ["current_sped"]),
    (["--config", "{badgrid}"], ["[grid] 'rho9'", "not a gain"]),
    (["--grid", "rho9=1:2:3"], ["--grid 'rho9'", "not a gain", "rho1"]),
    (["--grid", "rho1=2:2:3"], ["--grid rho1=2:2:3", "empty range"]),
    (["--grid", "rho1=2:10:0"], ["--grid rho1=2:10:0", "count = 0", "[1, inf)"]),
    (["--grid", "eps1=log:0:0.02:3"], ["--grid eps1=log:0:0.02:3", "(0, inf)"]),
    (["--grid", "rho1"], ["--grid 'rho1'", "NAME=start:stop:count"]),
    (["--grid", "alpha2=0.5:1.2:2"], ["grid alpha2 = 1.2", "(0, 1)"]),
    (["--out", "{file}"], ["--out", "is a file"]),
    (["--seed", "1"], ["holds a sweep made with other options", "seed: 0 there, 1 now", "--force"]),
    (["--duration", "0.8"], ["holds a sweep made with other options", "duration", "--force"]),
]


@pytest.mark.parametrize(("extra", "needles"), BAD, ids=[" ".join(b[0]) for b in BAD])
def test_bad_input(extra, needles, earlier, tmp_path, capsys, no_compile):
    files = {
        "tmp": tmp_path,
        "lowhigh": _write(tmp_path, "lowhigh.toml", "[distributions]\ncurrent_speed = [0.3, 0.1]\n"),
        "nan": _write(tmp_path, "nan.toml", "[distributions]\ndrag_scale = [nan, 1.0]\n"),
        "unknown": _write(tmp_path, "unknown.toml", "[distributions]\ncurrent_sped = [0.0, 0.2]\n"),
        "badgrid": _write(tmp_path, "badgrid.toml", '[grid]\nrho9 = "1:2:3"\n'),
        "file": _write(tmp_path, "a_file", "x"),
    }
    extra = [e.format(**files) for e in extra]
    before = _snapshot(earlier)
    assert sweep_main([*ARGV, "--out", str(earlier), *extra]) == 2
    _one_line_error(capsys, *needles)
    assert _snapshot(earlier) == before  # nothing replaced, no temporary file left


def test_damaged_chunk_is_named(earlier, tmp_path, capsys, no_compile):
    """A truncated chunk file is reported as damaged, with what to do; with --force the
    sweep recomputes (here: the refusal only, the compile is blocked)."""
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(earlier, copy)
    chunk = copy / "chunks" / "case4_chunk0000.npz"
    chunk.write_bytes(chunk.read_bytes()[: chunk.stat().st_size // 2])
    before = _snapshot(copy)
    assert sweep_main([*ARGV, "--out", str(copy)]) == 2
    _one_line_error(capsys, str(chunk), "damaged", "delete it", "--force")
    assert _snapshot(copy) == before


def test_uncreatable_folder(tmp_path, capsys, no_compile):
    parent = tmp_path / "a_file"
    parent.write_text("x")
    assert sweep_main([*ARGV, "--out", str(parent / "sub")]) == 2
    _one_line_error(capsys, "--out", "cannot be created")


def test_failed_write_names_the_result(tmp_path):
    """A result that cannot be written (here ``summary.json`` is a folder) is named, its
    temporary file removed; the chunks already written stay, so a later run resumes."""
    from uvms_jax.files import ResultWriteError

    (tmp_path / "summary.json").mkdir()
    with pytest.raises(ResultWriteError, match=r"summary\.json: not written"):
        run_sweep(out=tmp_path, n=8, chunk=8, figures=False, progress=False, **COMMON)
    assert (tmp_path / "chunks" / "case4_chunk0000.npz").exists()
    assert not [p for p in tmp_path.rglob("*") if ".tmp" in p.name]
    # the API refuses the same inputs as the command, with the same names
    with pytest.raises(ValueError, match=r"seed = 4294967296"):
        Sweep.from_args(8, seed=2**32, **COMMON)
    with pytest.raises(ValueError, match=r"n = 0"):
        Sweep.from_args(0, **COMMON)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"n": 0}, r"n = 0.*\[1, inf\)"),
        ({"n": -3}, r"n = -3"),
        ({"n": 2.5}, r"n = 2\.5"),
        ({"n": 4, "cases": (4, 5)}, r"cases: 5 is not a case"),
        ({"n": 4, "chunk": 6}, r"chunk = 6: must be a multiple of the 4 devices"),
        ({"n": 4, "duration": -1.0}, r"duration = -1\.0"),
        ({"n": 4, "seed": True}, r"seed = True"),
        ({"n": 4, "grid": {"rho1": [1.0, -1.0]}}, r"grid rho1 = -1: allowed range is \(0, inf\)"),
    ],
)
def test_api_bad_input(kw, match, tmp_path, no_compile):
    with pytest.raises(ValueError, match=match):
        run_sweep(out=tmp_path / "x", **{**COMMON, **kw})
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(("method", "batching"), [("jacobian", "map"), ("recursive", "vmap"), ("auto", "vmap")])
def test_any_form_any_chunk(method, batching, tmp_path, monkeypatch, no_compile):
    """A chunk of 68 members (a multiple of the 4 devices, not a power of two, above the 64 at
    which "auto" takes the recursive form) is accepted for either form and sharded over the 4
    devices, and the form decides how it runs: the Jacobian form member by member ("map": on
    a CPU only unbatched LAPACK calls), the recursive form, and "auto" at 68 members,
    vectorised ("vmap": it calls no LAPACK routine). The batching is part of the
    configuration: another batching gives another chunk key. Nothing is compiled here (the
    sharded sweeps that run are in test_sweeps.py)."""
    from uvms_jax.dynamics import calls_lapack, resolve_method

    f = tmp_path / "method.toml"
    f.write_text(f'[simulation]\ndynamics_method = "{method}"\n')
    sw = Sweep.from_args(4, chunk=68, gains=f, **COMMON)
    form = resolve_method(sw.job.configs[4].dynamics_method, sw.chunk)
    assert sw.chunk == 68 and sw.mesh is not None and sw.mesh.size == 4
    assert form == ("jacobian" if method == "jacobian" else "recursive") and calls_lapack(form) == (form == "jacobian")
    assert sw.batching == batching and sw.describe()["batching"] == batching
    key = sw.chunk_key(4)
    monkeypatch.setattr(Sweep, "batching", property(lambda self: {"map": "vmap", "vmap": "map"}[batching]))
    assert sw.chunk_key(4) != key
