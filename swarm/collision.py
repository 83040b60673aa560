"""The collision condition of Fig. 2 and the run's closest approach."""

from __future__ import annotations

import numpy as np

from swarm.reference import Reference
from swarm.types import Array


def path_separation(ref: Reference, delay: float, t: Array) -> Array:
    """|a(T)| = |p_r(t) - p_r(t - T)| along the path (Fig. 2)."""
    now, then = ref.flat_outputs(t), ref.flat_outputs(t - delay)
    return np.asarray(np.hypot(now.x - then.x, now.y - then.y), dtype=np.float64)


def _span(ref: Reference, horizon: float) -> float:
    return ref.period if ref.period is not None else horizon


def min_path_separation(ref: Reference, delay: float, horizon: float, step: float = 0.01) -> float:
    """The minimum over the path of |p(t) - p(t - T)|: over one period for a closed path, else [0, horizon]."""
    t = np.arange(0.0, _span(ref, horizon) + step, step)
    return float(path_separation(ref, delay, t).min())


def collision_margin(ref: Reference, delay: float, delta: float, horizon: float) -> float:
    """min_t |a(T)| - 2 delta: positive when robots T apart on the path never touch (Fig. 2)."""
    return min_path_separation(ref, delay, horizon) - 2.0 * delta


def smallest_safe_delay(
    ref: Reference, delta: float, horizon: float, t_max: float | None = None, step: float = 0.01
) -> float | None:
    """The smallest T with min_t |p(t) - p(t - T)| > 2 delta, to ``step``; None if none up to t_max."""
    t_max = t_max if t_max is not None else _span(ref, horizon)
    t = np.arange(0.0, _span(ref, horizon) + step, step)
    for delay in np.arange(step, t_max + step, step):
        if path_separation(ref, float(delay), t).min() > 2.0 * delta:
            return float(delay)
    return None


def nearest_distances(xy: Array) -> Array:
    """(N,) distance from each robot to its nearest other robot; xy is (N, 2)."""
    n = len(xy)
    if n < 2:
        return np.full(n, np.inf)
    if n <= 512:
        d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        np.fill_diagonal(d, np.inf)
        return np.asarray(d.min(axis=1), dtype=np.float64)
    from scipy.spatial import cKDTree  # many robots: a k-d tree instead of N^2 distances

    dist, _ = cKDTree(xy).query(xy, k=2)
    return np.asarray(dist[:, 1], dtype=np.float64)
