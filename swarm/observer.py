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

from dataclasses import dataclass

import numpy as np

from swarm.angles import wrap_angle
from swarm.types import Array, BoolArray, IntArray
from swarm.unicycle import unicycle_displacement, unicycle_velocity

PAPER = 0
POSITION = 1
OBSERVER_KINDS = {"paper": PAPER, "position": POSITION}
DEFAULT_GAINS = {"paper": (2.0, 1.0), "position": (10.0, 50.0)}


def observation_error(q_hat: Array, q: Array) -> Array:
    """q~ = q^ - q with the heading part wrapped, eq. (18)."""
    d = q_hat - q
    return np.concatenate((d[..., :2], wrap_angle(d[..., 2])[..., None]), axis=-1)


def paper_observer_rate(q_m: Array, u_m: Array, q_tilde: Array, sigma: Array, lam1: Array, lam2: Array) -> Array:
    """q^' = G_m(q_m) nu_m - L1 q~ - L2 sigma, eq. (16): the observer's estimate of the parent's velocity."""
    return unicycle_velocity(q_m, u_m) - lam1 * q_tilde - lam2 * sigma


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

    @classmethod
    def create(cls, kind: IntArray, lam1: Array, lam2: Array, initial_error: Array, h_max: Array) -> ObserverBank:
        n = len(kind)
        nan3 = np.full((n, 3), np.nan)
        return cls(
            kind=np.asarray(kind, dtype=np.int64),
            lam1=np.asarray(lam1, dtype=np.float64).reshape(n, 3),
            lam2=np.asarray(lam2, dtype=np.float64).reshape(n, 3),
            initial_error=np.asarray(initial_error, dtype=np.float64).reshape(n, 3),
            h_max=np.asarray(h_max, dtype=np.float64).reshape(n),
            q_hat=np.zeros((n, 3)),
            aux=np.zeros((n, 3)),
            q_tilde=nan3.copy(),
            t_last=np.full(n, np.nan),
            q_last=nan3.copy(),
            u_last=np.zeros((n, 2)),
        )


def observe(bank: ObserverBank, rows: IntArray, t: Array, q_m: Array, u_m: Array) -> Array:
    """Feed one new parent sample (t, q_m, u_m) to the observers ``rows`` and return their velocity estimates.

    A sample must be newer than the row's last one (the caller orders samples by the parent's time).
    Returns (len(rows), 3): the estimated parent velocity (x', y', theta') at time t.
    """
    first: BoolArray = np.isnan(bank.t_last[rows])
    lam1, lam2, kind = bank.lam1[rows], bank.lam2[rows], bank.kind[rows]
    q_hat, aux = bank.q_hat[rows], bank.aux[rows]
    is_paper = (kind == PAPER)[:, None]

    if not np.all(first):
        gap = np.where(first, 0.0, t - bank.t_last[rows])
        h = np.minimum(gap, bank.h_max[rows])[:, None]
        q_prev, u_prev = bank.q_last[rows], bank.u_last[rows]
        qt_prev = np.where(first[:, None], 0.0, bank.q_tilde[rows])
        model = np.where(is_paper, unicycle_displacement(np.nan_to_num(q_prev), u_prev, gap), gap[:, None] * aux)
        corr_paper = -lam1 * qt_prev - lam2 * aux
        q_next = q_hat + model + h * np.where(is_paper, corr_paper, -lam1 * qt_prev)
        aux_next = aux + h * np.where(is_paper, qt_prev, -lam2 * qt_prev)
        q_hat = np.where(first[:, None], q_hat, q_next)
        aux = np.where(first[:, None], aux, aux_next)

    q_hat = np.where(first[:, None], q_m + bank.initial_error[rows], q_hat)
    aux = np.where(first[:, None], 0.0, aux)
    q_tilde = observation_error(q_hat, q_m)
    velocity = np.where(is_paper, paper_observer_rate(q_m, u_m, q_tilde, aux, lam1, lam2), aux)

    bank.q_hat[rows], bank.aux[rows], bank.q_tilde[rows] = q_hat, aux, q_tilde
    bank.t_last[rows], bank.q_last[rows], bank.u_last[rows] = t, q_m, u_m
    return np.asarray(velocity, dtype=np.float64)
