"""The run's record (``trajectory.csv``) and its summary (``summary.json``), shared by ``swarm sim`` and
the launcher so that both write exactly the same files."""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import numbers
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm.collision import closest_pair_on_path, collision_margin, nearest_distances
from swarm.messages import MAX_ABS
from swarm.scenario import Scenario
from swarm.types import Array, BoolArray

COLUMNS = ("t", "robot", "x", "y", "theta", "v", "omega", "e1", "e2", "e3", "obs_x", "obs_y", "obs_theta")
FIELDS = COLUMNS[2:]  # the numeric columns after t and robot
RMS_WINDOW = 20.0  # s: RMS figures of the summary are over the last 20 s


@dataclass
class Records:
    """Recorded ticks: ``t`` (R,), ``values`` (R, N, 11) in FIELDS order, robots in scenario order."""

    t: Array
    values: Array
    ids: tuple[str, ...]

    def column(self, name: str) -> Array:
        """(R, N) for one of FIELDS."""
        return self.values[:, :, FIELDS.index(name)]


def format_value(v: float) -> str:
    """Lossless text for a float (round-trips exactly); NaN is an empty cell."""
    return "" if v != v else repr(float(v))


def json_ready(x: Any) -> Any:
    """``x`` with every NaN or infinity as None: ``json.dumps`` writes them as bare ``NaN``, which is not JSON
    and which strict readers refuse; a figure that could not be measured reads null."""
    if isinstance(x, dict):
        return {k: json_ready(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_ready(v) for v in x]
    if isinstance(x, numbers.Real) and not isinstance(x, numbers.Integral):
        f = float(x)
        return f if math.isfinite(f) else None
    return x


def json_text(x: Any, default: Callable[[Any], Any] | None = None) -> str:
    """``x`` as strict JSON (``json_ready``), indented, with a final newline: summary.json, bench.json."""
    return json.dumps(json_ready(x), indent=2, default=default, allow_nan=False) + "\n"


def row_text(t: float, robot: str, values: Iterable[float]) -> str:
    """One trajectory.csv row: the same text as format_value for every number (written every tick by every robot,
    so the finite numbers take repr directly)."""
    cells = [repr(v) if v == v else "" for v in map(float, values)]
    return f"{format_value(t)},{robot},{','.join(cells)}\n"


def write_trajectory(path: Path, rec: Records, progress: Callable[[int, int], None] | None = None) -> None:
    """One row per robot per recorded tick, ticks in time order, robots in scenario order.

    ``progress(ticks written, ticks)`` is called as the file grows: at ~12 µs a row (repr of 11 floats), a
    large formation's file takes minutes.
    """
    with path.open("w", newline="") as f:
        f.write(",".join(COLUMNS) + "\n")
        buf = io.StringIO()
        total = len(rec.t)
        for k, t in enumerate(rec.t.tolist()):
            for rid, values in zip(rec.ids, rec.values[k].tolist(), strict=True):  # Python floats: 3x faster rows
                buf.write(row_text(t, rid, values))
            if buf.tell() > 1 << 20:
                f.write(buf.getvalue())
                buf = io.StringIO()
                if progress is not None:
                    progress(k + 1, total)
        f.write(buf.getvalue())
    if progress is not None:
        progress(total, total)


def read_trajectory(path: Path) -> Records:
    """Parse a trajectory.csv (as written by ``write_trajectory`` or merged by the launcher).  Rows are placed by
    their own time and robot: a launched run has no row for a tick a robot did not run (it was killed, joined
    late or skipped ticks), and its values there are NaN."""
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        if tuple(header) != COLUMNS:
            raise ValueError(f"{path}: unexpected columns {header}")
        rows = list(reader)
    ids: dict[str, int] = {}
    times: dict[float, int] = {}
    for row in rows:
        ids.setdefault(row[1], len(ids))
        times.setdefault(float(row[0]), len(times))
    if not ids:
        raise ValueError(f"{path}: no rows")
    order = sorted(times)
    slot = {t: i for i, t in enumerate(order)}
    vals = np.full((len(order), len(ids), len(FIELDS)), np.nan)
    for row in rows:
        vals[slot[float(row[0])], ids[row[1]]] = [float(c) if c else np.nan for c in row[2:]]
    return Records(t=np.array(order), values=vals, ids=tuple(ids))


def recorded(rec: Records) -> BoolArray:
    """(N, R): whether robot r has a row at recorded tick n (a merged record has none for a tick it did not run:
    not joined yet, dead, or stopped first; its numbers there are all NaN)."""
    return np.asarray(~np.isnan(rec.values).all(axis=2))


def _rms(x: Array) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def diverged(rec: Records) -> dict[str, float]:
    """Robot -> the first recorded time at which its own state (pose, input or tracking error) went beyond the
    MAX_ABS that messages carry, or infinite, or NaN, while it was recorded: numbers beyond what the law handles
    (absurd gains or initial errors; a robot process stops there).  A robot's missing ticks (not joined yet, or
    dead) have no row and do not count."""
    own = rec.values[:, :, :8]  # x, y, theta, v, omega, e1, e2, e3: the observer's columns are NaN by design
    # (A row all NaN is a tick the robot has no row for, as merged records read: a robot whose every number went
    # NaN at once is not told from one, but divergence passes through large numbers first.)
    with np.errstate(invalid="ignore"):
        beyond = ~(np.abs(own) <= MAX_ABS)  # NaN and infinities too
    bad: Array = np.asarray(beyond.any(axis=2) & ~np.isnan(own).all(axis=2))
    out = {}
    for i, rid in enumerate(rec.ids):
        rows = np.flatnonzero(bad[:, i])
        if rows.size:
            out[rid] = float(rec.t[rows[0]])
    return out


def _nearest_present(xy: Array) -> Array:
    """Nearest-neighbour distances among the robots with a position at a tick; NaN for one without (it had not
    joined yet)."""
    out = np.full(len(xy), np.nan)
    here = np.isfinite(xy).all(axis=1)
    if here.sum() >= 2:
        out[here] = nearest_distances(xy[here])
    return out


def standing_positions(rec: Records) -> Array:
    """(T, N, 2) each robot's position at every recorded tick from its first recorded one on: at a tick it has no
    row for (it died, was stopped first, or skipped it) where it was last recorded, as its body stays there, an
    obstacle to the others; NaN before it joined."""
    xy = rec.values[:, :, 0:2]
    valid = np.isfinite(xy).all(axis=2)
    last = np.where(valid, np.arange(len(xy))[:, None], -1)
    np.maximum.accumulate(last, axis=0, out=last)
    filled = np.take_along_axis(xy, np.maximum(last, 0)[:, :, None], axis=0)
    filled[last < 0] = np.nan
    return np.asarray(filled, dtype=np.float64)


def _closest_approach(xy_run: Array, here: BoolArray, rec: Records, nearest: Array) -> dict[str, Any] | None:
    """The two robots that came closest in the run, when and how close: the tick of the smallest nearest-
    neighbour distance, and there the robot of it and the other one nearest to it (``here``: ``recorded(rec)``)."""
    if not np.isfinite(nearest).any():
        return None
    k, i = np.unravel_index(int(np.nanargmin(nearest)), nearest.shape)
    xy = xy_run[k]
    d = np.hypot(*(xy - xy[i]).T)
    d[i] = np.inf
    j = int(np.nanargmin(d))
    a, b = sorted((int(i), j))
    out: dict[str, Any] = {"robots": [rec.ids[a], rec.ids[b]], "t": float(rec.t[k]), "distance": float(nearest[k, i])}
    # One of them not recorded at that tick: its body where it was last recorded (it died or stopped first, or
    # its file was cut short), which the warning says.
    standing = {rec.ids[r]: float(rec.t[int(np.flatnonzero(here[: k + 1, r])[-1])]) for r in (a, b)
                if not here[k, r]}
    if standing:
        out["last_recorded"] = standing
    return out


def _closest_pair(sc: Scenario) -> dict[str, Any] | None:
    pair = closest_pair_on_path(sc.reference, sc.tree.ids, sc.tree.total_delay(), sc.duration)
    if pair is None:
        return None
    return {"robots": [pair[0], pair[1]], "separation": pair[2], "margin": pair[2] - 2.0 * sc.delta}


def summarize(sc: Scenario, rec: Records, wall_time_s: float, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Per robot: final (at its own last recorded tick, ``final_t``) and RMS (last 20 s) |(e1, e2)| and |e3|, the
    observer's RMS error, the minimum distance to any other robot, and the collision condition's margin for its
    own delay."""
    with np.errstate(all="ignore"):  # a diverged robot's infinities are in "diverged", not numpy's warnings
        return _summarize(sc, rec, wall_time_s, extra)


def _summarize(sc: Scenario, rec: Records, wall_time_s: float, extra: dict[str, Any] | None) -> dict[str, Any]:
    e12 = np.hypot(rec.column("e1"), rec.column("e2"))
    e3 = np.abs(rec.column("e3"))
    obs = np.sqrt(rec.column("obs_x") ** 2 + rec.column("obs_y") ** 2 + rec.column("obs_theta") ** 2)
    window = rec.t >= rec.t[-1] - RMS_WINDOW
    standing = standing_positions(rec)
    nearest = np.stack([_nearest_present(standing[r]) for r in range(len(rec.t))])
    robots: dict[str, Any] = {}
    here = recorded(rec)
    margins: dict[float, float] = {}  # by delay: a generated formation's robots share a few
    for i, rid in enumerate(rec.ids):
        spec = sc.robot(rid)
        if spec.parent is not None and spec.delay not in margins:
            margins[spec.delay] = collision_margin(sc.reference, spec.delay, sc.delta, sc.duration)
        margin = None if spec.parent is None else margins[spec.delay]
        # Final: at the robot's own last recorded tick.  Robots stopped by Ctrl-C stop at ticks of their own (in
        # lockstep a child is behind its parent), and one that died or stopped first still has its last figures.
        rows = np.flatnonzero(here[:, i])
        first, last = (int(rows[0]), int(rows[-1])) if rows.size else (0, len(rec.t) - 1)
        robots[rid] = {
            "parent": spec.parent,
            "initial_e12": float(e12[first, i]),
            "final_e12": float(e12[last, i]),
            "final_e3": float(e3[last, i]),
            "final_t": float(rec.t[last]) if rows.size else None,  # a robot with no record has no last tick
            "rms_e12": _rms(e12[window, i]),
            "rms_e3": _rms(e3[window, i]),
            "observer_rms": None if spec.parent is None else _rms(obs[window, i]),
            "observer_final": None if spec.parent is None else float(obs[last, i]),
            "min_distance": float(np.nanmin(nearest[:, i])) if np.isfinite(nearest[:, i]).any() else None,
            "collision_margin": margin,
        }
    out: dict[str, Any] = {
        "scenario": sc.name,
        "duration": sc.duration,
        "dt": sc.dt,
        "robots": robots,
        "min_distance": float(np.nanmin(nearest)) if np.isfinite(nearest).any() else None,
        "closest_approach": _closest_approach(standing, here, rec, nearest),
        "two_delta": 2 * sc.delta,
        # Any two robots on the path, not only parent and child: on a closed path robots far apart may meet.
        "closest_pair": _closest_pair(sc),
        "diverged": diverged(rec),
        "wall_time_s": wall_time_s,
    }
    if extra:
        out.update(extra)
    return out


def recorded_extent(sc: Scenario, rec: Records) -> dict[str, Any]:
    """How much of the planned run the records hold, for the summary of a launched run (which Ctrl-C or a
    failure may stop early; ``swarm sim`` always runs to the end): ``recorded_until``, the end of the last
    recorded tick (t + dt: its input holds until then; ``duration`` for a whole run), ``complete``, and
    ``rms_window_s``, the span the RMS figures cover (the last RMS_WINDOW s of the records, or all of them)."""
    last = round(float(rec.t[-1]) / sc.dt)
    until = (last + 1) * sc.dt  # k dt, as every tick time is: a whole run's reads exactly its duration
    return {"recorded_until": until, "complete": last + 1 >= sc.ticks,
            "rms_window_s": min(RMS_WINDOW, until - float(rec.t[0]))}


def record_gaps(rec: Records) -> dict[str, str]:
    """Per robot that has rows but not at every tick of the joined records, the ticks it lacks and what may have
    caused it, in words. Robots without any row, and those that diverged (their rows turn to NaN), are said
    elsewhere."""
    out = {}
    gone = diverged(rec)
    rows = recorded(rec)
    for i, rid in enumerate(rec.ids):
        here = rows[:, i]
        if here.all() or not here.any() or rid in gone:
            continue
        edges = np.flatnonzero(np.diff(np.concatenate(([1], here.astype(np.int8), [1]))))  # gap i: [2i, 2i+1)
        gaps = [(int(edges[j]), int(edges[j + 1])) for j in range(0, len(edges), 2)]
        n = len(rec.t)
        if len(gaps) == 1 and gaps[0][1] == n:  # only its end: it stopped first (Ctrl-C, death, a shorter run)
            start = gaps[0][0]
            out[rid] = (f"{rid}'s record ends {n - start} tick{'s' if n - start > 1 else ''} before the others' "
                        f"(its last at t = {rec.t[start - 1]:g} s): it stopped or died first, or its file was cut "
                        "short; its final figures are those of its last tick")
            continue
        if len(gaps) == 1 and gaps[0][0] == 0:
            stop = gaps[0][1]
            out[rid] = (f"{rid}'s record starts {stop} tick{'s' if stop > 1 else ''} after the others' (at "
                        f"t = {rec.t[stop]:g} s): it joined late, or its file lacks its first lines")
            continue
        start, stop = gaps[0]
        span = f"t = {rec.t[start]:g} s to the end" if stop == n else f"t = {rec.t[start]:g} s" \
            if stop == start + 1 else f"t = {rec.t[start]:g} to {rec.t[stop - 1]:g} s"
        more = len(gaps) - 1
        others = f", and {more} more gap{'s' if more > 1 else ''}" if more else ""
        out[rid] = (f"{rid}'s record lacks {int((~here).sum())} of the {n} recorded ticks ({span}{others}): "
                    "ticks it did not run (it died and was restarted, or fell behind and skipped them), or lines "
                    "missing from its file")
    return out


class RecordError(ValueError):
    """A robot's record that cannot be joined into the run of the scenario given (its times are off the
    scenario's tick grid or run past its end: another scenario's or another dt's record); the message is one
    line naming the file."""


# Of dt: how far a recorded time may be from its tick's k dt.  Every robot writes repr(k * dt), which reads back
# exactly; this only leaves room for a recorder that prints fewer digits.
GRID_TOLERANCE = 1e-6

Warn = Callable[[str], None]


def merge_robot_records(files: dict[str, Path], ids: tuple[str, ...], dt: float, ticks: int | None = None,
                        warn: Warn | None = None) -> Records:
    """Join each robot's own record (rows of ``trajectory.csv`` without header) into one ``Records``.

    Ticks that a robot did not run (it joined late or skipped) stay NaN for that robot.
    """
    return merge_robot_files(files, ids, dt, ticks, warn)[0]


def merge_robot_files(files: dict[str, Path], ids: tuple[str, ...], dt: float, ticks: int | None = None,
                      warn: Warn | None = None) -> tuple[Records, list[str]]:
    """``merge_robot_records``, and the rows of the merged ``trajectory.csv`` in its order (ticks in time order,
    robots in scenario order, no row for a tick a robot did not run): each robot wrote its rows with
    ``row_text``, as ``write_trajectory`` does, so they are taken as they are instead of formatted again.

    A last line without its newline (cut short by a crash) is left out quietly; any other line that is not a row
    of that robot's (not UTF-8, garbled, another robot's) is left out with one ``warn`` per file.  Raises
    ``RecordError`` for a time off the grid of ``dt`` or at or past tick ``ticks`` (None: not checked): such a
    record is another run's, and placing its rows on this grid would merge or drop ticks."""
    per_robot: dict[str, dict[int, tuple[list[float], str]]] = {}
    times: dict[int, float] = {}
    for rid, path in files.items():
        rows = _read_robot_record(path, rid, dt, ticks, warn) if path.exists() else {}
        times.update((k, t) for k, (t, _, _) in rows.items())
        per_robot[rid] = {k: (vals, line) for k, (_, vals, line) in rows.items()}
    ticks_seen = sorted(times)
    values = np.full((len(ticks_seen), len(ids), len(FIELDS)), np.nan)
    index = {k: r for r, k in enumerate(ticks_seen)}
    lines: list[tuple[int, int, str]] = []
    for i, rid in enumerate(ids):
        for k, (vals, line) in per_robot.get(rid, {}).items():
            values[index[k], i] = vals
            lines.append((index[k], i, line))
    lines.sort(key=lambda x: (x[0], x[1]))
    rec = Records(t=np.array([times[k] for k in ticks_seen]), values=values, ids=ids)
    return rec, [line for _, _, line in lines]


def _read_robot_record(path: Path, rid: str, dt: float, ticks: int | None,
                       warn: Warn | None) -> dict[int, tuple[float, list[float], str]]:
    """One robot's record by tick: (t, values, the line as written).  Read as bytes and decoded line by line, so
    that one line of bad bytes costs that line, not the file."""
    *complete, _partial = path.read_bytes().split(b"\n")  # the last: b"" or a line cut short, left out
    rows: dict[int, tuple[float, list[float], str]] = {}
    bad: list[tuple[int, str]] = []  # (line number from 1, why)
    twice: list[tuple[int, str]] = []  # (line number, its time) of a tick written again with other figures
    for number, raw in enumerate(complete, start=1):
        parsed = _parse_line(raw, rid)
        if isinstance(parsed, str):
            bad.append((number, parsed))
            continue
        t, vals, line = parsed
        k = _tick_of(path, t, line[:line.index(",")], dt, ticks)
        if k in rows and rows[k][2] != line:
            twice.append((number, line[:line.index(",")]))
        rows[k] = (t, vals, line)
    _check_spacing(path, sorted(rows), dt, warn)
    if twice and warn is not None:  # two runs recorded into one file (--out DIR given to both): the last one's used
        number, when = twice[0]
        warn(f"{path}: {len(twice)} tick(s) written again with other figures (first: line {number}, t = {when}): "
             "the last line of each is used")
    if bad and warn is not None:
        first, why = bad[0]
        rest = "the rest is used" if len(bad) < len(complete) else "none is left"
        warn(f"{path}: skipped {len(bad)} of {len(complete)} lines (first: line {first}, {why}); {rest}")
    return rows


def _parse_line(raw: bytes, rid: str) -> tuple[float, list[float], str] | str:
    """(t, values, the line with its newline) of one complete line of ``rid``'s record, or why it is not one."""
    try:
        line = raw.decode("utf-8").removesuffix("\r") + "\n"  # a record copied through Windows: \r\n
    except UnicodeDecodeError:
        return "not UTF-8"
    row = line.rstrip("\n").split(",")
    if len(row) != len(COLUMNS):
        return f"{len(row)} fields instead of {len(COLUMNS)}"
    if row[1] != rid:
        return f"a row of robot {row[1]!r}, not of {rid}"
    try:
        t = float(row[0])
        vals = [float(c) if c else np.nan for c in row[2:]]
    except ValueError:  # a line garbled by a crash (a disk filling up): the others still count
        return "not a number"
    if not math.isfinite(t):
        return "not a time"
    return t, vals, line


def _check_spacing(path: Path, ks: list[int], dt: float, warn: Warn | None) -> None:
    """Warn if the gaps between a robot's recorded ticks are all multiples of some m >= 2: most likely a record of
    a run with m times this dt (its times are on this grid too), though a robot too slow for its clock that ran
    only every m-th tick writes one as well, so the record is still used."""
    if len(ks) < 3 or warn is None:
        return
    step = math.gcd(*(b - a for a, b in itertools.pairwise(ks)))
    if step >= 2:
        warn(f"{path}: times are {step * dt:g} s apart, one tick in {step} of the scenario's dt = {dt:g} s: "
             "a record of a run with another dt?")


def _tick_of(path: Path, t: float, text: str, dt: float, ticks: int | None) -> int:
    """The tick k of a recorded time t = k dt; RecordError if t is not one of the scenario's ticks."""
    k = round(t / dt)
    if abs(t - k * dt) > GRID_TOLERANCE * dt:
        raise RecordError(f"{path}: times are not on the scenario's tick grid of dt = {dt:g} s (t = {text})")
    if k < 0:
        raise RecordError(f"{path}: times start before the run's t = 0 (t = {text})")
    if ticks is not None and k >= ticks:
        raise RecordError(f"{path}: times run past the scenario's duration of {ticks * dt:g} s (t = {text})")
    return k


def write_rows(path: Path, rows: list[str]) -> None:
    """A ``trajectory.csv`` of the given rows (``merge_robot_files``) under the header."""
    with path.open("w", newline="") as f:
        f.write(",".join(COLUMNS) + "\n")
        f.writelines(rows)
