"""The parent's timed history read at t - T: DelayBuffer (one parent, any order) and GridHistory (the grid)."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.delay_buffer import (
    SAMPLE_WIDTH,
    DelayBuffer,
    GridHistory,
    InsertResult,
    ReadKind,
    interpolate_samples,
    predict_sample,
    resting_sample,
)

INITIAL = np.array([0.3, -0.4, 0.1])


def sample(t: float) -> np.ndarray:
    """A smooth made-up (pose, velocity) at parent time t."""
    return np.array([np.sin(t), np.cos(t), 0.5 * t, np.cos(t), -np.sin(t), 0.5])


def test_read_before_any_sample_is_the_initial_pose_at_rest() -> None:
    buf = DelayBuffer(initial_pose=INITIAL, horizon=5.0)
    s, kind = buf.read(-3.0)
    assert kind is ReadKind.BEFORE
    np.testing.assert_array_equal(s, [0.3, -0.4, 0.1, 0.0, 0.0, 0.0])
    buf.read(7.0)  # no history at all: still at rest, whatever the time
    assert buf.read(7.0)[1] is ReadKind.BEFORE
    buf.insert(1.0, sample(1.0))
    s, kind = buf.read(0.5)
    assert kind is ReadKind.BEFORE
    np.testing.assert_array_equal(s, resting_sample(INITIAL))
    assert s.shape == (SAMPLE_WIDTH,)


def test_interpolation_between_samples() -> None:
    buf = DelayBuffer(initial_pose=INITIAL, horizon=10.0)
    a, b = np.array([0.0, 0.0, 0.0, 1.0, 2.0, 0.1]), np.array([1.0, 4.0, 0.5, 3.0, 2.0, -0.1])
    buf.insert(2.0, a)
    buf.insert(3.0, b)
    s, kind = buf.read(2.25)
    assert kind is ReadKind.INTERPOLATED
    np.testing.assert_allclose(s, 0.75 * a + 0.25 * b, rtol=1e-15)
    np.testing.assert_array_equal(buf.read(2.0)[0], a)  # exactly at a sample
    assert buf.read(2.0)[1] is ReadKind.INTERPOLATED


@pytest.mark.parametrize(("th_a", "th_b"), [(np.pi - 0.1, -np.pi + 0.1), (-np.pi + 0.05, np.pi - 0.15)])
def test_interpolation_unwraps_the_heading_across_pi(th_a: float, th_b: float) -> None:
    """From just below +pi to just above -pi the heading turns by 0.2 rad, not by 2 pi - 0.2."""
    a = np.array([0.0, 0.0, th_a, 0.0, 0.0, 0.0])
    b = np.array([1.0, 0.0, th_b, 0.0, 0.0, 0.0])
    buf = DelayBuffer(initial_pose=INITIAL, horizon=10.0)
    buf.insert(0.0, a)
    buf.insert(1.0, b)
    step = np.angle(np.exp(1j * (th_b - th_a)))  # the short way round, |step| = 0.2
    for w in (0.25, 0.5, 0.75):
        s, _ = buf.read(w)
        assert s[2] == pytest.approx(th_a + w * step, abs=1e-12)
        assert s[0] == pytest.approx(w)


def test_out_of_order_insertion_is_kept_in_time_order() -> None:
    buf = DelayBuffer(initial_pose=INITIAL, horizon=100.0)
    rng = np.random.default_rng(4)
    ts = rng.permutation(np.arange(20) * 0.1)
    for t in ts:
        assert buf.insert(float(t), sample(float(t))) is InsertResult.ADDED
    assert buf.times == sorted(buf.times)
    assert len(buf) == 20
    for t, s in zip(buf.times, buf.samples, strict=True):
        np.testing.assert_array_equal(s, sample(t))
    ordered = DelayBuffer(initial_pose=INITIAL, horizon=100.0)
    for t in sorted(ts):
        ordered.insert(float(t), sample(float(t)))
    for tq in np.linspace(-0.5, 2.5, 61):
        np.testing.assert_array_equal(buf.read(float(tq))[0], ordered.read(float(tq))[0])


def test_duplicates_are_ignored() -> None:
    buf = DelayBuffer(initial_pose=INITIAL, horizon=10.0)
    assert buf.insert(1.0, sample(1.0)) is InsertResult.ADDED
    assert buf.insert(2.0, sample(2.0)) is InsertResult.ADDED
    assert buf.insert(1.0, sample(5.0)) is InsertResult.DUPLICATE
    assert buf.insert(2.0, sample(5.0)) is InsertResult.DUPLICATE
    assert len(buf) == 2
    np.testing.assert_array_equal(buf.samples[0], sample(1.0))  # the first copy is kept


def test_prediction_past_the_newest_sample() -> None:
    buf = DelayBuffer(initial_pose=INITIAL, horizon=10.0)
    buf.insert(0.0, sample(0.0))
    newest = np.array([1.0, 2.0, 3.0, 0.5, -0.25, 0.1])
    buf.insert(1.0, newest)
    s, kind = buf.read(1.4)
    assert kind is ReadKind.PREDICTED
    np.testing.assert_allclose(s, [1.2, 1.9, 3.04, 0.5, -0.25, 0.1], rtol=1e-15)
    s, kind = buf.read(1.0)  # at the newest sample: predicted by zero seconds, i.e. the sample itself
    assert kind is ReadKind.PREDICTED
    np.testing.assert_array_equal(s, newest)
    assert buf.newest_time == 1.0


def test_horizon_pruning_keeps_what_a_read_needs() -> None:
    buf = DelayBuffer(initial_pose=INITIAL, horizon=1.0)
    for k in range(51):
        buf.insert(k * 0.1, sample(k * 0.1))
    newest = buf.times[-1]
    assert buf.pruned
    # Everything newer than newest - horizon, and the one sample at or before that limit.
    assert buf.times[0] <= newest - 1.0 < buf.times[1]
    assert len(buf) <= 12
    s, kind = buf.read(newest - 1.0)
    assert kind is ReadKind.INTERPOLATED
    np.testing.assert_allclose(s, interpolate_samples(newest - 1.0, 3.9, sample(3.9), 4.0, sample(4.0)), atol=1e-12)


def test_max_samples_bounds_memory() -> None:
    buf = DelayBuffer(initial_pose=INITIAL, horizon=1e9, max_samples=100)
    for k in range(1000):
        buf.insert(float(k), sample(float(k)))
        assert len(buf) <= 100
    assert buf.times[0] == 900.0 and buf.times[-1] == 999.0
    assert len(buf.samples) == 100


def test_too_old_samples_are_refused() -> None:
    buf = DelayBuffer(initial_pose=INITIAL, horizon=1.0)
    for k in range(31):
        buf.insert(k * 0.1, sample(k * 0.1))
    assert buf.insert(1.0, sample(1.0)) is InsertResult.TOO_OLD  # older than newest - horizon
    oldest = buf.times[0]
    assert buf.insert(oldest - 0.05, sample(0.0)) is InsertResult.TOO_OLD  # before the pruned start
    assert buf.times[0] == oldest
    # A late sample inside the horizon is still welcome.
    assert buf.insert(2.95, sample(2.95)) is InsertResult.ADDED
    # Reading before the kept history (the past was dropped) gives the oldest kept sample, never the rest pose.
    s, kind = buf.read(0.0)
    assert kind is ReadKind.INTERPOLATED
    np.testing.assert_array_equal(s, buf.samples[0])


def test_helpers() -> None:
    s = np.array([1.0, 2.0, 0.5, 0.1, -0.2, 0.3])
    np.testing.assert_allclose(predict_sample(np.float64(2.0), np.float64(0.0), s), [1.2, 1.6, 1.1, 0.1, -0.2, 0.3])
    np.testing.assert_array_equal(resting_sample(np.array([[1.0, 2.0, 3.0]])), [[1, 2, 3, 0, 0, 0]])


def test_grid_history_reads_bit_for_bit_like_delay_buffers() -> None:
    """Same samples, same queries: GridHistory.read equals DelayBuffer.read exactly, for every follower."""
    rng = np.random.default_rng(5)
    f, dt, ticks = 4, 0.01, 400
    times = np.arange(ticks + 1) * dt
    initial = rng.normal(size=(f, 3))
    grid = GridHistory(initial, capacity=ticks + 1, times=times)
    bufs = [DelayBuffer(initial_pose=initial[i], horizon=1e9) for i in range(f)]
    # Headings that cross +-pi often, so unwrapping is exercised.
    heading = np.cumsum(rng.normal(0.0, 1.0, size=(ticks, f)), axis=0)
    heading = np.angle(np.exp(1j * heading))
    data = np.concatenate((rng.normal(size=(ticks, f, 2)), heading[..., None], rng.normal(size=(ticks, f, 3))), -1)
    # Before any sample: both at rest at the initial pose.
    q0 = rng.uniform(-1, 1, f)
    before = grid.read(q0)
    for i in range(f):
        np.testing.assert_array_equal(before[i], bufs[i].read(float(q0[i]))[0])
    for k in range(ticks):
        grid.push(data[k])
        for i in range(f):
            bufs[i].insert(float(times[k]), data[k, i])
        if k % 7 == 0 or k < 3:
            # Queries before the history, between samples, on samples, and past the newest (prediction).
            tq = np.concatenate((rng.uniform(-0.5, times[k] + 0.05, size=f - 1), [times[max(k - 3, 0)]])).astype(
                np.float64
            )
            tq[rng.integers(0, f)] = times[k] + 0.013
            got = grid.read(tq)
            for i in range(f):
                want, _ = bufs[i].read(float(tq[i]))
                assert np.array_equal(got[i], want), (k, i, tq[i])


def test_grid_history_refuses_to_read_beyond_its_capacity() -> None:
    dt = 0.1
    times = np.arange(101) * dt
    grid = GridHistory(np.zeros((1, 3)), capacity=5, times=times)
    for k in range(20):
        grid.push(np.full((1, SAMPLE_WIDTH), float(k)))
    grid.read(np.array([times[19] - 0.25]))  # inside the ring
    with pytest.raises(ValueError, match="capacity"):
        grid.read(np.array([times[19] - 1.0]))
