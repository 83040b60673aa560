"""The tracking law shared by the root (11)-(12) and every follower (22)-(23), and its Lyapunov function."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.angles import wrap_angle
from swarm.types import Array

# Every function below takes an optional ``out`` array for its result (it may not overlap the inputs unless
# said so), so that the simulator reuses its buffers tick after tick; without it a new array is returned.
# The arithmetic is the same either way, operation by operation, so the numbers are the same to the bit.

_SINC_EPS = float(np.finfo(np.float64).eps)  # what np.sinc puts in place of a zero argument


def _empty(*shapes: tuple[int, ...]) -> Array:
    return np.empty(np.broadcast_shapes(*shapes))


def phi(v: Array, alpha: Array | float, out: Array | None = None) -> Array:
    """phi(v) = |v|^alpha sign(v), 0 < alpha <= 1, eq. (6).  ``out`` may be v itself."""
    if out is None:
        out = _empty(np.shape(v), np.shape(alpha))
    sign = np.sign(v)
    np.abs(v, out=out)
    out **= alpha  # the ** operator (not np.power): numpy's exact shortcuts for alpha = 1, 0.5 stay the same
    return np.multiply(sign, out, out=out)


def sinc(x: Array, out: Array | None = None) -> Array:
    """sin(x)/x with its limit 1 at x = 0 (erratum 4: never divide by xi_3).  ``out`` may be x itself.

    The value is np.sinc(x / pi), computed step by step as numpy does it: y = pi (x / pi), eps for y = 0.
    """
    if out is None:
        xa = np.asarray(x)
        if xa.dtype != np.float64:
            return np.asarray(np.sinc(xa / np.pi), dtype=np.float64)
        out = np.empty(xa.shape)
    np.divide(x, np.pi, out=out)
    np.multiply(np.pi, out, out=out)
    np.copyto(out, _SINC_EPS, where=out == 0.0)
    return np.divide(np.sin(out), out, out=out)


def tracking_error(q_target: Array, q: Array, out: Array | None = None) -> Array:
    """e = q_target - q with the heading error wrapped to (-pi, pi], eq. (8) for the root, (21) for a follower.

    q_target is q_r(t) for the root and the parent's pose q_parent(t - T) for a follower.
    ``out`` may be q_target or q itself.
    """
    if out is None:
        out = _empty(np.shape(q_target), np.shape(q))
    np.subtract(q_target, q, out=out)
    wrap_angle(out[..., 2], out=out[..., 2])
    return out


def body_frame_error(
    theta: Array, e: Array, out: Array | None = None, cos_sin: tuple[Array, Array] | None = None
) -> Array:
    """xi = R(theta) e, the tracking error in the robot's own frame, eq. (9) (and (21) for a follower).

    ``cos_sin``: cos(theta) and sin(theta) when the caller already has them (the same numbers).
    ``out`` may be e itself.
    """
    c, s = cos_sin if cos_sin is not None else (np.cos(theta), np.sin(theta))
    if out is None:
        out = np.empty((*np.broadcast_shapes(np.shape(c), e.shape[:-1]), 3))
    e0, e1 = e[..., 0], e[..., 1]
    batch = out.shape[:-1]
    a, b = np.multiply(c, e0, out=np.empty(batch)), np.multiply(s, e1, out=np.empty(batch))
    a2, b2 = np.multiply(s, e0, out=np.empty(batch)), np.multiply(c, e1, out=np.empty(batch))
    np.add(a, b, out=out[..., 0])
    np.subtract(b2, a2, out=out[..., 1])  # -s e0 + c e1, the same rounding as c e1 - s e0
    if out is not e:
        out[..., 2] = e[..., 2]
    return out


@dataclass(frozen=True)
class LawGains:
    """Per-robot gains of the law: k = (k1, k2, k3) as (N, 3), kappa and alpha as (N,)."""

    k: Array
    kappa: Array
    alpha: Array


def tracking_input(xi: Array, nu_ref: Array, omega_ref: Array, g: LawGains, out: Array | None = None) -> Array:
    """(nu, omega) from the body-frame error, eq. (11)-(12) for the root and (22)-(23) for a follower.

    nu    = k1 phi(xi1) + nu_ref cos(xi3)
    omega = kappa k2 sinc(xi3) xi2 nu_ref / sqrt(1 + kappa^2 |xi_p|^2) + k3 phi(xi3) + omega_ref

    with errata 3 and 8: the root covers 1 + kappa^2 |xi_p|^2 and the follower's lateral error is its own.
    For the root (nu_ref, omega_ref) come from (5); for a follower they are nu_rm = |(x^_m', y^_m')(t - T)|
    and omega_rm = theta^_m'(t - T), read from its observer's velocity estimate of the parent.
    Returns (N, 2) (into ``out`` if given).
    """
    k1, k2, k3 = g.k[..., 0], g.k[..., 1], g.k[..., 2]
    x1, x2, x3 = xi[..., 0], xi[..., 1], xi[..., 2]
    if out is None:
        shape = np.broadcast_shapes(
            x1.shape, np.shape(nu_ref), np.shape(omega_ref), k1.shape, np.shape(g.kappa), np.shape(g.alpha)
        )
        out = np.empty((*shape, 2))
    nu, omega = out[..., 0], out[..., 1]
    t1 = np.empty(nu.shape)
    # nu = k1 phi(x1) + nu_ref cos(x3)
    phi(x1, g.alpha, out=nu)
    np.multiply(k1, nu, out=nu)
    np.cos(x3, out=t1)
    np.multiply(nu_ref, t1, out=t1)
    np.add(nu, t1, out=nu)
    # omega = ((((kappa k2) sinc(x3)) x2) nu_ref) / sqrt(1 + kappa**2 p2) + k3 phi(x3) + omega_ref, in that order
    sinc(x3, out=omega)
    np.multiply(np.multiply(g.kappa, k2), omega, out=omega)
    np.multiply(omega, x2, out=omega)
    np.multiply(omega, nu_ref, out=omega)
    t2 = np.multiply(x2, x2)
    np.multiply(x1, x1, out=t1)
    np.add(t1, t2, out=t1)  # p2
    np.multiply(g.kappa**2, t1, out=t1)
    np.add(1.0, t1, out=t1)
    np.divide(omega, np.sqrt(t1, out=t1), out=omega)
    phi(x3, g.alpha, out=t1)
    np.multiply(k3, t1, out=t1)
    np.add(omega, t1, out=omega)
    np.add(omega, omega_ref, out=omega)
    return out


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


def saturate(u: Array, v_max: Array, omega_max: Array, out: Array | None = None) -> Array:
    """Clip |nu| <= v_max and |omega| <= omega_max per robot (inf where a robot has no limit).

    ``out`` may be u itself.  (min(max(x, -m), m) is what np.clip computes, NaN included.)
    """
    if out is None:
        out = np.empty((*np.broadcast_shapes(u.shape[:-1], np.shape(v_max), np.shape(omega_max)), 2))
    for col, m in ((0, v_max), (1, omega_max)):
        np.minimum(np.maximum(u[..., col], np.negative(m), out=out[..., col]), m, out=out[..., col])
    return out


def forward_only(u: Array, out: Array | None = None) -> Array:
    """u with its speed nu clipped at >= 0 (omega as it is): the input of a robot that may not reverse.

    ``out`` may be u itself.  (max(nu, 0) keeps a NaN, as ``saturate`` does.)
    """
    if out is None:
        out = np.empty(u.shape)
    np.maximum(u[..., 0], 0.0, out=out[..., 0])
    if out is not u:
        out[..., 1] = u[..., 1]
    return out


def on_track(xi: Array, delta: float) -> bool:
    """Whether the body-frame error xi is back on track: |(xi1, xi2)| below delta and |xi3| below pi/2.

    Both, since the law reverses for either a target behind (k1 phi(xi1) < 0) or a heading turned away from
    the target's (nu_ref cos(xi3) < 0); within delta, facing the target's way, what is left of either is small.
    """
    return bool(np.hypot(xi[..., 0], xi[..., 1]) < delta and abs(float(xi[..., 2])) < np.pi / 2.0)


def braking_input(u_start: Array, elapsed: float, brake_time: float) -> Array:
    """A fail-safe stop: the input at the moment of braking scaled down linearly to zero over brake_time.

    Scaling nu and omega together keeps the curvature, so the robot stops on the arc it was following.
    """
    out: Array = u_start * max(0.0, 1.0 - elapsed / brake_time)
    return out
