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
from functools import cached_property

import numpy as np

from swarm.angles import wrap, wrap_angle
from swarm.batch import as_rows, deliver
from swarm.jit import kernel, law
from swarm.types import Array

Time = Array | np.float64  # one time per row, or one for all

SAMPLE_WIDTH = 6
HOLE_TICKS = 1.5  # samples further apart than this many ticks have a hole between them (one or more lost);
# halfway between one tick and two, so that the rounding of k dt never decides


class ReadKind(enum.IntEnum):
    BEFORE = 0
    INTERPOLATED = 1
    PREDICTED = 2


Sample = tuple[float, float, float, float, float, float]  # one sample as the laws take it


@law
def interpolate(t_q: float, t_a: float, a: Sample, t_b: float, b: Sample) -> Sample:
    """Linear interpolation between the samples a and b at t_q, with b's heading unwrapped next to a's:
    a + w (b' - a), w = (t_q - t_a) / (t_b - t_a), b' = b but for its heading a + wrap(b - a)."""
    w = (t_q - t_a) / (t_b - t_a)
    d2 = (a[2] + wrap(b[2] - a[2])) - a[2]
    return (a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]), a[2] + w * d2,
            a[3] + w * (b[3] - a[3]), a[4] + w * (b[4] - a[4]), a[5] + w * (b[5] - a[5]))


@law
def predict(t_q: float, t_a: float, a: Sample) -> Sample:
    """The pose of sample a moved on to t_q by its own velocity estimate (the gap-bridging prediction)."""
    h = t_q - t_a
    return a[0] + h * a[3], a[1] + h * a[4], a[2] + h * a[5], a[3], a[4], a[5]


@law
def grid_sample(t_q: float, i: int, count: int, t_i: float, a: Sample, t_next: float, b: Sample,
                initial: Sample) -> Sample:
    """The reading rule on a grid history of ``count`` samples, i = grid_index(...): the resting ``initial``
    sample before it, the interpolation between sample i (a, at t_i) and i + 1 (b), or the prediction from the
    newest (i = count - 1; b is then not read).  Never a hole on the grid: always linear."""
    if i < 0:
        return initial
    if i < count - 1:
        return interpolate(t_q, t_i, a, t_next, b)
    return predict(t_q, t_i, a)


def as_sample(a: Array) -> Sample:
    """A stored sample (6,) as the laws take it: six Python floats."""
    v = a.tolist()
    return v[0], v[1], v[2], v[3], v[4], v[5]


_FLOAT_ONLY = frozenset((float,))  # a C-level type check: a sample is stored on every tick of a follower


def _stored(sample: Sample | Array) -> Sample:
    """A sample as ``DelayBuffer`` keeps it: six Python floats (a tuple of them is kept as it is)."""
    if type(sample) is tuple and len(sample) == SAMPLE_WIDTH and _FLOAT_ONLY.issuperset(map(type, sample)):
        return sample
    return as_sample(np.asarray(sample, dtype=np.float64).reshape(SAMPLE_WIDTH))


@kernel
def _interpolate_rows(t_q: Array, t_a: Array, a: Array, t_b: Array, b: Array, out: Array) -> None:
    for i in range(a.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5] = interpolate(
            t_q[i], t_a[i], (a[i, 0], a[i, 1], a[i, 2], a[i, 3], a[i, 4], a[i, 5]),
            t_b[i], (b[i, 0], b[i, 1], b[i, 2], b[i, 3], b[i, 4], b[i, 5]))


@kernel
def _predict_rows(t_q: Array, t_a: Array, a: Array, out: Array) -> None:
    for i in range(a.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5] = predict(
            t_q[i], t_a[i], (a[i, 0], a[i, 1], a[i, 2], a[i, 3], a[i, 4], a[i, 5]))


def interpolate_samples(
    t_q: Time, t_a: Time, s_a: Array, t_b: Time, s_b: Array, out: Array | None = None
) -> Array:
    """``interpolate_sample`` per row of s_a, s_b (..., 6) (times broadcast); into ``out`` if given."""
    batch, (tq, ta, sa, tb, sb) = as_rows((0, 0, 6, 0, 6), t_q, t_a, s_a, t_b, s_b)
    res = np.empty(sa.shape)
    _interpolate_rows(tq, ta, sa, tb, sb, res)
    return deliver(res, batch, out)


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
    """``predict_into`` per row of s_a (..., 6) (times broadcast); into ``out`` if given."""
    batch, (tq, ta, sa) = as_rows((0, 0, 6), t_q, t_a, s_a)
    res = np.empty(sa.shape)
    _predict_rows(tq, ta, sa, res)
    return deliver(res, batch, out)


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
    # None: what the horizon holds at one sample a tick, and some (a cap below that would cut reads short of T);
    # 100,000 without a tick.
    max_samples: int | None = None
    times: list[float] = field(default_factory=list)
    # Python floats, not arrays: an agent inserts one sample and reads one per tick, and each numpy call costs a
    # processor just woken from its sleep ~40 us against ~1 us for a tuple (docs/performance.md).
    samples: list[Sample] = field(default_factory=list)
    pruned: bool = False
    tick: float = math.inf

    def __post_init__(self) -> None:
        if self.max_samples is None:
            whole = math.isfinite(self.tick) and math.isfinite(self.horizon)
            self.max_samples = math.ceil(self.horizon / self.tick) + 16 if whole else 100_000

    def insert(self, t: float, sample: Sample | Array) -> InsertResult:
        """Add one sample (6 numbers) in time order; a repeated timestamp or one older than the horizon is
        ignored."""
        i = bisect.bisect_left(self.times, t)
        if i < len(self.times) and self.times[i] == t:
            return InsertResult.DUPLICATE
        if self.times and t < self.times[-1] - self.horizon:
            return InsertResult.TOO_OLD
        if i == 0 and self.pruned:
            return InsertResult.TOO_OLD
        self.times.insert(i, t)
        self.samples.insert(i, _stored(sample))
        self._prune()
        return InsertResult.ADDED

    def _prune(self) -> None:
        limit = self.times[-1] - self.horizon
        # Keep the newest sample at or before the limit: a read at the limit interpolates from it.
        keep_from = max(bisect.bisect_right(self.times, limit) - 1, 0)
        assert self.max_samples is not None
        keep_from = max(keep_from, len(self.times) - self.max_samples)
        if keep_from > 0:
            del self.times[:keep_from]
            del self.samples[:keep_from]
            self.pruned = True

    @property
    def newest_time(self) -> float | None:
        return self.times[-1] if self.times else None

    @cached_property
    def _resting(self) -> Sample:
        return as_sample(resting_sample(self.initial_pose))

    def read(self, t_q: float) -> tuple[Array, ReadKind]:
        """The parent's (pose, velocity) at t_q by the module's reading rule; returns the sample and how."""
        s, how = self.read_sample(t_q)
        return np.array(s), how

    def read_sample(self, t_q: float) -> tuple[Sample, ReadKind]:
        """``read`` as the laws take it: six Python floats (what an agent's tick reads)."""
        n = len(self.times)
        if n == 0:
            return self._resting, ReadKind.BEFORE
        i = bisect.bisect_right(self.times, t_q) - 1
        if i < 0:
            if self.pruned:
                return self.samples[0], ReadKind.INTERPOLATED
            return self._resting, ReadKind.BEFORE
        if i == n - 1:
            return predict(t_q, self.times[i], self.samples[i]), ReadKind.PREDICTED
        t_a, t_b = self.times[i], self.times[i + 1]
        if t_b - t_a > HOLE_TICKS * self.tick:
            s_a, s_b = self.hole_slopes(i)
            cubic = hermite_samples(np.float64(t_q), np.float64(t_a), s_a, np.float64(t_b), s_b)
            return as_sample(cubic), ReadKind.INTERPOLATED
        return interpolate(t_q, t_a, self.samples[i], t_b, self.samples[i + 1]), ReadKind.INTERPOLATED

    def hole_slopes(self, i: int) -> tuple[Array, Array]:
        """The samples i and i + 1 around a hole, each with the velocity a Hermite across it should leave and
        reach: its velocity on the parent's arc over the tick beyond it on the side away from the hole (what the
        parent's body did, from the two poses: ``arc_velocity``), else the stored estimate.

        Not the stored estimate first: the one after the hole is the observer's first step across it, whose
        correction jumped by the hole's prediction error (on the paper's paths a turn rate off by up to 1.2 rad/s
        after holes of 1-2 s); with it the cubic was little better than the chord, and worse across 2 s.
        The message after a hole repeats the parent's last 8 samples, so the neighbour is nearly always there.
        """
        s_a, s_b = np.array(self.samples[i]), np.array(self.samples[i + 1])
        one_tick = HOLE_TICKS * self.tick
        if i > 0 and self.times[i] - self.times[i - 1] <= one_tick:
            before = np.array(self.samples[i - 1])
            s_a[3:] = arc_velocity(self.times[i - 1], before, self.times[i], s_a, float(s_a[2]))
        if i + 2 < len(self.times) and self.times[i + 2] - self.times[i + 1] <= one_tick:
            after = np.array(self.samples[i + 2])
            s_b[3:] = arc_velocity(self.times[i + 1], s_b, self.times[i + 2], after, float(s_b[2]))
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


@law
def grid_index(times: Array, count: int, t_q: float, hint: int) -> int:
    """searchsorted(times[:count], t_q, "right") - 1 (-1: before the history), trying ``hint`` and the index after
    it first (the last answer: the next one is usually one further)."""
    if count == 0 or t_q < times[0]:  # before the history (NaN goes on to the search, as searchsorted does)
        return -1
    for i in (hint + 1, hint):
        if 0 <= i < count and times[i] <= t_q and (i == count - 1 or t_q < times[i + 1]):
            return i
    lo, hi = 0, count  # the first index with times[index] > t_q
    while lo < hi:
        mid = (lo + hi) // 2
        if t_q < times[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo - 1


@kernel
def _grid_read_rows(ring: Array, width: int, times: Array, count: int, initial: Array, t_q: Array, hint: int,
                    out: Array) -> int:
    """Every follower f at its own t_q (ring[(j mod capacity) * width + f] is its sample of tick j < count);
    returns the smallest index read (-1 if none), for the capacity check."""
    lowest = count
    cap = ring.shape[0] // width
    for f in range(t_q.shape[0]):
        i = grid_index(times, count, t_q[f], hint)
        hint = i
        lowest = min(lowest, i) if i >= 0 else lowest
        inside = 0 <= i < count - 1
        ra, rb = (i % cap) * width + f, ((i + 1) % cap) * width + f
        out[f, 0], out[f, 1], out[f, 2], out[f, 3], out[f, 4], out[f, 5] = grid_sample(
            t_q[f], i, count, times[i] if i >= 0 else 0.0,
            (ring[ra, 0], ring[ra, 1], ring[ra, 2], ring[ra, 3], ring[ra, 4], ring[ra, 5]),
            times[i + 1] if inside else 0.0,
            (ring[rb, 0], ring[rb, 1], ring[rb, 2], ring[rb, 3], ring[rb, 4], ring[rb, 5]),
            (initial[f, 0], initial[f, 1], initial[f, 2], initial[f, 3], initial[f, 4], initial[f, 5]))
    return lowest


class GridHistory:
    """Histories of F parents at once on the common tick grid t_j = j dt, in a ring of ``capacity`` ticks.

    Reads follow the same rule as ``DelayBuffer.read`` (same index search, same interpolation); its samples
    are one tick apart, never across a hole, so its interpolation is always the linear one.
    """

    def __init__(self, initial_poses: Array, capacity: int, times: Array) -> None:
        self.initial = np.ascontiguousarray(resting_sample(np.asarray(initial_poses, dtype=np.float64)))
        self.capacity = capacity
        self.ring: Array = np.zeros((capacity, len(self.initial), SAMPLE_WIDTH))  # ring[j]: the (F, 6) of tick j
        self.times = np.ascontiguousarray(times, dtype=np.float64)  # every tick time of the run, j * dt
        self.count = 0

    def next_slot(self) -> Array:
        """The (F, 6) slot that the next ``push`` appends; write the samples into it, then ``push()``."""
        slot: Array = self.ring[self.count % self.capacity]
        return slot

    def push(self, samples: Array | None = None) -> None:
        """Append the samples of tick ``count`` (one row per follower); None: they are in ``next_slot()``."""
        if samples is not None:
            self.ring[self.count % self.capacity] = samples
        self.count += 1

    def read(self, t_q: Array | float, out: Array | None = None) -> Array:
        """(F, 6): each follower's parent at its own query time t_q (F,), or all at one time t_q (a scalar).

        Into ``out`` if given.
        """
        f = len(self.initial)
        tq = np.ascontiguousarray(np.broadcast_to(np.asarray(t_q, dtype=np.float64), (f,)))
        res = np.empty((f, SAMPLE_WIDTH))
        ring = self.ring.reshape(-1, SAMPLE_WIDTH)
        lowest = _grid_read_rows(ring, f, self.times, self.count, self.initial, tq, -1, res)
        if 0 <= lowest < self.count - self.capacity + 1:
            raise ValueError("GridHistory read beyond its capacity")
        if out is None:
            return res
        out[...] = res
        return out
