"""The collision condition of Fig. 2 and the closest approach (swarm/collision.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.collision import (
    closest_pair_on_path,
    closest_pair_warning,
    collision_margin,
    min_path_separation,
    nearest_distances,
    path_separation,
    smallest_safe_delay,
)
from swarm.reference import Circle, Lissajous

PAPER = Lissajous(amplitude=(1.0, 1.0), frequency=(0.2, 0.1))


def test_path_separation_is_the_chord_of_fig_2() -> None:
    t = np.linspace(0, 50, 501)
    a = path_separation(PAPER, 3.0, t)
    want = np.hypot(np.sin(t / 5) - np.sin((t - 3) / 5), np.sin(t / 10) - np.sin((t - 3) / 10))
    np.testing.assert_allclose(a, want, atol=1e-15)
    # On a circle the chord is constant: 2 r sin(omega T / 2).
    c = Circle(radius=2.0, omega=0.5)
    np.testing.assert_allclose(path_separation(c, 1.0, t), 4.0 * math.sin(0.25), rtol=1e-12)
    assert np.all(path_separation(PAPER, 0.0, t) == 0.0)


def test_min_path_separation_on_the_paper_path() -> None:
    """T = 3 s on x = sin(t/5), y = sin(t/10): the robots come within about 0.208 m of each other's place."""
    d = min_path_separation(PAPER, 3.0, horizon=100.0)
    assert d == pytest.approx(0.208, abs=5e-4)
    # A finer grid agrees: the 0.01 s sampling does not miss the minimum.
    assert min_path_separation(PAPER, 3.0, horizon=100.0, step=0.001) == pytest.approx(d, abs=1e-5)
    assert collision_margin(PAPER, 3.0, 0.1, 100.0) == pytest.approx(d - 0.2)
    # A closed path is searched over one period; an open one over the horizon.
    assert min_path_separation(Circle(omega=0.0), 1.0, horizon=10.0) == 0.0


@pytest.mark.parametrize("delta", [0.05, 0.1, 0.2])
def test_smallest_safe_delay_is_the_first_that_works(delta: float) -> None:
    step = 0.01
    T = smallest_safe_delay(PAPER, delta, horizon=100.0, step=step)
    assert T is not None
    assert min_path_separation(PAPER, T, horizon=100.0, step=step) > 2 * delta
    assert min_path_separation(PAPER, T - step, horizon=100.0, step=step) <= 2 * delta


def test_smallest_safe_delay_grows_with_the_robot_size() -> None:
    Ts = [smallest_safe_delay(PAPER, d, horizon=100.0, step=0.02) for d in (0.02, 0.06, 0.1, 0.15)]
    assert all(T is not None for T in Ts)
    assert Ts == sorted(Ts)  # type: ignore[type-var]
    # The paper's T = 3 s is safe for delta = 0.1 m (0.208 > 0.2), and not much more than needed.
    assert Ts[2] is not None and 2.5 < Ts[2] <= 3.0
    # The README's figure: 2.89 s on a 10 ms grid of delays (2.885 s on a 1 ms one).
    assert smallest_safe_delay(PAPER, 0.1, horizon=100.0, step=0.01) == pytest.approx(2.89, abs=1e-9)
    assert smallest_safe_delay(PAPER, 0.1, horizon=100.0, t_max=1.0) is None


def test_nearest_distances_small() -> None:
    xy = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0], [10.0, 10.0]])
    np.testing.assert_allclose(nearest_distances(xy), [1.0, np.hypot(3.0, 3.0), 1.0, np.hypot(7.0, 6.0)])
    assert nearest_distances(np.zeros((1, 2)))[0] == np.inf
    assert nearest_distances(np.zeros((0, 2))).shape == (0,)
    np.testing.assert_array_equal(nearest_distances(np.zeros((2, 2))), [0.0, 0.0])


@pytest.mark.parametrize("n", [64, 65, 300, 1500])
def test_nearest_distances_large_matches_brute_force(n: int) -> None:
    rng = np.random.default_rng(n)
    xy = rng.uniform(-20, 20, size=(n, 2))
    xy[5] = xy[6]  # a coincident pair
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    np.fill_diagonal(d, np.inf)
    np.testing.assert_allclose(nearest_distances(xy), d.min(axis=1), rtol=1e-12, atol=0)


def brute_force_closest(ref: Lissajous, delays: list[float], horizon: float) -> tuple[int, int, float]:
    """Every pair's |p(t) - p(t - D)| over the path, D their total delays' difference (t >= D off a closed path)."""
    best = (0, 0, math.inf)
    for i in range(len(delays)):
        for j in range(i + 1, len(delays)):
            d = abs(delays[i] - delays[j])
            if ref.period is not None:
                sep = min_path_separation(ref, d, horizon, step=0.01)
            else:
                t = np.arange(d, horizon, 0.01)
                sep = float(path_separation(ref, d, t).min())
            if sep < best[2]:
                best = (i, j, sep)
    return best


@pytest.mark.parametrize(
    "ref",
    [PAPER, Lissajous(amplitude=(1.0, 1.0), frequency=(0.2, 0.1 * math.sqrt(2.0)))],  # closed, and not
)
def test_the_closest_pair_on_the_path_is_that_of_every_pair(ref: Lissajous) -> None:
    """A chain of 25 robots 3 s apart on the paper's path (period 62.83 s): m and s21, 63 s apart, nearly meet."""
    delays = [3.0 * i for i in range(25)]
    ids = ["m", *(f"s{i}" for i in range(1, 25))]
    pair = closest_pair_on_path(ref, ids, np.array(delays), horizon=100.0)
    assert pair is not None
    i, j, sep = brute_force_closest(ref, delays, 100.0)
    assert {pair[0], pair[1]} == {ids[i], ids[j]}
    assert pair[2] == pytest.approx(sep, abs=2e-3)  # delays on the path's grid: within a step's travel
    if ref.period is not None:
        assert {pair[0], pair[1]} == {"m", "s21"} and pair[2] < 0.02


def test_robots_at_the_same_total_delay_meet() -> None:
    pair = closest_pair_on_path(PAPER, ["a", "b", "c"], np.array([0.0, 5.0, 5.0]), horizon=80.0)
    assert pair == ("b", "c", 0.0)
    assert closest_pair_on_path(PAPER, ["a"], np.array([0.0]), horizon=80.0) is None


def test_the_closest_pair_is_warned_about_only_within_two_delta() -> None:
    ids, delays = ["m", "s1", "s2"], np.array([0.0, 3.0, 6.0])
    assert closest_pair_warning(PAPER, ids, delays, delta=0.1, horizon=80.0) is None  # the paper's: 0.208 m
    text = closest_pair_warning(PAPER, ids, delays, delta=0.11, horizon=80.0)
    assert text == ("robots m and s1 come within 0.208 m of each other on the path (2 delta = 0.22 m): their total "
                    "delays behind the root differ by 3 s (the path's period is 62.83 s)")


def test_robots_behind_the_horizon_of_an_open_path_make_no_pair() -> None:
    """On a path that never closes, robots 6 and 9 s behind the root never reach it in a 5 s run: they are no
    pair at 0 m (they were once put at the horizon's end together)."""
    aperiodic = Lissajous(amplitude=(1.0, 1.0), frequency=(0.2, 0.1414213562))
    assert aperiodic.period is None
    delays = np.array([0.0, 3.0, 6.0, 9.0])
    pair = closest_pair_on_path(aperiodic, ["m", "s1", "s2", "s3"], delays, horizon=5.0)
    assert pair is not None and pair[:2] == ("m", "s1") and pair[2] > 0.1
    assert closest_pair_on_path(aperiodic, ["m", "s1", "s2"], np.array([0.0, 6.0, 9.0]), horizon=5.0) is None


def test_robots_behind_the_horizon_of_a_closed_path_make_no_pair() -> None:
    """m and s21 of a 25-robot chain, 63 s apart, nearly meet on the paper's path (period 62.83 s), but not in a
    60 s run, which s21 (and every robot 60 s or more behind the root) spends away from the path."""
    delays = np.array([3.0 * i for i in range(25)])
    ids = ["m", *(f"s{i}" for i in range(1, 25))]
    whole = closest_pair_on_path(PAPER, ids, delays, horizon=100.0)
    assert whole is not None and whole[:2] == ("m", "s21")
    short = closest_pair_on_path(PAPER, ids, delays, horizon=60.0)
    assert short is not None and short[:2] != ("m", "s21") and "s20" not in short[:2] and short[2] > whole[2]
    assert short == closest_pair_on_path(PAPER, ids[:20], delays[:20], horizon=60.0)
