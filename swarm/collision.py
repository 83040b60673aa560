"""The collision condition of Fig. 2 and the run's closest approach."""

from __future__ import annotations

from collections.abc import Sequence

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


def closest_pair_on_path(
    ref: Reference, ids: Sequence[str], total_delays: Array, horizon: float, step: float = 0.01
) -> tuple[str, str, float] | None:
    """Of every two robots, the pair that comes closest once both track, and how close: robots whose total delays
    behind the root differ by D are |p(t) - p(t - D)| apart (Fig. 2 for any two robots, not only parent and
    child).  On a closed path D counts modulo the period, so robots far apart in the formation may meet.  A robot
    ``horizon`` or more behind the root never reaches the path within it and is in no pair.

    Delays are taken to the path's grid ``step`` (the separation to within step/2 of the path's speed); the
    pairs' grid shifts come from one autocorrelation of where the robots sit on the grid, so the cost grows
    with the grid, not with the number of pairs.  None for fewer than two robots."""
    if len(ids) < 2:
        return None
    period = ref.period
    span = period if period is not None else horizon
    n = max(2, int(np.ceil(span / step)))
    grid = span / n
    f = ref.flat_outputs(np.arange(n, dtype=np.float64) * grid)
    xy = np.stack((f.x, f.y), axis=1)
    delays = np.asarray(total_delays, dtype=np.float64)
    # A robot a horizon or more behind the root never reaches the path within it, whatever its shape: no pair of
    # the path.
    ticks = max(2, int(np.ceil(horizon / step)))
    on_path = np.flatnonzero(np.rint(delays / (horizon / ticks)) < ticks)
    if len(on_path) < 2:
        return None
    ids = [ids[i] for i in on_path.tolist()]
    g = np.rint(delays[on_path] / grid).astype(np.int64)
    if period is not None:
        g %= n
        size = n
    else:
        size = 2 * n + 1
    occupied = np.bincount(g, minlength=size).astype(np.float64)
    counts = np.rint(np.fft.irfft(np.abs(np.fft.rfft(occupied, size)) ** 2, size))  # pairs at each shift
    counts[0] -= len(g)  # a robot with itself
    shifts = np.nonzero(counts[:n] > 0.5)[0]  # shifts of 0 to n - 1 ticks of the grid: each pair once
    best, best_s = np.inf, -1
    for s_ in shifts:
        s = int(s_)
        if period is not None:
            sep = float(np.hypot(*(xy - np.roll(xy, s, axis=0)).T).min())
        else:
            sep = 0.0 if s == 0 else float(np.hypot(*(xy[s:] - xy[:-s]).T).min())
        if sep < best:
            best, best_s = sep, s
    if best_s < 0:
        return None
    where = g.tolist()
    first: dict[int, int] = {}
    for i, gi in enumerate(where):
        if best_s == 0 and gi in first:
            return ids[first[gi]], ids[i], best
        first.setdefault(gi, i)
    for i, gi in enumerate(where):
        j = first.get((gi - best_s) % n if period is not None else gi - best_s)
        if j is not None and j != i:
            return ids[j], ids[i], best
    return None


def closest_pair_warning(
    ref: Reference, ids: Sequence[str], total_delays: Array, delta: float, horizon: float
) -> str | None:
    """A warning if two robots come within 2 delta of each other on the path (``closest_pair_on_path``); None for
    two with the same total delay, which the scenario's loader warns about already (they meet everywhere)."""
    pair = closest_pair_on_path(ref, ids, total_delays, horizon)
    if pair is None or pair[2] > 2.0 * delta:
        return None
    a, b, sep = pair
    d = {r: float(x) for r, x in zip(ids, total_delays, strict=True)}
    gap = abs(d[a] - d[b])
    if gap == 0.0:
        return None
    period = f" (the path's period is {ref.period:.2f} s)" if ref.period is not None else ""
    return (f"robots {a} and {b} come within {sep:.3f} m of each other on the path (2 delta = {2 * delta:g} m): their "
            f"total delays behind the root differ by {gap:g} s{period}")


def nearest_distances(xy: Array) -> Array:
    """(N,) distance from each robot to its nearest other robot; xy is (N, 2)."""
    n = len(xy)
    if n < 2:
        return np.full(n, np.inf)
    if n <= 64:  # measured here: all pairs are faster up to ~64 robots, the tree beyond (6 ms vs 0.3 at 512)
        d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
        np.fill_diagonal(d, np.inf)
        return np.asarray(d.min(axis=1), dtype=np.float64)
    from scipy.spatial import cKDTree  # many robots: a k-d tree instead of N^2 distances

    dist, _ = cKDTree(xy).query(xy, k=2)
    return np.asarray(dist[:, 1], dtype=np.float64)
