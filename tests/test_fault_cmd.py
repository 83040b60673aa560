"""`swarm fault` against a running swarm: a fault on a real link is applied and takes effect; a link the other
way round, a robot or a swarm that does not exist, and a --clear with no swarm are refused in one line."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from launch.zenoh_config import client_config, open_session
from swarm.messages import Rejected, StatusMessage, decode_status, robot_of_key, status_key
from tests.procs import ROOT, env, free_port, running, swarm_cmd, wait_for

pytestmark = pytest.mark.slow


@dataclass
class Swarm:
    endpoint: str
    session: zenoh.Session
    status: dict[str, StatusMessage] = field(default_factory=dict)

    def on_status(self, sample: zenoh.Sample) -> None:
        rid = robot_of_key(str(sample.key_expr))
        msg = decode_status(sample.payload.to_bytes(), rid)
        if rid is not None and not isinstance(msg, Rejected):
            self.status[rid] = msg

    def followed(self, rid: str) -> tuple[float, float]:
        """The robot's parent's ticks it followed so far, and how many of them reached its controller."""
        c = self.status[rid].counters
        return c["parent_ticks"], c["parent_ticks_delivered"]

    def window_drop(self, rid: str, seconds: float) -> float:
        """The share of the parent's ticks lost over the next ``seconds``."""
        e0, d0 = self.followed(rid)
        time.sleep(seconds)
        e1, d1 = self.followed(rid)
        # The parent ran meanwhile (100 ticks a second), counted by statuses ~4 a second: 25 ticks apart either way.
        assert e1 - e0 > 50 * seconds, (rid, seconds, e0, e1)
        return 1.0 - (d1 - d0) / (e1 - e0)


@pytest.fixture(scope="module")
def swarm() -> Iterator[Swarm]:
    """The paper's swarm (m -> s1 -> s2) in real time, one for the whole module."""
    work = Path(tempfile.mkdtemp(prefix="swarm-fault-cmd-test-"))
    ep = f"tcp/127.0.0.1:{free_port()}"
    cmd = swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--duration", "40", "--listen", ep,
                    "--out", str(work / "run"))
    try:
        with running(cmd, work / "launch.log"):
            session = None
            deadline = time.monotonic() + 30
            while session is None:  # the launcher's router comes up first
                try:
                    session = open_session(client_config([ep]), "test")
                except ConnectionError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
            s = Swarm(ep, session)
            sub = session.declare_subscriber(status_key("paper", "*"), s.on_status)
            try:
                assert wait_for(lambda: {"m", "s1", "s2"} <= s.status.keys()
                                and s.status["s2"].counters.get("parent_ticks", 0) > 50, 40), (
                    (work / "launch.log").read_text())
                yield s
            finally:
                sub.undeclare()
                session.close()
    finally:
        shutil.rmtree(work, ignore_errors=True)


def fault(swarm: Swarm, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(swarm_cmd("fault", "--connect", swarm.endpoint, *args), capture_output=True, text=True,
                          timeout=30, env=env(), cwd=ROOT)


@pytest.mark.parametrize(
    ("args", "code", "line"),
    [
        (["s1->m:drop=0.3"], 2,
         'swarm fault: "s1->m" is not a link of the running swarm "paper" (m is the root; did you mean m->s1?)'),
        (["m->s2:drop=0.3"], 2,
         'swarm fault: "m->s2" is not a link of the running swarm "paper" (s2\'s parent is s1)'),
        (["m->s9:drop=0.3"], 2, 'swarm fault: "m->s9": "s9" is not a live robot of swarm "paper"'),
        (["--swarm", "nosuch", "m->s1:drop=0.3"], 3,
         'swarm fault: no robot of swarm "nosuch" is alive at {ep} (swarm paper there: --swarm NAME)'),
        (["--swarm", "nosuch", "*:drop=0.3"], 3,
         'swarm fault: no robot of swarm "nosuch" is alive at {ep} (swarm paper there: --swarm NAME)'),
        (["--swarm", "nosuch", "--clear"], 3,
         'swarm fault: no robot of swarm "nosuch" is alive at {ep} (swarm paper there: --swarm NAME)'),
        # A wildcard would reach every swarm on the router, this one included; an empty name is no Zenoh key.
        (["--swarm", "*", "*:drop=0.3"], 2, 'swarm fault: argument --swarm: "*" may not contain "/", "*", "$", "#", '
         '"?" or spaces (it is part of a Zenoh key) (see swarm fault --help)'),
        (["--swarm", "", "--clear"], 2,
         "swarm fault: argument --swarm: may not be empty (it is part of a Zenoh key) (see swarm fault --help)"),
    ],
)
def test_a_mistake_is_refused_in_one_line(swarm: Swarm, args: list[str], code: int, line: str) -> None:
    res = fault(swarm, *args)
    assert (res.returncode, res.stderr.strip(), res.stdout) == (code, line.format(ep=swarm.endpoint), ""), res


def test_a_fault_on_a_link_is_applied_and_a_clear_removes_it(swarm: Swarm) -> None:
    assert swarm.window_drop("s1", 1.0) < 0.05  # fault-free loopback
    res = fault(swarm, "m->s1:drop=0.5")
    assert (res.returncode, res.stdout, res.stderr) == (0, "applied m->s1:drop=0.5\n", ""), res
    time.sleep(0.3)  # the status in hand may predate the fault
    assert 0.3 < swarm.window_drop("s1", 2.0) < 0.7
    assert swarm.window_drop("s2", 1.0) < 0.05  # only m -> s1 was named
    res = fault(swarm, "--clear")
    assert (res.returncode, res.stdout, res.stderr) == (0, "cleared every fault\n", ""), res
    time.sleep(0.3)
    assert swarm.window_drop("s1", 1.0) < 0.05

