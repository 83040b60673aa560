"""The tracking law (11)-(12)/(22)-(23), its errors (8)-(9), (21) and its Lyapunov function (14)-(15)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.control import (
    LawGains,
    body_frame_error,
    error_rate,
    lyapunov,
    lyapunov_rate,
    phi,
    saturate,
    sinc,
    tracking_error,
    tracking_input,
)
from swarm.reference import Lissajous, reference_state
from swarm.unicycle import unicycle_step


def gains(k1: float, k2: float, k3: float, kappa: float, alpha: float) -> LawGains:
    return LawGains(k=np.array([[k1, k2, k3]]), kappa=np.array([kappa]), alpha=np.array([alpha]))


def grad_v(xi: np.ndarray, g: LawGains) -> np.ndarray:
    """Gradient of V (14), written out by hand: (k2 kappa xi_p / sqrt(1 + kappa^2 |xi_p|^2), xi3)."""
    s = np.sqrt(1.0 + g.kappa**2 * (xi[..., 0] ** 2 + xi[..., 1] ** 2))
    c = g.k[..., 1] * g.kappa / s
    return np.stack((c * xi[..., 0], c * xi[..., 1], xi[..., 2]), axis=-1)


# --- phi (6)-(7) and sinc -------------------------------------------------------------------------------


@given(v=st.floats(-1e3, 1e3), alpha=st.floats(0.01, 1.0))
def test_phi_properties(v: float, alpha: float) -> None:
    p = float(phi(np.array([v]), alpha)[0])
    assert np.sign(p) == np.sign(v)  # (7): v phi(v) > 0 for v != 0 (a sign test: the product may underflow)
    assert p == pytest.approx(np.sign(v) * abs(v) ** alpha, rel=1e-12)
    assert float(phi(np.array([-v]), alpha)[0]) == -p  # odd


def test_phi_alpha_one_is_identity_and_continuous_at_zero() -> None:
    v = np.linspace(-3, 3, 61)
    np.testing.assert_array_equal(phi(v, 1.0), v)
    tiny = np.array([-1e-12, 0.0, 1e-12])
    assert np.abs(phi(tiny, 0.5)).max() <= 1e-6
    # Per-robot alpha broadcasts.
    np.testing.assert_allclose(phi(np.array([4.0, 4.0]), np.array([0.5, 1.0])), [2.0, 4.0])


def test_sinc() -> None:
    assert float(sinc(np.array(0.0))) == 1.0
    x = np.array([1e-8, 0.3, -2.0, np.pi])
    np.testing.assert_allclose(sinc(x), np.sin(x) / x, rtol=1e-12, atol=1e-16)
    assert np.all(np.isfinite(sinc(np.array([0.0, -0.0]))))


# --- errors (8), (9), (21) ------------------------------------------------------------------------------


def test_tracking_error_wraps_the_heading() -> None:
    q = np.array([[1.0, 2.0, 0.3]])
    for turns in (-3, -1, 1, 2):
        e = tracking_error(q + np.array([0.0, 0.0, 2 * np.pi * turns]), q)
        np.testing.assert_allclose(e, 0.0, atol=1e-12)
    e = tracking_error(np.array([[0.0, 0.0, 3.0]]), np.array([[1.0, -1.0, -3.0]]))
    np.testing.assert_allclose(e, [[-1.0, 1.0, 6.0 - 2 * np.pi]], atol=1e-15)
    assert -np.pi < e[0, 2] <= np.pi
    # pi stays pi (the interval is (-pi, pi]).
    assert tracking_error(np.array([np.pi]) * [0, 0, 1], np.zeros(3))[2] == pytest.approx(np.pi)
    assert tracking_error(np.array([0.0, 0.0, -np.pi]), np.zeros(3))[2] == pytest.approx(np.pi)


def test_body_frame_error_is_a_rotation() -> None:
    rng = np.random.default_rng(3)
    th = rng.uniform(-10, 10, 200)
    e = rng.normal(size=(200, 3))
    xi = body_frame_error(th, e)
    np.testing.assert_allclose(np.linalg.norm(xi[:, :2], axis=1), np.linalg.norm(e[:, :2], axis=1), rtol=1e-13)
    np.testing.assert_array_equal(xi[:, 2], e[:, 2])
    # The matrix R(theta) of (9): orthogonal with determinant +1, and R(theta)^T undoes it.
    for t in th[:5]:
        R = np.column_stack([body_frame_error(np.array(t), col) for col in np.eye(3)])
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R, [[np.cos(t), np.sin(t), 0], [-np.sin(t), np.cos(t), 0], [0, 0, 1]], atol=1e-15)
    # Ahead of a robot facing +y is +xi1.
    np.testing.assert_allclose(body_frame_error(np.array(np.pi / 2), np.array([0.0, 1.0, 0.0])), [1, 0, 0], atol=1e-15)


# --- the law and V ---------------------------------------------------------------------------------------


def test_law_is_eq_11_12_with_errata() -> None:
    g = gains(1.7, 1.7, 1.2, 10.0, 0.8)
    xi = np.array([[0.3, -0.4, 0.5]])
    nu_r, om_r = np.array([0.2]), np.array([0.1])
    u = tracking_input(xi, nu_r, om_r, g)
    s = np.sqrt(1 + 100 * 0.25)
    nu = 1.7 * 0.3**0.8 + 0.2 * np.cos(0.5)
    om = 10 * 1.7 * np.sin(0.5) / 0.5 * -0.4 * 0.2 / s + 1.2 * 0.5**0.8 + 0.1
    np.testing.assert_allclose(u, [[nu, om]], rtol=1e-14)
    # At xi = 0 the law is the feed-forward alone (no division by xi3 or by |xi_p|).
    u0 = tracking_input(np.zeros((1, 3)), nu_r, om_r, g)
    np.testing.assert_array_equal(u0, [[0.2, 0.1]])
    assert tracking_input(xi, nu_r, om_r, g).shape == (1, 2)


def test_lyapunov_is_eq_14() -> None:
    g = gains(1.0, 2.0, 3.0, 4.0, 0.5)
    xi = np.array([[0.3, -0.4, 0.5]])
    assert float(lyapunov(xi, g)[0]) == pytest.approx(2.0 / 4.0 * (np.sqrt(1 + 16 * 0.25) - 1) + 0.125)
    assert float(lyapunov(np.zeros((1, 3)), g)[0]) == 0.0
    # The hand-written gradient used below is the gradient of lyapunov().
    h = 1e-6
    num = [(lyapunov(xi + h * ei, g) - lyapunov(xi - h * ei, g))[0] / (2 * h) for ei in np.eye(3)]
    np.testing.assert_allclose(num, grad_v(xi, g)[0], rtol=1e-8)


finite = {"allow_nan": False, "allow_infinity": False}


@settings(max_examples=400, deadline=None)
@given(
    x1=st.floats(-10, 10, **finite),
    x2=st.floats(-10, 10, **finite),
    x3=st.floats(-np.pi, np.pi, **finite),
    k1=st.floats(0.01, 10),
    k2=st.floats(0.01, 10),
    k3=st.floats(0.01, 10),
    kappa=st.floats(0.01, 20),
    alpha=st.floats(0.01, 1.0),
    nu_r=st.floats(-3, 5),
    om_r=st.floats(-5, 5),
)
def test_v_dot_along_the_closed_loop_is_nonpositive(
    x1: float,
    x2: float,
    x3: float,
    k1: float,
    k2: float,
    k3: float,
    kappa: float,
    alpha: float,
    nu_r: float,
    om_r: float,
) -> None:
    """dV/dt = grad V . (10) with the law plugged in is <= 0 and equals the closed form (15)."""
    g = gains(k1, k2, k3, kappa, alpha)
    xi = np.array([[x1, x2, x3]])
    nr, orr = np.array([nu_r]), np.array([om_r])
    u = tracking_input(xi, nr, orr, g)
    xi_dot = error_rate(xi, u, nr, orr)
    gv = grad_v(xi, g)
    v_dot = float(np.sum(gv * xi_dot))
    # Rounding: the cross terms kappa k2 xi2 nu_r sin(xi3) / s cancel exactly only in exact arithmetic.
    scale = float(np.sum(np.abs(gv) * (np.abs(xi_dot) + np.abs(u).sum() * (1 + np.abs(xi).sum()) + abs(nu_r))))
    tol = 1e-12 * (1.0 + scale)
    assert v_dot <= tol
    closed = float(lyapunov_rate(xi, g)[0])
    assert closed <= 0.0
    assert v_dot == pytest.approx(closed, abs=tol)


def test_lyapunov_rate_is_zero_only_at_xi1_xi3_zero() -> None:
    g = gains(1.0, 1.0, 1.0, 1.0, 0.7)
    assert float(lyapunov_rate(np.array([[0.0, 5.0, 0.0]]), g)[0]) == 0.0
    assert float(lyapunov_rate(np.array([[0.1, 5.0, 0.0]]), g)[0]) < 0.0
    assert float(lyapunov_rate(np.array([[0.0, 5.0, -0.1]]), g)[0]) < 0.0


def test_v_does_not_grow_along_a_fine_step_run() -> None:
    """Unicycles (1) stepped at 1e-4 s under the law against the paper's moving reference: V (14) never rises."""
    rng = np.random.default_rng(7)
    m = 24
    g = LawGains(
        k=rng.uniform(0.3, 3.0, (m, 3)),
        kappa=rng.uniform(0.3, 12.0, m),
        alpha=np.concatenate((np.ones(m // 2), rng.uniform(0.4, 0.99, m - m // 2))),
    )
    ref = Lissajous(amplitude=(1.0, 1.0), frequency=(0.2, 0.1))
    dt, n = 1e-4, 20_000
    r = reference_state(ref, np.arange(n) * dt)
    q = r.q[0] + np.column_stack((rng.uniform(-1.5, 1.5, m), rng.uniform(-1.5, 1.5, m), rng.uniform(-3.0, 3.0, m)))
    v = np.empty((n, m))
    for k in range(n):
        xi = body_frame_error(q[:, 2], tracking_error(r.q[k], q))
        v[k] = lyapunov(xi, g)
        q = unicycle_step(q, tracking_input(xi, r.nu[k], r.omega[k], g), dt)
    rise = v - np.minimum.accumulate(v, axis=0)
    assert rise.max() <= 1e-9
    assert np.all(v[-1] < v[0])  # and it does decrease


def test_saturate() -> None:
    u = np.array([[2.0, -3.0], [-0.5, 0.2], [5.0, 5.0]])
    out = saturate(u, np.array([1.0, 1.0, np.inf]), np.array([1.0, 0.1, np.inf]))
    np.testing.assert_array_equal(out, [[1.0, -1.0], [-0.5, 0.1], [5.0, 5.0]])


def test_error_rate_is_eq_10() -> None:
    xi = np.array([0.3, -0.2, 0.4])
    u = np.array([0.5, 0.7])
    out = error_rate(xi, u, np.array(0.9), np.array(-0.1))
    expect = [0.9 * np.cos(0.4) + -0.2 * 0.7 - 0.5, 0.9 * np.sin(0.4) - 0.3 * 0.7, -0.1 - 0.7]
    np.testing.assert_allclose(out, expect, rtol=1e-15)


@pytest.mark.parametrize("a", [np.nextafter(np.pi, 4.0), np.pi, -np.pi, np.nextafter(-np.pi, -4.0), 3 * np.pi,
                               -3 * np.pi, 1e-300, -1e-300, 0.0])
def test_wrap_stays_within_minus_pi_exclusive_to_pi(a: float) -> None:
    """(-pi, pi], also where the remainder of a tiny negative number rounds up to 2 pi; interpreted and compiled."""
    from swarm.angles import wrap, wrap_angle

    w = wrap(float(a))
    assert -np.pi < w <= np.pi, w
    assert wrap_angle(np.array([a]))[0] == w
    assert abs(np.cos(w) - np.cos(a)) < 1e-12 and abs(np.sin(w) - np.sin(a)) < 1e-12  # the same angle
