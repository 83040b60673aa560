"""The run folder of ``--out DIR``: made (or refused) before any work, so a bad one costs nothing."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

RESULTS = ("trajectory.csv", "summary.json")


class OutDirError(Exception):
    """``--out DIR`` cannot be used; the message is one line naming the folder."""


def prepare(path: Path, stale: Sequence[str] = RESULTS) -> Path:
    """Make the folder and remove the results of an earlier run in it (a failed run must not leave the last
    run's trajectory.csv and summary.json looking like its own)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        if not os.access(path, os.W_OK | os.X_OK):
            raise PermissionError(13, "Permission denied")
        for name in stale:
            (path / name).unlink(missing_ok=True)
    except OSError as exc:
        where = f" {exc.filename}:" if exc.filename and Path(exc.filename) != path else ""
        raise OutDirError(f"--out {path}:{where} {exc.strerror or exc}") from None
    return path
