"""Command-line options that change a scenario before it runs, shared by ``swarm sim``, ``swarm launch``
and ``python -m agents`` so that every process of a run derives the very same scenario."""

from __future__ import annotations

import argparse
from typing import Any

from swarm.formation import TOPOLOGIES
from swarm.scenario import Scenario, load_scenario, with_generated_formation, with_overrides


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO", help="a scenario TOML file or a built-in name (paper)")
    p.add_argument("--robots", type=int, metavar="N", help="replace the file's robots by a generated formation of N")
    p.add_argument("--topology", default="chain", choices=TOPOLOGIES,
                   help="shape of the generated formation (with --robots; default chain)")
    p.add_argument("--branching", type=int, default=2, help="children per robot for --topology tree (default 2)")
    p.add_argument("--duration", type=float, metavar="S", help="override the scenario's duration (s)")
    p.add_argument("--dt", type=float, metavar="S", help="override the scenario's tick (s)")


def scenario_options_argv(args: argparse.Namespace) -> list[str]:
    """The options back as argv, to start another process on the same scenario."""
    out = [str(args.scenario)]
    if args.robots is not None:
        out += ["--robots", str(args.robots), "--topology", args.topology, "--branching", str(args.branching)]
    if args.duration is not None:
        out += ["--duration", repr(args.duration)]
    if args.dt is not None:
        out += ["--dt", repr(args.dt)]
    return out


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    sc = load_scenario(args.scenario)
    if args.robots is not None:
        sc = with_generated_formation(sc, args.topology, args.robots, args.branching)
    changes: dict[str, Any] = {}
    if args.duration is not None:
        changes["duration"] = args.duration
    if args.dt is not None:
        changes["dt"] = args.dt
    return with_overrides(sc, **changes) if changes else sc
