"""Reference paths given by their flat outputs (x_r(t), y_r(t)) and the map (5) to (theta_r, nu_r, omega_r)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Protocol

import numpy as np

from swarm.types import Array


@dataclass(frozen=True)
class FlatOutputs:
    """x_r, y_r and their first two time derivatives, each of the shape of t."""

    x: Array
    y: Array
    dx: Array
    dy: Array
    ddx: Array
    ddy: Array


@dataclass(frozen=True)
class ReferenceState:
    """The reference pose q_r(t) and input (nu_r, omega_r), computed from the flat outputs by (5)."""

    q: Array  # (..., 3); theta is atan2 of the velocity, wrapped: unwrap a time series with np.unwrap
    nu: Array
    omega: Array


class Reference(Protocol):
    """A planar path parameterised by time whose flat outputs have analytic derivatives."""

    @property
    def period(self) -> float | None:
        """The path's period in seconds, or None if it is not closed."""
        ...

    def flat_outputs(self, t: Array | float) -> FlatOutputs: ...


def reference_state(ref: Reference, t: Array | float) -> ReferenceState:
    """theta_r, nu_r, omega_r from the flat outputs, eq. (5) with errata 1.

    theta_r = atan2(y_r', x_r'), nu_r = sqrt(x_r'^2 + y_r'^2),
    omega_r = (x_r' y_r'' - y_r' x_r'') / (x_r'^2 + y_r'^2).
    """
    f = ref.flat_outputs(t)
    speed2 = f.dx * f.dx + f.dy * f.dy
    theta = np.arctan2(f.dy, f.dx)
    nu = np.sqrt(speed2)
    # A path that stops has no defined heading rate; 0 is the continuous choice for a resting robot.
    omega = np.divide(f.dx * f.ddy - f.dy * f.ddx, speed2, out=np.zeros_like(speed2), where=speed2 > 1e-18)
    return ReferenceState(q=np.stack((f.x, f.y, theta), axis=-1), nu=nu, omega=omega)


def reference_heading(ref: Reference, t: Array) -> Array:
    """theta_r along a sorted time series, kept continuous (unwrapped) as erratum 1 asks."""
    return np.unwrap(reference_state(ref, t).q[..., 2])


def _common_period(periods: list[float]) -> float | None:
    """Least common multiple of periods that are rational multiples of each other, else None."""
    base = periods[0]
    ratios = [Fraction(p / base).limit_denominator(1000) for p in periods]
    if any(abs(float(r) * base - p) > 1e-9 * p for r, p in zip(ratios, periods, strict=True)):
        return None
    den = math.lcm(*(r.denominator for r in ratios))
    nums = [r.numerator * (den // r.denominator) for r in ratios]
    return base * math.lcm(*nums) / den


@dataclass(frozen=True)
class Lissajous:
    """x = Ax sin(wx t + px) + cx, y = Ay sin(wy t + py) + cy (the paper's path: A = 1, w = (0.2, 0.1))."""

    amplitude: tuple[float, float] = (1.0, 1.0)
    frequency: tuple[float, float] = (0.2, 0.1)
    phase: tuple[float, float] = (0.0, 0.0)
    center: tuple[float, float] = (0.0, 0.0)

    @property
    def period(self) -> float | None:
        moving = [2 * math.pi / w for w, a in zip(self.frequency, self.amplitude, strict=True) if w and a]
        return _common_period(moving) if moving else None

    def flat_outputs(self, t: Array | float) -> FlatOutputs:
        tt = np.asarray(t, dtype=np.float64)
        (ax, ay), (wx, wy) = self.amplitude, self.frequency
        (px, py), (cx, cy) = self.phase, self.center
        sx, cxs = np.sin(wx * tt + px), np.cos(wx * tt + px)
        sy, cys = np.sin(wy * tt + py), np.cos(wy * tt + py)
        return FlatOutputs(
            x=ax * sx + cx,
            y=ay * sy + cy,
            dx=ax * wx * cxs,
            dy=ay * wy * cys,
            ddx=-ax * wx * wx * sx,
            ddy=-ay * wy * wy * sy,
        )


@dataclass(frozen=True)
class Circle:
    """x = cx + r cos(omega t + phase), y = cy + r sin(omega t + phase): counter-clockwise for omega > 0."""

    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 1.0
    omega: float = 0.2
    phase: float = 0.0

    @property
    def period(self) -> float | None:
        return 2 * math.pi / abs(self.omega) if self.omega else None

    def flat_outputs(self, t: Array | float) -> FlatOutputs:
        tt = np.asarray(t, dtype=np.float64)
        a = self.omega * tt + self.phase
        c, s = np.cos(a), np.sin(a)
        r, w = self.radius, self.omega
        return FlatOutputs(
            x=self.center[0] + r * c,
            y=self.center[1] + r * s,
            dx=-r * w * s,
            dy=r * w * c,
            ddx=-r * w * w * c,
            ddy=-r * w * w * s,
        )


def _periodic_spline_slopes(knots: Array, values: Array) -> Array:
    """First derivatives at the knots of the periodic C2 cubic spline through values (one column per axis).

    knots: (n + 1,) with knots[n] = knots[0] + period; values: (n, d).  Solves the cyclic system
    h_{i-1} m_{i-1} + 2 (h_{i-1} + h_i) m_i + h_i m_{i+1} = 3 (h_i d_{i-1} + h_{i-1} d_i).
    """
    n = values.shape[0]
    h = np.diff(knots)
    nxt = np.roll(values, -1, axis=0)
    d = (nxt - values) / h[:, None]  # slope of segment i
    A = np.zeros((n, n))
    rhs = np.zeros_like(values)
    for i in range(n):
        hp, hi = h[i - 1], h[i]
        A[i, (i - 1) % n] += hi
        A[i, i] += 2.0 * (hp + hi)
        A[i, (i + 1) % n] += hp
        rhs[i] = 3.0 * (hi * d[i - 1] + hp * d[i])
    slopes: Array = np.asarray(np.linalg.solve(A, rhs), dtype=np.float64)
    return slopes


@dataclass(frozen=True)
class Waypoints:
    """The smooth (C2, periodic cubic spline) closed path through user waypoints, once per period.

    Knots are spaced by chord length so that the speed along the path stays nearly even.
    """

    points: tuple[tuple[float, float], ...]
    period_s: float = 60.0

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
            raise ValueError("needs at least 3 points [x, y]")
        if self.period_s <= 0:
            raise ValueError("period must be positive")
        chords = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1)
        if chords[-1] < 1e-9:
            raise ValueError("the last point repeats the first: the path is closed already, leave it out")
        if np.any(chords < 1e-9):
            i = int(np.argmax(chords < 1e-9))
            raise ValueError(f"points {i} and {i + 1} coincide")
        knots = np.concatenate(([0.0], np.cumsum(chords))) * (self.period_s / chords.sum())
        object.__setattr__(self, "_pts", pts)
        object.__setattr__(self, "_knots", knots)
        object.__setattr__(self, "_slopes", _periodic_spline_slopes(knots, pts))

    @property
    def period(self) -> float | None:
        return self.period_s

    def segment_reach(self) -> Array:
        """A bound on |x| and |y| over each segment (row i: from points[i] to the next), overshoot included.

        A cubic Hermite segment of time h from p0 to p1 with end velocities m0, m1 stays within
        max(|p0|, |p1|) + 4/27 h (|m0| + |m1|) on each axis: its basis h00 + h01 = 1 with both >= 0, and
        |h10|, |h11| <= 4/27.
        """
        pts: Array = self._pts  # type: ignore[attr-defined]
        knots: Array = self._knots  # type: ignore[attr-defined]
        m: Array = self._slopes  # type: ignore[attr-defined]
        nxt = np.roll(np.arange(len(pts)), -1)
        h = np.diff(knots)[:, None]
        bound: Array = np.maximum(np.abs(pts), np.abs(pts[nxt])) + 4.0 / 27.0 * h * (np.abs(m) + np.abs(m[nxt]))
        return bound

    def flat_outputs(self, t: Array | float) -> FlatOutputs:
        pts: Array = self._pts  # type: ignore[attr-defined]
        knots: Array = self._knots  # type: ignore[attr-defined]
        m: Array = self._slopes  # type: ignore[attr-defined]
        tt = np.mod(np.asarray(t, dtype=np.float64), self.period_s)
        i = np.clip(np.searchsorted(knots, tt, side="right") - 1, 0, len(pts) - 1)
        j = (i + 1) % len(pts)
        h = (knots[i + 1] - knots[i])[..., None]
        s = ((tt - knots[i])[..., None]) / h
        p0, p1, m0, m1 = pts[i], pts[j], m[i] * h, m[j] * h
        # Cubic Hermite basis and its derivatives in s; d/dt = (1/h) d/ds.
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        e00, e10, e01, e11 = 12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2
        pos = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
        vel = (d00 * p0 + d10 * m0 + d01 * p1 + d11 * m1) / h
        acc = (e00 * p0 + e10 * m0 + e01 * p1 + e11 * m1) / (h * h)
        return FlatOutputs(
            x=pos[..., 0], y=pos[..., 1], dx=vel[..., 0], dy=vel[..., 1], ddx=acc[..., 0], ddy=acc[..., 1]
        )
