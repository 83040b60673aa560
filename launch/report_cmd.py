"""``swarm report``: a run's trajectory.csv, summary.json and figures from its robots' own records, collected
afterwards (a multi-host run leaves each robot's files on its own host)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
from rich.markup import escape

from launch.out_dir import prepare as prepare_out_dir
from launch.out_dir import staged_results
from launch.results import LAUNCH_KEYS, ResultsError, launch_summary, print_warning, robot_files, write_results
from launch.sim_cmd import error_console, print_summary, wide_console, write_plots
from swarm.options import add_scenario_options, out_folder, scenario_from_args
from swarm.record import record_gaps


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "report",
        help="join the robots' own records of a run into trajectory.csv, summary.json and figures",
        description="Read each robot's record and counters (<id>.csv, <id>.json, as `python -m agents --out` and "
        "`swarm launch --out DIR` (in DIR/robots) write them) from the FOLDERs, e.g. one per host, and write "
        "DIR/trajectory.csv and DIR/summary.json as `swarm sim` does; --plot adds fig3.png..fig6.png. Give "
        "the SCENARIO and scenario options of the run; of a launch's --out DIR, its duration and dt are taken "
        "unless given, and what the launch said of its run (clock, failed, killed, restarts, router_outages) is "
        "kept in summary.json.",
    )
    add_scenario_options(p)
    p.add_argument("folders", nargs="+", type=Path, metavar="FOLDER",
                   help="a folder of robots' records, or a launch's --out DIR (its robots/ is read)")
    p.add_argument("--out", type=out_folder, metavar="DIR", help="output folder (default: runs/<scenario>-report)")
    p.add_argument("--plot", action="store_true", help="also write fig3.png .. fig6.png")
    p.add_argument("--quiet", action="store_true", help="no table")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    sc = scenario_from_args(args)
    console, errors = wide_console(args.quiet), error_console()
    launched = launch_summary(args.folders)
    path, facts = launched if launched is not None else (None, {})
    if launched is not None and facts.get("scenario") != sc.name:
        print_warning(f"{path} is of a run of {facts.get('scenario')!r}, not of {sc.name}: what that launch said "
                      "of its run (kills, failures) is left out")
        facts = {}
    if facts:
        taken = [key for key in ("duration", "dt") if getattr(args, key) is None
                 and isinstance(v := facts.get(key), int | float) and not isinstance(v, bool) and v != getattr(sc, key)]
        for key in taken:
            setattr(args, key, float(facts[key]))
        if taken:
            sc = scenario_from_args(args)
            console.print(", ".join(f"{key} {facts[key]:g} s" for key in taken) + f": the launch's, from {path}")
    try:
        files = robot_files(sc, args.folders)
    except ResultsError as exc:
        errors.print(f"swarm: {escape(str(exc))}")
        return 2
    missing = [rid for rid, p in files.records.items() if not p.exists()]
    if len(missing) == len(files.records):
        errors.print(f"swarm: no record of any robot of {sc.name} in {', '.join(map(str, args.folders))}")
        return 2
    out = prepare_out_dir(args.out or Path("runs") / f"{sc.name}-report", stale=())
    try:
        with staged_results(out) as stage:
            done = write_results(sc, files, stage, None, extra={k: facts[k] for k in LAUNCH_KEYS if k in facts})
            if done is not None and args.plot:
                figures = write_plots(sc, done[1], stage)
    except ResultsError as exc:  # another run's records (another dt, a shorter duration): nothing written
        errors.print(f"swarm: {escape(str(exc))}")
        return 2
    if done is None:
        errors.print(f"swarm: the records in {', '.join(map(str, args.folders))} hold no tick")
        return 2
    summary, rec = done
    # After the records are known to be this scenario's (an error says all there is to say): robots without a
    # file, and those whose file held no row of theirs.
    rowless = [rid for i, rid in enumerate(rec.ids) if not np.isfinite(rec.values[:, i, 0]).any()]
    if rowless:
        they = "it has" if len(rowless) == 1 else "they have"
        errors.print(f"[yellow]warning:[/] no record of {', '.join(rowless)}: {they} no rows in trajectory.csv")
    for gap in record_gaps(rec).values():
        errors.print(f"[yellow]warning:[/] {escape(gap)}")
    if args.plot:
        console.print("\n".join(f"wrote {out / name}" for name in figures))
    print_summary(console, summary)
    console.print(f"wrote {out / 'trajectory.csv'} and {out / 'summary.json'}")
    return 0
