"""The tracking law shared by the root (11)-(12) and every follower (22)-(23), and its Lyapunov function."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.angles import wrap_angle
from swarm.types import Array


def phi(v: Array, alpha: Array | float) -> Array:
    """phi(v) = |v|^alpha sign(v), 0 < alpha <= 1, eq. (6)."""
    return np.asarray(np.sign(v) * np.abs(v) ** alpha, dtype=np.float64)


def sinc(x: Array) -> Array:
    """sin(x)/x with its limit 1 at x = 0 (erratum 4: never divide by xi_3)."""
    return np.asarray(np.sinc(x / np.pi), dtype=np.float64)


def tracking_error(q_target: Array, q: Array) -> Array:
    """e = q_target - q with the heading error wrapped to (-pi, pi], eq. (8) for the root, (21) for a follower.

    q_target is q_r(t) for the root and the parent's pose q_parent(t - T) for a follower.
    """
    e = q_target - q
    return np.concatenate((e[..., :2], wrap_angle(e[..., 2])[..., None]), axis=-1)


def body_frame_error(theta: Array, e: Array) -> Array:
    """xi = R(theta) e, the tracking error in the robot's own frame, eq. (9) (and (21) for a follower)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack((c * e[..., 0] + s * e[..., 1], -s * e[..., 0] + c * e[..., 1], e[..., 2]), axis=-1)


@dataclass(frozen=True)
class LawGains:
    """Per-robot gains of the law: k = (k1, k2, k3) as (N, 3), kappa and alpha as (N,)."""

    k: Array
    kappa: Array
    alpha: Array


def tracking_input(xi: Array, nu_ref: Array, omega_ref: Array, g: LawGains) -> Array:
    """(nu, omega) from the body-frame error, eq. (11)-(12) for the root and (22)-(23) for a follower.

    nu    = k1 phi(xi1) + nu_ref cos(xi3)
    omega = kappa k2 sinc(xi3) xi2 nu_ref / sqrt(1 + kappa^2 |xi_p|^2) + k3 phi(xi3) + omega_ref

    with errata 3 and 8: the root covers 1 + kappa^2 |xi_p|^2 and the follower's lateral error is its own.
    For the root (nu_ref, omega_ref) come from (5); for a follower they are nu_rm = |(x^_m', y^_m')(t - T)|
    and omega_rm = theta^_m'(t - T), read from its observer's velocity estimate of the parent.
    Returns (N, 2).
    """
    k1, k2, k3 = g.k[..., 0], g.k[..., 1], g.k[..., 2]
    x1, x2, x3 = xi[..., 0], xi[..., 1], xi[..., 2]
    p2 = x1 * x1 + x2 * x2
    nu = k1 * phi(x1, g.alpha) + nu_ref * np.cos(x3)
    omega = g.kappa * k2 * sinc(x3) * x2 * nu_ref / np.sqrt(1.0 + g.kappa**2 * p2) + k3 * phi(x3, g.alpha) + omega_ref
    return np.stack((nu, omega), axis=-1)


def error_rate(xi: Array, u: Array, nu_ref: Array, omega_ref: Array) -> Array:
    """The open-loop error dynamics (10): xi' for a robot applying u while its target moves with (nu_ref, omega_ref)."""
    x1, x2, x3 = xi[..., 0], xi[..., 1], xi[..., 2]
    nu, om = u[..., 0], u[..., 1]
    return np.stack((nu_ref * np.cos(x3) + x2 * om - nu, nu_ref * np.sin(x3) - x1 * om, omega_ref - om), axis=-1)


def lyapunov(xi: Array, g: LawGains) -> Array:
    """V = (k2/kappa)(sqrt(1 + kappa^2 |xi_p|^2) - 1) + xi3^2 / 2, eq. (14) (erratum 5)."""
    p2 = xi[..., 0] ** 2 + xi[..., 1] ** 2
    return np.asarray(
        g.k[..., 1] / g.kappa * (np.sqrt(1.0 + g.kappa**2 * p2) - 1.0) + 0.5 * xi[..., 2] ** 2,
        dtype=np.float64,
    )


def lyapunov_rate(xi: Array, g: LawGains) -> Array:
    """The closed-form V' of eq. (15) with erratum 3.

    V' = -kappa k1 k2 xi1 phi(xi1) / sqrt(1 + kappa^2 |xi_p|^2) - k3 xi3 phi(xi3) <= 0
    """
    p2 = xi[..., 0] ** 2 + xi[..., 1] ** 2
    k1, k2, k3 = g.k[..., 0], g.k[..., 1], g.k[..., 2]
    return np.asarray(
        -g.kappa * k1 * k2 * xi[..., 0] * phi(xi[..., 0], g.alpha) / np.sqrt(1.0 + g.kappa**2 * p2)
        - k3 * xi[..., 2] * phi(xi[..., 2], g.alpha),
        dtype=np.float64,
    )


def saturate(u: Array, v_max: Array, omega_max: Array) -> Array:
    """Clip |nu| <= v_max and |omega| <= omega_max per robot (inf where a robot has no limit)."""
    return np.stack((np.clip(u[..., 0], -v_max, v_max), np.clip(u[..., 1], -omega_max, omega_max)), axis=-1)


def braking_input(u_start: Array, elapsed: float, brake_time: float) -> Array:
    """A fail-safe stop: the input at the moment of braking scaled down linearly to zero over brake_time.

    Scaling nu and omega together keeps the curvature, so the robot stops on the arc it was following.
    """
    out: Array = u_start * max(0.0, 1.0 - elapsed / brake_time)
    return out
