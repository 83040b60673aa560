"""Angle helpers."""

import numpy as np

from swarm.types import Array

TWO_PI = 2.0 * np.pi
# From this many elements on, one pass of min/max that finds every angle already in range is cheaper than
# np.mod (a division per element); below it the plain np.mod is the faster call.
_RANGE_CHECK_FROM = 64


def wrap_angle(a: Array | float, out: Array | None = None) -> Array:
    """Wrap an angle to (-pi, pi] (erratum 2: the heading error is wrapped before use).

    ``out`` (float64, of a's shape) receives the result, and may be ``a`` itself.
    """
    if out is None:
        out = np.empty(np.shape(a))
        a = np.asarray(a, dtype=np.float64)
    # pi - mod(pi - a, 2 pi).  mod(x, 2 pi) is x itself, exactly, for 0 <= x < 2 pi (and +0 for a zero,
    # which gives the same pi - x): the common case skips the division.
    np.subtract(np.pi, a, out=out)
    if out.size < _RANGE_CHECK_FROM or not (out.min() >= 0.0 and out.max() < TWO_PI):
        np.mod(out, TWO_PI, out=out)
    np.subtract(np.pi, out, out=out)
    return out
