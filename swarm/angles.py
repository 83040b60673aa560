"""Angle helpers."""

import math

import numpy as np

from swarm.jit import kernel, law
from swarm.types import Array

TWO_PI = 2.0 * math.pi


@law
def wrap(a: float) -> float:
    """An angle wrapped to (-pi, pi] (erratum 2: the heading error is wrapped before use): pi - mod(pi - a, 2 pi).

    mod(x, 2 pi) is x itself, exactly, for 0 <= x < 2 pi, so the common case skips the division.
    """
    x = math.pi - a
    if not (x >= 0.0 and x < TWO_PI):
        x = x % TWO_PI
        if x >= TWO_PI:  # a tiny negative x rounds up to 2 pi: the angle is pi, which (-pi, pi] keeps
            x = 0.0
    return math.pi - x


@kernel
def _wrap_rows(a: Array, out: Array) -> None:
    for i in range(a.shape[0]):
        out[i] = wrap(a[i])


def wrap_angle(a: Array | float, out: Array | None = None) -> Array:
    """``wrap`` elementwise; ``out`` (float64, of a's shape) receives the result, and may be ``a`` itself."""
    a_arr = np.asarray(a, dtype=np.float64)
    flat = np.empty(a_arr.size)
    _wrap_rows(np.ascontiguousarray(a_arr).reshape(-1), flat)
    if out is None:
        return flat.reshape(a_arr.shape)
    out[...] = flat.reshape(a_arr.shape)
    return out
