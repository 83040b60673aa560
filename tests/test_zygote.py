"""The robots' zygote (launch/zygote.py): each robot a process of its own, its exit code and log kept, its
signals delivered, and no robot outliving the zygote."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from launch.processes import child_env
from launch.zygote import ForkedProcess, Zygote
from tests.procs import alive, free_port, running, wait_for


@pytest.fixture
def router(tmp_path: Path) -> Iterator[str]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "router.log"
    with running([sys.executable, "-m", "launch.router", "--listen", ep], log):
        assert wait_for(lambda: "router ready" in log.read_text(), 20), log.read_text()
        yield ep


@pytest.fixture
def zygote(tmp_path: Path) -> Iterator[Zygote]:
    z = Zygote(tmp_path / "zygote.log", child_env())
    try:
        yield z
    finally:
        pids = [int(p) for p in z.pids.values() if isinstance(p, int)]
        z.close()
        for pid in pids:
            if alive(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


def waiting_robot(z: Zygote, ep: str, log: Path, rid: str = "s1") -> ForkedProcess:
    """A robot connected to the router and waiting for a swarm clock that does not come (for a minute)."""
    robot = z.spawn(["paper", "--id", rid, "--connect", ep], log, child_env())
    assert wait_for(lambda: robot.poll() is not None or "rx-0" in thread_names(robot.pid), 20)  # a link to it
    assert robot.poll() is None, log.read_text()
    return robot


def thread_names(pid: int) -> list[str]:
    names = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            names.append((task / "comm").read_text().strip())
    return names


def test_a_robot_runs_as_a_process_of_its_own_and_its_exit_code_and_output_come_back(
        zygote: Zygote, tmp_path: Path) -> None:
    ok = zygote.spawn(["--help"], tmp_path / "help.log", child_env())
    bad = zygote.spawn(["paper", "--id", "s9"], tmp_path / "bad.log", child_env())
    assert ok.wait(timeout=20) == 0
    assert bad.wait(timeout=20) == 2
    assert "usage: python -m agents" in (tmp_path / "help.log").read_text()
    assert '--id: "s9" is not a robot of paper' in (tmp_path / "bad.log").read_text()
    assert ok.pid != bad.pid and zygote.proc.pid not in (ok.pid, bad.pid)


def test_signals_reach_the_robot_and_it_is_named_for_ps(zygote: Zygote, router: str, tmp_path: Path) -> None:
    robot = waiting_robot(zygote, router, tmp_path / "s1.log")
    assert wait_for(lambda: "robot s1" in Path(f"/proc/{robot.pid}/comm").read_text(), 10)
    assert os.getsid(robot.pid) == robot.pid  # its own session: Ctrl-C at a terminal reaches only the launcher
    assert robot.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        robot.wait(timeout=0.3)
    robot.terminate()
    assert robot.wait(timeout=10) is not None
    assert not alive(robot.pid)
    robot.kill()  # after it is reaped: nothing is sent (its PID may belong to another process by now)


def test_closing_the_zygote_stops_its_robots(zygote: Zygote, router: str, tmp_path: Path) -> None:
    robots = [waiting_robot(zygote, router, tmp_path / f"{rid}.log", rid) for rid in ("s1", "s2")]
    t0 = time.monotonic()
    zygote.close()
    assert time.monotonic() - t0 < 5
    assert all(r.poll() is not None for r in robots)
    assert not any(alive(r.pid) for r in robots)


def test_a_robot_does_not_outlive_a_killed_zygote(zygote: Zygote, router: str, tmp_path: Path) -> None:
    robot = waiting_robot(zygote, router, tmp_path / "s1.log")
    zygote.proc.kill()
    zygote.proc.wait()
    assert wait_for(lambda: not alive(robot.pid), 10)  # the kernel's SIGTERM (PR_SET_PDEATHSIG)
    assert robot.wait(timeout=5) < 0  # what the launcher learns: gone
