"""A sweep split over two processes (``--shard 0/2`` and ``1/2``, run side by side as
subprocesses, each into its own folder) merges (``--merge``) into exactly the one-process
sweep: every array bitwise; and both parts into one folder complete it without a merge."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sweeps import load_sweep, run_sweep
from sweeps.cli import main as sweep_main

ROOT = Path(__file__).resolve().parents[1]
ARGS = [
    "--n",
    "24",
    "--chunk",
    "8",
    "--cases",
    "4",
    "--duration",
    "1",
    "--dt",
    "0.01",
    "--seed",
    "3",
    "--fast-compile",
    "--no-figures",
    "--quiet",
]

pytestmark = pytest.mark.usefixtures("cpu_devices")


def _spawn(*extra, quiet: bool = True):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    # XLA_FLAGS (4 host devices, set by conftest.py) is inherited: the parts shard as this process does
    args = ARGS if quiet else [a for a in ARGS if a != "--quiet"]
    return subprocess.Popen(
        [sys.executable, "-m", "sweeps.cli", *args, *extra], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].units == b[k].units, k
        np.testing.assert_array_equal(a[k].data, b[k].data, err_msg=k)  # NaN == NaN here; bitwise otherwise


@pytest.fixture(scope="module")
def one(tmp_path_factory):
    """The one-process sweep that the parts below must reproduce."""
    out = tmp_path_factory.mktemp("one")
    res = run_sweep(out=out, n=24, chunk=8, seed=3, cases=(4,), duration=1.0, dt=0.01, fast_compile=True, figures=False, progress=False)
    assert res["complete"] and len(res["computed"]) == 3
    return out


def test_two_processes_equal_one(one, tmp_path, capsys):
    procs = [_spawn("--shard", f"{i}/2", "--out", str(tmp_path / f"part{i}")) for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
        assert "of other parts are not in" in err
    chunks = [sorted(q.name for q in (tmp_path / f"part{i}" / "chunks").iterdir()) for i in range(2)]
    assert chunks == [["case4_chunk0000.npz"], ["case4_chunk0001.npz", "case4_chunk0002.npz"]]
    assert not (tmp_path / "part0" / "per_scenario.npz").exists()
    assert (
        sweep_main(
            ["--merge", str(tmp_path / "part0"), str(tmp_path / "part1"), "--out", str(tmp_path / "merged"), "--quiet", "--no-figures"]
        )
        == 0
    )
    # the merge follows the parts' --no-figures; --figures draws them anyway
    assert sweep_main(["--merge", str(tmp_path / "part0"), str(tmp_path / "part1"), "--out", str(tmp_path / "follow"), "--quiet"]) == 0
    assert not list((tmp_path / "follow").rglob("*.png"))
    assert (
        sweep_main(["--merge", str(tmp_path / "part0"), str(tmp_path / "part1"), "--out", str(tmp_path / "drawn"), "--quiet", "--figures"])
        == 0
    )
    assert list((tmp_path / "drawn").rglob("*.png"))
    a, b = load_sweep(one), load_sweep(tmp_path / "merged")
    _same(a.per_scenario[4], b.per_scenario[4])
    assert a.summary["cases"] == b.summary["cases"]
    assert (one / "per_scenario.csv").read_text() == (tmp_path / "merged" / "per_scenario.csv").read_text()
    # a merge with a part missing names the missing chunks; a part of another sweep is refused
    assert sweep_main(["--merge", str(tmp_path / "part1"), "--out", str(tmp_path / "m2"), "--quiet"]) == 2
    assert "case 4 chunk 0 (of 3 chunks per case) in none of the folders" in capsys.readouterr().err
    cfg = tmp_path / "part1" / "sweep_config.json"
    doc = json.loads(cfg.read_text())
    cfg.write_text(json.dumps({**doc, "seed": 4, "fingerprint": "0" * 16}))
    assert sweep_main(["--merge", str(tmp_path / "part0"), str(tmp_path / "part1"), "--out", str(tmp_path / "m3"), "--quiet"]) == 2
    assert "made with other options" in capsys.readouterr().err and not (tmp_path / "m3").exists()
    # the parts into one folder (here in this process, one after the other): the last completes it
    common = {
        "n": 24,
        "chunk": 8,
        "seed": 3,
        "cases": (4,),
        "duration": 1.0,
        "dt": 0.01,
        "fast_compile": True,
        "figures": False,
        "progress": False,
    }
    first = run_sweep(out=tmp_path / "shared", shard=(1, 2), **common)
    assert not first["complete"] and first["missing"] == [(4, 0)] and first["computed"] == [(4, 1), (4, 2)]
    last = run_sweep(out=tmp_path / "shared", shard=(0, 2), **common)
    assert last["complete"] and last["computed"] == [(4, 0)]
    _same(a.per_scenario[4], load_sweep(tmp_path / "shared").per_scenario[4])
    # member ranges (--range START:STOP) are the same chunks
    assert sweep_main([*ARGS, "--range", "0:16", "--out", str(tmp_path / "ranged")]) == 0
    assert sorted(q.name for q in (tmp_path / "ranged" / "chunks").iterdir()) == ["case4_chunk0000.npz", "case4_chunk0001.npz"]
    assert sweep_main([*ARGS, "--range", "16:24", "--out", str(tmp_path / "ranged")]) == 0
    _same(a.per_scenario[4], load_sweep(tmp_path / "ranged").per_scenario[4])


def test_a_part_defaults_to_one_cpu_device(tmp_path):
    """Without ``--cpu-devices`` a part of a sweep (``--shard``, ``--range``) runs on one CPU
    device, so that parts started on one host do not oversubscribe it and all parts agree;
    an unsplit sweep takes the usable cores; ``--cpu-devices`` wins. The rule for every kind
    of run, then one part run as a command (no device count in XLA_FLAGS) to show the rule
    reaches JAX."""
    from sweeps.cli import build_parser, default_cpu_devices
    from uvms_jax.runtime import usable_cores

    c = usable_cores()
    for extra, want in (
        (["--shard", "0/2"], 1),
        (["--range", "0:16"], 1),
        ([], c),
        (["--shard", "1/2", "--cpu-devices", str(c)], c),
        (["--cpu-devices", "1"], 1),
    ):
        assert default_cpu_devices(build_parser().parse_args(extra)) == want, extra
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f)
    env = dict(os.environ, XLA_FLAGS=flags, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    chunk = 2 * c  # a multiple of every device count
    cmd = [sys.executable, "-m", "sweeps.cli", "--n", str(4 * chunk), "--chunk", str(chunk), "--cases", "4", "--duration", "0.1"]
    r = subprocess.run(
        [*cmd, "--shard", "0/2", "--max-chunks", "0", "--out", str(tmp_path / "part")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 3, r.stderr  # stopped before the first chunk
    assert f"chunks of {chunk} on 1 device(s)" in r.stderr, r.stderr


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_jax_distributed_processes_equal_one(one, tmp_path):
    """Two processes of one ``jax.distributed`` job (``--distributed HOST:PORT --shard I/2``,
    started together, one coordinator) compute their parts into one folder, each on its own
    devices; the folder then holds exactly the one-process sweep: every array bitwise."""
    where = f"localhost:{_free_port()}"
    procs = [_spawn("--distributed", where, "--shard", f"{i}/2", "--out", str(tmp_path / "job"), quiet=False) for i in range(2)]
    for i, p in enumerate(procs):
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
        assert f"jax.distributed process {i} of 2, 4 local device(s)" in err, err
    _same(load_sweep(one).per_scenario[4], load_sweep(tmp_path / "job").per_scenario[4])
    assert (one / "per_scenario.csv").read_text() == (tmp_path / "job" / "per_scenario.csv").read_text()


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--distributed", "auto", "--shard", "0/2"], "give no --shard"),
        (["--distributed", "localhost"], "expected 'auto' or HOST:PORT"),
        (["--distributed", "localhost:1234"], "give --shard I/K"),
        (["--distributed", "auto", "--range", "0:8"], "not with --merge or --range"),
    ],
)
def test_bad_distributed_options(extra, needle, tmp_path, capsys):
    assert sweep_main([*ARGS, *extra, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "x").exists()
