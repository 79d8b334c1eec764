"""Progress on standard error for the long commands (tqdm), silent with ``quiet``.

Nothing here writes to standard output, so a script that parses the tables a command
prints is never disturbed by a progress line.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time

__all__ = ["bar", "compiling", "log"]


def log(msg: str, *, quiet: bool = False) -> None:
    """One line of progress on standard error."""
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def bar(iterable=None, *, total=None, desc: str = "", unit: str = "it", quiet: bool = False, initial: int = 0):
    """A tqdm bar with rate and ETA on standard error (disabled when `quiet`)."""
    from tqdm.auto import tqdm

    return tqdm(
        iterable, total=total, desc=desc, unit=unit, disable=quiet, file=sys.stderr, initial=initial, dynamic_ncols=True, leave=True
    )


@contextlib.contextmanager
def compiling(label: str, *, quiet: bool = False, every: float = 1.0):
    """Show ``compiling <label> ... 7 s`` on standard error, counting up while the block
    runs (on a terminal; one line at the end otherwise).

    **Yields:** a dict whose ``"seconds"`` is set to the elapsed time when the block ends.
    """
    info = {"seconds": 0.0}
    t0 = time.perf_counter()
    if quiet:
        yield info
        info["seconds"] = time.perf_counter() - t0
        return
    tty = sys.stderr.isatty()
    stop = threading.Event()

    def tick():
        while not stop.wait(every):
            print(f"\rcompiling {label} ... {time.perf_counter() - t0:.0f} s", end="", file=sys.stderr, flush=True)

    th = threading.Thread(target=tick, daemon=True) if tty else None
    if th is not None:
        print(f"compiling {label} ...", end="", file=sys.stderr, flush=True)
        th.start()
    try:
        yield info
    finally:
        stop.set()
        if th is not None:
            th.join()
        info["seconds"] = time.perf_counter() - t0
        prefix = "\r" if tty else ""
        print(f"{prefix}compiling {label} ... {info['seconds']:.1f} s", file=sys.stderr, flush=True)
