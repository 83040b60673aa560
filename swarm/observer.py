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

import math
from dataclasses import dataclass

import numpy as np

from swarm.angles import wrap
from swarm.batch import as_rows, deliver
from swarm.jit import inlined_law, kernel, law, sin_cos
from swarm.types import Array, IntArray, Vec3
from swarm.unicycle import arc, unicycle_velocity, velocity

PAPER = 0
POSITION = 1
OBSERVER_KINDS = {"paper": PAPER, "position": POSITION}
DEFAULT_GAINS = {"paper": (2.0, 1.0), "position": (10.0, 50.0)}


@law
def observation_error_of(q_hat: Vec3, q_m: Vec3) -> Vec3:
    """q~ = q^ - q with the heading part wrapped, eq. (18)."""
    return q_hat[0] - q_m[0], q_hat[1] - q_m[1], wrap(q_hat[2] - q_m[2])


@kernel
def _observation_error_rows(q_hat: Array, q: Array, out: Array) -> None:
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = observation_error_of((q_hat[i, 0], q_hat[i, 1], q_hat[i, 2]),
                                                               (q[i, 0], q[i, 1], q[i, 2]))


def observation_error(q_hat: Array, q: Array, out: Array | None = None) -> Array:
    """``observation_error_of`` per row of (..., 3) arrays (broadcast).  ``out`` may be q_hat or q itself."""
    batch, (qh, qs) = as_rows((3, 3), q_hat, q)
    res = np.empty(qs.shape)
    _observation_error_rows(qh, qs, res)
    return deliver(res, batch, out)


def paper_observer_rate(
    q_m: Array,
    u_m: Array,
    q_tilde: Array,
    sigma: Array,
    lam1: Array,
    lam2: Array,
    out: Array | None = None,
    cos_sin: tuple[Array, Array] | None = None,
) -> Array:
    """q^' = G_m(q_m) nu_m - L1 q~ - L2 sigma, eq. (16): the observer's estimate of the parent's velocity, per row
    (``paper_rate``).  ``cos_sin``: cos and sin of q_m's heading when the caller already has them."""
    g = unicycle_velocity(q_m, u_m, cos_sin=cos_sin)
    batch, (gs, qt, sg, l1, l2) = as_rows((3, 3, 3, 3, 3), g, q_tilde, sigma, lam1, lam2)
    res = np.empty(gs.shape)
    _paper_rate_rows(gs, qt, sg, l1, l2, res)
    return deliver(res, batch, out)


@law
def paper_rate(g: float, q_tilde: float, sigma: float, lam1: float, lam2: float) -> float:
    """One coordinate of q^' = G_m(q_m) nu_m - L1 q~ - L2 sigma, eq. (16), with g that coordinate of G_m nu_m."""
    return g - lam1 * q_tilde - lam2 * sigma


@kernel
def _paper_rate_rows(g: Array, qt: Array, sg: Array, l1: Array, l2: Array, out: Array) -> None:
    for i in range(g.shape[0]):
        for a in range(3):
            out[i, a] = paper_rate(g[i, a], qt[i, a], sg[i, a], l1[i, a], l2[i, a])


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
    cs_last: Array  # (N, 2): cos and sin of the last sample's heading (its arc starts there)
    u_last: Array  # (N, 2)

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
            cs_last=np.zeros((n, 2), order="F"),
            u_last=np.zeros((n, 2), order="F"),
        )


@inlined_law
def observer_update(
    paper: bool, t: float, t_last: float, q_hat: Vec3, aux: Vec3, q_tilde: Vec3, cs_last: tuple[float, float],
    u_last: tuple[float, float], lam1: Vec3, lam2: Vec3, initial_error: Vec3, h_max: float,
    q_m: Vec3, u_m: tuple[float, float], c: float, s: float,
) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """One parent sample (t, q_m, u_m) through one observer; c, s: cos and sin of q_m's heading.  Returns the new
    (q^, aux, q~) and the velocity estimate.  ``t_last``, ``cs_last`` (cos and sin of its heading), ``u_last``:
    the observer's previous sample (t_last NaN: none yet).

    The discretisation of the module docstring: the first sample sets q^ = q_m + initial error, aux = 0; a later
    one, ``gap`` after the last, moves q^ by the model term (paper: the exact arc of the last sample's pose under
    its input over the gap; position: v^ gap) and then by h = min(gap, h_max) times the correction (paper:
    -(L1 q~ + L2 sigma), sigma += h q~; position: -L1 q~, v^ -= h L2 q~).  Then q~ = q^ - q_m (18), and the
    velocity estimate: q^' of (16) for paper, v^ for position.
    """
    m0, m1, m2 = q_m
    if math.isnan(t_last):
        qh = (m0 + initial_error[0], m1 + initial_error[1], m2 + initial_error[2])
        ax = (0.0, 0.0, 0.0)
    else:
        gap = t - t_last
        h = h_max if h_max < gap else gap
        if paper:
            d0, d1, d2 = arc(cs_last[0], cs_last[1], u_last[0], u_last[1], gap)
            a0 = _paper_axis(q_hat[0], aux[0], q_tilde[0], lam1[0], lam2[0], d0, h)
            a1 = _paper_axis(q_hat[1], aux[1], q_tilde[1], lam1[1], lam2[1], d1, h)
            a2 = _paper_axis(q_hat[2], aux[2], q_tilde[2], lam1[2], lam2[2], d2, h)
        else:
            a0 = _position_axis(q_hat[0], aux[0], q_tilde[0], lam1[0], lam2[0], gap, h)
            a1 = _position_axis(q_hat[1], aux[1], q_tilde[1], lam1[1], lam2[1], gap, h)
            a2 = _position_axis(q_hat[2], aux[2], q_tilde[2], lam1[2], lam2[2], gap, h)
        qh = (a0[0], a1[0], a2[0])
        ax = (a0[1], a1[1], a2[1])
    qt = observation_error_of(qh, q_m)
    if paper:
        g0, g1, g2 = velocity(u_m[0], u_m[1], c, s)
        vel = (paper_rate(g0, qt[0], ax[0], lam1[0], lam2[0]), paper_rate(g1, qt[1], ax[1], lam1[1], lam2[1]),
               paper_rate(g2, qt[2], ax[2], lam1[2], lam2[2]))
    else:
        vel = ax
    return qh, ax, qt, vel


def correction_step_growth(kind: str, lam1: Vec3, lam2: Vec3, h: float) -> float:
    """The most one correction step of length h multiplies the observation error by, over the three axes, with
    the model term exact: the spectral radius of (q~, sigma) -> (q~ - h (L1 q~ + L2 sigma), sigma + h q~) for
    ``paper``, eq. (16)-(17) as ``_paper_axis`` steps it, and of (q~, v~) -> (q~ + h v~ - h L1 q~, v~ - h L2 q~)
    for ``position``.  At 1 or more the discretised observer diverges however exact its samples: the tick is too
    long for the gains (the continuous observer converges for any positive gains)."""
    worst = 0.0
    for l1, l2 in zip(lam1, lam2, strict=True):
        if kind == "paper":
            m = np.array([[1.0 - h * l1, -h * l2], [h, 1.0]])
        else:
            m = np.array([[1.0 - h * l1, h], [-h * l2, 1.0]])
        worst = max(worst, float(np.max(np.abs(np.linalg.eigvals(m)))))
    return worst


@law
def _paper_axis(
    q_hat: float, sigma: float, q_tilde: float, lam1: float, lam2: float, model: float, h: float
) -> tuple[float, float]:
    """One axis of a paper (16)-(17) step: (q^ + model) - h (L1 q~ + L2 sigma), and sigma + h q~."""
    return (q_hat + model) - h * (lam1 * q_tilde + lam2 * sigma), sigma + h * q_tilde


@law
def _position_axis(
    q_hat: float, v_hat: float, q_tilde: float, lam1: float, lam2: float, gap: float, h: float
) -> tuple[float, float]:
    """One axis of a position-observer step: (q^ + v^ gap) - h L1 q~, and v^ - h L2 q~."""
    return (q_hat + gap * v_hat) - h * (lam1 * q_tilde), v_hat - h * (lam2 * q_tilde)


@kernel
def _observe_rows(
    kind: IntArray, lam1: Array, lam2: Array, initial_error: Array, h_max: Array, q_hat: Array, aux: Array,
    q_tilde: Array, t_last: Array, cs_last: Array, u_last: Array,
    rows: IntArray, t: Array, q_m: Array, u_m: Array, cs: Array, have_cs: bool, vel: Array,
) -> None:
    """``observer_update`` for bank row rows[j] with sample j, in order: the bank's rows read and written back."""
    for j in range(rows.shape[0]):
        i = rows[j]
        th = q_m[j, 2]
        s, c = (cs[j, 1], cs[j, 0]) if have_cs else sin_cos(th)
        qh, ax, qt, v = observer_update(
            kind[i] == PAPER, t[j], t_last[i], (q_hat[i, 0], q_hat[i, 1], q_hat[i, 2]),
            (aux[i, 0], aux[i, 1], aux[i, 2]), (q_tilde[i, 0], q_tilde[i, 1], q_tilde[i, 2]),
            (cs_last[i, 0], cs_last[i, 1]),
            (u_last[i, 0], u_last[i, 1]), (lam1[i, 0], lam1[i, 1], lam1[i, 2]), (lam2[i, 0], lam2[i, 1], lam2[i, 2]),
            (initial_error[i, 0], initial_error[i, 1], initial_error[i, 2]), h_max[i],
            (q_m[j, 0], q_m[j, 1], th), (u_m[j, 0], u_m[j, 1]), c, s)
        q_hat[i, 0], q_hat[i, 1], q_hat[i, 2] = qh
        aux[i, 0], aux[i, 1], aux[i, 2] = ax
        q_tilde[i, 0], q_tilde[i, 1], q_tilde[i, 2] = qt
        vel[j, 0], vel[j, 1], vel[j, 2] = v
        t_last[i] = t[j]
        cs_last[i, 0], cs_last[i, 1] = c, s
        u_last[i, 0], u_last[i, 1] = u_m[j, 0], u_m[j, 1]


def _vec3(a: Array) -> Vec3:
    x, y, z = a.tolist()
    return x, y, z


@dataclass(slots=True)
class OneObserver:
    """One observer (an agent's) held as Python numbers: a bank row's parameters and state without the arrays, as
    it is stepped for every sample a robot receives (``observe_one``).  Its fields are the bank's, for one row;
    made from a bank (``of``), so that the initial state has one source, ``ObserverBank.create``."""

    paper: bool
    lam1: Vec3
    lam2: Vec3
    initial_error: Vec3
    h_max: float
    q_hat: Vec3
    aux: Vec3
    q_tilde: Vec3  # NaN before the first sample
    t_last: float  # NaN before the first sample
    cs_last: tuple[float, float]
    u_last: tuple[float, float]

    @classmethod
    def of(cls, bank: ObserverBank, row: int = 0) -> OneObserver:
        """The observer of a bank's row, its state included (the same doubles)."""
        (cl, sl), (u0, u1) = bank.cs_last[row].tolist(), bank.u_last[row].tolist()
        return cls(paper=int(bank.kind[row]) == PAPER, lam1=_vec3(bank.lam1[row]), lam2=_vec3(bank.lam2[row]),
                   initial_error=_vec3(bank.initial_error[row]), h_max=float(bank.h_max[row]),
                   q_hat=_vec3(bank.q_hat[row]), aux=_vec3(bank.aux[row]), q_tilde=_vec3(bank.q_tilde[row]),
                   t_last=float(bank.t_last[row]), cs_last=(cl, sl), u_last=(u0, u1))


def observe_one(obs: OneObserver, t: float, q_m: Vec3, u_m: tuple[float, float]) -> Vec3:
    """``observer_update`` of one observer (an agent's) for one parent sample given as numbers; returns the
    velocity estimate.  The same numbers as ``observe`` on a bank's row (tests/test_observer.py)."""
    o = obs
    s, c = sin_cos(q_m[2])
    qh, ax, qt, v = observer_update(o.paper, t, o.t_last, o.q_hat, o.aux, o.q_tilde, o.cs_last, o.u_last, o.lam1,
                                    o.lam2, o.initial_error, o.h_max, q_m, u_m, c, s)
    o.q_hat, o.aux, o.q_tilde = qh, ax, qt
    o.t_last, o.cs_last, o.u_last = t, (c, s), u_m
    return v


def observe(
    bank: ObserverBank,
    rows: IntArray | slice,
    t: Array,
    q_m: Array,
    u_m: Array,
    out: Array | None = None,
    cos_sin: tuple[Array, Array] | None = None,
) -> Array:
    """Feed one new parent sample (t, q_m, u_m) to the observers ``rows`` and return their velocity estimates
    (``observer_update`` on each row in turn).

    A sample must be newer than the row's last one (the caller orders samples by the parent's time).
    Returns (len(rows), 3): the estimated parent velocity (x', y', theta') at time t, into ``out`` if given.
    ``rows`` may be a slice (``slice(None)``: every row, in order).  ``cos_sin``: cos and sin of q_m's heading
    when the caller already has them (the same numbers).
    """
    n = len(bank.kind)
    idx = np.arange(n)[rows] if isinstance(rows, slice) else np.asarray(rows, dtype=np.int64)
    m = len(idx)
    tt = np.ascontiguousarray(np.broadcast_to(np.asarray(t, dtype=np.float64), (m,)))
    qs = np.ascontiguousarray(np.asarray(q_m, dtype=np.float64).reshape(m, 3))
    us = np.ascontiguousarray(np.asarray(u_m, dtype=np.float64).reshape(m, 2))
    cs = np.empty((m, 2)) if cos_sin is None else np.column_stack((cos_sin[0], cos_sin[1])).reshape(m, 2)
    vel = np.empty((m, 3))
    b = bank
    _observe_rows(b.kind, b.lam1, b.lam2, b.initial_error, b.h_max, b.q_hat, b.aux, b.q_tilde, b.t_last, b.cs_last,
                  b.u_last, idx, tt, qs, us, cs, cos_sin is not None, vel)
    if out is None:
        return vel
    out[...] = vel
    return out
