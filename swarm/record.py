"""The run's record (``trajectory.csv``) and its summary (``summary.json``), shared by ``swarm sim`` and
the launcher so that both write exactly the same files."""

from __future__ import annotations

import csv
import io
import json
import math
import numbers
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm.collision import closest_pair_on_path, collision_margin, nearest_distances
from swarm.scenario import Scenario
from swarm.types import Array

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


def write_trajectory(path: Path, rec: Records) -> None:
    """One row per robot per recorded tick, ticks in time order, robots in scenario order."""
    with path.open("w", newline="") as f:
        f.write(",".join(COLUMNS) + "\n")
        buf = io.StringIO()
        for t, tick in zip(rec.t.tolist(), rec.values.tolist(), strict=True):  # Python floats: 3x faster rows
            for rid, values in zip(rec.ids, tick, strict=True):
                buf.write(row_text(t, rid, values))
            if buf.tell() > 1 << 20:
                f.write(buf.getvalue())
                buf = io.StringIO()
        f.write(buf.getvalue())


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


def _rms(x: Array) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _nearest_present(xy: Array) -> Array:
    """Nearest-neighbour distances among the robots recorded at a tick; NaN for a robot not recorded there
    (it had not joined yet, or was dead)."""
    out = np.full(len(xy), np.nan)
    here = np.isfinite(xy).all(axis=1)
    if here.sum() >= 2:
        out[here] = nearest_distances(xy[here])
    return out


def _closest_approach(rec: Records, nearest: Array) -> dict[str, Any] | None:
    """The two robots that came closest in the run, when and how close: the tick of the smallest nearest-
    neighbour distance, and there the robot of it and the other one nearest to it."""
    if not np.isfinite(nearest).any():
        return None
    k, i = np.unravel_index(int(np.nanargmin(nearest)), nearest.shape)
    xy = rec.values[k, :, 0:2]
    d = np.hypot(*(xy - xy[i]).T)
    d[i] = np.inf
    j = int(np.nanargmin(d))
    a, b = sorted((int(i), j))
    return {"robots": [rec.ids[a], rec.ids[b]], "t": float(rec.t[k]), "distance": float(nearest[k, i])}


def _closest_pair(sc: Scenario) -> dict[str, Any] | None:
    pair = closest_pair_on_path(sc.reference, sc.tree.ids, sc.tree.total_delay(), sc.duration)
    if pair is None:
        return None
    return {"robots": [pair[0], pair[1]], "separation": pair[2], "margin": pair[2] - 2.0 * sc.delta}


def summarize(sc: Scenario, rec: Records, wall_time_s: float, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Per robot: final and RMS (last 20 s) |(e1, e2)| and |e3|, the observer's RMS error, the minimum
    distance to any other robot, and the collision condition's margin for its own delay."""
    e12 = np.hypot(rec.column("e1"), rec.column("e2"))
    e3 = np.abs(rec.column("e3"))
    obs = np.sqrt(rec.column("obs_x") ** 2 + rec.column("obs_y") ** 2 + rec.column("obs_theta") ** 2)
    window = rec.t >= rec.t[-1] - RMS_WINDOW
    nearest = np.stack([_nearest_present(rec.values[r, :, 0:2]) for r in range(len(rec.t))])
    robots: dict[str, Any] = {}
    for i, rid in enumerate(rec.ids):
        spec = sc.robot(rid)
        margin = None if spec.parent is None else collision_margin(sc.reference, spec.delay, sc.delta, sc.duration)
        robots[rid] = {
            "parent": spec.parent,
            "initial_e12": float(e12[0, i]),
            "final_e12": float(e12[-1, i]),
            "final_e3": float(e3[-1, i]),
            "rms_e12": _rms(e12[window, i]),
            "rms_e3": _rms(e3[window, i]),
            "observer_rms": None if spec.parent is None else _rms(obs[window, i]),
            "observer_final": None if spec.parent is None else float(obs[-1, i]),
            "min_distance": float(np.nanmin(nearest[:, i])) if np.isfinite(nearest[:, i]).any() else None,
            "collision_margin": margin,
        }
    out: dict[str, Any] = {
        "scenario": sc.name,
        "duration": sc.duration,
        "dt": sc.dt,
        "robots": robots,
        "min_distance": float(np.nanmin(nearest)) if np.isfinite(nearest).any() else None,
        "closest_approach": _closest_approach(rec, nearest),
        "two_delta": 2 * sc.delta,
        # Any two robots on the path, not only parent and child: on a closed path robots far apart may meet.
        "closest_pair": _closest_pair(sc),
        "wall_time_s": wall_time_s,
    }
    if extra:
        out.update(extra)
    return out


def merge_robot_records(files: dict[str, Path], ids: tuple[str, ...], dt: float) -> Records:
    """Join each robot's own record (rows of ``trajectory.csv`` without header) into one ``Records``.

    Ticks that a robot did not run (it joined late or skipped) stay NaN for that robot.
    """
    return merge_robot_files(files, ids, dt)[0]


def merge_robot_files(files: dict[str, Path], ids: tuple[str, ...], dt: float) -> tuple[Records, list[str]]:
    """``merge_robot_records``, and the rows of the merged ``trajectory.csv`` in its order (ticks in time order,
    robots in scenario order, no row for a tick a robot did not run): each robot wrote its rows with
    ``row_text``, as ``write_trajectory`` does, so they are taken as they are instead of formatted again.
    A line without its newline (cut short by a crash) or of another robot is left out."""
    per_robot: dict[str, dict[int, tuple[list[float], str]]] = {}
    times: dict[int, float] = {}
    for rid, path in files.items():
        rows: dict[int, tuple[list[float], str]] = {}
        if path.exists():
            for line in path.read_text().splitlines(keepends=True):
                row = line.rstrip("\n").split(",")
                if not line.endswith("\n") or len(row) != len(COLUMNS) or row[1] != rid:
                    continue
                try:
                    t = float(row[0])
                    numbers = [float(c) if c else np.nan for c in row[2:]]
                except ValueError:  # a line garbled by a crash (a disk filling up): the others still count
                    continue
                k = round(t / dt)
                times[k] = t
                rows[k] = (numbers, line)
        per_robot[rid] = rows
    ticks = sorted(times)
    values = np.full((len(ticks), len(ids), len(FIELDS)), np.nan)
    index = {k: r for r, k in enumerate(ticks)}
    lines: list[tuple[int, int, str]] = []
    for i, rid in enumerate(ids):
        for k, (vals, line) in per_robot.get(rid, {}).items():
            values[index[k], i] = vals
            lines.append((index[k], i, line))
    lines.sort(key=lambda x: (x[0], x[1]))
    rec = Records(t=np.array([times[k] for k in ticks]), values=values, ids=ids)
    return rec, [line for _, _, line in lines]


def write_rows(path: Path, rows: list[str]) -> None:
    """A ``trajectory.csv`` of the given rows (``merge_robot_files``) under the header."""
    with path.open("w", newline="") as f:
        f.write(",".join(COLUMNS) + "\n")
        f.writelines(rows)
