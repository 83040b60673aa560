"""The single-process reference simulator: every robot of a scenario stepped together, vectorised over
robots, following the semantics of :mod:`swarm.tick` exactly as the distributed agents do.

Only the bookkeeping here is the simulator's own: every law is the shared function of the core, called
once per tick on all robots with preallocated buffers (``out=``), so that a tick allocates nothing
large.  The buffers are in column order (each coordinate of all robots contiguous), as the laws work
coordinate by coordinate.  Numbers that two steps of a tick share are computed once: cos and sin of the
measured headings serve the body-frame error (9) and, one tick later, the children's observers (16);
the reference (5) is evaluated for many ticks at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from swarm.body import measured_pose, noise_scale
from swarm.delay_buffer import GridHistory
from swarm.record import FIELDS, Records
from swarm.reference import Circle, Lissajous, Reference, ReferenceState, Waypoints, reference_state
from swarm.scenario import Scenario
from swarm.tick import BatchParams, control_inputs, ingest_parent_sample, observer_bank, targets, tick_time
from swarm.types import Array, IntArray
from swarm.unicycle import unicycle_step

Progress = Callable[[int, int], None]

# References whose flat outputs are elementwise in t: evaluated for this many ticks at a time, with the
# same numbers as tick by tick.
_VECTOR_REFERENCES = (Lissajous, Circle, Waypoints)
_REFERENCE_CHUNK = 4096


def _selector(idx: IntArray) -> slice | IntArray:
    """idx as a slice when it is a run of consecutive indices (rows become views), else idx itself."""
    if len(idx) and idx[-1] - idx[0] + 1 == len(idx) and bool(np.all(np.diff(idx) == 1)):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


class _ReferenceTable:
    """reference_state at the tick times, computed a chunk of ticks at a time."""

    def __init__(self, ref: Reference, times: Array) -> None:
        self.ref, self.times, self.start = ref, times, -1
        self.state: ReferenceState | None = None

    def at(self, k: int) -> ReferenceState:
        i = k - self.start
        if self.state is None or not 0 <= i < len(self.state.nu):
            self.start, i = k, 0
            self.state = reference_state(self.ref, self.times[k : k + _REFERENCE_CHUNK])
        s = self.state
        return ReferenceState(q=s.q[i], nu=s.nu[i], omega=s.omega[i])


def simulate(sc: Scenario, record_every: int = 1, progress: Progress | None = None) -> Records:
    """Run the scenario for ``sc.ticks`` ticks; record every ``record_every``-th tick (0: record nothing).

    ``progress(done, total)`` is called about a hundred times during the run.
    """
    robots = sc.robots
    n, ticks, dt = len(robots), sc.ticks, sc.dt
    params = BatchParams.of(robots)
    parent = sc.tree.parent
    follow = np.flatnonzero(parent >= 0)
    nf = len(follow)
    of_parent = parent[follow]
    fsel, psel = _selector(follow), _selector(of_parent)
    bank = observer_bank([robots[i] for i in follow], dt)
    times = tick_time(np.arange(ticks + 1), dt)
    max_delay = float(params.delay.max()) if nf else 0.0
    poses = np.array([r.pose for r in robots], dtype=np.float64).reshape(n, 3)
    history = GridHistory(poses[of_parent], capacity=math.ceil(max_delay / dt) + 3, times=times)
    follower_delay = params.delay[follow]
    # One query time t - T for every follower (generated formations): whole-slot reads of the history.
    uniform_delay = nf > 0 and bool(np.all(follower_delay == follower_delay[0]))
    ref_table = _ReferenceTable(sc.reference, times) if type(sc.reference) in _VECTOR_REFERENCES else None

    noisy = [i for i, r in enumerate(robots) if r.noise is not None]
    rngs = [np.random.default_rng(robots[i].noise.seed) for i in noisy]  # type: ignore[union-attr]
    scales = np.array([noise_scale(robots[i].noise) for i in noisy]).reshape(-1, 3)

    def buf(*shape: int) -> Array:
        return np.zeros(shape, order="F")

    # Double buffers: what a tick publishes (measured pose, input) is read by the children's observers in
    # the next tick, while that tick writes the other buffer.
    q_true, q_next = np.asfortranarray(poses), buf(n, 3)
    q_meas_bufs = (buf(n, 3), buf(n, 3)) if noisy else None
    u_bufs = (buf(n, 2), buf(n, 2))
    xi = buf(n, 3)
    target = buf(n, 6)  # per robot: q_target in 0:3, omega_ref in 5 (a follower's delayed sample in 0:6)
    nu_ref = buf(n)
    cos_th, sin_th = buf(n), buf(n)  # of the measured headings
    delayed_gather = None if isinstance(fsel, slice) else buf(nf, 6)
    parent_q = None if isinstance(psel, slice) else buf(nf, 3)
    parent_u = None if isinstance(psel, slice) else buf(nf, 2)
    parent_cs = None if isinstance(psel, slice) else (buf(nf), buf(nf))

    n_rec = 0 if record_every <= 0 else (ticks + record_every - 1) // record_every
    rec_t = np.empty(n_rec)
    rec = np.full((n_rec, n, len(FIELDS)), np.nan)
    pub_q: Array | None = None
    pub_u: Array | None = None
    report_every = max(1, ticks // 100)

    for k in range(ticks):
        t = times[k]
        # 1. measured pose
        if q_meas_bufs is None:
            q_meas = q_true
        else:
            q_meas = q_meas_bufs[k % 2]
            q_meas[...] = q_true
            z = np.stack([g.standard_normal(3) for g in rngs])
            q_meas[noisy] = measured_pose(q_true[noisy], scales, z)
        # 2. the parents' samples of tick k-1 through the observers, into the history
        if pub_q is not None and pub_u is not None and nf:
            if isinstance(psel, slice):
                pq, pu, pcs = pub_q[psel], pub_u[psel], (cos_th[psel], sin_th[psel])
            else:
                assert parent_q is not None and parent_u is not None and parent_cs is not None
                pq, pu, pcs = parent_q, parent_u, parent_cs
                np.take(pub_q, psel, axis=0, out=pq)
                np.take(pub_u, psel, axis=0, out=pu)
                np.take(cos_th, psel, out=pcs[0])
                np.take(sin_th, psel, out=pcs[1])
            ingest_parent_sample(bank, slice(None), times[k - 1], pq, pu, out=history.next_slot(), cos_sin=pcs)
            history.push()
        # 3. targets: the root's reference, the followers' delayed samples
        delayed = None
        if nf:
            t_q = t - follower_delay[0] if uniform_delay else t - follower_delay
            delayed = history.read(t_q, out=target[fsel] if delayed_gather is None else delayed_gather)
        root_state = None if ref_table is None else ref_table.at(k)
        targets(params, sc.reference, float(t), delayed, out=(target[:, 0:3], nu_ref, target[:, 5]),
                root_state=root_state)
        # 4. inputs
        np.cos(q_meas[:, 2], out=cos_th)
        np.sin(q_meas[:, 2], out=sin_th)
        u, _ = control_inputs(params, q_meas, target[:, 0:3], nu_ref, target[:, 5], out=(u_bufs[k % 2], xi),
                              cos_sin=(cos_th, sin_th))
        # 5. record
        if n_rec and k % record_every == 0:
            r = k // record_every
            rec_t[r] = t
            rec[r, :, 0:3], rec[r, :, 3:5], rec[r, :, 5:8] = q_meas, u, xi
            rec[r, fsel, 8:11] = bank.q_tilde
        # 6. the bodies move; 7. publish
        unicycle_step(q_true, u, dt, out=q_next)
        q_true, q_next = q_next, q_true
        pub_q, pub_u = q_meas, u
        if progress is not None and (k + 1) % report_every == 0:
            progress(k + 1, ticks)
    return Records(t=rec_t, values=rec, ids=sc.tree.ids)
