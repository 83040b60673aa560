"""Velocity observers of a parent robot, run by its child in the parent's time base.

``paper``    eq. (16)-(17): q^' = G(q_m) nu_m - L1 q~ - L2 sigma, sigma' = q~, q~ = q^ - q_m, fed with the
             parent's measured pose and applied input; its velocity estimate is q^' itself (erratum 6).
``position`` for a parent that shares no input: q^' = v^ - L1 q~, v^' = -L2 q~ (a second-order tracking
             observer per axis); its velocity estimate is v^.  Per axis the error obeys
             q~'' + L1 q~' + L2 q~ = -q_m'' so a parent accelerating at a leaves a velocity error of L1 a / L2.

Discretisation (the same for both, and for simulator and agents): a sample j at parent time t_j
moves the observer from t_{j-1} to t_j.  The model term G(q_m) nu_m is integrated exactly over the
gap, as the parent's own body moves under its held input; the correction terms are integrated by one
explicit Euler step whose length is capped at ``h_max`` (the nominal tick), so a long gap (dropped
samples) is bridged by prediction instead of blowing up the correction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm.angles import wrap_angle
from swarm.types import Array, BoolArray, IntArray
from swarm.unicycle import unicycle_displacement, unicycle_velocity

PAPER = 0
POSITION = 1
OBSERVER_KINDS = {"paper": PAPER, "position": POSITION}
DEFAULT_GAINS = {"paper": (2.0, 1.0), "position": (10.0, 50.0)}


def observation_error(q_hat: Array, q: Array, out: Array | None = None) -> Array:
    """q~ = q^ - q with the heading part wrapped, eq. (18).  ``out`` may be q_hat or q itself."""
    if out is None:
        out = np.empty(np.broadcast_shapes(np.shape(q_hat), np.shape(q)))
    np.subtract(q_hat, q, out=out)
    wrap_angle(out[..., 2], out=out[..., 2])
    return out


def paper_observer_rate(
    q_m: Array,
    u_m: Array,
    q_tilde: Array,
    sigma: Array,
    lam1: Array,
    lam2: Array,
    out: Array | None = None,
    cos_sin: tuple[Array, Array] | None = None,
    work: Array | None = None,
) -> Array:
    """q^' = G_m(q_m) nu_m - L1 q~ - L2 sigma, eq. (16): the observer's estimate of the parent's velocity.

    ``cos_sin``: cos and sin of q_m's heading when the caller already has them (the same numbers);
    ``work``: a scratch array of out's shape.
    """
    if out is None:
        out = np.empty(
            np.broadcast_shapes(
                (*np.broadcast_shapes(q_m.shape[:-1], u_m.shape[:-1]), 3),
                np.shape(q_tilde),
                np.shape(sigma),
                np.shape(lam1),
                np.shape(lam2),
            )
        )
    unicycle_velocity(q_m, u_m, out=out, cos_sin=cos_sin)
    term = np.multiply(lam1, q_tilde, out=np.empty(out.shape) if work is None else work)
    np.subtract(out, term, out=out)
    np.multiply(lam2, sigma, out=term)
    return np.subtract(out, term, out=out)


@dataclass
class ObserverBank:
    """The observers of N followers, one row each; ``kind`` selects the law per row.

    aux is sigma (17) for ``paper`` rows and v^ for ``position`` rows.
    """

    kind: IntArray  # (N,)
    lam1: Array  # (N, 3)
    lam2: Array  # (N, 3)
    initial_error: Array  # (N, 3): q^(t_0) - q_m(t_0) at the first sample
    h_max: Array  # (N,)
    q_hat: Array  # (N, 3)
    aux: Array  # (N, 3)
    q_tilde: Array  # (N, 3), NaN before the first sample
    t_last: Array  # (N,), NaN before the first sample
    q_last: Array  # (N, 3)
    u_last: Array  # (N, 2)
    # Work buffers of ``observe`` by shape, so that a bank stepped every tick allocates nothing large.
    _work: dict[tuple[int, ...], list[Array]] = field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def create(cls, kind: IntArray, lam1: Array, lam2: Array, initial_error: Array, h_max: Array) -> ObserverBank:
        n = len(kind)

        def rows3(a: Array) -> Array:  # (N, 3), each column contiguous (the law works column by column)
            return np.asfortranarray(np.asarray(a, dtype=np.float64).reshape(n, 3))

        nan3 = np.full((n, 3), np.nan, order="F")
        return cls(
            kind=np.asarray(kind, dtype=np.int64),
            lam1=rows3(lam1),
            lam2=rows3(lam2),
            initial_error=rows3(initial_error),
            h_max=np.asarray(h_max, dtype=np.float64).reshape(n),
            q_hat=np.zeros((n, 3), order="F"),
            aux=np.zeros((n, 3), order="F"),
            q_tilde=nan3.copy(order="F"),
            t_last=np.full(n, np.nan),
            q_last=nan3.copy(order="F"),
            u_last=np.zeros((n, 2), order="F"),
        )

    def work(self, shape: tuple[int, ...], count: int) -> list[Array]:
        """``count`` scratch arrays of ``shape`` owned by the bank (contents undefined)."""
        bufs = self._work.setdefault(shape, [])
        while len(bufs) < count:
            bufs.append(np.empty(shape, order="F"))
        return bufs[:count]


@dataclass
class _Rows:
    """The state of some rows of a bank: views of the bank's arrays (all rows) or copies (some rows)."""

    lam1: Array
    lam2: Array
    initial_error: Array
    h_max: Array
    q_hat: Array
    aux: Array
    q_tilde: Array
    t_last: Array
    q_last: Array
    u_last: Array

    @classmethod
    def of(cls, bank: ObserverBank, sel: slice | IntArray) -> _Rows:
        return cls(
            lam1=bank.lam1[sel],
            lam2=bank.lam2[sel],
            initial_error=bank.initial_error[sel],
            h_max=bank.h_max[sel],
            q_hat=bank.q_hat[sel],
            aux=bank.aux[sel],
            q_tilde=bank.q_tilde[sel],
            t_last=bank.t_last[sel],
            q_last=bank.q_last[sel],
            u_last=bank.u_last[sel],
        )

    def store(self, bank: ObserverBank, sel: IntArray) -> None:
        bank.q_hat[sel], bank.aux[sel], bank.q_tilde[sel] = self.q_hat, self.aux, self.q_tilde
        bank.t_last[sel], bank.q_last[sel], bank.u_last[sel] = self.t_last, self.q_last, self.u_last


def _advance(
    bank: ObserverBank,
    r: _Rows | ObserverBank,
    paper: bool,
    first: bool,
    t: Array,
    q_m: Array,
    u_m: Array,
    velocity: Array,
    cos_sin: tuple[Array, Array] | None,
) -> None:
    """One sample through rows of one kind that all have (``first``) or all have not had a sample yet.

    Updates r's arrays in place (r: some rows, or the bank itself) and writes the velocity estimates.
    The operations are those of the discretisation in the module docstring: (q^ + model) + h corr is
    computed as (q^ + model) - h (-corr), which rounds the same (negation is exact), with
    -corr = L1 q~ + L2 sigma (paper) or L1 q~ (position).
    """
    shape = r.q_hat.shape
    if first:
        np.add(q_m, r.initial_error, out=r.q_hat)
        r.aux[...] = 0.0
    else:
        gap = np.subtract(t, r.t_last)
        h = np.minimum(gap, r.h_max)[:, None]
        model, corr = bank.work(shape, 2)
        if paper:
            q_prev = r.q_last if np.isfinite(r.q_last[:, 2]).all() else np.nan_to_num(r.q_last)
            unicycle_displacement(q_prev, r.u_last, gap, out=model)
            np.multiply(r.lam1, r.q_tilde, out=corr)
            np.add(corr, np.multiply(r.lam2, r.aux, out=velocity), out=corr)
        else:
            np.multiply(gap[:, None], r.aux, out=model)
            np.multiply(r.lam1, r.q_tilde, out=corr)
        np.add(r.q_hat, model, out=r.q_hat)
        np.subtract(r.q_hat, np.multiply(h, corr, out=corr), out=r.q_hat)
        if paper:  # sigma' = q~
            np.add(r.aux, np.multiply(h, r.q_tilde, out=model), out=r.aux)
        else:  # v^' = -L2 q~
            np.multiply(r.lam2, r.q_tilde, out=model)
            np.subtract(r.aux, np.multiply(h, model, out=model), out=r.aux)
    observation_error(r.q_hat, q_m, out=r.q_tilde)
    if paper:
        work = bank.work(shape, 1)[0]
        paper_observer_rate(q_m, u_m, r.q_tilde, r.aux, r.lam1, r.lam2, out=velocity, cos_sin=cos_sin, work=work)
    else:
        velocity[...] = r.aux
    r.t_last[...] = t
    r.q_last[...] = q_m
    r.u_last[...] = u_m


def _as_rows(a: Array, m: int, k: int) -> Array:
    """a as float64 rows (m, k), itself when it already is."""
    if isinstance(a, np.ndarray) and a.shape == (m, k) and a.dtype == np.float64:
        return a
    return np.asarray(a, dtype=np.float64).reshape(m, k)


def observe(
    bank: ObserverBank,
    rows: IntArray | slice,
    t: Array,
    q_m: Array,
    u_m: Array,
    out: Array | None = None,
    cos_sin: tuple[Array, Array] | None = None,
) -> Array:
    """Feed one new parent sample (t, q_m, u_m) to the observers ``rows`` and return their velocity estimates.

    A sample must be newer than the row's last one (the caller orders samples by the parent's time).
    Returns (len(rows), 3): the estimated parent velocity (x', y', theta') at time t, into ``out`` if given.
    ``rows`` may be ``slice(None)``: every row, in order.  ``cos_sin``: cos and sin of q_m's heading when
    the caller already has them (the same numbers).
    """
    n = len(bank.kind)
    if n == 1 and (rows == slice(None) if isinstance(rows, slice) else len(rows) == 1 and rows[0] == 0):
        # One observer (an agent's): its kind and whether it has had a sample, without masks and counts; this
        # runs for every sample a robot receives.
        velocity = np.empty((1, 3)) if out is None else out
        t_last = float(bank.t_last[0])
        _advance(bank, bank, bool(bank.kind[0] == PAPER), t_last != t_last, np.asarray(t, dtype=np.float64),
                 _as_rows(q_m, 1, 3), _as_rows(u_m, 1, 2), velocity, cos_sin)
        return velocity
    if isinstance(rows, slice):
        whole = rows == slice(None)
        rows = np.arange(n)[rows]
    else:  # every row in order: no gathers
        whole = len(rows) == n and ((n == 1 and rows[0] == 0) or bool(np.array_equal(rows, np.arange(n))))
    m = len(rows)
    t = np.asarray(t, dtype=np.float64)  # (m,), or one time for every row
    q_m, u_m = _as_rows(q_m, m, 3), _as_rows(u_m, m, 2)
    velocity = np.empty((m, 3)) if out is None else out
    kind = bank.kind if whole else bank.kind[rows]
    first: BoolArray = np.isnan(bank.t_last if whole else bank.t_last[rows])
    paper: BoolArray = kind == PAPER
    n_first, n_paper = int(np.count_nonzero(first)), int(np.count_nonzero(paper))
    if whole and n_first in (0, m) and n_paper in (0, m):
        # Every row alike (the simulator and an agent, after their first sample): in place, no copies.
        _advance(bank, bank, n_paper == m, n_first == m, t, q_m, u_m, velocity, cos_sin)
        return velocity
    idx = np.arange(n) if whole else np.asarray(rows)
    t = np.broadcast_to(t, (m,))
    for is_first in (False, True):
        for is_paper in (True, False):
            sel = np.flatnonzero((first == is_first) & (paper == is_paper))
            if len(sel) == 0:
                continue
            r = _Rows.of(bank, idx[sel])
            v = np.empty((len(sel), 3))
            cs = None if cos_sin is None else (cos_sin[0][sel], cos_sin[1][sel])
            _advance(bank, r, is_paper, is_first, t[sel], q_m[sel], u_m[sel], v, cs)
            r.store(bank, idx[sel])
            velocity[sel] = v
    return velocity
