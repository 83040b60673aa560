"""A robot's counters (agents/counters.py): the latency percentiles its status messages and .json carry."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from agents.counters import RobotCounters, save_counters


@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=300))
def test_latency_percentiles_are_numpys_linear_percentiles(latencies: list[float]) -> None:
    c = RobotCounters()
    c.latencies.extend(latencies)
    got = c.latency_percentiles_ms((0.0, 50.0, 99.0, 100.0))
    want = np.percentile(np.array(list(c.latencies)), (0.0, 50.0, 99.0, 100.0)) * 1e3
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_latency_percentiles_keep_the_recent_window_and_are_nan_before_any() -> None:
    c = RobotCounters()
    assert all(math.isnan(v) for v in c.latency_percentiles_ms((50.0, 99.0)))
    c.latencies.extend([1.0] * 5000 + [0.001] * 2000)  # only the newest 2000 are kept
    assert c.latency_percentiles_ms((50.0, 99.0)) == (1.0, 1.0)


def test_a_restarted_robots_counters_keep_its_earlier_runs(tmp_path: Path) -> None:
    path = tmp_path / "s1.json"
    save_counters(path, {"ticks": 100, "events": [["lost", 1.0]]})
    save_counters(path, {"ticks": 40})  # restarted once
    save_counters(path, {"ticks": 7})  # and again
    got = json.loads(path.read_text())
    assert got["ticks"] == 7
    assert got["earlier_runs"] == [{"ticks": 100, "events": [["lost", 1.0]]}, {"ticks": 40}]
    assert got["all_runs"] == {"processes": 3, "ticks": 147}


def test_the_sums_over_a_restarted_robots_processes_count_whole_numbers_only(tmp_path: Path) -> None:
    path = tmp_path / "s1.json"
    path.write_text('{"ticks": 1')  # cut short by a kill: a process that adds nothing
    save_counters(path, {"ticks": 5, "received": 4, "rejected": {"schema": 1}, "closed": False, "drop_rate": 0.2})
    save_counters(path, {"ticks": 3, "received": 3, "rejected": {}, "closed": True, "drop_rate": 0.0})
    got = json.loads(path.read_text())
    assert got["all_runs"] == {"processes": 3, "ticks": 8, "received": 7}
    assert "all_runs" not in got["earlier_runs"][1]  # each earlier process is kept as it wrote itself


def test_counters_cut_short_by_a_kill_are_kept_as_text(tmp_path: Path) -> None:
    path = tmp_path / "s1.json"
    path.write_text('{"ticks": 1')
    save_counters(path, {"ticks": 2})
    assert json.loads(path.read_text()) == {"ticks": 2, "earlier_runs": [{"unreadable": '{"ticks": 1'}],
                                            "all_runs": {"processes": 2, "ticks": 2}}


def test_the_counters_file_is_strict_json(tmp_path: Path) -> None:
    path = tmp_path / "m.json"
    save_counters(path, RobotCounters().as_dict())  # no latency measured yet: NaN percentiles
    text = path.read_text()
    assert "NaN" not in text and json.loads(text)["latency_p50_ms"] is None
