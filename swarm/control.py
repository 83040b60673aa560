"""The tracking law shared by the root (11)-(12) and every follower (22)-(23), and its Lyapunov function."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.angles import wrap
from swarm.batch import as_rows, as_rows_with_cos_sin, deliver
from swarm.jit import kernel, law, sin_cos
from swarm.types import Array

# The laws are plain functions on one robot's floats (``swarm.jit``: interpreted in an agent, compiled into the
# simulator's kernel); the array functions apply them row by row (broadcast), with an optional ``out`` array for
# their result, which may be one of their inputs where said so.

@law
def phi_of(v: float, alpha: float) -> float:
    """phi(v) = |v|^alpha sign(v), 0 < alpha <= 1, eq. (6) (sign(0) = 0; a NaN stays NaN)."""
    sign = 1.0 if v > 0.0 else -1.0 if v < 0.0 else 0.0 if v == 0.0 else v
    p: float = abs(v) ** alpha
    return sign * p


@law
def sinc_from(sin_x: float, x: float) -> float:
    """sin(x)/x given sin(x), with its limit 1 at x = 0 (erratum 4: never divide by xi_3)."""
    return sin_x / x if x != 0.0 else 1.0


@law
def sinc_of(x: float) -> float:
    """sin(x)/x with its limit 1 at x = 0 (``sinc_from``)."""
    return sinc_from(math.sin(x), x)


@law
def error_of(
    t0: float, t1: float, t2: float, q0: float, q1: float, q2: float
) -> tuple[float, float, float]:
    """e = q_target - q with the heading error wrapped to (-pi, pi], eq. (8) for the root, (21) for a follower.

    q_target is q_r(t) for the root and the parent's pose q_parent(t - T) for a follower.
    """
    return t0 - q0, t1 - q1, wrap(t2 - q2)


@law
def body_frame_of(c: float, s: float, e0: float, e1: float, e2: float) -> tuple[float, float, float]:
    """xi = R(theta) e, the tracking error in the robot's own frame, eq. (9) (and (21) for a follower);
    c, s = cos(theta), sin(theta).  (-s e0 + c e1 is computed as c e1 - s e0: the same rounding.)"""
    return c * e0 + s * e1, c * e1 - s * e0, e2


@law
def law_of(
    x1: float, x2: float, x3: float, nu_ref: float, omega_ref: float,
    k1: float, k2: float, k3: float, kappa: float, alpha: float,
) -> tuple[float, float]:
    """(nu, omega) from the body-frame error xi, eq. (11)-(12) for the root and (22)-(23) for a follower.

    nu    = k1 phi(xi1) + nu_ref cos(xi3)
    omega = kappa k2 sinc(xi3) xi2 nu_ref / sqrt(1 + kappa^2 |xi_p|^2) + k3 phi(xi3) + omega_ref

    with errata 3 and 8: the root covers 1 + kappa^2 |xi_p|^2 and the follower's lateral error is its own.
    For the root (nu_ref, omega_ref) come from (5); for a follower they are nu_rm = |(x^_m', y^_m')(t - T)|
    and omega_rm = theta^_m'(t - T), read from its observer's velocity estimate of the parent.
    """
    s3, c3 = sin_cos(x3)
    nu = k1 * phi_of(x1, alpha) + nu_ref * c3
    # ((((kappa k2) sinc(x3)) x2) nu_ref) / sqrt(1 + kappa^2 p2) + k3 phi(x3) + omega_ref, in that order
    omega = kappa * k2 * sinc_from(s3, x3) * x2 * nu_ref
    p2 = x1 * x1 + x2 * x2
    omega = omega / math.sqrt(1.0 + kappa * kappa * p2)
    omega = omega + k3 * phi_of(x3, alpha) + omega_ref
    return nu, omega


@law
def clip_of(x: float, m: float) -> float:
    """min(max(x, -m), m), as np.clip computes it (a NaN stays NaN; m = inf: x itself)."""
    lo = -m if x < -m else x
    return m if lo > m else lo


@kernel
def _phi_rows(v: Array, alpha: Array, out: Array) -> None:
    for i in range(v.shape[0]):
        out[i] = phi_of(v[i], alpha[i])


@kernel
def _sinc_rows(x: Array, out: Array) -> None:
    for i in range(x.shape[0]):
        out[i] = sinc_of(x[i])


@kernel
def _error_rows(qt: Array, q: Array, out: Array) -> None:
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = error_of(qt[i, 0], qt[i, 1], qt[i, 2], q[i, 0], q[i, 1], q[i, 2])


@kernel
def _body_frame_rows(theta: Array, cs: Array, have_cs: bool, e: Array, out: Array) -> None:
    for i in range(e.shape[0]):
        s, c = (cs[i, 1], cs[i, 0]) if have_cs else sin_cos(theta[i])
        out[i, 0], out[i, 1], out[i, 2] = body_frame_of(c, s, e[i, 0], e[i, 1], e[i, 2])


@kernel
def _law_rows(xi: Array, nu_ref: Array, omega_ref: Array, k: Array, kappa: Array, alpha: Array, out: Array) -> None:
    for i in range(xi.shape[0]):
        out[i, 0], out[i, 1] = law_of(xi[i, 0], xi[i, 1], xi[i, 2], nu_ref[i], omega_ref[i],
                                      k[i, 0], k[i, 1], k[i, 2], kappa[i], alpha[i])


@kernel
def _clip_rows(u: Array, v_max: Array, omega_max: Array, out: Array) -> None:
    for i in range(u.shape[0]):
        out[i, 0], out[i, 1] = clip_of(u[i, 0], v_max[i]), clip_of(u[i, 1], omega_max[i])


def phi(v: Array, alpha: Array | float, out: Array | None = None) -> Array:
    """``phi_of`` elementwise (v and alpha broadcast).  ``out`` may be v itself."""
    batch, (vs, al) = as_rows((0, 0), v, alpha)
    res = np.empty(vs.shape[0])
    _phi_rows(vs, al, res)
    return deliver(res, batch, out)


def sinc(x: Array, out: Array | None = None) -> Array:
    """``sinc_of`` elementwise.  ``out`` may be x itself."""
    batch, (xs,) = as_rows((0,), x)
    res = np.empty(xs.shape[0])
    _sinc_rows(xs, res)
    return deliver(res, batch, out)


def tracking_error(q_target: Array, q: Array, out: Array | None = None) -> Array:
    """``error_of`` per row of q_target (..., 3) and q (..., 3).  ``out`` may be q_target or q itself."""
    batch, (qt, qs) = as_rows((3, 3), q_target, q)
    res = np.empty((qs.shape[0], 3))
    _error_rows(qt, qs, res)
    return deliver(res, batch, out)


def body_frame_error(
    theta: Array, e: Array, out: Array | None = None, cos_sin: tuple[Array, Array] | None = None
) -> Array:
    """``body_frame_of`` per row: theta (...), e (..., 3).

    ``cos_sin``: cos(theta) and sin(theta) when the caller already has them (the same numbers).
    ``out`` may be e itself.
    """
    batch, (th, es), cs = as_rows_with_cos_sin((0, 3), (theta, e), cos_sin)
    res = np.empty((es.shape[0], 3))
    _body_frame_rows(th, cs, cos_sin is not None, es, res)
    return deliver(res, batch, out)


@dataclass(frozen=True)
class LawGains:
    """Per-robot gains of the law: k = (k1, k2, k3) as (N, 3), kappa and alpha as (N,)."""

    k: Array
    kappa: Array
    alpha: Array


def tracking_input(xi: Array, nu_ref: Array, omega_ref: Array, g: LawGains, out: Array | None = None) -> Array:
    """``law_of`` per row, eq. (11)-(12) for the root and (22)-(23) for a follower: (..., 2) (into ``out`` if
    given) from xi (..., 3), nu_ref and omega_ref (...) and the gains (broadcast)."""
    batch, (xs, nr, om, k, kap, al) = as_rows((3, 0, 0, 3, 0, 0), xi, nu_ref, omega_ref, g.k, g.kappa, g.alpha)
    res = np.empty((xs.shape[0], 2))
    _law_rows(xs, nr, om, k, kap, al, res)
    return deliver(res, batch, out)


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
    """Clip |nu| <= v_max and |omega| <= omega_max per robot (inf where a robot has no limit): ``clip_of``.

    ``out`` may be u itself.
    """
    batch, (us, vm, om) = as_rows((2, 0, 0), u, v_max, omega_max)
    res = np.empty((us.shape[0], 2))
    _clip_rows(us, vm, om, res)
    return deliver(res, batch, out)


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
