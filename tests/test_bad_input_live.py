"""No message crashes a robot: bad input thrown at LIVE robot processes, and the rules they apply.

The slow test starts a real, unsecured, real-time paper swarm (router, clock, m, s1, s2) and, from its own
Zenoh session, throws at s1's parent pose key (m's), at the control keys and at the clock key: random bytes,
valid messages (built with swarm.messages' encoders) with a field of the wrong type, NaN, inf or a huge
number, fields missing or added, truncated or bit-flipped msgpack, nesting too deep for the decoder,
oversized payloads, unknown commands and forged clocks (a huge tick, an epoch moved back or forth, another
speed or mode).  Then it checks that every robot is still running and ticking at its rate, that no log holds a
Traceback, that each robot counted exactly the refusals the decoders and rules predict, by reason (live in
its status messages and at exit in DIR/robots/<id>.json), that refusals are logged at a bounded rate with
their counts, and that every pose, input and error in every record is finite, with no tick skipped.

The fast tests pin the rules themselves: the rate of the refusal log, the clock rules and tick consistency.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import math
import os
import re
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.guard import AHEAD_LIMIT, ClockGuard, RejectLog, printable, tick_mismatch
from launch.zenoh_config import client_config
from swarm.faults import FaultError, parse_fault
from swarm.messages import (
    CONTROL_COMMANDS,
    HISTORY_LEN,
    ClockMessage,
    ControlMessage,
    PoseMessage,
    Rejected,
    clock_key,
    control_key,
    decode_clock,
    decode_control,
    decode_pose,
    decode_status,
    pose_key,
    status_key,
)
from tests.procs import (
    free_port,
    remove_run_folder,  # noqa: F401  (autouse: each test's run folder, logins and all, goes)
    running,
    swarm_cmd,
    wait_for,
)

SWARM = "paper"
DT = 0.01
ROBOTS = ("m", "s1", "s2")
EXAMPLES = int(os.environ.get("LIVE_FUZZ_EXAMPLES", "150"))  # more for a longer hunt
DURATION = 60.0 + 0.05 * EXAMPLES  # s: an upper bound; the test stops the swarm once done
NO_SHM = {"transport/shared_memory/enabled": False}  # no /dev/shm files left behind by the test's session
# Reasons only bad input can cause: counted exactly.  (Valid forged poses may be refused as "future" or
# "too_old" by freshness, which depends on when they arrive: not predicted.)
FRESHNESS = ("future", "too_old", "tick_backwards")
LINE_RE = re.compile(r"^robot (\S+): rejected (\d+) (\S+) messages?(?: in the last (\d+) s)?")
FLUSH_RE = re.compile(r"^robot (\S+): rejected since the last report: (.*)$")


# --- the rules, fast ----------------------------------------------------------------------------------


def test_reject_log_is_rate_limited_per_reason_and_carries_the_counts() -> None:
    now = [100.0]
    counts: Counter[str] = Counter()
    out = io.StringIO()
    log = RejectLog("robot s1", counts, period=5.0, stream=out, clock=lambda: now[0])
    for i in range(1000):  # 1000 refusals of one reason and 10 of another within 4 s: one line each
        now[0] = 100.0 + i * 0.004
        log("malformed", "ExtraData")
        if i % 100 == 0:
            log("control_unknown_command", "warp\x1b[2J")  # an escape sequence from the network
    lines = out.getvalue().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("robot s1: rejected 1 malformed message (latest: ExtraData); 1 in all")
    assert "\x1b" not in out.getvalue() and "warp?[2J" in lines[1]
    now[0] = 105.0
    log("malformed")
    lines = out.getvalue().splitlines()
    assert len(lines) == 3 and lines[2].startswith("robot s1: rejected 1000 malformed messages in the last 5 s")
    log.flush()
    assert out.getvalue().splitlines()[3] == "robot s1: rejected since the last report: control_unknown_command=9"
    assert counts == {"malformed": 1001, "control_unknown_command": 10}


def test_printable_strips_control_characters() -> None:
    assert printable("a\nb\x00c\x1b[31m" + "x" * 200) == "a?b?c?[31m" + "x" * 70


def test_lockstep_clock_rules() -> None:
    g = ClockGuard("lockstep", ticks=8000, dt=0.01, window=20)
    assert g.check(ClockMessage("lockstep", k=19), done=-1) == ClockMessage("lockstep", k=19)
    huge = g.check(ClockMessage("lockstep", k=1 << 40), done=-1)
    assert isinstance(huge, Rejected) and huge.reason == "out_of_range"
    ahead = g.check(ClockMessage("lockstep", k=8000), done=30)  # in range: lets it run 20 past its last only
    assert isinstance(ahead, ClockMessage) and ahead.k == 50
    back = g.check(ClockMessage("lockstep", k=40), done=30)
    assert isinstance(back, Rejected) and back.reason == "backwards"
    assert isinstance(g.check(ClockMessage("lockstep", k=-1), done=30), ClockMessage)  # paused: wait
    assert g.check(ClockMessage("lockstep", k=55), done=50).k == 55  # type: ignore[union-attr]
    for bad, reason in ((ClockMessage("realtime", epoch=1.0), "mode"), (ClockMessage("lockstep", speed=2.0, k=60),
                                                                        "changed")):
        r = g.check(bad, done=50)
        assert isinstance(r, Rejected) and r.reason == reason
    assert g.check(ClockMessage("lockstep", stop=True), done=50).stop  # type: ignore[union-attr]
    joiner = ClockGuard("lockstep", ticks=8000, dt=0.01, window=20)  # restarted: joins where the swarm is
    assert joiner.check(ClockMessage("lockstep", k=4000), done=-1).k == 4000  # type: ignore[union-attr]
    assert joiner.check(ClockMessage("lockstep", k=4005), done=-1).k == 4000  # type: ignore[union-attr]
    assert joiner.check(ClockMessage("lockstep", k=7000), done=4001).k == 4021  # type: ignore[union-attr]


def test_realtime_clock_rules() -> None:
    now = 1_700_000_000.0
    g = ClockGuard("realtime", ticks=8000, dt=0.01)
    e = now - 10.0
    assert isinstance(g.check(ClockMessage("realtime", epoch=now + AHEAD_LIMIT + 1), -1, now), Rejected)
    assert isinstance(g.check(ClockMessage("realtime", epoch=now - 86.0), -1, now), Rejected)  # before the run
    assert g.check(ClockMessage("realtime", epoch=e), -1, now) == ClockMessage("realtime", epoch=e)

    def reason(msg: ClockMessage) -> str:
        r = g.check(msg, 100, now)
        return r.reason if isinstance(r, Rejected) else "accepted"

    assert reason(ClockMessage("realtime", epoch=e - 5.0)) == "backwards"  # would make robots skip ticks
    assert reason(ClockMessage("realtime", epoch=e + 5.0)) == "changed"  # no pause before
    assert reason(ClockMessage("realtime", epoch=e, speed=2.0)) == "changed"
    assert reason(ClockMessage("lockstep", k=5)) == "mode"
    assert reason(ClockMessage("realtime", epoch=e, paused_at=12.0)) == "accepted"  # the clock's pause...
    assert reason(ClockMessage("realtime", epoch=e - 1.0)) == "backwards"
    assert reason(ClockMessage("realtime", epoch=e + 3.0)) == "accepted"  # ... and its resume
    assert reason(ClockMessage("realtime", epoch=e + 6.0)) == "changed"


def test_a_long_pause_keeps_its_clock() -> None:
    """Paused, the epoch stays put however long the pause: the clock stays accepted (by robots running and by one
    that joins during the pause), and a pause outside the run is refused."""
    now = 1_700_000_000.0
    epoch = now - 500.0  # an 80 s run paused at 10 s, 490 s ago
    for done in (1000, -1):
        g = ClockGuard("realtime", ticks=8000, dt=0.01)
        assert g.check(ClockMessage("realtime", epoch=epoch, paused_at=10.0), done, now) == ClockMessage(
            "realtime", epoch=epoch, paused_at=10.0)
    g = ClockGuard("realtime", ticks=8000, dt=0.01)
    late = g.check(ClockMessage("realtime", epoch=epoch, paused_at=500.0), -1, now)
    assert isinstance(late, Rejected) and late.reason == "out_of_range"
    assert isinstance(g.check(ClockMessage("realtime", epoch=epoch), -1, now), Rejected)  # not paused: too old


def test_a_pose_time_must_be_its_ticks() -> None:
    ok = PoseMessage("m", 300, 300 * DT, 0.0, (0, 0, 0), (0, 0), (0, 0, 0), (0, 0, 0),
                     h=((299, 299 * DT, 0, 0, 0, 0, 0),))
    assert tick_mismatch(ok, DT) is None
    forged = PoseMessage("m", 1 << 40, 3.0, 0.0, (0, 0, 0), (0, 0), (0, 0, 0), (0, 0, 0))
    bad_hist = PoseMessage("m", 300, 3.0, 0.0, (0, 0, 0), (0, 0), (0, 0, 0), (0, 0, 0), h=((299, 0.0, 0, 0, 0, 0, 0),))
    for msg in (forged, bad_hist):
        r = tick_mismatch(msg, DT)
        assert r is not None and r.reason == "tick_mismatch"


# --- the live fuzz ------------------------------------------------------------------------------------


class Watch:
    """The latest status of each robot and the latest clock message, from the swarm's keys."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.status: dict[str, Any] = {}
        self.clock: ClockMessage | None = None
        self.clock_wall = 0.0
        self.subs = [session.declare_subscriber(status_key(SWARM, "*"), self._on_status),
                     session.declare_subscriber(clock_key(SWARM), self._on_clock)]

    def _on_status(self, sample: zenoh.Sample) -> None:
        msg = decode_status(sample.payload.to_bytes())
        if not isinstance(msg, Rejected):
            with self.lock:
                self.status[msg.id] = msg

    def _on_clock(self, sample: zenoh.Sample) -> None:
        msg = decode_clock(sample.payload.to_bytes())
        if not isinstance(msg, Rejected):
            with self.lock:
                self.clock, self.clock_wall = msg, time.time()

    def k(self, rid: str) -> int:
        with self.lock:
            s = self.status.get(rid)
            return -1 if s is None else s.k

    def counter(self, rid: str, name: str) -> float:
        with self.lock:
            s = self.status.get(rid)
            return -1.0 if s is None else s.counters.get(name, 0.0)


SKIP = "skip"  # a payload that is a legitimate command (stop, pause, a valid fault...): not sent
UNSURE = "unsure:"  # + a reason: sent, but whether that is counted depends on the robot's state (see reason)


class Expect:
    """What each robot must count for each payload sent, predicted by the decoders and rules."""

    def __init__(self, real_clock: ClockMessage) -> None:
        self.real_clock = real_clock
        self.pose: Counter[str] = Counter()  # s1 only: it alone subscribes to m's pose
        self.shared: Counter[str] = Counter()  # every robot: control and clock
        self.sent = Counter[str]()
        self.maybe: Counter[str] = Counter()  # s1 only: pose faults counted or not by the robot's state

    def reason(self, target: str, payload: bytes) -> str | None:
        if target == "pose":
            # A robot in real time decodes the newest sample first, and the whole message only when a tick that
            # it repeats is missing there (agents.parent_link): a fault in the repeated samples alone is counted
            # or not according to what the robot holds when the message lands, which the test cannot know.
            newest = decode_pose(payload, "m", newest_only=True)
            if isinstance(newest, Rejected):
                return newest.reason
            bad = tick_mismatch(newest, DT)
            if bad is not None:
                return bad.reason
            full = decode_pose(payload, "m")
            bad = full if isinstance(full, Rejected) else tick_mismatch(full, DT)
            return None if bad is None else UNSURE + bad.reason
        if target == "control":
            c = decode_control(payload)
            if isinstance(c, Rejected):
                return "control_" + c.reason
            if c.command == "fault":
                spec = c.args.get("spec")
                try:
                    if isinstance(spec, str):
                        parse_fault(spec)
                        return SKIP
                except FaultError:
                    pass
                return "control_bad_fault"
            return None if c.command == "clear_faults" else SKIP
        m = decode_clock(payload)
        if isinstance(m, Rejected):
            return "clock_" + m.reason
        if m.stop:
            return SKIP
        g = ClockGuard("realtime", round(DURATION / DT), DT)
        g.check(self.real_clock, 0)
        r = g.check(m, 0)
        return "clock_" + r.reason if isinstance(r, Rejected) else SKIP

    def record(self, target: str, reason: str | None) -> None:
        self.sent[target] += 1
        if reason is not None and reason.startswith(UNSURE):
            self.maybe[reason.removeprefix(UNSURE)] += 1
        elif reason is not None:
            (self.pose if target == "pose" else self.shared)[reason] += 1

    def of(self, rid: str) -> Counter[str]:
        return self.shared + (self.pose if rid == "s1" else Counter())


# Arbitrary msgpack values: wrong types of every kind, NaN, inf, huge and tiny numbers, nesting.
SCALARS = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats()
           | st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e6 + 1, 2.0**63, 5e-324])
           | st.text(max_size=12) | st.binary(max_size=12))
VALUES = st.recursive(SCALARS, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c,
                                                                                    max_size=4), max_leaves=8)
FINITE = st.floats(-10.0, 10.0)
SEGMENT = st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12)


@st.composite
def pose_dict(draw: st.DrawFn) -> dict[str, Any]:
    k = draw(st.integers(1, 6000))
    hist = tuple((k - j, (k - j) * DT, *draw(st.tuples(FINITE, FINITE, FINITE, FINITE, FINITE)))
                 for j in range(1, min(k, HISTORY_LEN) + 1))
    msg = PoseMessage("m", k, k * DT, time.time(), draw(st.tuples(FINITE, FINITE, FINITE)),
                      draw(st.tuples(FINITE, FINITE)), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), h=hist)
    return dict(msgpack.unpackb(msg.encode()))


@st.composite
def control_dict(draw: st.DrawFn) -> dict[str, Any]:
    cmd = draw(st.sampled_from(CONTROL_COMMANDS) | SEGMENT)
    args = draw(st.dictionaries(st.text(max_size=6), SCALARS, max_size=3) | st.builds(
        lambda s: {"spec": s}, st.text(max_size=20) | st.just("m->s1:drop=2") | st.just("nope")))
    return dict(msgpack.unpackb(ControlMessage(cmd, sender="fuzz", args=args).encode()))


@st.composite
def clock_dict(draw: st.DrawFn, epoch: float) -> dict[str, Any]:
    msg = ClockMessage(
        mode=draw(st.sampled_from(["realtime", "lockstep"])),
        epoch=epoch + draw(st.sampled_from([0.0, -30.0, -5.0, 3.0, 1e3, -1e6, 1e9]) | st.floats(-100, 100)),
        speed=draw(st.sampled_from([1.0, 2.0, 0.5, 1e6])),
        k=draw(st.sampled_from([-1, 0, 10**6, 1 << 40, 10**12]) | st.integers(-1, 10**4)),
        paused_at=draw(st.none() | st.floats(0, 100)),
        stop=draw(st.booleans()),
    )
    return dict(msgpack.unpackb(msg.encode()))


def mutate(draw: st.DrawFn, base: dict[str, Any]) -> bytes:
    how = draw(st.sampled_from(["valid", "field", "drop", "add", "truncate", "flip", "insert", "raw", "oversize",
                                "deep", "wrong_version", "not_a_map"]))
    d = dict(base)
    if how == "field":
        d[draw(st.sampled_from(sorted(d)))] = draw(VALUES)
    elif how == "drop":
        del d[draw(st.sampled_from(sorted(d)))]
    elif how == "add":
        d[draw(st.text(max_size=4) | st.integers(0, 9))] = draw(VALUES)
    elif how == "wrong_version":
        d["v"] = draw(VALUES)
    elif how == "oversize":
        d["pad"] = b"\0" * draw(st.integers(4097, 200_000))
    elif how == "not_a_map":
        return bytes(msgpack.packb(draw(VALUES)))
    elif how == "raw":
        return draw(st.binary(max_size=600))
    elif how == "deep":
        return b"\x91" * draw(st.integers(100, 5000)) + b"\xc0"
    data = bytes(msgpack.packb(d, use_bin_type=True))
    if how == "truncate":
        return data[: draw(st.integers(0, len(data) - 1))]
    if how == "flip":
        i = draw(st.integers(0, len(data) - 1))
        return data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
    if how == "insert":
        i = draw(st.integers(0, len(data)))
        return data[:i] + draw(st.binary(min_size=1, max_size=8)) + data[i:]
    return data


def finite_records(path: Path) -> list[float]:
    """The t of every row; asserts x, y, theta, v, omega, e1..e3 finite and obs_* finite or empty."""
    ts = []
    for line in path.read_text().splitlines():
        cells = line.split(",")
        assert len(cells) == 13, line
        assert all(c != "" and math.isfinite(float(c)) for c in cells[2:10]), line
        assert all(c == "" or math.isfinite(float(c)) for c in cells[10:13]), line
        ts.append(float(cells[0]))
    return ts


def log_lines(path: Path, rid: str) -> tuple[dict[str, list[int]], Counter[str]]:
    """reason -> counts of its rate-limited lines, and the counts of the exit line."""
    lines: dict[str, list[int]] = {}
    flushed: Counter[str] = Counter()
    for line in path.read_text(errors="replace").splitlines():
        m = LINE_RE.match(line)
        if m and m.group(1) == rid:
            lines.setdefault(m.group(3), []).append(int(m.group(2)))
        f = FLUSH_RE.match(line)
        if f and f.group(1) == rid:
            for item in f.group(2).split(", "):
                r, n = item.rsplit("=", 1)
                flushed[r] += int(n)
    return lines, flushed


@pytest.fixture
def session_box() -> Iterator[list[zenoh.Session]]:
    box: list[zenoh.Session] = []
    try:
        yield box
    finally:
        for s in box:
            with contextlib.suppress(Exception):
                s.close()


@pytest.mark.slow
def test_fuzz_at_live_robots_crashes_nothing(tmp_path: Path, session_box: list[zenoh.Session]) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "run"
    no_shm = tmp_path / "no_shm.json5"  # every process: no /dev/shm file left behind by its Zenoh session
    no_shm.write_text("{ transport: { shared_memory: { enabled: false } } }\n")
    cmd = swarm_cmd("launch", SWARM, "--duration", repr(DURATION), "--no-dashboard", "--quiet", "--out", str(out),
                    "--listen", ep, "--zenoh-config", str(no_shm))
    launch_log = tmp_path / "launch.log"
    with running(cmd, launch_log) as proc:
        router_log = out / "logs" / "router.log"
        assert wait_for(lambda: router_log.exists() and "router ready" in router_log.read_text(), 20), \
            launch_log.read_text()
        session = zenoh.open(client_config([ep], extra=NO_SHM))
        session_box.append(session)
        watch = Watch(session)
        assert wait_for(lambda: all(watch.k(r) > 50 for r in ROBOTS) and watch.clock is not None, 30), \
            launch_log.read_text()
        assert watch.clock is not None
        expect = Expect(watch.clock)
        block = zenoh.CongestionControl.BLOCK  # nothing of the test's own dropped on the way

        def send(target: str, payload: bytes, command: str = "x") -> None:
            reason = expect.reason(target, payload)
            if reason == SKIP:
                return
            key = {"pose": pose_key(SWARM, "m"), "clock": clock_key(SWARM)}.get(target) or control_key(SWARM, command)
            session.put(key, payload, congestion_control=block)
            expect.record(target, reason)

        t0 = time.monotonic()
        unknown = ControlMessage("warp", args={"factor": 9}).encode()
        for _ in range(30):  # a burst: one log line, not 30
            send("control", unknown, "warp")
        # Forged clocks by hand: a huge tick, an epoch moved back, forward, far ahead, before the run, another
        # speed, another mode, NaN.
        e = watch.clock.epoch
        for forged in (ClockMessage("lockstep", k=1 << 40), ClockMessage("realtime", epoch=e - 30.0),
                       ClockMessage("realtime", epoch=e + 3.0), ClockMessage("realtime", epoch=e + 1e3),
                       ClockMessage("realtime", epoch=0.0), ClockMessage("realtime", epoch=e, speed=50.0),
                       ClockMessage("realtime", epoch=math.nan)):
            send("clock", forged.encode())
        huge_k = dict(msgpack.unpackb(ClockMessage("realtime", epoch=e, k=0).encode()))
        huge_k["k"] = 10**15
        send("clock", msgpack.packb(huge_k))
        # Oversized payloads by hand too: the random examples below draw them only sometimes.
        pad = {"pad": b"\0" * 5000}
        one = PoseMessage("m", 1, DT, time.time(), (0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        send("pose", msgpack.packb({**msgpack.unpackb(one.encode()), **pad}))
        send("clock", msgpack.packb({**huge_k, **pad}))

        @settings(max_examples=EXAMPLES, deadline=None, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
        @given(st.data())
        def throw(data: st.DataObject) -> None:
            target = data.draw(st.sampled_from(["pose", "pose", "control", "clock"]))
            if target == "pose":
                base = data.draw(pose_dict())
            elif target == "control":
                base = data.draw(control_dict())
            else:
                base = data.draw(clock_dict(e))
            payload = mutate(data.draw, base)
            send(target, payload, data.draw(st.sampled_from(CONTROL_COMMANDS) | SEGMENT))

        throw()
        time.sleep(max(0.0, t0 + 5.5 - time.monotonic()))
        send("control", unknown, "warp")  # > 5 s after the first line: a second line, with the count
        span = time.monotonic() - t0
        assert sum(expect.sent.values()) >= 0.9 * EXAMPLES and expect.sent["pose"] > 30, expect.sent

        # Still running and ticking at its rate, counting what it refused, live.
        k0 = {r: watch.k(r) for r in ROBOTS}
        t_k0 = time.monotonic()
        assert wait_for(lambda: all(watch.k(r) - k0[r] >= 100 for r in ROBOTS), 10), (k0, watch.status)
        rate = min(watch.k(r) - k0[r] for r in ROBOTS) / (time.monotonic() - t_k0)
        assert rate > 30, rate  # ticks/s of 100 (a loaded machine slows the test's own watch too)
        assert wait_for(lambda: time.time() - watch.clock_wall < 1.0, 5)  # the clock process runs too
        for r in ROBOTS:
            want = expect.of(r)
            assert wait_for(lambda r=r, want=want: all(watch.counter(r, f"rejected_{n}") >= c
                                                       for n, c in want.items()), 5), (
                r, {n: (c, watch.counter(r, f"rejected_{n}")) for n, c in want.items()
                    if watch.counter(r, f"rejected_{n}") < c})  # the kinds short of what was sent: (sent, counted)
        assert proc.poll() is None
        session.put(control_key(SWARM, "stop"), ControlMessage("stop").encode())
        assert proc.wait(timeout=20) == 0, launch_log.read_text()[-3000:]

    for log in [launch_log, *(out / "logs").glob("*.log")]:
        assert "Traceback" not in log.read_text(errors="replace"), log.read_text(errors="replace")[-3000:]
    for r in ROBOTS:
        counters = json.loads((out / "robots" / f"{r}.json").read_text())
        got = Counter(counters["rejected"])
        want = expect.of(r)
        maybe = expect.maybe if r == "s1" else Counter()
        for reason in set(got) | set(want):
            if reason in FRESHNESS:
                continue
            assert want[reason] <= got[reason] <= want[reason] + maybe[reason], (r, reason, dict(got), dict(want),
                                                                                 dict(maybe))
        # No forged epoch was obeyed: the smallest one sent (3 s) would skip or stall 300 ticks.  (A machine
        # loaded by other work can stall a process past the 1 s catch-up limit: a few skipped ticks.)
        assert counters["callback_errors"] == 0 and counters["skipped_ticks"] < 150, counters
        ts = finite_records(out / "robots" / f"{r}.csv")
        assert len(ts) > 500
        gaps = [b - a for a, b in itertools.pairwise(ts)]
        assert min(gaps) > DT / 2 and max(gaps) < 1.5, (min(gaps), max(gaps))  # in order, no jump
        if counters["skipped_ticks"] == 0:
            assert max(abs(g - DT) for g in gaps) < 1e-9  # every tick, one after the other
        # Refusals logged at most once per reason per 5 s, with counts that add up to the robot's own.
        lines, flushed = log_lines(out / "logs" / f"{r}.log", r)
        for reason, ns in lines.items():
            assert len(ns) <= 1 + (span + 1.0) // 5, (r, reason, ns)  # (its clock is not the test's: a second's margin)
            assert sum(ns) + flushed[reason] == got[reason], (r, reason, ns, flushed[reason], got[reason])
        assert set(lines) == {n for n, c in got.items() if c}
        assert len(lines["control_unknown_command"]) >= 2 and lines["control_unknown_command"][0] == 1
    assert expect.shared["control_unknown_command"] >= 31 and expect.shared["clock_backwards"] >= 1
    assert expect.shared["clock_mode"] >= 1 and expect.shared["clock_out_of_range"] >= 2
    assert expect.pose["oversized"] >= 1 and expect.shared["clock_oversized"] >= 1


def test_the_lockstep_clock_ends_when_every_robot_reported_the_last_tick_and_left() -> None:
    from launch.clock import lowest_tick

    assert lowest_tick({"m": 399, "s1": 120}, {"m", "s1"}) == 120
    assert lowest_tick({"m": 399, "s1": 120}, {"m"}) == 399  # s1 died: it holds nobody back
    assert lowest_tick({"m": 399, "s1": 399}, set()) == 399  # all reported the end, then left before the check
    assert lowest_tick({}, {"m"}) == -1
    assert lowest_tick({}, set()) == -1


def test_a_lockstep_clock_awaiting_restarts_holds_the_swarm_for_a_dead_robot_until_its_wait_is_over() -> None:
    from launch.clock import awaited, lowest_tick

    dead_since = {"s1": 100.0}  # s1's token went at monotonic 100 s, at its progress 120
    done = {"m": 399, "s1": 120}
    assert lowest_tick(done, {"m"} | awaited(dead_since, 119.9, 20.0)) == 120  # awaited: it holds m back
    assert lowest_tick(done, {"m"} | awaited(dead_since, 120.0, 20.0)) == 399  # waited 20 s: it holds nobody
    assert awaited(dead_since, 100.0, 0.0) == set()  # no --await-restart: as before


def test_awaiting_restarts_the_last_tick_waits_for_every_robot_to_have_run_the_one_before() -> None:
    from launch.clock import last_allowed

    assert last_allowed(6000, 5900, 20.0) == 5998  # s1 died at 5900: nobody runs the last tick and goes
    assert last_allowed(6000, 5998, 20.0) == 6000
    assert last_allowed(6000, 5900, 0.0) == 6000  # not awaiting restarts: the window alone bounds it
