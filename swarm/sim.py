"""The single-process reference simulator: every robot of a scenario stepped together, vectorised over
robots, following the semantics of :mod:`swarm.tick` exactly as the distributed agents do."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from swarm.body import measured_pose, noise_scale
from swarm.delay_buffer import GridHistory
from swarm.record import FIELDS, Records
from swarm.scenario import Scenario
from swarm.tick import BatchParams, control_inputs, ingest_parent_sample, observer_bank, targets, tick_time
from swarm.unicycle import unicycle_step

Progress = Callable[[int, int], None]


def simulate(sc: Scenario, record_every: int = 1, progress: Progress | None = None) -> Records:
    """Run the scenario for ``sc.ticks`` ticks; record every ``record_every``-th tick (0: record nothing).

    ``progress(done, total)`` is called about a hundred times during the run.
    """
    robots = sc.robots
    n, ticks, dt = len(robots), sc.ticks, sc.dt
    params = BatchParams.of(robots)
    parent = sc.tree.parent
    follow = np.flatnonzero(parent >= 0)
    of_parent = parent[follow]
    rows = np.arange(len(follow))
    bank = observer_bank([robots[i] for i in follow], dt)
    times = tick_time(np.arange(ticks + 1), dt)
    q = np.array([r.pose for r in robots], dtype=np.float64)
    max_delay = float(params.delay.max()) if len(follow) else 0.0
    history = GridHistory(q[of_parent], capacity=math.ceil(max_delay / dt) + 3, times=times)
    follower_delay = params.delay[follow]

    noisy = [i for i, r in enumerate(robots) if r.noise is not None]
    rngs = [np.random.default_rng(robots[i].noise.seed) for i in noisy]  # type: ignore[union-attr]
    scales = np.array([noise_scale(robots[i].noise) for i in noisy]).reshape(-1, 3)

    n_rec = 0 if record_every <= 0 else (ticks + record_every - 1) // record_every
    rec_t = np.empty(n_rec)
    rec = np.full((n_rec, n, len(FIELDS)), np.nan)
    pub_q = pub_u = None
    report_every = max(1, ticks // 100)

    for k in range(ticks):
        t = times[k]
        q_meas = q.copy()
        if noisy:
            z = np.stack([g.standard_normal(3) for g in rngs])
            q_meas[noisy] = measured_pose(q[noisy], scales, z)
        if pub_q is not None and pub_u is not None and len(follow):
            tj = np.full(len(follow), times[k - 1])
            history.push(ingest_parent_sample(bank, rows, tj, pub_q[of_parent], pub_u[of_parent]))
        delayed = history.read(t - follower_delay) if len(follow) else None
        q_t, nu, om = targets(params, sc.reference, float(t), delayed)
        u, xi = control_inputs(params, q_meas, q_t, nu, om)
        if n_rec and k % record_every == 0:
            r = k // record_every
            rec_t[r] = t
            rec[r, :, 0:3], rec[r, :, 3:5], rec[r, :, 5:8] = q_meas, u, xi
            rec[r, follow, 8:11] = bank.q_tilde
        q = unicycle_step(q, u, dt)
        pub_q, pub_u = q_meas, u
        if progress is not None and (k + 1) % report_every == 0:
            progress(k + 1, ticks)
    return Records(t=rec_t, values=rec, ids=sc.tree.ids)
