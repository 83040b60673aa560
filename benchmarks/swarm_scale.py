"""How many robots one machine runs in real time: ``swarm launch --robots N`` at 50 Hz, measured.

For each N it runs a generated chain for the given duration with no dashboard and prints total CPU (all
processes of the run, the launcher's included, in cores), memory per robot (RSS and PSS), the router's CPU,
the deadline-miss rate (a tick a robot skipped to catch up counts as missed), the fraction of samples
delivered, one-way latency p50/p99 (median and worst over robots) and the time from ``swarm launch`` to every
robot ticking; beside it, the same N as bare Zenoh processes (``benchmarks/zenoh_floor.py``: publish and
subscribe at the same rate, no control), the floor under the swarm's CPU.  A benchmark, not a test:

    .venv/bin/python benchmarks/swarm_scale.py [--robots 10 50 100 200] [--duration 20] [--json FILE]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # run as a script: the project's packages beside this folder
CLK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _descendants(pid: int) -> dict[int, str]:
    """pid -> what every process below pid is: "router", "robot" (``python -m agents``, or forked by the launcher's
    zygote) or "other"."""
    parents: dict[int, int] = {}
    for e in Path("/proc").iterdir():
        if e.name.isdigit():
            try:
                parents[int(e.name)] = int((e / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except OSError:
                pass
    cmdlines: dict[int, str] = {}
    out, frontier = {}, [pid]
    while frontier:
        p = frontier.pop()
        for c, pp in parents.items():
            if pp == p and c not in out:
                try:
                    cmdlines[c] = (Path(f"/proc/{c}/cmdline").read_bytes().replace(b"\0", b" ")).decode()
                except OSError:
                    cmdlines[c] = ""
                cmd = cmdlines[c]
                out[c] = ("router" if "launch.router" in cmd else
                          "robot" if " agents " in cmd or "launch.zygote" in cmdlines.get(p, "") else "other")
                frontier.append(c)
    return out


def process_cpu_s(pid: int) -> float:
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / CLK
    except OSError:
        return 0.0


def default_priority() -> None:
    """A child's ``preexec_fn``: the measured processes at normal priority, whatever the sampler runs at."""
    # Run under ``nice`` an unprivileged caller cannot go back to 0: its children then keep its priority,
    # rather than not starting at all.
    with contextlib.suppress(PermissionError):
        os.setpriority(os.PRIO_PROCESS, 0, 0)


def _machine_busy_s() -> float:
    """CPU seconds the whole machine has spent busy (every core; /proc/stat: all but idle and iowait)."""
    f = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    ticks = [int(x) for x in f]
    return (sum(ticks[:8]) - ticks[3] - ticks[4]) / CLK


def _mem_kb(pid: int) -> tuple[float, float]:
    rss = pss = 0.0
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Rss:"):
                rss = float(line.split()[1])
            elif line.startswith("Pss:"):
                pss = float(line.split()[1])
    except OSError:
        pass
    return rss, pss


def run_figures(counters: dict[str, dict[str, Any]], parent_of: dict[str, str | None]) -> dict[str, Any]:
    """Deadline misses and delivered samples of a run, from its robots' counters (``<id>.json``).

    A skipped tick (a robot far behind jumps to the current tick, ``agents/node.py``) is a tick it should have
    run and did not: a miss, and a tick of the run.  Left out of both, a swarm that stalls and jumps ahead
    would read as keeping its deadlines.  For the same reason the samples a follower should have had are all
    the ticks its parent should have run, skipped ones included."""
    ticks = sum(c["ticks"] for c in counters.values())
    skipped = sum(c.get("skipped_ticks", 0) for c in counters.values())
    misses = sum(c["deadline_misses"] for c in counters.values())
    expected = sum(counters[p]["ticks"] + counters[p].get("skipped_ticks", 0)
                   for r, p in parent_of.items() if r in counters and p in counters)
    delivered = sum(c["delivered"] for r, c in counters.items() if parent_of.get(r))
    # Latency over the followers that received anything: one without a sample has no percentiles (null in
    # summary.json, NaN in a robot's own counters), and a NaN in a sort or a max makes its result depend on
    # where the NaN happened to be.
    followers = [c for r, c in counters.items() if parent_of.get(r)]
    p50 = sorted(float(c["latency_p50_ms"]) for c in followers if _finite(c.get("latency_p50_ms")))
    p99 = [float(c["latency_p99_ms"]) for c in followers if _finite(c.get("latency_p99_ms"))]
    return {"deadline_miss_rate": (misses + skipped) / max(1, ticks + skipped),
            "delivered_fraction": delivered / max(1, expected), "skipped_ticks": skipped,
            "latency_p50_ms": p50[len(p50) // 2] if p50 else float("nan"),
            "latency_p99_ms_worst": max(p99) if p99 else float("nan")}


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and math.isfinite(v)


def measure(n: int, duration: float, dt: float = 0.02, speed: float = 1.0) -> dict[str, Any]:
    out = Path(tempfile.mkdtemp(prefix=f"swarm-scale-{n}-"))
    port = free_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-c", "import sys; from swarm.cli import main; sys.exit(main())", "launch", "paper",
           "--robots", str(n), "--duration", repr(duration), "--dt", repr(dt), "--speed", repr(speed),
           "--no-dashboard", "--quiet", "--out", str(out), "--listen", f"tcp/127.0.0.1:{port}"]
    try:
        # stderr to a file, not a pipe: a launch that reports many failed robots must never block on a full pipe.
        with tempfile.TemporaryFile() as err_file:
            return _sample(out, n, duration, cmd, env, err_file)
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _sample(out: Path, n: int, duration: float, cmd: list[str], env: dict[str, str], err_file: Any) -> dict[str, Any]:
    from launch.processes import stop_process

    t0 = time.monotonic()
    priority = os.getpriority(os.PRIO_PROCESS, 0)
    proc = subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err_file,
                            preexec_fn=default_priority)
    mem: dict[int, tuple[float, float]] = {}
    # The launcher's own CPU (it starts, watches and stops the rest) is the run's too, and _descendants gives
    # only what is below it.
    kinds: dict[int, str] = {proc.pid: "other"}
    started = None
    first_tick: float | None = None
    last_cpu: dict[int, float] = {}
    try:
        with contextlib.suppress(PermissionError):
            # Above the swarm it measures (its processes, started before this, keep their priority): a starved
            # sampler reads the window late.  Restored below: what runs after this in the same process (the
            # bare-Zenoh floor, the other parts of `swarm bench`, their yardsticks) must not run above normal.
            os.setpriority(os.PRIO_PROCESS, 0, -10)
        while proc.poll() is None:
            time.sleep(0.5)
            # Scan /proc until every robot is known (nothing new starts afterwards), then sample only those.
            if sum(1 for k in kinds.values() if k == "robot") < n:
                for pid, kind in _descendants(proc.pid).items():
                    kinds.setdefault(pid, kind)
            robots = out / "robots"
            records = list(robots.glob("*.csv")) if robots.exists() else []
            if first_tick is None and any(p.stat().st_size > 0 for p in records):
                # The shared epoch has come (every robot ticks from it): CPU is counted from here for `duration`.
                first_tick = time.monotonic()
                cpu_mark = {pid: process_cpu_s(pid) for pid in kinds}
                wall_mark = last_wall = first_tick
                busy_mark = last_busy = _machine_busy_s()
            if started is None and len(records) >= n and all(p.stat().st_size > 0 for p in records):
                started = time.monotonic() - t0
            if first_tick is not None and not mem and time.monotonic() >= first_tick + duration / 2:
                # Memory once, mid-run: PSS walks every page table, too heavy to read twice a second.
                mem = {pid: _mem_kb(pid) for pid, kind in kinds.items() if kind == "robot"}
            if first_tick is not None and time.monotonic() <= first_tick + duration:
                for pid in kinds:
                    # A process that has exited reads 0: keep the last figure it showed.
                    last_cpu[pid] = max(last_cpu.get(pid, cpu_mark.get(pid, 0.0)), process_cpu_s(pid))
                last_wall = time.monotonic()
                last_busy = _machine_busy_s()
    finally:
        try:
            stop_process(proc, grace=10)  # killed, its children end with it (PR_SET_PDEATHSIG)
        finally:
            with contextlib.suppress(PermissionError):
                os.setpriority(os.PRIO_PROCESS, 0, priority)
    if not (out / "summary.json").exists():
        # The launch itself failed (e.g. robots that never reached the router): say why, measure nothing.
        err_file.seek(0)
        err = err_file.read().decode(errors="replace").strip().splitlines()
        nan = float("nan")
        return {"robots": n, "cpu_cores_total": nan, "machine_busy_cores": nan, "cpu_cores_robots": nan,
                "cpu_cores_router": nan,
                "rss_mib_per_robot": nan, "pss_mib_per_robot": nan, "deadline_miss_rate": 1.0,
                "delivered_fraction": 0.0, "skipped_ticks": 0, "latency_p50_ms": nan, "latency_p99_ms_worst": nan,
                "startup_s": None,
                "failed": [f"swarm launch exited {proc.returncode}: {err[-1][:160] if err else 'no output'}"]}
    summary = json.loads((out / "summary.json").read_text())
    counters = summary["counters"]
    span = max(1e-9, last_wall - wall_mark) if first_tick is not None else float("nan")
    cpu_by = {"robot": 0.0, "router": 0.0, "other": 0.0}
    for pid, kind in kinds.items():
        if first_tick is not None and pid in cpu_mark:
            cpu_by[kind] += last_cpu.get(pid, cpu_mark[pid]) - cpu_mark[pid]
    parent_of = {rid: r["parent"] for rid, r in summary["robots"].items()}
    figures = run_figures(counters, parent_of)
    rss = [m[0] for m in mem.values()]
    pss = [m[1] for m in mem.values()]
    result = {
        "robots": n,
        "cpu_cores_total": sum(cpu_by.values()) / span,
        # The whole machine's busy cores over the same span: the check on the per-process sum, which misses
        # what processes spend before they are first seen or after their last reading.
        "machine_busy_cores": (last_busy - busy_mark) / span if first_tick is not None else float("nan"),
        "cpu_cores_robots": cpu_by["robot"] / span,
        "cpu_cores_router": cpu_by["router"] / span,
        "rss_mib_per_robot": sum(rss) / max(1, len(rss)) / 1024,
        "pss_mib_per_robot": sum(pss) / max(1, len(pss)) / 1024,
        **figures,
        "startup_s": started,
        "failed": summary.get("failed", []),
    }
    return result


def _ms(v: float, digits: int) -> str:
    return f"{v:.{digits}f}" if math.isfinite(v) else "-"  # no follower received a sample


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console
    from rich.table import Table

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, nargs="+", default=[10, 50, 100, 200])
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--dt", type=float, default=0.02)
    p.add_argument("--json", type=Path)
    p.add_argument("--no-floor", action="store_true",
                   help="skip the bare-Zenoh floor (benchmarks/zenoh_floor.py) measured beside each N")
    args = p.parse_args(argv)
    console = Console()
    rows = []
    for n in args.robots:
        console.print(f"running {n} robots for {args.duration:g} s at {1 / args.dt:g} Hz ...")
        r = measure(n, args.duration, args.dt)
        if not args.no_floor:
            from benchmarks import zenoh_floor

            r.update(zenoh_floor.measure(n, min(args.duration, 10.0), args.dt))
        rows.append(r)
    t = Table(title=f"swarm launch --robots N, real time at {1 / args.dt:g} Hz, {args.duration:g} s")
    for col in ("N", "CPU (cores)", "machine busy", "router CPU", "RSS/robot MiB", "PSS/robot MiB", "deadline misses",
                "delivered", "latency p50 ms", "p99 ms (worst)", "startup s", "bare Zenoh floor (cores)"):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(str(r["robots"]), f"{r['cpu_cores_total']:.2f}", f"{r['machine_busy_cores']:.2f}",
                  f"{r['cpu_cores_router']:.2f}",
                  f"{r['rss_mib_per_robot']:.1f}", f"{r['pss_mib_per_robot']:.1f}",
                  f"{100 * r['deadline_miss_rate']:.2f} %", f"{100 * r['delivered_fraction']:.2f} %",
                  _ms(r["latency_p50_ms"], 2), _ms(r["latency_p99_ms_worst"], 1),
                  "-" if r["startup_s"] is None else f"{r['startup_s']:.1f}",
                  f"{r['floor_cores_total']:.2f}" if "floor_cores_total" in r else "-")
    console.print(t)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
