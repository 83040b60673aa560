"""Children that end with the launcher, however it ends (Ctrl-C, a closed terminal, SIGKILL, a crash).

Linux's PR_SET_PDEATHSIG has the kernel send the child a signal when its parent exits: SIGKILL for the
router, the clock and the dashboard, which keep nothing to save (and whose SIGTERM handler may never run, their
main thread blocked in a Zenoh call to a router that died at the same moment); SIGTERM for a robot from its
zygote, so that it closes its record and writes its counters.  Elsewhere this does nothing, and the launcher's
signal handlers are what stop its children.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from collections.abc import Callable

_PR_SET_PDEATHSIG = 1
_PR_SET_NAME = 15
# Loaded before any fork: a child between fork and exec must not load libraries.
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform == "linux" else None


def die_with_parent(parent_pid: int, sig: int = signal.SIGTERM) -> None:
    """In a forked child: be sent ``sig`` when ``parent_pid`` exits; exit now if it already has."""
    if _LIBC is None:
        return
    _LIBC.prctl(_PR_SET_PDEATHSIG, sig)
    if os.getppid() != parent_pid:  # the parent died before the line above: no one would stop this child
        os._exit(1)


STOP_BUDGET = 3.0  # s a stopping router, clock or dashboard may take to close before it just exits


def exit_within(seconds: float = STOP_BUDGET, code: int = 0) -> None:
    """From now on, the process ends within ``seconds`` whatever its shutdown waits for: closing a Zenoh session
    whose router died at the same moment (the launcher's death stops them all at once) can block far longer, and
    the kernel's death signal comes only once."""
    timer = threading.Timer(seconds, os._exit, args=(code,))
    timer.daemon = True
    timer.start()


def stop_on_signals(stop: threading.Event, caught: list[int] | None = None) -> Callable[[], None]:
    """SIGTERM and SIGINT set ``stop`` (and are appended to ``caught``) and bound the shutdown that follows
    (``exit_within``), for the router, the clock and the dashboard; returns what puts the earlier handlers back."""

    def on_signal(signum: int, _frame: object) -> None:
        if caught is not None:
            caught.append(signum)
        stop.set()
        exit_within()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}

    def restore() -> None:
        for s, h in old.items():
            signal.signal(s, h)

    return restore


def set_process_name(name: str) -> None:
    """What ``ps -e`` and ``top`` show for this process (15 bytes at most)."""
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_NAME, name[:15].encode())
