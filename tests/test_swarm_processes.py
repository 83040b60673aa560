"""The distributed swarm as a user runs it: real processes on loopback, a router, a clock, one robot each."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from swarm.record import read_trajectory
from tests.procs import ROOT, alive, descendants_of, env, free_port, port_in_use, running, swarm_cmd, wait_for

pytestmark = pytest.mark.slow


def run_swarm(*args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run(swarm_cmd(*args), capture_output=True, text=True, timeout=timeout, env=env(), cwd=ROOT)


def robot_pid(launcher: int, rid: str) -> int | None:
    """The PID of the launcher's robot ``rid`` (named ``robot <id>`` for ps), or None if it has none now."""
    for pid in descendants_of(launcher):
        with contextlib.suppress(OSError):
            if Path(f"/proc/{pid}/comm").read_text().strip() == f"robot {rid}":
                return pid
    return None


def sim(tmp: Path, *args: str) -> Path:
    out = tmp / "sim"
    res = run_swarm("sim", *args, "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    return out


def test_lockstep_run_reproduces_the_simulator(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "launch"
    res = run_swarm("launch", "paper", "--clock", "lockstep", "--no-dashboard", "--quiet", "--out", str(out),
                    "--listen", f"tcp/127.0.0.1:{port}", "--plot")
    assert res.returncode == 0, res.stderr
    assert all((out / f"fig{i}.png").stat().st_size > 10_000 for i in (3, 4, 5, 6))
    a = read_trajectory(out / "trajectory.csv")
    b = read_trajectory(sim(tmp_path, "paper") / "trajectory.csv")
    assert a.ids == b.ids and np.array_equal(a.t, b.t)
    assert np.array_equal(np.isnan(a.values), np.isnan(b.values))
    assert np.nanmax(np.abs(a.values - b.values)) <= 1e-9
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["counters"]) == {"m", "s1", "s2"}
    # Its last tick (7999) needs the parent's 7998; the parent's 7999 may land after the child is done.
    assert summary["counters"]["s1"]["delivered"] >= 7999
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header == "t,robot,x,y,theta,v,omega,e1,e2,e3,obs_x,obs_y,obs_theta"


def test_realtime_at_50_hz_ends_as_close_to_the_formation_as_the_simulator(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "launch"
    opts = ("--dt", "0.02", "--duration", "30")
    res = run_swarm("launch", "paper", *opts, "--no-dashboard", "--quiet", "--out", str(out),
                    "--listen", f"tcp/127.0.0.1:{port}")
    assert res.returncode == 0, res.stderr
    got = json.loads((out / "summary.json").read_text())
    want = json.loads((sim(tmp_path, "paper", *opts) / "summary.json").read_text())
    for rid in ("m", "s1", "s2"):  # (in 30 s s1 reaches ~3e-5 and s2 ~1.3e-3: a fixed tolerance would hide them)
        g, w = got["robots"][rid]["final_e12"], want["robots"][rid]["final_e12"]
        assert abs(g - w) < 2 * w + 1e-4, (rid, g, w)
        assert got["counters"][rid]["ticks"] >= 1490, got["counters"][rid]
    assert got["counters"]["s2"]["deadline_misses"] < 0.01 * got["counters"]["s2"]["ticks"]


def test_generated_chain_of_20_converges(tmp_path: Path) -> None:
    sc = tmp_path / "chain20.toml"
    sc.write_text('name = "chain20"\nduration = 100.0\ndt = 0.05\ndelay = 3.0\n[reference]\ntype = "lissajous"\n'
                  '[formation]\ntopology = "chain"\nrobots = 20\n')
    out = tmp_path / "launch"
    res = run_swarm("launch", str(sc), "--clock", "lockstep", "--no-dashboard", "--out", str(out),
                    "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert res.returncode == 0, res.stderr
    # Piped, the live table (on stderr, with the run's other status) is printed once, at the end, with every robot
    # done, and its last line (the swarm's time and the wall time) ends before the summary's table begins.
    assert len(re.findall(r"\bdone\b", res.stderr)) == 20, res.stderr
    footer = [ln for ln in res.stderr.splitlines() if re.search(r"t = +100\.0 / 100 s", ln)]
    assert len(footer) == 1 and footer[0].endswith(" s"), res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["robots"]) == 20
    for rid, r in summary["robots"].items():
        assert r["final_e12"] < 1e-3, rid
        assert r["final_e12"] * 100 < r["initial_e12"], rid


def test_the_live_table_of_a_run_over_before_its_dashboard_is_ready_ends_with_every_robot_done(tmp_path: Path) -> None:
    """The launcher waits for the dashboard to say it serves (a second or two) while the robots already run; a
    20 s lockstep run of the paper ticks in under one, and its table once read the robots' start ("starting",
    tick -1, t = 0.0) because the launcher began to listen only after the dashboard's wait."""
    res = run_swarm("launch", "paper", "--clock", "lockstep", "--duration", "20", "--dashboard-port", str(free_port()),
                    "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert res.returncode == 0, res.stderr
    # The live table's rows (11 columns; the summary table after it has 9)
    rows = [ln for ln in res.stderr.splitlines() if re.match(r"^│ +(m|s1|s2) │", ln) and ln.count("│") == 12]
    assert len(rows) == 3 and all(" 1999 │" in ln and ln.rstrip(" │").endswith("done") for ln in rows), res.stderr
    assert re.search(r"t = +20\.0 / 20 s", res.stderr), res.stderr


def test_a_robot_reads_across_a_hole_without_importing_numba(tmp_path: Path) -> None:
    """A launched robot runs the laws interpreted, as agents/__main__.py sets it, also after the zygote's fork: a
    read across a hole (here a blackout of m's samples) calls a kernel, which with numba would import and compile
    it in the robot, a stall of a second or more (seen as skipped ticks and a child gone stale)."""
    out = tmp_path / "run"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--duration", "15", "--out", str(out),
                           "--fault", "m->s1:blackout=2-3", "--listen", f"tcp/127.0.0.1:{free_port()}"),
                 tmp_path / "launch.log") as proc:

        def s1_time() -> float:
            with contextlib.suppress(OSError, ValueError, IndexError):
                return float((out / "robots" / "s1.csv").read_text().splitlines()[-2].split(",")[0])
            return 0.0

        assert wait_for(lambda: s1_time() > 7.0, 30), (tmp_path / "launch.log").read_text()  # past t - T = 3 s
        pid = robot_pid(proc.pid, "s1")
        assert pid is not None
        maps = Path(f"/proc/{pid}/maps").read_text()
        assert "llvmlite" not in maps and "numba" not in maps, "numba is loaded in robot s1"
        assert proc.wait(timeout=60) == 0
    counters = json.loads((out / "robots" / "s1.json").read_text())
    assert counters["delivered"] < 1500 - 90, counters  # the blackout took m's samples of [2, 3) s
    assert counters["skipped_ticks"] == 0, counters


def test_ctrl_c_stops_every_process_within_two_seconds(tmp_path: Path) -> None:
    port = free_port()
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--listen", f"tcp/127.0.0.1:{port}"),
                 tmp_path / "launch.log") as proc:
        # router, clock, the robots' zygote and the 3 robots it forked
        assert wait_for(lambda: len(descendants_of(proc.pid)) >= 6, 20), (tmp_path / "launch.log").read_text()
        kids = descendants_of(proc.pid)
        assert wait_for(lambda: port_in_use(port), 10)
        time.sleep(2.0)  # robots ticking
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
        took = time.monotonic() - t0
    assert took < 2.5, took
    assert [k for k in kids if alive(k)] == []
    assert not port_in_use(port)
    assert "stopping" in (tmp_path / "launch.log").read_text()


@pytest.mark.parametrize("after", [0.1, 0.25, 0.4])
def test_ctrl_c_during_start_up_stops_without_a_traceback(tmp_path: Path, after: float,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """The first few tenths of a second go to importing the shells, before the launcher's handlers exist: a
    Ctrl-C there is still the user's, answered in one line.  ``after`` counts from the end of the interpreter's
    own start (timed here, under this machine's load), which is Python's, not the project's: a Ctrl-C while
    Python imports its site module ends any Python program with a traceback."""
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-c", "import swarm.cli"], env=env(), cwd=ROOT, check=True)
    interpreter = time.monotonic() - t0
    monkeypatch.setenv("PYTHONFAULTHANDLER", "1")  # SIGABRT on a hang below dumps every thread's stack to the log
    port = free_port()
    log = tmp_path / "launch.log"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--listen", f"tcp/127.0.0.1:{port}"), log) as proc:
        time.sleep(interpreter + after)
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)
            proc.wait(timeout=10)
            pytest.fail(f"still running 10 s after the Ctrl-C; its stacks:\n{log.read_text()}")
    text = log.read_text()
    assert "Traceback" not in text, text
    # Before Python's own handler is in place the signal ends the process as it would any program.
    assert rc in (130, -signal.SIGINT), (rc, text)


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGKILL])
def test_a_closed_terminal_or_a_killed_launcher_leaves_no_process(tmp_path: Path, sig: signal.Signals) -> None:
    """SIGHUP (the terminal closed) stops the run as Ctrl-C does and keeps its results; after SIGKILL, which
    the launcher cannot catch, the kernel stops its router, clock and dashboard (PR_SET_PDEATHSIG) and the
    zygote its robots."""
    port, web_port = free_port(), free_port()
    out = tmp_path / "run"
    with running(swarm_cmd("launch", "paper", "--quiet", "--dashboard-port", str(web_port), "--out", str(out),
                           "--listen", f"tcp/127.0.0.1:{port}"), tmp_path / "launch.log") as proc:
        # router, dashboard, clock, the robots' zygote and the 3 robots it forked
        assert wait_for(lambda: len(descendants_of(proc.pid)) >= 7, 30), (tmp_path / "launch.log").read_text()
        kids = descendants_of(proc.pid)
        assert wait_for(lambda: (out / "robots" / "s2.csv").exists(), 20)
        time.sleep(1.0)  # robots ticking
        proc.send_signal(sig)
        proc.wait(timeout=10)
        assert wait_for(lambda: [k for k in kids if alive(k)] == [], 10), [
            (k, Path(f"/proc/{k}/cmdline").read_bytes().replace(b"\0", b" ")[:120]) for k in kids if alive(k)]
    assert not port_in_use(port) and not port_in_use(web_port)
    if sig == signal.SIGHUP:
        assert proc.returncode == 128 + signal.SIGHUP  # as a shell reports a process ended by it
        summary = json.loads((out / "summary.json").read_text())
        assert set(summary["robots"]) == {"m", "s1", "s2"}


def test_a_robot_slow_to_stop_is_killed_when_the_launcher_dies(tmp_path: Path) -> None:
    """The launcher SIGKILLed, its zygote stops the robots: SIGTERM, then SIGKILL after its budget for one that
    does not end (here stopped with SIGSTOP), although there is nobody left to report to."""
    port = free_port()
    # --out: a launcher killed cannot remove the temporary run folder it makes without one.
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--listen", f"tcp/127.0.0.1:{port}",
                           "--out", str(tmp_path / "run")), tmp_path / "launch.log") as proc:
        assert wait_for(lambda: len(descendants_of(proc.pid)) >= 5, 30), (tmp_path / "launch.log").read_text()

        def robot(name: str) -> int | None:
            for pid in descendants_of(proc.pid):
                with contextlib.suppress(OSError):
                    if Path(f"/proc/{pid}/comm").read_text().strip() == name:
                        return pid
            return None

        assert wait_for(lambda: robot("robot s2") is not None, 20)
        s2 = robot("robot s2")
        assert s2 is not None
        os.kill(s2, signal.SIGSTOP)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        assert wait_for(lambda: not alive(s2), 15), "robot s2 outlived its zygote"
    log = tmp_path / "run" / "logs" / "zygote.log"
    assert log.exists() and "Traceback" not in log.read_text(), log.read_text() if log.exists() else "no zygote log"


def test_errors_show_under_quiet_and_a_failed_run_leaves_no_old_results(tmp_path: Path) -> None:
    res = run_swarm("launch", "paper", "--quiet", "--no-dashboard", "--fault", "m->s1:drop=2")
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == ['swarm: --fault: fault "m->s1:drop=2": "drop=2": must be between '
                                               '0 and 1, got 2.0']
    out = tmp_path / "run"
    out.mkdir()
    for name in ("trajectory.csv", "summary.json"):
        (out / name).write_text("an earlier run's\n")
    res = run_swarm("launch", "paper", "--quiet", "--no-dashboard", "--out", str(out),
                    "--connect", f"tcp/127.0.0.1:{free_port()}")  # no router there
    assert res.returncode == 3
    assert "cannot reach a Zenoh router" in res.stderr
    assert not (out / "trajectory.csv").exists() and not (out / "summary.json").exists()


@pytest.mark.parametrize("cmd", ["sim", "launch"])
def test_an_unusable_out_folder_is_one_line(tmp_path: Path, cmd: str) -> None:
    (tmp_path / "a-file").write_text("")
    res = run_swarm(cmd, "paper", "--quiet", "--out", str(tmp_path / "a-file" / "run"))
    assert res.returncode == 2
    out, blocker = tmp_path / "a-file" / "run", tmp_path / "a-file"
    assert res.stderr.strip().splitlines() == [f"swarm: --out {out}: {blocker} is a file, not a folder"]


def test_robots_behind_schedule_still_stop_on_ctrl_c(tmp_path: Path) -> None:
    """At 300 times real time (a tick due every 33 µs) no robot keeps up, so none ever sleeps: each must still see
    the stop, and close (its counters file is written then) instead of being killed when the launcher's budget
    runs out.  (At 100 times, robots whose tick had become faster kept up with 12 % of their ticks.)"""
    out = tmp_path / "run"
    with running(swarm_cmd("launch", "paper", "--speed", "300", "--duration", "5000", "--no-dashboard", "--quiet",
                           "--out", str(out), "--listen", f"tcp/127.0.0.1:{free_port()}"),
                 tmp_path / "launch.log") as proc:
        assert wait_for(lambda: all((out / "robots" / f"{r}.csv").exists() for r in ("m", "s1", "s2")), 30)
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
    for rid in ("m", "s1", "s2"):
        counters = json.loads((out / "robots" / f"{rid}.json").read_text())
        assert counters["deadline_misses"] > 0.9 * counters["ticks"] > 100, (rid, counters)


def test_a_robot_that_joins_during_a_pause_starts_where_the_swarm_paused(tmp_path: Path) -> None:
    import zenoh

    from launch.zenoh_config import client_config
    from swarm.messages import ControlMessage, control_key

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "30",
                           "--listen", ep, "--out", str(tmp_path / "launch")), tmp_path / "launch.log"):
        assert wait_for(lambda: port_in_use(port), 20)
        session = zenoh.open(client_config([ep]))
        try:
            m_csv = tmp_path / "launch" / "robots" / "m.csv"
            # Ticking for a second (the clock starts up to 2 s after the robots, waiting for s2 (--skip)).
            assert wait_for(lambda: m_csv.exists() and m_csv.read_text().count("\n") > 100, 30)
            session.put(control_key("paper", "pause"), ControlMessage("pause", sender="test").encode())
            time.sleep(0.5)
            paused_at = float(m_csv.read_text().splitlines()[-1].split(",")[0])
            time.sleep(1.5)  # s2 joins 2 s into the pause
            hand = tmp_path / "hand"
            with running([sys.executable, "-m", "agents", "paper", "--id", "s2", "--connect", ep, "--duration", "30",
                          "--out", str(hand)], tmp_path / "s2.log") as robot:
                time.sleep(3.0)  # the pause goes on with s2 up
                session.put(control_key("paper", "resume"), ControlMessage("resume", sender="test").encode())
                assert wait_for(lambda: (hand / "s2.csv").exists() and (hand / "s2.csv").stat().st_size > 0, 5), (
                    tmp_path / "s2.log").read_text()
                robot.send_signal(signal.SIGTERM)
                robot.wait(timeout=10)
        finally:
            session.close()
    first = float((hand / "s2.csv").read_text().splitlines()[0].split(",")[0])
    assert abs(first - paused_at) < 0.5, (first, paused_at)  # not as far on as the pause had lasted


def test_a_robot_restarted_after_its_parent_died_reattaches(tmp_path: Path) -> None:
    """s1 is killed at 2 s and not restarted; s2 starts afterwards, as a restart does (--start-pose). It never
    saw s1's token, so no loss is announced to it: after PARENT_ABSENT_GRACE it takes s1 as lost, and re-attaches
    to m (on_parent_loss = "reattach") instead of standing stale for the rest of the run."""
    text = (ROOT / "swarm" / "scenarios" / "paper.toml").read_text()
    scenario = tmp_path / "reattach.toml"
    scenario.write_text(text.replace('name = "paper"', 'name = "paper"\non_parent_loss = "reattach"', 1))
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with running(swarm_cmd("launch", str(scenario), "--skip", "s2", "--kill", "s1@2", "--duration", "15",
                           "--no-dashboard", "--quiet", "--listen", ep, "--out", str(tmp_path / "launch")),
                 tmp_path / "launch.log"):
        m_csv = tmp_path / "launch" / "robots" / "m.csv"

        def m_time() -> float:
            lines = m_csv.read_text().splitlines() if m_csv.exists() else []
            return float(lines[-1].split(",")[0]) if lines else -1.0

        assert wait_for(lambda: m_time() > 3.0, 30), (tmp_path / "launch.log").read_text()  # s1 killed at 2 s
        hand = tmp_path / "hand"
        with running([sys.executable, "-m", "agents", str(scenario), "--id", "s2", "--connect", ep, "--duration",
                      "15", "--start-pose=-1.5,-1.0,0.0", "--out", str(hand)], tmp_path / "s2.log") as robot:
            robot.wait(timeout=60)
            assert robot.returncode == 0, (tmp_path / "s2.log").read_text()
    counters = json.loads((hand / "s2.json").read_text())
    reattached = [e[1] for e in counters["events"] if e[1].startswith("reattached")]
    assert counters["reattached"] == 1 and reattached == ["reattached to m"], counters["events"]
    assert counters["delivered"] > 300  # m's samples


def test_robot_started_by_hand_joins_a_running_swarm(tmp_path: Path) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "launch"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--skip", "s2", "--duration", "20",
                           "--listen", ep, "--out", str(out)), tmp_path / "launch.log") as proc:
        s1_csv = out / "robots" / "s1.csv"

        def s1_time() -> float:
            lines = s1_csv.read_text().splitlines() if s1_csv.exists() else []
            return float(lines[-1].split(",")[0]) if lines else -1.0

        # s2 starts once s1 has run longer than s2's T: what s2's first tick reads, s1 sent before s2 was up.
        assert wait_for(lambda: s1_time() > 4.0, 30), (tmp_path / "launch.log").read_text()
        # The launcher says how to start it, in real time too: that very command is run here.
        note = re.compile(r"s2 \(--skip\) joins the swarm when started elsewhere: start it with `python "
                          r"(-m agents [^`]*)`")
        assert wait_for(lambda: note.search((tmp_path / "launch.log").read_text()), 10), (
            tmp_path / "launch.log").read_text()
        given = shlex.split(note.search((tmp_path / "launch.log").read_text()).group(1))  # type: ignore[union-attr]
        assert given == ["-m", "agents", "paper", "--duration", "20.0", "--id", "s2", "--connect", ep]
        hand = tmp_path / "hand"
        with running([sys.executable, *given, "--out", str(hand)], tmp_path / "s2.log") as robot:
            robot.wait(timeout=60)
            assert robot.returncode == 0, (tmp_path / "s2.log").read_text()
        proc.wait(timeout=30)
    counters = json.loads((hand / "s2.json").read_text())
    assert counters["ticks"] > 100
    assert counters["delivered"] > 100
    rows = [ln.split(",") for ln in (hand / "s2.csv").read_text().splitlines()]
    e12 = [np.hypot(float(r[7]), float(r[8])) for r in rows]
    assert e12[-1] < 0.1 * e12[0]
    # s1's path from T back, sent before s2 subscribed, came from s1's past (a query): s2 tracked from its first
    # tick instead of braking, stale, until T of s1's samples had arrived.
    joined = float(rows[0][0])
    assert counters["past_samples"] >= 3.0 / 0.01, counters
    stale = [t for t, mode in counters["events"] if mode == "stale" and t < joined + 3.0]
    assert not stale, counters["events"]
    # The launcher's summary has no figures of s2, whose record is in its own folder: it says so, and how to join
    # it in; that command gives s2's row.
    said = " ".join((tmp_path / "launch.log").read_text().split())  # rich folds long lines
    note = re.search(r"s2 \(--skip\) has no record in this run's folder: started by hand with --out DIR, it records "
                     r"there; `(swarm report [^`]*)` joins that to this run's", said)
    assert note, said[-600:]
    report = shlex.split(note.group(1))
    assert report == ["swarm", "report", "paper", "--duration", "20.0", str(out), "DIR"], report
    joined_run = run_swarm(*report[1:-1], str(hand), "--out", str(tmp_path / "joined"))
    assert joined_run.returncode == 0, joined_run.stderr
    summary = json.loads((tmp_path / "joined" / "summary.json").read_text())
    assert summary["robots"]["s2"]["final_e12"] < 0.1 * summary["robots"]["s2"]["initial_e12"], summary["robots"]


@pytest.mark.parametrize(("how", "clock", "said", "code"), [
    ("body", "realtime", r"robot s2 \(--skip, started elsewhere\) failed at t = [\d.]+ s: its own output says why", 1),
    ("crash", "realtime", r"robot s2 \(--skip, started elsewhere\) went away at t = [\d.]+ s without a word and was "
                          r"not back by the run's end: killed, or cut off from the router", 1),
    # In lockstep its statuses (4 a second of wall time) lag seconds of swarm time: its progress tells the time.
    ("crash", "lockstep", r"robot s2 \(--skip, started elsewhere\) went away at t = (3\.9\d|4\.00) s without a "
                          r"word", 1),
    ("ctrl-c", "realtime", r"robot s2 \(--skip, started elsewhere\) was stopped at t = [\d.]+ s, before the run's end: "
                           r"by its operator, not counted as a failure", 0),
    # Started after its --crash-at time: it refuses to run, rather than die at its first tick like a fault.
    ("late-crash", "realtime", r"robot s2 \(--skip, started elsewhere\) failed before its first tick: its own "
                               r"output says why", 1),
], ids=["failed", "dead", "dead-lockstep", "stopped", "crash-before-joining"])
def test_what_becomes_of_a_robot_started_by_hand_is_said_and_a_failure_fails_the_launch(
        tmp_path: Path, how: str, clock: str, said: str, code: int) -> None:
    """The launcher never sees a hand-started robot's exit code: its last status (state "failed", after an error)
    tells, or its token having gone by the run's end without a word, and the launch exits 1 with s2 in
    summary.json's failed.  (A robot cut off from the router for a while, and back, does not fail it:
    tests/test_netns.py's partition.)  One stopped by Ctrl-C where it runs gets a line and fails nothing."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "launch"
    from tests.test_body_choice import DRIVER

    (tmp_path / "stalls.py").write_text(DRIVER)
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--skip", "s2", "--duration", "6", "--clock", clock,
                           "--listen", ep, "--out", str(out)), tmp_path / "launch.log") as proc:
        assert wait_for(lambda: "start it with" in (tmp_path / "launch.log").read_text(), 30), (
            tmp_path / "launch.log").read_text()
        fails = {"body": ["--body", f"{tmp_path / 'stalls.py'}:stalls"], "ctrl-c": [],
                 "late-crash": ["--crash-at", "0"], "crash": ["--crash-at", "1.5" if clock == "realtime" else "4"]}[how]
        if how == "late-crash":  # once the swarm runs (its clock waits up to 2 s for a robot started elsewhere)
            m_csv = out / "robots" / "m.csv"
            assert wait_for(lambda: m_csv.exists() and m_csv.read_text().count("\n") > 100, 30)
        with running([sys.executable, "-m", "agents", "paper", "--duration", "6", "--id", "s2", "--connect", ep,
                      "--clock", clock, *fails], tmp_path / "s2.log") as robot:
            if how == "ctrl-c":
                time.sleep(3.0)
                robot.send_signal(signal.SIGINT)
            robot.wait(timeout=60)
        expected = {"body": 4, "crash": -signal.SIGKILL, "ctrl-c": 0, "late-crash": 4}[how]
        assert robot.returncode == expected, (tmp_path / "s2.log").read_text()
        if how == "late-crash":
            said_s2 = (tmp_path / "s2.log").read_text()
            assert re.search(r"^swarm: --crash-at 0: robot s2 joins the swarm at t = [\d.]+ s, after that time; it "
                             r"does not run$", said_s2, re.M), said_s2
        proc.wait(timeout=60)
    log = " ".join((tmp_path / "launch.log").read_text().split())  # rich folds long lines
    assert proc.returncode == code, log[-1500:]
    assert re.search(said, log), log[-1500:]
    assert json.loads((out / "summary.json").read_text())["failed"] == (["s2"] if code else [])
    if how == "late-crash":  # its row: no tick, and nothing dropped by a robot that never ran
        assert re.search(r"│ +s2 │ +s1 │ +- │ +- │ +0 │ +- │ +- │", log), log[-1500:]


def test_a_robot_started_by_hand_again_after_a_failure_is_judged_by_its_last_status(tmp_path: Path) -> None:
    """s2 fails (refusing a --crash-at before its join), is started again and runs to the end: the launch counts
    its last status, as the README says, and exits 0 (it kept s2 in failed, and exited 1)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "launch"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--skip", "s2", "--duration", "8", "--listen", ep,
                           "--out", str(out)), tmp_path / "launch.log") as proc:
        m_csv = out / "robots" / "m.csv"
        assert wait_for(lambda: m_csv.exists() and m_csv.read_text().count("\n") > 100, 30)
        hand = [sys.executable, "-m", "agents", "paper", "--duration", "8", "--id", "s2", "--connect", ep]
        with running([*hand, "--crash-at", "0"], tmp_path / "s2-first.log") as robot:
            assert robot.wait(timeout=60) == 4, (tmp_path / "s2-first.log").read_text()
        assert wait_for(lambda: "failed before its first tick" in (tmp_path / "launch.log").read_text(), 10)
        with running(hand, tmp_path / "s2.log") as robot:
            assert robot.wait(timeout=60) == 0, (tmp_path / "s2.log").read_text()
        proc.wait(timeout=60)
    log = " ".join((tmp_path / "launch.log").read_text().split())
    assert proc.returncode == 0, log[-1500:]
    assert ("robot s2 (--skip, started elsewhere) failed earlier but ran again and ended done: its last status "
            "counts, not a failure") in log, log[-1500:]
    assert json.loads((out / "summary.json").read_text())["failed"] == []


def test_a_robot_started_by_hand_with_another_run_than_the_swarms_is_refused_in_one_line(tmp_path: Path) -> None:
    """The clock says the run's dt, ticks and formation: a robot started with other options ran a formation of its
    own (--robots), ended early without a word (--duration), or logged refusals until its clock wait ran out (--dt,
    --clock)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "30",
                           "--listen", ep), tmp_path / "launch.log"):
        assert wait_for(lambda: "joins the swarm when started elsewhere" in (tmp_path / "launch.log").read_text(), 30)
        hand = [sys.executable, "-m", "agents", "paper", "--id", "s2", "--connect", ep]
        cases = [
            (["--duration", "30", "--robots", "5"], "the swarm's formation or path is not this robot's scenario's "
                                                    "(another file, or other --robots)"),
            (["--duration", "12"], "the swarm's run is 3000 ticks (30 s), this robot's 1200 (12 s)"),
            (["--duration", "30", "--dt", "0.02"], "the swarm's dt is 0.01 s, this robot's 0.02 s"),
            (["--duration", "30", "--clock", "lockstep"], "a realtime clock, but this robot runs --clock lockstep"),
        ]
        for options, detail in cases:
            res = subprocess.run([*hand, *options], capture_output=True, text=True, timeout=60, env=env(), cwd=ROOT)
            assert res.returncode == 2, (options, res.stderr)
            assert res.stderr.strip().splitlines()[-1] == (
                f"swarm: robot s2: {detail}: give it the swarm's scenario and options, as its launcher prints them "
                "for a --skip robot"), (options, res.stderr)


def test_a_robot_left_to_be_started_elsewhere_that_never_came_is_said(tmp_path: Path) -> None:
    """A --skip robot nobody started (or one whose every message the router dropped) left no trace but a row
    "starting" in the table, under --quiet none at all."""
    res = run_swarm("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "2",
                    "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert res.returncode == 0, res.stderr
    said = " ".join(res.stderr.split())
    assert ("robot s2 (--skip, started elsewhere) never joined the swarm: nothing of it reached this router (not "
            "started, or under a login the router drops)") in said, said
    shown = run_swarm("launch", "paper", "--no-dashboard", "--skip", "s2", "--duration", "2",
                      "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert shown.returncode == 0, shown.stderr
    tables = shown.stdout + shown.stderr
    assert re.search(r"│ +s2 │ +s1 │[^\n]*never joined", tables), tables[-3000:]  # its last row, not "starting"


def test_a_robot_started_by_hand_with_a_longer_run_is_refused_and_fails_the_launch(tmp_path: Path) -> None:
    """A hand-started robot whose scenario runs 30 s on a 4 s run: refused at the clock's first message (it used
    to run up to the swarm's end and be stopped there, its record then a 4 s one of a 30 s run), and the launch,
    which ran without it, says so and exits 1."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "4",
                           "--listen", ep), tmp_path / "launch.log") as proc:
        assert wait_for(lambda: port_in_use(port), 20), (tmp_path / "launch.log").read_text()
        with running([sys.executable, "-m", "agents", "paper", "--id", "s2", "--connect", ep, "--duration", "30",
                      "--out", str(tmp_path / "hand")], tmp_path / "s2.log") as robot:
            assert robot.wait(timeout=30) == 2, (tmp_path / "s2.log").read_text()
        assert proc.wait(timeout=30) == 1, (tmp_path / "launch.log").read_text()
    assert (tmp_path / "s2.log").read_text().strip().splitlines()[-1] == (
        "swarm: robot s2: the swarm's run is 400 ticks (4 s), this robot's 3000 (30 s): give it the swarm's scenario "
        "and options, as its launcher prints them for a --skip robot")
    said = " ".join((tmp_path / "launch.log").read_text().split())
    assert "robot s2 (--skip, started elsewhere) failed before its first tick" in said, said


def run_s2_by_hand(tmp_path: Path, ep: str, launcher: subprocess.Popen[bytes], duration: str) -> str:
    """s2 started by hand on a running launch (--skip s2), recording in tmp_path/hand; both must exit 0. Its
    output."""
    with running([sys.executable, "-m", "agents", "paper", "--id", "s2", "--connect", ep, "--duration", duration,
                  "--out", str(tmp_path / "hand")], tmp_path / "s2.log") as robot:
        assert robot.wait(timeout=30) == 0, (tmp_path / "s2.log").read_text()
    assert launcher.wait(timeout=30) == 0, (tmp_path / "launch.log").read_text()
    return (tmp_path / "s2.log").read_text()


def test_a_robot_started_before_the_launch_runs_from_tick_0(tmp_path: Path) -> None:
    """docs/multi-host.md: a remote robot started before the launch, waiting for its router (--connect-timeout),
    runs from tick 0 too.  With Zenoh's own retry (1, 2, then every 4 s) it joined at t = 2.7 s after a 12 s
    wait, at 1.2 s after 5 s."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    hand = tmp_path / "hand"
    with running([sys.executable, "-m", "agents", "paper", "--id", "s2", "--connect", ep, "--duration", "4",
                  "--connect-timeout", "60", "--out", str(hand)], tmp_path / "s2.log") as robot:
        time.sleep(8.0)  # Zenoh's own retry would be at its 4 s period by now
        with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "4",
                               "--listen", ep), tmp_path / "launch.log") as proc:
            assert proc.wait(timeout=60) == 0, (tmp_path / "launch.log").read_text()
        assert robot.wait(timeout=30) == 0, (tmp_path / "s2.log").read_text()
    rows = (hand / "s2.csv").read_text().splitlines()
    assert rows and rows[0].startswith("0.0,s2,"), rows[:2]
    assert len(rows) == 400, len(rows)


def test_a_robot_started_by_hand_after_the_runs_end_says_it_ran_no_tick(tmp_path: Path) -> None:
    """Started in the seconds the launcher's clock and router stay up after the run's end, a robot used to exit 0
    without a word, its record empty: it now says that it ran no tick, and why."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "run"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "2",
                           "--listen", ep, "--out", str(out)), tmp_path / "launch.log") as proc:
        m_csv = out / "robots" / "m.csv"

        def ended() -> bool:  # the root's record holds the run's last tick
            lines = m_csv.read_text().splitlines() if m_csv.exists() else []
            return len(lines) > 1 and lines[-1].startswith("1.99,")

        assert wait_for(ended, 30, step=0.02), (tmp_path / "launch.log").read_text()
        log = run_s2_by_hand(tmp_path, ep, proc, "2")
    hand = tmp_path / "hand"
    assert ("robot s2: the swarm's clock ended the run before this robot's first tick: it ran none (started after "
            "the run's end, or the run was stopped before it joined)") in log, log
    assert (hand / "s2.csv").read_text().count("\n") <= 1  # no tick (at most the header)


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_ctrl_c_of_the_launcher_stops_a_robot_started_by_hand(tmp_path: Path, clock: str) -> None:
    """Stopped, the launcher's clock announces the run's end before the router goes: a robot started by hand
    stops too (it ticked on alone in real time, and waited for ticks for ever in lockstep)."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "300",
                           "--clock", clock, "--listen", ep), tmp_path / "launch.log") as proc:
        assert wait_for(lambda: port_in_use(port), 20), (tmp_path / "launch.log").read_text()
        hand = tmp_path / "hand"
        with running([sys.executable, "-m", "agents", "paper", "--id", "s2", "--connect", ep, "--duration", "300",
                      "--clock", clock, "--out", str(hand)], tmp_path / "s2.log") as robot:

            def rows() -> int:
                with contextlib.suppress(OSError):
                    return len((hand / "s2.csv").read_text().splitlines())
                return 0

            assert wait_for(lambda: rows() > 100, 60), (tmp_path / "s2.log").read_text()
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=30) == 130, (tmp_path / "launch.log").read_text()
            assert robot.wait(timeout=15) == 0, (tmp_path / "s2.log").read_text()
    assert "robot s2: the swarm's clock ended the run at t = " in (tmp_path / "s2.log").read_text()


def test_a_launcher_that_starts_no_robot_serves_those_started_elsewhere(tmp_path: Path) -> None:
    """With every robot --skip'ped, the launcher's router and clock stay up until the run's end."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    skip = [a for rid in ("m", "s1", "s2") for a in ("--skip", rid)]
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", *skip, "--duration", "6", "--listen", ep),
                 tmp_path / "launch.log") as proc:
        assert wait_for(lambda: port_in_use(port), 20), (tmp_path / "launch.log").read_text()
        hand = tmp_path / "hand"
        with running([sys.executable, "-m", "agents", "paper", "--id", "m", "--connect", ep, "--duration", "6",
                      "--out", str(hand)], tmp_path / "m.log") as robot:
            robot.wait(timeout=60)
            assert robot.returncode == 0, (tmp_path / "m.log").read_text()
        proc.wait(timeout=30)
        assert proc.returncode == 0, (tmp_path / "launch.log").read_text()
    assert json.loads((hand / "m.json").read_text())["ticks"] > 300


def test_a_record_cut_short_is_not_glued_to_the_next_process_rows(tmp_path: Path) -> None:
    """A robot appends to its record (a restart continues it): after a line cut short by the last process (a disk
    that filled up), its own first row must still be a row of its own."""
    from swarm.record import merge_robot_files

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    hand = tmp_path / "hand"
    hand.mkdir()
    (hand / "s2.csv").write_text("0.0,s2,0.1,0.2")  # no newline: cut short
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "4",
                           "--clock", "lockstep", "--listen", ep, "--out", str(tmp_path / "launch")),
                 tmp_path / "launch.log") as proc:
        # The launcher says whom lockstep waits for, and how to start it: that very command is run here.
        note = re.compile(r"lockstep waits for s2 \(--skip\) up to \d+ s: start it with `python (-m agents [^`]*)`")
        assert wait_for(lambda: note.search((tmp_path / "launch.log").read_text()), 30), (
            tmp_path / "launch.log").read_text()
        given = shlex.split(note.search((tmp_path / "launch.log").read_text()).group(1))  # type: ignore[union-attr]
        assert given == ["-m", "agents", "paper", "--duration", "4.0", "--id", "s2", "--clock", "lockstep",
                         "--connect", ep]
        with running([sys.executable, *given, "--out", str(hand)], tmp_path / "s2.log") as robot:
            robot.wait(timeout=60)
            assert robot.returncode == 0, (tmp_path / "s2.log").read_text()
        proc.wait(timeout=30)
    rec, rows = merge_robot_files({"s2": hand / "s2.csv"}, ("s2",), 0.01)
    assert len(rows) == 400 and rec.t[0] == 0.0  # every tick from 0, the cut line left out


def test_robot_whose_folder_vanishes_says_so_and_exits(tmp_path: Path) -> None:
    """A robot that cannot write its files at the end (its folder was removed under it) says which robot and
    where in one line, and still closes its Zenoh session and exits instead of hanging on its callback threads."""
    import shutil

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "8",
                           "--listen", ep, "--out", str(tmp_path / "launch")), tmp_path / "launch.log"):
        hand = tmp_path / "hand"
        with running([sys.executable, "-m", "agents", "paper", "--id", "s2", "--connect", ep, "--duration", "8",
                      "--out", str(hand)], tmp_path / "s2.log") as robot:
            assert wait_for(lambda: (hand / "s2.csv").exists() and (hand / "s2.csv").stat().st_size > 0, 30), (
                tmp_path / "s2.log").read_text()
            shutil.rmtree(hand)
            robot.wait(timeout=40)
            log = (tmp_path / "s2.log").read_text()
            assert robot.returncode == 5, log
    last = log.strip().splitlines()[-1]
    assert last.startswith("swarm: robot s2: could not write its files in ") and str(hand) in last, log
    assert "Traceback" not in log


@pytest.mark.parametrize("cmd", [["fault", "m->s1:drop=0.3"], ["robot"]])
def test_a_missing_router_is_one_line_naming_its_endpoint(cmd: list[str]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    if cmd == ["robot"]:
        argv = [sys.executable, "-m", "agents", "paper", "--id", "s1", "--connect", endpoint, "--connect-timeout", "1"]
    else:
        argv = swarm_cmd(*cmd, "--connect", endpoint)
    res = subprocess.run(argv, capture_output=True, text=True, timeout=60, env=env(), cwd=ROOT)
    assert res.returncode == 3, res
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert f'cannot reach a Zenoh router at ["{endpoint}"]' in lines[0]
    assert " at /" not in lines[0]  # Zenoh's Rust source location is cut off
    assert res.stdout == ""


VARIED = """\
name = "varied"
duration = 12.0
dt = 0.02
delay = 2.5
delta = 0.05

[reference]
type = "circle"
center = [0.5, -0.2]
radius = 1.5
omega = 0.3

[[robot]]
id = "lead"
pose = [1.9, -0.1, 1.4]
gains = [1.7, 1.7, 1.2]
limits = { v = 0.4, omega = 2.5 }
noise = { position = 0.002, heading = 0.003, seed = 4 }

[[robot]]
id = "a"
parent = "lead"
pose = [1.2, -1.0, 0.8]
gains = [1.5, 2.0, 0.35]
observer = { type = "position" }

[[robot]]
id = "b"
parent = "lead"
delay = 4.0
kappa = 3.0
alpha = 0.6
pose = [0.0, -1.5, 0.2]
gains = [1.4, 1.8, 0.5]
observer = { type = "paper", lambda1 = [2.0, 2.5, 3.0], lambda2 = 1.5 }
noise = { position = 0.001, heading = 0.0, seed = 9 }

[[robot]]
id = "c"
parent = "a"
pose = [-0.5, -1.2, 0.0]
gains = [1.5, 2.0, 0.35]
limits = { v = 0.5 }
"""


@pytest.mark.parametrize("window", ["1", "200"])
def test_lockstep_reproduces_the_simulator_beyond_the_paper(tmp_path: Path, window: str) -> None:
    """A tree (fan-out 2) on a circle, with limits, noise, both observers, per-robot delay, kappa and alpha, in
    lockstep with a strict barrier and with the default window: the simulator's numbers to 1e-9."""
    sc = tmp_path / "varied.toml"
    sc.write_text(VARIED)
    out = tmp_path / "launch"
    res = run_swarm("launch", str(sc), "--clock", "lockstep", "--window", window, "--no-dashboard", "--quiet",
                    "--out", str(out), "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert res.returncode == 0, res.stderr
    a = read_trajectory(out / "trajectory.csv")
    b = read_trajectory(sim(tmp_path, str(sc)) / "trajectory.csv")
    assert a.ids == b.ids == ("lead", "a", "b", "c") and np.array_equal(a.t, b.t) and len(a.t) == 600
    assert np.array_equal(np.isnan(a.values), np.isnan(b.values))
    assert np.nanmax(np.abs(a.values - b.values)) <= 1e-9
    assert np.nanmax(np.abs(b.values[:, 0, 3])) <= 0.4 + 1e-12  # the lead's limit (the circle needs 0.45) ...
    assert np.nanmax(np.abs(b.values[:, 0, 3])) >= 0.4 - 1e-9  # ... bites


def test_a_robot_that_keeps_dying_is_restarted_five_times_then_counted_failed(tmp_path: Path) -> None:
    """restart = true: a dead robot is started again, at most MAX_RESTARTS times; one that keeps dying is a
    failure, not restarted forever."""
    from launch.bench_faults import scenario_file
    from launch.launch_cmd import MAX_RESTARTS

    sc = scenario_file(tmp_path, "stop", restart=True)
    out = tmp_path / "run"
    with running(swarm_cmd("launch", str(sc), "--no-dashboard", "--quiet", "--duration", "120", "--out", str(out),
                           "--listen", f"tcp/127.0.0.1:{free_port()}"), tmp_path / "launch.log") as proc:

        def s2() -> int | None:
            return robot_pid(proc.pid, "s2")

        killed: list[int] = []
        for _ in range(MAX_RESTARTS + 1):  # the first process, then each restart
            assert wait_for(lambda: s2() not in (None, *killed), 30), (tmp_path / "launch.log").read_text()
            pid = s2()
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
        said = "robot s2 was killed (SIGKILL)"
        assert wait_for(lambda: (tmp_path / "launch.log").read_text().count(said) == MAX_RESTARTS + 1, 20)
        time.sleep(2.0)  # a sixth restart would come within this
        assert s2() is None and proc.poll() is None  # not restarted again; m and s1 run on
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["restarts"] == {"s2": MAX_RESTARTS} and summary["failed"] == ["s2"], summary


def test_a_pause_longer_than_the_rest_of_the_run_does_not_end_it(tmp_path: Path) -> None:
    """Paused at ~1.5 s of a 3 s run for 4 s, then resumed: every tick is still run (the clock's end moves on
    with the pause; it once kept the end time of before the pause and quit during it)."""
    import zenoh

    from launch.zenoh_config import client_config
    from swarm.messages import ControlMessage, control_key

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "launch"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--duration", "3", "--listen", ep,
                           "--out", str(out)), tmp_path / "launch.log") as proc:
        assert wait_for(lambda: port_in_use(port), 20)
        session = zenoh.open(client_config([ep]))
        try:
            assert wait_for(lambda: (out / "robots" / "s2.csv").exists(), 30)
            time.sleep(1.5)
            session.put(control_key("paper", "pause"), ControlMessage("pause", sender="test").encode())
            time.sleep(4.0)
            assert proc.poll() is None, (tmp_path / "launch.log").read_text()
            session.put(control_key("paper", "resume"), ControlMessage("resume", sender="test").encode())
        finally:
            session.close()
        assert proc.wait(timeout=30) == 0, (tmp_path / "launch.log").read_text()
    for rid in ("m", "s1", "s2"):
        last = float((out / "robots" / f"{rid}.csv").read_text().splitlines()[-1].split(",")[0])
        assert last == 2.99, (rid, last)
        # The pause and the resume are in its events, as summary.json's counters give them.
        modes = [what for _, what in json.loads((out / "robots" / f"{rid}.json").read_text())["events"]]
        assert "paused" in modes and modes[modes.index("paused") + 1:modes.index("paused") + 2] == ["ok"], (rid, modes)


@pytest.mark.parametrize(("policy", "event"), [("stop", "lost"), ("reattach", "reattached to m")])
def test_a_lockstep_kill_lands_on_its_tick_and_the_run_repeats_to_the_bit(tmp_path: Path, policy: str,
                                                                          event: str) -> None:
    """--kill s1@2 in lockstep: s1's record ends at t = 2.00 exactly (killed from outside it ran up to a window of
    ticks further), and s2 stops or re-attaches two ticks later (its tick k reads s1's k - 1), so two runs are the
    same; after a re-attach too, since s2 takes only the ticks m sends after it subscribed."""
    scenario = tmp_path / "kill.toml"
    text = (ROOT / "swarm" / "scenarios" / "paper.toml").read_text()
    scenario.write_text(text.replace('name = "paper"', f'name = "paper"\non_parent_loss = "{policy}"', 1))
    runs = []
    for i in range(2):
        out = tmp_path / f"run{i}"
        res = run_swarm("launch", str(scenario), "--clock", "lockstep", "--duration", "8", "--kill", "s1@2",
                        "--no-dashboard", "--quiet", "--out", str(out), "--listen", f"tcp/127.0.0.1:{free_port()}")
        assert res.returncode == 0, res.stderr
        assert json.loads((out / "summary.json").read_text())["killed"] == {"s1": 2.0}
        assert (out / "robots" / "s1.csv").read_text().splitlines()[-1].startswith("2.0,s1,")
        assert json.loads((out / "robots" / "s2.json").read_text())["events"][0] == [pytest.approx(2.02), event]
        runs.append((out / "trajectory.csv").read_bytes())
    assert runs[0] == runs[1]


def test_a_run_that_recorded_nothing_into_its_out_says_so(tmp_path: Path) -> None:
    out = tmp_path / "run"
    skip = [a for rid in ("m", "s1", "s2") for a in ("--skip", rid)]
    res = run_swarm("launch", "paper", "--no-dashboard", "--quiet", *skip, "--duration", "1", "--out", str(out),
                    "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert res.returncode == 0, res.stderr
    assert res.stderr.strip().splitlines()[-1] == (
        f"warning: no trajectory.csv or summary.json in --out {out}: no robot of this launcher recorded a tick (it "
        f"starts none: --skip); the logs are in {out / 'logs'}")


def test_a_second_launch_or_process_of_a_running_robot_is_refused(tmp_path: Path) -> None:
    """Two clocks, or two processes publishing s1's poses, would wreck the running swarm (its child follows a mix
    of both): each is refused in one line, before it publishes anything, and the run goes on."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--duration", "30", "--listen", ep,
                           "--out", str(tmp_path / "first")), tmp_path / "first.log") as first:
        s2 = tmp_path / "first" / "robots" / "s2.csv"
        assert wait_for(lambda: s2.exists() and s2.stat().st_size > 0, 30), (tmp_path / "first.log").read_text()
        again = run_swarm("launch", "paper", "--no-dashboard", "--quiet", "--duration", "5", "--connect", ep,
                          "--out", str(tmp_path / "second"), timeout=60)
        assert again.returncode == 2, again.stderr
        assert again.stderr.strip().splitlines() == [
            f"swarm: swarm paper already runs at {ep}: m, s1, s2 are alive; stop that run first, or give this one "
            "another name (the scenario's name)"]
        hand = subprocess.run([sys.executable, "-m", "agents", "paper", "--id", "s1", "--connect", ep, "--out",
                               str(tmp_path / "hand")], capture_output=True, text=True, timeout=60, env=env(),
                              cwd=ROOT)
        assert hand.returncode == 2, hand.stderr
        assert hand.stderr.strip().splitlines() == [
            f"swarm: robot s1 of swarm paper is already running at {ep} (its liveliness token is up): stop it "
            "first, or start another --id"]
        assert not (tmp_path / "hand" / "s1.csv").exists()
        rows = len(s2.read_text().splitlines())
        assert wait_for(lambda: len(s2.read_text().splitlines()) > rows + 50, 10) and first.poll() is None
    counters = json.loads((tmp_path / "first" / "robots" / "s2.json").read_text())
    assert counters["duplicates"] == 0 and not counters["rejected"], counters


def test_a_dashboard_whose_router_drops_the_connection_serves_its_page_and_stops_on_ctrl_c(tmp_path: Path) -> None:
    """A router host that is down or firewalled drops the connection: Zenoh's open then holds its caller ~10 s.
    The dashboard tried in its main thread, so the page froze and Ctrl-C waited for Zenoh to give up; it now
    tries in a thread of its own.  The address here is a loopback listener whose full queue drops every SYN."""
    import socket
    import urllib.request

    hole = socket.socket()
    hole.bind(("127.0.0.1", 0))
    hole.listen(0)
    port = hole.getsockname()[1]
    queued = []
    try:
        for _ in range(3):  # fill its accept queue, which it never takes from
            c = socket.socket()
            c.setblocking(False)
            with contextlib.suppress(BlockingIOError):
                c.connect(("127.0.0.1", port))
            queued.append(c)
        with contextlib.suppress(TimeoutError), socket.create_connection(("127.0.0.1", port), timeout=1.0):
            pytest.fail("the listener still takes connections: no address that drops them here")
        log, web = tmp_path / "dashboard.log", free_port()
        with running(swarm_cmd("dashboard", "--connect", f"tcp/127.0.0.1:{port}", "--port", str(web)), log) as proc:
            assert wait_for(lambda: "dashboard ready" in log.read_text(), 30), log.read_text()
            with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as page:
                assert page.status == 200
            proc.send_signal(signal.SIGINT)
            # Not a speed figure: before, it ended only once Zenoh's open gave up.
            assert proc.wait(timeout=5) == 130, log.read_text()
    finally:
        for c in queued:
            c.close()
        hole.close()


def test_a_dashboard_attached_by_hand_ends_on_ctrl_c_with_the_shells_code(tmp_path: Path) -> None:
    """`swarm dashboard` runs until stopped: Ctrl-C ends it as it ends the other commands (130), not as success."""
    log = tmp_path / "dashboard.log"
    with running(swarm_cmd("dashboard", "--connect", f"tcp/127.0.0.1:{free_port()}", "--port", str(free_port())),
                 log) as proc:
        assert wait_for(lambda: "dashboard ready" in log.read_text(), 60), log.read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 130, log.read_text()
    assert "Traceback" not in log.read_text()


def test_a_robot_whose_state_leaves_what_messages_carry_stops_saying_so(tmp_path: Path) -> None:
    """900 km from its path at alpha = 1, m's speed is 1.7e6 m/s: beyond the 1e6 its messages may carry, which its
    child would refuse one by one (a lockstep run of such gains hung).  The robot stops and says why."""
    sc = tmp_path / "far.toml"
    sc.write_text('name = "far"\nduration = 2\nalpha = 1.0\n[reference]\ntype = "circle"\n[[robot]]\nid = "m"\n'
                  'pose = [900000.0, 0.0, 0.0]\ngains = [1.9, 1.0, 1.0]\n[[robot]]\nid = "s1"\nparent = "m"\n'
                  'pose = [0.0, 0.0, 0.0]\n')
    res = run_swarm("launch", str(sc), "--clock", "lockstep", "--no-dashboard", "--quiet", "--listen",
                    f"tcp/127.0.0.1:{free_port()}", "--out", str(tmp_path / "run"), timeout=120)
    assert res.returncode != 0, res.stdout + res.stderr
    assert ("swarm: robot m diverged at t = 0.00 s (input = -1.71e+06, beyond the 1e+06 that its messages may "
            "carry): the gains are too high for dt, or the errors too large") in res.stderr, res.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert "m" in summary["failed"] and summary["diverged"]["m"] == 0.0, summary


def test_a_fault_set_at_run_time_and_the_counters_survive_the_robot_s_restart(tmp_path: Path) -> None:
    """s1 killed and restarted by the launcher after `swarm fault m->s1:drop=0.3`: the new process used to run its
    link fault-free (delivered = received), the fault lost with the old process's memory; and the killed
    process's counters were lost (it wrote them only at its end)."""
    import zenoh

    from launch.zenoh_config import client_config
    from swarm.messages import ControlMessage, control_key

    text = (ROOT / "swarm" / "scenarios" / "paper.toml").read_text()
    scenario = tmp_path / "restart.toml"
    scenario.write_text(text.replace('name = "paper"', 'name = "paper"\nrestart = true', 1))
    ep = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "launch"
    with running(swarm_cmd("launch", str(scenario), "--kill", "s1@7", "--duration", "14", "--dt", "0.02",
                           "--no-dashboard", "--quiet", "--listen", ep, "--out", str(out)),
                 tmp_path / "launch.log") as proc:
        assert wait_for(lambda: (out / "robots" / "s1.csv").exists(), 30), (tmp_path / "launch.log").read_text()
        session = zenoh.open(client_config([ep]))
        try:
            time.sleep(0.5)
            spec = "m->s1:drop=0.3,seed=7"
            session.put(control_key("paper", "fault"), ControlMessage("fault", sender="test",
                                                                      args={"spec": spec}).encode())
            assert proc.wait(timeout=90) == 0, (tmp_path / "launch.log").read_text()
        finally:
            session.close()
    s1 = json.loads((out / "robots" / "s1.json").read_text())  # the restarted process's (the killed one wrote none)
    assert [what for _, what in s1["events"] if what.startswith("fault")] == [f"fault {spec} (in force when it "
                                                                              "started)"], s1["events"]
    # 30 % of m's ticks dropped on the link: those it sent while s1 ran, and those s1 took from m's past (a
    # query) as it started, which go through the link's shaper alike (so "delivered" exceeds "received").
    assert s1["past_samples"] > 0 and 0.15 < s1["drop_rate"] < 0.45, s1
    assert s1["link_fault"] == spec and s1["shaper_dropped"] > 0 and s1["closed"] is True, s1
    # The killed process wrote its counters while it ran (every 5 s): its restart keeps them.
    killed = s1["earlier_runs"]
    assert len(killed) == 1 and killed[0]["closed"] is False and killed[0]["ticks"] >= 200, killed
