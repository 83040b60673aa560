"""Child processes of the launcher: started with our own packages first on the path, logged to files,
and always stopped, by PID, within the shutdown budget.  Robots are forked from one process that has imported
their code already (``launch/zygote.py``); the router, the clock and the dashboard are started as programs."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from swarm.cli import project_root

SPAWN_TIMEOUT = 30.0  # s for the zygote to answer a spawn (it forks in milliseconds; a busy machine is slower)


def child_env() -> dict[str, str]:
    """The environment of a child: this project's folder first on PYTHONPATH (so ROS 2's ``launch`` cannot
    shadow ours), unbuffered output so that a log shows the last line before a crash."""
    env = dict(os.environ)
    root = str(project_root())
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


class ZygoteError(RuntimeError):
    """The zygote could not start a robot, or is gone."""


class Zygote:
    """The launcher's end of ``launch/zygote.py``: asks it for robots and learns how each one ends."""

    def __init__(self, log_dir: Path) -> None:
        self.log = (log_dir / "zygote.log").open("wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "launch.zygote"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.log, env=child_env(),
                                     start_new_session=True)
        self.cond = threading.Condition()
        self.pids: dict[int, int | str] = {}  # robot number -> pid, or why it could not start
        self.exits: dict[int, int] = {}  # robot number -> exit code
        self.count = 0
        self.reader = threading.Thread(target=self._read, name="zygote reader", daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            with self.cond:
                if "spawned" in msg:
                    self.pids[int(msg["spawned"])] = int(msg["pid"])
                elif "exited" in msg:
                    self.exits[int(msg["exited"])] = int(msg["rc"])
                elif "failed" in msg:
                    self.pids[int(msg["failed"])] = str(msg.get("detail", "failed"))
                self.cond.notify_all()
        with self.cond:  # the zygote is gone: so are the robots it had (the kernel sends them SIGTERM)
            for n in self.pids:
                self.exits.setdefault(n, -signal.SIGTERM)
            self.cond.notify_all()

    def _say(self, **msg: Any) -> None:
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write((json.dumps(msg) + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, ValueError) as exc:
            raise ZygoteError(f"the robots' zygote is gone (see {self.log.name})") from exc

    def spawn(self, argv: Sequence[str], log_path: Path) -> ForkedProcess:
        with self.cond:
            self.count += 1
            n = self.count
        self._say(spawn=n, argv=list(argv), env=child_env(), cwd=os.getcwd(), log=str(log_path))
        end = time.monotonic() + SPAWN_TIMEOUT
        with self.cond:
            while n not in self.pids and self.proc.poll() is None and time.monotonic() < end:
                self.cond.wait(0.1)
            pid = self.pids.get(n)
        if not isinstance(pid, int):
            raise ZygoteError(f"the robots' zygote could not start one: {pid or 'no answer'} (see {self.log.name})")
        return ForkedProcess(self, n, pid, list(argv))

    def send_signal(self, n: int, sig: int) -> None:
        self._say(signal=n, sig=int(sig))

    def close(self, timeout: float = 5.0) -> None:
        """No more robots: the zygote stops any still running and exits."""
        if self.proc.stdin is not None:
            try:
                self.proc.stdin.close()
            except BrokenPipeError:
                pass
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.reader.join(timeout=1.0)
        self.log.close()


class ForkedProcess:
    """A robot forked by the zygote, with what the launcher uses of ``subprocess.Popen``; its signals go through
    the zygote, which sends them only while the robot is not reaped (its PID is still its own)."""

    def __init__(self, zygote: Zygote, n: int, pid: int, args: list[str]) -> None:
        self.zygote, self.n, self.pid, self.args = zygote, n, pid, args
        self.returncode: int | None = None

    def poll(self) -> int | None:
        with self.zygote.cond:
            self.returncode = self.zygote.exits.get(self.n)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        with self.zygote.cond:
            while self.n not in self.zygote.exits:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    raise subprocess.TimeoutExpired(["python", "-m", "agents", *self.args], timeout or 0.0)
                self.zygote.cond.wait(left)
            self.returncode = self.zygote.exits[self.n]
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            # A zygote gone meanwhile has had the kernel send its robots SIGTERM: nothing left to send it through.
            with contextlib.suppress(ZygoteError):
                self.zygote.send_signal(self.n, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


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
        if module == "agents":
            if self.zygote is None:
                self.zygote = Zygote(self.log_dir)
            proc = self.zygote.spawn(args, log_path)
        else:
            proc = subprocess.Popen(
                [sys.executable, "-m", module, *args], stdout=log, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, env=child_env(),
                start_new_session=True,  # Ctrl-C reaches only the launcher, which stops them in order
            )
        child = Child(name, proc, log_path, log)
        self.items.append(child)
        return child

    def wait_for_line(self, child: Child, text: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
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
