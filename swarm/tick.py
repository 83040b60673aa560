"""The one discrete-time semantics of the project, followed by the simulator and by every agent.

Time is the swarm's own: tick k is at t_k = k * dt (``tick_time``), the same number in every process.
At tick k each robot, in this order:

1. reads its body's measured pose q_k (``Body.read_pose``; measurement noise is added there);
2. feeds the parent samples it has received since its last tick, ordered by the parent's timestamp,
   to its observer of the parent and stores (pose, estimated velocity) in its delay buffer
   (``ingest_one_parent_sample``).  A sample is what the parent published at the end of its own tick:
   (t_j, q_j, u_j).  In the simulator and in a lockstep run exactly the parent's samples up to tick k-1
   are there; in real time whatever has arrived;
3. computes its target (``one_robot_target``): the root reads the reference (5) at t_k; a follower reads its
   buffer at t_k - T (interpolated: linearly between samples one tick apart, by a Hermite cubic across a
   hole in them; or predicted past the newest sample);
4. computes its input (``one_robot_input``): error (8)/(21), body frame (9), law (11)-(12)/(22)-(23),
   then the optional saturation.  A follower replaces it by its fail-safe, braking from its last input to
   a stop along its arc (``braking_input``, ``agents.controller``), while its target is not trustworthy
   (a hole in the parent's history longer than the robot may bridge: "stale"; the parent gone: "lost") or
   while it holds for its parent ("hold": the parent's newest sample says it brakes, or it stands still in
   the follower's way).  Once it tracks again after any such stop it may not reverse: its nu is clipped
   at >= 0 (``forward_only``) until it is back on track (``on_track``: |(e1, e2)| < delta and |e3| < pi/2),
   then the plain law again; its children follow its past path, so they are behind it, and backing is the
   one motion that drives it into a child holding there.  None of this happens in a fault-free run (it never
   stops), so the simulator has no such step;
5. records the row of ``trajectory.csv`` for t_k;
6. applies the input to its body for one tick (``Body.apply``: the exact arc of (1));
7. publishes (k, t_k, q_k, u_k) and whether it brakes by step 4's fail-safe (``PoseMessage.braking``);
   a child learns it with the sample, at its next tick (step 2), and holds from then on (step 4), so a
   braking robot stops the chain below it one tick per generation.
   A lockstep robot may hold its samples back and publish up to ``messages.BATCH_MAX`` ticks in one message
   (before it waits for anything); its child takes the message apart into each tick's (``batch_ticks``), so
   step 2 sees the same samples in the same order.

Because a follower reads t_k - T with T >= dt, the one-tick lag of step 2 never reaches the newest
sample in a fault-free run: the delayed target is always an interpolation.

The functions named here are an agent's, on one robot's numbers; the simulator (``swarm.sim._run_ticks``)
runs the same steps for every robot in one kernel over the same laws (``swarm.jit``), and both give the same
numbers to the bit: ``benchmarks/sim_speed.py``'s scalar loop, built on the one-robot functions, checks it
against the simulator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import overload

import numpy as np

from swarm.batch import float_column, float_rows
from swarm.control import LawGains, body_frame_of, clip_of, error_of, law_of
from swarm.delay_buffer import Sample
from swarm.jit import inlined_law, kernel, law, sin_cos
from swarm.observer import OBSERVER_KINDS, ObserverBank, OneObserver, observe_one
from swarm.reference import Reference, reference_state
from swarm.scenario import RobotSpec
from swarm.types import Array, BoolArray, IntArray


@overload
def tick_time(k: int, dt: float) -> float: ...


@overload
def tick_time(k: IntArray, dt: float) -> Array: ...


def tick_time(k: int | IntArray, dt: float) -> float | Array:
    """t_k = k dt: every process computes tick times by this one product, so they agree to the bit.

    A Python int and an int64 array both go to a double exactly (|k| < 2^53) before the one rounded product, so
    an agent's tick (an int, with no numpy call: it runs on a just-woken processor) and the simulator's array of
    ticks give the same numbers."""
    if isinstance(k, int):
        return k * dt
    return np.asarray(k, dtype=np.float64) * dt


@dataclass(frozen=True)
class BatchParams:
    """Per-robot constants of a batch of robots (all robots in the simulator, one in an agent)."""

    gains: LawGains
    v_max: Array
    omega_max: Array
    delay: Array
    is_root: BoolArray

    @classmethod
    def of(cls, robots: Sequence[RobotSpec]) -> BatchParams:
        n = len(robots)
        return cls(
            gains=LawGains(
                k=np.asfortranarray(float_rows((r.gains for r in robots), n, 3)),
                kappa=float_column((r.kappa for r in robots), n),
                alpha=float_column((r.alpha for r in robots), n),
            ),
            v_max=float_column((r.v_max for r in robots), n),
            omega_max=float_column((r.omega_max for r in robots), n),
            delay=float_column((r.delay for r in robots), n),
            is_root=np.fromiter((r.parent is None for r in robots), dtype=np.bool_, count=n),
        )

    @cached_property
    def one(self) -> tuple[float, float, float, float, float, float, float]:
        """The only robot's (k1, k2, k3, kappa, alpha, v_max, omega_max) as numbers (an agent's batch of one)."""
        if len(self.is_root) != 1:
            raise ValueError(f"a batch of {len(self.is_root)} robots has no one robot's numbers")
        g = self.gains
        ((k1, k2, k3),), (kappa,), (alpha,) = g.k.tolist(), g.kappa.tolist(), g.alpha.tolist()
        (v_max,), (omega_max,) = self.v_max.tolist(), self.omega_max.tolist()
        return k1, k2, k3, kappa, alpha, v_max, omega_max

def observer_bank(followers: Sequence[RobotSpec], dt: float) -> ObserverBank:
    """The observers that the given followers run of their parents."""
    specs = [r.observer for r in followers]
    if any(s is None for s in specs):
        raise ValueError("every follower needs an observer")
    n = len(specs)
    return ObserverBank.create(
        kind=np.fromiter((OBSERVER_KINDS[s.type] for s in specs if s), dtype=np.int64, count=n),
        lam1=float_rows((s.lambda1 for s in specs if s), n, 3),
        lam2=float_rows((s.lambda2 for s in specs if s), n, 3),
        initial_error=float_rows((s.initial_error for s in specs if s), n, 3),
        h_max=np.full(n, dt),
    )


def one_observer(spec: RobotSpec, dt: float) -> OneObserver:
    """The observer that one follower (an agent) runs of its parent: ``observer_bank``'s, as numbers."""
    return OneObserver.of(observer_bank([spec], dt))


def ingest_one_parent_sample(
    obs: OneObserver, t: float, q: tuple[float, float, float], u: tuple[float, float]
) -> tuple[float, float, float, float, float, float]:
    """Step 2 for one robot (an agent): its parent's sample through its observer (``observe_one``); returns
    the buffer sample (pose, estimated velocity)."""
    v = observe_one(obs, t, q, u)
    return q[0], q[1], q[2], v[0], v[1], v[2]


@law
def follower_target(sample: Sample) -> tuple[float, float, float, float, float]:
    """From the delayed sample to the follower's target: q_parent(t - T), nu_rm and omega_rm of (22)-(23).

    nu_rm = sqrt(x^_m'(t - T)^2 + y^_m'(t - T)^2), omega_rm = theta^_m'(t - T) (errata 9).
    """
    vx, vy = sample[3], sample[4]
    return sample[0], sample[1], sample[2], math.sqrt(vx * vx + vy * vy), sample[5]


@inlined_law
def robot_input(
    q0: float, q1: float, q2: float, c: float, s: float, t0: float, t1: float, t2: float, nu_ref: float,
    omega_ref: float, k1: float, k2: float, k3: float, kappa: float, alpha: float, v_max: float, omega_max: float,
) -> tuple[float, float, float, float, float]:
    """Step 4 for one robot at pose q (c, s: cos and sin of its heading) with target (t0, t1, t2) moving with
    (nu_ref, omega_ref): error (8)/(21), body frame (9), law (11)-(12)/(22)-(23), then the saturation (the
    identity for infinite limits).  Returns (nu, omega, xi1, xi2, xi3)."""
    e0, e1, e2 = error_of(t0, t1, t2, q0, q1, q2)
    x0, x1, x2 = body_frame_of(c, s, e0, e1, e2)
    nu, om = law_of(x0, x1, x2, nu_ref, omega_ref, k1, k2, k3, kappa, alpha)
    return clip_of(nu, v_max), clip_of(om, omega_max), x0, x1, x2


@kernel
def _input_rows(
    q: Array, cs: Array, have_cs: bool, q_target: Array, nu_ref: Array, omega_ref: Array, k: Array, kappa: Array,
    alpha: Array, v_max: Array, omega_max: Array, u: Array, xi: Array,
) -> None:
    """``robot_input`` per row: step 4 as a kernel over arrays (the simulator's kernel calls the law itself; this
    one is where tests/test_jit.py checks the compiled law against the interpreted one)."""
    for i in range(q.shape[0]):
        s, c = (cs[i, 1], cs[i, 0]) if have_cs else sin_cos(q[i, 2])
        u[i, 0], u[i, 1], xi[i, 0], xi[i, 1], xi[i, 2] = robot_input(
            q[i, 0], q[i, 1], q[i, 2], c, s, q_target[i, 0], q_target[i, 1], q_target[i, 2], nu_ref[i],
            omega_ref[i], k[i, 0], k[i, 1], k[i, 2], kappa[i], alpha[i], v_max[i], omega_max[i],
        )


def one_robot_target(
    reference: Reference, t: float, delayed: Sample | None
) -> tuple[float, float, float, float, float]:
    """Step 3 for one robot (an agent): (x, y, theta, nu, omega) of its target; the reference at t for the root
    (``delayed`` None), ``follower_target`` of its buffer's read at t - T for a follower."""
    if delayed is None:
        r = reference_state(reference, t)
        x, y, th = r.q.tolist()
        return x, y, th, float(r.nu), float(r.omega)
    return follower_target(delayed)


def one_robot_input(
    params: BatchParams, q: tuple[float, float, float], target: tuple[float, float, float, float, float]
) -> tuple[tuple[float, float], tuple[float, float, float]]:
    """Step 4 for the one robot of ``params`` (an agent): ``robot_input`` on its numbers at measured pose q, for
    the target of ``one_robot_target``.  Returns the input (nu, omega) and xi."""
    k1, k2, k3, kappa, alpha, v_max, omega_max = params.one
    s, c = sin_cos(q[2])
    nu, om, x0, x1, x2 = robot_input(q[0], q[1], q[2], c, s, target[0], target[1],
                                     target[2], target[3], target[4], k1, k2, k3, kappa, alpha, v_max, omega_max)
    return (nu, om), (x0, x1, x2)
