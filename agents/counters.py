"""What a robot counts so that a user can judge it: ticks, deadline misses, samples and their latency."""

from __future__ import annotations

import json
import math
import os
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.record import json_ready


@dataclass
class RobotCounters:
    ticks: int = 0
    deadline_misses: int = 0
    skipped_ticks: int = 0
    received: int = 0
    accepted: int = 0
    delivered: int = 0
    reattached: int = 0
    recovered: int = 0
    past_samples: int = 0  # the parent's samples taken from its past: joined late (or restarted), or re-attached
    late: int = 0
    duplicates: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    callback_errors: int = 0
    inbox_overflow: int = 0  # samples lost unread because an inbox was full
    lockstep_timeouts: int = 0
    predicted_ticks: int = 0
    stale_ticks: int = 0
    latencies: deque[float] = field(default_factory=lambda: deque(maxlen=2000))  # s, recent one-way
    last_e12: float = float("nan")
    last_e3: float = float("nan")

    def latency_percentiles_ms(self, qs: tuple[float, ...]) -> tuple[float, ...]:
        """Percentiles of the recent one-way latencies in ms, from one pass over them (NaN before any)."""
        if not self.latencies:
            return tuple(float("nan") for _ in qs)
        # numpy's default (linear) percentile from one sort in C: this runs for every status message, on a
        # processor just woken from sleep, where numpy's percentile costs twice as much.
        s = sorted(self.latencies)
        out = []
        for q in qs:
            x = q / 100.0 * (len(s) - 1)
            lo = int(x)
            hi = min(lo + 1, len(s) - 1)
            out.append((s[lo] + (s[hi] - s[lo]) * (x - lo)) * 1e3)
        return tuple(out)

    def as_dict(self) -> dict[str, Any]:
        p50, p99 = self.latency_percentiles_ms((50.0, 99.0))
        return {
            "ticks": self.ticks,
            "deadline_misses": self.deadline_misses,
            "skipped_ticks": self.skipped_ticks,
            "received": self.received,
            "accepted": self.accepted,
            "delivered": self.delivered,
            "reattached": self.reattached,
            "recovered": self.recovered,
            "past_samples": self.past_samples,
            "late": self.late,
            "duplicates": self.duplicates,
            "rejected": dict(self.rejected),
            "rejected_total": sum(self.rejected.values()),
            "callback_errors": self.callback_errors,
            "inbox_overflow": self.inbox_overflow,
            "lockstep_timeouts": self.lockstep_timeouts,
            "predicted_ticks": self.predicted_ticks,
            "stale_ticks": self.stale_ticks,
            "latency_p50_ms": p50,
            "latency_p99_ms": p99,
            "last_e12": self.last_e12,
            "last_e3": self.last_e3,
        }

    def status_numbers(self) -> dict[str, float]:
        """The flat numbers of a status message."""
        d = self.as_dict()
        # NaN (no latency measured yet, no parent) is left out: the wire carries finite numbers only.
        return {k: float(v) for k, v in d.items()
                if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)}


def earlier_runs(path: Path) -> list[Any]:
    """The counters of the robot's earlier processes that ``path`` holds already (it was restarted), oldest first:
    the file's own ``earlier_runs`` and then the file itself (one cut short by a kill kept as its text)."""
    if not path.exists():
        return []
    text = path.read_text()
    try:
        old = json.loads(text)
    except ValueError:
        old = {"unreadable": text}
    if not isinstance(old, dict):
        return []
    old.pop("all_runs", None)
    return [*old.pop("earlier_runs", []), old]


def all_runs(runs: list[Any]) -> dict[str, int]:
    """A restarted robot's counts (its whole numbers: ticks, misses, samples, the shaper's, ...) summed over its
    processes, oldest first, so that the whole run's ticks are read in one place; a file a kill cut short (kept
    as its text) counts as a process and adds nothing."""
    total: Counter[str] = Counter()
    for run in runs:
        if isinstance(run, dict):
            total.update({k: v for k, v in run.items() if isinstance(v, int) and not isinstance(v, bool)})
    return {"processes": len(runs), **total}


def write_counters(path: Path, counters: dict[str, Any], earlier: list[Any]) -> None:
    """Write a robot's counters to ``path`` as strict JSON (NaN as null), with ``earlier`` as ``earlier_runs``
    and the sums over every process as ``all_runs``: whole or not at all (a new file moved over the old), since
    a running robot rewrites it every few seconds and a kill may come at any moment."""
    doc = {**counters, "earlier_runs": earlier, "all_runs": all_runs([*earlier, counters])} if earlier else counters
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(json_ready(doc), indent=1, allow_nan=False) + "\n")
    os.replace(tmp, path)


def save_counters(path: Path, counters: dict[str, Any]) -> None:
    """Write a robot's counters to ``path``; the counters of an earlier process of the same robot (it was
    restarted) that are there already move into the new file's ``earlier_runs``, oldest first."""
    write_counters(path, counters, earlier_runs(path))
