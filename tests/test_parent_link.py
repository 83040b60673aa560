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
from swarm.messages import HISTORY_LEN, PoseMessage
from swarm.scenario import load_scenario

SC = load_scenario("paper")
DT = SC.dt


def message(k: int, bad_history: bool = False) -> bytes:
    """The parent m's message of tick k as a robot sends it: its previous HISTORY_LEN samples repeated."""
    h = [(j, j * DT, 0.01 * j, 0.0, 0.0, 0.1, 0.0, 0.0) for j in range(k - 1, max(k - 1 - HISTORY_LEN, -1), -1)]
    if bad_history and h:
        h[-1] = (h[-1][0], math.nan, *h[-1][2:])  # its oldest repeated sample is not a number
    return PoseMessage(id="m", k=k, t=k * DT, w=0.0, q=(0.01 * k, 0.0, 0.0), u=(0.1, 0.0), e=(0.0, 0.0, 0.0),
                       g=(0.0, 0.0, 0.0), h=tuple(h)).encode()


def follower(lockstep: bool = False) -> tuple[ParentLink, RobotCounters]:
    ctrl = RobotController(SC, "s1", SimulatedUnicycle(np.array(SC.robot("s1").pose)))
    counters = RobotCounters()
    link = ParentLink(ctrl, counters, RejectLog("s1", counters.rejected, stream=io.StringIO()), DT, future=1.0)
    link.lockstep = lockstep
    return link, counters


def feed(link: ParentLink, ks: list[int], bad: frozenset[int] = frozenset()) -> None:
    for k in ks:
        link.take([(message(k, k in bad), "", 0.0)], k * DT, 0.0)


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
