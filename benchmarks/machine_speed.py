"""How fast this machine runs plain Python and numpy right now: the yardstick beside the absolute figures.

    .venv/bin/python benchmarks/machine_speed.py

These machines' speed drifts (the same loop has taken 0.79 s and 1.34 s within an hour, with nothing else
running), so ``swarm bench`` times two fixed workloads at its start and at its end; figures in µs, % of a core
or robot-steps/s from two runs compare once divided by them.  Each is the median of several repeats.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np


def _python_work() -> float:
    s = 0.0
    for i in range(100_000):
        s += math.sin(i * 1e-3) * 0.5
    return s


def _numpy_work(x: np.ndarray) -> float:
    return float(np.sin(x).sum())


def measure(repeats: int = 7) -> dict[str, float]:
    """``python_loop_ms``: 100,000 iterations of a float loop calling math.sin; ``numpy_sin_ns``: numpy's sine per
    element of a 1,000,000-element float64 array."""
    x = np.linspace(0.0, 100.0, 1_000_000)
    py, nps = [], []
    _python_work()
    _numpy_work(x)
    for _ in range(repeats):
        t0 = time.perf_counter()
        _python_work()
        t1 = time.perf_counter()
        _numpy_work(x)
        t2 = time.perf_counter()
        py.append(t1 - t0)
        nps.append(t2 - t1)
    return {"python_loop_ms": statistics.median(py) * 1e3, "numpy_sin_ns": statistics.median(nps) / len(x) * 1e9}


def python_loop_ms(repeats: int = 3) -> float:
    """``python_loop_ms`` of ``measure`` alone (the quick yardstick around each part of ``swarm bench``)."""
    _python_work()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _python_work()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


if __name__ == "__main__":
    m = measure()
    print(f"python_loop_ms {m['python_loop_ms']:.1f}\nnumpy_sin_ns   {m['numpy_sin_ns']:.2f}")
