"""Entry point of the ``swarm`` console script.

The shells live in the top-level packages ``launch``, ``agents`` and ``web`` beside ``swarm``.  ROS 2
installs a Python package called ``launch`` too, and its setup puts it on PYTHONPATH ahead of
site-packages; so before importing the shells this puts the folder that holds *this* ``swarm`` first on
``sys.path`` and forgets any foreign module of the same names (tests/test_packaging.py shows it).
"""

from __future__ import annotations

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
    try:
        prefer_own_shells()
        # Importing the shells takes a few tenths of a second, before any command installs its own signal
        # handlers: a Ctrl-C in that window is the user's, not a crash.
        from launch.cli import main as run

        return int(run(argv))
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130
    except MemoryError:  # what the commands' own estimates (swarm sim's) did not foresee
        print("swarm: out of memory: try a smaller run (fewer robots or recorded ticks)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
