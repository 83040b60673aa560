"""What stays on a terminal's screen while the launcher's live table redraws itself: lines about the run printed
during it must stay above the table, not be drawn over at its next refresh."""

from __future__ import annotations

import io
import re
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from rich.console import Console

from launch.cli import build_parser
from launch.launch_cmd import Launch, exit_words, last_record_time
from launch.processes import Child
from launch.watch import RobotView, SwarmWatch
from swarm.messages import StatusMessage
from swarm.scenario import load_scenario
from tests.procs import remove_run_folder  # noqa: F401 - the run's folder goes after each test

WIDTH = 200
CSI = re.compile(r"\x1b\[([?0-9;]*)([A-Za-z])")


class Screen:
    """The little of a terminal that rich's live display uses: text, newlines, carriage returns, the cursor moved
    up and down, lines erased. Every line printed stays (as in the scrollback) unless it is erased."""

    def __init__(self, width: int) -> None:
        self.width = width
        self.lines: list[list[str]] = [[]]
        self.row = self.col = 0

    def feed(self, text: str) -> None:
        i = 0
        while i < len(text):
            m = CSI.match(text, i)
            if m:
                self.csi(m.group(1), m.group(2))
                i = m.end()
                continue
            c = text[i]
            i += 1
            if c == "\n":  # a tty's output turns it into CR LF
                self.down(1)
                self.col = 0
            elif c == "\r":
                self.col = 0
            elif c >= " ":
                if self.col >= self.width:
                    self.down(1)
                    self.col = 0
                line = self.lines[self.row]
                line.extend(" " * (self.col + 1 - len(line)))
                line[self.col] = c
                self.col += 1

    def down(self, n: int) -> None:
        self.row += n
        while len(self.lines) <= self.row:
            self.lines.append([])

    def csi(self, params: str, final: str) -> None:
        n = int(params) if params.isdigit() else None
        if final == "A":
            self.row = max(0, self.row - (n or 1))
        elif final == "B":
            self.down(n or 1)
        elif final == "G":
            self.col = (n or 1) - 1
        elif final == "K":
            line = self.lines[self.row]
            if n == 2:
                line.clear()
            elif not n:
                del line[self.col:]
            else:
                line[:self.col + 1] = " " * min(len(line), self.col + 1)

    def text(self) -> str:
        return "\n".join("".join(line).rstrip() for line in self.lines)


class FakeProc:
    """A child process that runs for ``runs`` s, then has ended with ``rc``."""

    def __init__(self, rc: int | None, runs: float = 0.0) -> None:
        self.rc, self.end = rc, time.monotonic() + runs
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if time.monotonic() < self.end:
            return None
        self.returncode = self.rc
        return self.rc


class FakeInfo:
    """A session's info whose router is there, or not, as ``up`` says at each call (its last value from then on);
    ``on_change(up)`` is called as it changes, as a session's subscribers hear of it."""

    def __init__(self, up: list[bool]) -> None:
        self.up = up
        self.was = up[0]
        self.on_change: Callable[[bool], None] = lambda up: None

    def routers_zid(self) -> list[str]:
        up = self.up.pop(0) if len(self.up) > 1 else self.up[0]
        if up != self.was:
            self.was = up
            self.on_change(up)
        return ["router"] if up else []

    def peers_zid(self) -> list[str]:
        return []


class FakeSession:
    def __init__(self, up: list[bool] | None = None) -> None:
        self.info = FakeInfo(up or [True])


def child(tmp: Path, name: str, proc: FakeProc, output: str = "") -> Child:
    log_path = tmp / f"{name}.log"
    log_path.write_text(output)
    return Child(name, proc, log_path, log_path.open("ab"))  # type: ignore[arg-type]


def watched_launch(tmp: Path, robots: dict[str, tuple[FakeProc, str]], router: list[bool] | None = None,
                   options: tuple[str, ...] = ()) -> tuple[Launch, io.StringIO]:
    """A launch of the paper's swarm whose robots are fake processes, its table and error lines on one terminal;
    ``router``: whether its session has its router at each poll."""
    args = build_parser().parse_args(["launch", "paper", "--no-dashboard", "--out", str(tmp / "run"), *options])
    args.speed = 1.0  # as run() has it
    sc = load_scenario("paper")
    term = io.StringIO()
    console = Console(file=term, force_terminal=True, width=WIDTH, height=40, color_system=None)
    errors = Console(file=term, force_terminal=True, width=WIDTH, color_system=None, soft_wrap=True, highlight=False)
    launch = Launch(args, sc, console, errors)
    launch.swarm_watch = SwarmWatch(session=FakeSession(router), swarm=sc.name,  # type: ignore[arg-type]
                                    robots={r.id: RobotView(r.id, r.parent) for r in sc.robots})
    launch.robots = {rid: child(tmp, rid, proc, out) for rid, (proc, out) in robots.items()}
    launch.clock = child(tmp, "clock", FakeProc(None))
    return launch, term


def test_a_robot_s_death_stays_on_screen_above_the_live_table(tmp_path: Path) -> None:
    """Printed by another console than the table's, "robot s1 died ..." was erased by the table's next refresh;
    a killed robot is now named with its signal and the swarm time of its last recorded tick, and its last output
    only when it left some."""
    launch, term = watched_launch(tmp_path, {
        "m": (FakeProc(0, runs=1.5), ""),
        "s1": (FakeProc(-9), ""),
        "s2": (FakeProc(4, runs=0.5), "robot s2: starting\nswarm: robot s2: no clock on swarm/paper/clock after 90 s"),
    })
    records = launch.run_dir / "robots"
    records.mkdir(parents=True)
    (records / "s1.csv").write_text("7.29,s1" + ",0.5" * 11 + "\n7.3,s1" + ",0.5" * 11 + "\n7.31,s1,0.5")
    try:
        launch.watch()
    finally:
        for c in [*launch.robots.values(), launch.clock]:
            c.log.close()
    screen = Screen(WIDTH)
    screen.feed(term.getvalue())
    shown = screen.text()
    assert "robot s1 was killed (SIGKILL) at t = 7.30 s\n" in shown, shown
    assert "robot s1 was killed (SIGKILL) at t = 7.30 s; its" not in shown  # it said nothing
    assert ("robot s2 exited with code 4 before its first tick; its last output: swarm: robot s2: no clock on "
            f"swarm/paper/clock after 90 s (its log: {tmp_path / 's2.log'})") in " ".join(shown.split()), shown
    assert launch.failed == ["s1", "s2"]


def test_a_router_that_goes_away_and_comes_back_is_told_and_fails_the_run(tmp_path: Path) -> None:
    """The router went away for 2 s and came back: every robot showed "dead" (their tokens go with the router) and
    nothing named the router; now a line says it went and one that it is back, robots still running are "no
    router" meanwhile, and the run counts as failed."""
    polls = [True] * 3 + [False] * 8 + [True]  # one a refresh, 4 a second
    launch, term = watched_launch(tmp_path, {rid: (FakeProc(0, runs=4.5), "") for rid in ("m", "s1", "s2")}, polls,
                                  ("--connect", "tcp/127.0.0.1:7447"))
    watch = launch.swarm_watch
    assert watch is not None
    for v in watch.robots.values():
        v.alive = v.ever_alive = True
        v.status, v.status_wall = StatusMessage(v.id, v.parent, "ok", 440, 4.4), time.monotonic()

    def tokens(up: bool) -> None:  # all go with the router, and are not back before the robots end
        for v in watch.robots.values():
            v.alive = False
            v.gone_at = time.monotonic()

    watch.session.info.on_change = tokens  # type: ignore[attr-defined]
    try:
        launch.watch()
    finally:
        for c in [*launch.robots.values(), launch.clock]:
            c.log.close()
    raw = term.getvalue()
    screen = Screen(WIDTH)
    screen.feed(raw)
    shown = screen.text()
    went = re.search(r"the Zenoh router at tcp/127\.0\.0\.1:7447 went away at t = (\d\.\d) s: robots cannot hear "
                     r"each other until it is back\n", shown)
    back = re.search(r"the Zenoh router at tcp/127\.0\.0\.1:7447 is back at t = (\d\.\d) s, after (\d\.\d) s away: "
                     r"robots reconnect by themselves\n", shown)
    assert went and back, shown
    # Its last status said 4.4 s, 0.75 s before the router went: in real time the swarm's time moved on since.
    lost, back_at, away = float(went.group(1)), float(back.group(1)), float(back.group(2))
    assert 4.9 <= lost <= 5.6 and 1.5 <= away <= 3.0 and back_at == pytest.approx(lost + away, abs=0.11), shown
    assert "no router" in raw and f"no Zenoh router since t = {lost:.1f} s: a row is its robot's last status" in raw
    assert "dead" not in raw
    states = [ln.rstrip(" │").rsplit("│", 1)[-1].strip() for ln in shown.splitlines() if re.match(r"│ +(m|s\d+) │", ln)]
    assert states == ["done"] * 3, shown  # ended with exit code 0, their last statuses unheard
    assert launch.failed == ["router"]
    [outage] = launch.outages  # in swarm time: in real time it goes on without the router
    assert outage["lost_at"] == pytest.approx(lost, abs=0.05), outage
    assert outage["back_at"] == pytest.approx(outage["lost_at"] + away, abs=0.06), outage


def test_exit_codes_are_told_in_words() -> None:
    assert exit_words(-9) == "was killed (SIGKILL)"
    assert exit_words(-15) == "was killed (SIGTERM)"
    assert exit_words(-200) == "was killed (signal 200)"
    assert exit_words(3) == "exited with code 3"


def test_the_last_recorded_tick_is_read_from_the_record_s_end(tmp_path: Path) -> None:
    path = tmp_path / "s1.csv"
    assert last_record_time(path) is None
    path.write_text("".join(f"{k / 100:.2f},s1" + ",1.5" * 11 + "\n" for k in range(5000)) + "49.99,s1,1.")
    assert last_record_time(path) == 49.99
    path.write_text("0.00,s1,1.")
    assert last_record_time(path) is None
