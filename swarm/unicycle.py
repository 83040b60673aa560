"""The unicycle kinematic model, eq. (1).

Each function takes an optional ``out`` array for its (..., 3) result, so that a caller stepping many
robots every tick (the simulator) reuses its buffers; without it a new array is returned.
"""

import numpy as np

from swarm.types import Array

# Below this |omega * dt| the arc is replaced by its Taylor expansion: the exact formula divides by
# omega and loses all precision as omega -> 0.
_SMALL_TURN = 1e-6


def _result(out: Array | None, *batch: tuple[int, ...]) -> Array:
    return np.empty((*np.broadcast_shapes(*batch), 3)) if out is None else out


def unicycle_velocity(
    q: Array, u: Array, out: Array | None = None, cos_sin: tuple[Array, Array] | None = None
) -> Array:
    """q_dot = G(theta) [nu, omega] of eq. (1) (also the model term G_m(q_m) nu_m of eq. (16)).

    q: (..., 3) poses (x, y, theta); u: (..., 2) inputs (nu, omega).  Returns (..., 3).
    ``cos_sin``: cos(theta) and sin(theta) when the caller already has them (the same numbers).
    """
    th = q[..., 2]
    v = u[..., 0]
    out = _result(out, th.shape, v.shape)
    c, s = cos_sin if cos_sin is not None else (np.cos(th), np.sin(th))
    np.multiply(v, c, out=out[..., 0])
    np.multiply(v, s, out=out[..., 1])
    out[..., 2] = u[..., 1]
    return out


def unicycle_displacement(q: Array, u: Array, dt: Array | float, out: Array | None = None) -> Array:
    """Exact change of pose over dt under the constant input u, eq. (1) integrated in closed form.

    A constant (nu, omega) moves the robot on a circular arc; for omega -> 0 the arc becomes the
    straight segment nu * dt along the heading.  q: (..., 3), u: (..., 2), dt: scalar or (...).
    ``out`` must not overlap q or u.
    """
    th = q[..., 2]
    v = u[..., 0]
    w = u[..., 1]
    h = np.asarray(dt, dtype=np.float64)
    out = _result(out, th.shape, w.shape, h.shape)
    batch = out.shape[:-1]
    dth = np.multiply(w, h, out=out[..., 2])
    half = np.multiply(0.5, dth, out=np.empty(batch))
    # sin(th + dth) - sin(th) = 2 cos(th + dth/2) sin(dth/2): better conditioned than the difference.
    s = np.sin(half, out=np.empty(batch))
    mid = np.add(th, half, out=half)
    small = np.abs(dth) < _SMALL_TURN
    if small.any():
        safe_w = np.where(small, 1.0, w)
        chord = np.where(small, v * h * (1.0 - dth * dth / 24.0), 2.0 * v * s / safe_w)
    else:  # the same chord without the Taylor branch
        chord = np.multiply(2.0 * v, s, out=s)
        np.divide(chord, w, out=chord)
    np.multiply(chord, np.cos(mid), out=out[..., 0])
    np.multiply(chord, np.sin(mid, out=mid), out=out[..., 1])
    return out


def unicycle_step(q: Array, u: Array, dt: Array | float, out: Array | None = None) -> Array:
    """Pose after one tick of length dt with the input u held constant (zero-order hold), eq. (1).

    ``out`` must not overlap q or u.
    """
    d = unicycle_displacement(q, u, dt, out=out)
    return np.add(q, d, out=d)
