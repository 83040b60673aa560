"""The unicycle model (1) integrated exactly over one tick (swarm/unicycle.py)."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.unicycle import unicycle_displacement, unicycle_step, unicycle_velocity


def euler(q: np.ndarray, u: np.ndarray, dt: float, n: int) -> np.ndarray:
    """(1) integrated by n explicit Euler steps under the constant input u (vectorised over rows)."""
    h = dt / n
    for _ in range(n):
        q = q + h * unicycle_velocity(q, u)
    return q


def test_velocity_is_eq_1() -> None:
    q = np.array([1.0, -2.0, 0.7])
    u = np.array([0.5, -0.3])
    np.testing.assert_allclose(unicycle_velocity(q, u), [0.5 * np.cos(0.7), 0.5 * np.sin(0.7), -0.3], rtol=0, atol=0)


def test_exact_arc_matches_fine_euler() -> None:
    rng = np.random.default_rng(0)
    m = 40
    q = np.column_stack((rng.uniform(-5, 5, m), rng.uniform(-5, 5, m), rng.uniform(-4, 4, m)))
    u = np.column_stack((rng.uniform(-2, 2, m), rng.uniform(-3, 3, m)))
    u[:4, 1] = 0.0  # straight lines too
    dt = 0.7
    fine = euler(q, u, dt, 20_000)
    exact = unicycle_step(q, u, dt)
    # Euler's global error is O(h): |nu| |omega| dt^2 / (2 n) at most ~ 1e-4 here.
    np.testing.assert_allclose(exact, fine, rtol=0, atol=2e-4)
    # Halving the Euler step halves the gap (first order): the arc is the limit, not an approximation.
    finer = euler(q, u, dt, 40_000)
    gap_coarse = np.abs(fine - exact).max()
    gap_fine = np.abs(finer - exact).max()
    assert gap_fine < 0.6 * gap_coarse


def test_exact_arc_is_a_flow() -> None:
    """Two half ticks equal one tick (a constant input's flow composes), to rounding."""
    rng = np.random.default_rng(1)
    q = np.column_stack((rng.uniform(-5, 5, 50), rng.uniform(-5, 5, 50), rng.uniform(-4, 4, 50)))
    u = np.column_stack((rng.uniform(-2, 2, 50), rng.uniform(-3, 3, 50)))
    once = unicycle_step(q, u, 0.4)
    twice = unicycle_step(unicycle_step(q, u, 0.2), u, 0.2)
    np.testing.assert_allclose(once, twice, rtol=0, atol=1e-12)


def test_full_circle_returns_home() -> None:
    q = np.array([0.3, -0.2, 1.1])
    u = np.array([0.8, 2 * np.pi / 5.0])
    end = unicycle_step(q, u, 5.0)
    np.testing.assert_allclose(end[:2], q[:2], atol=1e-12)
    assert end[2] == pytest.approx(q[2] + 2 * np.pi)


@pytest.mark.parametrize("theta", [0.0, 0.9, -2.5, np.pi])
def test_omega_to_zero_is_continuous(theta: float) -> None:
    q = np.array([1.0, 2.0, theta])
    v, dt = 1.3, 0.5
    straight = q + np.array([v * dt * np.cos(theta), v * dt * np.sin(theta), 0.0])
    at_zero = unicycle_step(q, np.array([v, 0.0]), dt)
    near_zero = unicycle_step(q, np.array([v, 1e-9]), dt)
    np.testing.assert_allclose(at_zero, straight, rtol=0, atol=1e-15)
    np.testing.assert_allclose(near_zero, at_zero, rtol=0, atol=1e-9)
    # The lateral drift of a 1e-9 rad/s turn is v dt^2 omega / 2, not lost to cancellation.
    lateral = -np.sin(theta) * (near_zero[0] - at_zero[0]) + np.cos(theta) * (near_zero[1] - at_zero[1])
    assert lateral == pytest.approx(v * dt * dt * 1e-9 / 2, rel=1e-6)


def test_continuous_across_the_taylor_switch() -> None:
    """|omega dt| just below and just above the switch to the Taylor expansion give the same arc."""
    q = np.array([0.0, 0.0, 0.4])
    v, dt = 2.0, 0.1
    ws = np.array([0.999999e-5, 1.000001e-5, 1e-4, 1e-3])  # omega dt around 1e-6 and above
    d = unicycle_displacement(np.tile(q, (4, 1)), np.column_stack((np.full(4, v), ws)), dt)
    exact_chord = 2 * v * np.sin(ws * dt / 2) / ws
    np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), exact_chord, rtol=1e-14)
    # The two inputs differ by 2e-11 rad/s: the arcs differ by no more than that.
    np.testing.assert_allclose(d[0], d[1], rtol=0, atol=1e-11)


def test_negative_and_zero_speed() -> None:
    q = np.array([0.0, 0.0, 0.0])
    back = unicycle_step(q, np.array([-1.0, 0.0]), 1.0)
    np.testing.assert_allclose(back, [-1.0, 0.0, 0.0], atol=1e-15)
    spin = unicycle_step(q, np.array([0.0, 2.0]), 1.0)
    np.testing.assert_allclose(spin, [0.0, 0.0, 2.0], atol=1e-15)


def test_vectorised_shapes() -> None:
    rng = np.random.default_rng(2)
    q = rng.normal(size=(4, 5, 3))
    u = rng.normal(size=(4, 5, 2))
    u[0, 0, 1] = 0.0
    dt = rng.uniform(0.01, 1.0, size=(4, 5))
    assert unicycle_velocity(q, u).shape == (4, 5, 3)
    assert unicycle_displacement(q, u, 0.1).shape == (4, 5, 3)
    out = unicycle_step(q, u, dt)
    assert out.shape == (4, 5, 3)
    assert out.dtype == np.float64
    for i in range(4):
        for j in range(5):
            np.testing.assert_array_equal(out[i, j], unicycle_step(q[i, j], u[i, j], dt[i, j]))
    # One pose, one input, a scalar step.
    assert unicycle_step(q[0, 0], u[0, 0], 0.1).shape == (3,)
