"""``python -m agents --body MODULE:NAME``: a body of the user's (a real robot's driver) in place of the simulated
unicycle; each mistake refused in one line naming the option, before the robot joins the swarm."""

from __future__ import annotations

import json
import re
import textwrap
from pathlib import Path

import pytest

from agents.body_choice import BodyError, load_body_factory, make_body
from swarm.scenario import load_scenario
from tests.test_agent_cli import refusal, robot

DRIVER = '''
class Driver:
    """A driver as a user writes one: it keeps its own pose and counts what it was told."""

    def __init__(self, pose):
        self.pose, self.applied = tuple(pose), 0

    def read_pose(self):
        return self.pose

    def apply(self, v, omega, dt):
        self.applied += 1


def make(robot, pose):
    return Driver(pose)


def broken(robot, pose):
    raise OSError("no such device: /dev/ttyUSB0")


def no_apply(robot, pose):
    class Half:
        def read_pose(self):
            return (0.0, 0.0, 0.0)
    return Half()


def forgets_return(robot, pose):
    Driver(pose)


def two_argument_apply(robot, pose):
    class Old(Driver):
        def apply(self, v, omega):
            pass
    return Old(pose)


def nan_pose(robot, pose):
    d = Driver(pose)
    d.pose = (float("nan"), 0.0, 0.0)
    return d


def two_numbers(robot, pose):
    d = Driver(pose)
    d.pose = (1.0, 2.0)
    return d


class Stalls(Driver):
    """A robot that stops answering after 1.5 s at 100 Hz."""

    def apply(self, v, omega, dt):
        super().apply(v, omega, dt)
        if self.applied > 150:
            raise OSError("the robot stopped answering")


def stalls(robot, pose):
    return Stalls(pose)


class TakesThePose(Driver):
    """A class named where a factory belongs, as the README's Driver(pose) would be."""


def needs_a_port(robot, pose, port):
    return Driver(pose)


NOT_CALLABLE = 3
'''


@pytest.fixture()
def driver(tmp_path: Path) -> Path:
    path = tmp_path / "driver.py"
    path.write_text(textwrap.dedent(DRIVER))
    return path


def test_a_factory_in_a_file_makes_the_body_at_the_start_pose(driver: Path) -> None:
    spec = load_scenario("paper").robot("s1")
    body = make_body(load_body_factory(f"{driver}:make"), f"{driver}:make", spec, (1.0, 2.0, 0.5))
    assert body.read_pose() == (1.0, 2.0, 0.5)
    body.apply(0.1, 0.0, 0.01)
    assert body.applied == 1  # type: ignore[attr-defined]


def test_an_importable_module_is_named_by_its_import_name() -> None:
    spec = load_scenario("paper").robot("m")
    body = make_body(load_body_factory("swarm.body:simulated"), "swarm.body:simulated", spec, (0.3, -0.4, 0.0))
    assert body.read_pose() == (0.3, -0.4, 0.0)


def messages(driver: Path) -> dict[str, str]:
    return {
        "mydriver": "expected MODULE:NAME, e.g. mydriver:make_body or ./driver.py:make_body",
        "no_such_module_here:make": "no module named 'no_such_module_here'",
        f"{driver.parent / 'none.py'}:make": f"no file {driver.parent / 'none.py'}",
        f"{driver}:missing": f"{driver} has no missing",
        "./none.py:make": "no file ./none.py",
        f"{driver}:NOT_CALLABLE": "NOT_CALLABLE is an int, not a callable",
        f"{driver}:broken": "making the body of s1 failed: OSError: no such device: /dev/ttyUSB0",
        f"{driver}:no_apply": "the body has no apply()",
        f"{driver}:forgets_return": "forgets_return(robot, pose) returned None, not a body (a forgotten return?)",
        f"{driver}:two_argument_apply": "the body's apply takes (v, omega), but is called as apply(self, v, omega, "
                                        "dt)",
        f"{driver}:TakesThePose": "TakesThePose is a class taking (pose), but the body is made as "
                                  "TakesThePose(robot, pose) (the robot's scenario entry, its start pose): name a "
                                  "factory, e.g. def make(robot, pose): return TakesThePose(...)",
        f"{driver}:needs_a_port": "needs_a_port takes (robot, pose, port), but the body is made as "
                                  "needs_a_port(robot, pose) (the robot's scenario entry, its start pose): name a "
                                  "factory, e.g. def make(robot, pose): return needs_a_port(...)",
        f"{driver}:nan_pose": "read_pose() returned (nan, 0.0, 0.0), expected three finite numbers (x, y, theta) "
                              "within ±1e+06",
        f"{driver}:two_numbers": "read_pose() returned (1.0, 2.0), expected three finite numbers (x, y, theta) "
                                 "within ±1e+06",
    }


def test_each_mistake_names_the_option_and_what_is_wrong(driver: Path) -> None:
    spec = load_scenario("paper").robot("s1")
    for text, expected in messages(driver).items():
        with pytest.raises(BodyError) as info:
            make_body(load_body_factory(text), text, spec, spec.pose)
        assert str(info.value) == f"--body {text}: {expected}"


def test_a_broken_driver_file_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import serial_port_lib_that_is_not_here\n")
    with pytest.raises(BodyError) as info:
        load_body_factory(f"{bad}:make")
    assert str(info.value) == (f"--body {bad}:make: importing {bad} failed: ModuleNotFoundError: No module named "
                               "'serial_port_lib_that_is_not_here'")


def test_a_driver_file_imports_the_modules_beside_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A driver file in a folder of its own (the robot's package), named from elsewhere, as `python driver.py`
    would run it: its imports of the modules beside it work."""
    import sys

    monkeypatch.setattr(sys, "path", list(sys.path))  # this test's driver folder off the path after it
    folder = tmp_path / "robot"
    folder.mkdir()
    (folder / "wheel_limits_of_this_robot.py").write_text("V_MAX = 0.7\n")
    (folder / "driver.py").write_text(textwrap.dedent(DRIVER).replace(
        "class Driver:", "from wheel_limits_of_this_robot import V_MAX\n\n\nclass Driver:"))
    text = f"{folder / 'driver.py'}:make"
    spec = load_scenario("paper").robot("s1")
    assert make_body(load_body_factory(text), text, spec, spec.pose).read_pose() == spec.pose


def test_the_robot_program_refuses_a_bad_body_in_one_line_and_goes_on_with_a_good_one(driver: Path) -> None:
    assert refusal(robot("--body", f"{driver}:broken")) == (
        f"swarm: --body {driver}:broken: making the body of s1 failed: OSError: no such device: /dev/ttyUSB0")
    res = robot("--body", f"{driver}:make")
    assert res.returncode == 3 and "cannot reach a Zenoh router" in res.stderr, res  # past every check


def test_ctrl_c_while_the_driver_starts_is_one_line(tmp_path: Path) -> None:
    """A driver may wait for its robot when it starts (a serial port, a handshake): Ctrl-C then, no traceback."""
    import signal
    import subprocess
    import sys
    import time

    from tests.procs import ROOT, env, free_port

    driver = tmp_path / "slow_driver.py"
    started = tmp_path / "started"
    driver.write_text(f"import time\n\ndef make(robot, pose):\n    open({str(started)!r}, 'w').close()\n"
                      "    time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-m", "agents", "paper", "--id", "s1", "--connect",
                             f"tcp/127.0.0.1:{free_port()}", "--body", f"{driver}:make"], stderr=subprocess.PIPE,
                            text=True, env=env(), cwd=ROOT,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 30
        while not started.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert err.strip() == "swarm: robot s1: interrupted before it joined the swarm", err


UNICYCLE_DRIVER = '''
import os
from swarm.body import SimulatedUnicycle

class CountingUnicycle(SimulatedUnicycle):
    """The simulated unicycle, as a driver of the user's would be plugged in, leaving a mark per apply()."""

    def apply(self, v, omega, dt):
        super().apply(v, omega, dt)
        with open(os.environ["APPLIED_FILE"], "a") as f:
            f.write(".")

def make(robot, pose):
    return CountingUnicycle(pose, robot.noise)
'''


def test_a_swarm_with_a_body_of_the_user_s_reproduces_the_simulator(tmp_path: Path) -> None:
    """s2 started by hand with --body: its ticks drive that body (one apply() a tick), and a lockstep run with a body
    that moves as the simulated one does is the simulator's run."""
    import json
    import sys

    import numpy as np

    from swarm.record import merge_robot_files, read_trajectory
    from tests.procs import free_port, running, swarm_cmd
    from tests.test_swarm_processes import sim

    driver = tmp_path / "unicycle_driver.py"
    driver.write_text(UNICYCLE_DRIVER)
    applied = tmp_path / "applied"
    ep = f"tcp/127.0.0.1:{free_port()}"
    hand = tmp_path / "hand"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "4",
                           "--clock", "lockstep", "--listen", ep, "--out", str(tmp_path / "launch")),
                 tmp_path / "launch.log") as proc:
        with running([sys.executable, "-m", "agents", "paper", "--duration", "4", "--id", "s2", "--clock",
                      "lockstep", "--connect", ep, "--connect-timeout", "30", "--out", str(hand), "--body",
                      f"{driver}:make"], tmp_path / "s2.log", {"APPLIED_FILE": str(applied)}) as rob:
            rob.wait(timeout=90)
            assert rob.returncode == 0, (tmp_path / "s2.log").read_text()
        proc.wait(timeout=30)
    assert applied.read_text() == "." * 401  # one a tick, and the stop as the robot ends
    got, _ = merge_robot_files({"s2": hand / "s2.csv"}, ("s2",), 0.01)
    ref = read_trajectory(sim(tmp_path, "paper", "--duration", "4") / "trajectory.csv")
    want = ref.values[:, ref.ids.index("s2")]
    assert np.array_equal(got.t, ref.t)
    assert np.nanmax(np.abs(got.values[:, 0] - want)) <= 1e-9
    assert json.loads((tmp_path / "launch" / "summary.json").read_text())["failed"] == []


FAILING_DRIVER = '''
import os

class Driver:
    """A driver that works for a while, then fails as FAIL says: its odometry times out, or its motor controller
    goes away, or it reads a NaN."""

    def __init__(self, pose):
        self.pose, self.reads = tuple(pose), 0

    def read_pose(self):
        self.reads += 1  # the first read is the check before the robot joins: tick k is read k + 2
        if self.reads == 152 and os.environ["FAIL"] == "read_pose":
            raise OSError("odometry: serial read timed out on /dev/ttyUSB0")
        if self.reads == 152 and os.environ["FAIL"] == "nan":
            return (float("nan"), 0.0, 0.0)
        return self.pose

    def apply(self, v, omega, dt):
        if self.reads == 152 and os.environ["FAIL"] == "apply" and not hasattr(self, "failed"):
            self.failed = True
            raise ConnectionResetError("motor controller went away")

def make(robot, pose):
    return Driver(pose)
'''


@pytest.mark.parametrize(("fail", "said"), [
    ("read_pose", "read_pose() failed: OSError: odometry: serial read timed out on /dev/ttyUSB0"),
    ("apply", "apply() failed: ConnectionResetError: motor controller went away"),
    ("nan", "read_pose() returned (nan, 0.0, 0.0), expected three finite numbers (x, y, theta) within ±1e+06"),
])
def test_a_body_that_fails_during_the_run_is_one_line_naming_it_and_the_record_is_kept(
        tmp_path: Path, fail: str, said: str) -> None:
    import sys

    from tests.procs import free_port, running, swarm_cmd

    driver = tmp_path / "failing_driver.py"
    driver.write_text(FAILING_DRIVER)
    ep = f"tcp/127.0.0.1:{free_port()}"
    hand = tmp_path / "hand"
    log = tmp_path / "s2.log"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "4",
                           "--clock", "lockstep", "--listen", ep), tmp_path / "launch.log") as proc:
        with running([sys.executable, "-m", "agents", "paper", "--duration", "4", "--id", "s2", "--clock",
                      "lockstep", "--connect", ep, "--connect-timeout", "30", "--out", str(hand), "--body",
                      f"{driver}:make"], log, {"FAIL": fail}) as rob:
            rob.wait(timeout=90)
        proc.wait(timeout=30)
    out = log.read_text()
    assert rob.returncode == 4 and "Traceback" not in out, out
    assert out.strip().splitlines() == [f"swarm: --body {driver}:make: {said}"], out
    rows = (hand / "s2.csv").read_text().splitlines()
    assert rows[-1].startswith("1.49,s2,"), rows[-1]  # every tick before the failing one, recorded
    counters = json.loads((hand / "s2.json").read_text())  # its own file says why it ended, not only its output
    assert counters["failure"] == f"--body {driver}:make: {said}" and counters["closed"], counters


LOGGING_DRIVER = '''
import os

class Driver:
    """A driver that logs each command it is sent, as a real robot's motor controller would hold it."""

    def __init__(self, pose):
        self.pose, self.log = tuple(pose), open(os.environ["APPLY_LOG"], "w")

    def read_pose(self):
        return self.pose

    def apply(self, v, omega, dt):
        self.log.write(f"{v} {omega}\\n")
        self.log.flush()

def make(robot, pose):
    return Driver(pose)
'''


def test_a_body_is_told_to_stand_still_when_its_robot_is_stopped(tmp_path: Path) -> None:
    """Ctrl-C of a hand-started robot: a real robot's driver holds the last speed it was sent, so the robot must
    send (0, 0) before it goes, or the robot drives on."""
    import signal
    import sys
    import time

    from tests.procs import free_port, running, swarm_cmd

    driver = tmp_path / "logging_driver.py"
    driver.write_text(LOGGING_DRIVER)
    applied = tmp_path / "applied"
    ep = f"tcp/127.0.0.1:{free_port()}"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "30",
                           "--listen", ep), tmp_path / "launch.log") as proc:
        with running([sys.executable, "-m", "agents", "paper", "--duration", "30", "--id", "s2", "--connect", ep,
                      "--connect-timeout", "30", "--body", f"{driver}:make"], tmp_path / "s2.log",
                     {"APPLY_LOG": str(applied)}) as rob:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and rob.poll() is None and (
                    not applied.exists() or len(applied.read_text().splitlines()) < 100):
                time.sleep(0.1)
            rob.send_signal(signal.SIGINT)
            rob.wait(timeout=30)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    lines = applied.read_text().splitlines()
    assert len(lines) > 100 and lines[-2] != "0.0 0.0", lines[-3:]  # it was driving
    assert lines[-1] == "0.0 0.0", (tmp_path / "s2.log").read_text()


def test_a_body_without_reset_stays_where_it_is_at_the_swarms_reset_and_the_robot_goes_on(tmp_path: Path) -> None:
    """The dashboard's Reset puts simulated robots back at their scenario poses; a driver with no reset(pose)
    cannot be put back, so its robot says so in its log and starts over from where the robot stands."""
    import sys
    import time

    import zenoh

    from launch.zenoh_config import client_config
    from swarm.messages import ControlMessage, control_key
    from tests.procs import free_port, running, swarm_cmd

    driver = tmp_path / "logging_driver.py"
    driver.write_text(LOGGING_DRIVER)
    applied = tmp_path / "applied"
    ep = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "s2.log"

    def applies() -> int:
        return len(applied.read_text().splitlines()) if applied.exists() else 0

    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "12",
                           "--listen", ep), tmp_path / "launch.log") as proc:
        with running([sys.executable, "-m", "agents", "paper", "--duration", "12", "--id", "s2", "--connect", ep,
                      "--connect-timeout", "30", "--body", f"{driver}:make", "--out", str(tmp_path / "hand")], log,
                     {"APPLY_LOG": str(applied)}) as rob:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and rob.poll() is None and applies() < 100:
                time.sleep(0.1)
            session = zenoh.open(client_config([ep]))
            try:
                session.put(control_key("paper", "reset"), ControlMessage("reset", sender="test").encode())
                said = "robot s2: Reset: its body has no reset(pose), so it starts over from where it is"
                deadline = time.monotonic() + 10
                while time.monotonic() < deadline and said not in log.read_text():
                    time.sleep(0.05)
                at_reset = applies()
            finally:
                session.close()
            rob.wait(timeout=60)
        proc.wait(timeout=30)
    assert said in log.read_text(), log.read_text()
    assert rob.returncode == 0 and "Traceback" not in log.read_text(), log.read_text()
    assert applies() > at_reset + 100, (at_reset, applies())  # it went on driving after the reset
    events = json.loads((tmp_path / "hand" / "s2.json").read_text())["events"]
    assert [what for _, what in events].count("reset") == 1, events


SLOW_OR_HANGING = '''
import time

class Driver:
    def __init__(self, pose, pause, hang_at):
        self.pose, self.pause, self.hang_at, self.calls = tuple(pose), pause, hang_at, 0

    def read_pose(self):
        return self.pose

    def apply(self, v, omega, dt):
        self.calls += 1
        time.sleep(1000.0 if self.calls == self.hang_at else self.pause)


def slow(robot, pose):
    return Driver(pose, 0.03, 0)


def hangs(robot, pose):
    return Driver(pose, 0.0, 100)
'''


def test_a_body_too_slow_for_dt_is_said_and_one_that_hangs_stops_on_a_second_ctrl_c(tmp_path: Path) -> None:
    """A driver whose apply() takes 30 ms at dt = 10 ms ran a third of its ticks, all late, without a word; one
    whose apply() never returns outlived Ctrl-C and SIGTERM (the first stop waits for the tick to end)."""
    import signal
    import subprocess
    import sys
    import time

    from tests.procs import ROOT, env, free_port, running, swarm_cmd, wait_for

    (tmp_path / "drv.py").write_text(SLOW_OR_HANGING)
    ep = f"tcp/127.0.0.1:{free_port()}"
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "4",
                           "--listen", ep), tmp_path / "launch.log") as proc:
        assert wait_for(lambda: "start it with" in (tmp_path / "launch.log").read_text(), 30)
        hand = [sys.executable, "-m", "agents", "paper", "--duration", "4", "--id", "s2", "--connect", ep]
        slow = subprocess.run([*hand, "--body", f"{tmp_path / 'drv.py'}:slow"], capture_output=True, text=True,
                              timeout=60, env=env(), cwd=ROOT)
        proc.wait(timeout=60)
    assert slow.returncode == 0, slow.stderr
    assert re.search(r"^robot s2: warning: it ran \d+ ticks late for \d+ of them and skipped \d+: its tick "
                     r"\(control, messages and its body's apply\(\)\) took longer than dt = 0\.01 s", slow.stderr,
                     re.M), slow.stderr
    with running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--skip", "s2", "--duration", "20",
                           "--listen", ep), tmp_path / "launch2.log"):
        assert wait_for(lambda: "start it with" in (tmp_path / "launch2.log").read_text(), 30)
        log = tmp_path / "s2.log"
        with running([*hand, "--duration", "20", "--body", f"{tmp_path / 'drv.py'}:hangs", "--out",
                      str(tmp_path / "hand")], log) as robot:
            record = tmp_path / "hand" / "s2.csv"
            assert wait_for(lambda: record.exists() and record.read_text().count("\n") >= 98, 30), log.read_text()
            time.sleep(0.5)  # in apply() for good
            robot.send_signal(signal.SIGINT)
            time.sleep(1.0)
            assert robot.poll() is None  # the first waits for the tick to end
            robot.send_signal(signal.SIGINT)
            assert robot.wait(timeout=10) == 130, log.read_text()
    assert "robot s2: stopped at once by a second SIGINT, in the middle of its tick" in log.read_text()
