"""``python -m launch.zygote``: the process that the launcher's robots are forked from, and (``Zygote``,
``ForkedProcess``) the launcher's end of it.

Every robot process imports the same code (the core, numpy, msgpack, argparse, ...): ~0.3 s of wall time and
~0.4 s of CPU each, most of a robot's start-up, and 100 robots want 40 s of CPU for it on a 2-core machine.
The zygote imports that code once and forks each robot from itself: a robot is still its own OS process (its
own PID, session, log and Zenoh session, opened after the fork), started in milliseconds, and its imported
modules are shared copy-on-write.  Nothing here opens a Zenoh session or starts a thread before a fork: a
process forked while other threads run keeps only the forking one, and whatever they held.

It speaks JSON lines.  On stdin, from the launcher: ``{"spawn": N, "argv": [...], "env": {...}, "cwd": DIR,
"log": FILE}`` (robot number N, the arguments of ``python -m agents``, its output appended to FILE) and
``{"signal": N, "sig": S}``.  On stdout, to it: ``{"spawned": N, "pid": P}``, ``{"exited": N, "rc": R}`` (the
exit code, negative for a signal, as ``subprocess`` gives it) and ``{"failed": N, "detail": "..."}``.  A
signal goes only to a robot not yet reaped, so it can never reach a process that has taken over a PID.  On
end of input (the launcher is done, or gone) the robots still running are stopped: SIGTERM, then SIGKILL
after ``STOP_BUDGET`` seconds; and a robot whose zygote dies is sent SIGTERM by the kernel.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import selectors
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from launch.parent_death import die_with_parent, set_process_name

STOP_BUDGET = 2.0
SPAWN_TIMEOUT = 30.0  # s for the zygote to answer a spawn (it forks in milliseconds; a busy machine is slower)


def _preload() -> Any:
    """Import what a robot imports (``agents.__main__`` and the modules its ``main`` imports on call)."""
    os.environ.setdefault("SWARM_JIT", "0")  # no import here runs a kernel; should one, interpreted, as a robot
    os.environ["OPENBLAS_NUM_THREADS"] = "1"  # else numpy's import starts a thread, and the zygote must have none
    # zenoh: the module only (no session, no runtime, no thread); the rest: what agents.__main__.main imports
    for name in ("zenoh", "agents.node", "launch.security", "launch.zenoh_config", "swarm.options"):
        importlib.import_module(name)
    robot = importlib.import_module("agents.__main__")
    return robot


def _robot(robot: Any, req: dict[str, Any], zygote_fds: set[int]) -> int:
    """In the forked child: become the robot of ``req`` and run it; returns its exit code."""
    os.setsid()  # Ctrl-C at the terminal reaches only the launcher, which stops the robots in order
    die_with_parent(req["zygote"])
    argv = list(req["argv"])
    rid = argv[argv.index("--id") + 1] if "--id" in argv[:-1] else "?"
    set_process_name(f"robot {rid}")
    signal.set_wakeup_fd(-1)
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    for fd in zygote_fds:  # the zygote's own pipes and selector: not the robot's
        os.close(fd)
    log = os.open(req["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(log)
    os.close(devnull)
    os.environ.clear()
    os.environ.update(req["env"])
    os.chdir(req["cwd"])
    try:
        rc = robot.main(argv)
    except SystemExit as exc:  # argparse's errors and --help
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # the robot's crash goes to its log, as an interpreter's would
        traceback.print_exc()
        rc = 1
    return int(rc)


class _Server:
    """The zygote process's loop: requests in, forks and exits out."""

    def __init__(self, robot: Any) -> None:
        self.robot = robot
        self.pid = os.getpid()
        self.robots: dict[int, int] = {}  # pid -> robot number, until reaped
        self.out: TextIO | None = sys.stdout
        self.wake_r, self.wake_w = os.pipe()
        os.set_blocking(self.wake_w, False)
        signal.set_wakeup_fd(self.wake_w)
        signal.signal(signal.SIGCHLD, lambda signum, frame: None)  # a handler, so that SIGCHLD wakes select
        self.sel = selectors.DefaultSelector()
        self.sel.register(0, selectors.EVENT_READ)
        self.sel.register(self.wake_r, selectors.EVENT_READ)

    def say(self, **msg: Any) -> None:
        if self.out is None:
            return
        try:
            self.out.write(json.dumps(msg) + "\n")
            self.out.flush()
        except OSError:  # the launcher is gone: nobody to tell, but its robots must still be stopped
            self.out = None
            with contextlib.suppress(OSError):  # and what is left in the buffer must not fail the exit
                os.dup2(os.open(os.devnull, os.O_WRONLY), 1)

    def spawn(self, req: dict[str, Any]) -> None:
        n = int(req["spawn"])
        try:
            pid = os.fork()
        except OSError as exc:
            self.say(failed=n, detail=f"fork: {exc.strerror or exc}")
            return
        if pid == 0:
            rc = 1
            try:
                rc = _robot(self.robot, {**req, "zygote": self.pid}, {self.wake_r, self.wake_w, self.sel.fileno()})
            finally:
                for stream in (sys.stdout, sys.stderr):
                    try:
                        stream.flush()
                    except Exception:  # exiting either way
                        pass
                os._exit(rc & 0xFF if rc >= 0 else 1)
        self.robots[pid] = n
        self.say(spawned=n, pid=pid)

    def send(self, n: int, sig: int) -> None:
        for pid, m in self.robots.items():
            if m == n:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, sig)

    def reap(self, block: bool = False) -> None:
        """Report each robot that has exited; with ``block``, wait until every one has."""
        while self.robots:
            try:
                pid, status = os.waitpid(-1, 0 if block else os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            n = self.robots.pop(pid, None)
            if n is not None:
                self.say(exited=n, rc=os.waitstatus_to_exitcode(status))

    def handle(self, line: bytes) -> None:
        try:
            req = json.loads(line)
            if "spawn" in req:
                self.spawn(req)
            elif "signal" in req:
                self.send(int(req["signal"]), int(req["sig"]))
        except (ValueError, KeyError, TypeError) as exc:
            print(f"zygote: bad request {line[:200]!r}: {exc}", file=sys.stderr, flush=True)

    def run(self) -> int:
        buf = b""
        open_input = True
        while open_input:
            for key, _ in self.sel.select(timeout=1.0):
                if key.fd == self.wake_r:
                    os.read(self.wake_r, 4096)
                    continue
                data = os.read(0, 65536)
                if not data:
                    open_input = False
                    self.sel.unregister(0)
                    break
                buf += data
                *lines, buf = buf.split(b"\n")
                for line in lines:
                    if line.strip():
                        self.handle(line)
            self.reap()
        self.stop_all()
        return 0

    def stop_all(self) -> None:
        for sig in (signal.SIGTERM, signal.SIGKILL):  # SIGKILL for any robot not gone within STOP_BUDGET
            for pid in self.robots:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, sig)
            end = time.monotonic() + STOP_BUDGET
            while self.robots and time.monotonic() < end:
                self.reap()
                time.sleep(0.02)
        self.reap(block=True)


# --- the launcher's end ----------------------------------------------------------------------------------


class ZygoteError(RuntimeError):
    """The zygote could not start a robot, or is gone."""


class Zygote:
    """The launcher's end of ``launch/zygote.py``: asks it for robots and learns how each one ends."""

    def __init__(self, log_path: Path, env: dict[str, str]) -> None:
        self.log = log_path.open("wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "launch.zygote"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.log, env=env,
                                     start_new_session=True)  # Ctrl-C at the terminal reaches only the launcher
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

    def spawn(self, argv: Sequence[str], log_path: Path, env: dict[str, str]) -> ForkedProcess:
        """A robot running ``python -m agents ARGV`` with this environment, its output appended to log_path."""
        with self.cond:
            self.count += 1
            n = self.count
        self._say(spawn=n, argv=list(argv), env=env, cwd=os.getcwd(), log=str(log_path))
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


def main() -> int:
    robot = _preload()
    return _Server(robot).run()


if __name__ == "__main__":
    sys.exit(main())
