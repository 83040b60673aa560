"""The receive path from a robot's parent to its controller, shared by the agents and the latency benchmark.

Each payload is decoded and validated, a lockstep batch is taken apart into its ticks' messages, each is
checked (its tick's time, its freshness), counted, passed through the link's fault shaper (skipped on a
fault-free link) and offered to the controller with any lost predecessors it repeats.
"""

from __future__ import annotations

from collections.abc import Iterable
from operator import itemgetter
from typing import Any

from agents.controller import RobotController
from agents.counters import RobotCounters
from agents.guard import RejectLog, tick_mismatch
from swarm.faults import LinkShaper
from swarm.messages import (
    HISTORY_LEN,
    PoseMessage,
    Rejected,
    batch_ticks,
    check_freshness,
    decode_pose,
    history_samples,
)


class ParentLink:
    def __init__(self, ctrl: RobotController, counters: RobotCounters, reject: RejectLog, dt: float,
                 future: float) -> None:
        self.ctrl, self.counters, self.reject, self.dt, self.future = ctrl, counters, reject, dt, future
        self.shaper: LinkShaper[Any] | None = None
        self.lockstep = False
        self.raw_newest_k = -1  # newest parent tick received, before the fault shaper
        # Re-attached: the new parent's ticks from here on are taken, those it sent before this robot subscribed
        # from its past (``take_past``); older ones are not, so that what is taken does not depend on the moment.
        self.taken_from_k = 0
        # The drop rate's spans: the parent's ticks from the first to the newest received since the link began
        # (or since the parent was last lost, re-attached or reset), and how many of them reached the controller.
        self.span_first_k = self.span_newest_k = -1
        self.span_delivered = 0
        self.spans_expected = self.spans_delivered = 0  # the earlier spans
        # Ticks taken from a later message's repeated samples whose own message has not arrived (yet): one that
        # arrives late (jitter, reordering) did reach the controller, and is no duplicate.
        # In the order they were recovered (mostly by tick), so that the oldest go first.
        self.recovered_ks: dict[int, None] = {}

    def take(self, items: Iterable[tuple[bytes, str, float]], now_t: float, shaper_now: float) -> None:
        """The (payload, key, arrival wall time) items that arrived; ``now_t`` is this robot's tick time,
        ``shaper_now`` the swarm's time for the shaper (the tick's in lockstep, the wall clock's in real time)."""
        for payload, _key, arrived in items:
            self.counters.received += 1
            # In real time a message is one tick, and its repeated samples matter only when one of them is
            # missing here: the newest sample alone is decoded first, the message in full only then (and always
            # in lockstep, whose messages are batches).  The history is most of a message's numbers.
            batch = decode_pose(payload, key_robot=self.ctrl.parent_id, newest_only=not self.lockstep)
            if not isinstance(batch, Rejected) and not self.lockstep and self.misses_before(batch.k):
                batch = decode_pose(payload, key_robot=self.ctrl.parent_id)
            if isinstance(batch, Rejected):
                self.reject(batch.reason, batch.detail)
                continue
            for msg in batch_ticks(batch):  # one message per tick, as if the parent had sent each
                self.take_sample(msg, now_t, shaper_now, arrived, msg.k == batch.k)
        if self.shaper is not None:
            for msg in self.shaper.due(now_t if self.lockstep else shaper_now):
                self.deliver(msg)

    def take_past(self, payloads: Iterable[bytes], now_t: float, shaper_now: float) -> None:
        """The new parent's past (replies to a query of its ``past_key``): batches, each checked, taken apart and
        passed on as its ticks' messages are."""
        for payload in payloads:
            batch = decode_pose(payload, key_robot=self.ctrl.parent_id)
            if isinstance(batch, Rejected):
                self.reject(batch.reason, batch.detail)
                continue
            for msg in batch_ticks(batch):
                self.counters.past_samples += 1
                self.take_sample(msg, now_t, shaper_now, 0.0, newest=False)

    def misses_before(self, k: int) -> bool:
        """Whether a tick that a message of tick ``k`` repeats, and that ``deliver`` would take from it, is unknown
        here: the HISTORY_LEN ticks before k, above the floor ``deliver`` uses."""
        lo = max(0, k - HISTORY_LEN, self.history_floor() + 1)
        return lo < k and bool(self.ctrl.unknown(range(lo, k)))

    def history_floor(self) -> int:
        """Repeated samples of ticks at or below this are not taken: the observer is past them."""
        return self.ctrl.last_parent_k - HISTORY_LEN

    def max_age(self) -> float:
        """How old (swarm s) a parent sample may be and still be taken: the follower's delay, and a second."""
        return self.ctrl.delay + 1.0

    def take_sample(self, msg: PoseMessage, now_t: float, shaper_now: float, arrived: float, newest: bool) -> None:
        """One tick's parent message: check it, count it, and pass it on (through the shaper on a faulty link)."""
        if msg.k < self.taken_from_k:
            return
        bad = tick_mismatch(msg, self.dt) or check_freshness(msg, now_t, None, max_age=self.max_age(),
                                                             future=self.future)
        if bad is not None:
            self.reject(bad.reason, bad.detail)
            return
        self.counters.accepted += 1
        if newest:
            self.counters.latencies.append(arrived - msg.w)  # one-way, publish to arrival
        self.raw_newest_k = max(self.raw_newest_k, msg.k)
        self.span_newest_k = max(self.span_newest_k, msg.k)
        if self.span_first_k < 0 or msg.k < self.span_first_k:
            self.span_first_k = msg.k
        if self.shaper is None or (not self.shaper.spec.active and not self.shaper.pending()):
            self.deliver(msg)  # a fault-free link (a fault may be set at run time): no draws, no queue
        else:
            # Lockstep counts fault delays in simulated time from the sample's own timestamp, so that
            # a run does not depend on when the process happened to read the sample.
            self.shaper.offer(msg, msg.t, msg.t if self.lockstep else shaper_now)

    def deliver(self, msg: PoseMessage) -> None:
        if msg.id != self.ctrl.parent_id:
            return  # held by the shaper for a parent this robot no longer follows
        self.counters.delivered += 1  # every message handed to the controller, as the dashboard's rates count them
        if self.ctrl.offer(msg):  # a tick's first copy: for the drop rate, a copy the shaper duplicated is not one
            self.span_delivered += 1
        elif msg.k in self.recovered_ks:  # its sample came first in a later message's history
            del self.recovered_ks[msg.k]
            self.span_delivered += 1
        else:
            self.counters.duplicates += 1
        # The repeated previous samples fill the holes that lost messages left; usually none is missing (one set
        # difference tells), and only the missing ones are built.
        c = self.ctrl
        if not msg.h or not c.unknown(map(itemgetter(0), msg.h)):
            return
        floor = max(self.history_floor(), self.taken_from_k - 1)
        for old in history_samples(msg, lambda k: k > floor and not c.knows(k)):
            self.ctrl.offer(old)
            self.counters.recovered += 1
            self.recovered_ks[old.k] = None
        # A message older than the freshness check's max_age is refused before it gets here: forget those ticks.
        oldest = msg.k - int(self.max_age() / self.dt) - 1
        while self.recovered_ks and (first := next(iter(self.recovered_ks))) < oldest:
            del self.recovered_ks[first]

    def new_span(self, forget: bool) -> None:
        """The parent was lost (its ticks while it was away were never sent, so are not drops); with ``forget``,
        this robot follows another parent or starts over (reset): what the shaper holds and the ticks seen go."""
        if self.span_first_k >= 0:
            self.spans_expected += self.span_newest_k - self.span_first_k + 1
            self.spans_delivered += self.span_delivered
        self.span_first_k = self.span_newest_k = -1
        self.span_delivered = 0
        if forget:
            self.raw_newest_k = -1
            self.taken_from_k = 0
            self.shaper = None
            self.recovered_ks.clear()

    def ticks_followed(self) -> tuple[int, int]:
        """The parent's ticks over the spans it was followed, and how many of them reached the controller.

        Both count the parent's own ticks, so a window's drop rate from them does not depend on when the
        parent ran them: a parent behind schedule sends fewer samples per second, and loses none."""
        expected = self.spans_expected + (self.span_newest_k - self.span_first_k + 1 if self.span_first_k >= 0 else 0)
        return expected, self.spans_delivered + self.span_delivered

    def drop_rate(self) -> float | None:
        """The share of the parent's ticks, over the spans it was followed, whose message never reached the
        controller; None before any was received."""
        expected, delivered = self.ticks_followed()
        if expected <= 0:
            return None
        return max(0.0, 1.0 - delivered / expected)
