"""Run records (swarm/record.py): the merged trajectory.csv of a launched run, read back robot by robot, and the
summary as strict JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from swarm.record import COLUMNS, json_text, merge_robot_files, read_trajectory, row_text, write_rows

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
