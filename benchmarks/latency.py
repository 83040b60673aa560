"""One-way latency of a pose sample through the project's stack, beside bare Zenoh, in the same run.

A publisher process sends, at 50 Hz, the same encoded pose message on two keys: one received by a bare Zenoh
subscriber that only decodes it to read its publish time, one received the way a follower receives its parent
(``agents.link.Inbox``, then the robot's own ``agents.parent_link.ParentLink``: ``decode_pose``, the tick and
freshness checks, the link shaper, skipped on a fault-free link as in a robot, the controller's ``offer``; then
the observer/buffer ingestion of ``swarm.tick``), timestamped once the sample is in the delay buffer.  Both
go through one router process.  The publisher stamps ``w`` just before encoding and putting; the receivers
compare with their own clock (same host).

The two puts of a tick go back to back, and which goes first alternates (odd ticks: bare Zenoh first, even
ticks: the stack first).  Both subscribers share the session's receive thread and the GIL, so the second
sample of a pair waits behind the first one's callback (the stack's is a few hundred µs) and was put after
the first ``put`` too.  Each path's figures are therefore taken only from the ticks where it went first:
the bare-Zenoh figures from the odd ticks, the stack's from the even ones, half the samples each, after
the first second (50 ticks) of warm-up.

The stack's path runs in the subscriber's callback, as soon as the sample lands: that is the latency the
stack adds.  A robot itself takes its parent's samples at its next tick (the wait, up to one dt, is the tick
semantics of ``swarm/tick.py``), and in lockstep it is woken by the callback; ``woken`` measures that
variant, a waiting thread woken through ``Inbox.wait``, in a second run.  Prints p50/p99 of each, the ratio
at p50 and ``codec_us`` (encode + decode + validate).

    .venv/bin/python benchmarks/latency.py [--samples 1500] [--json FILE]
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

PUBLISHER = r"""
import sys, time
sys.path.insert(0, sys.argv[3])
from launch.zenoh_config import client_config, open_session
from swarm.messages import PoseMessage
ep, n = sys.argv[1], int(sys.argv[2])
s = open_session(client_config([ep]), "bench publisher")
raw, stack = s.declare_publisher("bench/raw"), s.declare_publisher("swarm/bench/robot/m/pose")
time.sleep(1.0)
for k in range(n):
    msg = PoseMessage(id="m", k=k, t=k * 0.02, w=time.time(), q=(0.1, 0.2, 0.3), u=(0.2, 0.1), e=(0.0, 0.0, 0.0),
                      g=(0.1, 0.2, 0.3), h=tuple((k - i, (k - i) * 0.02, 0.1, 0.2, 0.3, 0.2, 0.1)
                                                 for i in range(1, min(k, 8) + 1)))
    data = msg.encode()
    # Which goes first alternates by tick; each receiver keeps only the ticks it came first in.
    pair = ((raw, data), (stack, data)) if k % 2 else ((stack, data), (raw, data))
    for pub, d in pair:
        pub.put(d)
    time.sleep(0.02)
time.sleep(0.5)
s.close()
"""


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def codec_us(repeats: int = 20000) -> float:
    from swarm.messages import PoseMessage, check_freshness, decode_pose

    msg = PoseMessage(id="m", k=100, t=2.0, w=time.time(), q=(0.1, 0.2, 0.3), u=(0.2, 0.1), e=(0.0, 0.0, 0.0),
                      g=(0.1, 0.2, 0.3), h=tuple((100 - i, (100 - i) * 0.02, 0.1, 0.2, 0.3, 0.2, 0.1)
                                                 for i in range(1, 9)))
    t0 = time.perf_counter()
    for _ in range(repeats):
        m = decode_pose(msg.encode(), "m")
        check_freshness(m, 2.0, None, 4.0, 1.0)  # type: ignore[arg-type]
    return (time.perf_counter() - t0) / repeats * 1e6


WARMUP_TICKS = 50  # the first second: sessions, routes and caches settling


def raw_went_first(k: int) -> bool:
    """Whether the publisher put tick k's bare-Zenoh sample before the stack's (the PUBLISHER's alternation)."""
    return k % 2 == 1


def measure(samples: int = 1500) -> dict[str, Any]:
    """The stack in the callback (the figures and the ratio), then woken through a waiting thread.

    Measured as a robot process runs the stack, with the laws interpreted (``SWARM_JIT=0``, see
    ``agents/__main__.py``): in a child process of its own when this one compiles them.
    """
    from swarm import jit

    if jit.enabled():
        import tempfile

        with tempfile.TemporaryDirectory(prefix="swarm-bench-latency-") as tmp:
            path = Path(tmp) / "latency.json"
            from launch.processes import child_env, stop_process

            env = {**child_env(), "SWARM_JIT": "0"}
            child = subprocess.Popen([sys.executable, "-m", "benchmarks.latency", "--samples", str(samples),
                                      "--json", str(path)], env=env, cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
            try:
                _, err = child.communicate(timeout=2 * (samples * 0.05 + 30) + 30)
            except BaseException:
                # SIGINT lets its finally stop its router and publisher (a Ctrl-C here may have sent it one
                # already: a second one would cut that short, hence the wait first); after SIGKILL the kernel
                # stops them (die_with_parent).
                with contextlib.suppress(subprocess.TimeoutExpired):
                    child.wait(timeout=1)
                stop_process(child, signal.SIGINT, grace=15)
                raise
            if child.returncode != 0:
                last = err.strip().splitlines()[-1:] or ["no output"]
                raise RuntimeError(f"benchmarks.latency exited {child.returncode}: {last[0][:200]}")
            result: dict[str, Any] = json.loads(path.read_text())
            return result
    out = _run(samples, woken=False)
    woken = _run(samples, woken=True)
    out["pose_latency_woken_us_p50"] = woken["pose_latency_us_p50"]
    out["pose_latency_woken_us_p99"] = woken["pose_latency_us_p99"]
    out["latency_ratio_woken_vs_raw_zenoh"] = woken["pose_latency_us_p50"] / woken["raw_zenoh_latency_us_p50"]
    out["codec_us"] = codec_us()
    return out


def _run(samples: int, woken: bool) -> dict[str, Any]:
    import zenoh

    from agents.link import Inbox
    from benchmarks import receive_path
    from launch.parent_death import die_with_parent
    from launch.processes import child_env, stop_process
    from launch.zenoh_config import client_config, open_session
    from swarm.messages import Rejected, decode_pose

    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = child_env()
    # Both children end with this process however it ends (SIGKILL too), besides the finally below.
    orphan_guard = functools.partial(die_with_parent, os.getpid())
    router = subprocess.Popen([sys.executable, "-m", "launch.router", "--listen", ep], env=env, cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, preexec_fn=orphan_guard)
    pub: subprocess.Popen[bytes] | None = None
    session: Any = None
    subs: list[Any] = []
    raw_lat: list[float] = []
    stack_lat: list[float] = []
    stop = threading.Event()
    worker: threading.Thread | None = None
    try:
        assert router.stdout is not None
        ready = router.stdout.readline().decode(errors="replace").strip()
        if not ready.startswith("router ready"):
            raise RuntimeError(f"the router did not start: {ready or 'no output'}")
        sc, ctrl, _counters, link = receive_path.follower()  # the agent's own receive path
        inbox = Inbox()

        def on_raw(sample: zenoh.Sample) -> None:
            now = time.time()
            m = decode_pose(sample.payload.to_bytes())
            if not isinstance(m, Rejected) and m.k >= WARMUP_TICKS and raw_went_first(m.k):
                raw_lat.append(now - m.w)

        clock = {"now": 0.0}  # the follower's tick time: just after the newest sample, as at a robot's next tick

        def follow() -> None:
            # The follower's path, run as soon as a sample lands instead of at the next tick: the agent's
            # ParentLink (decode, batch, checks, shaper, offer), then the observer and buffer (step 2 of the tick).
            items = inbox.drain()
            if not items:
                return
            link.take(items, clock["now"], clock["now"])
            if not ctrl.pending:
                return
            newest = ctrl.pending[-1][1]
            clock["now"] = newest.t + sc.dt
            ctrl._ingest(newest.t + 1e-9)
            if newest.k >= WARMUP_TICKS and not raw_went_first(newest.k):
                stack_lat.append(time.time() - newest.w)

        def consume() -> None:
            while not stop.is_set():
                if inbox.wait(0.05):
                    follow()

        on_inbox = inbox.callback()

        def on_stack(sample: zenoh.Sample) -> None:
            on_inbox(sample)
            follow()

        session = open_session(client_config([ep]), "bench subscriber")
        subs.append(session.declare_subscriber("bench/raw", on_raw))
        subs.append(session.declare_subscriber("swarm/bench/robot/m/pose", on_inbox if woken else on_stack))
        if woken:
            worker = threading.Thread(target=consume, daemon=True)
            worker.start()
        pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, ep, str(samples), str(ROOT)], env=env, cwd=ROOT,
                               preexec_fn=orphan_guard)
        if pub.wait(timeout=samples * 0.05 + 30) != 0:
            raise RuntimeError(f"the publisher exited {pub.returncode}")
    finally:
        stop.set()
        if pub is not None:
            stop_process(pub)
        if worker is not None:
            worker.join(timeout=2)
        for s in subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()
        stop_process(router)
        if router.stdout is not None:
            router.stdout.close()
    if not raw_lat or not stack_lat:
        raise RuntimeError(f"too few samples arrived (bare Zenoh {len(raw_lat)}, stack {len(stack_lat)})")
    raw = np.array(raw_lat) * 1e6
    stack = np.array(stack_lat) * 1e6
    out = {
        "raw_zenoh_latency_us_p50": float(np.percentile(raw, 50)),
        "raw_zenoh_latency_us_p99": float(np.percentile(raw, 99)),
        "pose_latency_us_p50": float(np.percentile(stack, 50)),
        "pose_latency_us_p99": float(np.percentile(stack, 99)),
        "samples": len(stack),
    }
    out["latency_ratio_vs_raw_zenoh"] = out["pose_latency_us_p50"] / out["raw_zenoh_latency_us_p50"]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=1500)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    os.environ.setdefault("PYTHONPATH", str(ROOT))
    res = measure(args.samples)
    for k, v in res.items():
        print(f"{k:32s} {v:10.2f}" if isinstance(v, float) else f"{k:32s} {v:10d}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
