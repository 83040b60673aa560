"""The parent's timed history of (pose, estimated velocity), read at t - T.

A sample is 6 floats: the parent's measured pose (x, y, theta) and the child's estimate of its velocity
(x', y', theta') at the parent's own timestamp.  Two containers share the same reading rule:
``DelayBuffer`` (one parent, samples arriving in any order, used by an agent) and ``GridHistory``
(every follower at once on the common tick grid, used by the simulator).  The rule is:

* t_q before the history (or no history yet): the parent rests at its initial pose, velocity zero;
* t_q between two samples: linear interpolation, the heading unwrapped across the pair.  Across a hole (a
  ``DelayBuffer`` that knows the tick: samples more than ``HOLE_TICKS`` ticks apart) a cubic Hermite
  instead, since the chord of a hole cuts the parent's curve (``hermite_samples``, slopes by ``hole_slopes``).
  Samples one tick apart (every read of the simulator and of a fault-free run) stay linear, to the bit;
* t_q at or after the newest sample: the newest pose moved on by its velocity estimate (prediction).
"""

from __future__ import annotations

import bisect
import enum
import math
from dataclasses import dataclass, field

import numpy as np

from swarm.angles import wrap_angle
from swarm.types import Array, IntArray

Time = Array | np.float64  # one time per row, or one for all

SAMPLE_WIDTH = 6
HOLE_TICKS = 1.5  # samples further apart than this many ticks have a hole between them (one or more lost);
# halfway between one tick and two, so that the rounding of k dt never decides


class ReadKind(enum.IntEnum):
    BEFORE = 0
    INTERPOLATED = 1
    PREDICTED = 2


def interpolate_samples(
    t_q: Time, t_a: Time, s_a: Array, t_b: Time, s_b: Array, out: Array | None = None
) -> Array:
    """Linear interpolation between samples a and b at t_q, with b's heading unwrapped next to a's.

    s_a + w (b - s_a) with w = (t_q - t_a) / (t_b - t_a) and b = s_b but for its heading
    s_a + wrap(s_b - s_a); into ``out`` if given (it must not overlap s_a or s_b).
    """
    w = np.asarray((t_q - t_a) / (t_b - t_a))[..., None]
    if out is None:
        same = s_a.shape == s_b.shape and w.size == 1
        out = np.empty(s_a.shape if same else np.broadcast_shapes(s_a.shape, s_b.shape, w.shape))
    d = np.subtract(s_b, s_a, out=out)  # b - s_a, but for the heading:
    d2, a2 = d[..., 2:3], s_a[..., 2:3]  # (..., 1) rather than 0-d views: numpy is slow on 0-d outputs
    wrap_angle(d2, out=d2)
    np.add(a2, d2, out=d2)  # b's heading
    np.subtract(d2, a2, out=d2)
    np.multiply(w, d, out=d)
    return np.add(s_a, d, out=out)


def hermite_samples(t_q: Time, t_a: Time, s_a: Array, t_b: Time, s_b: Array) -> Array:
    """The cubic Hermite between samples a and b at t_q: through both poses with the samples' velocities as
    slopes (b's heading unwrapped next to a's, as in linear interpolation), and as velocity its derivative, so
    that the target's speed and turn rate are those of the path it follows.

    With h = t_b - t_a and s = (t_q - t_a) / h: p = h00 p_a + h01 p_b + h (h10 v_a + h11 v_b) and
    p' = h00' (p_a - p_b) / h + h10' v_a + h11' v_b (h01' = -h00').
    """
    h = np.asarray(np.subtract(t_b, t_a))[..., None]
    s = np.asarray(np.subtract(t_q, t_a))[..., None] / h
    p_a, v_a, v_b = s_a[..., :3], s_a[..., 3:], s_b[..., 3:]
    p_b = np.array(s_b[..., :3], dtype=np.float64)
    p_b[..., 2] = p_a[..., 2] + wrap_angle(s_b[..., 2] - p_a[..., 2])
    s2, s3 = s * s, s * s * s
    h00, h10, h01, h11 = 2.0 * s3 - 3.0 * s2 + 1.0, s3 - 2.0 * s2 + s, 3.0 * s2 - 2.0 * s3, s3 - s2
    d00, d10, d11 = 6.0 * s2 - 6.0 * s, 3.0 * s2 - 4.0 * s + 1.0, 3.0 * s2 - 2.0 * s
    pose = h00 * p_a + h01 * p_b + h * (h10 * v_a + h11 * v_b)
    velocity = d00 * (p_a - p_b) / h + d10 * v_a + d11 * v_b
    return np.concatenate((pose, velocity), axis=-1)


def arc_velocity(t_0: float, s_0: Array, t_1: float, s_1: Array, heading: float) -> Array:
    """(x', y', theta') at ``heading`` on the arc a unicycle drove from pose s_0 to pose s_1 under one held input.

    The arc turns by d theta = wrap(theta_1 - theta_0) and its chord is 2 (v / omega) sin(d theta / 2) long
    along the mean heading: v = +-|chord| / ((t_1 - t_0) sinc(d theta / 2)), forwards when the chord points the
    way of the mean heading.  Exact for the parent's body, which holds its input over a tick (measured poses
    with noise bring it in divided by the tick).
    """
    h = t_1 - t_0
    dx, dy = float(s_1[0] - s_0[0]), float(s_1[1] - s_0[1])
    turn = float(wrap_angle(s_1[2] - s_0[2]))
    mid = float(s_0[2]) + turn / 2.0
    v = np.hypot(dx, dy) / (h * float(np.sinc(turn / 2.0 / np.pi)))
    if dx * np.cos(mid) + dy * np.sin(mid) < 0.0:
        v = -v
    return np.array([v * np.cos(heading), v * np.sin(heading), turn / h])


def predict_sample(t_q: Time, t_a: Time, s_a: Array, out: Array | None = None) -> Array:
    """The pose of sample a moved on to t_q by its own velocity estimate (the gap-bridging prediction).

    Into ``out`` if given (it must not overlap s_a).
    """
    h = np.asarray(t_q - t_a)[..., None]
    if out is None:
        out = np.empty(s_a.shape if h.size == 1 else np.broadcast_shapes(s_a.shape, h.shape))
    out[..., 3:] = s_a[..., 3:]
    pose = np.multiply(h, s_a[..., 3:], out=out[..., :3])
    np.add(s_a[..., :3], pose, out=pose)
    return out


def resting_sample(initial_pose: Array) -> Array:
    """The parent before its history starts: at its initial pose, not moving."""
    return np.concatenate((initial_pose, np.zeros_like(initial_pose)), axis=-1)


class InsertResult(enum.Enum):
    ADDED = "added"
    DUPLICATE = "duplicate"
    TOO_OLD = "too_old"


@dataclass
class DelayBuffer:
    """One parent's history for one child: ordered by the parent's timestamp, bounded in time and size.

    ``horizon`` is how far back reads will go (the child's T plus margin); samples older than the newest
    sample minus the horizon are dropped, except the one just before that limit which interpolation needs.
    ``tick``: the parent's tick; given it, reads across a hole (samples over ``HOLE_TICKS`` ticks apart)
    follow a Hermite cubic.  Without it every read between samples is linear.
    """

    initial_pose: Array
    horizon: float
    max_samples: int = 100_000
    times: list[float] = field(default_factory=list)
    samples: list[Array] = field(default_factory=list)
    pruned: bool = False
    tick: float = math.inf

    def insert(self, t: float, sample: Array) -> InsertResult:
        """Add one sample in time order; a repeated timestamp or one older than the horizon is ignored."""
        i = bisect.bisect_left(self.times, t)
        if i < len(self.times) and self.times[i] == t:
            return InsertResult.DUPLICATE
        if self.times and t < self.times[-1] - self.horizon:
            return InsertResult.TOO_OLD
        if i == 0 and self.pruned:
            return InsertResult.TOO_OLD
        self.times.insert(i, t)
        self.samples.insert(i, np.asarray(sample, dtype=np.float64))
        self._prune()
        return InsertResult.ADDED

    def _prune(self) -> None:
        limit = self.times[-1] - self.horizon
        # Keep the newest sample at or before the limit: a read at the limit interpolates from it.
        keep_from = max(bisect.bisect_right(self.times, limit) - 1, 0)
        keep_from = max(keep_from, len(self.times) - self.max_samples)
        if keep_from > 0:
            del self.times[:keep_from]
            del self.samples[:keep_from]
            self.pruned = True

    @property
    def newest_time(self) -> float | None:
        return self.times[-1] if self.times else None

    def read(self, t_q: float) -> tuple[Array, ReadKind]:
        """The parent's (pose, velocity) at t_q by the module's reading rule; returns the sample and how."""
        n = len(self.times)
        if n == 0:
            return resting_sample(self.initial_pose), ReadKind.BEFORE
        i = bisect.bisect_right(self.times, t_q) - 1
        if i < 0:
            if self.pruned:
                return self.samples[0].copy(), ReadKind.INTERPOLATED
            return resting_sample(self.initial_pose), ReadKind.BEFORE
        tq = np.float64(t_q)
        if i == n - 1:
            return predict_sample(tq, np.float64(self.times[i]), self.samples[i]), ReadKind.PREDICTED
        t_a, t_b = self.times[i], self.times[i + 1]
        if t_b - t_a > HOLE_TICKS * self.tick:
            s_a, s_b = self.hole_slopes(i)
            return hermite_samples(tq, np.float64(t_a), s_a, np.float64(t_b), s_b), ReadKind.INTERPOLATED
        s = interpolate_samples(tq, np.float64(t_a), self.samples[i], np.float64(t_b), self.samples[i + 1])
        return s, ReadKind.INTERPOLATED

    def hole_slopes(self, i: int) -> tuple[Array, Array]:
        """The samples i and i + 1 around a hole, each with the velocity a Hermite across it should leave and
        reach: its velocity on the parent's arc over the tick beyond it on the side away from the hole (what the
        parent's body did, from the two poses: ``arc_velocity``), else the stored estimate.

        Not the stored estimate first: the one after the hole is the observer's first step across it, whose
        correction jumped by the hole's prediction error (on the paper's paths a turn rate off by up to 1.2 rad/s
        after holes of 1-2 s); with it the cubic was little better than the chord, and worse across 2 s.
        The message after a hole repeats the parent's last 8 samples, so the neighbour is nearly always there.
        """
        s_a, s_b = self.samples[i].copy(), self.samples[i + 1].copy()
        one_tick = HOLE_TICKS * self.tick
        if i > 0 and self.times[i] - self.times[i - 1] <= one_tick:
            s_a[3:] = arc_velocity(self.times[i - 1], self.samples[i - 1], self.times[i], s_a, float(s_a[2]))
        if i + 2 < len(self.times) and self.times[i + 2] - self.times[i + 1] <= one_tick:
            s_b[3:] = arc_velocity(self.times[i + 1], s_b, self.times[i + 2], self.samples[i + 2], float(s_b[2]))
        return s_a, s_b

    def __len__(self) -> int:
        return len(self.times)

    def gap_at(self, t_q: float) -> float:
        """How long the history is silent around t_q: the interval between the samples that bracket it, or
        the time since the newest sample when t_q is past it (0 before the history or with no samples)."""
        n = len(self.times)
        i = bisect.bisect_right(self.times, t_q) - 1
        if n == 0 or i < 0:
            return 0.0
        if i == n - 1:
            return t_q - self.times[i]
        return self.times[i + 1] - self.times[i]


class GridHistory:
    """Histories of F parents at once on the common tick grid t_j = j dt, in a ring of ``capacity`` ticks.

    Reads follow the same rule as ``DelayBuffer.read`` (same index search, same interpolation); its samples
    are one tick apart, never across a hole, so its interpolation is always the linear one.
    """

    def __init__(self, initial_poses: Array, capacity: int, times: Array) -> None:
        self.initial = np.asfortranarray(resting_sample(np.asarray(initial_poses, dtype=np.float64)))
        self.capacity = capacity
        # ring[j] is the (F, 6) slot of tick j mod capacity, stored column by column (each of the six values
        # of all followers contiguous), as the simulator's arrays are.
        self.ring: Array = np.zeros((capacity, SAMPLE_WIDTH, len(self.initial))).transpose(0, 2, 1)
        self.times = times  # every tick time of the run, times[j] = j * dt
        self.count = 0
        self._hint = -1  # the index of the last uniform read: the next one is usually one further

    def next_slot(self) -> Array:
        """The (F, 6) slot that the next ``push`` appends; write the samples into it, then ``push()``."""
        slot: Array = self.ring[self.count % self.capacity]
        return slot

    def push(self, samples: Array | None = None) -> None:
        """Append the samples of tick ``count`` (one row per follower); None: they are in ``next_slot()``."""
        if samples is not None:
            self.ring[self.count % self.capacity] = samples
        self.count += 1

    def _index(self, t_q: float) -> int:
        """searchsorted(times[:count], t_q, "right") - 1, trying the last answer and the next one first."""
        n, times = self.count, self.times
        if t_q < times[0]:  # before the history (NaN goes on to searchsorted)
            self._hint = -1
            return -1
        for i in (self._hint + 1, self._hint):
            if 0 <= i < n and times[i] <= t_q and (i == n - 1 or t_q < times[i + 1]):
                break
        else:
            i = int(np.searchsorted(times[:n], t_q, side="right")) - 1
        self._hint = i
        return i

    def read(self, t_q: Array | float, out: Array | None = None) -> Array:
        """(F, 6): each follower's parent at its own query time t_q (F,), or all at one time t_q (a scalar).

        Into ``out`` if given.
        """
        n = self.count
        if out is None:
            out = np.empty(self.initial.shape, order="F")
        if n == 0:
            out[...] = self.initial
            return out
        if np.ndim(t_q) == 0 or len(t_q) == 1 or t_q.min() == t_q.max():  # type: ignore[arg-type, union-attr]
            # One query time for every follower: one index, whole slots, no gathers.
            tq = np.float64(t_q) if np.ndim(t_q) == 0 else np.asarray(t_q, dtype=np.float64).flat[0]
            i0 = self._index(float(tq))
            if 0 <= i0 < n - self.capacity + 1:
                raise ValueError("GridHistory read beyond its capacity")
            cap, times = self.capacity, self.times
            if i0 < 0:
                out[...] = self.initial
            elif i0 < n - 1:
                a, b = self.ring[i0 % cap], self.ring[(i0 + 1) % cap]
                interpolate_samples(tq, times[i0], a, times[i0 + 1], b, out=out)
            else:
                predict_sample(tq, times[n - 1], self.ring[(n - 1) % cap], out=out)
            return out
        t_q = np.asarray(t_q, dtype=np.float64)
        out[...] = self.initial
        i: IntArray = np.searchsorted(self.times[:n], t_q, side="right") - 1
        if np.any((i >= 0) & (i < n - self.capacity + 1)):
            raise ValueError("GridHistory read beyond its capacity")
        cols = np.arange(len(t_q))
        inter = (i >= 0) & (i < n - 1)
        last = i == n - 1
        if np.any(inter):
            c, j = cols[inter], i[inter]
            out[c] = interpolate_samples(
                t_q[c],
                self.times[j],
                self.ring[j % self.capacity, c],
                self.times[j + 1],
                self.ring[(j + 1) % self.capacity, c],
            )
        if np.any(last):
            c = cols[last]
            out[c] = predict_sample(t_q[c], self.times[n - 1], self.ring[(n - 1) % self.capacity, c])
        return out
