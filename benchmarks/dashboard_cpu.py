"""CPU of the dashboard process beside a swarm of N robots (default 100) running in real time.

    .venv/bin/python benchmarks/dashboard_cpu.py [--robots 100] [--seconds 30] [--browser] [--synthetic]

Starts ``swarm launch paper --robots N --dt DT --clock realtime --speed 1 --no-dashboard`` on a free loopback port,
then the dashboard (``python -m web``) as its own process, waits until the dashboard sees most robots ticking,
optionally opens it in headless Chromium (``--browser``: viser then also encodes and sends every update to a
client), and measures the dashboard's CPU from /proc/<pid>/stat (user + system time, every thread) over
``--seconds`` of wall time, cut in ``--windows`` parts.  Prints the median part as a percentage of one core,
with the dashboard's own frame rate and frame time (its ``--stats`` lines).  ``--synthetic`` replaces the N
robot processes by one process that publishes N robots' liveliness, poses and statuses (the same keys and
messages): on a busy 2-core machine, 100 robot processes leave the dashboard too little CPU to show what it
needs itself.  Every process it starts is stopped by PID at the end.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import itertools
import json
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
STATS = re.compile(r"stats: ([\d.]+) frames/s, frame ([\d.]+) ms, cpu ([\d.]+) %, robots (\d+), ok (\d+), "
                   r"clients (\d+)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (all its threads), from /proc/<pid>/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Proc:
    def __init__(self, argv: list[str], log: Path) -> None:
        from launch.parent_death import die_with_parent

        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.log_path = log
        self.log = log.open("wb")
        # In a session of its own a Ctrl-C at the terminal never reaches it, so it ends only when this process
        # stops it or, should this process die without doing so (SIGKILL), by the kernel's SIGTERM.
        self.p = subprocess.Popen(argv, stdout=self.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                  env=env, cwd=ROOT, start_new_session=True,
                                  preexec_fn=functools.partial(die_with_parent, os.getpid()))

    def text(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self) -> None:
        # SIGTERM, then SIGKILL of what is left of its tree, each process checked by its start time first: a
        # pid recorded before the stop may be another process's by the time it is killed.
        from launch.bench_faults import stop_tree

        try:
            stop_tree(self.p)
        finally:
            self.log.close()


def emit(n: int, connect: str, dt: float, topology: str) -> int:
    """``--emit``: one process that is N robots on the wire (liveliness, poses every dt, statuses at 4 Hz), so
    that the dashboard can be measured without the CPU of N robot processes beside it.  Each pose message
    repeats the robot's previous HISTORY_LEN samples, as a robot's does."""
    import math
    from collections import deque

    import zenoh

    from launch.zenoh_config import client_config
    from swarm.messages import HISTORY_LEN, PoseMessage, StatusMessage, alive_key, pose_key, status_key
    from swarm.scenario import load_scenario, with_generated_formation

    sc = with_generated_formation(load_scenario("paper"), topology, n)
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    with zenoh.open(client_config([connect])) as s:
        tokens = [s.liveliness().declare_token(alive_key(sc.name, r.id)) for r in sc.robots]
        pubs = [(s.declare_publisher(pose_key(sc.name, r.id)), s.declare_publisher(status_key(sc.name, r.id)))
                for r in sc.robots]
        delays = sc.tree.total_delay()
        epoch, k = time.time(), 0
        history: list[deque[tuple[float, ...]]] = [deque(maxlen=HISTORY_LEN) for _ in sc.robots]
        print("emitting", flush=True)
        while not stop[0]:
            t = k * dt
            for i, r in enumerate(sc.robots):
                tt = t - delays[i]
                x, y = math.sin(0.2 * tt), math.sin(0.1 * tt)
                th = math.atan2(0.1 * math.cos(0.1 * tt), 0.2 * math.cos(0.2 * tt))
                e = 0.1 * math.exp(-t / 20) * (1 + i % 3)
                msg = PoseMessage(id=r.id, k=k, t=t, w=time.time(), q=(x, y, th), u=(0.2, 0.05), e=(e, e, e),
                                  g=(x + e, y, th), o=None if r.parent is None else (e, e, e), h=tuple(history[i]))
                pubs[i][0].put(msg.encode())
                history[i].appendleft((k, t, x, y, th, 0.2, 0.05, 0.0))
                if k % max(1, round(0.25 / dt)) == 0:
                    st = StatusMessage(id=r.id, parent=r.parent, state="ok", k=k, t=t,
                                       counters={"ticks": k + 1.0, "delivered": float(k), "latency_p50_ms": 0.8})
                    pubs[i][1].put(st.encode())
            k += 1
            time.sleep(max(0.0, epoch + k * dt - time.time()))
        for tok in tokens:
            tok.undeclare()
    return 0


def last_stats(text: str) -> dict[str, float] | None:
    found = STATS.findall(text)
    if not found:
        return None
    keys = ("frames_per_s", "frame_ms", "cpu_self_percent", "robots", "ok", "clients")
    return dict(zip(keys, (float(v) for v in found[-1]), strict=True))


def measure(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    port, web_port = free_port(), free_port()
    n = args.robots
    scenario = ["paper", "--robots", str(n), "--topology", args.topology, "--duration", str(args.seconds + 600),
                "--dt", repr(args.dt)]
    swarm_argv = [sys.executable, "-c", "import sys; from swarm.cli import main; sys.exit(main())", "launch",
                  *scenario, "--clock", "realtime", "--speed", "1", "--no-dashboard", "--quiet",
                  "--listen", f"tcp/127.0.0.1:{port}", "--out", str(tmp / "run")]
    router_argv = [sys.executable, "-m", "launch.router", "--listen", f"tcp/127.0.0.1:{port}"]
    emit_argv = [sys.executable, str(Path(__file__).resolve()), "--emit", "--robots", str(n), "--topology",
                 args.topology, "--dt", repr(args.dt), "--connect", f"tcp/127.0.0.1:{port}"]
    web_argv = [sys.executable, "-m", "web", *scenario, "--connect", f"tcp/127.0.0.1:{port}",
                "--port", str(web_port), "--stats", "5", *(["--no-labels"] if args.no_labels else [])]
    procs: list[Proc] = []
    browser_ctx: Any = None
    try:
        if args.synthetic:
            procs.append(Proc(router_argv, tmp / "router.log"))
            time.sleep(1.0)
            swarm = Proc(emit_argv, tmp / "emit.log")
        else:
            swarm = Proc(swarm_argv, tmp / "launch.log")
        procs.append(swarm)
        time.sleep(2.0)
        dash = Proc(web_argv, tmp / "dashboard.log")
        procs.append(dash)
        t_start = time.monotonic()
        while True:
            st = last_stats(dash.text())
            if st is not None and st["ok"] >= 0.9 * n:
                break
            if dash.p.poll() is not None or swarm.p.poll() is not None or time.monotonic() - t_start > args.timeout:
                raise RuntimeError(f"the swarm did not come up (dashboard: {st}):\n{dash.text()[-2000:]}\n"
                                   f"{swarm.text()[-2000:]}")
            time.sleep(1.0)
        up_after = time.monotonic() - t_start
        if args.browser:
            from playwright.sync_api import sync_playwright

            browser_ctx = sync_playwright().start()
            b = browser_ctx.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            page = b.new_page(viewport={"width": 1400, "height": 900})
            page.set_default_timeout(120_000)
            page.goto(f"http://127.0.0.1:{web_port}")
            page.get_by_role("button", name="Pause").wait_for()
            time.sleep(5.0)  # the first frames and the scene's replay
        # The window is cut in ``--windows`` parts and the median part is the figure: other processes on the
        # 2-core machine (the emulator, the router, Chromium) move single windows by several points.
        marks = [(cpu_seconds(dash.p.pid), time.monotonic())]
        for _ in range(args.windows):
            time.sleep(args.seconds / args.windows)
            marks.append((cpu_seconds(dash.p.pid), time.monotonic()))
        parts = [100.0 * (c1 - c0) / (w1 - w0) for (c0, w0), (c1, w1) in itertools.pairwise(marks)]
        (c0, w0), (c1, w1) = marks[0], marks[-1]
        time.sleep(5.5)  # one more stats line, from inside the window
        st = last_stats(dash.text()) or {}
        return {
            "robots": n,
            "topology": args.topology,
            "dt": args.dt,
            "swarm": "one process emulating the robots" if args.synthetic else "swarm launch (one process a robot)",
            "browser": bool(args.browser),
            "seconds": round(w1 - w0, 2),
            "dashboard_cpu_percent_of_one_core": round(statistics.median(parts), 1),
            "dashboard_cpu_percent_windows": [round(x, 1) for x in parts],
            "dashboard_cpu_percent_whole": round(100.0 * (c1 - c0) / (w1 - w0), 1),
            "swarm_up_after_s": round(up_after, 1),
            "last_stats": st,
            "cores": os.cpu_count(),
            "load_average": os.getloadavg(),
        }
    finally:
        if browser_ctx is not None:
            with contextlib.suppress(Exception):
                browser_ctx.stop()
        for p in reversed(procs):
            p.stop()


def _on_sigterm(signum: int, frame: Any) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=100)
    p.add_argument("--topology", default="chain", choices=("chain", "tree", "star"))
    p.add_argument("--dt", type=float, default=0.05,
                   help="the robots' tick (default 0.05 s: 100 robot processes at the paper's 100 Hz need more "
                   "than 2 cores; the dashboard's work does not depend on it, it draws one sample per robot a frame)")
    p.add_argument("--seconds", type=float, default=30.0, help="measuring window (wall s)")
    p.add_argument("--windows", type=int, default=3,
                   help="parts of the window; the figure is the median part's CPU (default 3)")
    p.add_argument("--browser", action="store_true", help="keep a headless Chromium on the dashboard meanwhile")
    p.add_argument("--timeout", type=float, default=240.0, help="s to wait for the swarm to come up")
    p.add_argument("--synthetic", action="store_true",
                   help="instead of N robot processes, one process publishes N robots' poses, statuses and "
                   "liveliness (the same keys and messages): the dashboard's CPU without N processes beside it")
    p.add_argument("--no-labels", action="store_true", help="the dashboard without its robot labels (what they cost)")
    p.add_argument("--json", type=Path, help="also write the result here")
    p.add_argument("--emit", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--connect", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.emit:
        return emit(args.robots, args.connect, args.dt, args.topology)
    with tempfile.TemporaryDirectory(prefix="dashboard-cpu-") as tmp:
        res = measure(args, Path(tmp))
    st = res["last_stats"]
    print(f"dashboard with {res['robots']} robots ({res['swarm']}; {res['topology']}, real time, dt {res['dt']:g} s, "
          f"{'one headless Chromium' if res['browser'] else 'no browser'} connected): "
          f"{res['dashboard_cpu_percent_of_one_core']:.1f} % of one core, the median of "
          f"{', '.join(f'{x:.1f}' for x in res['dashboard_cpu_percent_windows'])} "
          f"({res['dashboard_cpu_percent_whole']:.1f} over the whole {res['seconds']:.0f} s)")
    if st:
        print(f"  its own figures: {st['frames_per_s']:.1f} frames/s, {st['frame_ms']:.1f} ms per frame, "
              f"{st['ok']:.0f}/{st['robots']:.0f} robots ok, {st['clients']:.0f} browser(s)")
    print(f"  machine: {res['cores']} cores, load average {', '.join(f'{x:.1f}' for x in res['load_average'])}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    # SIGTERM (`swarm bench`'s timeout) unwinds like Ctrl-C, so that measure's finally stops the processes it
    # started; a second one is ignored rather than cut that short.  (``--emit`` sets its own.)
    signal.signal(signal.SIGTERM, _on_sigterm)
    sys.exit(main())
