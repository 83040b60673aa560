"""A distributed run's results: every robot's own record (``<id>.csv``) and counters (``<id>.json``) joined into
``trajectory.csv`` and ``summary.json`` as ``swarm sim`` writes them, by ``swarm launch --out`` at the end of
its run and by ``swarm report`` for records collected afterwards (from several hosts, say)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.markup import escape

from launch.out_dir import RESULTS
from launch.sim_cmd import error_console
from swarm.record import (
    RecordError,
    Records,
    Warn,
    json_text,
    merge_robot_files,
    recorded_extent,
    summarize,
    write_rows,
)
from swarm.scenario import Scenario


class ResultsError(ValueError):
    """The records given cannot be joined; the message is one line naming the file or folder.  A ValueError, as
    the launcher's end of run takes a record it cannot join to be."""


@dataclass(frozen=True)
class RobotFiles:
    records: dict[str, Path]  # robot -> its <id>.csv (which may not exist: it never ran)
    counters: dict[str, Path]  # robot -> its <id>.json


def print_warning(text: str) -> None:
    """One warning line on stderr, as every command writes them."""
    error_console().print(f"[yellow]warning:[/] {escape(text)}")


def robot_files(sc: Scenario, folders: Sequence[Path], warn: Warn = print_warning) -> RobotFiles:
    """Each robot's files in ``folders``: a folder that holds ``robots/`` with records in it (a launch's --out
    DIR) stands for it.  A robot whose record is in two of the folders is refused (which one is the run's?);
    records of robots the scenario does not have are said and left out."""
    dirs = [f / "robots" if any((f / "robots").glob("*.csv")) else f for f in folders]
    for f, d in zip(folders, dirs, strict=True):
        if not d.is_dir():
            raise ResultsError(f"{f}: not a folder")
        others = sorted(p.name for p in d.glob("*.csv") if p.stem not in sc.tree.ids and p.name not in RESULTS)
        if others:
            are = "is the record of a robot" if len(others) == 1 else "are records of robots"
            warn(f"{d}: {', '.join(others)} {are} that {sc.name} does not have: left out")
    records, counters = {}, {}
    for rid in sc.tree.ids:
        found = [d for d in dirs if (d / f"{rid}.csv").exists()]
        if len(found) > 1:
            raise ResultsError(f"robot {rid} has a record in {found[0]} and in {found[1]}: give only one of them")
        home = found[0] if found else dirs[0]
        records[rid], counters[rid] = home / f"{rid}.csv", home / f"{rid}.json"
    return RobotFiles(records, counters)


# What only a launch knows of its run, beside the records' figures in its summary.json: swarm report, writing a
# launch folder's results again, keeps them.
LAUNCH_KEYS = ("clock", "failed", "killed", "restarts", "router_outages")


def launch_summary(folders: Sequence[Path], warn: Warn = print_warning) -> tuple[Path, dict[str, Any]] | None:
    """The summary.json a launch wrote in one of ``folders`` (its --out DIR, robots/ beside it) and its contents;
    None if there is none.  One that cannot be read is said and left out."""
    for f in folders:
        path = f / "summary.json"
        if not (f / "robots").is_dir() or not path.is_file():
            continue
        try:
            got = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:  # (UnicodeDecodeError is a ValueError)
            warn(f"{path}: cannot be read ({exc}): what the launch said of its run (kills, failures) is left out")
            continue
        if isinstance(got, dict) and "clock" in got:
            return path, got
    return None


def read_counters(path: Path, warn: Warn = print_warning) -> dict[str, Any] | None:
    """A robot's counters, None if it wrote none.  A file cut short by a kill (or otherwise not a JSON object) is
    kept as its text, and said: its figures are missing from the summary."""
    if not path.exists():
        return None
    data = path.read_bytes()
    try:
        got = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        warn(f"{path}: not UTF-8: kept in summary.json as \"unreadable\" text")
        return {"unreadable": data.decode("utf-8", errors="replace")}
    except ValueError:
        got = None
    if not isinstance(got, dict):
        warn(f"{path}: not a JSON object (cut short?): kept in summary.json as \"unreadable\" text")
        return {"unreadable": data.decode("utf-8")}
    return got


def wall_time(counters: dict[str, Any], key: str, rid: str, warn: Warn) -> float | None:
    """A robot's ``first_tick_wall``/``last_tick_wall``, None if it has none or (said) one that is not a time."""
    v = counters.get(key)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        warn(f"robot {rid}'s counters: {key} is {json.dumps(v)}, not a time: left out of the run's wall time")
        return None
    return float(v)


def write_results(sc: Scenario, files: RobotFiles, out: Path, wall: float | None,
                  extra: dict[str, Any] | None = None,
                  warn: Warn = print_warning) -> tuple[dict[str, Any], Records] | None:
    """Write ``out/trajectory.csv`` and ``out/summary.json``; None (and nothing written) if no robot recorded a
    tick. ``wall`` is the run's wall time (None: not known here, the robots' first to last tick is used).
    Raises ResultsError, before writing anything, for a record that is not of this scenario's ticks; bad lines
    and counters are left out with a ``warn`` each."""
    if not any(p.exists() for p in files.records.values()):
        return None
    try:
        rec, rows = merge_robot_files(files.records, sc.tree.ids, sc.dt, sc.ticks, warn)
    except RecordError as exc:
        raise ResultsError(str(exc)) from exc
    if len(rec.t) == 0:
        return None
    write_rows(out / "trajectory.csv", rows)
    counters = {rid: c for rid, p in files.counters.items() if (c := read_counters(p, warn)) is not None}
    uncounted = [rid for rid, p in files.records.items() if p.exists() and rid not in counters]
    if uncounted:
        where = ", ".join(str(files.counters[rid]) for rid in uncounted)
        warn(f"no counters of {', '.join(uncounted)} ({where}): {'its' if len(uncounted) == 1 else 'their'} "
             "ticks, drops and wall times are left out of summary.json")
    firsts = [v for rid, c in counters.items() if (v := wall_time(c, "first_tick_wall", rid, warn)) is not None]
    lasts = [v for rid, c in counters.items() if (v := wall_time(c, "last_tick_wall", rid, warn)) is not None]
    # From the end of the first robot's first tick to the end of the last robot's last: the run without
    # the start-up (wall_time_s has it).
    ticking = max(lasts) - min(firsts) if firsts and lasts else None
    if wall is None:
        wall = float("nan") if ticking is None else ticking
    # "duration" stays the planned one, as swarm sim writes it; the extent says how much of it was recorded.
    summary = summarize(sc, rec, wall, extra={**recorded_extent(sc, rec), "ticking_wall_s": ticking,
                                              "counters": counters, **(extra or {})})
    for rid, c in counters.items():
        # The parent it followed at the end (after a re-attach, another than the scenario's), as the live table
        # showed it; the scenario's is kept beside it.
        final, given = c.get("parent", "?"), summary["robots"].get(rid, {}).get("parent", "?")
        if final != given and given != "?" and (final is None or final in summary["robots"]):
            summary["robots"][rid] = {**summary["robots"][rid], "parent": final, "scenario_parent": given}
    (out / "summary.json").write_text(json_text(summary))
    return summary, rec
