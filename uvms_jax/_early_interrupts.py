"""Ctrl-C while a command starts (``uvms-sim``, ``uvms-sweep``, ``uvms-tune``, ``uvms-identify``).

Importing the package (JAX, NumPy, the models) takes seconds; an interrupt in that time
would end in a ``KeyboardInterrupt`` traceback of the import machinery. When the program is
one of the commands, this module (imported first by ``uvms_jax``, which ``sweeps`` and
``tuning`` import before anything else) installs a SIGINT handler
that prints the one line ``PROG: interrupted before anything was done; rerun to start`` and
ends the process with status 130; nothing has been written yet. The command replaces it with
`uvms_jax.reliability.Interrupts` as soon as it starts.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

COMMANDS = ("uvms-sim", "uvms-sweep", "uvms-tune", "uvms-identify")


def _handler(signum, frame):
    prog = os.path.basename(sys.argv[0]) if sys.argv else "uvms"
    try:
        sys.stderr.write(f"{prog}: interrupted before anything was done; rerun to start\n")
        sys.stderr.flush()
    finally:
        os._exit(130)


def install() -> bool:
    """Install the start-up handler when this process is one of `COMMANDS` (its main thread,
    SIGINT at Python's default). **Returns:** whether it was installed."""
    prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    if prog not in COMMANDS or threading.current_thread() is not threading.main_thread():
        return False
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        return False
    signal.signal(signal.SIGINT, _handler)
    return True


install()
