"""``python -m launch.netdelay --queue N --delay S --jitter S``: hold packets for a while (no tc netem here).

A userspace stand-in for ``tc qdisc ... netem delay``: an iptables rule sends packets to NFQUEUE N, e.g.
on a bridge between two network namespaces::

    iptables -A FORWARD -m physdev --physdev-in p1 --physdev-out p2 -j NFQUEUE --queue-num 0 --queue-bypass

and this program gives each one its verdict (accept) only after ``delay ± jitter`` seconds (uniform,
seeded, never below zero).  With ``--queue-bypass`` packets pass unharmed while no delayer is bound, so
stopping it never cuts the link.  Packets leave in the order they came unless ``--reorder`` is given
(netem's behaviour: a packet with a short draw may overtake one with a long draw); TCP takes reordering as
loss, so the default keeps the order.

It needs root (CAP_NET_ADMIN) in the namespace of the rule and PyPI ``netfilterqueue`` (which builds only
after ``apt-get install -y libnetfilter-queue-dev``).  It prints ``netdelay ready on queue N`` once bound,
and on SIGTERM or SIGINT releases every packet it still holds, prints its counters and exits 0.
"""

from __future__ import annotations

import argparse
import heapq
import json
import random
import selectors
import signal
import sys
import time
from typing import Any

MAX_HELD = 100_000  # packets held at once; past that, new ones are accepted at once (and counted)


class Delayer:
    """Packets waiting for their release time, in a heap of (due, seq, packet)."""

    def __init__(self, delay: float, jitter: float, seed: int, reorder: bool) -> None:
        self.delay, self.jitter, self.reorder = delay, jitter, reorder
        self.rng = random.Random(seed)
        self.heap: list[tuple[float, int, float, Any]] = []  # (due, seq, arrived, packet)
        self.seq = 0
        self.last_due = 0.0
        self.counts = {"queued": 0, "released": 0, "overflow": 0, "errors": 0}
        self.held_s = 0.0  # sum of the time packets were held, for the mean

    def draw(self) -> float:
        d = self.delay
        if self.jitter > 0:
            d += self.rng.uniform(-self.jitter, self.jitter)
        return max(0.0, d)

    def on_packet(self, pkt: Any) -> None:
        """The queue's callback: note the packet's release time (its verdict comes later)."""
        now = time.monotonic()
        if len(self.heap) >= MAX_HELD:
            self.counts["overflow"] += 1
            self._verdict(pkt)
            return
        due = now + self.draw()
        if not self.reorder:
            due = max(due, self.last_due)
            self.last_due = due
        self.seq += 1
        heapq.heappush(self.heap, (due, self.seq, now, pkt))
        self.counts["queued"] += 1

    def _verdict(self, pkt: Any) -> None:
        try:
            pkt.accept()
        except Exception:  # the queue went away, or the kernel forgot the packet: nothing to do but count
            self.counts["errors"] += 1

    def release_due(self, now: float) -> None:
        while self.heap and self.heap[0][0] <= now:
            self._release(now)

    def release_all(self) -> None:
        now = time.monotonic()
        while self.heap:
            self._release(now)

    def _release(self, now: float) -> None:
        _, _, arrived, pkt = heapq.heappop(self.heap)
        self._verdict(pkt)
        self.counts["released"] += 1
        self.held_s += now - arrived

    def summary(self) -> dict[str, Any]:
        n = self.counts["released"]
        return {**self.counts, "mean_held_ms": round(self.held_s / n * 1e3, 3) if n else None}

    def timeout(self, now: float, cap: float = 0.5) -> float:
        if not self.heap:
            return cap
        return min(cap, max(0.0, self.heap[0][0] - now))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m launch.netdelay", description=__doc__.split("\n\n")[0])
    p.add_argument("--queue", type=int, default=0, help="NFQUEUE number of the iptables rule (default 0)")
    p.add_argument("--delay", type=float, required=True, metavar="S", help="hold each packet this long (s)")
    p.add_argument("--jitter", type=float, default=0.0, metavar="S", help="plus or minus up to this (s, uniform)")
    p.add_argument("--seed", type=int, default=1, help="seed of the jitter draws (default 1)")
    p.add_argument("--reorder", action="store_true", help="let a packet overtake one drawn a longer delay")
    p.add_argument("--max-len", type=int, default=10_000, help="the kernel's queue length (default 10000)")
    args = p.parse_args(argv)
    if args.delay < 0 or args.jitter < 0:
        print("netdelay: --delay and --jitter must be >= 0", file=sys.stderr)
        return 2
    try:
        from netfilterqueue import COPY_META, NetfilterQueue
    except ImportError:
        print("netdelay: PyPI netfilterqueue is missing (apt-get install -y libnetfilter-queue-dev; "
              "pip install netfilterqueue)", file=sys.stderr)
        return 3

    stop = False

    def on_signal(signum: int, frame: Any) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    d = Delayer(args.delay, args.jitter, args.seed, args.reorder)
    nfq = NetfilterQueue()
    try:
        nfq.bind(args.queue, d.on_packet, max_len=args.max_len, mode=COPY_META)  # no payload needed
    except OSError as exc:
        print(f"netdelay: cannot bind NFQUEUE {args.queue} ({exc}); root in the rule's namespace?", file=sys.stderr)
        return 3
    sel = selectors.DefaultSelector()
    sel.register(nfq.get_fd(), selectors.EVENT_READ)
    print(f"netdelay ready on queue {args.queue}: delay {args.delay:g} s, jitter {args.jitter:g} s", flush=True)
    t0 = time.monotonic()
    try:
        while not stop:
            events = sel.select(d.timeout(time.monotonic()))
            if events:
                try:
                    nfq.run(block=False)  # reads every pending message, calls on_packet for each packet
                except OSError:
                    d.counts["errors"] += 1
            d.release_due(time.monotonic())
    finally:
        d.release_all()
        sel.close()
        nfq.unbind()
        print("netdelay stopped: " + json.dumps({**d.summary(), "seconds": round(time.monotonic() - t0, 3)}),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
