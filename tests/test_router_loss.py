"""A Zenoh router that goes away mid-run, and comes back or not: every process that loses it says so, once, and
the run's outcome says it too."""

from __future__ import annotations

import json
import os
import re
import signal
import sys
from pathlib import Path

import pytest

from tests.procs import (  # noqa: F401 - the fixture cleans up
    descendants_of,
    free_port,
    remove_run_folder,
    running,
    swarm_cmd,
    wait_for,
)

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


def rows_of(record: Path) -> int:
    try:
        return len(record.read_text().splitlines())
    except OSError:
        return 0


def test_a_launch_whose_router_goes_away_and_comes_back_says_so_and_counts_as_failed(tmp_path: Path) -> None:
    """The router a launch joined (--connect) was killed at ~3 s and started again: the table showed every robot
    "dead" and froze, no line named the router, and the launch exited 0 with "failed": []. Now one line says it went
    and one that it is back, the table recovers, and the run exits 1 with the router in "failed"."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router_cmd = [sys.executable, "-m", "launch.router", "--listen", ep]
    out, log = tmp_path / "run", tmp_path / "launch.log"
    with running(router_cmd, tmp_path / "router.log") as router:
        assert wait_for(lambda: "router ready" in (tmp_path / "router.log").read_text(), 20)
        with running(swarm_cmd("launch", "paper", "--connect", ep, "--no-dashboard", "--duration", "12", "--out",
                               str(out)), log) as proc:
            assert wait_for(lambda: rows_of(out / "robots" / "m.csv") > 300, 30), log.read_text()
            router.kill()
            router.wait()
            assert wait_for(lambda: f"the Zenoh router at {ep} went away at t = " in log.read_text(), 5), \
                log.read_text()
            with running(router_cmd, tmp_path / "router2.log"):
                assert wait_for(lambda: f"the Zenoh router at {ep} is back at t = " in log.read_text(), 20), \
                    log.read_text()
                assert proc.wait(timeout=60) == 1, log.read_text()
    text = log.read_text()
    assert re.search(rf"the Zenoh router at {ep} went away at t = \d\.\d s: robots cannot hear each other until it "
                     r"is back\n", text), text
    assert "dead" not in text and "no router" not in text.split("swarm paper (realtime)")[-1], text
    assert "warning: no Zenoh router from t = " in text, text
    summary = json.loads((out / "summary.json").read_text())
    [outage] = summary["router_outages"]
    assert summary["failed"] == ["router"] and summary["complete"], summary
    assert 2.5 < outage["lost_at"] < outage["back_at"] <= 12.0, outage


def test_a_lockstep_launch_whose_own_router_is_killed_ends_and_counts_as_failed(tmp_path: Path) -> None:
    """Its own router SIGKILLed, a lockstep launch waited for ever (its clock's end reached no robot), every robot
    shown "dead". Now it names the router and the signal, shows the robots as "no router", stops them once the
    clock has ended, and exits 1 with a summary that says the run stopped early and failed."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    out, log = tmp_path / "run", tmp_path / "launch.log"
    with running(swarm_cmd("launch", "paper", "--clock", "lockstep", "--listen", ep, "--no-dashboard", "--duration",
                           "300", "--out", str(out)), log) as proc:
        assert wait_for(lambda: rows_of(out / "robots" / "m.csv") > 1000, 30), log.read_text()
        [router] = [pid for pid in descendants_of(proc.pid)
                    if b"launch.router" in Path(f"/proc/{pid}/cmdline").read_bytes()]
        os.kill(router, signal.SIGKILL)
        assert proc.wait(timeout=40) == 1, log.read_text()
    text = log.read_text()
    assert re.search(rf"the Zenoh router at {ep} was killed \(SIGKILL\) at t = \d+\.\d s: robots cannot hear each "
                     r"other for the rest of the run\n", text), text
    assert "and no robot heard it without the router: stopping them" in text, text
    table = text.split("swarm paper (lockstep)")[-1]
    assert table.count("no router") >= 3 and "dead" not in text, text
    summary = json.loads((out / "summary.json").read_text())
    [outage] = summary["router_outages"]
    assert summary["failed"] == ["router"] and not summary["complete"], summary
    assert outage["back_at"] is None and 0 < outage["lost_at"] < summary["recorded_until"], summary
