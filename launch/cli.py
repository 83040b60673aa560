"""``swarm`` command line: one sub-command per job."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys

from launch.out_dir import OutDirError, Stopped
from swarm.options import OneLineParser
from swarm.scenario import ScenarioError, builtin_names

DESCRIPTION = """\
Leader-follower formation control of unicycle robots (master-slave with delayed trajectories).

SCENARIO is a TOML file or a built-in name ({builtins}); see the README for every key.
"""


def build_parser() -> argparse.ArgumentParser:
    from launch import bench_cmd, bench_faults, fault_cmd, launch_cmd, report_cmd, sim_cmd
    from web import cli as dashboard_cmd

    p = OneLineParser(
        prog="swarm",
        description=DESCRIPTION.format(builtins=", ".join(builtin_names())),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sim_cmd.add_parser(sub)
    launch_cmd.add_parser(sub)
    report_cmd.add_parser(sub)
    fault_cmd.add_parser(sub)
    bench_cmd.add_parser(sub)
    bench_faults.add_parser(sub)  # swarm bench faults (joins a `swarm bench` group if one exists)
    dashboard_cmd.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except (ScenarioError, OutDirError) as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        return 2
    except Stopped as exc:
        with contextlib.suppress(OSError):  # after SIGHUP the terminal may be gone
            print(f"swarm: stopped by {signal.Signals(exc.signum).name}", file=sys.stderr)
        return 128 + exc.signum  # the shell's convention, as 130 for Ctrl-C
