"""Fault injection: parsing, the statistics of each fault, determinism, live reconfiguration, [[fault]]."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from swarm.faults import (
    FaultError,
    FaultSpec,
    LinkShaper,
    fault_from_table,
    format_fault,
    link_spec,
    parse_fault,
    shaper_for_link,
)
from swarm.scenario import ScenarioError, parse_scenario, with_generated_formation, with_overrides

DT = 0.01


def run(shaper: LinkShaper[int], n: int, dt: float = DT) -> tuple[list[int], list[float]]:
    """Offer samples 0..n-1, one per tick (sent at k dt, arriving at once); collect (payload, tick taken)."""
    got: list[int] = []
    when: list[float] = []
    for k in range(n):
        t = k * dt
        shaper.offer(k, t, t)
        for p in shaper.due(t):
            got.append(p)
            when.append(t)
    end = n * dt
    while shaper.pending():
        nxt = shaper.next_due()
        assert nxt is not None
        end = max(end, nxt)
        for p in shaper.due(end):
            got.append(p)
            when.append(end)
    return got, when


def lost_runs(got: list[int], n: int) -> tuple[float, list[int]]:
    received = np.zeros(n, dtype=bool)
    received[got] = True
    runs, cur = [], 0
    for r in received:
        if not r:
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    if cur:
        runs.append(cur)
    return 1.0 - received.mean(), runs


# --- parsing ------------------------------------------------------------------------------------------


def test_parse_full_form() -> None:
    s = parse_fault("m->s1:delay=0.5,jitter=0.05,drop=0.2,burst=0.3,blackout=20-25,seed=7")
    assert s == FaultSpec(
        link="m->s1",
        delay=0.5,
        jitter=0.05,
        drop=0.2,
        burst=0.3,
        blackout=(20.0, 25.0),
        seed=7,
        given=frozenset({"delay", "jitter", "drop", "burst", "blackout", "seed"}),
    )
    assert s.active


def test_parse_star_and_spaces_and_explicit_zero() -> None:
    s = parse_fault("*:drop=0.3")
    assert (s.link, s.drop, s.fields_given) == ("*", 0.3, frozenset({"drop"}))
    s = parse_fault(" m->s1 : drop = 0 , duplicate=0.1, reorder=1, blackout=1.5e1 - 2e1 ")
    assert (s.drop, s.duplicate, s.reorder, s.blackout) == (0.0, 0.1, 1.0, (15.0, 20.0))
    assert "drop" in s.fields_given  # explicit zero is remembered: it overrides a "*" drop
    assert parse_fault("a->b:blackout=none").blackout is None


def test_format_round_trips() -> None:
    for text in ("m->s1:delay=0.5,jitter=0.05,drop=0.2,burst=0.3,blackout=20-25,seed=7", "*:drop=0", "x->y:seed=3"):
        s = parse_fault(text)
        assert parse_fault(format_fault(s)) == s


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("drop=0.2", "expected LINK:item=value"),
        ("m-s1:drop=0.2", '"m-s1" is not a link'),
        ("m->:drop=0.2", '"m->" is not a link'),
        ("->s1:drop=0.2", '"->s1" is not a link'),
        ("m->s1->s2:drop=0.2", "is not a link"),
        ("**:drop=0.2", "is not a link"),
        ("m->s1:", "no items"),
        ("m->s1:drop", '"drop": expected item=value'),
        ("m->s1:=3", '"=3": expected item=value'),
        ("m->s1:loss=0.2", '"loss=0.2": unknown item'),
        ("m->s1:drop=0.1,drop=0.2", '"drop=0.2": drop given twice'),
        ("m->s1:drop=2", '"drop=2": must be between 0 and 1'),
        ("m->s1:drop=-0.1", '"drop=-0.1": must be between 0 and 1'),
        ("m->s1:drop=nan", '"drop=nan": must be between 0 and 1'),
        ("m->s1:duplicate=1.5", '"duplicate=1.5": must be between 0 and 1'),
        ("m->s1:reorder=x", "\"reorder=x\": expected a number, got 'x'"),
        ("m->s1:delay=-1", '"delay=-1": must be a finite number >= 0'),
        ("m->s1:delay=inf", '"delay=inf": must be a finite number >= 0'),
        ("m->s1:jitter=fast", '"jitter=fast": expected a number'),
        ("m->s1:burst=-0.3", '"burst=-0.3": must be a finite number >= 0'),
        ("m->s1:blackout=20", '"blackout=20": expected START-END'),
        ("m->s1:blackout=25-20", '"blackout=25-20": the start must be before the end'),
        ("m->s1:blackout=-5-20", '"blackout=-5-20": expected START-END'),
        ("m->s1:seed=1.5", '"seed=1.5": expected an integer'),
        ("m->s1:seed=-1", '"seed=-1": must be >= 0'),
    ],
)
def test_parse_errors_name_the_item(text: str, needle: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_fault(text)
    msg = str(info.value)
    assert isinstance(info.value, FaultError)
    assert "\n" not in msg
    assert msg.startswith(f'fault "{text}": ')
    assert needle in msg, msg


def test_spec_validates_direct_construction() -> None:
    with pytest.raises(FaultError, match=r"^drop: must be between 0 and 1"):
        FaultSpec(drop=1.2)
    with pytest.raises(FaultError, match=r"^jitter: must be a finite number >= 0"):
        FaultSpec(jitter=-0.1)
    with pytest.raises(FaultError, match=r"^blackout: the start must be before the end"):
        FaultSpec(blackout=(3.0, 3.0))
    with pytest.raises(FaultError, match="is not a link"):
        FaultSpec(link="m s1")
    with pytest.raises(FaultError, match=r"^given: not fault fields: link"):
        FaultSpec(given=frozenset({"link"}))
    assert not FaultSpec(link="m->s1", seed=4).active
    assert FaultSpec(delay=0.1).fields_given == frozenset({"delay"})  # non-defaults count as given


def test_fault_from_table() -> None:
    s = fault_from_table({"link": "m->s1", "drop": 0, "blackout": [20, 25.5], "seed": 7}, "fault[0]")
    assert (s.link, s.drop, s.blackout, s.seed) == ("m->s1", 0.0, (20.0, 25.5), 7)
    assert s.fields_given == frozenset({"drop", "blackout", "seed"})


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"drop": 0.1}, 'fault[2].link: missing: give "PARENT->CHILD" or "*"'),
        ({"link": 3}, 'fault[2].link: expected "PARENT->CHILD" or "*", got 3'),
        ({"link": "m"}, 'fault[2].link: "m" is not a link: expected "PARENT->CHILD" or "*"'),
        ({"link": "*", "loss": 1}, "fault[2].loss: unknown key (known: blackout, burst, delay, drop, duplicate,"),
        ({"link": "*", "drop": 1.5}, "fault[2].drop: must be between 0 and 1, got 1.5"),
        ({"link": "*", "drop": True}, "fault[2].drop: expected a probability, got True"),
        ({"link": "*", "delay": "1s"}, "fault[2].delay: expected a number of seconds, got '1s'"),
        ({"link": "*", "jitter": -1}, "fault[2].jitter: must be a finite number >= 0, got -1"),
        ({"link": "*", "burst": -1}, "fault[2].burst: must be a finite number >= 0, got -1"),
        ({"link": "*", "duplicate": 2}, "fault[2].duplicate: must be between 0 and 1, got 2"),
        ({"link": "*", "reorder": -1}, "fault[2].reorder: must be between 0 and 1, got -1"),
        ({"link": "*", "blackout": 20}, "fault[2].blackout: expected [start, end] in seconds, got 20"),
        ({"link": "*", "blackout": [1, 2, 3]}, "fault[2].blackout: expected [start, end] in seconds"),
        ({"link": "*", "blackout": [1, "x"]}, "fault[2].blackout[1]: expected a number of seconds, got 'x'"),
        ({"link": "*", "blackout": [-1, 2]}, "fault[2].blackout[0]: must be a finite number >= 0, got -1"),
        ({"link": "*", "blackout": [5, 2]}, "fault[2].blackout: the start must be before the end, got [5, 2]"),
        ({"link": "*", "seed": 1.0}, "fault[2].seed: expected an integer, got 1.0"),
        ({"link": "*", "seed": -3}, "fault[2].seed: must be >= 0, got -3"),
    ],
)
def test_fault_from_table_errors(table: dict[str, Any], message: str) -> None:
    with pytest.raises(FaultError) as info:
        fault_from_table(table, "fault[2]")
    assert str(info.value).startswith(message), str(info.value)
    assert "\n" not in str(info.value)


# --- combining ----------------------------------------------------------------------------------------


def test_specific_overrides_star_field_by_field() -> None:
    faults = [parse_fault("*:drop=0.3,delay=0.1,seed=5"), parse_fault("m->s1:drop=0,jitter=0.02")]
    s = link_spec(faults, "m", "s1")
    assert s is not None
    assert (s.link, s.drop, s.delay, s.jitter, s.seed) == ("m->s1", 0.0, 0.1, 0.02, 5)
    other = link_spec(faults, "s1", "s2")
    assert other is not None
    assert (other.link, other.drop, other.delay, other.jitter) == ("s1->s2", 0.3, 0.1, 0.0)
    # Order does not matter between kinds (specific always wins); the later of one kind wins.
    assert link_spec(faults[::-1], "m", "s1") == s
    late = link_spec([*faults, parse_fault("m->s1:jitter=0.5")], "m", "s1")
    assert late is not None and late.jitter == 0.5 and late.drop == 0.0


def test_shaper_for_link_none_when_nothing_applies() -> None:
    assert shaper_for_link([], "m", "s1") is None
    assert shaper_for_link([parse_fault("s1->s2:drop=0.5")], "m", "s1") is None
    sh = shaper_for_link([parse_fault("*:drop=0.5")], "m", "s1")
    assert sh is not None and sh.link == "m->s1" and sh.spec.drop == 0.5


# --- statistics ---------------------------------------------------------------------------------------


def test_no_faults_is_transparent() -> None:
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1"))
    for k in range(100):
        sh.offer(k, k * DT, k * DT)
        assert sh.due(k * DT) == [k]
    assert sh.pending() == 0
    c = sh.counters()
    assert c["offered"] == 100 and c["dropped"] == c["duplicated"] == c["delayed"] == c["reordered"] == 0


def test_bernoulli_drop_rate() -> None:
    n = 50_000
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", drop=0.2, seed=1))
    got, _ = run(sh, n)
    loss, runs = lost_runs(got, n)
    assert loss == pytest.approx(0.2, abs=0.01)
    assert sh.counters()["dropped"] == n - len(got)
    # Independent losses: runs are geometric with mean 1 / (1 - p) samples.
    assert np.mean(runs) == pytest.approx(1 / 0.8, rel=0.05)


@pytest.mark.parametrize(("drop", "burst"), [(0.2, 0.3), (0.05, 0.1), (0.5, 1.0)])
def test_gilbert_elliott_loss_rate_and_burst_length(drop: float, burst: float) -> None:
    n = 300_000
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", drop=drop, burst=burst, seed=3))
    got, _ = run(sh, n)
    loss, runs = lost_runs(got, n)
    assert loss == pytest.approx(drop, rel=0.1)
    mean_burst_s = float(np.mean(runs)) * DT
    # The exact mean of a sampled bad period: h / ((1 - drop) (1 - exp(-s h))) = burst + O(h).
    s = 1.0 / (burst * (1.0 - drop))
    expected = DT / ((1.0 - drop) * (1.0 - math.exp(-s * DT)))
    assert expected == pytest.approx(burst + DT / (2 * (1 - drop)), rel=0.01)  # burst + O(h)
    assert mean_burst_s == pytest.approx(expected, rel=0.1)
    # Much burstier than independent losses at the same rate.
    assert np.mean(runs) > 5 / (1 - drop)


def test_gilbert_elliott_rate_holds_for_irregular_sampling() -> None:
    rng = np.random.default_rng(0)
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", drop=0.3, burst=0.2, seed=9))
    t, kept, n = 0.0, 0, 200_000
    for k in range(n):
        t += float(rng.uniform(0.001, 0.05))
        sh.offer(k, t, t)
        kept += len(sh.due(t))
    assert 1 - kept / n == pytest.approx(0.3, rel=0.1)


def test_gilbert_elliott_extremes() -> None:
    for drop, expect in ((0.0, 1000), (1.0, 0)):
        sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", drop=drop, burst=0.5))
        got, _ = run(sh, 1000)
        assert len(got) == expect


def test_delay_and_jitter_statistics() -> None:
    delay, jitter, n = 0.5, 0.05, 20_000
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", delay=delay, jitter=jitter, seed=2))
    lat = []
    for k in range(n):
        now = k * DT + 0.003  # arrival after the network's own latency
        sh.offer(k, k * DT, now)
        nxt = sh.next_due()
        assert nxt is not None
        lat.append(nxt - now)
        assert sh.due(nxt) == [k]
    lat_a = np.array(lat)
    assert lat_a.mean() == pytest.approx(delay, abs=0.002)
    assert lat_a.std() == pytest.approx(jitter, rel=0.03)
    assert sh.counters()["delayed"] == n


def test_jitter_is_clipped_at_arrival() -> None:
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", jitter=0.1, seed=4))
    lat = []
    for k in range(10_000):
        sh.offer(k, k * 1.0, k * 1.0)
        nxt = sh.next_due()
        assert nxt is not None
        lat.append(nxt - k * 1.0)
        sh.due(nxt)
    lat_a = np.array(lat)
    assert lat_a.min() == 0.0  # never before arrival
    assert np.mean(lat_a == 0.0) == pytest.approx(0.5, abs=0.02)  # half the normal draws clipped
    assert sh.counters()["delayed"] == int(np.sum(lat_a > 0))


def test_delivery_order_by_time_and_stable() -> None:
    sh: LinkShaper[str] = LinkShaper(FaultSpec(link="m->s1", delay=1.0))
    sh.offer("a", 0.0, 0.0)
    sh.offer("b", 0.0, 0.5)
    sh.offer("c", 0.0, 0.0)  # same delivery time as "a": after it
    assert sh.due(0.99) == []
    assert sh.pending() == 3
    assert sh.due(1.0) == ["a", "c"]
    assert sh.due(10.0) == ["b"]
    assert sh.next_due() is None


def test_duplicate_rate() -> None:
    n = 40_000
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", duplicate=0.1, seed=5))
    got, _ = run(sh, n)
    assert (len(got) - n) / n == pytest.approx(0.1, abs=0.006)
    assert sh.counters()["duplicated"] == len(got) - n
    counts = np.bincount(got, minlength=n)
    assert set(np.unique(counts)) == {1, 2}


def test_duplicates_of_lost_samples_are_not_made() -> None:
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", drop=1.0, duplicate=1.0))
    got, _ = run(sh, 100)
    assert got == [] and sh.counters()["duplicated"] == 0


def test_reorder_rate() -> None:
    n = 40_000
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", reorder=0.1, seed=6))
    got, _ = run(sh, n)
    assert sorted(got) == list(range(n))  # nothing lost, nothing duplicated
    held = sh.counters()["reordered"]
    assert held / n == pytest.approx(0.1, abs=0.006)
    # A held sample (hold 1..3 sample intervals) arrives after the next one, unless that one is held too
    # and the first one's hold is under 2 intervals: overtaken with probability r (1 - r / 2).
    overtaken = sum(1 for i, p in enumerate(got) if any(q > p for q in got[max(0, i - 4) : i]))
    assert overtaken / n == pytest.approx(0.1 * (1 - 0.05), abs=0.006)
    assert overtaken <= held
    # Out of order at the output: not sorted any more.
    assert got != sorted(got)


def test_reorder_needs_a_known_interval() -> None:
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", reorder=1.0))
    sh.offer(0, 0.0, 0.0)
    assert sh.due(0.0) == [0]  # the first sample: no interval known yet, not held
    sh.offer(1, 0.1, 0.1)
    assert sh.due(0.1) == [] and sh.pending() == 1
    assert sh.due(0.1 + 0.3) == [1]


def test_blackout_loses_exactly_the_samples_sent_inside() -> None:
    n = 3000
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", delay=0.2, blackout=(10.0, 20.0)))
    # Delay the arrival too, so that "sent" and "arrived" differ: the blackout is on the send time.
    got = []
    for k in range(n):
        sh.offer(k, k * DT, k * DT + 0.5)
        got += sh.due(k * DT + 0.5)
    got += sh.due(math.inf)
    sent = np.arange(n) * DT
    expected = [k for k in range(n) if not (10.0 <= sent[k] < 20.0)]
    assert got == expected
    c = sh.counters()
    assert c["blackout"] == c["dropped"] == n - len(expected) == 1000


def test_blackout_boundaries() -> None:
    sh: LinkShaper[float] = LinkShaper(FaultSpec(link="m->s1", blackout=(1.0, 2.0)))
    for t in (0.999, 1.0, 1.5, 1.999, 2.0, 2.5):
        sh.offer(t, t, t)
    assert sh.due(3.0) == [0.999, 2.0, 2.5]


# --- determinism ---------------------------------------------------------------------------------------

BUSY = "m->s1:delay=0.05,jitter=0.02,drop=0.1,burst=0.05,duplicate=0.05,reorder=0.05"


def test_same_seed_same_outputs() -> None:
    a = run(LinkShaper(parse_fault(BUSY + ",seed=11")), 5000)
    b = run(LinkShaper(parse_fault(BUSY + ",seed=11")), 5000)
    assert a == b


def test_different_seed_or_link_differs() -> None:
    a = run(LinkShaper(parse_fault(BUSY + ",seed=11")), 5000)
    b = run(LinkShaper(parse_fault(BUSY + ",seed=12")), 5000)
    assert a != b
    star = parse_fault(BUSY.replace("m->s1", "*") + ",seed=11")
    s1, s2 = shaper_for_link([star], "m", "s1"), shaper_for_link([star], "s1", "s2")
    assert s1 is not None and s2 is not None
    assert run(s1, 5000) != run(s2, 5000)
    # The same link name and seed: the same stream, whichever spec it came from.
    s1_again = shaper_for_link([star], "m", "s1")
    assert s1_again is not None
    assert run(s1_again, 5000) == a


def test_losses_do_not_depend_on_the_delay() -> None:
    """Common random numbers: each offer takes the same draws, so changing delay keeps the loss pattern."""
    a, _ = run(LinkShaper(FaultSpec(link="m->s1", drop=0.3, seed=1)), 2000)
    b, _ = run(LinkShaper(FaultSpec(link="m->s1", drop=0.3, delay=0.7, jitter=0.1, seed=1)), 2000)
    assert sorted(a) == sorted(b)


# --- reconfiguration -----------------------------------------------------------------------------------


def test_reconfigure_keeps_the_queue() -> None:
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", delay=1.0))
    for k in range(5):
        sh.offer(k, k * 0.1, k * 0.1)
    assert sh.pending() == 5
    sh.clear()
    assert sh.pending() == 5 and not sh.spec.active
    sh.offer(5, 0.5, 0.5)  # no delay any more: due at once, ahead of the held ones
    assert sh.due(0.5) == [5]
    assert sh.due(1.2) == [0, 1, 2]
    sh.configure(FaultSpec(link="m->s1", delay=2.0))
    sh.offer(6, 0.6, 1.3)
    assert sh.due(1.5) == [3, 4]
    assert sh.due(3.3) == [6]
    assert sh.counters()["offered"] == 7


def test_reconfigure_then_drop_all() -> None:
    sh: LinkShaper[int] = LinkShaper(FaultSpec(link="m->s1", delay=0.5))
    sh.offer(0, 0.0, 0.0)
    sh.configure(FaultSpec(link="m->s1", drop=1.0))
    sh.offer(1, 0.01, 0.01)
    assert sh.due(10.0) == [0]
    assert sh.counters()["dropped"] == 1


def test_reconfigure_is_deterministic() -> None:
    def go() -> list[int]:
        sh: LinkShaper[int] = LinkShaper(parse_fault(BUSY + ",seed=1"))
        out: list[int] = []
        for k in range(3000):
            if k == 1000:
                sh.configure(parse_fault("m->s1:drop=0.5,burst=0.1,seed=2"))
            if k == 2000:
                sh.clear()
            sh.offer(k, k * DT, k * DT)
            out += sh.due(k * DT)
        return out + sh.due(math.inf)

    assert go() == go()


# --- scenario [[fault]] ----------------------------------------------------------------------------------

SCENARIO = """
name = "f"
duration = 10.0
[reference]
type = "circle"
[[robot]]
id = "m"
pose = [0, 0, 0]
[[robot]]
id = "s1"
parent = "m"
pose = [-1, 0, 0]
[[robot]]
id = "s2"
parent = "s1"
pose = [-2, 0, 0]
"""

README_FAULT = """
[[fault]]
link = "m->s1"        # PARENT->CHILD, or "*" for every link
delay = 0.5           # s
jitter = 0.05         # s
drop = 0.2            # probability
burst = 0.3           # s, mean burst length (0: independent drops)
blackout = [20.0, 25.0]
seed = 7
"""


def scenario(extra: str) -> Any:
    """The scenario with ``extra`` after it; ``fault = ...`` lines (top-level keys) go before the tables."""
    top = extra if extra.startswith("fault =") else ""
    return parse_scenario(tomllib.loads(top + SCENARIO + extra.removeprefix(top)), source="f.toml")


def test_scenario_without_faults() -> None:
    assert scenario("").faults == ()


def test_scenario_readme_example() -> None:
    sc = scenario(README_FAULT + '[[fault]]\nlink = "*"\ndrop = 0.1\n')
    assert sc.faults == (
        parse_fault("m->s1:delay=0.5,jitter=0.05,drop=0.2,burst=0.3,blackout=20-25,seed=7"),
        parse_fault("*:drop=0.1"),
    )
    s12 = link_spec(sc.faults, "s1", "s2")
    assert s12 is not None and s12.drop == 0.1 and s12.delay == 0.0
    m1 = link_spec(sc.faults, "m", "s1")
    assert m1 is not None and m1.drop == 0.2 and m1.seed == 7


def test_scenario_faults_survive_overrides_and_generated_formation() -> None:
    sc = scenario(README_FAULT + '[[fault]]\nlink = "*"\ndrop = 0.1\n')
    assert with_overrides(sc, duration=5.0).faults == sc.faults
    gen = with_generated_formation(sc, "chain", 5)
    assert gen.faults == (parse_fault("*:drop=0.1"),)
    assert len(gen.robots) == 5
    assert replace(sc, faults=()).faults == ()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("[fault]\nlink = '*'\n", "fault: expected one or more [[fault]] tables, got a table"),
        ("fault = 3\n", "fault: expected one or more [[fault]] tables, got 3"),
        ("fault = []\n", "fault: expected one or more [[fault]] tables, got a list of 0"),
        ("fault = [1]\n", "fault[0]: expected a table, got 1"),
        ("[[fault]]\ndrop = 0.1\n", 'fault[0].link: missing: give "PARENT->CHILD" or "*"'),
        ("[[fault]]\nlink = '*'\n[[fault]]\nlink = '*'\ndrop = 3\n", "fault[1].drop: must be between 0 and 1, got 3"),
        ("[[fault]]\nlink = '*'\nlos = 0.1\n", "fault[0].los: unknown key"),
        ("[[fault]]\nlink = '*'\nblackout = [3, 1]\n", "fault[0].blackout: the start must be before the end"),
        ("[[fault]]\nlink = '*'\nseed = 'x'\n", "fault[0].seed: expected an integer"),
        ("[[fault]]\nlink = 'm>s1'\n", 'fault[0].link: "m>s1" is not a link'),
        ("[[fault]]\nlink = 'm->s2'\n", 'fault[0].link: "m->s2" is not a link of the formation (s2\'s parent is s1)'),
        ("[[fault]]\nlink = 's1->m'\n",
         'fault[0].link: "s1->m" is not a link of the formation (m is the root; did you mean m->s1?)'),
        ("[[fault]]\nlink = 'm->s9'\n", 'fault[0].link: "m->s9": "s9" is not a robot'),
        ("[[fault]]\nlink = 'q->s1'\n", 'fault[0].link: "q->s1": "q" is not a robot'),
    ],
)
def test_scenario_fault_errors(extra: str, message: str) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario(extra)
    assert str(info.value).startswith(message), str(info.value)
    assert "\n" not in str(info.value)
