"""Run records (swarm/record.py): the merged trajectory.csv of a launched run, read back robot by robot, and the
summary as strict JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from launch.sim_cmd import rms_label, summary_title
from swarm.record import (
    COLUMNS,
    RecordError,
    json_text,
    merge_robot_files,
    read_trajectory,
    recorded_extent,
    row_text,
    write_rows,
)
from swarm.scenario import load_scenario

DT = 0.01
IDS = ("m", "s1", "s2")


def values(rid: str, k: int) -> list[float]:
    """Made-up numbers that say whose and which tick they are."""
    base = IDS.index(rid) * 1000 + k
    return [base + j / 100 for j in range(len(COLUMNS) - 2)]


def robot_files(tmp_path: Path, missing: dict[str, int], garbled: dict[str, int] | None = None) -> dict[str, Path]:
    files = {}
    for rid in IDS:
        lines = []
        for k in range(20):
            if missing.get(rid) == k:
                continue
            line = row_text(k * DT, rid, values(rid, k))
            if garbled and garbled.get(rid) == k:
                line = line.replace(",", ",x", 3)
            lines.append(line)
        files[rid] = tmp_path / f"{rid}.csv"
        files[rid].write_text("".join(lines))
    return files


def test_a_merged_run_with_missing_rows_reads_back_robot_by_robot(tmp_path: Path) -> None:
    """Each robot misses a different tick (killed, late, a skipped tick): no value may land under another robot."""
    missing = {"m": 3, "s1": 7, "s2": 11}
    rows = merge_robot_files(robot_files(tmp_path, missing), IDS, DT)[1]
    write_rows(tmp_path / "trajectory.csv", rows)
    rec = read_trajectory(tmp_path / "trajectory.csv")
    assert rec.ids == IDS and len(rec.t) == 20
    for i, rid in enumerate(IDS):
        for k in range(20):
            got = rec.values[k, i]
            if missing[rid] == k:
                assert np.isnan(got).all()
            else:
                np.testing.assert_array_equal(got, values(rid, k))


def test_a_garbled_line_is_left_out_and_the_rest_is_merged(tmp_path: Path) -> None:
    rec, rows = merge_robot_files(robot_files(tmp_path, {}, garbled={"s1": 5}), IDS, DT)
    assert len(rows) == 3 * 20 - 1
    assert np.isnan(rec.values[5, 1]).all() and not np.isnan(rec.values[6, 1]).any()


def test_a_summary_is_strict_json() -> None:
    """NaN and infinities (a root's latency, a killed robot's final error, a figure not measured) are null."""
    fig = {"a": float("nan"), "b": [1.5, float("inf"), np.float64("nan"), np.float32(2.0)], "c": {"d": -math.inf},
           "n": 3, "flag": True, "s": "text", "none": None}

    def refuse(name: str) -> None:
        raise AssertionError(f"bare {name} in the JSON")

    assert json.loads(json_text(fig, default=float), parse_constant=refuse) == {
        "a": None, "b": [1.5, None, None, 2.0], "c": {"d": None}, "n": 3, "flag": True, "s": "text", "none": None}


def test_times_off_the_scenarios_grid_are_refused_naming_the_file(tmp_path: Path) -> None:
    """Records of dt = 0.01 read as dt = 0.02: t = 0.01 would take tick 0's place (and 0.03 tick 2's), losing rows."""
    files = robot_files(tmp_path, {})
    with pytest.raises(RecordError) as err:
        merge_robot_files(files, IDS, 0.02)
    assert str(err.value) == f"{files['m']}: times are not on the scenario's tick grid of dt = 0.02 s (t = 0.01)"


def test_times_past_the_scenarios_end_are_refused(tmp_path: Path) -> None:
    files = robot_files(tmp_path, {})
    with pytest.raises(RecordError) as err:
        merge_robot_files(files, IDS, DT, ticks=10)
    assert str(err.value) == f"{files['m']}: times run past the scenario's duration of 0.1 s (t = 0.1)"
    assert len(merge_robot_files(files, IDS, DT, ticks=20)[1]) == 3 * 20  # the run's own duration: all of it


def test_a_record_of_a_coarser_dt_is_warned_about(tmp_path: Path) -> None:
    """Every time of a dt = 0.01 record is on a 0.005 grid too, but only every other tick has a row: said, and
    still used (a robot too slow for a realtime clock may run only every other tick)."""
    files = robot_files(tmp_path, {})
    said: list[str] = []
    rows = merge_robot_files(files, IDS, DT / 2, warn=said.append)[1]
    assert len(rows) == 3 * 20
    assert [w for w in said if w.startswith(f"{files['m']}: ")] == [
        f"{files['m']}: times are 0.01 s apart, one tick in 2 of the scenario's dt = 0.005 s: "
        "a record of a run with another dt?"]


def test_a_robot_that_skipped_ticks_is_not_taken_for_another_dt(tmp_path: Path) -> None:
    files = {"m": tmp_path / "m.csv"}
    files["m"].write_text("".join(row_text(k * DT, "m", values("m", k)) for k in (0, 2, 3, 6)))
    rec, rows = merge_robot_files(files, ("m",), DT, ticks=20)
    assert len(rows) == 4 and rec.t.tolist() == [0.0, 0.02, 0.03, 0.06]


def test_times_written_with_fewer_digits_are_on_the_grid(tmp_path: Path) -> None:
    """7 * 0.01 is 0.07000000000000001: a recorder that prints 0.07 is on tick 7 all the same."""
    files = {"m": tmp_path / "m.csv"}
    files["m"].write_text("".join(row_text(k * DT, "m", values("m", k)).replace(repr(k * DT), f"{k * DT:.6f}", 1)
                                  for k in range(10)))
    rec = merge_robot_files(files, ("m",), DT, ticks=10)[0]
    assert len(rec.t) == 10 and rec.values[7, 0, 0] == values("m", 7)[0]


def test_bad_lines_are_left_out_with_one_warning_per_file(tmp_path: Path) -> None:
    """Bytes that are not UTF-8, a garbled line, a number that is not one and another robot's row: each costs its
    line, said once for the file with the first one's number; the rest of the record still counts."""
    files = robot_files(tmp_path, {})
    m = files["m"].read_bytes().splitlines(keepends=True)
    m[4] = m[4].replace(b",m,", b",m,abc", 1)
    s1_row = row_text(20 * DT, "s1", values("s1", 20)).encode()
    files["m"].write_bytes(b"".join(m) + b"\xff\xfe\n" + b"garbage,line\n" + s1_row)
    warnings: list[str] = []
    rec, rows = merge_robot_files(files, IDS, DT, ticks=30, warn=warnings.append)
    assert warnings == [f"{files['m']}: skipped 4 of 23 lines (first: line 5, not a number); the rest is used"]
    assert len(rows) == 3 * 20 - 1 and len(rec.t) == 20
    assert np.isnan(rec.values[4, 0]).all()
    np.testing.assert_array_equal(rec.values[5, 0], values("m", 5))


def test_a_record_cut_short_by_a_dying_robot_is_used_quietly(tmp_path: Path) -> None:
    """Its last line without a newline is the one being written when the process died: left out, no warning."""
    files = robot_files(tmp_path, {})
    with files["s2"].open("a") as f:
        f.write(row_text(20 * DT, "s2", values("s2", 20))[:30])
    warnings: list[str] = []
    rec, rows = merge_robot_files(files, IDS, DT, ticks=30, warn=warnings.append)
    assert warnings == [] and len(rows) == 3 * 20 and len(rec.t) == 20


def test_the_extent_says_how_much_of_the_run_was_recorded(tmp_path: Path) -> None:
    sc = load_scenario("paper")  # 80 s
    files = {"m": tmp_path / "m.csv"}
    files["m"].write_text("".join(row_text(k * sc.dt, "m", values("m", k)) for k in range(320)))
    part = recorded_extent(sc, merge_robot_files(files, ("m",), sc.dt, sc.ticks)[0])
    assert part == {"recorded_until": 3.2, "complete": False, "rms_window_s": 3.2}
    files["m"].write_text("".join(row_text(k * sc.dt, "m", values("m", k)) for k in range(sc.ticks - 3, sc.ticks)))
    whole = recorded_extent(sc, merge_robot_files(files, ("m",), sc.dt, sc.ticks)[0])
    assert whole == {"recorded_until": 80.0, "complete": True, "rms_window_s": pytest.approx(0.03)}


@pytest.mark.parametrize(("extent", "title", "rms"), [
    ({}, "paper: 80 s, dt 0.01 s", "RMS last 20 s"),  # swarm sim's summary: as before
    ({"recorded_until": 80.0, "complete": True, "rms_window_s": 20.0}, "paper: 80 s, dt 0.01 s", "RMS last 20 s"),
    ({"recorded_until": 3.2, "complete": False, "rms_window_s": 3.2}, "paper: stopped at 3.2 of 80 s, dt 0.01 s",
     "RMS all 3.2 s"),
    ({"recorded_until": 25.0, "complete": False, "rms_window_s": 20.0},
     "paper: stopped at 25 of 80 s, dt 0.01 s", "RMS last 20 s"),
])
def test_the_tables_title_and_rms_column_say_what_was_recorded(extent: dict[str, object], title: str,
                                                               rms: str) -> None:
    summary = {"scenario": "paper", "duration": 80.0, "dt": 0.01, **extent}
    assert (summary_title(summary), rms_label(summary)) == (title, rms)


def test_a_short_sims_rms_column_is_labelled_as_before() -> None:
    assert rms_label({"scenario": "paper", "duration": 5.0, "dt": 0.01}) == "RMS last 5 s"


def test_a_record_with_windows_line_ends_reads_as_before(tmp_path: Path) -> None:
    files = robot_files(tmp_path, {})
    files["s1"].write_bytes(files["s1"].read_bytes().replace(b"\n", b"\r\n"))
    warnings: list[str] = []
    rec, rows = merge_robot_files(files, IDS, DT, ticks=20, warn=warnings.append)
    assert warnings == [] and len(rows) == 3 * 20 and not any("\r" in r for r in rows)
    np.testing.assert_array_equal(rec.values[3, 1], values("s1", 3))


def test_writing_a_trajectory_reports_its_progress_and_ends_at_every_tick(tmp_path: Path) -> None:
    from swarm.record import Records, write_trajectory

    rng = np.random.default_rng(1)
    rec = Records(t=np.arange(3000) * 0.01, values=rng.normal(size=(3000, 50, 11)),
                  ids=tuple(f"r{i}" for i in range(50)))
    calls: list[tuple[int, int]] = []
    write_trajectory(tmp_path / "t.csv", rec, progress=lambda done, total: calls.append((done, total)))
    assert len(calls) > 2 and calls[-1] == (3000, 3000)  # ~40 MB: a call per MiB written, then the last
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    write_trajectory(tmp_path / "u.csv", rec)
    assert (tmp_path / "t.csv").read_bytes() == (tmp_path / "u.csv").read_bytes()
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert len(lines) == 1 + 3000 * 50 and lines[1].startswith("0.0,r0,")


def test_a_wall_time_not_known_is_said_so() -> None:
    from launch.sim_cmd import wall_text

    assert (wall_text(float("nan")), wall_text(None), wall_text(1.234)) == ("not known", "not known", "1.23 s")


def test_a_dead_robots_body_counts_in_the_closest_approach() -> None:
    """s2 dies at tick 2 at x = 1.0; s1 later drives through that spot: the run's closest approach is there."""
    from swarm.record import Records, standing_positions, summarize

    sc = load_scenario("paper")
    ticks = 6
    vals = np.full((ticks, 3, len(COLUMNS) - 2), 0.0)
    vals[:, 0, 0] = -5.0  # m far away
    vals[:, 1, 0] = np.linspace(0.0, 1.25, ticks)  # s1 passes x = 1.0 at tick 4
    vals[:, 2, 0] = 1.0
    vals[3:, 2] = np.nan  # s2: no rows after its death at tick 2
    vals[0, 1] = np.nan  # s1 joined at tick 1: no position before
    rec = Records(t=np.arange(ticks) * DT, values=vals, ids=IDS)
    xy = standing_positions(rec)
    assert np.isnan(xy[0, 1]).all() and xy[5, 2].tolist() == [1.0, 0.0]
    summary = summarize(sc, rec, 0.0)
    near = summary["closest_approach"]
    assert (near["robots"], near["t"], near["distance"], near["last_recorded"]) == (["s1", "s2"], 4 * DT, 0.0,
                                                                                   {"s2": 2 * DT})
    assert summary["robots"]["s2"]["min_distance"] == 0.0
