"""A Zenoh router that goes away mid-run, and comes back or not: every process that loses it says so, once, and
the run's outcome says it too."""

from __future__ import annotations

import json
import re
import signal
import sys
from pathlib import Path

import pytest

from tests.procs import free_port, remove_run_folder, running, wait_for  # noqa: F401 - the fixture cleans up

pytestmark = pytest.mark.slow


def test_a_robot_started_by_hand_says_when_it_loses_its_router_and_when_it_is_back(tmp_path: Path) -> None:
    """A router that went away mid-run left a robot started by hand ticking without a word, deaf and unheard; it
    now says so in one line, and in one more once Zenoh has reconnected it to the router started again."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router_cmd = [sys.executable, "-m", "launch.router", "--listen", ep]
    log = tmp_path / "m.log"
    with running(router_cmd, tmp_path / "router.log") as router:
        assert wait_for(lambda: "router ready" in (tmp_path / "router.log").read_text(), 20)
        with running([sys.executable, "-m", "launch.clock", "--swarm", "paper", "--dt", "0.01", "--ticks", "3000",
                      "--expect", "m", "--connect", ep], tmp_path / "clock.log"), \
                running([sys.executable, "-m", "agents", "paper", "--id", "m", "--connect", ep, "--duration", "30",
                         "--out", str(tmp_path / "hand")], log) as robot:
            record = tmp_path / "hand" / "m.csv"
            assert wait_for(lambda: record.exists() and record.stat().st_size > 0, 30), log.read_text()
            router.kill()
            router.wait()
            assert wait_for(lambda: "robot m: lost its Zenoh router" in log.read_text(), 5), log.read_text()
            with running(router_cmd, tmp_path / "router2.log"):
                assert wait_for(lambda: f"{ep} is back" in log.read_text(), 20), log.read_text()
                robot.send_signal(signal.SIGTERM)
                assert robot.wait(timeout=15) == 0, log.read_text()
    lines = log.read_text().splitlines()
    lost = [ln for ln in lines if "router" in ln]
    assert len(lost) == 2, lines
    assert re.fullmatch(rf"robot m: lost its Zenoh router at {ep} at t = \d+\.\d\d s: it hears no parent, clock or "
                        "command, and nobody hears it, until the router is back", lost[0]), lost
    assert re.fullmatch(rf"robot m: the Zenoh router at {ep} is back at t = \d+\.\d\d s, after \d+\.\d s without "
                        "it", lost[1]), lost
    [(went, back)] = json.loads((tmp_path / "hand" / "m.json").read_text())["router_outages"]
    assert 0 < went < back
