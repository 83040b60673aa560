"""Rates of a robot's status counters over a window of swarm time: its tick rate, and the share of its parent's
ticks that never reached it (the drop rate), as the dashboard and the launcher's live table show them."""

from __future__ import annotations

import math
from collections import deque

RATE_WINDOW = 4.0  # s of swarm time over which tick, delivery and drop rates are measured


class RateWindow:
    """d(count)/d(swarm time) over the last ``window`` s, from (t, count) samples (counters of status messages)."""

    def __init__(self, window: float = RATE_WINDOW) -> None:
        self.window = window
        self.samples: deque[tuple[float, float]] = deque()

    def add(self, t: float, count: float) -> None:
        if not (math.isfinite(t) and math.isfinite(count)):
            return
        if self.samples and (t < self.samples[-1][0] - 1e-9 or count < self.samples[-1][1]):
            self.samples.clear()  # a restart: counters and time start again
        if self.samples and t <= self.samples[-1][0] + 1e-9:
            return  # no tick since the last one (paused): nothing new
        self.samples.append((t, count))
        while len(self.samples) > 2 and self.samples[1][0] <= t - self.window:
            self.samples.popleft()

    def rate(self, min_span: float = 0.5) -> float:
        if len(self.samples) < 2:
            return float("nan")
        (t0, c0), (t1, c1) = self.samples[0], self.samples[-1]
        return (c1 - c0) / (t1 - t0) if t1 - t0 >= min_span else float("nan")

    def clear(self) -> None:
        self.samples.clear()


def drop_rate(delivered_per_s: float, parent_ticks_per_s: float) -> float:
    """The share of the parent's samples that were not delivered to the child, in [0, 1]; nan if unknown."""
    if not (math.isfinite(delivered_per_s) and math.isfinite(parent_ticks_per_s)) or parent_ticks_per_s <= 0:
        return float("nan")
    return min(1.0, max(0.0, 1.0 - delivered_per_s / parent_ticks_per_s))
