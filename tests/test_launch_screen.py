"""What stays on a terminal's screen while the launcher's live table redraws itself: lines about the run printed
during it must stay above the table, not be drawn over at its next refresh."""

from __future__ import annotations

import io
import re
from pathlib import Path

from rich.console import Console

from launch.cli import build_parser
from launch.launch_cmd import Launch, exit_words, last_record_time
from launch.processes import Child
from launch.watch import RobotView, SwarmWatch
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
    """A child process that runs for ``runs`` polls, then has ended with ``rc``."""

    def __init__(self, rc: int | None, runs: int = 0) -> None:
        self.rc, self.runs = rc, runs
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.runs > 0:
            self.runs -= 1
            return None
        self.returncode = self.rc
        return self.rc


def child(tmp: Path, name: str, proc: FakeProc, output: str = "") -> Child:
    log_path = tmp / f"{name}.log"
    log_path.write_text(output)
    return Child(name, proc, log_path, log_path.open("ab"))  # type: ignore[arg-type]


def watched_launch(tmp: Path, robots: dict[str, tuple[FakeProc, str]]) -> tuple[Launch, io.StringIO]:
    """A launch of the paper's swarm whose robots are fake processes, its table and error lines on one terminal."""
    args = build_parser().parse_args(["launch", "paper", "--no-dashboard", "--out", str(tmp / "run")])
    sc = load_scenario("paper")
    term = io.StringIO()
    console = Console(file=term, force_terminal=True, width=WIDTH, height=40, color_system=None)
    errors = Console(file=term, force_terminal=True, width=WIDTH, color_system=None, soft_wrap=True, highlight=False)
    launch = Launch(args, sc, console, errors)
    launch.swarm_watch = SwarmWatch(session=None, swarm=sc.name,  # type: ignore[arg-type]
                                    robots={r.id: RobotView(r.id, r.parent) for r in sc.robots})
    launch.robots = {rid: child(tmp, rid, proc, out) for rid, (proc, out) in robots.items()}
    launch.clock = child(tmp, "clock", FakeProc(None))
    return launch, term


def test_a_robot_s_death_stays_on_screen_above_the_live_table(tmp_path: Path) -> None:
    """Printed by another console than the table's, "robot s1 died ..." was erased by the table's next refresh;
    a killed robot is now named with its signal and the swarm time of its last recorded tick, and its last output
    only when it left some."""
    launch, term = watched_launch(tmp_path, {
        "m": (FakeProc(0, runs=6), ""),
        "s1": (FakeProc(-9), ""),
        "s2": (FakeProc(4, runs=2), "robot s2: starting\nswarm: robot s2: no clock on swarm/paper/clock after 90 s\n"),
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
