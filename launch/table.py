"""The launcher's live terminal table (rich)."""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

from rich.console import Group
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from swarm.scenario import Scenario

STATE_STYLE = {"ok": "green", "stale": "yellow", "hold": "yellow", "lost": "red", "stopped": "dim", "paused": "cyan"}
MAX_ROWS = 40
GONE = ("lost", "stopped")  # robots no longer in the run: they do not hold the swarm's time back


def _f(v: float, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def swarm_tick(rows: list[dict[str, Any]]) -> int:
    """Ticks the run has made: up to the slowest robot still in it. A killed or stopped robot's last tick does
    not hold it back; when no robot is left in the run, the newest tick any robot reached."""
    running = [r["tick"] for r in rows if r["tick"] >= 0 and r["state"] not in GONE]
    if running:
        return min(running) + 1
    ticks = [r["tick"] for r in rows if r["tick"] >= 0]
    return max(ticks) + 1 if ticks else 0


def render(sc: Scenario, rows: list[dict[str, Any]], start: float, args: argparse.Namespace) -> Group:
    table = Table(title=f"swarm {sc.name} ({args.clock})", expand=False)
    for col in ("robot", "parent", "tick", "Hz", "misses", "latency ms", "drops", "rejected", "|(e1,e2)|", "|e3|",
                "state"):
        table.add_column(col, justify="right")
    shown = rows if len(rows) <= MAX_ROWS else sorted(rows, key=lambda r: r["state"] == "ok")[:MAX_ROWS]
    for r in shown:
        table.add_row(
            r["id"], r["parent"] or "-", str(r["tick"]), _f(r["rate_hz"], ".1f"), _f(r["deadline_misses"], ".0f"),
            _f(r["latency_p50_ms"], ".2f"), _f(r["drop_rate"] * 100 if r["drop_rate"] == r["drop_rate"] else
                                                 float("nan"), ".1f") + ("%" if r["drop_rate"] == r["drop_rate"]
                                                                          else ""),
            _f(r["rejected"], ".0f"), _f(r["e12"], ".2e"), _f(r["e3"], ".2e"),
            Text(r["state"], style=STATE_STYLE.get(r["state"], "")),
        )
    if len(rows) > MAX_ROWS:
        table.caption = f"{len(rows) - MAX_ROWS} more robots not shown (problems first)"
    done = swarm_tick(rows)
    total = sc.ticks
    bar = ProgressBar(total=total, completed=done, width=50)
    line = Text(f" t = {done * sc.dt:6.1f} / {sc.duration:g} s   wall {time.monotonic() - start:5.1f} s")
    return Group(table, Group(bar, line))
