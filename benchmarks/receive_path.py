"""A follower's receive path timed phase by phase, hot and on a processor just woken: no Zenoh, no router.

    .venv/bin/python benchmarks/receive_path.py [--samples 600] [--sleep 0.02]

Feeds a robot's pose messages (with their 8 repeated samples, as robots send them) one at a time through what a
follower runs for each: the ``agents.link.Inbox`` callback (what Zenoh's thread runs), ``ParentLink.take``
(decode, checks, the fault-free shaper, the controller's ``offer``) and the controller's ingestion (observer and
delay buffer, step 2 of ``swarm/tick.py``), whose sum is ``total_us``; then, as ``step_us``, the rest of the
robot's tick (``RobotController.step``: the buffer read, the laws, the body).  ``--sleep`` seconds pass before
each message, as between a robot's ticks at 50 Hz; ``--sleep 0`` gives the hot figures.  Prints the median µs of
each, with the laws interpreted as in a robot process.  ``benchmarks/latency.py`` measures the same path end to end
through Zenoh.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from agents.controller import RobotController
from agents.counters import RobotCounters
from agents.guard import RejectLog
from agents.link import Inbox
from agents.parent_link import ParentLink
from swarm.body import SimulatedUnicycle
from swarm.faults import FaultSpec, LinkShaper
from swarm.messages import HISTORY_LEN, PoseMessage
from swarm.scenario import Scenario, load_scenario, with_overrides


class _Sample:
    """What the Inbox callback reads of a Zenoh sample."""

    class _Payload:
        def __init__(self, data: bytes) -> None:
            self.data = data

        def to_bytes(self) -> bytes:
            return self.data

    def __init__(self, data: bytes, key: str) -> None:
        self.payload, self.key_expr = self._Payload(data), key


def follower() -> tuple[Scenario, RobotController, RobotCounters, ParentLink]:
    """The paper's s1 at 50 Hz with its own receive path, and the shaper of a fault-free link as a robot has it."""
    sc = with_overrides(load_scenario("paper"), dt=0.02)
    ctrl = RobotController(sc, "s1", SimulatedUnicycle(np.array(sc.robot("s1").pose)))
    counters = RobotCounters()
    link = ParentLink(ctrl, counters, RejectLog("bench follower", counters.rejected), sc.dt, future=1.0)
    link.shaper = LinkShaper(FaultSpec(link="m->s1"), "m->s1")
    return sc, ctrl, counters, link


def measure(samples: int = 600, sleep: float = 0.02, skip: int = 50) -> dict[str, float]:
    sc, ctrl, counters, link = follower()
    inbox = Inbox()
    on_sample = inbox.callback()
    phases: dict[str, list[float]] = {"inbox_us": [], "take_us": [], "ingest_us": [], "total_us": [], "step_us": []}
    now_t = 0.0
    clock = time.perf_counter_ns
    for k in range(samples):
        hist = tuple((k - i, (k - i) * sc.dt, 0.1, 0.2, 0.3, 0.2, 0.1) for i in range(1, min(k, HISTORY_LEN) + 1))
        msg = PoseMessage(id="m", k=k, t=k * sc.dt, w=time.time(), q=(0.1, 0.2, 0.3), u=(0.2, 0.1),
                          e=(0.0, 0.0, 0.0), g=(0.1, 0.2, 0.3), h=hist)
        sample: Any = _Sample(msg.encode(), "swarm/paper/robot/m/pose")
        if sleep > 0:
            time.sleep(sleep)
        t0 = clock()
        on_sample(sample)
        t1 = clock()
        link.take(inbox.drain(), now_t, now_t)
        t2 = clock()
        newest = ctrl.pending[-1][1]
        ctrl._ingest(newest.t + 1e-9)
        t3 = clock()
        ctrl.step(k + 1)  # the tick after the sample: nothing left to ingest
        t4 = clock()
        now_t = newest.t + sc.dt
        if k >= skip:
            for name, v in zip(phases, (t1 - t0, t2 - t1, t3 - t2, t3 - t0, t4 - t3), strict=True):
                phases[name].append(v / 1e3)
    out = {name: statistics.median(v) for name, v in phases.items()}
    out["delivered"] = float(counters.delivered)  # every message should reach the controller
    out["ingested_k"] = float(ctrl.last_parent_k)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=600)
    p.add_argument("--sleep", type=float, default=0.02, help="s before each message (0: hot)")
    args = p.parse_args(argv)
    os.environ["SWARM_JIT"] = "0"  # as in a robot process: a read across a hole would run a kernel interpreted
    res = measure(args.samples, args.sleep)
    print(f"receive path, median of {args.samples - 50} samples, {args.sleep * 1e3:.0f} ms before each:")
    for name in ("inbox_us", "take_us", "ingest_us", "total_us", "step_us"):
        print(f"  {name:10s} {res[name]:8.1f}")
    print(f"  {res['delivered']:.0f} of {args.samples} messages delivered")
    return 0


if __name__ == "__main__":
    sys.exit(main())
