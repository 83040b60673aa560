"""Child processes of the launcher: started with our own packages first on the path, logged to files,
and always stopped, by PID, within the shutdown budget.  Robots are forked from one process that has imported
their code already (``launch/zygote.py``); the router, the clock and the dashboard are started as programs."""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from launch.parent_death import die_with_parent
from launch.zygote import ForkedProcess, Zygote
from swarm.cli import project_root

# Robots are forked where the kernel can stop them with their zygote (PR_SET_PDEATHSIG) and forking a process
# that has imported numpy and zenoh is safe; elsewhere each robot starts as a program of its own.
FORK_ROBOTS = sys.platform == "linux"


def child_env() -> dict[str, str]:
    """The environment of a child: this project's folder first on PYTHONPATH (so ROS 2's ``launch`` cannot
    shadow ours), unbuffered output so that a log shows the last line before a crash."""
    env = dict(os.environ)
    root = str(project_root())
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def stop_process(proc: subprocess.Popen[Any], sig: int = signal.SIGTERM, grace: float = 5.0) -> None:
    """Send ``sig`` (SIGTERM: a process of this project stops its own children in order) and wait up to
    ``grace`` s; SIGKILL it if it is still there."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(sig)
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@dataclass
class Child:
    name: str
    proc: subprocess.Popen[bytes] | ForkedProcess
    log_path: Path
    log: IO[bytes]

    def tail(self, lines: int = 5) -> str:
        try:
            self.log.flush()
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])


class Children:
    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.items: list[Child] = []
        self.zygote: Zygote | None = None

    def start(self, name: str, module: str, args: Sequence[str]) -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{name}.log"
        log = log_path.open("wb")
        proc: subprocess.Popen[bytes] | ForkedProcess
        if module == "agents" and FORK_ROBOTS:
            if self.zygote is None:
                self.zygote = Zygote(self.log_dir / "zygote.log", child_env())
            proc = self.zygote.spawn(args, log_path, child_env())
        else:
            proc = subprocess.Popen(
                [sys.executable, "-m", module, *args], stdout=log, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, env=child_env(),
                start_new_session=True,  # Ctrl-C reaches only the launcher, which stops them in order
                # SIGKILL: a router, clock or dashboard keeps nothing to save, and a SIGTERM may never be handled
                # (its main thread blocked in a Zenoh call whose router died at the same moment).
                preexec_fn=functools.partial(die_with_parent, os.getpid(), signal.SIGKILL),
            )
        child = Child(name, proc, log_path, log)
        self.items.append(child)
        return child

    def wait_for_line(self, child: Child, text: str, timeout: float,
                      given_up: Callable[[], bool] = lambda: False) -> bool:
        """Whether ``child`` wrote ``text`` within ``timeout`` s (False as soon as it exits or ``given_up()``)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end and not given_up():
            if text in child.log_path.read_text(errors="replace"):
                return True
            if child.proc.poll() is not None:
                return False
            time.sleep(0.02)
        return False

    def stop(self, children: Sequence[Child] | None = None, budget: float = 1.5) -> None:
        """SIGTERM each, wait within the budget, then SIGKILL whatever is left."""
        targets = [c for c in (children if children is not None else self.items) if c.proc.poll() is None]
        for c in targets:
            try:
                c.proc.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
        end = time.monotonic() + budget
        for c in targets:
            try:
                c.proc.wait(timeout=max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()
        for c in children if children is not None else self.items:
            c.log.close()
        if children is None and self.zygote is not None:
            self.zygote.close()
            self.zygote = None

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self.items)
