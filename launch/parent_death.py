"""Children that end with the launcher, however it ends (Ctrl-C, a closed terminal, SIGKILL, a crash).

Linux's PR_SET_PDEATHSIG has the kernel send the child SIGTERM when its parent exits; each child then stops
as it does on the launcher's own SIGTERM.  Elsewhere this does nothing, and the launcher's signal handlers are
what stop its children.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

_PR_SET_PDEATHSIG = 1
_PR_SET_NAME = 15
# Loaded before any fork: a child between fork and exec must not load libraries.
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform == "linux" else None


def die_with_parent(parent_pid: int) -> None:
    """In a forked child: be sent SIGTERM when ``parent_pid`` exits; exit now if it already has."""
    if _LIBC is None:
        return
    _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent_pid:  # the parent died before the line above: no one would stop this child
        os._exit(1)


def set_process_name(name: str) -> None:
    """What ``ps -e`` and ``top`` show for this process (15 bytes at most)."""
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_NAME, name[:15].encode())
