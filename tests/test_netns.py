"""The swarm across three hosts (network namespaces on a bridge, ``tests/netns.py``), with faults put on the
network itself rather than in the agents.

    h1 10.213.0.1: router (tcp/10.213.0.1:7447), clock, master m, a probe   (swarm launch --connect --skip)
    h2 10.213.0.2: follower s1 (parent m)                                   (python -m agents --connect)
    h3 10.213.0.3: follower s2 (parent s1)

m's samples reach s1 over h1 -> h2; s1's reach s2 over h2 -> h1 -> h3 (everything goes through the router).

- A: lockstep across hosts is ``swarm sim`` to 1e-9, tick for tick, for every robot.
- B: 20 % packet loss and 0.2 s delay on h1 -> h2 (iptables statistic DROP and ``launch.netdelay``), real
  time at dt 0.02: s1's one-way latency p50 shows the delay, the formation converges, and its final errors
  are like those of the application-level fault ``--fault m->s1:delay=0.2,drop=0.2`` on loopback.  Zenoh
  runs over TCP, so lost packets are retransmitted: no sample is lost, they come late (the p99 shows it).
- C: a 5 s partition between h1 and h3: s2 goes stale (it brakes), then recovers and converges again.

The numbers these tests print (``pytest -s``) are in docs/multi-host.md.  The delayer's own logic (hold
times, order, seed) is tested without a queue, and without root, first.

Every test builds its own hosts and tears them down (namespaces, veths, bridge, rules, processes) in a
``finally``.  Needs root and ``ip netns``; skipped otherwise, but under CI (CI set) a missing prerequisite
fails instead.  B needs PyPI ``netfilterqueue`` (``apt-get install -y libnetfilter-queue-dev`` first).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import launch.netdelay
from launch.cli import main as swarm_main
from swarm.record import Records, merge_robot_records, read_trajectory

sys.path.insert(0, str(Path(__file__).resolve().parent))
import netns  # tests/netns.py, beside this file

from tests.procs import free_port

EP = f"tcp/{netns.Net.addr(1)}:7447"
IDS = ("m", "s1", "s2")
HOST_OF = {"s1": 2, "s2": 3}
START_TIMEOUT = 30.0  # s for the router, the probe and the followers to come up

# A client in h1 that writes every status message and liveliness change of the swarm to a JSON-lines file,
# stamped with the wall clock (one clock for every namespace).
PROBE = r"""
import json, sys, time
import zenoh
from launch.zenoh_config import client_config, open_session
from swarm.messages import alive_key, decode_status, robot_of_key, status_key
ep, swarm, out = sys.argv[1], sys.argv[2], sys.argv[3]
f = open(out, "a", buffering=1)
def line(**kw):
    f.write(json.dumps({"w": time.time(), **kw}) + "\n")
def on_status(s):
    m = decode_status(s.payload.to_bytes(), robot_of_key(str(s.key_expr)))
    if hasattr(m, "state"):
        line(ev="status", id=m.id, state=m.state, k=m.k, t=m.t, stale_ticks=m.counters.get("stale_ticks"))
def on_alive(s):
    line(ev="alive" if s.kind == zenoh.SampleKind.PUT else "gone", id=str(s.key_expr).rsplit("/", 1)[-1])
z = open_session(client_config([ep]), "probe")
subs = [z.declare_subscriber(status_key(swarm, "*"), on_status),
        z.liveliness().declare_subscriber(alive_key(swarm, "*"), on_alive, history=True)]
print("probe ready", flush=True)
while True:  # until SIGTERM, whose default action ends the process at once (no exit hang)
    time.sleep(0.2)
"""


def require(reason: str | None) -> None:
    """Skip for a missing prerequisite; under CI, fail (CI runs as root and must run these)."""
    if reason is None:
        return
    if os.environ.get("CI"):
        pytest.fail(f"CI is set but the network-namespace tests cannot run: {reason}")
    pytest.skip(reason)


def has_ping() -> bool:
    """Whether ping (iputils-ping) is there to check the network faults themselves: optional here, required in CI."""
    if shutil.which("ping"):
        return True
    if os.environ.get("CI"):
        pytest.fail("CI is set but ping is missing (apt-get install iputils-ping): the faults would go unchecked")
    return False


@pytest.fixture
def net(tmp_path: Path) -> Iterator[netns.Net]:
    require(netns.unavailable())
    with netns.hosts(3, tmp_path / "logs") as n:
        yield n


# --- running a swarm across the hosts ------------------------------------------------------------------


@dataclass
class Run:
    rec: Records
    counters: dict[str, dict[str, Any]]
    events: list[dict[str, Any]]  # the probe's lines
    wall: float

    def final_e12(self, rid: str) -> float:
        i = IDS.index(rid)
        return float(np.hypot(self.rec.column("e1")[-1, i], self.rec.column("e2")[-1, i]))


def read_events(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(ValueError):
            out.append(json.loads(line))
    return out


def wait_events(path: Path, pred: Any, timeout: float, what: str) -> list[dict[str, Any]]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        ev = read_events(path)
        if pred(ev):
            return ev
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}; probe saw {read_events(path)[-5:]}")


def run_across_hosts(net: netns.Net, out: Path, scenario: list[str], clock: str, timeout: float,
                     during: Any = None) -> Run:
    """Router and probe in h1, s1 in h2, s2 in h3; once both are up, ``swarm launch --connect --skip s1
    --skip s2`` in h1 (clock and m).  ``during(probe_path)`` runs while the swarm does."""
    t0 = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    router = net.python(1, "router", "launch.router", "--listen", EP)
    assert router.wait_for("router ready", START_TIMEOUT), router.tail()
    probe_path = out / "probe.jsonl"
    probe = net.start(1, "probe", [sys.executable, "-c", PROBE, EP, "paper", str(probe_path)])
    assert probe.wait_for("probe ready", START_TIMEOUT), probe.tail()
    # A robot started by hand tries the router for 2 s by default; across a link that loses 20 % of its packets
    # TCP's and Zenoh's handshakes can take longer (a lost SYN is sent again after 1 s, then 2 s, ...).
    followers = {rid: net.python(h, rid, "agents", *scenario, "--id", rid, "--connect", EP, "--clock", clock,
                                 "--connect-timeout", "25", "--out", str(out / rid)) for rid, h in HOST_OF.items()}
    # The followers must be up before the clock starts: it waits only for the robots it was told of (m).
    wait_events(probe_path, lambda ev: {e["id"] for e in ev if e["ev"] == "alive"} >= set(HOST_OF),
                START_TIMEOUT, "s1 and s2 to come up")
    launcher = net.swarm(1, "launch", "launch", *scenario, "--clock", clock, "--connect", EP,
                         "--skip", "s1", "--skip", "s2", "--no-dashboard", "--quiet", "--out", str(out / "h1"))
    try:
        if during is not None:
            during(probe_path)
        assert launcher.wait(timeout) == 0, launcher.tail()
        for rid, f in followers.items():
            assert f.wait(15) == 0, f"{rid}: {f.tail()}"
    finally:
        for p in (launcher, *followers.values(), probe, router):
            p.stop()
    wall = time.monotonic() - t0
    files = {"m": out / "h1" / "robots" / "m.csv", "s1": out / "s1" / "s1.csv", "s2": out / "s2" / "s2.csv"}
    counters = {rid: json.loads(p.with_suffix(".json").read_text()) for rid, p in files.items()}
    rec = merge_robot_records(files, IDS, float(scenario[scenario.index("--dt") + 1]) if "--dt" in scenario
                              else 0.01)
    return Run(rec, counters, read_events(probe_path), wall)



def start_loopback_launch(net: netns.Net, out: Path, scenario: list[str], *extra: str) -> netns.Proc:
    """``swarm launch`` on this host's loopback (not in a namespace), its own router on a free port."""
    import subprocess

    out.mkdir(parents=True, exist_ok=True)
    log = (out / "launch.log").open("wb")
    argv = [sys.executable, "-c", "import sys; from swarm.cli import main; sys.exit(main())", "launch",
            *scenario, "--listen", f"tcp/127.0.0.1:{free_port()}", "--no-dashboard", "--quiet", "--out", str(out),
            *extra]
    proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            env=netns.python_env(), start_new_session=True)
    p = netns.Proc("loopback-launch", proc, out / "launch.log", log)
    net.procs.append(p)  # stopped (by PID) at the latest when the hosts are torn down
    return p


# --- the delayer's logic, without a queue (no root needed) -------------------------------------------------


class FakePacket:
    def __init__(self, n: int, log: list[int]) -> None:
        self.n, self.log = n, log

    def accept(self) -> None:
        self.log.append(self.n)


def delayed(delay: float, jitter: float, seed: int, reorder: bool, n: int = 200) -> tuple[list[int], list[float]]:
    """Offer n packets 1 ms apart (on a fake monotonic clock); the order they leave in and their hold times."""
    d = launch.netdelay.Delayer(delay, jitter, seed, reorder)
    out: list[int] = []
    now = [0.0]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(launch.netdelay.time, "monotonic", lambda: now[0])
        held: dict[int, float] = {}
        for i in range(n):
            now[0] = i * 1e-3
            d.on_packet(FakePacket(i, out))
            held[i] = now[0]
        while d.heap:
            now[0] = d.heap[0][0]
            before = len(out)
            d.release_due(now[0])
            for k in out[before:]:
                held[k] = now[0] - held[k]
    assert d.summary()["released"] == n and d.counts["errors"] == 0
    return out, [held[i] for i in range(n)]


def test_delayer_holds_each_packet_for_delay_plus_minus_jitter() -> None:
    order, held = delayed(0.2, 0.0, 1, reorder=False)
    assert order == list(range(200)) and all(abs(h - 0.2) < 1e-12 for h in held)
    order, held = delayed(0.2, 0.05, 1, reorder=False)
    assert order == list(range(200))  # order kept: a short draw waits for the packet before it
    assert min(held) >= 0.15 - 1e-12 and max(held) <= 0.25 + 0.2 and 0.19 < float(np.median(held)) < 0.26
    order, held = delayed(0.2, 0.05, 1, reorder=True)
    assert order != list(range(200)) and sorted(order) == list(range(200))
    assert min(held) >= 0.15 - 1e-12 and max(held) <= 0.25 + 1e-12
    assert delayed(0.2, 0.05, 7, reorder=True) == delayed(0.2, 0.05, 7, reorder=True)  # seeded
    assert delayed(0.2, 0.05, 7, reorder=True) != delayed(0.2, 0.05, 8, reorder=True)
    _, held = delayed(0.01, 0.05, 1, reorder=True)
    assert min(held) >= 0.0  # never negative


# --- A: lockstep across hosts --------------------------------------------------------------------------

LOCKSTEP = ["paper", "--duration", "30"]


@pytest.mark.root
@pytest.mark.slow
def test_lockstep_across_hosts_is_the_simulator(net: netns.Net, tmp_path: Path) -> None:
    if has_ping():
        assert net.ping(2, 1) and net.ping(3, 1), "the hosts do not reach h1"
    run = run_across_hosts(net, tmp_path / "net", LOCKSTEP, "lockstep", timeout=120)
    assert swarm_main(["sim", *LOCKSTEP, "--out", str(tmp_path / "sim"), "--quiet"]) == 0
    sim = read_trajectory(tmp_path / "sim" / "trajectory.csv")
    assert sim.ids == IDS
    assert run.rec.values.shape == sim.values.shape == (3000, 3, 11)
    np.testing.assert_allclose(run.rec.t, sim.t, rtol=0, atol=1e-12)
    same_gaps = bool((np.isnan(run.rec.values) == np.isnan(sim.values)).all())  # m has no observer: NaN
    assert same_gaps, "a robot missed ticks"
    diff = np.nan_to_num(np.abs(run.rec.values - sim.values))
    worst = {rid: float(d) for rid, d in zip(IDS, diff.max(axis=(0, 2)), strict=True)}
    assert diff.max() <= 1e-9, f"largest difference per robot: {worst}"
    for rid in ("s1", "s2"):
        assert run.final_e12(rid) < 0.01, (rid, run.final_e12(rid))
        c = run.counters[rid]
        assert c["ticks"] == 3000 and c["lockstep_timeouts"] == 0 and c["stale_ticks"] == 0, c
    print(f"\nA: lockstep over 3 hosts {run.wall:.1f} s wall, max |diff| {diff.max():.1e}, final |(e1,e2)| "
          f"s1 {run.final_e12('s1'):.2e} s2 {run.final_e12('s2'):.2e}")


# --- B: loss and delay on the network -------------------------------------------------------------------

REALTIME = ["paper", "--dt", "0.02", "--duration", "30"]


@pytest.fixture(scope="module")
def fault_free(tmp_path_factory: pytest.TempPathFactory) -> dict[str, float]:
    """Each follower's final |(e1, e2)| in the simulator's run of REALTIME, without faults: what a converged
    formation reaches in that time (s1 ~3e-5, s2 ~1.3e-3)."""
    out = tmp_path_factory.mktemp("fault-free")
    assert swarm_main(["sim", *REALTIME, "--out", str(out), "--quiet"]) == 0
    robots = json.loads((out / "summary.json").read_text())["robots"]
    return {rid: robots[rid]["final_e12"] for rid in ("s1", "s2")}


def near(e: float, ref: float) -> bool:
    """As converged as the fault-free run, but for the faults' lasting traces: 3 times its error, plus 0.1 mm."""
    return e < 3 * ref + 1e-4
DELAY, LOSS = 0.2, 0.2


@pytest.mark.root
@pytest.mark.slow
def test_network_loss_and_delay_match_the_application_level_fault(net: netns.Net, tmp_path: Path,
                                                                  fault_free: dict[str, float]) -> None:
    require(netns.netfilterqueue_missing())
    # The application-level run on loopback goes on meanwhile (it shares nothing with the hosts).
    app = start_loopback_launch(net, tmp_path / "app", REALTIME, "--fault", f"m->s1:delay={DELAY},drop={LOSS}")
    ping = has_ping()
    rtt_ms = ping_lost = math.nan
    with net.delay(1, 2, DELAY, jitter=0.0) as delayer:
        if ping:
            _, rtt_ms = net.ping_stats(1, 2, count=20)  # the echo request is held, the reply is not
        with net.loss(1, 2, LOSS):
            if ping:
                ping_lost, _ = net.ping_stats(1, 2, count=100)
            run = run_across_hosts(net, tmp_path / "net", REALTIME, "realtime", timeout=90)
    assert app.wait(60) == 0, app.tail()
    held = json.loads(delayer.text().split("netdelay stopped: ", 1)[1].splitlines()[0])
    app_summary = json.loads((tmp_path / "app" / "summary.json").read_text())
    m, s1, s2 = (run.counters[r] for r in IDS)
    a_m, a_s1 = app_summary["counters"]["m"], app_summary["counters"]["s1"]
    e_net = {rid: run.final_e12(rid) for rid in ("s1", "s2")}
    e_app = {rid: app_summary["robots"][rid]["final_e12"] for rid in ("s1", "s2")}
    print(f"\nB: h1->h2 delay {DELAY} s (ping rtt {rtt_ms:.1f} ms) + loss {LOSS:.0%} (ping lost {ping_lost:.0%}): "
          f"s1 latency p50 {s1['latency_p50_ms']:.1f} ms p99 {s1['latency_p99_ms']:.1f} ms, received "
          f"{s1['received']} of m's {m['ticks']}, recovered {s1.get('recovered')}, late {s1['late']}, final "
          f"|(e1,e2)| s1 {e_net['s1']:.2e} s2 {e_net['s2']:.2e}; s2 latency p50 {s2['latency_p50_ms']:.1f} ms; "
          f"delayer {held}")
    print(f"   --fault on loopback: s1 latency p50 {a_s1['latency_p50_ms']:.1f} ms, delivered {a_s1['delivered']} of "
          f"m's {a_m['ticks']}, recovered {a_s1.get('recovered')}, final |(e1,e2)| s1 {e_app['s1']:.2e} "
          f"s2 {e_app['s2']:.2e}; wall {run.wall:.1f} s")

    # The network fault is there: every frame h1 -> h2 held 0.2 s, a fifth of them dropped.
    if ping:
        assert DELAY * 1e3 <= rtt_ms <= DELAY * 1e3 + 20, rtt_ms
        assert 0.05 <= ping_lost <= 0.40, ping_lost
    assert held["released"] > 1000 and held["errors"] == 0, held
    # s1 measures it: its one-way latency is never below the delay.  TCP sends the dropped frames again
    # (after a round trip, through the delay once more) and holds the samples behind each in order, so the
    # median is above 0.2 s and the tail far above it.
    assert DELAY * 1e3 <= s1["latency_p50_ms"] <= DELAY * 1e3 + 500, s1
    assert s1["latency_p99_ms"] > s1["latency_p50_ms"] + 50, s1
    assert s2["latency_p50_ms"] < DELAY * 1e3, s2  # s2's link (h2 -> h1 -> h3) has no fault
    # ... and over TCP nothing is lost: s1 had no hole to fill, and got every sample m sent while it ran but
    # those still on the way when it finished (up to its p99 latency and a second more; TCP sends a dropped frame
    # again after a round trip, and in one CI run the p99 was 1.28 s).  The application-level drop lost a fifth.
    in_flight = (s1["latency_p99_ms"] / 1e3 + 1.0) / 0.02
    assert s1["received"] >= min(m["ticks"], s1["ticks"]) - in_flight, (s1, m)
    assert s1.get("recovered", 0) == 0 and s1["late"] == 0, s1
    assert a_s1["delivered"] < (1 - LOSS / 2) * a_m["ticks"], a_s1
    # The formation converges, under the network fault as under the application-level one, as far as without.
    for rid in ("s1", "s2"):
        assert near(e_net[rid], fault_free[rid]) and near(e_app[rid], fault_free[rid]), (rid, e_net, e_app, fault_free)


# --- C: a partition --------------------------------------------------------------------------------------

PARTITION_AT, PARTITION_S = 8.0, 5.0  # swarm time (s) and length (s) of the cut between h1 and h3
PARTITIONED = ["paper", "--dt", "0.02", "--duration", "30"]


@pytest.mark.root
@pytest.mark.slow
def test_partition_makes_s2_stale_then_it_recovers(net: netns.Net, tmp_path: Path,
                                                   fault_free: dict[str, float]) -> None:
    cut: dict[str, float] = {}

    def partition(probe_path: Path) -> None:
        wait_events(probe_path, lambda ev: any(e["ev"] == "status" and e["id"] == "s2" and e["t"] >= PARTITION_AT
                                               for e in ev), 60, f"s2 to reach t = {PARTITION_AT} s")
        with net.partition(1, 3):
            cut["start"] = time.time()
            time.sleep(PARTITION_S)
            cut["end"] = time.time()

    run = run_across_hosts(net, tmp_path / "net", PARTITIONED, "realtime", timeout=90, during=partition)
    s1, s2 = run.counters["s1"], run.counters["s2"]
    ev = [e for e in run.events if e.get("id") == "s2"]
    status = [e for e in ev if e["ev"] == "status"]
    during = [e for e in status if cut["start"] + 0.5 < e["w"] < cut["end"]]
    t_cut = max((e["t"] for e in status if e["w"] < cut["start"]), default=math.nan)  # swarm time of the cut
    states_after = [e["state"] for e in status if e["w"] > cut["end"]]
    went = [e["w"] - cut["start"] for e in ev if e["ev"] == "gone" and e["w"] > cut["start"]]
    back = [e["w"] - cut["start"] for e in ev if e["ev"] == "alive" and e["w"] > cut["start"]]
    t = run.rec.t
    e12 = np.hypot(run.rec.column("e1")[:, 2], run.rec.column("e2")[:, 2])
    before = float(np.nanmax(e12[(t > t_cut - 2) & (t <= t_cut)]))
    peak = float(np.nanmax(e12[t > t_cut]))
    print(f"\nC: partition h1|h3 for {PARTITION_S} s from t = {t_cut:.2f} s: s2 stale {s2['stale_ticks']} ticks "
          f"({s2['stale_ticks'] * 0.02:.2f} s), received {s2['received']} of s1's {s1['ticks']}; at the router its "
          f"token went {went[0] if went else math.nan:.2f} s and came back {back[0] if back else math.nan:.2f} s after "
          f"the cut; |(e1,e2)| before {before:.3f} peak {peak:.3f} final {run.final_e12('s2'):.2e}; "
          f"wall {run.wall:.1f} s")
    print("   s2 |(e1,e2)| every 2 s:", " ".join(f"{x:.3f}" for x in e12[::100]))

    assert not during, during[:3]  # nothing of s2 reached h1 during the cut
    # The router dropped s2's session during the cut (the robots' lease is 1 s; seen after 0.9-3.5 s), and s2
    # joined again after the cut healed.
    assert went and went[0] < PARTITION_S, went
    assert back and PARTITION_S <= back[0] < PARTITION_S + 10, back
    # s2 went stale: its delayed target fell into the hole (T = 3 s after the cut plus stale_timeout 0.5 s)
    # and it braked, until the delayed target came out of the hole again.
    assert s2["stale_ticks"] * 0.02 > PARTITION_S - 3.5, s2
    # Its first words after the cut may still be "lost" (for at most a second): cut off, it had lost its parent's
    # liveliness token, and a status of that time can arrive late, or one can leave before the token is heard again.
    settled = list(itertools.dropwhile(lambda st: st == "lost", states_after))
    assert settled and settled[0] == "stale" and len(states_after) - len(settled) <= 4, states_after[:8]
    assert s1["stale_ticks"] < s2["stale_ticks"] / 4, s1  # s1 (h2) was not cut off (0 on a quiet machine)
    # ... then recovered: ok to the end, and back to the formation (the cut had thrown it off).
    last_stale = max(i for i, st in enumerate(states_after) if st == "stale")
    assert all(st in ("ok", "done", "stopped") for st in states_after[last_stale + 1:]), states_after
    assert last_stale < len(states_after) - 10, states_after
    assert peak > 2 * before, (before, peak)
    assert run.final_e12("s2") < 0.05, run.final_e12("s2")  # still closing in, 17 s after the cut (~0.016)
    assert near(run.final_e12("s1"), fault_free["s1"]), (run.final_e12("s1"), fault_free)  # never cut off
