"""Shared reliability rules of the commands (``uvms-sim``, ``uvms-sweep``, ``uvms-tune``).

- `FolderLock`: one writer per output folder. An ``fcntl.flock`` lock on ``OUT/.uvms_lock``
  (the kernel releases it when its holder dies, so a lock left by a killed run is simply
  taken over); the file names the holder (command, host, PID, start time), and a second
  writer is refused with a `FolderBusy` naming it. Parts of one sweep (``--shard``) share
  the folder: they hold the folder's lock shared and one lock per part exclusively.
- `tmp_path`, `atomic_write`, `atomic_savez`, `remove_stale_temporaries`: temporary files
  are named ``NAME.tmp-HOST-PID``; only this host's temporaries of dead processes are
  removed (a PID of another host or container says nothing here). Temporaries of the older
  ``NAME.tmpPID`` form are removed only by a writer that holds its folder alone.
- `Interrupts` / `run_command`: Ctrl-C (SIGINT) at any moment gives one line
  ``PROG: interrupted; N of M UNIT done, rerun to resume`` and exit status 130. The signal
  is turned into ``KeyboardInterrupt`` only outside garbage-collector callbacks and
  ``__del__`` methods (where Python would print "Exception ignored" and go on); a watchdog
  thread repeats it until it lands, and ends the process with status 130 if the main thread
  does not get back to Python within `GRACE_S` (a long compilation). Results are written
  atomically, so an interrupted run leaves no half-written file.
- `check_budget`: one rule for the size of a run, in RK4 steps per rollout (`MAX_STEPS`) and
  in memory (`memory_budget`), checked before anything is allocated or compiled, naming the
  option and the size it would take.
- `check_input_file`, `read_npz`: input files are read only when they are regular files
  under a size limit; an archive is checked member by member (names, shapes, expanded size)
  and a damaged one is named with its file and the remedy (`DamagedFile`).
- `canonical`, `stable_key`: resume keys hash canonical decimals (`KEY_DIGITS` significant
  digits, so two NumPy builds that differ in the last bit of ``np.geomspace`` agree) and the
  package version (results of another version are recomputed, not reused).
"""

from __future__ import annotations

import contextlib
import errno
import gc
import json
import math
import os
import re
import signal
import socket
import stat
import sys
import threading
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np

__all__ = [
    "MAX_STEPS",
    "MAX_INPUT_BYTES",
    "MAX_ARCHIVE_BYTES",
    "GRACE_S",
    "BudgetError",
    "DamagedFile",
    "FolderBusy",
    "FolderLock",
    "Interrupts",
    "atomic_savez",
    "atomic_write",
    "check_budget",
    "check_input_file",
    "exists",
    "holder",
    "remove_if_empty",
    "host_name",
    "memory_budget",
    "read_npz",
    "remove_stale_temporaries",
    "report_progress",
    "canonical",
    "stable_key",
    "run_command",
    "tmp_path",
]

#: Most RK4 steps one rollout (one member) may take: 1e8 is 250 000 s of simulated time at
#: the default 2.5 ms step, hours of computing per member.
MAX_STEPS = 10**8
#: Largest configuration file (TOML) read, bytes.
MAX_INPUT_BYTES = 16 * 2**20
#: Largest result archive read back (its members expanded), bytes; more with
#: ``UVMS_JAX_MAX_BYTES``.
MAX_ARCHIVE_BYTES = 4 * 2**30
#: Seconds the main thread has, after Ctrl-C, to get back to Python and stop cleanly.
GRACE_S = 5.0

LOCK_NAME = ".uvms_lock"
#: Folders this process holds: real path -> its `FolderLock`.
_HELD: dict = {}


class BudgetError(ValueError):
    """A run larger than the step or memory budget (the message names the option and the size)."""


class DamagedFile(ValueError):
    """A file that cannot be read back (the message names it, what is wrong and the remedy)."""


class FolderBusy(ValueError):
    """An output folder another live run is writing (the message names that run)."""


# ------------------------------------------------------------------------------ temporaries
def host_name() -> str:
    """This host's name as it appears in temporary and lock files (letters, digits, ``.-_``)."""
    return re.sub(r"[^A-Za-z0-9._]", "_", socket.gethostname() or "host")[:64] or "host"


def tmp_path(path, suffix: str = "") -> Path:
    """The temporary file of `path` for this process: ``NAME.tmp-HOST-PID[suffix]``."""
    path = Path(path)
    return path.with_name(f"{path.name}.tmp-{host_name()}-{os.getpid()}{suffix}")


_TMP = re.compile(r"\.tmp(?:-(?P<host>[A-Za-z0-9._]+)-(?P<pid>\d+)|(?P<legacy>\d+))(?:\.[A-Za-z0-9]+)?$")


def atomic_write(path, text: str) -> None:
    """Write `text` to this process's temporary file beside `path`, then rename it over
    `path` (`uvms_jax.files.atomic_write`)."""
    from .files import atomic_write as write

    write(path, text)


def atomic_savez(path, **arrays) -> None:
    """``np.savez`` to this process's temporary file beside `path`, then rename it over
    `path` (`uvms_jax.files.atomic_savez`)."""
    from .files import atomic_savez as savez

    savez(path, **arrays)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, another user's
        return True
    return True


def remove_stale_temporaries(folder, *, alone: bool, names: re.Pattern | None = None) -> list[Path]:
    """Remove the temporary files a killed process left in `folder`.

    A temporary ``NAME.tmp-HOST-PID`` is removed when HOST is this host and PID is not
    running; another host's are never touched. An older ``NAME.tmpPID`` (which does not
    say its host) is removed only when `alone` (the caller holds the folder's lock
    exclusively, so no other process writes there) and PID is not running here. Only files
    whose NAME matches `names` (when given) are considered.

    **Returns:** the files removed.
    """
    folder = Path(folder)
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    me, pid = host_name(), os.getpid()
    for e in entries:
        m = _TMP.search(e.name)
        if m is None or (names is not None and not names.match(e.name[: m.start()])):
            continue
        if m.group("legacy") is not None:
            owner, ok = int(m.group("legacy")), alone
        else:
            owner, ok = int(m.group("pid")), m.group("host") == me
        if not ok or owner == pid or _alive(owner):
            continue
        with contextlib.suppress(OSError):
            os.unlink(e.path)
            removed.append(Path(e.path))
    return removed


# ------------------------------------------------------------------------------ locks
def _holder_text(path: Path) -> str:
    try:
        with open(path, "rb") as f:
            raw = f.read(4096)
        h = json.loads(raw.decode())
        return f"{h['command']} (PID {h['pid']} on host {h['host']}, started {h['started']})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another run"


class FolderLock:
    """An exclusive (or, for one part of a shared folder, shared) lock on an output folder.

    ``with FolderLock(out, "uvms-sim"):`` refuses with `FolderBusy` (one line naming the live
    holder: command, host, PID, start) when another run holds the folder. With ``part`` (a
    short name, e.g. ``shard-0-of-2``) the folder is held shared, and the part exclusively:
    several parts of one sweep may write one folder, the same part twice may not, and a
    whole-folder writer excludes them all. `alone` tells whether no other writer holds the
    folder (then every stale temporary there may be removed).

    A lock whose holder died is released by the kernel: it is taken over, and its file
    rewritten with the new holder. A file system without locks (``ENOLCK``) runs unlocked.
    """

    def __init__(self, folder, command: str, *, option: str = "--out", part: str | None = None):
        self.folder, self.command, self.option, self.part = Path(folder), command, option, part
        self._fds: list[int] = []
        self.alone = False
        self._nested = False

    def _lock(self, path: Path, how: int, what: str, tries: int = 1) -> int:
        """Open `path` and ``flock`` it (`how`, non-blocking); retried when the file was
        removed or replaced between the open and the lock (a holder that ended removes it),
        and `tries` times 50 ms apart while it is busy. **Raises:** `FolderBusy`."""
        import fcntl

        for attempt in range(max(tries, 1) + 20):
            fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
            try:
                fcntl.flock(fd, how | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                if attempt + 1 >= tries:
                    raise self._busy(path, what) from None
                time.sleep(0.05)
                continue
            except BaseException:
                os.close(fd)
                raise
            try:
                st, now = os.fstat(fd), os.stat(path)
                same = (st.st_dev, st.st_ino) == (now.st_dev, now.st_ino)
            except FileNotFoundError:
                same = False
            if same:
                self._fds.append((path, fd))
                return fd
            os.close(fd)  # the file we locked was removed by a holder that ended: lock the new one
        raise self._busy(path, what)

    def _stamp(self, fd: int) -> None:
        who = {
            "command": self.command,
            "host": host_name(),
            "pid": os.getpid(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "part": self.part,
        }
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(who).encode(), 0)

    def _busy(self, path: Path, what: str) -> FolderBusy:
        return FolderBusy(
            f"{self.option} {self.folder}: {what} is in use by {_holder_text(path)}; "
            "wait for it to end or choose another folder (a lock of a run that died is taken over)"
        )

    def _id(self):
        try:
            return os.path.realpath(self.folder)
        except OSError:
            return str(self.folder)

    def acquire(self) -> FolderLock:
        """Take the lock (a no-op when this process holds the folder already: a command that
        locks its folder calls library functions that lock it too)."""
        import fcntl

        held = _HELD.get(self._id())
        if held is not None:
            self._nested, self.alone = True, held.alone
            return self
        main = self.folder / LOCK_NAME
        try:
            try:
                fd = self._lock(main, fcntl.LOCK_EX, "this folder")
                self.alone = True
                self._stamp(fd)
            except FolderBusy:
                if self.part is None:
                    raise
            if self.part is not None:
                if self.alone:  # keep the folder shared with the other parts of this sweep
                    fcntl.flock(self._fds[-1][1], fcntl.LOCK_SH | fcntl.LOCK_NB)
                else:  # a part that starts at the same moment holds it exclusively for an instant
                    self._lock(main, fcntl.LOCK_SH, "this folder", tries=10)
                self._stamp(self._lock(self.folder / f"{LOCK_NAME}.{self.part}", fcntl.LOCK_EX, f"part {self.part}"))
            _HELD[self._id()] = self
            return self
        except FolderBusy:
            self.release()
            raise
        except OSError as e:
            self.release()
            if e.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                return self
            raise ValueError(f"{self.option} {self.folder}: cannot be locked ({e.strerror or e})") from None

    def release(self) -> None:
        """Release the lock; a lock file no other process holds is removed (a later writer
        that opened it before the removal sees that and locks the new file)."""
        import fcntl

        if self._nested:
            self._nested = False
            return
        if _HELD.get(self._id()) is self:
            del _HELD[self._id()]
        for path, fd in reversed(self._fds):
            with contextlib.suppress(OSError):
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # only when no other part holds it
                os.unlink(path)
            with contextlib.suppress(OSError):
                os.close(fd)
        self._fds = []

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def exists(path) -> bool:
    """Whether `path` exists; False for a name the system cannot even look up (too long)."""
    try:
        os.stat(path)
    except (OSError, ValueError):
        return False
    return True


def remove_if_empty(folder, existed: bool) -> None:
    """Remove `folder` if this run created it (`existed` False) and left it empty: a run
    refused for bad input leaves nothing behind."""
    if not existed:
        with contextlib.suppress(OSError):
            os.rmdir(folder)


def holder(folder):
    """The `FolderLock` this process holds on `folder`, or None."""
    try:
        return _HELD.get(os.path.realpath(folder))
    except OSError:
        return None


# ------------------------------------------------------------------------------ interrupts
def _unsafe_frame(frame) -> bool:
    """Whether `frame` runs inside a garbage-collector callback or a ``__del__`` method:
    an exception raised there is printed as "Exception ignored" and dropped."""
    codes = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    while frame is not None:
        if frame.f_code in codes or frame.f_code.co_name in ("__del__", "_xla_gc_callback"):
            return True
        frame = frame.f_back
    return False


#: The `Interrupts` of the command running in this process (what `report_progress` updates).
_ACTIVE: list = []


def report_progress(done: int, total: int, unit: str) -> None:
    """Tell the running command's `Interrupts` how far it is (``N of M UNIT done``); a no-op
    outside a command (library use)."""
    if _ACTIVE:
        _ACTIVE[-1].progress(done, total, unit)


class Interrupts:
    """Ctrl-C handling of one command (see the module docstring); a context manager.

    `progress(done, total, unit)` records what the message reports. With ``hard_exit``
    (a command run as a program) a main thread stuck in native code is ended after
    `GRACE_S` by ``os._exit(130)`` with the same message; in-process callers (tests) only
    get ``KeyboardInterrupt`` at the next safe point.
    """

    def __init__(self, prog: str, *, hard_exit: bool = False, grace_s: float = GRACE_S):
        self.prog, self.hard_exit, self.grace_s = prog, hard_exit, grace_s
        self.done, self.total, self.unit = None, None, ""
        self.pending = self.raised = False
        self._finished = threading.Event()
        self._old = None
        self._old_fd = -1
        self._sock = None
        self._thread = None

    def progress(self, done: int, total: int, unit: str) -> None:
        self.done, self.total, self.unit = int(done), int(total), unit

    def message(self) -> str:
        if self.total is None:
            return f"{self.prog}: interrupted before anything was done; rerun to start"
        return f"{self.prog}: interrupted; {self.done} of {self.total} {self.unit} done, rerun to resume"

    def _handler(self, signum, frame):
        self.pending = True
        if self.raised or _unsafe_frame(frame):
            return  # the watchdog repeats the signal until it lands at a safe point
        self.raised = True
        raise KeyboardInterrupt

    def _watch(self, sock):
        import _thread

        while True:  # until a SIGINT arrives (its number is written to the wakeup socket) or the command ends
            if self._finished.is_set():
                return
            try:
                data = sock.recv(64)
            except TimeoutError:
                data = b""
            except OSError:
                return
            if signal.SIGINT in data or self.pending:
                break
        t0 = time.monotonic()
        while not self._finished.is_set():
            if not self.raised:
                _thread.interrupt_main(signal.SIGINT)
            if self._finished.wait(0.05):
                return
            if self.hard_exit and time.monotonic() - t0 > self.grace_s:
                self._exit()

    def _exit(self):
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        with contextlib.suppress(Exception):
            print(self.message(), file=sys.stderr, flush=True)
        os._exit(130)

    def __enter__(self) -> Interrupts:
        _ACTIVE.append(self)
        if threading.current_thread() is not threading.main_thread():
            return self
        self._old = signal.signal(signal.SIGINT, self._handler)
        a, b = socket.socketpair()
        a.setblocking(False)
        b.settimeout(0.05)
        self._sock = (a, b)
        try:
            self._old_fd = signal.set_wakeup_fd(a.fileno(), warn_on_full_buffer=False)
        except ValueError:
            self._old_fd = -1
        self._thread = threading.Thread(target=self._watch, args=(b,), name=f"{self.prog}-interrupts", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._finished.set()
        if self in _ACTIVE:
            _ACTIVE.remove(self)
        if self._old is None:
            return
        with contextlib.suppress(ValueError):
            signal.set_wakeup_fd(self._old_fd)
        signal.signal(signal.SIGINT, self._old)
        self._thread.join(1.0)
        for s in self._sock:
            s.close()


def run_command(prog: str, body, *, hard_exit: bool) -> int:
    """Run ``body(interrupts)`` (a command's work, returning its exit status) under
    `Interrupts`: Ctrl-C at any moment prints the one-line message and gives 130. With
    `hard_exit` the process ends there (``os._exit``), so no worker thread goes on writing."""
    with Interrupts(prog, hard_exit=hard_exit) as intr:
        try:
            return body(intr)
        except KeyboardInterrupt:
            if hard_exit:
                intr._exit()
            print(intr.message(), file=sys.stderr)
            return 130


# ------------------------------------------------------------------------------ budget
def memory_budget() -> int:
    """Bytes a run may plan to hold: ``$UVMS_JAX_MAX_BYTES``, else three quarters of the
    physical memory (64 GiB where it cannot be read)."""
    env = os.environ.get("UVMS_JAX_MAX_BYTES")
    if env:
        try:
            v = int(float(env))
            if v > 0:
                return v
        except ValueError:
            pass
    try:
        return int(0.75 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 64 * 2**30


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g} GiB"


def check_budget(
    n_steps: float,
    n_records: float = 0,
    n_state: float = 0,
    batch: float = 1,
    *,
    extra_values: float = 0,
    itemsize: int = 8,
    option: str = "--duration/--dt",
    batch_option: str | None = None,
) -> int:
    """The one size rule of every command and entry point, checked before allocating or compiling.

    A rollout of `n_steps` RK4 steps (per member) keeping `n_records` samples of `n_state`
    values, plus `extra_values` values per member (a ring buffer, a gradient tape), for
    `batch` members at once, must take at most `MAX_STEPS` steps and at most
    `memory_budget` bytes (``batch * (n_records * n_state + extra_values) * itemsize``).
    The arguments may be floats (a step count of ``inf`` from ``dt = 5e-324`` is refused,
    not overflowed).

    **Returns:** the planned bytes. **Raises:** `BudgetError` naming `option` (the options
    that set the steps and the record), or `batch_option` when the batch is what is too large.
    """
    vals = {"n_steps": n_steps, "n_records": n_records, "n_state": n_state, "batch": batch, "extra_values": extra_values}
    for k, v in vals.items():
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or math.isnan(v) or v < 0:
            raise BudgetError(f"{option}: {k} = {v!r} is not a size")
    if not n_steps <= MAX_STEPS:
        raise BudgetError(f"{option}: a rollout of {float(n_steps):.3g} RK4 steps; allowed at most {MAX_STEPS:.3g} steps per rollout")
    per_member = (float(n_records) * float(n_state) + float(extra_values)) * itemsize
    total = float(batch) * per_member
    limit = memory_budget()
    if not total <= limit:
        who = batch_option if batch_option is not None and per_member * 1 <= limit else option
        raise BudgetError(
            f"{who}: would hold {_gib(total)} ({float(batch):.3g} member(s) x {_gib(per_member)}), "
            f"over the {_gib(limit)} memory budget (UVMS_JAX_MAX_BYTES)"
        )
    return int(total)


# ------------------------------------------------------------------------------ resume keys
#: Significant digits a float keeps in a resume key: two builds of NumPy may differ in the
#: last bit of ``np.geomspace`` (a relative 1e-16), far below the 1e-12 kept here.
KEY_DIGITS = 12


def canonical(obj):
    """`obj` (JSON-ready: dicts, lists, numbers, strings, NumPy values) with every float
    rounded to `KEY_DIGITS` significant digits (canonical decimal) and every NumPy value a
    plain one: what a resume key hashes, equal on every machine and library build."""
    if isinstance(obj, dict):
        return {str(k): canonical(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [canonical(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return canonical(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if not math.isfinite(x):
            return repr(x)
        return float(f"{x:.{KEY_DIGITS}g}") + 0.0  # + 0.0: -0.0 and 0.0 are one key
    if isinstance(obj, Path):
        return str(obj)
    return obj


def stable_key(obj, *, version: bool = True) -> str:
    """A 16-digit hash of `obj` through `canonical`, with this package's version (so results
    of another version are recomputed, not reused) unless `version` is False."""
    import hashlib

    blob = canonical(obj)
    if version:
        from . import __version__

        blob = {"value": blob, "uvms_jax": __version__}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, allow_nan=False).encode()).hexdigest()[:16]


# ------------------------------------------------------------------------------ input files
def check_input_file(path, option: str, *, max_bytes: int = MAX_INPUT_BYTES, text: bool = True) -> Path:
    """Check that `path` (given as `option`) is a regular file of at most `max_bytes` bytes
    (and, with `text`, UTF-8 text) before anything reads it: a FIFO, a device such as
    ``/dev/zero`` or a folder is refused at once (``ValueError`` naming `option`)."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ValueError(f"{option} {path}: no such file") from None
    except OSError as e:
        raise ValueError(f"{option} {path}: cannot be read ({e.strerror or e})") from None
    if stat.S_ISDIR(st.st_mode):
        raise ValueError(f"{option} {path}: is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{option} {path}: not a regular file (a FIFO, socket or device); give a file")
    if st.st_size > max_bytes:
        raise ValueError(f"{option} {path}: {st.st_size} bytes, over the {max_bytes} byte limit of an input file")
    if text:
        try:
            with open(path, "rb") as f:
                f.read(max_bytes + 1).decode("utf-8")
        except UnicodeDecodeError as e:
            raise ValueError(f"{option} {path}: not UTF-8 text (byte {e.start}); give a TOML file") from None
        except OSError as e:
            raise ValueError(f"{option} {path}: cannot be read ({e.strerror or e})") from None
    return path


def _npy_shape(zf: zipfile.ZipFile, info: zipfile.ZipInfo):
    """(shape, dtype) from a member's ``.npy`` header, without reading its data."""
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        else:
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
    return shape, dtype


def read_npz(path, *, remedy: str, fields=None, max_bytes: int | None = None, allow_pickle: bool = False, names_only: bool = False):
    """Read every array of the NPZ archive `path`, checked first.

    The file must be a regular file; the sum of its members' expanded sizes (from the zip
    directory and each ``.npy`` header, before any data is read) at most `max_bytes`
    (default `MAX_ARCHIVE_BYTES`, or ``$UVMS_JAX_MAX_BYTES``). `fields` (optional) maps a
    required name to its shape (a tuple; None for any shape; -1 in a tuple for any length).

    **Returns:** name -> array (with `names_only`: the set of array names, after the
    checks, no data read). **Raises:** `DamagedFile` (one line: the file, what is
    wrong, and `remedy`) for anything else: not a zip, a flipped byte (CRC), a missing
    field, a wrong shape, an archive too large.
    """
    path = Path(path)
    limit = max_bytes if max_bytes is not None else max(MAX_ARCHIVE_BYTES, int(float(os.environ.get("UVMS_JAX_MAX_BYTES") or 0)))

    def bad(why):
        return DamagedFile(f"{path}: damaged ({why}); {remedy}")

    try:
        st = os.stat(path)
    except OSError as e:
        raise bad(e.strerror or e) from None
    if not stat.S_ISREG(st.st_mode):
        raise bad("not a regular file")
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            expanded = sum(i.file_size for i in infos)
            if expanded > limit:
                raise bad(f"its arrays expand to {expanded} bytes, over the {limit} byte limit")
            heads = {}
            for info in infos:
                if not info.filename.endswith(".npy"):
                    raise bad(f"member {info.filename!r} is not an array")
                shape, dtype = _npy_shape(zf, info)
                if dtype.hasobject and not allow_pickle:
                    raise bad(f"array {info.filename[:-4]!r} holds Python objects")
                if int(np.prod(shape, dtype=float)) * dtype.itemsize > limit:
                    raise bad(f"array {info.filename[:-4]!r} of shape {shape} is over the size limit")
                heads[info.filename[:-4]] = shape
            for name, want in (fields or {}).items():
                if name not in heads:
                    raise bad(f"no {name!r} in it")
                got = heads[name]
                if want is not None and (len(got) != len(want) or any(w not in (-1, g) for w, g in zip(want, got))):
                    raise bad(f"{name!r} has shape {got}, expected {tuple(want)}")
        if names_only:
            return set(heads)
        with np.load(path, allow_pickle=allow_pickle) as z:
            return {k: z[k] for k in z.files}
    except DamagedFile:
        raise
    except (OSError, ValueError, EOFError, KeyError, TypeError, zipfile.BadZipFile, zlib.error, RuntimeError) as e:
        raise bad(f"{type(e).__name__}: {' '.join(str(e).split())[:160]}") from None
