"""The unicycle kinematic model, eq. (1).

The laws are ``velocity`` and ``arc`` on one robot's floats (``swarm.jit``: the interpreter runs them, numba
compiles them into the simulator's kernel); the array functions below apply them row by row to (..., 3) poses and
(..., 2) inputs (broadcast), each with an optional ``out`` array for its (..., 3) result.
"""

import numpy as np

from swarm.batch import as_rows, as_rows_with_cos_sin, deliver
from swarm.jit import kernel, law, sin_cos
from swarm.types import Array

# Below this |omega * dt| the arc is replaced by its Taylor expansion: the exact formula divides by
# omega and loses all precision as omega -> 0.
_SMALL_TURN = 1e-6


@law
def velocity(v: float, omega: float, c: float, s: float) -> tuple[float, float, float]:
    """q_dot = G(theta) [nu, omega] of eq. (1) (also the model term G_m(q_m) nu_m of eq. (16)),
    with c, s = cos(theta), sin(theta)."""
    return v * c, v * s, omega


@law
def arc(c: float, s: float, v: float, omega: float, h: float) -> tuple[float, float, float]:
    """Exact change (dx, dy, dtheta) of pose over h under the constant input (v, omega), eq. (1) integrated in
    closed form; c, s = cos(theta), sin(theta) of the heading at the start.

    A constant (nu, omega) moves the robot on a circular arc; for omega -> 0 the arc becomes the straight segment
    nu * h along the heading.  The chord is 2 (v / omega) sin(dth/2) long and points along theta + dth/2:
    sin(th + dth) - sin(th) = 2 cos(th + dth/2) sin(dth/2) is better conditioned than the difference.  The
    chord's direction comes from the angle-addition formulas, as every caller already has cos and sin of
    theta: one sincos of dth/2 per arc.
    """
    dth = omega * h
    half = 0.5 * dth
    sh, ch = sin_cos(half)
    chord = v * h * (1.0 - dth * dth / 24.0) if abs(dth) < _SMALL_TURN else 2.0 * v * sh / omega
    return chord * (c * ch - s * sh), chord * (s * ch + c * sh), dth


@kernel
def _velocity_rows(q: Array, u: Array, cs: Array, have_cs: bool, out: Array) -> None:
    for i in range(q.shape[0]):
        if have_cs:
            c, s = cs[i, 0], cs[i, 1]
        else:
            s, c = sin_cos(q[i, 2])
        out[i, 0], out[i, 1], out[i, 2] = velocity(u[i, 0], u[i, 1], c, s)


@kernel
def _arc_rows(q: Array, u: Array, h: Array, add: bool, out: Array) -> None:
    for i in range(q.shape[0]):
        s, c = sin_cos(q[i, 2])
        dx, dy, dth = arc(c, s, u[i, 0], u[i, 1], h[i])
        if add:
            out[i, 0], out[i, 1], out[i, 2] = q[i, 0] + dx, q[i, 1] + dy, q[i, 2] + dth
        else:
            out[i, 0], out[i, 1], out[i, 2] = dx, dy, dth


def unicycle_velocity(
    q: Array, u: Array, out: Array | None = None, cos_sin: tuple[Array, Array] | None = None
) -> Array:
    """``velocity`` per row: q (..., 3) poses (x, y, theta), u (..., 2) inputs (nu, omega); returns (..., 3).

    ``cos_sin``: cos(theta) and sin(theta) when the caller already has them (the same numbers).
    """
    batch, (qs, us), cs = as_rows_with_cos_sin((3, 2), (q, u), cos_sin)
    res = np.empty((qs.shape[0], 3))
    _velocity_rows(qs, us, cs, cos_sin is not None, res)
    return deliver(res, batch, out)


def unicycle_displacement(q: Array, u: Array, dt: Array | float, out: Array | None = None) -> Array:
    """``arc`` per row: the exact change of pose over dt under the constant input u.

    q: (..., 3), u: (..., 2), dt: scalar or (...).
    """
    batch, (qs, us, hs) = as_rows((3, 2, 0), q, u, dt)
    res = np.empty((qs.shape[0], 3))
    _arc_rows(qs, us, hs, False, res)
    return deliver(res, batch, out)


def unicycle_step(q: Array, u: Array, dt: Array | float, out: Array | None = None) -> Array:
    """Pose after one tick of length dt with the input u held constant (zero-order hold), eq. (1): q + ``arc``."""
    batch, (qs, us, hs) = as_rows((3, 2, 0), q, u, dt)
    res = np.empty((qs.shape[0], 3))
    _arc_rows(qs, us, hs, True, res)
    return deliver(res, batch, out)
