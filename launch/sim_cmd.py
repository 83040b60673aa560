"""``swarm sim``: the single-process reference simulator, its files, figures and summary table."""

from __future__ import annotations

import argparse
import dataclasses
import math
import shutil
import time
from pathlib import Path
from typing import Any

from rich import box
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from launch.out_dir import missing_folders, staged_results, unmake
from launch.out_dir import prepare as prepare_out_dir
from swarm.collision import closest_pair_warning
from swarm.options import add_scenario_options, count, out_folder, scenario_from_args
from swarm.record import RMS_WINDOW, Records, json_text, summarize, write_trajectory
from swarm.scenario import FailurePolicy, Scenario, reference_stops
from swarm.sim import memory_needed, recorded_ticks, simulate


def wide_console(quiet: bool) -> Console:
    """Progress and tables on stderr; a pipe or a file gets whole tables, not 80 columns of them."""
    c = Console(stderr=True, quiet=quiet)
    return c if c.is_terminal else Console(stderr=True, quiet=quiet, width=160)


def formation_warnings(sc: Scenario) -> list[str]:
    """The scenario's own warnings, a reference that stops, and robots that would meet on the path: these two
    take the path's samples over the run as given (after --duration, --dt), once per run, not in every robot
    process that loads the scenario."""
    slow = reference_stops(sc.reference, sc.duration, sc.dt)
    pair = closest_pair_warning(sc.reference, sc.tree.ids, sc.tree.total_delay(), sc.delta, sc.duration)
    return [w for w in (ticks_warning(sc), *sc.warnings, slow, pair) if w]


def ticks_warning(sc: Scenario) -> str | None:
    """A warning if the duration is no whole number of ticks: the run has round(duration / dt) of them."""
    run = sc.ticks * sc.dt
    if math.isclose(run, sc.duration, rel_tol=1e-9, abs_tol=1e-12):
        return None
    return (f"duration {sc.duration:g} s is not a whole number of ticks of dt = {sc.dt:g} s: the run has "
            f"{sc.ticks} ticks, {run:.12g} s")


def error_console() -> Console:
    """Warnings and errors on stderr, also under --quiet (which hides only progress and tables), one line each
    however narrow the terminal."""
    return Console(stderr=True, soft_wrap=True, highlight=False)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sim",
        help="run a scenario in one process (the reference simulator)",
        description="Run every robot of SCENARIO in one vectorised process and write DIR/trajectory.csv "
        "(one row per robot per recorded tick) and DIR/summary.json; --plot adds fig3.png..fig6.png laid out "
        "as the paper's Figures 3 to 6.",
    )
    add_scenario_options(p)
    p.add_argument("--out", type=out_folder, metavar="DIR", help="output folder (default: runs/<scenario>-sim)")
    p.add_argument("--plot", action="store_true", help="also write fig3.png .. fig6.png")
    p.add_argument("--record-every", type=count, default=1, metavar="K", help="record every K-th tick (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or table")
    p.set_defaults(run=run)


def summary_title(summary: dict[str, Any]) -> str:
    """The summary table's title: the run's length, or where it stopped (a launch's summary says whether it ran
    to the end; a sim's always did)."""
    length = f"{summary['duration']:g} s"
    if not summary.get("complete", True):
        length = f"stopped at {summary['recorded_until']:g} of {length}"
    every = summary.get("record_every", 1)
    sampled = f", one tick in {every} recorded (and the last)" if every > 1 else ""
    return f"{summary['scenario']}: {length}, dt {summary['dt']:g} s{sampled}"


def rms_label(summary: dict[str, Any]) -> str:
    """The RMS column's header: the span it covers, all of the records when they hold less than RMS_WINDOW."""
    span = summary.get("rms_window_s", min(RMS_WINDOW, summary["duration"]))
    whole = summary.get("complete", True) or span >= RMS_WINDOW
    return f"RMS last {span:g} s" if whole else f"RMS all {span:g} s"


def wall_text(wall: float | None) -> str:
    """A run's wall time, or "not known" (records without their counters, joined by swarm report)."""
    return "not known" if wall is None or wall != wall else f"{wall:.2f} s"


# The summary table's rows at most: a large formation's robots are all in summary.json, and rendering thousands of
# rows takes longer than the run.
SUMMARY_ROWS = 40


def shown_robots(robots: dict[str, Any], most: int = SUMMARY_ROWS) -> list[str]:
    """The robots the summary table shows, in the formation's order: all of them, or the ``most`` whose final
    |(e1, e2)| is largest (those with none first: they did not run to the end)."""
    if len(robots) <= most:
        return list(robots)
    def worst(rid: str) -> float:
        v = robots[rid]["final_e12"]
        return math.inf if v is None or v != v else float(v)
    chosen = set(sorted(robots, key=worst, reverse=True)[:most])
    return [rid for rid in robots if rid in chosen]


def print_summary(console: Console, summary: dict[str, Any]) -> None:
    """The summary table and the closest approach on ``console`` (not under --quiet), and the run's warnings."""
    if not console.quiet:
        _print_table(console, summary)
    _print_warnings(summary)


def _cell(v: Any, spec: str = ".2e") -> str:
    return "-" if v is None or v != v else format(v, spec)  # (NaN: a robot killed before the end)


def _print_table(console: Console, summary: dict[str, Any]) -> None:
    f = _cell
    robots = summary["robots"]
    shown = shown_robots(robots)
    rows = [(rid, r["parent"] or "-", f(r["initial_e12"], ".3f"), f(r["final_e12"]), f(r["rms_e12"]),
             f(r["final_e3"]), f(r["observer_rms"]), f(r["min_distance"], ".3g"), f(r["collision_margin"], "+.3f"))
            for rid in shown for r in (robots[rid],)]
    rms = rms_label(summary).split()
    headers = ("robot", "parent", "|(e1,e2)|\nstart", "\nfinal", f"{' '.join(rms[:2])}\n{' '.join(rms[2:])}",
               "|e3|\nfinal", "observer\nRMS", "min\ndist", "margin")
    # A number cut to "1.79e…" says nothing: a terminal too narrow for the borders gets the table without them,
    # and one too narrow for that the whole table all the same, its lines wrapped by the terminal.
    widths = [max(len(line) for line in (*h.split("\n"), *col)) for h, col in
              zip(headers, zip(*rows, strict=False), strict=False)] or [len(h) for h in headers]
    framed = sum(widths) + 3 * len(headers) + 1 <= console.width
    table = Table(title=summary_title(summary)) if framed else \
        Table(title=summary_title(summary), box=box.SIMPLE_HEAD, show_edge=False, padding=(0, 1, 0, 0))
    for col in headers:
        table.add_column(col, justify="right", no_wrap=True)
    for row in rows:
        table.add_row(*row)
    if len(shown) < len(robots):
        table.caption = f"the {len(shown)} of {len(robots)} robots with the largest final |(e1,e2)|; " \
            "every robot's figures are in summary.json"
    width = console.width
    console.width = max(width, console.measure(table, options=console.options.update(width=10_000)).maximum)
    try:
        console.print(table, crop=False)
    finally:
        console.width = width
    closest = "-" if summary["min_distance"] is None else f"{summary['min_distance']:.3g} m"
    # swarm report knows no launch's wall time (start-up included): its figure is the robots' first tick to last
    ticking = " (the robots' first tick to their last)" if summary.get("ticking_wall_s") is not None and \
        summary.get("ticking_wall_s") == summary["wall_time_s"] else ""
    console.print(f"closest approach {closest} (2 delta = {summary['two_delta']:.3f} m), "
                  f"wall time {wall_text(summary['wall_time_s'])}{ticking}")


def _print_warnings(summary: dict[str, Any]) -> None:
    for rid, t in summary.get("diverged", {}).items():
        error_console().print(f"[yellow]warning:[/] robot {escape(rid)}'s state went beyond 1e6 (or NaN) at t = "
                              f"{t:.2f} s: its gains, limits or initial errors are beyond what the law handles (a "
                              "robot process stops there, its messages carry no more); the figures after it are of "
                              "its finite ticks only")
    near = summary.get("closest_approach")
    if near is not None and near["distance"] < summary["two_delta"]:
        a, b = near["robots"]
        bodies = "".join(f", {escape(rid)} where it was last recorded (t = {t:.2f} s)"
                         for rid, t in near.get("last_recorded", {}).items())
        error_console().print(f"[yellow]warning:[/] {escape(a)} and {escape(b)} came within {near['distance']:.3g} m "
                              f"of each other at t = {near['t']:.2f} s{bodies}, closer than 2 delta "
                              f"({summary['two_delta']:g} m)")


def run(args: argparse.Namespace) -> int:
    sc = scenario_from_args(args)
    console = wide_console(args.quiet)
    for w in formation_warnings(sc):
        error_console().print(f"[yellow]warning:[/] {escape(w)}")
    if sc.faults:
        what = f"{sc.name}'s {len(sc.faults)} [[fault]] table(s) are left out: faults act on the links between " \
            "robot processes (swarm launch); swarm sim has none"
        error_console().print(f"[yellow]warning:[/] {escape(what)}")
    given = [f.name for f in dataclasses.fields(FailurePolicy)
             if getattr(sc.policy, f.name) != getattr(FailurePolicy(), f.name)]
    if given:
        keys = f"key {given[0]} is left out: it says" if len(given) == 1 else \
            f"keys {', '.join(given)} are left out: they say"
        what = f"{sc.name}'s {keys} what a robot does when its parent's samples " \
            "stop or it dies, which happens between robot processes (swarm launch); in swarm sim neither does"
        error_console().print(f"[yellow]warning:[/] {escape(what)}")
    # The folder made (or refused) first, so that one that cannot be made is named as such; nothing in it goes
    # before the new results are whole (staged_results).
    out = args.out or Path("runs") / f"{sc.name}-sim"
    made = missing_folders(out)
    prepare_out_dir(out, stale=())
    problem = room_problem(sc, max(1, args.record_every), out)
    if problem is not None:
        unmake(made)
        error_console().print(f"swarm: {escape(problem)}")
        return 2
    with staged_results(out) as stage, \
            Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                     TimeRemainingColumn(), console=console, transient=True) as bar:
        task = bar.add_task("simulating", total=sc.ticks)
        t0 = time.perf_counter()
        rec = simulate(sc, record_every=max(1, args.record_every),
                       progress=lambda done, total: bar.update(task, completed=done))
        wall = time.perf_counter() - t0
        # A large formation's records take longer to write than to simulate: the bar goes on for them.
        bar.update(task, description="summarizing", completed=0, total=None)
        every = max(1, args.record_every)
        summary = summarize(sc, rec, wall, extra={"record_every": every} if every > 1 else None)
        bar.update(task, description=f"writing {out / 'trajectory.csv'}", completed=0, total=len(rec.t))
        write_trajectory(stage / "trajectory.csv", rec,
                         progress=lambda done, total: bar.update(task, completed=done))
        (stage / "summary.json").write_text(json_text(summary))
        if args.plot:
            bar.update(task, description="plotting", completed=0, total=None)
            figures = write_plots(sc, rec, stage)
    if args.plot:
        console.print("\n".join(f"wrote {out / name}" for name in figures))
    print_summary(console, summary)
    console.print(f"wrote {out / 'trajectory.csv'} and {out / 'summary.json'}")
    return 0


# trajectory.csv's bytes per row, measured on the paper's path (231 for a chain of 1000): 11 numbers in repr.
ROW_BYTES = 240


def available_memory() -> int | None:
    """Bytes of memory the kernel can give without swapping (MemAvailable), None where it does not say."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def room_problem(sc: Scenario, record_every: int, out: Path) -> str | None:
    """Why this machine cannot hold or store the run, before it starts (or None): a run that outgrows the
    memory is killed by the kernel without a word, one that fills the disk fails after minutes of work."""
    ticks = recorded_ticks(sc.ticks, record_every)
    records = f"{ticks} recorded ticks x {len(sc.robots)} robots"
    fewer = "record fewer ticks (--record-every K), shorten --duration, raise --dt or use fewer --robots"
    need, free = memory_needed(sc, record_every), available_memory()
    if free is not None and need.total > free:
        if need.histories > need.records:
            max_delay = max(r.delay for r in sc.robots if r.parent is not None)
            what = f"the followers' delay histories, {max_delay:g} s / dt = {max_delay / sc.dt:.3g} samples each"
            fix = "raise --dt, or shorten the scenario's delay"
        else:
            what, fix = records, fewer
        return f"this run needs about {need.total / 2**30:.3g} GiB of memory ({what}), more than the " \
               f"{free / 2**30:.3g} GiB available: {fix}"
    disk = ticks * len(sc.robots) * ROW_BYTES
    existing = next(p for p in (out.absolute(), *out.absolute().parents) if p.exists())
    room = shutil.disk_usage(existing).free
    if disk > room:
        return f"--out {out}: trajectory.csv would take about {disk / 1e9:.3g} GB ({records}), more than the " \
               f"{room / 1e9:.3g} GB free there: {fewer}"
    return None


def write_plots(sc: Scenario, rec: Records, folder: Path) -> list[str]:
    """fig3.png .. fig6.png of a run into ``folder`` (``--plot`` of sim, launch and report); their names."""
    from launch.figures import write_figures  # matplotlib: only when asked for

    return [path.name for path in write_figures(sc, rec, folder)]
