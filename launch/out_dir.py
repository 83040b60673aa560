"""The run folder of ``--out DIR``: made (or refused) before any work, so a bad one costs nothing; and the
staging of results that replace an earlier run's only once they are whole."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

# What a run writes into its --out folder (the figures with --plot): all of an earlier run's go before a new run
# starts, so that the folder never mixes two runs.
RESULTS = ("trajectory.csv", "summary.json", "fig3.png", "fig4.png", "fig5.png", "fig6.png")


class OutDirError(Exception):
    """``--out DIR`` cannot be used; the message is one line naming the folder."""


def prepare(path: Path, stale: Sequence[str] = RESULTS) -> Path:
    """Make the folder and remove the results of an earlier run in it (a failed run must not leave the last
    run's trajectory.csv, summary.json or figures looking like its own)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        if not os.access(path, os.W_OK | os.X_OK):
            raise PermissionError(13, "Permission denied")
        for name in stale:
            (path / name).unlink(missing_ok=True)
    except OSError as exc:
        # mkdir says "File exists" of a file in the folder's place, as if the folder were there already.
        blocker = _not_a_folder(path) if isinstance(exc, FileExistsError | NotADirectoryError) else None
        if blocker is not None:
            where = f" {blocker[0]}" if blocker[0] != path else ""
            raise OutDirError(f"--out {path}:{where} {blocker[1]}") from None
        where = f" {exc.filename}:" if exc.filename and Path(exc.filename) != path else ""
        raise OutDirError(f"--out {path}:{where} {exc.strerror or exc}") from None
    return path


def output_file_problem(path: Path, option: str) -> str | None:
    """Why a file cannot be written at ``path`` (``option`` names it), checked before minutes of work; or None."""
    folder = path.parent
    if path.is_dir():
        return f"{option} {path}: is a folder, not a file"
    if not folder.is_dir():
        return f"{option} {path}: no folder {folder} to write it in"
    if not os.access(folder, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        return f"{option} {path}: not writable"
    return None


def missing_folders(path: Path) -> list[Path]:
    """``path`` and the folders above it that are not there yet, deepest first: what ``prepare`` will make."""
    return [p for p in (path, *path.parents) if not p.exists()]


def unmake(folders: Sequence[Path]) -> None:
    """Remove the folders ``prepare`` made for a run refused before it wrote anything, deepest first (one that
    something else has put a file in meanwhile stays, and so do those above it)."""
    for p in folders:
        try:
            p.rmdir()
        except OSError:
            return


def _not_a_folder(path: Path) -> tuple[Path, str] | None:
    """The nearest of ``path`` and the folders above it that is there but is no folder, and what it is."""
    for p in (path, *path.parents):
        if p.is_dir():
            return None
        if p.is_file():
            return p, "is a file, not a folder"
        if p.is_symlink():
            return p, "is a link to nothing, not a folder"
        if p.exists():
            return p, "is not a folder"
    return None


OWNER_FILE = ".launcher"  # in a temporary run folder or a staging one: "PID START" of the process that made it
STAGING_PREFIX = ".swarm-writing-"


def _start_time(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (/proc/PID/stat field 22), None if it is gone: with
    the PID it names one process, whatever PID reuse does later."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rpartition(")")[2].split()[19]


def _mark_as_mine(folder: Path) -> None:
    (folder / OWNER_FILE).write_text(f"{os.getpid()} {_start_time(os.getpid())}\n")


def _remove_abandoned(folders: Iterable[Path]) -> None:
    """Remove the marked folders whose maker is gone (killed before it could remove them itself)."""
    abandoned = []
    for d in folders:
        try:
            pid, start = (d / OWNER_FILE).read_text().split()
            if d.is_dir() and d.stat().st_uid == os.getuid() and _start_time(int(pid)) != start:
                abandoned.append(d)
        except (OSError, ValueError):
            continue  # not one of these folders, or not ours
    for d in abandoned:
        shutil.rmtree(d, ignore_errors=True)


# Stopping a run from outside (`timeout`, a job scheduler, a closed terminal) is as much the user's as Ctrl-C; at
# their default these end the process where it is, leaving a half-written file in the staging folder.
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class Stopped(BaseException):
    """A stop signal raised where the run is, as Python raises KeyboardInterrupt on Ctrl-C, so that the same
    ``finally`` blocks run. Not an ``Exception``: no handler of a command's own errors must take it for one."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _stop(signum: int) -> BaseException:
    """What a stop signal raises: KeyboardInterrupt for Ctrl-C, as Python does, Stopped for the others."""
    return KeyboardInterrupt() if signum == signal.SIGINT else Stopped(signum)


class _StopSignals:
    """Within it, SIGTERM and SIGHUP raise Stopped, and Ctrl-C KeyboardInterrupt, until ``hold()``, and after it
    wait for its end: a stop a moment later is better than results half moved into place, or a staging folder
    half removed. Only where they are at their default: nohup's ignored SIGHUP stays ignored, and ``swarm
    launch``'s handlers, which stop its run and then write its results, stay its own until that writing."""

    def __init__(self) -> None:
        self.held = False
        self.pending: list[int] = []
        self.old: dict[int, Any] = {}  # the handlers it replaced

    def __enter__(self) -> _StopSignals:
        if threading.current_thread() is threading.main_thread():  # (the only thread that may set handlers)
            defaults = {sig: signal.SIG_DFL for sig in STOP_SIGNALS} | {signal.SIGINT: signal.default_int_handler}
            self.old = {sig: signal.signal(sig, self._on_signal) for sig, default in defaults.items()
                        if signal.getsignal(sig) == default}
        return self

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if not self.held:
            raise _stop(signum)
        self.pending.append(signum)

    def hold(self) -> None:
        self.held = True

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        for sig, handler in self.old.items():
            signal.signal(sig, handler)
        if self.pending and kind is None:
            raise _stop(self.pending[0])


@contextlib.contextmanager
def staged_results(out: Path, results: Sequence[str] = RESULTS) -> Iterator[Path]:
    """A new folder inside ``out`` to write a run's results into. When the block ends normally, what was written
    replaces the earlier run's results (all of them go, so the folder never mixes two runs); on an error, Ctrl-C,
    SIGTERM or SIGHUP the staging folder goes and the earlier results stay as they were, so a run that fails or
    is stopped half-way loses nothing and leaves no file cut short."""
    _remove_abandoned(out.glob(f"{STAGING_PREFIX}*"))
    try:
        stage = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
        _mark_as_mine(stage)
    except OSError as exc:
        raise OutDirError(f"--out {out}: {exc.strerror or exc}") from None
    with _StopSignals() as signals:
        try:
            yield stage
            signals.hold()
            written = [name for name in results if (stage / name).exists()]
            if written:  # a run that wrote nothing (no tick to write) replaces nothing
                for name in results:
                    if name not in written:
                        (out / name).unlink(missing_ok=True)
                for name in written:
                    os.replace(stage / name, out / name)
        finally:
            signals.hold()
            shutil.rmtree(stage, ignore_errors=True)


def temporary_run_dir(name: str) -> Path:
    """A new run folder in the temporary directory (``swarm launch`` without --out), marked as this process's,
    after removing the ones whose launcher was killed before it could (they may hold a secure run's logins)."""
    _remove_abandoned(Path(tempfile.gettempdir()).glob("swarm-*"))
    path = Path(tempfile.mkdtemp(prefix=f"swarm-{name}-"))
    _mark_as_mine(path)
    return path
