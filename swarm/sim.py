"""The single-process reference simulator: every robot of a scenario stepped together, following the semantics
of :mod:`swarm.tick` exactly as the distributed agents do.

Only the bookkeeping here is the simulator's own: ``_run_ticks`` is one loop over ticks and, within a tick, over
robots, and every number in it is computed by the shared laws of the core (``robot_input``, ``observer_update``,
``grid_sample``, ``arc``, ...; ``swarm.jit``), the very functions an agent runs for itself.  With numba the loop is
compiled together with those laws (and its robots split over every core for large N); without, it runs
interpreted with the same numbers.  Numbers that two steps of a tick share are computed once: cos and sin of the
measured headings serve the body-frame error (9) and, one tick later, the children's observers (16); the
reference (5) is evaluated for many ticks at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from swarm.batch import float_rows
from swarm.body import measured, noise_scale
from swarm.delay_buffer import grid_index, grid_sample, resting_sample
from swarm.jit import kernel, prange, sin_cos
from swarm.observer import PAPER, observer_update
from swarm.record import FIELDS, Records
from swarm.reference import Circle, Lissajous, Waypoints, reference_state
from swarm.scenario import Scenario
from swarm.tick import BatchParams, follower_target, observer_bank, robot_input, tick_time
from swarm.types import Array, IntArray
from swarm.unicycle import arc

Progress = Callable[[int, int], None]

# References whose flat outputs are elementwise in t: evaluated for a chunk of ticks at a time, with the same
# numbers as tick by tick.
_VECTOR_REFERENCES = (Lissajous, Circle, Waypoints)
_CHUNK = 4096  # ticks per call of the kernel (the reference and the noise are prepared per chunk)
# Robot-steps per call at least: each call costs its own preparation and argument checks, and a progress report
# more often than every few milliseconds helps nobody.
_CHUNK_MIN_STEPS = 200_000
PARALLEL_FROM = 512  # robots from which a tick's robots are split over the cores


@kernel
def _run_ticks(
    k0: int, k1: int, dt: float, times: Array, parent: IntArray, fidx: IntArray,
    gains: Array, kappa: Array, alpha: Array, v_max: Array, omega_max: Array, delay_f: Array, uniform: bool,
    q_true: Array, q_meas: Array, u: Array, cs: Array, noise_row: IntArray, scales: Array, z: Array, ref: Array,
    kind: IntArray, lam1: Array, lam2: Array, initial_error: Array, h_max: Array, q_hat: Array, aux: Array,
    q_tilde: Array, t_last: Array, cs_last: Array, u_last: Array,
    ring: Array, initial: Array, hints: IntArray, too_old: IntArray,
    rec_t: Array, rec: Array, record_every: int, last_tick: int,
) -> None:
    """Ticks k0..k1-1 of the run, steps 1-7 of swarm.tick for every robot.

    q_meas, u, cs (cos, sin of the measured heading) are double buffers [k % 2]: what tick k publishes is read by
    the children's observers at tick k + 1, while that tick writes the other one.  A follower f's history is
    rows (j % capacity) * F + f of ``ring`` (its parent's sample of tick j).
    """
    n = q_true.shape[0]
    nf = delay_f.shape[0]
    cap = ring.shape[0] // max(nf, 1)
    hint = -1
    for k in range(k0, k1):
        t = times[k]
        cur = k % 2
        prv = 1 - cur
        r = k - k0
        count = k  # after step 2 the histories hold the parents' samples of ticks 0..k-1
        i_all = -1
        if uniform and nf > 0:
            i_all = grid_index(times, count, t - delay_f[0], hint)
            hint = i_all
        slot_prev = (k - 1) % cap if nf > 0 else 0
        slots_all = (i_all % cap, (i_all + 1) % cap) if nf > 0 else (0, 0)
        # Every record_every-th tick and the run's last (its final state, whatever record_every is)
        recording = record_every > 0 and (k % record_every == 0 or k == last_tick)
        row = k // record_every if recording and k % record_every == 0 else rec.shape[0] - 1
        for i in prange(n):
            # 1. measured pose
            nr = noise_row[i]
            for a in range(3):
                q_meas[cur, i, a] = q_true[i, a] if nr < 0 else measured(q_true[i, a], scales[nr, a], z[r, nr, a])
            th = q_meas[cur, i, 2]
            s, c = sin_cos(th)
            cs[cur, i, 0], cs[cur, i, 1] = c, s
            f = fidx[i]
            if f >= 0:
                # 2. the parent's sample of tick k-1 through the observer, into the history
                if k > 0:
                    p = parent[i]
                    qh, ax, qt, v = observer_update(
                        kind[f] == PAPER, times[k - 1], t_last[f], (q_hat[f, 0], q_hat[f, 1], q_hat[f, 2]),
                        (aux[f, 0], aux[f, 1], aux[f, 2]), (q_tilde[f, 0], q_tilde[f, 1], q_tilde[f, 2]),
                        (cs_last[f, 0], cs_last[f, 1]), (u_last[f, 0], u_last[f, 1]),
                        (lam1[f, 0], lam1[f, 1], lam1[f, 2]), (lam2[f, 0], lam2[f, 1], lam2[f, 2]),
                        (initial_error[f, 0], initial_error[f, 1], initial_error[f, 2]), h_max[f],
                        (q_meas[prv, p, 0], q_meas[prv, p, 1], q_meas[prv, p, 2]), (u[prv, p, 0], u[prv, p, 1]),
                        cs[prv, p, 0], cs[prv, p, 1])
                    q_hat[f, 0], q_hat[f, 1], q_hat[f, 2] = qh
                    aux[f, 0], aux[f, 1], aux[f, 2] = ax
                    q_tilde[f, 0], q_tilde[f, 1], q_tilde[f, 2] = qt
                    t_last[f] = times[k - 1]
                    m0, m1, m2 = q_meas[prv, p, 0], q_meas[prv, p, 1], q_meas[prv, p, 2]
                    cs_last[f, 0], cs_last[f, 1] = cs[prv, p, 0], cs[prv, p, 1]
                    u_last[f, 0], u_last[f, 1] = u[prv, p, 0], u[prv, p, 1]
                    slot = slot_prev * nf + f
                    ring[slot, 0], ring[slot, 1], ring[slot, 2] = m0, m1, m2
                    ring[slot, 3], ring[slot, 4], ring[slot, 5] = v
                # 3. the delayed target
                t_q = t - delay_f[f]
                if uniform:
                    ii, s_i, s_next = i_all, slots_all[0], slots_all[1]
                else:
                    ii = grid_index(times, count, t_q, hints[f])
                    hints[f] = ii
                    s_i, s_next = ii % cap, (ii + 1) % cap
                if 0 <= ii < count - cap + 1:
                    too_old[f] = 1
                ra, rb = s_i * nf + f, s_next * nf + f
                g0, g1, g2, nu_ref, om_ref = follower_target(grid_sample(
                    t_q, ii, count, times[ii] if ii >= 0 else 0.0,
                    (ring[ra, 0], ring[ra, 1], ring[ra, 2], ring[ra, 3], ring[ra, 4], ring[ra, 5]),
                    times[ii + 1] if 0 <= ii < count - 1 else 0.0,
                    (ring[rb, 0], ring[rb, 1], ring[rb, 2], ring[rb, 3], ring[rb, 4], ring[rb, 5]),
                    (initial[f, 0], initial[f, 1], initial[f, 2], initial[f, 3], initial[f, 4], initial[f, 5])))
            else:
                g0, g1, g2, nu_ref, om_ref = ref[r, 0], ref[r, 1], ref[r, 2], ref[r, 3], ref[r, 4]
            # 4. the input
            nu, om, x0, x1, x2 = robot_input(
                q_meas[cur, i, 0], q_meas[cur, i, 1], th, c, s, g0, g1, g2, nu_ref, om_ref,
                gains[i, 0], gains[i, 1], gains[i, 2], kappa[i], alpha[i], v_max[i], omega_max[i],
            )
            u[cur, i, 0], u[cur, i, 1] = nu, om
            # 5. record
            if recording:
                for a in range(3):
                    rec[row, i, a] = q_meas[cur, i, a]
                rec[row, i, 3], rec[row, i, 4] = nu, om
                rec[row, i, 5], rec[row, i, 6], rec[row, i, 7] = x0, x1, x2
                if f >= 0:
                    for a in range(3):
                        rec[row, i, 8 + a] = q_tilde[f, a]
            # 6. the body moves (7. its pose and input are published in the buffers [cur])
            if nr < 0:  # the true heading is the measured one
                d0, d1, d2 = arc(c, s, nu, om, dt)
            else:
                s_true, c_true = sin_cos(q_true[i, 2])
                d0, d1, d2 = arc(c_true, s_true, nu, om, dt)
            q_true[i, 0], q_true[i, 1], q_true[i, 2] = q_true[i, 0] + d0, q_true[i, 1] + d1, q_true[i, 2] + d2
        if recording:
            rec_t[row] = t


def recorded_ticks(ticks: int, record_every: int) -> int:
    """How many of ``ticks`` ticks a run records when it records every ``record_every``-th and the last (0: none)."""
    if record_every <= 0 or ticks <= 0:
        return 0
    return (ticks + record_every - 1) // record_every + (1 if (ticks - 1) % record_every else 0)


def ring_capacity(max_delay: float, dt: float) -> int:
    """Samples each follower's delay ring holds: its delay's ticks and room to interpolate across it."""
    return math.ceil(max_delay / dt) + 3


@dataclass(frozen=True)
class MemoryNeed:
    """Bytes a run and its summary hold at their peak, by what holds them."""

    records: int  # twice the records: the summary's derived columns and the file's rows of one tick beside them
    histories: int  # the followers' delay rings: delay / dt samples each
    times: int  # the tick times

    @property
    def total(self) -> int:
        return self.records + self.histories + self.times


def memory_needed(sc: Scenario, record_every: int) -> MemoryNeed:
    """What a run holds at its peak (measured 1.3 GiB for the 0.7 GiB of records of 1000 robots over the paper's
    80 s: about twice the records)."""
    n = len(sc.robots)
    followers = int(np.count_nonzero(sc.tree.parent >= 0))
    max_delay = max((r.delay for r in sc.robots if r.parent is not None), default=0.0)
    return MemoryNeed(records=2 * recorded_ticks(sc.ticks, record_every) * n * (len(FIELDS) + 1) * 8,
                      histories=ring_capacity(max_delay, sc.dt) * followers * 6 * 8, times=(sc.ticks + 1) * 8)


def simulate(sc: Scenario, record_every: int = 1, progress: Progress | None = None) -> Records:
    """Run the scenario for ``sc.ticks`` ticks; record every ``record_every``-th tick (0: record nothing).

    ``progress(done, total)`` is called about a hundred times during the run.
    """
    robots = sc.robots
    n, ticks, dt = len(robots), sc.ticks, sc.dt
    params = BatchParams.of(robots)
    parent = np.ascontiguousarray(sc.tree.parent, dtype=np.int64)
    follow = np.flatnonzero(parent >= 0)
    nf = len(follow)
    fidx = np.full(n, -1, dtype=np.int64)
    fidx[follow] = np.arange(nf)
    bank = observer_bank([robots[i] for i in follow], dt)
    times = np.ascontiguousarray(tick_time(np.arange(ticks + 1), dt))
    delay_f = np.ascontiguousarray(params.delay[follow])
    max_delay = float(delay_f.max()) if nf else 0.0
    # One query time t - T for every follower (generated formations): one index search per tick.
    uniform = nf > 0 and bool(np.all(delay_f == delay_f[0]))
    poses = float_rows((r.pose for r in robots), n, 3)
    capacity = ring_capacity(max_delay, dt)
    ring = np.zeros((capacity * nf, 6))
    initial = np.ascontiguousarray(resting_sample(poses[parent[follow]]).reshape(nf, 6))
    vector_ref = type(sc.reference) in _VECTOR_REFERENCES

    noisy = [i for i, r in enumerate(robots) if r.noise is not None]
    rngs = [np.random.default_rng(robots[i].noise.seed) for i in noisy]  # type: ignore[union-attr]
    scales = np.array([noise_scale(robots[i].noise) for i in noisy]).reshape(-1, 3)
    noise_row = np.full(n, -1, dtype=np.int64)
    noise_row[noisy] = np.arange(len(noisy))

    q_true = poses.copy()
    q_meas, u, cs = np.zeros((2, n, 3)), np.zeros((2, n, 2)), np.zeros((2, n, 2))
    hints = np.full(nf, -1, dtype=np.int64)
    too_old = np.zeros(nf, dtype=np.int64)
    n_rec = recorded_ticks(ticks, record_every)
    rec_t = np.empty(n_rec)
    rec = np.full((n_rec, n, len(FIELDS)), np.nan)
    g = params.gains
    const = (np.ascontiguousarray(g.k), g.kappa, g.alpha, params.v_max, params.omega_max)
    b = bank
    run = _run_ticks.parallel if n >= PARALLEL_FROM else _run_ticks
    chunk = max(1, min(_CHUNK, max(ticks // 100, -(-_CHUNK_MIN_STEPS // n))))
    for k0 in range(0, ticks, chunk):
        k1 = min(ticks, k0 + chunk)
        if vector_ref:
            rs = reference_state(sc.reference, times[k0:k1])
            ref = np.column_stack((rs.q, rs.nu, rs.omega))
        else:
            ref = np.array([[*r.q, r.nu, r.omega] for r in (reference_state(sc.reference, times[k])
                                                            for k in range(k0, k1))]).reshape(k1 - k0, 5)
        z = np.zeros((k1 - k0, len(noisy), 3))
        for j in range(k1 - k0):  # one standard-normal triple per robot and tick, as a body draws them
            for m, rng in enumerate(rngs):
                z[j, m] = rng.standard_normal(3)
        run(k0, k1, dt, times, parent, fidx, *const, delay_f, uniform, q_true, q_meas, u, cs, noise_row, scales, z,
            np.ascontiguousarray(ref, dtype=np.float64), b.kind, b.lam1, b.lam2, b.initial_error, b.h_max, b.q_hat,
            b.aux, b.q_tilde, b.t_last, b.cs_last, b.u_last, ring, initial, hints, too_old, rec_t, rec,
            record_every, ticks - 1)
        if too_old.any():
            raise ValueError("GridHistory read beyond its capacity")
        if progress is not None:
            progress(k1, ticks)
    return Records(t=rec_t, values=rec, ids=sc.tree.ids)
