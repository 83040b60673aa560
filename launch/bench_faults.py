"""``swarm bench faults``: the paper's swarm under link faults and a dead robot, measured against the fault-free run.

Each case is one real ``swarm launch`` of the paper scenario (one process per robot over Zenoh, on a free
loopback port), in lockstep (seeded: the same figures every run, but for the restart's child, whose hold ends
when it sees its parent again, on the wall clock) and in real time at dt = 0.02 s.  For every
follower it reports the RMS of |(e1, e2)| over the last 20 s and its ratio to the fault-free run's, the time
to detect and the time to recover (defined in docs/faults.md), the share of ticks spent braking, and the
closest approach of any two robots (a killed robot stays where it died).  ``--quick``: lockstep only, 40 s.

The per-robot records and counters a launch writes (``DIR/robots/<id>.csv`` and ``<id>.json``) are all this
reads; ``analyse_run`` is shared with tests/test_faults_swarm.py.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Collection
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from launch.processes import child_env, stop_process
from swarm.cli import project_root
from swarm.messages import LOCKSTEP_WINDOW
from swarm.record import RMS_WINDOW
from swarm.scenario import Scenario, load_scenario, with_overrides

REALTIME_DT = 0.02  # s: real-time runs tick at 50 Hz to keep the CPU low
QUICK_DURATION = 40.0
FULL_DURATION = 60.0
FOLLOWERS = ("s1", "s2")
BRAKING = ("stale", "lost", "hold")  # modes in which a follower brakes instead of tracking
# How far behind its dying parent a lockstep child may be: the clock's window, and more.
LOCKSTEP_LEAD_TICKS = LOCKSTEP_WINDOW + 50


@dataclass(frozen=True)
class Case:
    """One run: its faults (``--fault``), a robot to kill (``ID@T``) and the failure policy keys."""

    name: str
    faults: tuple[str, ...] = ()
    kill: str | None = None
    policy: str = "stop"
    restart: bool = False
    window: tuple[float, float | None] | None = None  # (start, end) of the fault in s; end None: to the end
    clocks: tuple[str, ...] = ("lockstep", "realtime")


def cases(duration: float) -> list[Case]:
    """The benchmark's cases; one-off faults (blackout, kill) happen at a third of the run."""
    a = float(round(duration / 3))
    out = [Case("fault-free")]
    out += [Case(f"delay {d:g} s", (f"*:delay={d:g}",), window=(0.0, None)) for d in (0.1, 0.5, 1, 2, 2.9, 4)]
    out += [Case(f"drop {p * 100:.0f} %", (f"*:drop={p:g},seed=1",), window=(0.0, None)) for p in (0.1, 0.3, 0.5, 0.8)]
    out += [Case(f"burst {b:g} s, 20 %", (f"*:drop=0.2,burst={b:g},seed=1",), window=(0.0, None)) for b in (0.5, 2)]
    out += [
        Case("blackout 5 s, every link", (f"*:blackout={a:g}-{a + 5:g}",), window=(a, a + 5)),
        Case("blackout 5 s, m->s1 only", (f"m->s1:blackout={a:g}-{a + 5:g}",), window=(a, a + 5)),
        Case("s1 killed, stop", kill=f"s1@{a:g}", policy="stop"),
        Case("s1 killed, reattach", kill=f"s1@{a:g}", policy="reattach"),
        # In lockstep the clock holds the swarm while the robot restarts, and it goes on from its next tick.
        Case("s1 killed, restart", kill=f"s1@{a:g}", policy="stop", restart=True),
    ]
    return out


# --- running ----------------------------------------------------------------------------------------------


def free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def scenario_file(folder: Path, policy: str, restart: bool) -> Path:
    """The paper scenario with the failure policy keys set (a copy of the built-in file)."""
    text = resources.files("swarm.scenarios").joinpath("paper.toml").read_text()
    keys = f'on_parent_loss = "{policy}"\nrestart = {"true" if restart else "false"}\n'
    head, sep, tail = text.partition("\n[")  # top-level keys go before the first table
    path = folder / f"paper-{policy}{'-restart' if restart else ''}.toml"
    path.write_text(head + "\n" + keys + sep + tail)
    return path


def swarm_argv(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from swarm.cli import main; sys.exit(main())", *args]


def launch_case(case: Case, clock: str, duration: float, out: Path, scenario: Path,
                dt: float | None = None, timeout: float | None = None) -> subprocess.CompletedProcess[str]:
    """``swarm launch`` of one case into ``out`` (its own free port); returns the finished process."""
    argv = [str(scenario), "--clock", clock, "--duration", repr(duration), "--no-dashboard", "--quiet",
            "--out", str(out), "--listen", f"tcp/127.0.0.1:{free_port()}"]
    if dt is not None:
        argv += ["--dt", repr(dt)]
    for f in case.faults:
        argv += ["--fault", f]
    if case.kill:
        argv += ["--kill", case.kill]
    limit = timeout if timeout is not None else (300.0 if clock == "lockstep" else duration + 90.0)
    return run_stopping_all(swarm_argv("launch", *argv), limit)


def _stat(pid: int) -> tuple[int, str] | None:
    """(parent pid, start time) of a live process, from /proc; None if it is gone."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(f[1]), f[19]) if f[0] != "Z" else None


def descendants(pid: int) -> list[tuple[int, str]]:
    """(pid, start time) of every live process below pid."""
    parents: dict[int, int] = {}
    started: dict[int, str] = {}
    for e in Path("/proc").iterdir():
        if e.name.isdigit() and (st := _stat(int(e.name))) is not None:
            parents[int(e.name)], started[int(e.name)] = st
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out += [(c, started[c]) for c in kids]
        todo += kids
    return out


def run_stopping_all(argv: list[str], timeout: float,
                     preexec_fn: Callable[[], None] | None = None) -> subprocess.CompletedProcess[str]:
    """Run argv; past the timeout stop it (SIGTERM: the launcher stops its children) and SIGKILL whatever of its
    process tree is left, so that a hung run leaves nothing behind."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env(),
                            cwd=project_root(), stdin=subprocess.DEVNULL, preexec_fn=preexec_fn)
    try:
        out, err = proc.communicate(timeout=timeout)
        return subprocess.CompletedProcess(argv, proc.returncode, out, err)
    except subprocess.TimeoutExpired:
        stop_tree(proc)
        out, err = proc.communicate()
        return subprocess.CompletedProcess(argv, -1, out, (err or "") + f"\ntimed out after {timeout:.0f} s")
    except BaseException:  # Ctrl-C, a failing test: nothing may outlive the caller
        stop_tree(proc)
        raise


def stop_tree(proc: subprocess.Popen[Any]) -> None:
    """SIGTERM the launcher (it stops its children in order), then SIGKILL whatever of its tree is left."""
    tree = descendants(proc.pid)
    stop_process(proc, grace=10)
    for pid, started in tree:
        st = _stat(pid)
        if st is not None and st[1] == started:  # the same process, not a new one with a reused pid
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


# --- reading a run ----------------------------------------------------------------------------------------


@dataclass
class RobotRun:
    """One robot's own record: ticks k, times, positions, |(e1,e2)|, and its counters (None if it wrote none)."""

    k: np.ndarray
    t: np.ndarray
    xy: np.ndarray
    e12: np.ndarray
    counters: dict[str, Any] | None

    def modes(self, t: np.ndarray) -> np.ndarray:
        """The robot's mode at each time of t (from the mode changes in its counters; "ok" without them)."""
        out = np.full(len(t), "ok", dtype=object)
        for when, what in (self.counters or {}).get("events", []):
            if not what.startswith(("reattached", "fault", "clear_faults")):  # those are no modes
                out[t >= when - 1e-9] = what
        return out


def read_robot(folder: Path, rid: str, dt: float) -> RobotRun:
    rows = []
    path = folder / f"{rid}.csv"
    if path.exists():
        with path.open(newline="") as f:
            rows = [r for r in csv.reader(f) if len(r) == 13 and r[1] == rid]
    t = np.array([float(r[0]) for r in rows])
    xy = np.array([[float(r[2]), float(r[3])] for r in rows]).reshape(-1, 2)
    e12 = np.array([math.hypot(float(r[7]), float(r[8])) for r in rows])
    js = folder / f"{rid}.json"
    counters = json.loads(js.read_text()) if js.exists() else None
    return RobotRun(k=np.rint(t / dt).astype(int), t=t, xy=xy, e12=e12, counters=counters)


def record_problems(runs: dict[str, RobotRun], ticks: int, clock: str, restarted: set[str],
                    killed: Collection[str] = (), dt: float = 0.0) -> list[str]:
    """What is wrong with the robots' own records: a tick recorded twice or out of order, a counter of ticks
    run that the rows do not match, and in lockstep a tick skipped (a robot runs every tick until it dies).

    A killed robot (SIGKILL: it writes nothing as it dies) leaves the counters of its last periodic save, which
    count fewer ticks than its rows, never more: in real time up to COUNTERS_EVERY s (and a status period) of
    ticks; in lockstep, which saves at every status, a status period of wall time, any number of ticks."""
    from agents.node import COUNTERS_EVERY, STATUS_PERIOD

    lag = ticks if clock == "lockstep" else math.ceil((COUNTERS_EVERY + STATUS_PERIOD) / dt) + 1 if dt > 0 else 0
    out = []
    for rid, r in runs.items():
        if len(r.k) == 0:
            out.append(f"{rid}: no rows")
            continue
        if np.any(np.diff(r.k) <= 0):
            out.append(f"{rid}: ticks repeated or out of order")
        if r.counters is not None and rid not in restarted:
            behind = len(r.k) - r.counters["ticks"]
            if behind != 0 and not (rid in killed and 0 < behind <= lag):
                out.append(f"{rid}: {len(r.k)} rows for {r.counters['ticks']} ticks run")
        if clock == "lockstep" and rid not in restarted and not np.array_equal(r.k, np.arange(len(r.k))):
            out.append(f"{rid}: ticks missing")
        if (r.counters is not None and rid not in restarted and rid not in killed and r.k[-1] != ticks - 1
                and clock == "lockstep"):
            out.append(f"{rid}: ended at tick {r.k[-1]} of {ticks}")
    return out


def min_distances(runs: dict[str, RobotRun], ticks: int, initial: dict[str, tuple[float, float]]) -> np.ndarray:
    """(ticks,) the smallest distance between any two robots at each tick; a robot that has not run a tick
    yet is at its initial pose, one that is dead (or skipped the tick) where it was last recorded."""
    ids = list(runs)
    pos = np.empty((ticks, len(ids), 2))
    for i, rid in enumerate(ids):
        r = runs[rid]
        filled = np.full((ticks, 2), np.nan)
        ok = (r.k >= 0) & (r.k < ticks)
        filled[r.k[ok]] = r.xy[ok]
        last = np.asarray(initial[rid], dtype=float)
        for j in range(ticks):  # forward fill
            if np.isnan(filled[j, 0]):
                filled[j] = last
            else:
                last = filled[j]
        pos[:, i] = filled
    d = np.hypot(pos[:, :, None, 0] - pos[:, None, :, 0], pos[:, :, None, 1] - pos[:, None, :, 1])
    d[:, np.arange(len(ids)), np.arange(len(ids))] = np.inf
    return np.asarray(d.min(axis=(1, 2)))


@dataclass
class FollowerFigures:
    rms_e12: float
    ratio: float
    final_e12: float
    detect: float | None  # s from the fault's start to the first braking tick or re-attachment
    recover: float | None  # s from the fault's end until |(e1,e2)| stays within bound, None: never
    braking: float  # share of the ticks it ran in a braking mode
    reattached: int


@dataclass
class CaseResult:
    case: str
    clock: str
    returncode: int
    followers: dict[str, FollowerFigures] = field(default_factory=dict)
    min_distance: float = float("nan")
    two_delta: float = float("nan")
    problems: list[str] = field(default_factory=list)
    wall_s: float = float("nan")


def recover_time(t: np.ndarray, e12: np.ndarray, free: np.ndarray, modes: np.ndarray, end: float,
                 floor: float) -> float | None:
    """Seconds from ``end`` to the first tick from which the follower tracks (mode ok) with |(e1,e2)| within
    max(2 x the fault-free value, floor) at every later tick; None if it never does."""
    good = (modes == "ok") & (e12 <= np.maximum(2.0 * free, floor))
    after = t >= end - 1e-9
    if not after.any() or not good[-1]:
        return None
    bad_after = np.flatnonzero(after & ~good)
    first = np.flatnonzero(after)[0] if len(bad_after) == 0 else bad_after[-1] + 1
    return max(0.0, float(t[first]) - end)


def analyse_run(sc: Scenario, run_dir: Path, clock: str, free_e12: dict[str, np.ndarray],
                window: tuple[float, float | None] | None = None, kill: str | None = None) -> CaseResult:
    """The figures of one launch (``run_dir`` as ``swarm launch --out`` leaves it) against the fault-free |(e1,e2)|
    of each follower by tick (``free_e12``)."""
    dt, ticks = sc.dt, sc.ticks
    robots = run_dir / "robots"
    runs = {rid: read_robot(robots, rid, dt) for rid in sc.tree.ids}
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    restarted = set(summary.get("restarts", {}))
    res = CaseResult(case="", clock=clock, returncode=0, two_delta=2 * sc.delta)
    res.problems = record_problems(runs, ticks, clock, restarted, set(summary.get("killed", [])), dt)
    res.problems += [f"{rid} failed" for rid in summary.get("failed", [])]
    start, end = (window[0], window[1]) if window is not None else (None, None)
    victim = kill.split("@")[0] if kill is not None else None
    if victim is not None:
        died = float(runs[victim].t[-1]) if len(runs[victim].t) else 0.0
        if victim in restarted:
            rows = runs[victim]
            gaps = np.diff(rows.k)
            if len(gaps) and gaps.max() > 1:
                died = float(rows.t[int(np.argmax(gaps))])  # its longest gap
            else:  # restarted in lockstep from its next tick: no gap, its record has the kill's tick
                died = float(summary.get("killed", {}).get(victim, died))
        start = end = died
    res.min_distance = float(min_distances(runs, ticks, {r.id: (r.pose[0], r.pose[1]) for r in sc.robots}).min())
    t_end = (ticks - 1) * dt
    floor = sc.delta / 2
    for rid in FOLLOWERS:
        r = runs[rid]
        if len(r.t) == 0 or (rid == victim and rid not in restarted):
            continue  # a robot killed for good has no figures after its death
        in_window = r.t >= t_end - RMS_WINDOW - 1e-9
        rms = float(np.sqrt(np.mean(r.e12[in_window] ** 2))) if in_window.any() else float("nan")
        free = free_e12[rid]
        free_at = free[np.clip(r.k, 0, len(free) - 1)]
        free_rms = float(np.sqrt(np.mean(free_at[in_window] ** 2))) if in_window.any() else float("nan")
        modes = r.modes(r.t)
        detect = None
        if start is not None:
            # A kill is seen on the wall clock: in lockstep a child may learn of it while it still runs ticks
            # before the death (up to the clock's window behind its parent); that counts as 0.
            lead = LOCKSTEP_LEAD_TICKS * sc.dt if victim is not None else 1e-9
            events = [(when, what) for when, what in (r.counters or {}).get("events", [])
                      if when >= start - lead and (what in BRAKING or what.startswith("reattached"))]
            detect = max(0.0, events[0][0] - start) if events else None
        recover = None
        if end is not None:
            recover = recover_time(r.t, r.e12, free_at, modes, end, floor)
        res.followers[rid] = FollowerFigures(
            rms_e12=rms, ratio=rms / free_rms if free_rms > 0 else float("nan"), final_e12=float(r.e12[-1]),
            detect=detect, recover=recover, braking=float(np.mean(np.isin(modes, BRAKING))),
            reattached=int((r.counters or {}).get("reattached", 0)))
    return res


def free_reference(sc: Scenario) -> dict[str, np.ndarray]:
    """|(e1,e2)| by tick of each robot in the fault-free run of the simulator (a lockstep launch is the same)."""
    from swarm.sim import simulate

    rec = simulate(sc)
    e12 = np.hypot(rec.column("e1"), rec.column("e2"))
    return {rid: e12[:, i] for i, rid in enumerate(rec.ids)}


def free_from_run(sc: Scenario, run_dir: Path) -> dict[str, np.ndarray]:
    """|(e1,e2)| by tick of each robot of a fault-free launch (ticks it skipped: NaN)."""
    out = {}
    for rid in sc.tree.ids:
        r = read_robot(run_dir / "robots", rid, sc.dt)
        e = np.full(sc.ticks, np.nan)
        ok = (r.k >= 0) & (r.k < sc.ticks)
        e[r.k[ok]] = r.e12[ok]
        out[rid] = e
    return out


# --- the benchmark ----------------------------------------------------------------------------------------


def run_mode(clock: str, duration: float, selected: list[Case], work: Path, jobs: int,
             progress: Any) -> list[CaseResult]:
    dt = REALTIME_DT if clock == "realtime" else None
    base = load_scenario("paper")
    sc = with_overrides(base, duration=duration, **({"dt": dt} if dt else {}))
    scen = {(c.policy, c.restart): scenario_file(work, c.policy, c.restart) for c in selected}

    def one(case: Case) -> tuple[Case, Path, subprocess.CompletedProcess[str], float]:
        out = work / clock / case.name.replace(" ", "_").replace(",", "").replace(">", "").replace("%", "pc")
        t0 = time.perf_counter()
        proc = launch_case(case, clock, duration, out, scen[(case.policy, case.restart)], dt=dt)
        progress(f"{clock}: {case.name} ({time.perf_counter() - t0:.0f} s, exit {proc.returncode})")
        return case, out, proc, time.perf_counter() - t0

    if clock == "lockstep" or jobs <= 1:
        done = [one(c) for c in selected]
    else:
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            done = list(pool.map(one, selected))
    free_run = next((out for case, out, proc, _ in done if case.name == "fault-free" and proc.returncode == 0), None)
    free = free_reference(sc) if clock == "lockstep" or free_run is None else free_from_run(sc, free_run)
    results = []
    for case, out, proc, wall in done:
        if not (out / "robots").exists():
            results.append(CaseResult(case.name, clock, proc.returncode, problems=[proc.stderr.strip()[-300:]]))
            continue
        r = analyse_run(sc, out, clock, free, case.window, case.kill)
        r.case, r.returncode, r.wall_s = case.name, proc.returncode, wall
        if proc.returncode != 0:
            r.problems.append(f"exit code {proc.returncode}")
        results.append(r)
    return results


def _s(v: float | None, spec: str = ".2f") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def table(results: list[CaseResult], title: str) -> Any:
    from rich.table import Table

    t = Table(title=title)
    for col in ("fault", "s1 RMS", "s1 x free", "s2 RMS", "s2 x free", "detect s1/s2 s", "recover s1/s2 s",
                "braking s1/s2 %", "min dist m", "ok"):
        t.add_column(col, justify="right")
    for r in results:
        f = r.followers
        a, b = f.get("s1"), f.get("s2")

        def pair(name: str, spec: str, scale: float = 1.0, a: Any = a, b: Any = b) -> str:
            va = None if a is None or getattr(a, name) is None else getattr(a, name) * scale
            vb = None if b is None or getattr(b, name) is None else getattr(b, name) * scale
            return f"{_s(va, spec)} / {_s(vb, spec)}"

        t.add_row(r.case, _s(a.rms_e12 if a else None, ".2e"), _s(a.ratio if a else None, ".3f"),
                  _s(b.rms_e12 if b else None, ".2e"), _s(b.ratio if b else None, ".3f"),
                  pair("detect", ".2f"), pair("recover", ".1f"), pair("braking", ".1f", 100.0),
                  _s(r.min_distance, ".3f"), "yes" if not r.problems else "; ".join(r.problems)[:60])
    return t


def add_faults_parser(bench_sub: Any) -> None:
    p = bench_sub.add_parser(
        "faults",
        help="the paper's swarm under delay, loss, blackouts and a killed robot, against the fault-free run",
        description="Launch the paper scenario once per fault (real processes over Zenoh on loopback), in "
        "lockstep and in real time (dt 0.02 s), and print each follower's RMS |(e1,e2)| over the last 20 s against "
        "the fault-free run, the times to detect and recover, braking time and the closest approach "
        "(docs/faults.md defines them).",
    )
    p.add_argument("--quick", action="store_true", help=f"lockstep only, {QUICK_DURATION:g} s runs")
    p.add_argument("--duration", type=float, help=f"s per run (default {FULL_DURATION:g}; --quick {QUICK_DURATION:g})")
    p.add_argument("--clock", choices=("lockstep", "realtime", "both"), help="which runs (default both; --quick: "
                   "lockstep)")
    p.add_argument("--only", action="append", default=[], metavar="TEXT",
                   help="only the cases whose name contains TEXT (repeatable; the fault-free run is always made)")
    p.add_argument("--jobs", type=int, default=3, help="real-time runs at once (default 3; they mostly sleep)")
    p.add_argument("--json", type=Path, metavar="FILE", help="write every figure here")
    p.add_argument("--keep", type=Path, metavar="DIR", help="keep the runs' folders here (default: a temporary "
                   "folder, removed)")
    p.set_defaults(run=run)


def add_parser(sub: Any) -> None:
    """``swarm bench faults``, in the ``bench`` group if one is registered already, else in a new one."""
    bench = sub.choices.get("bench") if hasattr(sub, "choices") else None
    if bench is None:
        bench = sub.add_parser("bench", help="benchmarks of the swarm", description="Benchmarks of the swarm.")
        bench_sub = bench.add_subparsers(dest="bench", required=True, metavar="BENCHMARK")
    else:
        bench_sub = next(a for a in bench._actions if isinstance(a, argparse._SubParsersAction))
    add_faults_parser(bench_sub)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from launch.out_dir import output_file_problem

    problem = None if args.json is None else output_file_problem(args.json, "--json")
    if problem is not None:  # said before the minutes of work, not after them
        print(f"swarm: {problem}", file=sys.stderr)
        return 2
    console = Console()
    if not console.is_terminal:
        console = Console(width=170)  # a file or a pipe: the whole table, not 80 columns of it
    duration = args.duration or (QUICK_DURATION if args.quick else FULL_DURATION)
    clocks = {"lockstep": ["lockstep"], "realtime": ["realtime"], "both": ["lockstep", "realtime"]}[
        args.clock or ("lockstep" if args.quick else "both")]
    chosen = [c for c in cases(duration)
              if c.name == "fault-free" or not args.only or any(o in c.name for o in args.only)]
    work = args.keep or Path(tempfile.mkdtemp(prefix="swarm-bench-faults-"))
    work.mkdir(parents=True, exist_ok=True)
    out: dict[str, Any] = {"duration": duration, "realtime_dt": REALTIME_DT, "modes": {}}
    ok = True
    t0 = time.perf_counter()
    try:
        for clock in clocks:
            selected = [c for c in chosen if clock in c.clocks]
            results = run_mode(clock, duration, selected, work, max(1, args.jobs),
                               lambda line: console.print(f"[dim]{line}[/]"))
            dt = REALTIME_DT if clock == "realtime" else load_scenario("paper").dt
            console.print(table(results, f"paper, {duration:g} s, {clock} (dt {dt:g} s): RMS |(e1,e2)| over the "
                                f"last {RMS_WINDOW:g} s, x the fault-free run's"))
            out["modes"][clock] = [asdict(r) for r in results]
            # A run that exits 0 with records its own checks find wrong (ticks missing, a robot ending early)
            # is a failure too: the table says so, and so must the exit code.
            ok = ok and all(r.returncode == 0 and not r.problems for r in results)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    out["wall_s"] = time.perf_counter() - t0
    console.print(f"2 delta = {2 * load_scenario('paper').delta:g} m; wall time {out['wall_s']:.0f} s")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
        console.print(f"wrote {args.json}")
    return 0 if ok else 1
