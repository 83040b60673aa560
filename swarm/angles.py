"""Angle helpers."""

import numpy as np

from swarm.types import Array


def wrap_angle(a: Array | float) -> Array:
    """Wrap an angle to (-pi, pi] (erratum 2: the heading error is wrapped before use)."""
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)
    return np.asarray(w, dtype=np.float64)
