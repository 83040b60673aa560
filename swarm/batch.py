"""Shape handling of the array functions over the laws: broadcast to a common batch, flatten to rows, and back.

No arithmetic: every number is computed by a law (``swarm.jit``) on one row.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence

import numpy as np

from swarm.types import Array


def float_column(values: Iterable[float], n: int) -> Array:
    """n numbers as a float64 array (n,)."""
    return np.fromiter(values, dtype=np.float64, count=n)


def float_rows(rows: Iterable[Sequence[float]], n: int, width: int) -> Array:
    """n rows of ``width`` numbers each as a float64 array (n, width).  (``np.array`` of a list of tuples inspects
    every tuple for its shape first, and is several times slower for the thousands of robots of a generated
    formation.)"""
    return np.fromiter(itertools.chain.from_iterable(rows), dtype=np.float64, count=n * width).reshape(n, width)


def as_rows(widths: tuple[int, ...], *arrays: Array | float) -> tuple[tuple[int, ...], list[Array]]:
    """Each array (..., width) (width 0: a per-row number (...)) broadcast to the common batch shape, as
    contiguous float64 rows: (M, width) or (M,).  Returns the batch shape and the rows."""
    arrs = [np.asarray(a, dtype=np.float64) for a in arrays]
    batch = np.broadcast_shapes(*(a.shape[:-1] if w else a.shape for a, w in zip(arrs, widths, strict=True)))
    m = int(np.prod(batch, dtype=np.int64))
    out = []
    for a, w in zip(arrs, widths, strict=True):
        shape = (*batch, w) if w else batch
        b = np.ascontiguousarray(np.broadcast_to(a, shape))
        out.append(b.reshape((m, w) if w else (m,)))
    return batch, out


def as_rows_with_cos_sin(
    widths: tuple[int, ...], arrays: tuple[Array | float, ...], cos_sin: tuple[Array, Array] | None
) -> tuple[tuple[int, ...], list[Array], Array]:
    """``as_rows`` of the arrays, broadcast together with the caller's cos and sin of a heading if given, and
    those as rows (M, 2) (uninitialised when not given: the kernel computes them)."""
    if cos_sin is None:
        batch, rows = as_rows(widths, *arrays)
        return batch, rows, np.empty((rows[0].shape[0], 2))
    batch, rows = as_rows((*widths, 0, 0), *arrays, cos_sin[0], cos_sin[1])
    return batch, rows[:-2], np.column_stack((rows[-2], rows[-1]))


def deliver(res: Array, batch: tuple[int, ...], out: Array | None) -> Array:
    """The rows res (M, width) or (M,) in the batch shape, into ``out`` if given."""
    shaped = res.reshape((*batch, *res.shape[1:]))
    if out is None:
        return shaped
    out[...] = shaped
    return out
