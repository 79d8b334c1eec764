"""Reliability of the commands under concurrency, interrupts, hostile sizes and damaged files
(`uvms_jax.reliability` and its use by ``uvms-sim``, ``uvms-sweep``, ``uvms-tune`` and the studies).

- One writer per output folder: two processes started together, the second refused (status
  2, the holder named); a lock of a killed holder is taken over; parts of a sweep share.
- Temporaries of another host are never removed; this host's of dead processes are.
- Ctrl-C at 0.5 s, 2 s and mid-run: one line, status 130, no half-written file, and the
  resumed run equals an uninterrupted one array for array.
- Every size bomb is refused within 5 s under a memory cap, naming the option.
- Damaged files are named with the file and the remedy; resume keys are canonical decimals
  with the package version; ``--force`` leaves one job's files; damaged JAX cache entries are
  dropped.
"""

import contextlib
import io
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

import uvms_jax
from uvms_jax import reliability as _io
from uvms_jax.reliability import DamagedFile, FolderBusy, FolderLock, canonical, read_npz, remove_stale_temporaries, stable_key

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
#: A small uvms-sim job (two cases of 0.5 s at 10 ms: about 10 s per process here, most of it
#: importing JAX and reading the compiled programs from the cache).
SIM = ["--cases", "1", "4", "--duration", "0.5", "--dt", "0.01", "--no-figures"]
#: A line of the interrupt message: one of the two forms, nothing else.
INTERRUPTED = re.compile(r"^uvms-sim: interrupted(?:; (\d+) of 2 cases done, rerun to resume| before anything was done; rerun to start)$")


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _main(main, argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _sim(argv):
    from uvms_jax.cli.sim import main

    return _main(main, argv)


# A lock holder without importing the package (its module alone: NumPy only), so it starts
# in a fraction of a second: acquire, say so, hold for HOLD_S seconds.
_HOLDER = f"""
import importlib.util, sys, time
spec = importlib.util.spec_from_file_location("uio", {str(REPO / "uvms_jax" / "reliability.py")!r})
m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)
folder, command, part, hold = sys.argv[1], sys.argv[2], sys.argv[3] or None, float(sys.argv[4])
try:
    lock = m.FolderLock(folder, command, part=part).acquire()
except m.FolderBusy as e:
    print("busy:", e, flush=True); sys.exit(2)
print("held", flush=True)
time.sleep(hold)
"""


def _holder(folder, command="holder-test", part="", hold=30.0, wait=True):
    p = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(folder), command, part, str(hold)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    if wait:
        line = p.stdout.readline().strip()
        assert line == "held", (line, p.stderr.read() if p.poll() is not None else "")
    return p


def _stop(p):
    if p.poll() is None:
        p.kill()
    p.wait()


# ------------------------------------------------------------------------------ 1. locks
def test_two_writers_started_together_second_refused(tmp_path):
    """Two processes started at the same moment on one folder: exactly one holds it, the
    other is refused with status 2 and a message naming the holder (command, PID, host)."""
    ps = [_holder(tmp_path, command=f"writer-{i}", hold=3.0, wait=False) for i in range(2)]
    outs = [p.communicate(timeout=30) for p in ps]
    rcs = sorted(p.returncode for p in ps)
    assert rcs == [0, 2], outs
    busy = next(o for o, _ in outs if o.startswith("busy:"))
    winner = next(p for p in ps if p.returncode == 0)
    assert f"in use by writer-{ps.index(winner)} (PID {winner.pid} on host {_io.host_name()}" in busy
    assert "--out" in busy and str(tmp_path) in busy


def test_every_command_refuses_a_busy_folder(tmp_path):
    """uvms-sim, uvms-sweep, uvms-tune and uvms-identify refuse a folder another live process
    holds: status 2, one line naming the holder (command, PID), before anything is compiled."""
    from sweeps.cli import main as sweep_main
    from tuning.cli import main as tune_main
    from uvms_jax.cli.sim import main as sim_main
    from uvms_jax.identify.cli import main as identify_main

    holder = _holder(tmp_path, command="uvms-sweep")
    try:
        for main, argv in (
            (sim_main, [*SIM, "--quiet", "--out", str(tmp_path)]),
            (sweep_main, ["--n", "2", "--cases", "4", "--duration", "1", "--dt", "0.01", "--quiet", "--out", str(tmp_path)]),
            (tune_main, ["--steps", "1", "--quiet", "--out", str(tmp_path)]),
            (identify_main, ["--iterations", "1", "--quiet", "--out", str(tmp_path)]),
        ):
            rc, out, err = _main(main, argv)
            assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1, err
            assert f"in use by uvms-sweep (PID {holder.pid} on host {_io.host_name()}" in err and "compiling" not in err, err
    finally:
        _stop(holder)


def test_stale_lock_is_taken_over(tmp_path):
    """A holder killed with SIGKILL leaves its lock file; the next writer takes it over and
    the file names the new holder."""
    p = _holder(tmp_path, command="killed-run")
    assert "killed-run" in (tmp_path / _io.LOCK_NAME).read_text()
    p.send_signal(signal.SIGKILL)
    p.wait()
    with FolderLock(tmp_path, "next-run") as lock:
        assert lock.alone
        who = json.loads((tmp_path / _io.LOCK_NAME).read_text())
        assert who["command"] == "next-run" and who["pid"] == os.getpid() and who["host"] == _io.host_name()
    assert not (tmp_path / _io.LOCK_NAME).exists()  # released: the file goes with its last holder


def test_sweep_parts_share_a_folder(tmp_path):
    """Parts of one sweep (--shard) write one folder side by side; the same part twice, or a
    whole-folder writer beside a part, is refused; a nested lock of this process is a no-op."""
    p = _holder(tmp_path, part="shard-0-of-2")
    try:
        with FolderLock(tmp_path, "uvms-sweep", part="shard-1-of-2") as lock:
            assert not lock.alone  # another process's part is there
            with FolderLock(tmp_path, "uvms-sweep", part="shard-1-of-2"):  # nested: this process holds it
                pass
            assert _io.holder(tmp_path) is lock
        with pytest.raises(FolderBusy, match=r"part shard-0-of-2 is in use by holder-test"):
            FolderLock(tmp_path, "uvms-sweep", part="shard-0-of-2").acquire()
        with pytest.raises(FolderBusy, match="this folder is in use"):
            FolderLock(tmp_path, "uvms-sim").acquire()
    finally:
        _stop(p)


# ------------------------------------------------------------------------------ 2. temporaries
def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid  # reaped: no process has it now (PIDs are not reused this quickly)


def test_only_this_hosts_dead_temporaries_are_removed(tmp_path):
    """``NAME.tmp-HOST-PID``: another host's is kept whatever its PID (a live writer there
    may have it), this host's is removed only when its process is gone; the older
    ``NAME.tmpPID`` only by a writer that holds the folder alone; other files never."""
    me, dead, live = _io.host_name(), _dead_pid(), os.getppid()
    names = {
        "other_host_dead": f"case4_chunk0000.npz.tmp-{me}x-{dead}.npz",
        "other_host_same_pid": f"case4_chunk0001.npz.tmp-otherhost-{os.getpid()}.npz",
        "mine_dead": f"case4_chunk0002.npz.tmp-{me}-{dead}.npz",
        "mine_live": f"summary.json.tmp-{me}-{live}",
        "mine_this_process": f"summary.csv.tmp-{me}-{os.getpid()}",
        "legacy_dead": f"per_scenario.csv.tmp{dead}",
        "user_file": "notes.tmp-1.txt",
    }
    for n in names.values():
        (tmp_path / n).write_text("x")
    removed = {p.name for p in remove_stale_temporaries(tmp_path, alone=False)}
    assert removed == {names["mine_dead"]}
    removed = {p.name for p in remove_stale_temporaries(tmp_path, alone=True)}
    assert removed == {names["legacy_dead"]}
    left = {p.name for p in tmp_path.iterdir()}
    assert left == set(names.values()) - {names["mine_dead"], names["legacy_dead"]}
    assert _io.tmp_path(tmp_path / "a.npz", ".npz").name == f"a.npz.tmp-{me}-{os.getpid()}.npz"
    assert socket.gethostname()  # the name comes from the host


# ------------------------------------------------------------------------------ 3. interrupts
@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The small job run to its end in this process: the reference of the resumed runs."""
    out = tmp_path_factory.mktemp("whole") / "o"
    rc, _, err = _sim([*SIM, "--quiet", "--out", str(out)])
    assert rc == 0, err
    return out


def _interrupt_at(out, when, timeout=120, quiet=True, command=("uvms-sim", *SIM)):
    """Start `command` (uvms-sim by default), send SIGINT as soon as ``when(seconds, stderr
    so far)`` is true; return (status, stderr, seconds from the signal to the exit)."""
    import threading

    argv = [BIN / command[0], *command[1:], "--out", str(out)] + (["--quiet"] if quiet else [])
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=_env())
    err = bytearray()
    reader = threading.Thread(target=lambda: [err.extend(b) for b in iter(lambda: p.stderr.read1(4096), b"")], daemon=True)
    reader.start()
    t0 = time.perf_counter()
    while not when(time.perf_counter() - t0, bytes(err)):
        assert p.poll() is None and time.perf_counter() - t0 < timeout, ("the run ended before the interrupt", bytes(err))
        time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    t1 = time.perf_counter()
    p.wait(timeout=60)
    after = time.perf_counter() - t1
    reader.join(10)
    return p.returncode, err.decode(), after


def _arrays_equal(a: Path, b: Path) -> None:
    with np.load(a) as za, np.load(b) as zb:
        assert set(za.files) == set(zb.files)
        for k in za.files:
            if k != "_labels":
                assert np.array_equal(za[k], zb[k]), (a.name, k)


def _no_half_written(out: Path) -> None:
    for f in out.glob("*.npz"):
        if ".tmp" not in f.name:
            read_npz(f, remedy="-")  # every result there is a whole archive


@pytest.mark.parametrize("at", [0.5, 2.0])
def test_interrupt_early(tmp_path, at):
    """Ctrl-C while the command starts (importing, solving, compiling): one line, status 130,
    no traceback, no "Exception ignored", within 5 s of the signal."""
    rc, err, after = _interrupt_at(tmp_path / "o", lambda t, err: t >= at)
    lines = err.strip().splitlines()
    assert rc == 130 and len(lines) == 1 and INTERRUPTED.match(lines[0]), err
    assert after < 5.0
    if (tmp_path / "o").exists():
        _no_half_written(tmp_path / "o")


@pytest.mark.parametrize(
    "command",
    [
        ("uvms-sweep", "--n", "2", "--cases", "4", "--duration", "0.5", "--dt", "0.01", "--no-figures"),
        ("uvms-tune", "--case", "4", "--steps", "1", "--batch", "1", "--train-duration", "0.5", "--eval-batch", "1"),
        ("uvms-identify", "--iterations", "2", "--no-figures"),
    ],
    ids=lambda c: c[0],
)
def test_interrupt_while_the_other_commands_import(tmp_path, command):
    """The other commands while they import JAX (0.5 s in): the same one line, status 130,
    nothing written (their packages import the start-up handler before JAX)."""
    rc, err, after = _interrupt_at(tmp_path / "o", lambda t, err: t >= 0.5, command=command)
    assert rc == 130 and err.strip() == f"{command[0]}: interrupted before anything was done; rerun to start", err
    assert after < 5.0 and not (tmp_path / "o").exists()


def test_interrupt_mid_run_then_resume_equals_uninterrupted(tmp_path, uninterrupted):
    """Ctrl-C between the cases (case 1 done, case 4 being compiled and run): one line
    "interrupted; 1 of 2 cases done, rerun to resume", status 130, every file there whole;
    the rerun reuses the finished case and its results equal the uninterrupted run's, array
    for array. (Case 1's file comes from the uninterrupted run: a case's key does not depend
    on the other cases of the job, so this is the state of a run stopped after case 1.)"""
    out = tmp_path / "o"
    out.mkdir()
    (out / "timeseries_case1.npz").write_bytes((uninterrupted / "timeseries_case1.npz").read_bytes())
    rc, err, after = _interrupt_at(out, lambda t, err: b"reusing" in err, quiet=False)
    assert rc == 130 and "Traceback" not in err and "Exception ignored" not in err, err
    said = [line for line in re.split(r"[\r\n]", err) if "interrupted" in line]
    assert said == ["uvms-sim: interrupted; 1 of 2 cases done, rerun to resume"], err
    assert after < 5.0
    assert not (out / "timeseries_case4.npz").exists()
    _no_half_written(out)
    rc, _, err = _sim([*SIM, "--out", str(out)])
    assert rc == 0 and "reusing" in err, err
    for name in ("timeseries_case1.npz", "timeseries_case4.npz"):
        _arrays_equal(out / name, uninterrupted / name)
    a, b = (json.loads((d / "tables.json").read_text()) for d in (out, uninterrupted))
    assert all(a[t] == b[t] for t in ("table5", "table6", "table7"))


def test_interrupt_in_gc_callback_is_deferred():
    """An interrupt that lands in a garbage-collector callback (where Python prints
    "Exception ignored" and goes on) is held back and raised at the next safe point."""
    intr = _io.Interrupts("t")
    seen = []

    def cb(phase, info):
        if phase == "start" and not seen:
            seen.append(_io._unsafe_frame(sys._getframe()))
            intr._handler(signal.SIGINT, sys._getframe())  # does not raise here
            seen.append("returned")

    import gc

    gc.callbacks.append(cb)
    try:
        gc.collect()
    finally:
        gc.callbacks.remove(cb)
    assert seen == [True, "returned"] and intr.pending and not intr.raised
    with pytest.raises(KeyboardInterrupt):
        intr._handler(signal.SIGINT, sys._getframe())  # at a safe point it is raised
    intr.progress(1, 4, "chunks")
    assert intr.message() == "t: interrupted; 1 of 4 chunks done, rerun to resume"


# ------------------------------------------------------------------------------ 4. budgets
_BOMBS = r"""
import json, os, resource, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import uvms_jax as uv
from uvms_jax.cli.job import SimJob
from sweeps.grid import gain_grid, parse_grid_spec
from sweeps.run import Sweep
from tuning.train import TuneConfig
from uvms_jax.simulation import SimConfig
from uvms_jax._config import load_toml
from sweeps.eps1_study import load_study

folder = sys.argv[1]
def vm():
    for line in open("/proc/self/status"):
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
cap = vm() + 3 * 2**30  # 3 GiB above what is mapped now
resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
sc, g, ck = uv.paper_scenario(uv.paper_params()), uv.paper_gains(), uv.paper_clik_gains()
bombs = {
    "--sensor-delay 1e9": lambda: SimJob.from_args(cases=[1], control_rate=100, sensor_delay=10**9),
    "--dt 1e-9": lambda: SimJob.from_args(cases=[1], dt=1e-9),
    "--dt 5e-324": lambda: SimJob.from_args(cases=[1], dt=5e-324),
    "--dt 1e-300": lambda: SimJob.from_args(cases=[1], dt=1e-300),
    "--duration 1e12": lambda: SimJob.from_args(cases=[1], duration=1e12),
    "simulate(duration=1e9)": lambda: uv.simulate(SimConfig(duration=1e9, dt=0.005), sc, g, ck),
    "uvms-tune --train-duration 1e8": lambda: TuneConfig(train_duration=1e8),
    "uvms-tune --eval-duration 1e8": lambda: TuneConfig(eval_duration=1e8),
    "uvms-tune --batch 1e8": lambda: TuneConfig(batch=10**8),
    "uvms-sweep --chunk 1e8": lambda: Sweep.from_args(4, chunk=10**8, cases=(4,), duration=1.0, dt=0.01, mesh=None),
    "--grid rho1=1:2:1000000000": lambda: parse_grid_spec("rho1", "1:2:1000000000"),
    "grid of 1e10 points": lambda: gain_grid(uv.paper_gains(), {"rho1": np.linspace(1, 2, 10**5), "c1": np.linspace(1, 2, 10**5)}),
    "--config /dev/zero": lambda: load_toml("/dev/zero", "--config"),
    "--config FIFO": lambda: load_toml(os.path.join(folder, "fifo.toml"), "--config"),
    "eps1 record_dt 1e-5": lambda: load_study(os.path.join(folder, "eps1.toml")),
    "NPZ of 8 GB": lambda: uv.load_results(os.path.join(folder, "bomb")),
}
out = {}
for name, f in bombs.items():
    t0 = time.perf_counter()
    try:
        f()
        out[name] = ["accepted", time.perf_counter() - t0, ""]
    except ValueError as e:
        out[name] = ["refused", time.perf_counter() - t0, str(e)]
    except BaseException as e:
        out[name] = [type(e).__name__, time.perf_counter() - t0, str(e)[:200]]
print(json.dumps(out))
"""

#: What each refusal must name (the option or the file, and the size rule).
_NAMES = {
    "--sensor-delay 1e9": ["config.sensor_delay = 1000000000", "never see a measurement"],
    "--dt 1e-9": ["config.dt = 1e-09", "steps per rollout"],
    "--dt 5e-324": ["config.dt = 4.94066e-324", "inf RK4 steps"],
    "--dt 1e-300": ["config.dt = 1e-300", "steps per rollout"],
    "--duration 1e12": ["config.duration = 1e+12 s", "allowed range is (0,"],
    "simulate(duration=1e9)": ["config.duration = 1e+09 s", "steps per rollout"],
    "uvms-tune --train-duration 1e8": ["train_duration = 100000000.0", "steps per rollout"],
    "uvms-tune --eval-duration 1e8": ["eval_duration = 100000000.0", "steps per rollout"],
    "uvms-tune --batch 1e8": ["batch = 100000000", "memory budget"],
    "uvms-sweep --chunk 1e8": ["chunk", "memory budget"],
    "--grid rho1=1:2:1000000000": ["--grid rho1=1:2:1000000000", "allowed range is [1, 1000000]"],
    "grid of 1e10 points": ["100000 rho1 x 100000 c1", "1e+10 points"],
    "--config /dev/zero": ["--config /dev/zero", "not a regular file"],
    "--config FIFO": ["fifo.toml", "not a regular file"],
    "eps1 record_dt 1e-5": ["[study]", "record_dt = 1e-05", "memory budget"],
    "NPZ of 8 GB": ["big.npz", "damaged", "over the size limit", "--force"],
}


def test_unlabelled_archive_is_not_decompressed(tmp_path, monkeypatch):
    """`load_results` tells an archive without labels (here 64 MiB of zeros deflated to
    about 64 KiB) from its zip directory alone: its data is never decompressed."""
    with zipfile.ZipFile(tmp_path / "zeros.npz", "w", zipfile.ZIP_DEFLATED) as zf, zf.open("zeros.npy", "w") as f:
        np.lib.format.write_array(f, np.zeros(8 * 2**20))
    assert (tmp_path / "zeros.npz").stat().st_size < 2**20

    def no_read(*a, **k):
        raise AssertionError("the archive's data was read")

    monkeypatch.setattr(np, "load", no_read)
    with pytest.raises(ValueError, match="holds no labelled result"):
        uvms_jax.load_results(tmp_path)


def test_size_bombs_refused_fast_under_a_memory_cap(tmp_path):
    """Every size bomb of the commands and the library's entry points is refused before
    anything is allocated or compiled: within 5 s each, in a process whose address space is
    capped 3 GiB above what it has mapped, with a message naming the option and the size."""
    os.mkfifo(tmp_path / "fifo.toml")
    (tmp_path / "eps1.toml").write_text("[study]\nrecord_dt = 1e-5\ndt_max = 1e-5\ndt_choices = [1e-5]\n")
    bomb = tmp_path / "bomb"
    bomb.mkdir()
    with zipfile.ZipFile(bomb / "big.npz", "w") as zf:  # a header of 10^9 float64 (8 GB), 8 bytes of data
        with zf.open("x.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (10**9,)})
            f.write(b"\0" * 8)
    r = subprocess.run([sys.executable, "-c", _BOMBS, str(tmp_path)], capture_output=True, text=True, env=_env(), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    for name, (outcome, seconds, msg) in res.items():
        assert outcome == "refused", (name, outcome, msg)
        assert seconds < 5.0, (name, seconds)
        for needle in _NAMES[name]:
            assert needle in msg, (name, needle, msg)
        assert "\n" not in msg


def test_budget_rule():
    """`check_budget`: the step limit, the memory limit (from ``UVMS_JAX_MAX_BYTES``), the
    batch named when one member fits, and not-a-size values refused."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("UVMS_JAX_MAX_BYTES", str(2**20))
        assert _io.check_budget(100, 10, 100, 10) == 10 * 10 * 100 * 8
        with pytest.raises(_io.BudgetError, match="^--batch: would hold"):
            _io.check_budget(100, 100, 100, 100, option="--duration", batch_option="--batch")
        with pytest.raises(_io.BudgetError, match="^--duration: would hold"):
            _io.check_budget(100, 10**6, 100, 1, option="--duration", batch_option="--batch")
    with pytest.raises(_io.BudgetError, match="at most 1e\\+08 steps"):
        _io.check_budget(float("inf"))
    with pytest.raises(_io.BudgetError, match="is not a size"):
        _io.check_budget(float("nan"))


# ------------------------------------------------------------------------------ 6. damaged files
def _flip_byte(path: Path, at: float = 0.5) -> None:
    b = bytearray(path.read_bytes())
    i = int(len(b) * at)
    b[i] ^= 0xFF
    path.write_bytes(bytes(b))


def _rewrite(path: Path, change) -> None:
    with np.load(path) as z:
        d = {k: z[k] for k in z.files}
    change(d)
    path.unlink()
    np.savez(path, **d)


def _drop_t(d):
    del d["t"]


def _labels_list(d):
    d["_labels"] = np.asarray(json.dumps([1, 2]))


@pytest.mark.parametrize(
    "damage",
    [lambda p: _flip_byte(p), lambda p: _rewrite(p, _drop_t), lambda p: _rewrite(p, _labels_list), lambda p: p.write_bytes(b"PK\x03")],
    ids=["flipped-byte", "missing-array", "labels-a-list", "truncated"],
)
def test_sim_resume_names_a_damaged_case_file(tmp_path, uninterrupted, damage):
    """uvms-sim's resume with a damaged case file: status 2, one line naming the file as
    damaged and the remedy (--force), before anything compiles."""
    import shutil

    out = tmp_path / "o"
    shutil.copytree(uninterrupted, out)
    damage(out / "timeseries_case1.npz")
    rc, stdout, err = _sim([*SIM, "--out", str(out)])
    assert rc == 2 and stdout == "" and len(err.strip().splitlines()) == 1, err
    assert "timeseries_case1.npz (damaged)" in err and "--force" in err and "compiling" not in err


def test_sweep_chunk_checked_by_field_and_rows(tmp_path):
    """A chunk file of the right key missing a field, or holding 1 row of 2 (which would give
    one member's metrics to both), is damaged, named with the remedy; a whole one is read."""
    from sweeps.run import Sweep, SweepConflict, _read_chunk, check_folder, chunk_path

    sw = Sweep.from_args(2, chunk=2, cases=(4,), duration=1.0, dt=0.01, mesh=None)
    key, path = sw.chunk_key(4), chunk_path(tmp_path, 4, 0)
    path.parent.mkdir(parents=True)
    good = {"E_ee": np.ones((2, 6)), "E_tau": np.ones((2, 10)), "E_d": np.ones((2, 10)), "settling": np.ones((2, 6))}
    good |= {"chattering": np.ones((2, 10)), "health_diverged": np.zeros(2, bool), "index": np.arange(2)}
    np.savez(path, _key=np.asarray(key), **good)
    assert _read_chunk(path, key, 2)[0] == "ok"
    np.savez(path, _key=np.asarray(key), **(good | {"E_ee": np.ones((1, 6))}))
    status, why = _read_chunk(path, key, 2)
    assert status == "damaged" and "E_ee has 1 rows, expected 2" in why
    with pytest.raises(SweepConflict, match=r"case4_chunk0000\.npz: damaged \(E_ee has 1 rows.*delete it"):
        check_folder(sw, tmp_path)
    np.savez(path, _key=np.asarray(key), **{k: v for k, v in good.items() if k != "E_d"})
    assert _read_chunk(path, key, 2) == ("damaged", "no E_d in it")
    _flip_byte(path, 0.3)
    assert _read_chunk(path, key, 2)[0] == "damaged"


def test_tune_resume_of_an_unfitting_checkpoint_is_a_usage_error(tmp_path, monkeypatch):
    """A checkpoint that passes the header check but does not fit the run (its optimiser
    state of another shape) ends as one line with status 2, not a traceback."""
    import tuning.train as train
    from tuning.cli import main
    from tuning.errors import CheckpointError

    def unfitting(*a, **k):
        raise CheckpointError(f"{tmp_path}/case4/checkpoint.npz: its optimiser state does not fit this configuration; delete it")

    monkeypatch.setattr(train, "tune_case", unfitting)
    rc, out, err = _main(main, ["--steps", "1", "--quiet", "--no-cache", "--out", str(tmp_path)])
    assert (
        rc == 2
        and out == ""
        and err.strip()
        == f"uvms-tune: error: {tmp_path}/case4/checkpoint.npz: its optimiser state does not fit this configuration; delete it"
    )


def test_eps1_point_damaged_named(tmp_path):
    """The eps1 study's point files: a flipped byte or a missing field is named as damaged
    with the file and the remedy."""
    from sweeps import eps1_study as e

    cfg = e.load_study(REPO / "sweeps" / "studies" / "eps1.toml")
    b = e.plan(cfg)[0]
    src = e._point_path(REPO / "sweeps" / "studies" / "results", b)
    path = tmp_path / src.name
    path.write_bytes(src.read_bytes())
    assert e._read_point(path, e._point_key(cfg, b), cfg, b) is not None
    _rewrite(path, lambda d: d.pop("E_d"))
    with pytest.raises(DamagedFile, match=rf"{re.escape(str(path))}: damaged \(no 'E_d' in it\); delete it"):
        e._read_point(path, e._point_key(cfg, b), cfg, b)
    path.write_bytes(src.read_bytes())
    _flip_byte(path, 0.6)
    with pytest.raises(DamagedFile, match=rf"{re.escape(str(path))}: damaged"):
        e._read_point(path, e._point_key(cfg, b), cfg, b)


def test_load_results_names_every_damaged_file(tmp_path, uninterrupted):
    """`load_results` raises ValueError naming the file for each kind of damage (no other
    exception type), and a FIFO named like a result is refused at once, not read."""
    import shutil

    from uvms_jax import load_results

    kinds = {
        "not-a-zip": lambda p: p.write_text("hello"),
        "flipped": lambda p: _flip_byte(p),
        "truncated": lambda p: p.write_bytes(p.read_bytes()[:200]),
        "labels-list": lambda p: _rewrite(p, _labels_list),
        "labels-not-json": lambda p: _rewrite(p, lambda d: d.__setitem__("_labels", np.asarray("{"))),
        "missing-array": lambda p: _rewrite(p, _drop_t),
        "objects": lambda p: p.write_bytes(_object_npz()),
        "fifo": lambda p: (p.unlink(), os.mkfifo(p)),
    }
    for name, damage in kinds.items():
        out = tmp_path / name
        shutil.copytree(uninterrupted, out)
        damage(out / "timeseries_case1.npz")
        t0 = time.perf_counter()
        with pytest.raises(ValueError, match=re.escape(str(out / "timeseries_case1.npz"))) as e:
            load_results(out)
        assert "damaged" in str(e.value) and time.perf_counter() - t0 < 5, (name, e.value)
    (tmp_path / "tables-bad").mkdir()
    (tmp_path / "tables-bad" / "tables.json").write_text("{")
    with pytest.raises(ValueError, match="tables.json is damaged"):
        load_results(tmp_path / "tables-bad")


def _object_npz() -> bytes:
    b = io.BytesIO()
    np.savez(b, t=np.asarray([object()], dtype=object))
    return b.getvalue()


# ------------------------------------------------------------------------------ 7, 13. keys
def test_keys_are_canonical_and_carry_the_version(monkeypatch):
    """A float that differs in its last bit (two NumPy builds' ``np.geomspace``) gives the same
    key; another package version gives another key."""
    x = float(np.geomspace(0.02, 1e-4, 7)[1])
    y = np.nextafter(x, 1.0)
    assert x != y and canonical(x) == canonical(y) and stable_key({"eps1": [x]}) == stable_key({"eps1": [y]})
    assert canonical({"a": np.float32(0.1), "b": np.arange(2), "c": -0.0, "d": True}) == {
        "a": 0.100000001490,
        "b": [0, 1],
        "c": 0.0,
        "d": True,
    }
    k = stable_key({"a": 1.0})
    monkeypatch.setattr(uvms_jax, "__version__", "9.9.9")
    assert stable_key({"a": 1.0}) != k
    assert stable_key({"a": 1.0}, version=False) == stable_key({"a": 1.0 + 1e-15}, version=False)


def test_committed_eps1_results_accepted_by_committed_config():
    """The committed eps1 results (made on another machine) are accepted by the committed
    eps1.toml: the folder and every point file, none recomputed."""
    from sweeps import eps1_study as e

    cfg = e.load_study(REPO / "sweeps" / "studies" / "eps1.toml")
    out = REPO / "sweeps" / "studies" / "results"
    e.check_folder(cfg, out)
    batches = e.plan(cfg)
    assert all(e._read_point(e._point_path(out, b), e._point_key(cfg, b), cfg, b) is not None for b in batches)
    shifted = cfg.eps1.copy()
    shifted[1] = np.nextafter(shifted[1], 1.0)  # the last bit of another build
    cfg2 = e.StudyConfig(cfg.study, cfg.sat_modes, shifted, cfg.source, None, cfg.mode_halving)
    cfg2.mode_eps1 = {m: np.asarray([shifted[np.argmin(abs(cfg.eps1 - v))] for v in vs]) for m, vs in cfg.mode_eps1.items()}
    assert cfg2.fingerprint() == cfg.fingerprint()


# ------------------------------------------------------------------------------ 8. --force
def test_force_leaves_one_jobs_files(tmp_path):
    """``--force``: the files of the earlier job that this one does not write (another case's
    time series, figures) go; files that are not results stay."""
    from sweeps.run import chunk_path, clear_results
    from uvms_jax.cli.job import clear_results as clear_sim

    for n in ("timeseries_case3.npz", "timeseries_case1.npz", "figS_adaptive.png", "tables.md", "notes.txt", "my.png"):
        (tmp_path / n).write_text("x")
    removed = {p.name for p in clear_sim(tmp_path, keep={"timeseries_case1.npz"})}
    assert removed == {"timeseries_case3.npz", "figS_adaptive.png", "tables.md"}
    assert {p.name for p in tmp_path.iterdir()} == {"timeseries_case1.npz", "notes.txt", "my.png"}
    sweep = tmp_path / "sweep"
    (sweep / "chunks").mkdir(parents=True)
    for c, i in ((1, 0), (4, 0), (4, 7)):
        chunk_path(sweep, c, i).write_text("x")
    for n in ("summary.json", "per_scenario.csv", "sweep_ee_errors.png", "keep.txt"):
        (sweep / n).write_text("x")
    clear_results(sweep, {7})
    assert sorted(p.name for p in (sweep / "chunks").iterdir()) == ["case1_chunk0000.npz", "case4_chunk0000.npz"]
    clear_results(sweep)
    assert not list((sweep / "chunks").iterdir()) and [p.name for p in sweep.iterdir() if p.is_file()] == ["keep.txt"]


# ------------------------------------------------------------------------------ 9. JAX's cache
def test_damaged_cache_entry_dropped_and_writes_atomic(tmp_path):
    """A cache entry cut short (a process killed while JAX wrote it) is dropped on reading
    (a miss, compiled and stored again), not read back for ever; entries are written through
    a temporary file and a rename."""
    from jax._src import compilation_cache as cc
    from jax._src.lru_cache import LRUCache

    from uvms_jax.runtime import guard_cache_entries

    assert guard_cache_entries()
    cache = LRUCache(str(tmp_path), max_size=-1)
    value = cc.compress_executable(b"x" * 10_000)
    cache.put("k1", value)
    assert cache.get("k1") == value and not [p for p in tmp_path.iterdir() if ".tmp" in p.name]
    (entry,) = [p for p in tmp_path.iterdir() if "k1" in p.name]
    entry.write_bytes(value[: len(value) // 2])
    assert cache.get("k1") is None and not entry.exists()
    cache.put("k1", value)
    assert cache.get("k1") == value


# ------------------------------------------------------------------------------ 10-12. edges
@pytest.mark.parametrize("dt", ["5e-324", "1e-300"])
def test_tiny_steps_named_in_every_tool(tmp_path, dt):
    """``--dt 5e-324`` (``inf`` steps) and ``--dt 1e-300`` are one-line errors with status 2 in
    uvms-sim and uvms-sweep (the training step of uvms-tune likewise), nothing written."""
    from sweeps.cli import main as sweep_main
    from tuning.cli import main as tune_main

    for main, argv in (
        (None, [*SIM, "--dt", dt]),
        (sweep_main, ["--n", "2", "--cases", "4", "--duration", "1", "--dt", dt, "--quiet"]),
        (tune_main, ["--train-dt", dt, "--quiet"]),
    ):
        out = tmp_path / "o"
        rc, stdout, err = _sim([*argv, "--out", str(out)]) if main is None else _main(main, [*argv, "--out", str(out)])
        assert rc == 2 and stdout == "" and len(err.strip().splitlines()) == 1, err
        assert "steps" in err and "dt" in err and not out.exists(), err


def test_edge_inputs_named(tmp_path):
    """A 300-character --out name, a binary --config, ``[tune]``/``[study]``/``[distributions]``
    given as plain values, and a sensor delay the run never outlasts: one line, status 2."""
    from sweeps.cli import main as sweep_main
    from tuning.cli import main as tune_main

    rc, _, err = _sim([*SIM, "--out", str(tmp_path / ("x" * 300))])
    assert rc == 2 and "--out" in err and "cannot be created (File name too long)" in err
    binary = tmp_path / "b.toml"
    binary.write_bytes(bytes(range(256)))
    rc, _, err = _sim([*SIM, "--config", str(binary), "--out", str(tmp_path / "o")])
    assert rc == 2 and f"--config {binary}: not UTF-8 text" in err
    for text, main, argv, needle in (
        ("tune = 3\n", tune_main, [], "[tune] must be a table of keys, got int 3"),
        ("distributions = 3\n", sweep_main, ["--n", "2", "--cases", "4"], "[distributions] must be a table of keys, got int 3"),
    ):
        f = tmp_path / "plain.toml"
        f.write_text(text)
        rc, _, err = _main(main, [*argv, "--config", str(f), "--quiet", "--out", str(tmp_path / "o")])
        assert rc == 2 and needle in err, err
    from sweeps.eps1_study import load_study

    f.write_text("study = 3\n")
    with pytest.raises(ValueError, match=r"\[study\] must be a table of keys, got int 3"):
        load_study(f)
    rc, _, err = _sim(["--cases", "1", "--duration", "1", "--control-rate", "100", "--sensor-delay", "1000", "--out", str(tmp_path / "o")])
    assert rc == 2 and "config.sensor_delay = 1000" in err and "never see a measurement; allowed range is 0 .. 99" in err


def test_silent_accepts_refused():
    """A learning rate that moves each log-gain by more than 1 per step, a preset's task
    built on a model of other coordinates (its zeta0 read in the wrong order) and a batch
    with one invalid member are refused."""
    import uvms_jax as uv
    from tuning.errors import OptionError
    from tuning.train import TuneConfig
    from uvms_jax import presets

    with pytest.raises(OptionError, match=r"^lr = 1e\+300: allowed range is \(0, 1\]"):
        TuneConfig(lr=1e300)
    with pytest.raises(OptionError, match=r"^lr = nan: allowed range is \(0, 1\]$"):
        TuneConfig(lr=float("nan"))
    with pytest.raises(ValueError, match=r"params has the coordinates \['x', 'y', 'z', 'psi', 'q1'.*its own \['x', 'y', 'z', 'phi'"):
        presets.preset_scenario("bluerov2-alpha5", uv.paper_params())
    # A batch of gains with one invalid member (c1 = -1) is refused by name, before compiling.
    from sweeps import batched_rollout, stack_gains

    g = uv.paper_gains()
    two = stack_gains([g, g.replace(c1=-g.c1)])
    sc, clik, cfg = uv.paper_scenario(uv.paper_params()), uv.paper_clik_gains(), uv.SimConfig(duration=0.1)
    for run in (
        lambda: uv.simulate_batch(cfg, sc, two, clik, in_axes=(None, 0, None, None)),
        lambda: batched_rollout(cfg, sc, two, clik, in_axes=(None, 0, None)),
    ):
        with pytest.raises(ValueError, match=r"^gains\.c1 = .*-1\.0.*: allowed range is \(0, inf\)"):
            run()


def test_sweep_of_millions_of_chunks_starts_at_once(tmp_path):
    """A sweep of 10^9 scenarios (62.5 million chunks) answers ``--max-chunks 0`` at once: the
    folder is listed once, no list over every chunk is formed."""
    from sweeps.run import Sweep, run_sweep

    sw = Sweep.from_args(10**9, chunk=16, cases=(4,), duration=1.0, dt=0.01, mesh=None)
    t0 = time.perf_counter()
    res = run_sweep(sw, tmp_path, stop_after=0, figures=False, progress=False)
    assert not res["complete"] and res["computed"] == [] and sw.n_chunks == 62_500_000
    assert time.perf_counter() - t0 < 5.0


def test_allocation_inputs_checked_outside_jit():
    """Called with concrete arrays, the allocations refuse a configuration matrix of
    deficient row rank (their minimum-norm solve would be all NaN) and ``u_min > u_max``,
    and `thruster_configuration` a zero direction or a NaN or inf entry (a NaN column); under ``jit`` nothing is
    checked (the loop validates its thrusters once, before compiling)."""
    import jax

    from uvms_jax.actuators.allocation import allocate_box_lsq, allocate_clipped, allocate_pinv, allocate_redistributed
    from uvms_jax.actuators.thrusters import thruster_configuration

    T, w, lo, hi = np.eye(6, 8), np.ones(6), -np.ones(8), np.ones(8)
    deficient = T.copy()
    deficient[5] = deficient[4]  # two equal rows: rank 5
    with pytest.raises(ValueError, match=r"^allocate_pinv: the configuration matrix T \(6, 8\) has rank 5 < 6 rows"):
        allocate_pinv(deficient, w)
    for f in (allocate_clipped, allocate_redistributed, allocate_box_lsq):
        with pytest.raises(ValueError, match=rf"^{f.__name__}: u_min\[0\] = 1 > u_max\[0\] = -1 N"):
            f(T, w, hi, lo)
        assert np.allclose(f(T, w, lo, hi), np.r_[np.ones(6), 0.0, 0.0])  # T u = w within the limits
    with pytest.raises(ValueError, match=r"directions\[1\] has zero length"):
        thruster_configuration(np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 0, 0]]))
    with pytest.raises(ValueError, match=r"^thruster_configuration: directions\[1\] = \[0.0, nan, 1.0\]: every entry must be finite$"):
        thruster_configuration(np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, np.nan, 1.0]]))
    with pytest.raises(ValueError, match=r"^thruster_configuration: positions\[0\] = \[inf, 0.0, 0.0\]: every entry must be finite$"):
        thruster_configuration(np.array([[np.inf, 0, 0], [0, 0, 0]]), np.eye(2, 3))
    assert jax.jit(allocate_pinv)(deficient, w).shape == (8,)  # traced: not checked, no error raised


def test_release_programs_returns_the_memory_mappings():
    """Each loaded program holds hundreds of memory mappings (Linux allows 65,530 per
    process); `release_programs` drops the library's and JAX's compiled programs, and with
    them their mappings."""
    import uvms_jax as uv
    from uvms_jax.runtime import memory_mappings as maps
    from uvms_jax.runtime import release_programs

    release_programs()
    before = maps()
    sc, g, c = uv.paper_scenario(), uv.paper_gains(), uv.paper_clik_gains()
    for case in (1, 4):
        uv.simulate(uv.SimConfig(case=case, duration=0.1, dt=0.01), sc, g, c).record.zeta.block_until_ready()
    loaded = maps()
    assert loaded - before > 200, (before, loaded)
    release_programs()
    assert maps() - before < 0.2 * (loaded - before), (before, loaded, maps())
