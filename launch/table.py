"""The launcher's live terminal table (rich).

The layout is chosen at every refresh from the width rich renders it at (the terminal's, ``console.width``):
full headers in boxes when they fit, then short headers without boxes (an 80-column terminal), then, narrower
still, the least important columns left out (the caption says which). Numbers have 3 significant digits and
short exponents (``1.23e-5``), so that no cell is ever cut to an ellipsis. In a terminal, the rows shown are
also capped by its height, so that the progress line stays on screen."""

from __future__ import annotations

import argparse
import math
import re
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from rich import box
from rich.cells import cell_len
from rich.console import Console, ConsoleOptions, RenderResult
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from swarm.scenario import Scenario

STATE_STYLE = {"ok": "green", "stale": "yellow", "hold": "yellow", "lost": "red", "dead": "red", "failed": "red",
               "stopped": "dim", "paused": "cyan", "no router": "magenta", "never joined": "yellow"}
MAX_ROWS = 40
MIN_ROWS = 3  # rows kept however short the terminal
GONE = ("dead", "failed", "stopped")  # robots no longer in the run: they do not hold the swarm's time back
BAR_WIDTH = 50
MAX_CAPTION_LINES = 3  # the robots not shown are named in at most this many lines, else counted by state


def num(v: float | None, sig: int = 3) -> str:
    """v to ``sig`` significant digits, short: 0.0123, 1.23, 123, 1.23e-5, 1.23e4; "-" when there is none."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if math.isinf(v) or v == 0:
        return format(v, "g")
    s = format(v, f".{sig - 1}e") if abs(v) < 0.01 else format(v, f".{sig}g")
    if "e" not in s:
        return s
    mantissa, exponent = s.split("e")
    if "." in mantissa:
        mantissa = mantissa.rstrip("0").rstrip(".")
    return f"{mantissa}e{int(exponent)}"


def count(v: float | None) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else str(int(v))


def percent(rate: float | None) -> str:
    """A share as a percentage, 2 significant digits below 10 % (0.52 %, 3.1 %) and whole above (14 %, 100 %:
    two digits would write 100 as 1e2)."""
    if rate is None or math.isnan(rate):
        return "-"
    p = rate * 100
    return (num(p, 2) if abs(p) < 9.95 else f"{p:.0f}") + "%"


@dataclass(frozen=True)
class Column:
    key: str
    header: str  # when there is room
    short: str  # in a narrow terminal
    cell: Callable[[dict[str, Any]], str]


COLUMNS = (
    Column("robot", "robot", "id", lambda r: r["id"]),
    Column("parent", "parent", "par", lambda r: r["parent"] or "-"),
    Column("tick", "tick", "tick", lambda r: str(r["tick"]) if r["tick"] >= 0 else "-"),  # -1: none yet
    Column("Hz", "Hz", "Hz", lambda r: num(r["rate_hz"])),
    Column("misses", "misses", "miss", lambda r: count(r["deadline_misses"])),
    Column("latency", "latency ms", "lat ms", lambda r: num(r["latency_p50_ms"])),
    Column("drops", "drops", "drop", lambda r: percent(r["drop_rate"])),
    Column("rejected", "rejected", "rej", lambda r: count(r["rejected"])),
    Column("e12", "|(e1,e2)|", "|e12|", lambda r: num(r["e12"])),
    Column("e3", "|e3|", "|e3|", lambda r: num(r["e3"])),
    Column("state", "state", "state", lambda r: r["state"]),
)
# Left out one after the other when even the short headers do not fit, the least telling first: rejected
# messages are 0 unless something is misconfigured or attacking, a rate or latency that matters shows in the
# misses, and the parent is the scenario's; in a very narrow terminal the progress bar stands for the ticks, and
# |(e1,e2)| and the state are what is left.
DROP_ORDER = ("rejected", "Hz", "latency", "parent", "misses", "drops", "tick", "e3")


@dataclass(frozen=True)
class Layout:
    short: bool
    boxed: bool
    dropped: tuple[str, ...] = ()


LAYOUTS = (
    Layout(short=False, boxed=True),
    Layout(short=True, boxed=True),
    *(Layout(short=True, boxed=False, dropped=DROP_ORDER[:i]) for i in range(len(DROP_ORDER) + 1)),
)


def swarm_tick(rows: list[dict[str, Any]]) -> int:
    """Ticks the run has made: up to the slowest robot still in it. A killed or stopped robot's last tick does
    not hold it back; when no robot is left in the run, the newest tick any robot reached."""
    running = [int(r["tick"]) for r in rows if r["tick"] >= 0 and r["state"] not in GONE]
    if running:
        return min(running) + 1
    ticks = [int(r["tick"]) for r in rows if r["tick"] >= 0]
    return max(ticks) + 1 if ticks else 0


def id_ranges(ids: Iterable[str]) -> str:
    """"s4 s7 s8 s9 s10" as "s4 s7–s10": runs of 3 or more consecutive numbered ids in one."""
    out: list[str] = []
    run: list[tuple[str, str, int]] = []

    def flush() -> None:
        if len(run) >= 3:
            out.append(f"{run[0][0]}–{run[-1][0]}")
        else:
            out.extend(i for i, _, _ in run)
        run.clear()

    for rid in ids:
        m = re.fullmatch(r"(.*?)(\d+)", rid)
        if m is None:
            flush()
            out.append(rid)
            continue
        prefix, n = m.group(1), int(m.group(2))
        if run and (run[-1][1] != prefix or run[-1][2] + 1 != n):
            flush()
        run.append((rid, prefix, n))
    flush()
    return " ".join(out)


class Frame:
    """One refresh of the live display; lays itself out for the width (and a terminal's height) it gets."""

    def __init__(self, sc: Scenario, rows: list[dict[str, Any]], wall: float, clock: str,
                 note: str | None = None) -> None:
        self.sc, self.rows, self.wall, self.note = sc, rows, wall, note
        self.title = f"swarm {sc.name} ({clock})"
        self.cells = {id(r): [c.cell(r) for c in COLUMNS] for r in rows}

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        width = options.max_width
        progress = self.progress(width)
        n = min(len(self.rows), MAX_ROWS)
        while True:
            shown, hidden = self.split(n)
            layout, table_width = self.layout(shown, width)
            notes = self.notes(console, hidden, layout, table_width)
            if not console.is_terminal or n <= MIN_ROWS:
                break
            # Lines on screen: title, table (rows, header, rules), caption, progress; and the cursor's.
            lines = (self.wrapped(console, [self.title, *notes], table_width) + n + (4 if layout.boxed else 2)
                     + len(console.render_lines(progress, options, pad=False)) + 1)
            if lines <= options.size.height:
                break
            n = max(MIN_ROWS, n - (lines - options.size.height))
        yield self.table(shown, layout, notes)
        yield progress

    def split(self, n: int) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        if n >= len(self.rows):
            return self.rows, []
        ordered = sorted(self.rows, key=lambda r: r["state"] == "ok")  # problems first
        return ordered[:n], ordered[n:]

    def layout(self, shown: list[dict[str, Any]], width: int) -> tuple[Layout, int]:
        """The first layout that fits ``width`` (else the narrowest), and its width. Counted here: rich's own
        measurement of every candidate table took a third of a second a frame for 40 rows."""
        content = [max([cell_len(self.cells[id(r)][i]) for r in shown], default=0) for i in range(len(COLUMNS))]
        fit = LAYOUTS[-1], 0
        for layout in LAYOUTS:
            cols = [(c, w) for c, w in zip(COLUMNS, content, strict=True) if c.key not in layout.dropped]
            inner = sum(max(w, cell_len(c.short if layout.short else c.header)) for c, w in cols)
            # boxed: a rule and a space either side of every cell; else one space after it and a space between
            total = inner + (3 * len(cols) + 1 if layout.boxed else 2 * len(cols) - 1)
            fit = layout, total
            if total <= width:
                break
        return fit[0], min(fit[1], width)

    def notes(self, console: Console, hidden: list[dict[str, Any]], layout: Layout, width: int) -> list[str]:
        notes = [self.note] if self.note else []
        if hidden:
            by_state: dict[str, list[str]] = {}
            for r in hidden:
                by_state.setdefault(r["state"], []).append(r["id"])
            head = f"{len(hidden)} more robots not shown (problems first): "
            note = head + "; ".join(f"{s} {id_ranges(ids)}" for s, ids in by_state.items())
            if self.wrapped(console, [note], width) > MAX_CAPTION_LINES:  # too many to name: count them
                note = head + ", ".join(f"{len(ids)} {s}" for s, ids in by_state.items())
            notes.append(note)
        if layout.dropped:
            notes.append("too narrow for: " + ", ".join(c.short for c in COLUMNS if c.key in layout.dropped))
        return notes

    @staticmethod
    def wrapped(console: Console, texts: list[str], width: int) -> int:
        return sum(len(Text(t).wrap(console, max(1, width))) for t in texts)

    def table(self, shown: list[dict[str, Any]], layout: Layout, notes: list[str]) -> Table:
        keep = [i for i, c in enumerate(COLUMNS) if c.key not in layout.dropped]
        if layout.boxed:
            table = Table(title=self.title, expand=False)
        else:  # two spaces between columns, a rule under the headers
            table = Table(title=self.title, expand=False, box=box.SIMPLE_HEAD, show_edge=False,
                          padding=(0, 1, 0, 0))
        for i in keep:
            table.add_column(COLUMNS[i].short if layout.short else COLUMNS[i].header, justify="right",
                             overflow="fold")
        state = [c.key for c in COLUMNS].index("state")
        for r in shown:
            cells = self.cells[id(r)]
            table.add_row(*(Text(cells[i], style=STATE_STYLE.get(r["state"], "")) if i == state else cells[i]
                            for i in keep))
        if notes:
            table.caption = "\n".join(notes)
        return table

    def progress(self, width: int) -> Table:
        """The bar, and the swarm's and the wall's time: on one line if it fits, else the bar above."""
        done = swarm_tick(self.rows)
        t, duration = done * self.sc.dt, self.sc.duration
        text = Text(f"t = {t:6.1f} / {duration:g} s   wall {self.wall:5.1f} s")
        if len(text) > width:
            text = Text(f"t {t:.1f}/{duration:g} s wall {self.wall:.1f} s")
        bar_width = min(BAR_WIDTH, width - len(text) - 1)
        grid = Table.grid(padding=(0, 1, 0, 0))
        if bar_width >= 10:
            grid.add_row(ProgressBar(total=self.sc.ticks, completed=done, width=bar_width), text)
        else:  # a ProgressBar ends no line of its own: in a grid, the text goes below it
            grid.add_row(ProgressBar(total=self.sc.ticks, completed=done, width=min(BAR_WIDTH, width)))
            grid.add_row(text)
        return grid


def render(sc: Scenario, rows: list[dict[str, Any]], start: float, args: argparse.Namespace,
           note: str | None = None) -> Frame:
    return Frame(sc, rows, time.monotonic() - start, args.clock, note)
