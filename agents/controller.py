"""One robot's control loop over the core, free of Zenoh, clocks and files (those are in ``agents.node``).

It follows the tick of :mod:`swarm.tick` step by step with the one-robot functions there, which call the
same laws the simulator's kernel calls for all robots at once, on this robot's numbers.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from operator import itemgetter

import numpy as np

from swarm.body import Body
from swarm.control import braking_input, forward_only, on_track
from swarm.delay_buffer import DelayBuffer, InsertResult, ReadKind, Sample
from swarm.messages import PoseMessage
from swarm.scenario import Scenario
from swarm.tick import (
    BatchParams,
    ingest_one_parent_sample,
    one_observer,
    one_robot_input,
    one_robot_target,
    tick_time,
)
from swarm.types import Vec2, Vec3

NO_OBSERVATION: Vec3 = (math.nan, math.nan, math.nan)

BUFFER_MARGIN = 1.0  # s kept beyond T, so a read at t - T always finds the sample before it
STILL_SPEED = 1e-9  # m/s: a parent whose last input is slower stands still (braked: exactly 0); a tracking law
# passing through v = 0 is below this for a nanosecond, not at a tick
HOLD_MARGIN = 0.02  # m kept beyond 2 delta when stopping behind a parent that stands still
BRIDGE_LIMIT = 2.0  # s: a hole in the parent's history with samples after it is bridged by interpolation up to this
# long (on the paper's paths the Hermite cubic across 2 s stays within about 1 cm of the arc, the chord within 7 cm);
# stale_timeout bounds prediction only


@dataclass(frozen=True)
class TickOutput:
    """What one tick produced: the record row's numbers and the message to publish."""

    k: int
    t: float
    # Python floats, not arrays: each numpy call costs a processor just woken for its tick ~40 us (see
    # docs/performance.md), and every consumer (record row, pose message, history) wants floats.
    q: Vec3  # measured pose
    u: Vec2  # applied input
    xi: Vec3  # tracking error in the body frame
    target: Vec3
    obs: Vec3 | None  # observer error of the parent, None for the root (NaN before the first sample)
    read: ReadKind | None  # how the delayed target was obtained (None for the root)
    # ok | stale (parent's history has a hole: braking) | lost (parent gone: braking) |
    # hold (the parent says it brakes, or stands still within this robot's braking distance beyond 2 delta:
    # braking).  Every mode but ok is published as the braking flag.
    mode: str = "ok"

    def row(self) -> list[float]:
        return [*self.q, *self.u, *self.xi, *(self.obs if self.obs is not None else NO_OBSERVATION)]

    def message(self, robot: str, wall: float, history: tuple[tuple[float, ...], ...] = (), n: int = 1) -> PoseMessage:
        """This tick's pose message; ``history``: the previous samples, newest first; ``n``: the ticks it publishes."""
        o = None if self.obs is None or any(map(math.isnan, self.obs)) else self.obs
        return PoseMessage(
            id=robot, k=self.k, t=self.t, w=wall, q=self.q, u=self.u, e=self.xi, g=self.target, o=o,
            h=history,
            braking=self.mode != "ok",
            n=n,
        )


class RobotController:
    """The robot ``robot_id`` of ``sc``: its body, and if it follows, its observer and delay buffer."""

    def __init__(self, sc: Scenario, robot_id: str, body: Body) -> None:
        self.sc = sc
        self.spec = sc.robot(robot_id)
        self.body = body
        self.params = BatchParams.of([self.spec])
        self.delay = float(self.spec.delay)  # T behind the parent, s: params.delay[0] as a float, read every tick
        self.pending: list[tuple[int, PoseMessage]] = []
        self.parent_id = self.spec.parent
        self.halted = False  # the parent is lost and the policy says stop
        self.holding = False  # stopped behind a parent that stands still
        self.brake: tuple[float, Vec2] | None = None  # (start time, input at the start) while braking
        self.resuming = False  # braked (any mode but ok) and not yet back on track: no reversing
        self.last_u: Vec2 = (0.0, 0.0)
        self.reset_link()

    def reattach(self, parent_id: str, delay: float) -> None:
        """Follow another robot (the nearest living ancestor) with the given delay behind it."""
        self.params = replace(self.params, delay=np.array([delay]))
        self.delay = float(delay)
        self.halted = False
        self.reset_link(parent_id)

    def reset_link(self, parent_id: str | None = None) -> None:
        """Forget the parent's history (at start, on reset, or when re-attached to another parent)."""
        if parent_id is not None:
            self.parent_id = parent_id
        self.pending.clear()
        self.pending_ks: set[int] = set()
        self.last_parent_k = -1
        self.parent_now: PoseMessage | None = None  # the parent's newest sample ingested
        self.holding = False
        self.hold_at = (0.0, 0.0)  # where the parent stood (or, braking, was last seen) while this robot held
        self.seen: set[int] = set()
        if self.parent_id is None:
            self.observer = None
            self.buffer = None
            return
        self.observer = one_observer(self.spec, self.sc.dt)
        self.buffer = DelayBuffer(
            initial_pose=np.asarray(self.sc.robot(self.parent_id).pose, dtype=np.float64),
            horizon=self.delay + BUFFER_MARGIN + self.sc.policy.stale_timeout,
            tick=self.sc.dt,
        )

    def knows(self, k: int) -> bool:
        """Whether the parent's sample of tick k was already offered."""
        return k in self.seen or k in self.pending_ks

    def unknown(self, ks: Iterable[float]) -> set[float]:
        """The ticks among ``ks`` not offered yet: ``knows`` for many at once."""
        return set(ks).difference(self.seen, self.pending_ks)

    def offer(self, msg: PoseMessage) -> bool:
        """A validated parent sample, ingested at the first tick later than its timestamp; False if known."""
        if self.knows(msg.k):
            return False
        self.pending_ks.add(msg.k)
        bisect.insort(self.pending, (msg.k, msg), key=itemgetter(0))
        return True

    def newest_parent_tick(self) -> int:
        """The highest parent tick received so far (ingested or pending), -1 if none."""
        return max(self.last_parent_k, self.pending[-1][0] if self.pending else -1)

    def _ingest(self, t: float) -> tuple[int, int]:
        """Step 2: feed parent samples stamped before t, in the parent's time order. Returns (duplicates, late)."""
        dup = late = 0
        if self.observer is None or self.buffer is None:
            return dup, late
        n = 0
        while n < len(self.pending) and self.pending[n][1].t < t:
            n += 1
        ready, self.pending = self.pending[:n], self.pending[n:]
        for k, msg in ready:
            self.pending_ks.discard(k)
            if k in self.seen:
                dup += 1
                continue
            self.seen.add(k)
            if k < self.last_parent_k:
                # Older than what the observer has seen: keep the pose for interpolation, with the velocity
                # the buffer already implies at that time; the observer only moves forward in time.
                late += 1
                s, _ = self.buffer.read_sample(msg.t)
                if self.buffer.insert(msg.t, (*msg.q, s[3], s[4], s[5])) is InsertResult.DUPLICATE:
                    dup += 1
                continue
            self.buffer.insert(msg.t, ingest_one_parent_sample(self.observer, msg.t, msg.q, msg.u))
            self.last_parent_k = k
            self.parent_now = msg
        if len(self.seen) > 4096:
            floor = self.last_parent_k - 2048
            self.seen = {k for k in self.seen if k >= floor}
        return dup, late

    def holds_for_parent(self, q: Vec3, v_law: float) -> bool:
        """Whether to hold: the parent is stopping (its flag ``b`` says it brakes: any mode but ok) or stands still
        (an input of exactly zero), and this robot, following its path T behind, would come within 2 delta of it.

        Held from within 2 delta + braking distance (at the speed this robot has or the law asks for) + margin of
        where the parent is, until the parent tracks again and has left the place where it stood by 2 delta +
        margin: this robot's path leads through that place.  The flag makes the guard act from the parent's first
        braking tick: a braking parent ends up standing ahead of where it is, so the distance to it now bounds
        the distance to where it will stand.  Without the flag the guard could only start once the parent stood
        still, ``brake_time`` later, after this robot had closed in.  A parent far away does not stop this robot
        (standing while the target moves on costs a long recovery); it is held for once it is within reach, and
        this robot's own flag then does the same for its children, down the chain."""
        p = self.parent_now
        if p is None:
            self.holding = False
            return False
        stopping = p.braking or abs(p.u[0]) < STILL_SPEED
        if self.holding:
            if p.braking:  # still moving while it brakes: "left" counts from where it comes to stand
                self.hold_at = (float(p.q[0]), float(p.q[1]))
            left = np.hypot(p.q[0] - self.hold_at[0], p.q[1] - self.hold_at[1]) > 2.0 * self.sc.delta + HOLD_MARGIN
            self.holding = stopping or not left
        elif stopping:
            v = max(abs(self.last_u[0]), abs(v_law))
            reach = 2.0 * self.sc.delta + v * self.sc.policy.brake_time / 2.0 + HOLD_MARGIN
            self.holding = bool(np.hypot(q[0] - p.q[0], q[1] - p.q[1]) < reach)
            self.hold_at = (float(p.q[0]), float(p.q[1]))
        return self.holding

    def step(self, k: int) -> tuple[TickOutput, int, int]:
        """Steps 1-6 of tick k; the caller publishes and records.  Returns (output, duplicates, late)."""
        t = float(tick_time(k, self.sc.dt))
        qx, qy, qth = map(float, self.body.read_pose())
        dup, late = self._ingest(t)
        delayed: Sample | None = None
        how, gap = None, 0.0
        if self.buffer is not None:
            t_q = t - self.delay
            delayed, how = self.buffer.read_sample(t_q)
            gap = self.buffer.gap_at(t_q)
            if how is ReadKind.BEFORE and t_q >= 0.0:
                # The parent's run began at t = 0; this robot holds nothing from there to its first sample (it
                # joined, restarted or re-attached late): a hole like any other, not the parent at rest.
                gap = self.buffer.times[0] if len(self.buffer) else t_q
        # The one robot's laws on its numbers (swarm.tick's one_robot_*: the same numbers as the batch functions)
        target = one_robot_target(self.sc.reference, t, delayed)
        u_law, xi_law = one_robot_input(self.params, (qx, qy, qth), target)
        q, u, xi = (qx, qy, qth), u_law, xi_law
        limit = self.sc.policy.stale_timeout
        if how is ReadKind.INTERPOLATED:
            limit = max(limit, BRIDGE_LIMIT)
        mode = "lost" if self.halted else "stale" if gap > limit else "ok"
        # Judged at every tick, whatever the mode: a parent that began to brake while this robot was stale is
        # still held for when the hole has passed (lost and stale outrank hold; all three brake alike).
        hold = self.holds_for_parent(q, u[0])
        if mode == "ok" and hold:
            mode = "hold"
        if mode != "ok":
            # Fail safe: without a trustworthy target, brake to a stop on the current arc.
            if self.brake is None:
                self.brake = (t, self.last_u)
            nu, om = braking_input(np.array(self.brake[1]), t - self.brake[0], self.sc.policy.brake_time).tolist()
            u = (nu, om)
            self.resuming = True
        else:
            self.brake = None
            if self.resuming and on_track(np.array(xi), self.sc.delta):
                self.resuming = False
            if self.resuming:
                # Resuming after a fail-safe stop: the target moved on while this robot braked, and the law may
                # ask to back towards it.  This robot's children follow its past path, so they are behind it:
                # reversing is the one motion that drives it into a child holding there.  It turns and drives
                # forward instead until it is back on track, then the plain law again.
                nu, om = forward_only(np.array(u)).tolist()
                u = (nu, om)
        self.last_u = u
        obs = None if self.observer is None else self.observer.q_tilde
        self.body.apply(u[0], u[1], self.sc.dt)
        out = TickOutput(k=k, t=t, q=q, u=u, xi=xi, target=target[:3], obs=obs, read=how, mode=mode)
        return out, dup, late
