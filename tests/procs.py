"""Helpers for tests that start real processes: free ports, process trees, and cleanup that always runs."""

from __future__ import annotations

import contextlib
import itertools
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RUN_MARK = "SWARM_TEST_RUN"
_RUNS = itertools.count()


PORTS_VAR = "SWARM_TEST_PORTS"  # "LOW-HIGH": the ports a test may listen on, where a machine allows only some


def free_port() -> int:
    """A loopback TCP port nothing listens on: any the kernel picks, or one of SWARM_TEST_PORTS if it is set."""
    span = os.environ.get(PORTS_VAR, "")
    if not span:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            return int(s.getsockname()[1])
    low, _, high = span.partition("-")
    ports = list(range(int(low), int(high or low) + 1))
    random.shuffle(ports)  # two test runs side by side seldom try the same port first
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError(f"{PORTS_VAR}={span}: every port is in use")


def port_in_use(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def children_of(pid: int) -> list[int]:
    """Every live process whose parent is pid (read from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.append(int(entry.name))
    return out


def descendants_of(pid: int) -> list[int]:
    """Every live process below pid: its children, theirs (the robots the launcher's zygote forks), and so on."""
    out, frontier = [], [pid]
    while frontier:
        kids = children_of(frontier.pop())
        out.extend(kids)
        frontier.extend(kids)
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + (os.pathsep + e["PYTHONPATH"] if e.get("PYTHONPATH") else "")
    e["PYTHONUNBUFFERED"] = "1"
    return e


def swarm_cmd(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from swarm.cli import main; sys.exit(main())", *args]


def _as_from_a_terminal() -> None:
    """In the child before it runs: Ctrl-C (SIGINT) at its default, as a command typed in a terminal has it.  A
    test run started in the background by a non-interactive shell (`.ci/run &`) inherits SIGINT ignored, and so
    would every process it starts: Python then leaves it ignored, and a test's Ctrl-C would go unheard."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@contextlib.contextmanager
def running(cmd: list[str], log: Path, extra_env: dict[str, str] | None = None) -> Iterator[subprocess.Popen[bytes]]:
    """Start cmd (with ``extra_env`` added to its environment); on exit stop it and every child it started,
    whatever happened."""
    f = log.open("wb")
    # Every process below it inherits the mark, also one orphaned when its parent died (reparented to init, so no
    # longer a descendant): the cleanup finds them all by it.
    mark = f"{os.getpid()}-{next(_RUNS)}"
    proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            env={**env(), **(extra_env or {}), RUN_MARK: mark}, cwd=ROOT,
                            preexec_fn=_as_from_a_terminal)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        # Found by the mark after the wait, not by PIDs noted before it: by now such a PID may be another's.
        for pid in marked(mark):
            if alive(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        f.close()


def marked(mark: str) -> list[int]:
    """Every live process whose environment carries RUN_MARK=mark."""
    needle = f"{RUN_MARK}={mark}".encode()
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if needle in (entry / "environ").read_bytes().split(b"\0"):
                out.append(int(entry.name))
        except OSError:
            continue
    return out


def wait_for(pred, timeout: float, step: float = 0.1) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


@pytest.fixture(autouse=True)
def remove_run_folder(tmp_path: Path) -> Iterator[None]:
    """The run's folder (its secrets, records and logs) goes after the test, pass or fail; a test module
    that imports this fixture gets it for every test."""
    try:
        yield
    finally:
        shutil.rmtree(tmp_path, ignore_errors=True)


_STOPPED_WHILE_WRITING = """
import os, signal, sys, time
from pathlib import Path
import {module} as patched

def stopped(*args, **kwargs):
    into = next(a for a in args if isinstance(a, Path))  # the staged file, or the staging folder
    (into / "trajectory.csv" if into.is_dir() else into).write_text("t,robot\\n0.0,m")  # half a file
    os.kill(os.getpid(), {sig})
    time.sleep(2)  # where a signal handled by raising leaves it at once

patched.{func} = stopped
from swarm.cli import main
sys.exit(main(sys.argv[1:]))
"""


def stopped_while_writing(module: str, func: str, sig: int, argv: list[str],
                          ignored: bool = False) -> subprocess.CompletedProcess[str]:
    """Run ``swarm *argv`` with ``module.func``, which writes its results, replaced by one that writes half a file
    and then gets ``sig``: at its default, as a command typed in a terminal has it, or ignored (as under nohup)."""

    def dispositions() -> None:
        signal.signal(sig, signal.SIG_IGN if ignored else signal.SIG_DFL)

    script = _STOPPED_WHILE_WRITING.format(module=module, func=func, sig=int(sig))
    return subprocess.run([sys.executable, "-c", script, *argv], capture_output=True, text=True, timeout=120,
                          env=env(), cwd=ROOT, preexec_fn=dispositions)
