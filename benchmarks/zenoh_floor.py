"""What N robot processes cost before any control runs: the bare-Zenoh floor of ``swarm launch --robots N``.

N processes, each a Zenoh client of one router (this project's configs: loopback, no scouting) that does
what a robot does on the wire and nothing else: it publishes a pose-sized message every tick at 50 Hz on its
own key and subscribes to its parent's key in a chain (a Python callback that only counts).  Their total
CPU, in cores, is the floor under the real swarm's figure for the same N: on a 2-core machine it tells how
many cores are left for the robots' control.  A benchmark, not a test:

    .venv/bin/python benchmarks/zenoh_floor.py [--robots 25 50 100] [--duration 10] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run as a script: the project importable

from benchmarks.swarm_scale import default_priority, free_port, process_cpu_s  # noqa: E402

PAYLOAD_BYTES = 420  # a pose message with its 8 repeated samples

NODE = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
from launch.zenoh_config import client_config, open_session
ep, i, dt, duration = sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
got = [0]
s = open_session(client_config([ep]), f"floor node {i}")
try:
    pub = s.declare_publisher(f"floor/robot/{i}/pose")
    subs = [s.declare_subscriber(f"floor/robot/{i - 1}/pose", lambda _s: got.__setitem__(0, got[0] + 1))] if i else []
    payload = bytes(int(sys.argv[6]))
    start = time.time() + 1.0
    k = 0
    while True:
        due = start + k * dt
        if due - start > duration:
            break
        left = due - time.time()
        if left > 0:
            time.sleep(left)
        pub.put(payload)
        k += 1
    for x in subs:
        x.undeclare()
    pub.undeclare()
finally:
    s.close()
print(got[0])
"""


def measure(n: int, duration: float = 10.0, dt: float = 0.02) -> dict[str, Any]:
    """Total CPU (cores) of n bare nodes and of their router over the middle of a run of ``duration`` s."""
    from launch.processes import child_env

    ep = f"tcp/127.0.0.1:{free_port()}"
    env = child_env()
    # At normal priority, as the swarm it is the floor of, whatever priority its caller runs at.
    router = subprocess.Popen([sys.executable, "-m", "launch.router", "--listen", ep], env=env, cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, preexec_fn=default_priority)
    nodes: list[subprocess.Popen[str]] = []
    try:
        assert router.stdout is not None
        router.stdout.readline()
        nodes = [subprocess.Popen([sys.executable, "-c", NODE, str(ROOT), ep, str(i), repr(dt), repr(duration),
                                   str(PAYLOAD_BYTES)],
                                  env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                  preexec_fn=default_priority)
                 for i in range(n)]
        time.sleep(1.0 + min(3.0, duration / 4))  # started, connected, ticking
        window = duration / 2
        c0 = [process_cpu_s(p.pid) for p in nodes]
        r0, w0 = process_cpu_s(router.pid), time.monotonic()
        time.sleep(window)
        c1 = [process_cpu_s(p.pid) for p in nodes]
        r1, w1 = process_cpu_s(router.pid), time.monotonic()
        received = []
        for p in nodes:
            out, _ = p.communicate(timeout=duration + 30)
            received.append(int(out.strip() or 0))
    finally:
        for p in nodes:
            if p.poll() is None:
                p.kill()
                p.wait()
        router.terminate()
        try:
            router.wait(timeout=5)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait()
    wall = w1 - w0
    nodes_cores = sum(b - a for a, b in zip(c0, c1, strict=True)) / wall
    router_cores = (r1 - r0) / wall
    expected = (n - 1) * (int(duration / dt + 1e-9) + 1)  # puts per node: ticks 0 .. duration / dt
    return {
        "robots": n,
        "floor_cores_total": nodes_cores + router_cores,
        "floor_cores_per_process": nodes_cores / n,
        "floor_cores_router": router_cores,
        "floor_delivered_fraction": sum(received) / expected if expected else 1.0,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, nargs="+", default=[25, 50, 100])
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    rows = []
    for n in args.robots:
        r = measure(n, args.duration)
        rows.append(r)
        print(f"N={n:4d}  total {r['floor_cores_total']:.2f} cores (router {r['floor_cores_router']:.2f}, "
              f"{r['floor_cores_per_process']:.4f} per process), delivered {100 * r['floor_delivered_fraction']:.1f} %")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
