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


def test_a_buffer_of_many_ticks_keeps_its_whole_horizon() -> None:
    """T / dt over 100,000 (a tiny tick, or a long own delay): reads T back must still find their samples."""
    tick = 1e-5
    buf = DelayBuffer(initial_pose=INITIAL, horizon=1.2, tick=tick)
    n = 130_000
    for k in range(n):
        buf.insert(k * tick, sample(k * tick))
    newest = (n - 1) * tick
    assert buf.times[0] <= newest - 1.2 and len(buf) <= 1.2 / tick + 20
    t_q = newest - 1.19999
    s, kind = buf.read(t_q)
    assert kind is ReadKind.INTERPOLATED and buf.gap_at(t_q) == pytest.approx(tick)
    np.testing.assert_allclose(s[:2], sample(t_q)[:2], atol=1e-9)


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


@pytest.mark.parametrize("knows_tick", [False, True])
def test_grid_history_reads_bit_for_bit_like_delay_buffers(knows_tick: bool) -> None:
    """Same samples, same queries: GridHistory.read equals DelayBuffer.read exactly, for every follower (whether
    the buffer knows the tick or not: samples one tick apart are never across a hole)."""
    rng = np.random.default_rng(5)
    f, dt, ticks = 4, 0.01, 400
    times = np.arange(ticks + 1) * dt
    initial = rng.normal(size=(f, 3))
    grid = GridHistory(initial, capacity=ticks + 1, times=times)
    bufs = [DelayBuffer(initial_pose=initial[i], horizon=1e9, tick=dt if knows_tick else np.inf) for i in range(f)]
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


def circle(t: float, radius: float = 1.0, rate: float = 0.5) -> np.ndarray:
    """A parent on a circle at constant speed, with its exact velocity; the heading wraps at +-pi."""
    th = rate * t + np.pi / 2.0
    return np.array([radius * np.cos(rate * t), radius * np.sin(rate * t), np.angle(np.exp(1j * th)),
                     -radius * rate * np.sin(rate * t), radius * rate * np.cos(rate * t), rate])


def _hole_errors(with_neighbours: bool) -> tuple[float, float]:
    """Worst position and heading error of reads across a 1 s hole of a circle sampled every 0.02 s, the hole
    placed where the heading wraps from +pi to -pi.  ``with_neighbours``: the ticks around the hole are there
    (the slopes come from them), else only the two samples bracketing it (their exact velocities are the slopes)."""
    dt, t_a, t_b = 0.02, np.pi - 0.5, np.pi + 0.5  # the heading passes pi at t = pi
    ticks = [t_a - k * dt for k in range(3, -1, -1)] + [t_b + k * dt for k in range(4)]
    buf = DelayBuffer(initial_pose=INITIAL, horizon=1e9, tick=dt)
    for t in ticks if with_neighbours else (t_a, t_b):
        buf.insert(t, circle(t))
    pos = head = 0.0
    for tq in np.linspace(t_a, t_b, 100, endpoint=False):
        s, kind = buf.read(float(tq))
        assert kind is ReadKind.INTERPOLATED
        want = circle(float(tq))
        pos = max(pos, float(np.hypot(*(s[:2] - want[:2]))))
        head = max(head, abs(float(np.angle(np.exp(1j * (s[2] - want[2]))))))
    return pos, head


@pytest.mark.parametrize("with_neighbours", [True, False])
def test_a_hole_is_bridged_by_a_hermite_cubic_far_closer_to_the_curve_than_the_chord(with_neighbours: bool) -> None:
    pos, head = _hole_errors(with_neighbours)
    # The chord of 0.5 rad of a unit circle lies up to 1 - cos(0.25) = 3.1 cm inside it.
    chord = DelayBuffer(initial_pose=INITIAL, horizon=1e9)  # no tick: linear, as before
    t_a, t_b = np.pi - 0.5, np.pi + 0.5
    chord.insert(t_a, circle(t_a))
    chord.insert(t_b, circle(t_b))
    chord_err = max(float(np.hypot(*(chord.read(float(tq))[0][:2] - circle(float(tq))[:2])))
                    for tq in np.linspace(t_a, t_b, 100, endpoint=False))
    assert chord_err == pytest.approx(1.0 - np.cos(0.25), rel=1e-3)
    assert pos < 1e-3 and pos < chord_err / 50.0, (pos, chord_err)
    assert head < 1e-3  # unwrapped across +-pi, not turned the long way round


def test_a_hermite_read_moves_with_the_derivative_of_its_cubic() -> None:
    """The velocity of a read across a hole is the cubic's slope: the circle's speed and turn rate."""
    dt = 0.02
    buf = DelayBuffer(initial_pose=INITIAL, horizon=1e9, tick=dt)
    for t in (1.0, 2.0):
        buf.insert(t, circle(t))
    s, _ = buf.read(1.5)
    np.testing.assert_allclose(s[3:], circle(1.5)[3:], atol=2e-3)


def test_the_slope_after_a_hole_is_the_parents_own_tick_not_the_stored_estimate() -> None:
    """The sample after a hole carries the observer's first step across it (a wrong estimate); the slope there is
    what the parent's body did over the next tick."""
    dt = 0.02
    buf = DelayBuffer(initial_pose=INITIAL, horizon=1e9, tick=dt)
    wrong = circle(2.0)
    wrong[3:] = (0.3, -0.4, 1.2)
    for t, s in ((1.0 - dt, circle(1.0 - dt)), (1.0, circle(1.0)), (2.0, wrong), (2.0 + dt, circle(2.0 + dt))):
        buf.insert(t, s)
    s_a, s_b = buf.hole_slopes(1)
    np.testing.assert_array_equal(s_b[:3], wrong[:3])
    np.testing.assert_allclose(s_b[3:], circle(2.0)[3:], atol=1e-9)
    np.testing.assert_allclose(s_a[3:], circle(1.0)[3:], atol=1e-9)


def test_reads_between_samples_one_tick_apart_stay_linear_to_the_bit() -> None:
    dt = 0.02
    ticked = DelayBuffer(initial_pose=INITIAL, horizon=1e9, tick=dt)
    plain = DelayBuffer(initial_pose=INITIAL, horizon=1e9)
    for k in range(200):
        t = float(k * dt)  # the swarm's tick times, as tick_time computes them
        ticked.insert(t, sample(t))
        plain.insert(t, sample(t))
    for tq in np.linspace(-0.1, 4.1, 977):
        a, b = ticked.read(float(tq)), plain.read(float(tq))
        assert a[1] is b[1] and np.array_equal(a[0], b[0]), tq
    i = 57
    np.testing.assert_array_equal(
        ticked.read(i * dt + 0.007)[0],
        interpolate_samples(np.float64(i * dt + 0.007), np.float64(i * dt), sample(i * dt),
                            np.float64((i + 1) * dt), sample((i + 1) * dt)),
    )


def test_samples_are_kept_as_python_floats_and_read_sample_is_read_to_the_bit() -> None:
    buf = DelayBuffer(initial_pose=INITIAL, horizon=100.0, tick=0.1)
    buf.insert(0.1, sample(0.1))  # an array
    buf.insert(0.2, tuple(sample(0.2).tolist()))  # six floats: kept as given
    buf.insert(0.3, (1, 2, 3, 4, 5, 6))  # ints
    buf.insert(0.6, sample(0.6))  # 3 ticks after the one before: a hole, read by a Hermite cubic
    for s in buf.samples:
        assert type(s) is tuple and len(s) == SAMPLE_WIDTH and all(type(x) is float for x in s)
    assert buf.samples[2] == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    kinds = set()
    for t_q in (-1.0, 0.05, 0.1, 0.15, 0.25, 0.45, 0.6, 0.9):
        s, how = buf.read_sample(t_q)
        a, how_a = buf.read(t_q)
        kinds.add(how)
        assert how is how_a and type(s) is tuple and all(type(x) is float for x in s)
        np.testing.assert_array_equal(np.array(s), a)
    assert kinds == {ReadKind.BEFORE, ReadKind.INTERPOLATED, ReadKind.PREDICTED}
    with pytest.raises(ValueError):
        buf.insert(0.5, [0.0] * 7)  # not six numbers
