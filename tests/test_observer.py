"""The velocity observers of a parent: (16)-(17) ``paper`` and the input-free ``position`` (swarm/observer.py)."""

from __future__ import annotations

import numpy as np

from swarm.observer import (
    DEFAULT_GAINS,
    OBSERVER_KINDS,
    PAPER,
    POSITION,
    ObserverBank,
    OneObserver,
    observation_error,
    observe,
    observe_one,
    paper_observer_rate,
)
from swarm.reference import Lissajous, reference_state
from swarm.unicycle import unicycle_step, unicycle_velocity

DT = 0.01
PAPER_PATH = Lissajous(amplitude=(1.0, 1.0), frequency=(0.2, 0.1))

# Measured by test_position_observer_steady_error_on_the_paper_path (and quoted in the README):
# with DEFAULT_GAINS["position"] = (10, 50) and dt = 0.01 s, after the first 10 s the position observer's
# velocity error on the paper's path is at most 0.0079 m/s in (x', y') and 0.044 rad/s in theta'.
POSITION_XY_BOUND = 0.0085  # m/s
POSITION_THETA_BOUND = 0.05  # rad/s


def bank(kind: str, lam1: float, lam2: float, initial_error: tuple[float, float, float], rows: int = 1) -> ObserverBank:
    return ObserverBank.create(
        kind=np.full(rows, OBSERVER_KINDS[kind], dtype=np.int64),
        lam1=np.full((rows, 3), lam1),
        lam2=np.full((rows, 3), lam2),
        initial_error=np.tile(initial_error, (rows, 1)),
        h_max=np.full(rows, DT),
    )


def parent_run(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A unicycle parent stepped exactly under a time-varying input: times (n,), poses (n, 3), inputs (n, 2)."""
    t = np.arange(n) * DT
    u = np.column_stack((0.3 + 0.1 * np.sin(0.3 * t), 0.4 * np.cos(0.17 * t)))
    q = np.empty((n, 3))
    q[0] = (0.5, -0.2, 3.0)
    for k in range(n - 1):
        q[k + 1] = unicycle_step(q[k], u[k], DT)
    return t, q, u


def test_kinds_and_defaults() -> None:
    assert OBSERVER_KINDS == {"paper": PAPER, "position": POSITION}
    assert DEFAULT_GAINS["paper"] == (2.0, 1.0)  # Table 1, slave 1's observer of the master
    assert set(DEFAULT_GAINS) == set(OBSERVER_KINDS)


def test_observation_error_wraps_heading() -> None:
    e = observation_error(np.array([1.0, 2.0, 3.0 + 2 * np.pi]), np.array([0.5, 2.5, 3.0]))
    np.testing.assert_allclose(e, [0.5, -0.5, 0.0], atol=1e-12)


def test_paper_rate_is_eq_16() -> None:
    q = np.array([0.0, 0.0, 0.5])
    u = np.array([1.0, 0.2])
    qt, sig = np.array([0.1, -0.1, 0.2]), np.array([0.3, 0.0, -0.1])
    out = paper_observer_rate(q, u, qt, sig, np.full(3, 2.0), np.full(3, 1.0))
    np.testing.assert_allclose(out, unicycle_velocity(q, u) - 2 * qt - sig)


def test_paper_observer_converges_on_an_exact_parent() -> None:
    n = 2500  # 25 s
    t, q, u = parent_run(n)
    b = bank("paper", 2.0, 1.0, (0.3, -0.2, 0.4))
    err = np.empty((n, 3))
    vel_err = np.empty((n, 3))
    for k in range(n):
        v = observe(b, np.array([0]), t[k : k + 1], q[k : k + 1], u[k : k + 1])
        err[k] = b.q_tilde[0]
        vel_err[k] = v[0] - unicycle_velocity(q[k], u[k])
    np.testing.assert_allclose(err[0], [0.3, -0.2, 0.4], atol=1e-15)  # the configured initial error
    # The estimation error obeys q~'' + L1 q~' + L2 q~ = 0 (20): poles -1 (double) for L1 = 2, L2 = 1.
    assert np.abs(err[-1]).max() < 1e-8
    assert np.abs(err[t > 20]).max() < 1e-6
    # Its velocity estimate q^' (erratum 6) converges to the parent's true velocity G(q) nu.
    assert np.abs(vel_err[t > 20]).max() < 1e-6
    # Early on it is off, as it should be (the initial error is being corrected).
    assert np.abs(vel_err[1]).max() > 0.1


def test_paper_observer_error_follows_the_linear_error_dynamics() -> None:
    """The discrete error is exactly the explicit-Euler step of (19) with sigma' = q~ (the model term cancels)."""
    n = 200
    t, q, u = parent_run(n)
    lam1, lam2 = 4.0, 2.0
    b = bank("paper", lam1, lam2, (0.2, 0.1, -0.3))
    qt, sig = np.array([0.2, 0.1, -0.3]), np.zeros(3)
    for k in range(n):
        observe(b, np.array([0]), t[k : k + 1], q[k : k + 1], u[k : k + 1])
        np.testing.assert_allclose(b.q_tilde[0], qt, atol=1e-12)
        qt, sig = qt + DT * (-lam1 * qt - lam2 * sig), sig + DT * qt


def test_position_observer_converges_on_a_constant_velocity_parent() -> None:
    n = 1000
    t = np.arange(n) * DT
    q = np.column_stack((0.4 * t, -0.1 * t, 0.05 * t))  # straight line, steady turn rate of the heading state
    u = np.zeros((n, 2))  # the position observer ignores the input
    b = bank("position", *DEFAULT_GAINS["position"], (0.1, -0.1, 0.05))
    for k in range(n):
        v = observe(b, np.array([0]), t[k : k + 1], q[k : k + 1], u[k : k + 1])
    np.testing.assert_allclose(v[0], [0.4, -0.1, 0.05], atol=1e-9)
    np.testing.assert_allclose(b.q_tilde[0], 0.0, atol=1e-10)


def test_position_observer_steady_error_on_the_paper_path() -> None:
    """The parent runs the paper's path exactly; after 10 s the velocity error stays below the documented bound.

    Theory (module docstring): a parent accelerating at a leaves L1 a / L2 per axis; |a| <= 0.0406 m/s^2
    here, so <= 0.0081 m/s with the default gains (10, 50).
    """
    l1, l2 = DEFAULT_GAINS["position"]
    n = 7000  # 70 s: more than one period (20 pi s) after the transient
    t = np.arange(n) * DT
    r = reference_state(PAPER_PATH, t)
    f = PAPER_PATH.flat_outputs(t)
    q = r.q.copy()
    q[:, 2] = np.unwrap(q[:, 2])
    true_v = np.column_stack((f.dx, f.dy, r.omega))
    b = bank("position", l1, l2, (0.2, -0.2, 0.2))
    est, q_tilde = np.empty((n, 3)), np.empty((n, 3))
    for k in range(n):
        est[k] = observe(b, np.array([0]), t[k : k + 1], q[k : k + 1], np.zeros((1, 2)))[0]
        q_tilde[k] = b.q_tilde[0]
    err = est - true_v
    steady = t >= 10.0
    xy = np.hypot(err[steady, 0], err[steady, 1]).max()
    th = np.abs(err[steady, 2]).max()
    a_max = np.hypot(f.ddx, f.ddy).max()
    assert xy <= POSITION_XY_BOUND
    assert xy <= 1.05 * l1 * a_max / l2
    assert th <= POSITION_THETA_BOUND
    # It is an approximation, not exact: the error is of the predicted size, not zero.
    assert xy > 0.5 * l1 * a_max / l2
    assert np.abs(q_tilde[steady, :2]).max() < 1e-3


def test_skipped_samples_do_not_blow_up() -> None:
    """Rows 0-1 (paper, position) lose one, three and fifty samples; rows 2-3 are the same observers unbroken."""
    n = 2500  # the last gap ends at 10.5 s; the paper observer's poles are -1 (double), so 14 s to forget it
    t, q, u = parent_run(n)
    b = ObserverBank.create(
        kind=np.array([PAPER, POSITION, PAPER, POSITION]),
        lam1=np.repeat([[DEFAULT_GAINS["paper"][0]], [DEFAULT_GAINS["position"][0]]] * 2, 3, axis=1),
        lam2=np.repeat([[DEFAULT_GAINS["paper"][1]], [DEFAULT_GAINS["position"][1]]] * 2, 3, axis=1),
        initial_error=np.zeros((4, 3)),
        h_max=np.full(4, DT),
    )
    skipped = {600, 800, 801, 802} | set(range(1000, 1050))
    worst = np.zeros(2)
    for k in range(n):
        rows = np.array([2, 3]) if k in skipped else np.arange(4)
        m = len(rows)
        v = observe(b, rows, np.repeat(t[k], m), np.repeat(q[k : k + 1], m, 0), np.repeat(u[k : k + 1], m, 0))
        assert np.all(np.isfinite(v)) and np.all(np.isfinite(b.q_hat)) and np.all(np.isfinite(b.aux))
        if m == 4 and k > 500:
            worst = np.maximum(worst, np.abs(v[:2] - v[2:]).max(axis=1))
    # Bridged by prediction: the broken estimate stays near the unbroken one (the parent speed is ~0.3 m/s)...
    assert worst[0] < 0.05  # paper: the held input predicts the gap (the parent turns ~0.03 rad/s² here)
    assert worst[1] < 0.1  # position: predicted by the estimated velocity, then corrected
    # ... and forgets the gaps once samples flow again (the error dynamics are stable and linear).
    np.testing.assert_allclose(b.q_tilde[:2], b.q_tilde[2:], atol=1e-6)
    np.testing.assert_allclose(b.aux[:2], b.aux[2:], atol=1e-5)


def test_rows_are_independent() -> None:
    """A bank of observers updates only the rows it is given, each from its own first sample."""
    n = 300
    t, q, u = parent_run(n)
    b = bank("paper", 2.0, 1.0, (0.1, 0.0, 0.0), rows=2)
    b.kind[1] = POSITION
    solo0 = bank("paper", 2.0, 1.0, (0.1, 0.0, 0.0))
    solo1 = bank("paper", 2.0, 1.0, (0.1, 0.0, 0.0))
    solo1.kind[0] = POSITION
    for k in range(n):
        sl = slice(k, k + 1)
        if k >= 100:  # row 1 starts late
            both = observe(b, np.array([0, 1]), np.repeat(t[sl], 2), np.repeat(q[sl], 2, 0), np.repeat(u[sl], 2, 0))
            np.testing.assert_array_equal(both[1], observe(solo1, np.array([0]), t[sl], q[sl], u[sl])[0])
        else:
            both = observe(b, np.array([0]), t[sl], q[sl], u[sl])
            assert np.isnan(b.t_last[1])
        np.testing.assert_array_equal(both[0], observe(solo0, np.array([0]), t[sl], q[sl], u[sl])[0])


def test_observe_one_is_observe_on_a_bank_of_one() -> None:
    """The agent's path (one observer, samples as numbers) gives observe's numbers to the bit, for both kinds,
    through the first sample, regular samples and a skipped stretch."""
    t, q, u = parent_run(400)
    keep = np.r_[0:150, 190:400]  # a hole of 40 samples
    for kind in OBSERVER_KINDS:
        a = bank(kind, 2.0, 1.0, (0.05, -0.03, 0.1))
        b = OneObserver.of(bank(kind, 2.0, 1.0, (0.05, -0.03, 0.1)))
        for i in keep:
            va = observe(a, slice(None), t[i:i + 1], q[i:i + 1], u[i:i + 1])[0]
            vb = observe_one(b, float(t[i]), tuple(q[i].tolist()), tuple(u[i].tolist()))
            assert va.tolist() == list(vb), (kind, i)
            if i in (0, 1, 150, 190, 399):
                assert OneObserver.of(a) == b, (kind, i)  # the whole state
