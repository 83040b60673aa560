"""Flat-output references and the map (5) to (theta_r, nu_r, omega_r) (swarm/reference.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.reference import (
    Circle,
    FlatOutputs,
    Lissajous,
    Reference,
    Waypoints,
    reference_heading,
    reference_state,
)
from swarm.unicycle import unicycle_step

PAPER = Lissajous(amplitude=(1.0, 1.0), frequency=(0.2, 0.1))
CIRCLE = Circle(center=(1.0, -2.0), radius=1.5, omega=0.3, phase=0.4)
CLOCKWISE = Circle(radius=0.8, omega=-0.5)
WAYPOINTS = Waypoints(points=((0.0, 0.0), (2.0, 0.0), (2.5, 1.2), (0.5, 1.5), (-0.5, 0.7)), period_s=40.0)
REFS: dict[str, Reference] = {"lissajous": PAPER, "circle": CIRCLE, "clockwise": CLOCKWISE, "waypoints": WAYPOINTS}


def central(f: object, t: np.ndarray, h: float) -> np.ndarray:
    return (f(t + h) - f(t - h)) / (2 * h)  # type: ignore[operator]


def test_paper_path() -> None:
    t = np.linspace(0, 100, 1001)
    f = PAPER.flat_outputs(t)
    np.testing.assert_allclose(f.x, np.sin(t / 5), atol=1e-15)
    np.testing.assert_allclose(f.y, np.sin(t / 10), atol=1e-15)


@pytest.mark.parametrize("name", list(REFS))
def test_derivatives_match_finite_differences(name: str) -> None:
    ref = REFS[name]
    # Off the waypoints' knots (the third derivative jumps there), a dense sample elsewhere.
    t = np.linspace(0.123, 95.0, 2000)
    h = 1e-5

    def comp(attr: str) -> object:
        return lambda s: getattr(ref.flat_outputs(s), attr)

    f: FlatOutputs = ref.flat_outputs(t)
    for pos, vel in (("x", "dx"), ("y", "dy"), ("dx", "ddx"), ("dy", "ddy")):
        scale = max(1.0, float(np.abs(getattr(f, vel)).max()))
        np.testing.assert_allclose(central(comp(pos), t, h), getattr(f, vel), rtol=0, atol=1e-6 * scale, err_msg=pos)


@pytest.mark.parametrize("name", list(REFS))
def test_state_is_eq_5(name: str) -> None:
    """nu_r = |p'|, omega_r = d/dt theta_r (by finite differences of the continuous heading), theta_r = atan2."""
    ref = REFS[name]
    t = np.linspace(0.05, 90.0, 3000)
    h = 1e-5
    r = reference_state(ref, t)
    f = ref.flat_outputs(t)
    np.testing.assert_allclose(r.q[:, 0], f.x, atol=0)
    np.testing.assert_allclose(r.q[:, 1], f.y, atol=0)
    np.testing.assert_allclose(r.nu, np.hypot(f.dx, f.dy), rtol=1e-14)
    # The heading points along the velocity (eq. (2)-(3), not atan(x'/y') as printed).
    np.testing.assert_allclose(np.cos(r.q[:, 2]) * r.nu, f.dx, atol=1e-12)
    np.testing.assert_allclose(np.sin(r.q[:, 2]) * r.nu, f.dy, atol=1e-12)
    assert np.all(np.abs(r.q[:, 2]) <= np.pi)
    th_plus = reference_state(ref, t + h).q[:, 2]
    th_minus = reference_state(ref, t - h).q[:, 2]
    dth = np.angle(np.exp(1j * (th_plus - th_minus))) / (2 * h)
    np.testing.assert_allclose(r.omega, dth, rtol=0, atol=1e-5)


def test_scalar_time() -> None:
    for ref in REFS.values():
        r = reference_state(ref, 3.0)
        assert r.q.shape == (3,)
        assert np.ndim(r.nu) == 0 and np.ndim(r.omega) == 0
        vec = reference_state(ref, np.array([3.0]))
        np.testing.assert_allclose(r.q, vec.q[0], atol=0)


def test_resting_reference_has_zero_rate() -> None:
    still = Circle(omega=0.0)
    r = reference_state(still, np.linspace(0, 10, 11))
    assert np.all(r.nu == 0.0)
    assert np.all(r.omega == 0.0)
    assert np.all(np.isfinite(r.q))


def test_open_loop_unicycle_reproduces_the_path() -> None:
    """(1) driven open loop by (nu_r, omega_r) from q_r(0) stays on (x_r, y_r) for 60 s, for every path.

    The input of each 1 ms tick is (5) at the tick's midpoint, so the zero-order hold is second order.
    The four paths run as four rows of one vectorised unicycle.
    """
    names = list(REFS)
    dt, n = 1e-3, 60_000
    t_mid = (np.arange(n) + 0.5) * dt
    u = np.stack([np.column_stack((r.nu, r.omega)) for r in (reference_state(REFS[k], t_mid) for k in names)], axis=1)
    q = np.stack([reference_state(REFS[k], 0.0).q for k in names])
    path = np.empty((n + 1, len(names), 3))
    path[0] = q
    for k in range(n):
        q = unicycle_step(q, u[k], dt)
        path[k + 1] = q
    t = np.arange(n + 1) * dt
    for i, name in enumerate(names):
        exact = reference_state(REFS[name], t)
        err = np.hypot(path[:, i, 0] - exact.q[:, 0], path[:, i, 1] - exact.q[:, 1]).max()
        assert err < 1e-6, name
        # The heading integrated from omega_r is the unwrapped theta_r.
        np.testing.assert_allclose(path[:, i, 2], reference_heading(REFS[name], t), rtol=0, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("name", list(REFS))
def test_heading_is_continuous(name: str) -> None:
    ref = REFS[name]
    dt = 0.01
    t = np.arange(0.0, 200.0, dt)
    th = reference_heading(ref, t)
    max_rate = float(np.abs(reference_state(ref, t).omega).max())
    assert np.abs(np.diff(th)).max() <= 1.01 * max_rate * dt + 1e-12
    # Wrapped headings jump by 2 pi on these paths; the unwrapped one does not.
    if name != "lissajous":
        assert np.abs(np.diff(reference_state(ref, t).q[:, 2])).max() > np.pi


def test_clockwise_circle_turns_right() -> None:
    r = reference_state(CLOCKWISE, np.linspace(0, 10, 50))
    np.testing.assert_allclose(r.omega, -0.5, rtol=1e-12)
    np.testing.assert_allclose(r.nu, 0.4, rtol=1e-12)


def test_waypoints_pass_through_their_points() -> None:
    pts = np.array(WAYPOINTS.points)
    knots = WAYPOINTS._knots  # type: ignore[attr-defined]
    f = WAYPOINTS.flat_outputs(knots[:-1])
    np.testing.assert_allclose(np.column_stack((f.x, f.y)), pts, atol=1e-12)
    # The path passes through each point once per period, in order, by chord-length spacing.
    chords = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1)
    np.testing.assert_allclose(np.diff(knots), chords / chords.sum() * 40.0, rtol=1e-12)
    assert knots[0] == 0.0 and knots[-1] == pytest.approx(40.0)


def test_waypoints_are_closed_and_periodic() -> None:
    t = np.linspace(0, 40, 997)
    a, b, c = WAYPOINTS.flat_outputs(t), WAYPOINTS.flat_outputs(t + 40.0), WAYPOINTS.flat_outputs(t - 80.0)
    for attr in ("x", "y", "dx", "dy", "ddx", "ddy"):
        np.testing.assert_allclose(getattr(a, attr), getattr(b, attr), atol=1e-9, err_msg=attr)
        np.testing.assert_allclose(getattr(a, attr), getattr(c, attr), atol=1e-9, err_msg=attr)
    start, end = WAYPOINTS.flat_outputs(0.0), WAYPOINTS.flat_outputs(40.0 - 1e-12)
    assert float(start.x) == pytest.approx(float(end.x), abs=1e-9)
    assert float(start.y) == pytest.approx(float(end.y), abs=1e-9)


def test_waypoints_are_c1_and_c2_at_the_knots() -> None:
    knots = WAYPOINTS._knots  # type: ignore[attr-defined]
    eps = 1e-9
    left, right = WAYPOINTS.flat_outputs(knots - eps), WAYPOINTS.flat_outputs(knots + eps)
    for attr in ("x", "y", "dx", "dy", "ddx", "ddy"):
        np.testing.assert_allclose(getattr(left, attr), getattr(right, attr), atol=1e-6, err_msg=attr)
    # The speed never vanishes, so the heading is defined everywhere.
    t = np.linspace(0, 40, 4001)
    assert reference_state(WAYPOINTS, t).nu.min() > 0.01


def test_waypoints_reject_bad_input() -> None:
    with pytest.raises(ValueError, match="at least 3"):
        Waypoints(points=((0.0, 0.0), (1.0, 0.0)))
    with pytest.raises(ValueError, match="the last point repeats the first"):
        Waypoints(points=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 0.0)))
    with pytest.raises(ValueError, match=r"^points 1 and 2 coincide$"):
        Waypoints(points=((0.0, 0.0), (1.0, 0.0), (1.0, 0.0), (0.0, 1.0)))
    with pytest.raises(ValueError, match="period"):
        Waypoints(points=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)), period_s=0.0)


def test_periods() -> None:
    assert PAPER.period == pytest.approx(20 * math.pi)  # x every 10 pi, y every 20 pi
    assert Lissajous(frequency=(0.2, 0.3)).period == pytest.approx(20 * math.pi)  # lcm(10 pi, 20 pi / 3)
    assert Lissajous(frequency=(1.0, 1.0)).period == pytest.approx(2 * math.pi)
    assert Lissajous(frequency=(1.0, math.sqrt(2))).period is None  # incommensurate: never closes
    assert Lissajous(amplitude=(1.0, 0.0), frequency=(0.5, math.sqrt(2))).period == pytest.approx(4 * math.pi)
    assert Lissajous(frequency=(0.0, 0.0)).period is None
    assert CIRCLE.period == pytest.approx(2 * math.pi / 0.3)
    assert CLOCKWISE.period == pytest.approx(2 * math.pi / 0.5)
    assert Circle(omega=0.0).period is None
    assert WAYPOINTS.period == 40.0
    for name, ref in REFS.items():
        p = ref.period
        assert p is not None
        t = np.linspace(0, 30, 301)
        a, b = ref.flat_outputs(t), ref.flat_outputs(t + p)
        np.testing.assert_allclose(a.x, b.x, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(a.y, b.y, atol=1e-9, err_msg=name)
