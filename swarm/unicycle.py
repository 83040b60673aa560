"""The unicycle kinematic model, eq. (1)."""

import numpy as np

from swarm.types import Array

# Below this |omega * dt| the arc is replaced by its Taylor expansion: the exact formula divides by
# omega and loses all precision as omega -> 0.
_SMALL_TURN = 1e-6


def unicycle_velocity(q: Array, u: Array) -> Array:
    """q_dot = G(theta) [nu, omega] of eq. (1) (also the model term G_m(q_m) nu_m of eq. (16)).

    q: (..., 3) poses (x, y, theta); u: (..., 2) inputs (nu, omega).  Returns (..., 3).
    """
    th = q[..., 2]
    v = u[..., 0]
    return np.stack((v * np.cos(th), v * np.sin(th), u[..., 1]), axis=-1)


def unicycle_displacement(q: Array, u: Array, dt: Array | float) -> Array:
    """Exact change of pose over dt under the constant input u, eq. (1) integrated in closed form.

    A constant (nu, omega) moves the robot on a circular arc; for omega -> 0 the arc becomes the
    straight segment nu * dt along the heading.  q: (..., 3), u: (..., 2), dt: scalar or (...).
    """
    th = q[..., 2]
    v = u[..., 0]
    w = u[..., 1]
    h = np.asarray(dt, dtype=np.float64)
    dth = w * h
    small = np.abs(dth) < _SMALL_TURN
    safe_w = np.where(small, 1.0, w)
    # sin(th + dth) - sin(th) = 2 cos(th + dth/2) sin(dth/2): better conditioned than the difference.
    s = np.sin(0.5 * dth)
    mid = th + 0.5 * dth
    chord = np.where(small, v * h * (1.0 - dth * dth / 24.0), 2.0 * v * s / safe_w)
    return np.stack((chord * np.cos(mid), chord * np.sin(mid), dth), axis=-1)


def unicycle_step(q: Array, u: Array, dt: Array | float) -> Array:
    """Pose after one tick of length dt with the input u held constant (zero-order hold), eq. (1)."""
    return q + unicycle_displacement(q, u, dt)
