"""The launcher's live table (launch/table.py) as a terminal shows it: every cell whole at 80, 100 and 160
columns, every robot accounted for, and the swarm's time in the header."""

from __future__ import annotations

import argparse
import io
import math
import random
import re
import time

import pytest
from rich.console import Console

from launch import table
from launch.table import render
from launch.watch import STALE_AFTER, SwarmWatch
from swarm.messages import StatusMessage
from swarm.scenario import Scenario, load_scenario, with_generated_formation

STATES = {"ok", "stale", "hold", "lost", "dead", "stopped", "paused", "starting", "done"}


def watched(sc: Scenario, ticks: dict[str, int], states: dict[str, str] | None = None, seed: int = 1) -> SwarmWatch:
    """A SwarmWatch (without a session) as it stands when every robot has published status at its tick: counters
    of a real-time run, errors from the start's 8.7 m down to 1e-5 m. states: "stale", "dead" (its token gone) or
    a robot's own."""
    rng = random.Random(seed)
    now = time.monotonic()
    w = SwarmWatch(session=None, swarm=sc.name)  # type: ignore[arg-type]
    for r in sc.robots:
        v = w._view(r.id)
        v.parent, v.alive, v.ever_alive = r.parent, True, True
        state = (states or {}).get(r.id, "ok")
        v.status = StatusMessage(
            id=r.id, parent=r.parent, state=state if state in ("ok", "hold", "done", "stopped", "paused") else "ok",
            k=ticks.get(r.id, 2999), t=ticks.get(r.id, 2999) * sc.dt, counters={
                "ticks": float(ticks.get(r.id, 2999) + 1), "delivered": float(ticks.get(r.id, 2999) - 300),
                "deadline_misses": float(rng.randrange(0, 40)), "latency_p50_ms": rng.uniform(0.2, 1.6),
                **({"drop_rate": rng.choice([0.0, 0.0123, 0.3])} if r.parent else {}),
                "rejected_total": 0.0, "last_e12": 8.7312 * 10.0 ** -rng.uniform(0, 6),
                "last_e3": 1.2345 * 10.0 ** -rng.uniform(0, 6)})
        v.status_wall = now - (2 * STALE_AFTER if state == "stale" else 0.1)
        v.rate_hz = rng.uniform(99.0, 101.0)
        if state == "dead":
            v.alive = False
    return w


def shown(sc: Scenario, rows: list[dict], width: int, height: int | None) -> str:
    """The frame as a terminal of that size shows it (height None: a pipe, which gets the whole table)."""
    console = Console(width=width, height=height or 25, record=True, force_terminal=height is not None,
                      color_system="truecolor" if height is not None else None, file=io.StringIO())
    console.print(render(sc, rows, time.monotonic() - 10.04, argparse.Namespace(clock="realtime")))
    return console.export_text()


def expand(token: str) -> list[str]:
    """"s41–s44" -> s41 s42 s43 s44; an id stays itself."""
    m = re.fullmatch(r"(\D*)(\d+)–\1(\d+)", token)
    return [token] if m is None else [f"{m[1]}{i}" for i in range(int(m[2]), int(m[3]) + 1)]


def robots_seen(text: str, ids: set[str]) -> dict[str, str]:
    """id -> state, from the table's rows and from the caption that names the robots not shown."""
    seen = {}
    for line in text.splitlines():
        cells = line.replace("│", " ").replace("┃", " ").split()
        if cells and cells[0] in ids:
            seen[cells[0]] = cells[-1]
    caption = re.search(r"not shown \(problems first\): (.*?)(?:too narrow|━)", " ".join(text.splitlines()))
    state = None
    for token in (caption[1].replace(";", " ").split() if caption else []):
        if token in STATES:
            state = token
            continue
        for rid in expand(token):
            assert rid not in seen, f"{rid} both in a row and in the caption"
            seen[rid] = state
    return seen


@pytest.mark.parametrize("n", [3, 100])
@pytest.mark.parametrize(("width", "height"), [(80, 24), (80, None), (100, 30), (160, 50), (160, None)])
def test_every_cell_is_whole_and_every_robot_and_state_is_shown(n: int, width: int, height: int | None) -> None:
    paper = load_scenario("paper")
    sc = paper if n == 3 else with_generated_formation(paper, "tree", n)
    states = {"s1": "hold"} if n == 3 else {"s7": "stale", "s42": "dead", "s85": "hold", "s86": "hold"}
    rows = watched(sc, {"s42": 1517} if n == 100 else {}, states).snapshot()
    text = shown(sc, rows, width, height)
    lines = text.rstrip("\n").splitlines()
    assert "…" not in text
    assert max(len(line) for line in lines) <= width
    want = {r["id"]: r["state"] for r in rows}
    assert robots_seen(text, set(want)) == want
    table_rows = {cells[0]: cells for cells in (line.replace("│", " ").split() for line in lines) if cells}
    for r in rows:  # the errors to 3 significant digits, whole, in the robot's own row
        if r["id"] in table_rows:
            numbers = [float(c) for c in table_rows[r["id"]] if re.fullmatch(r"-?[\d.]+(e[-+]?\d+)?", c)]
            assert any(math.isclose(x, r["e12"], rel_tol=5e-3) for x in numbers), (r, table_rows[r["id"]])
            assert any(math.isclose(x, r["e3"], rel_tol=5e-3) for x in numbers), (r, table_rows[r["id"]])
    assert re.search(r"t = +30\.0 / 80 s +wall +10\.0 s$", lines[-1].rstrip()), lines[-1]
    if height is not None:  # all of it on the screen, the progress line too
        assert len(lines) < height
    if width >= 110:
        assert "|(e1,e2)|" in text and "latency ms" in text  # the long headers where there is room


def test_the_header_time_is_the_runs_not_a_killed_robots() -> None:
    """--kill s1@20 in lockstep: s1's last status is of tick 1517, the others ran to the end (tick 7999)."""
    sc = load_scenario("paper")
    rows = watched(sc, {"m": 7999, "s1": 1517, "s2": 7999}, {"s1": "dead", "m": "done", "s2": "done"}).snapshot()
    assert {r["id"]: (r["tick"], r["state"]) for r in rows} == {
        "m": (7999, "done"), "s1": (1517, "dead"), "s2": (7999, "done")}
    assert "t =   80.0 / 80 s" in shown(sc, rows, 80, 24)
    assert table.swarm_tick(rows) == sc.ticks
    # Mid-run the header follows the robots still running, the slowest of them; a stopped robot is gone too.
    rows = watched(sc, {"m": 5003, "s1": 1517, "s2": 5000}, {"s1": "stopped"}).snapshot()
    assert "t =   50.0 / 80 s" in shown(sc, rows, 80, 24)
    # Every robot killed: the newest time any reached. None started yet: 0.
    assert table.swarm_tick([{"tick": 1517, "state": "dead"}, {"tick": 2999, "state": "dead"}]) == 3000
    assert table.swarm_tick([{"tick": -1, "state": "starting"}] * 3) == 0


def test_numbers_have_three_significant_digits_and_short_exponents() -> None:
    values = (8.7312, 1.2345e-5, 0.0123, 299.6, 999.7, 12345.0, 0.0, -0.000456, math.nan, None)
    assert [table.num(v) for v in values] == ["8.73", "1.23e-5", "0.0123", "300", "1e3", "1.23e4", "0", "-4.56e-4",
                                              "-", "-"]
    assert table.num(0.0123 * 100, 2) == "1.2"


def test_robots_too_many_to_name_are_counted_and_the_frame_still_fits_the_terminal() -> None:
    sc = with_generated_formation(load_scenario("paper"), "tree", 300)
    rows = watched(sc, {}, {f"s{i}": "stale" for i in range(1, 300, 3)}).snapshot()
    lines = shown(sc, rows, 80, 24).rstrip("\n").splitlines()
    assert len(lines) < 24 and "…" not in "".join(lines)
    caption = " ".join(lines)
    assert re.search(r"\d+ more robots not shown \(problems first\): \d+ stale, \d+ ok", caption), caption
    assert re.search(r"t = +30\.0 / 80 s", lines[-1])


@pytest.mark.parametrize("width", [20, 24, 30, 34, 40])
def test_a_very_narrow_terminal_gets_fewer_columns_not_broken_numbers(width: int) -> None:
    sc = load_scenario("paper")
    rows = watched(sc, {}, {"s1": "hold"}).snapshot()
    lines = shown(sc, rows, width, 24).rstrip("\n").splitlines()
    assert max(len(line) for line in lines) <= width
    table_rows = {cells[0]: cells for cells in (line.split() for line in lines) if cells and cells[0] in sc.tree.ids}
    assert set(table_rows) == set(sc.tree.ids)  # one line per robot: nothing folded onto a second line
    for r in rows:
        cells = table_rows[r["id"]]
        assert cells[-1] == r["state"]
        assert any(re.fullmatch(r"[\d.]+(e-?\d+)?", c) and math.isclose(float(c), r["e12"], rel_tol=5e-3)
                   for c in cells), (width, cells)
    assert sum(line.split()[0] in sc.tree.ids for line in lines if line.split()) == 3


def test_the_live_drops_are_those_of_the_last_seconds_not_of_the_whole_run() -> None:
    """20 % of m's ticks lost over the first 10 s, none after (the fault cleared), then a 0.5 s delay whose samples
    are always in flight: the table read 10 % at 20 s, the robot's count over the run, and a delay as drops."""
    from swarm.messages import StatusMessage

    w = SwarmWatch(session=None, swarm="paper", robots={})
    ticks = delivered = 0.0

    def status(t: float) -> None:
        c = {"parent_ticks": ticks, "parent_ticks_delivered": delivered,
             "drop_rate": 1.0 - delivered / ticks if ticks else 0.0}
        w.on_status_message("s1", StatusMessage(id="s1", parent="m", state="ok", k=round(t * 100), t=t,
                                                counters=c), 1000.0 + t)

    for i in range(1, 81):  # 20 s at 4 statuses a second, 100 parent ticks a second
        t = i * 0.25
        ticks += 25
        delivered += 20 if t <= 10.0 else 25
        status(t)
    row = next(r for r in w.snapshot() if r["id"] == "s1")
    assert row["drop_rate"] == 0.0 and w.robots["s1"].counter("drop_rate") == pytest.approx(0.1)
    for i in range(81, 121):  # a 0.5 s delay from 20 s: 50 ticks always on their way, then all arrive again
        t = i * 0.25
        ticks += 25
        delivered += 25 if i > 82 else 0
        status(t)
    row = next(r for r in w.snapshot() if r["id"] == "s1")
    assert row["drop_rate"] == 0.0, row


class RouterInfo:
    up = True

    def routers_zid(self) -> list[str]:
        return ["router"] if self.up else []

    def peers_zid(self) -> list[str]:
        return []


def test_robots_out_of_sight_for_want_of_a_router_are_not_dead() -> None:
    """With its router, a session loses every robot's token at once: they showed "dead". Now those are "no router"
    until the router is back and a while after (each robot reconnects on its own), while one that had died before,
    or that does not come back, is "dead" and one that had finished stays "done"."""
    from launch.watch import LOSS_SLACK, RECONNECT_GRACE

    sc = load_scenario("paper")
    w = watched(sc, {"m": 7999, "s1": 300, "s2": 1000}, {"m": "done", "s1": "dead"})
    info = RouterInfo()
    w.session = argparse.Namespace(info=info)  # type: ignore[assignment]
    w.robots["s1"].gone_at = time.monotonic() - 2 * LOSS_SLACK  # died by itself, before the router went

    def states() -> dict[str, str]:
        return {r["id"]: r["state"] for r in w.snapshot()}

    assert w.check_router() is None and states() == {"m": "done", "s1": "dead", "s2": "ok"}
    info.up = False
    w.robots["s2"].alive, w.robots["s2"].gone_at = False, time.monotonic()  # its token goes with the router
    assert w.check_router() is False and w.check_router() is None
    assert states() == {"m": "done", "s1": "dead", "s2": "no router"}
    info.up = True
    assert w.check_router() is True
    assert states() == {"m": "done", "s1": "dead", "s2": "no router"}  # the robot has not reconnected yet
    w.robots["s2"].alive = True
    assert states()["s2"] == "ok"
    w.robots["s2"].alive = False  # gone again: not back within the grace, it is taken as dead
    w.router_back -= RECONNECT_GRACE
    assert states()["s2"] == "dead"
    info.up = False
    assert w.check_router() is False
    w.robots["s2"].alive = True  # whatever its token last said, nothing of it can come without the router
    assert states() == {"m": "done", "s1": "dead", "s2": "no router"}


def test_a_whole_loss_reads_100_percent() -> None:
    """drop = 1 on a link: the drops column read "1e2%" (100 to 2 significant digits)."""
    assert [table.percent(r) for r in (1.0, 0.996, 0.148, 0.031, 0.0052, 0.0)] == [
        "100%", "100%", "15%", "3.1%", "0.52%", "0%"]
