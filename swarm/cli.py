"""Entry point of the ``swarm`` console script.

The shells live in the top-level packages ``launch``, ``agents`` and ``web`` beside ``swarm``.  ROS 2
installs a Python package called ``launch`` too, and its setup puts it on PYTHONPATH ahead of
site-packages; so before importing the shells this puts the folder that holds *this* ``swarm`` first on
``sys.path`` and forgets any foreign module of the same names (tests/test_packaging.py shows it).
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path

SHELLS = ("launch", "agents", "web")


def project_root() -> Path:
    """The folder that holds the ``swarm`` package and its sibling shells."""
    return Path(__file__).resolve().parent.parent


def prefer_own_shells() -> None:
    root = str(project_root())
    if sys.path[:1] != [root]:
        sys.path.insert(0, root)
    for name in SHELLS:
        mod = sys.modules.get(name)
        if mod is not None and not str(getattr(mod, "__file__", "") or "").startswith(root):
            for key in [k for k in sys.modules if k == name or k.startswith(name + ".")]:
                del sys.modules[key]


def main(argv: list[str] | None = None) -> int:
    # Importing the shells takes a few tenths of a second (more on a fresh checkout, compiling them), before any
    # command installs its own signal handlers.  A Ctrl-C there is the user's: it is held until the imports are
    # done, since raised inside a library's import it can come out as that library's ImportError traceback
    # (numpy's, seen here) or leave its half-started threads behind.
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        prefer_own_shells()
        from launch.cli import main as run
    finally:
        signal.signal(signal.SIGINT, previous)
    try:
        if held:
            raise KeyboardInterrupt
        return int(run(argv))
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130
    except MemoryError:  # what the commands' own estimates (swarm sim's) did not foresee
        print("swarm: out of memory: try a smaller run (fewer robots or recorded ticks)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
