"""A follower's receive path (agents.parent_link): the repeated samples are read, and then checked, only when
one of them is missing here; a lockstep batch is always read in full."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from agents.controller import RobotController
from agents.counters import RobotCounters
from agents.guard import RejectLog
from agents.parent_link import ParentLink
from swarm.body import SimulatedUnicycle
from swarm.faults import LinkShaper, parse_fault
from swarm.messages import HISTORY_LEN, PoseMessage
from swarm.scenario import load_scenario

SC = load_scenario("paper")
DT = SC.dt


def message(k: int, bad_history: bool = False, sender: str = "m") -> bytes:
    """The parent's message of tick k as a robot sends it: its previous HISTORY_LEN samples repeated."""
    h = [(j, j * DT, 0.01 * j, 0.0, 0.0, 0.1, 0.0, 0.0) for j in range(k - 1, max(k - 1 - HISTORY_LEN, -1), -1)]
    if bad_history and h:
        h[-1] = (h[-1][0], math.nan, *h[-1][2:])  # its oldest repeated sample is not a number
    return PoseMessage(id=sender, k=k, t=k * DT, w=0.0, q=(0.01 * k, 0.0, 0.0), u=(0.1, 0.0), e=(0.0, 0.0, 0.0),
                       g=(0.0, 0.0, 0.0), h=tuple(h)).encode()


def follower(lockstep: bool = False, rid: str = "s1") -> tuple[ParentLink, RobotCounters]:
    ctrl = RobotController(SC, rid, SimulatedUnicycle(np.array(SC.robot(rid).pose)))
    counters = RobotCounters()
    link = ParentLink(ctrl, counters, RejectLog(rid, counters.rejected, stream=io.StringIO()), DT, future=1.0)
    link.lockstep = lockstep
    return link, counters


def feed(link: ParentLink, ks: list[int], bad: frozenset[int] = frozenset(), sender: str = "m",
         late: float = 0.0) -> None:
    """Each tick's message as it arrives, at its tick (plus ``late`` on the shaper's clock)."""
    for k in ks:
        link.take([(message(k, k in bad, sender), "", 0.0)], k * DT, k * DT + late)


def test_a_lost_sample_is_recovered_from_the_next_message() -> None:
    link, counters = follower()
    feed(link, [*range(0, 20), *range(23, 30)])  # 20, 21 and 22 lost
    assert all(link.ctrl.knows(k) for k in range(30))
    assert counters.recovered == 3 and counters.accepted == 27 and not counters.rejected


def test_a_bad_history_is_refused_when_it_is_read_and_not_read_otherwise() -> None:
    link, counters = follower()
    feed(link, list(range(0, 15)), bad=frozenset({12}))  # nothing missing at 12: its history is not read
    assert counters.accepted == 15 and not counters.rejected
    feed(link, [17], bad=frozenset({17}))  # 15 and 16 lost: 17's history is read, and the message refused
    assert counters.rejected == {"not_finite": 1} and counters.accepted == 15
    assert not any(link.ctrl.knows(k) for k in (15, 16, 17))
    feed(link, [18])  # a good one: the three holes filled from it
    assert all(link.ctrl.knows(k) for k in range(19)) and counters.recovered == 3


@pytest.mark.parametrize("lockstep", [False, True])
def test_a_lockstep_message_is_always_checked_in_full(lockstep: bool) -> None:
    link, counters = follower(lockstep)
    feed(link, list(range(0, 5)), bad=frozenset({4}))
    assert (counters.rejected.get("not_finite", 0) == 1) is lockstep


def test_a_duplicated_message_is_not_counted_as_delivered_twice() -> None:
    link, counters = follower()
    link.shaper = LinkShaper(parse_fault("m->s1:duplicate=1,seed=3"), "m->s1")
    feed(link, list(range(200)))
    assert counters.duplicates > 100  # the shaper sent copies ...
    assert counters.delivered == 200 + counters.duplicates and link.drop_rate() == 0.0  # ... no more samples


def test_a_message_that_arrives_after_the_next_one_is_no_drop_and_no_duplicate() -> None:
    """Jitter or reordering: tick 10's sample is taken from 11's repeated ones first, then 10's own message comes."""
    link, counters = follower()
    order = [k for j in range(0, 200, 2) for k in (j + 1, j)]  # every pair swapped
    order.remove(151)
    order.remove(150)  # 150 and 151 never arrive (recovered from 153's)
    feed(link, order)
    assert counters.recovered == 100 + 1 and counters.duplicates == 0
    assert link.ticks_followed() == (200, 198) and link.drop_rate() == pytest.approx(2 / 200)


def test_the_drop_rate_leaves_out_the_ticks_a_lost_parent_never_sent() -> None:
    link, _ = follower()
    assert link.drop_rate() is None
    feed(link, [k for k in range(100) if k % 10])  # every tenth lost: 9 of the 99 from 1 to 99
    assert link.drop_rate() == pytest.approx(9 / 99)
    link.new_span(forget=False)  # the parent was lost at 99 and is back (restarted) at 900
    feed(link, list(range(900, 1000)))
    assert link.drop_rate() == pytest.approx(9 / 199)
    assert link.ticks_followed() == (199, 190)  # the status carries both: a window's rate is their differences'


@pytest.mark.parametrize("forget", [True, False])
def test_re_attached_a_robot_takes_nothing_its_old_parent_left_in_the_shaper(forget: bool) -> None:
    """s2 follows s1 through a delaying link; s1 dies with half a second of its samples held there."""
    link, counters = follower(rid="s2")
    assert not counters.rejected
    link.shaper = LinkShaper(parse_fault("s1->s2:delay=0.5"), "s1->s2")
    feed(link, list(range(100)), sender="s1")
    assert link.shaper.pending()
    link.ctrl.reattach("m", 6.0)
    if forget:  # as the robot does on re-attaching: the link starts over
        link.new_span(forget=True)
        assert link.shaper is None and link.raw_newest_k == -1
    feed(link, list(range(100, 110)))  # from m now
    link.take([], 110 * DT, 100.0)  # long after: whatever the shaper holds is due
    assert {m.id for _, m in link.ctrl.pending} == {"m"}
    assert set(range(100, 110)) <= {k for k, _ in link.ctrl.pending}
    assert link.raw_newest_k == 109


def test_a_sample_from_too_far_ahead_or_too_long_ago_is_refused_and_counted() -> None:
    link, counters = follower()
    now = 10.0  # the follower's tick time; T = 3 s, so samples older than T + 1 s are of no use
    link.take([(message(1200), "", 0.0)], now, now)  # t = 12 s: 2 s ahead, more than the 1 s allowed
    link.take([(message(590), "", 0.0)], now, now)  # t = 5.9 s: 4.1 s old
    assert counters.rejected == {"future": 1, "too_old": 1} and counters.delivered == 0
    link.take([(message(1090), "", 0.0)], now, now)  # t = 10.9 s, within the 1 s allowed ahead
    link.take([(message(610), "", 0.0)], now, now)  # t = 6.1 s, within T + 1 s
    assert counters.delivered == 2 and sum(counters.rejected.values()) == 2
