"""``swarm bench``: every benchmark of the project in one go, one table, stable names for ``--json``.

Each figure is printed beside its reference measured in the same run (these machines are noisy), and beside
its target.  ``--quick`` keeps the whole under about two minutes; the full run takes about ten.
``swarm bench faults`` runs the fault benchmark on its own.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from launch.bench_faults import run_stopping_all, swarm_argv
from launch.out_dir import output_file_problem
from swarm.cli import project_root
from swarm.record import json_text


def add_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "bench",
        help="run the project's benchmarks and print one table",
        description="Run every benchmark (simulator speed beside a per-robot loop, pose latency beside bare Zenoh, "
        "the largest swarm that keeps real time at 50 Hz, lockstep speed, dashboard CPU, start-up) and print one "
        "table; --json writes the same figures with stable names. `swarm bench faults` runs the fault benchmark.",
    )
    p.add_argument("--quick", action="store_true", help="short runs (under about 2 minutes)")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")
    p.add_argument("--skip", action="append", default=[], choices=("sim", "latency", "scale", "lockstep",
                                                                       "dashboard"), help="leave a part out")
    p.set_defaults(run=run)
    p.add_subparsers(dest="bench", required=False, metavar="BENCHMARK")  # swarm bench faults joins here
    return p


def _swarm(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    # Past the timeout the launcher gets SIGTERM, to stop its children in order, before anything is killed.
    return run_stopping_all(swarm_argv(*args), timeout)


def _lockstep(robots: int | None, duration: float, port: int) -> tuple[float, float]:
    """Simulated seconds per wall second of a lockstep run: of its ticking (from the end of the first tick to the
    end of the last, the launch's summary), and end to end (the whole `swarm launch` command, start-up included)."""
    with tempfile.TemporaryDirectory(prefix="swarm-bench-lockstep-") as tmp:
        args = ["launch", "paper", "--clock", "lockstep", "--no-dashboard", "--quiet", "--duration", repr(duration),
                "--out", tmp, "--listen", f"tcp/127.0.0.1:{port}"]
        if robots is not None:
            args += ["--robots", str(robots)]
        t0 = time.perf_counter()
        res = _swarm(*args)
        wall = time.perf_counter() - t0
        if res.returncode != 0:
            raise RuntimeError(f"lockstep run exited {res.returncode}: {_last_line(res.stderr) or 'no output'}")
        ticking = json.loads((Path(tmp) / "summary.json").read_text())["ticking_wall_s"]
        return duration / ticking, duration / wall


def _port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Stages:
    """Says which benchmark runs, and how long each took once it is done (the full run takes minutes), with the
    yardstick (``benchmarks/machine_speed.py``) just before and just after it: this machine's speed can halve or
    double from one part to the next, so each part's figures are read beside the speed it ran at."""

    def __init__(self, console: Console) -> None:
        self.console, self.name, self.t0, self.speed0 = console, "", 0.0, 0.0
        self.speeds: dict[str, list[float]] = {}  # stage -> [python_loop_ms before, after]

    def begin(self, name: str) -> None:
        after = self.end()  # the previous part's closing yardstick is this one's opening one
        self.console.print(f"{name} ...")
        self.speed0 = after if after is not None else _python_loop_ms()
        self.name, self.t0 = name, time.perf_counter()

    def end(self) -> float | None:
        """Close the running part, if any; returns the yardstick taken after it."""
        if not self.name:
            return None
        wall = time.perf_counter() - self.t0
        after = _python_loop_ms()
        self.speeds[self.name] = [self.speed0, after]
        self.console.print(f"  {self.name}: {wall:.0f} s; yardstick {self.speed0:.1f} -> {after:.1f} ms")
        self.name = ""
        return after


def _python_loop_ms() -> float:
    from benchmarks import machine_speed

    return machine_speed.python_loop_ms()


def _last_line(text: str | bytes | None) -> str:
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    lines = [line.strip() for line in (text or "").splitlines() if line.strip()]
    return lines[-1] if lines else ""


def failure_reason(exc: BaseException) -> str:
    """One line for a part that raised: what went wrong and, when a child process failed, the last line it
    wrote on stderr (usually its own error; ``subprocess``'s exceptions keep it out of their message)."""
    if isinstance(exc, subprocess.CalledProcessError):
        head = f"a child exited {exc.returncode}"
    elif isinstance(exc, subprocess.TimeoutExpired):
        head = f"a child timed out after {exc.timeout:.0f} s"
    else:
        text = str(exc).strip().splitlines()
        head = f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
    err = _last_line(getattr(exc, "stderr", None))
    if err and err not in head:
        head += f" ({err})"
    return head[:200]


class _Parts:
    """Runs each part so that one that raises is a failed row (and a ``failed`` entry in the JSON) with its
    reason, and the others still run: a whole run of minutes is not lost to one part."""

    def __init__(self, rows: list[tuple[str, str, str, str]], fig: dict[str, Any]) -> None:
        self.rows, self.fig = rows, fig

    def run(self, name: str, part: Callable[[], None]) -> bool:
        try:
            part()
        except Exception as exc:
            self.fail(name, failure_reason(exc))
            return False
        return True

    def fail(self, name: str, reason: str) -> None:
        self.fig.setdefault("failed", {})[name] = reason
        self.rows.append((name, "failed", escape(reason), "[red]failed[/]"))


def run(args: argparse.Namespace) -> int:
    problem = None if args.json is None else output_file_problem(args.json, "--json")
    if problem is not None:  # said before the minutes of work, not after them
        print(f"swarm: {problem}", file=sys.stderr)
        return 2
    root = str(project_root())
    if root not in sys.path:
        sys.path.insert(0, root)
    console = Console()
    stages = _Stages(console)
    t_start = time.perf_counter()
    quick = bool(args.quick)
    fig: dict[str, Any] = {"quick": quick, "load_average_start": os.getloadavg()[0]}
    rows: list[tuple[str, str, str, str]] = []  # name, value, reference / target, verdict
    parts = _Parts(rows, fig)
    from benchmarks import machine_speed

    # The machine's own speed, before and after: the absolute figures of two runs compare once divided by it.
    speed_start = machine_speed.measure()

    def ok(flag: bool) -> str:
        return "[green]met[/]" if flag else "[red]not met[/]"

    def sim() -> None:
        from benchmarks import sim_speed

        s = sim_speed.run(quick=quick)
        fig["core_step_us"] = s["core_step_us"]
        rows.append(("core_step_us", f"{s['core_step_us']:.1f}", "one robot, scalar path", ""))
        for r in s["rows"]:
            n = r["n"]
            fig[f"sim_robot_steps_per_s_{n}"] = r["vectorised_robot_steps_per_s"]
            fig[f"sim_speedup_vs_loop_{n}"] = r["speedup"]
            rows.append((f"sim_robot_steps_per_s (N={n})", f"{r['vectorised_robot_steps_per_s']:.3g}",
                         f"loop {r['loop_robot_steps_per_s']:.3g}: x{r['speedup']:.0f}", ""))
        t = s["targets"]
        fig.update({"sim_paper_1ms_s": t["paper_1ms_s"], "sim_chain1000_60s_s": t["chain1000_60s_s"]})
        rows.append(("sim_paper_1ms_s", f"{t['paper_1ms_s']:.2f}", "<= 2 s", ok(t["paper_1ms_ok"])))
        rows.append(("sim_chain1000_60s_s", f"{t['chain1000_60s_s']:.2f}", "<= 2 s", ok(t["chain1000_60s_ok"])))
        rows.append(("sim_robot_steps_per_s (N=10000)", f"{t['rate_10000']:.3g}", ">= 1e7", ok(t["rate_10000_ok"])))

    def latency_part() -> None:
        from benchmarks import latency

        lat = latency.measure(200 if quick else 2000)
        fig.update(lat)
        rows.append(("pose_latency_us_p50", f"{lat['pose_latency_us_p50']:.0f}",
                     f"bare Zenoh {lat['raw_zenoh_latency_us_p50']:.0f}", ""))
        rows.append(("pose_latency_us_p99", f"{lat['pose_latency_us_p99']:.0f}",
                     f"bare Zenoh {lat['raw_zenoh_latency_us_p99']:.0f}", ""))
        rows.append(("latency_ratio_vs_raw_zenoh", f"{lat['latency_ratio_vs_raw_zenoh']:.2f}", "<= 1.3 at p50",
                     ok(lat["latency_ratio_vs_raw_zenoh"] <= 1.3)))
        rows.append(("pose_latency_woken_us_p50", f"{lat['pose_latency_woken_us_p50']:.0f}",
                     f"x{lat['latency_ratio_woken_vs_raw_zenoh']:.2f} bare Zenoh, woken thread (lockstep)", ""))
        rows.append(("codec_us", f"{lat['codec_us']:.1f}", "encode + decode + validate", ""))

    def lockstep() -> None:
        paper, paper_e2e = _lockstep(None, 20.0 if quick else 80.0, _port())
        fig.update({"lockstep_speedup_paper": paper, "lockstep_speedup_paper_end_to_end": paper_e2e})
        rows.append(("lockstep_speedup (paper)", f"{paper:.1f}x", ">= 20x real time", ok(paper >= 20)))
        rows.append(("lockstep_speedup (paper, end to end)", f"{paper_e2e:.1f}x",
                     "the whole `swarm launch`, start-up included", ""))

    def lockstep_chain() -> None:
        chain, chain_e2e = _lockstep(50, 2.5 if quick else 20.0, _port())
        fig.update({"lockstep_speedup_chain50": chain, "lockstep_speedup_chain50_end_to_end": chain_e2e})
        rows.append(("lockstep_speedup (chain of 50)", f"{chain:.1f}x", f"end to end {chain_e2e:.1f}x", ""))

    def scale_part() -> None:
        from benchmarks import swarm_scale, zenoh_floor

        sizes = [10, 25, 50] if quick else [10, 25, 50, 100, 150, 200, 250]
        duration = 3.0 if quick else 20.0
        best = 0
        scale: list[dict[str, Any]] = []
        fig["scale"] = scale
        for n in sizes:
            stages.begin(f"real time at 50 Hz with {n} robots")
            got: dict[str, Any] = {}

            def one(n: int = n, got: dict[str, Any] = got) -> None:
                got.update(swarm_scale.measure(n, duration, 0.02))
                # The same N as bare Zenoh processes (publish + subscribe at 50 Hz, no control): the floor
                # under the swarm's CPU, measured beside it.
                got.update(zenoh_floor.measure(n, min(duration, 10.0)))

            name = f"realtime_50hz (N={n})"
            if not parts.run(name, one):
                break  # a size that cannot be measured has not kept real time: the search ends as on a miss
            r = got
            scale.append(r)
            if r.get("failed"):  # the swarm itself failed (a robot, the router, the launch): no figure to read
                parts.fail(name, "; ".join(map(str, r["failed"])))
                break
            good = r["deadline_miss_rate"] < 0.01 and r["delivered_fraction"] >= 0.99 and not r["failed"]
            skipped = f", skipped {r['skipped_ticks']}" if r.get("skipped_ticks") else ""
            rows.append((name, f"misses {100 * r['deadline_miss_rate']:.2f} %{skipped}, delivered "
                         f"{100 * r['delivered_fraction']:.1f} %", f"CPU {r['cpu_cores_total']:.2f} cores (machine "
                         f"{r['machine_busy_cores']:.2f}, router {r['cpu_cores_router']:.2f}; bare Zenoh floor "
                         f"{r['floor_cores_total']:.2f}), PSS "
                         f"{r['pss_mib_per_robot']:.1f} MiB/robot", ok(good)))
            if good:
                best = n
            elif n > 10:
                break
        fig["max_robots_realtime_50hz"] = best
        rows.append(("max_robots_realtime_50hz", str(best), ">= 100", ok(best >= 100)))
        starts = {r["robots"]: r for r in scale}
        if not quick and 100 not in starts:
            # The search stopped below 100: start 100 robots once more, for the start-up figure only.
            stages.begin("start-up of 100 robots")

            def start100() -> None:
                starts[100] = swarm_scale.measure(100, 3.0, 0.02)

            parts.run("startup_s (N=100)", start100)
        for n in (10, 100):
            start = starts.get(n)
            if start is not None and start["startup_s"] is not None:
                fig[f"startup_s_{n}"] = start["startup_s"]
                rows.append((f"startup_s (N={n})", f"{start['startup_s']:.1f}", "launch to all ticking", ""))

    def dashboard() -> None:
        from benchmarks.dashboard_cpu import CHROMIUM
        from benchmarks.swarm_scale import default_priority

        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "d.json"
            # One process publishes 100 robots' messages (--synthetic): 100 robot processes do not fit on this
            # machine beside a dashboard (see realtime_50hz), and the figure is the dashboard's own cost.  The
            # full run also connects a headless Chromium, so that viser encodes and sends every update.
            cmd = [sys.executable, str(project_root() / "benchmarks" / "dashboard_cpu.py"), "--robots", "100",
                   "--seconds", "4" if quick else "30", "--json", str(out), "--synthetic"]
            if not quick and Path(CHROMIUM).exists():
                cmd.append("--browser")
            # Its whole tree is stopped on a timeout (its children are in sessions of their own), and it runs
            # at normal priority as the swarm does, whatever this process runs at.
            res = run_stopping_all(cmd, 600, preexec_fn=default_priority)
            if res.returncode != 0 or not out.exists():
                raise RuntimeError(f"dashboard_cpu.py exited {res.returncode}: {_last_line(res.stderr) or 'no output'}")
            d = json.loads(out.read_text())
        fig["dashboard_cpu_percent"] = d["dashboard_cpu_percent_of_one_core"]
        st = d.get("last_stats") or {}
        fig["dashboard_frames_per_s"] = st.get("frames_per_s", 0.0)
        shown = (f"{st.get('frames_per_s', 0.0):.1f} frames/s, {st.get('ok', 0):.0f}/{st.get('robots', 0):.0f} "
                 f"robots, {st.get('clients', 0):.0f} browser(s)")
        good = fig["dashboard_cpu_percent"] < 25 and fig["dashboard_frames_per_s"] >= 19
        rows.append(("dashboard_cpu_percent (100 robots)", f"{fig['dashboard_cpu_percent']:.1f}",
                     f"< 25 % of a core at 20 frames/s; {shown}", ok(good)))

    plan: list[tuple[str, str, str, Callable[[], None]]] = [  # --skip name, stage, row if it fails, part
        ("sim", "simulator speed", "simulator speed", sim),
        ("latency", "pose latency", "pose latency", latency_part),
        ("lockstep", "lockstep speed", "lockstep_speedup (paper)", lockstep),
        ("lockstep", "", "lockstep_speedup (chain of 50)", lockstep_chain),
        ("scale", "", "real time at 50 Hz", scale_part),
        ("dashboard", "dashboard CPU", "dashboard_cpu_percent (100 robots)", dashboard),
    ]
    interrupted = False
    try:
        for skip, stage, name, part in plan:
            if skip in args.skip:
                continue
            if stage:
                stages.begin(stage)
            parts.run(name, part)
    except KeyboardInterrupt:
        # What was measured so far is still printed and written; the parts' own finally blocks have stopped
        # their processes.
        interrupted = True
        fig["interrupted"] = True
        rows.append(("interrupted", "Ctrl-C", "the parts after this did not run", "[red]failed[/]"))

    stages.end()
    speed_end = machine_speed.measure()
    for name in ("python_loop_ms", "numpy_sin_ns"):
        fig[f"machine_{name}_start"], fig[f"machine_{name}_end"] = speed_start[name], speed_end[name]
    fig["machine_python_loop_ms_by_stage"] = stages.speeds
    rows.append(("machine_speed (start -> end)",
                 f"{speed_start['python_loop_ms']:.1f} -> {speed_end['python_loop_ms']:.1f} ms; "
                 f"{speed_start['numpy_sin_ns']:.1f} -> {speed_end['numpy_sin_ns']:.1f} ns",
                 "a fixed Python loop; numpy's sine per element: absolute figures scale with these", ""))
    fig["load_average_end"] = os.getloadavg()[0]
    table = Table(title=f"swarm bench{' --quick' if quick else ''} (load average {fig['load_average_start']:.1f} "
                  f"-> {fig['load_average_end']:.1f}, {os.cpu_count()} cores)")
    for col in ("figure", "value", "reference / target", "verdict"):
        table.add_column(col)
    for r in rows:
        table.add_row(*r)
    console.print(table)
    console.print(f"swarm bench{' --quick' if quick else ''}: {time.perf_counter() - t_start:.0f} s in all")
    if args.json:
        args.json.write_text(json_text(fig, default=float))
    if interrupted:
        return 130
    return 1 if fig.get("failed") else 0
