"""A robot's counters (agents/counters.py): the latency percentiles its status messages and .json carry."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from agents.counters import RobotCounters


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
