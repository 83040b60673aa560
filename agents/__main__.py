"""``python -m agents SCENARIO --id ID``: run one robot of a scenario as its own process."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from swarm.messages import MAX_ABS
from swarm.scenario import ScenarioError, fault_option, robot_fault_problem


def start_pose(text: str) -> tuple[float, float, float]:
    """An argparse type: a restart's X,Y,THETA, refused at once if it is not three finite numbers within MAX_ABS (a
    NaN would leave the record's pose cells empty, a number beyond MAX_ABS every pose message refused)."""
    try:
        x, y, theta = (float(v) for v in text.split(","))
    except ValueError:  # not a number, or not three of them
        x = y = theta = math.nan
    if not all(math.isfinite(v) and abs(v) <= MAX_ABS for v in (x, y, theta)):
        raise argparse.ArgumentTypeError(f"expected three finite numbers x,y,theta within ±{MAX_ABS:g}, got {text!r}")
    return (x, y, theta)


def main(argv: list[str] | None = None) -> int:
    # A robot runs the core's laws interpreted (swarm.jit): the same source and the same numbers as the compiled
    # simulator, without numba's import (~0.35 s of CPU and ~60 MB per process, for one robot's few laws a tick)
    # and without compiling a kernel on its first read across a hole (a stall of a second or more). Set here, not
    # at import: the zygote imports this module once and hands each forked robot the launcher's environment.
    # SWARM_JIT=1 in the environment compiles them here too.
    os.environ.setdefault("SWARM_JIT", "0")
    from agents.body_choice import BodyError, checked, load_body_factory, make_body
    from agents.node import FIRST_CLOCK_TIMEOUT, main_node
    from launch.out_dir import OutDirError
    from launch.out_dir import prepare as prepare_out_dir
    from launch.security import add_client_options, client_options_extra
    from launch.zenoh_config import DEFAULT_ENDPOINT, load_config_file
    from swarm.faults import FaultError
    from swarm.messages import LOCKSTEP_WINDOW
    from swarm.options import (
        OneLineParser,
        add_scenario_options,
        count,
        endpoint,
        out_folder,
        positive_float,
        scenario_from_args,
    )

    p = OneLineParser(
        prog="python -m agents",
        description="Run one robot of SCENARIO: it ticks on the swarm's clock, follows its parent's "
        "published poses delayed by T (or the reference, for the root), and publishes its own pose on "
        "swarm/<name>/robot/<id>/pose. The launcher starts one per robot; start one by hand to add a robot "
        "on another host, with the launch's SCENARIO, --robots/--topology/--duration/--dt and --clock (`swarm "
        "launch --skip ID` prints the command): a robot whose run is not the swarm's is refused.",
    )
    add_scenario_options(p)
    p.add_argument("--id", required=True, help="which robot of the scenario this process is")
    p.add_argument("--connect", action="append", type=endpoint, metavar="ENDPOINT",
                   help=f"Zenoh router endpoint (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE", help="a standard Zenoh JSON5 config to start from")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="the swarm's clock (must match the launcher's)")
    p.add_argument("--out", type=out_folder, metavar="DIR",
                   help="append to DIR/<id>.csv (this robot's record) and write DIR/<id>.json (its counters; "
                   "an earlier process's found there are kept under earlier_runs)")
    p.add_argument("--fault", action="append", default=[], metavar="LINK:ITEMS",
                   help='inject a fault on this robot\'s parent link, e.g. "m->s1:delay=0.5,drop=0.2" (repeatable)')
    p.add_argument("--start-pose", type=start_pose, metavar="X,Y,THETA",
                   help="start here instead of the scenario's pose (a restart)")
    p.add_argument("--start-tick", type=count, metavar="K",
                   help="lockstep, a restart: run from tick K on (the tick after the last one its record holds) "
                   "instead of from the tick the swarm has reached")
    p.add_argument("--window", type=count, metavar="K",
                   help="lockstep: the clock's --window (at most K ticks past its last one per clock message; "
                   f"default {LOCKSTEP_WINDOW})")
    p.add_argument("--connect-timeout", type=float, default=2.0, metavar="S",
                   help="keep trying to reach the router for S seconds before giving up (default 2; the launcher, "
                   "starting many robots at once beside a busy router, gives 60)")
    p.add_argument("--clock-wait", type=positive_float, default=FIRST_CLOCK_TIMEOUT, metavar="S",
                   help=f"wait up to S seconds for the swarm's clock (default {FIRST_CLOCK_TIMEOUT:g}; the launcher "
                   "gives more than its clock waits for the robots, so that the clock names the one missing)")
    p.add_argument("--body", metavar="MODULE:NAME",
                   help="drive a body of your own (a real robot's driver) instead of the simulated unicycle: NAME in "
                   "MODULE (an importable module or a .py file) is called with the robot's scenario entry and its "
                   "start pose and returns an object with read_pose() -> (x, y, theta) and apply(v, omega, dt), "
                   "and optionally reset(pose) for the swarm's Reset (see swarm/body.py)")
    p.add_argument("--crash-at", type=float, metavar="T",
                   help="crash (SIGKILL itself) right after the tick of swarm time T, its pose sent: what `swarm "
                   "launch --kill ID@T` gives the robot, so that the kill lands on that tick in lockstep too (a "
                   "robot that joins the swarm after T fails at once, naming the option)")
    add_client_options(p)
    args = p.parse_args(argv)
    try:
        sc = scenario_from_args(args)
        if args.id not in sc.tree.ids:
            raise ScenarioError(f"--id: \"{args.id}\" is not a robot of {sc.name} ({', '.join(sc.tree.ids)})")
        faults = [fault_option(f, sc.tree) for f in args.fault]
        for text, spec in zip(args.fault, faults, strict=True):
            problem = robot_fault_problem(spec, sc.tree, args.id)
            if problem is not None:
                raise FaultError(f'fault "{text}": {problem}')
        crash_at = None
        if args.crash_at is not None:
            finite = math.isfinite(args.crash_at)
            crash_at = math.ceil(args.crash_at / sc.dt - 1e-9) if finite else -1  # the first tick of time >= T
            if not 0 <= crash_at < sc.ticks:
                raise ValueError(f"--crash-at {args.crash_at:g}: expected a swarm time from 0 to the run's last "
                                 f"tick, {(sc.ticks - 1) * sc.dt:.12g} s")
        if args.start_tick is not None and args.clock != "lockstep":
            raise ValueError(f"--start-tick is for --clock lockstep (this robot's clock is {args.clock})")
        if args.start_tick is not None and args.start_tick >= sc.ticks:
            raise ValueError(f"--start-tick {args.start_tick}: the run's ticks are 0 to {sc.ticks - 1}")
        if args.window is not None and args.clock != "lockstep":
            raise ValueError(f"--window is for --clock lockstep (this robot's clock is {args.clock})")
        if args.zenoh_config is not None:
            load_config_file(args.zenoh_config)
        if not args.connect_timeout > 0:
            raise ValueError(f"--connect-timeout: expected a positive number of seconds, got {args.connect_timeout:g}")
        extra = {**client_options_extra(args.credentials, args.tls_ca, principals=[args.id],
                                         zenoh_config=args.zenoh_config, robots=sc.tree.ids),
                 "connect/timeout_ms": round(args.connect_timeout * 1000)}
        if args.out is not None:
            # Made (or refused in one line) before the robot joins the swarm; nothing removed: a restarted robot
            # appends to its own record there.
            prepare_out_dir(args.out, stale=())
        robot = sc.robot(args.id)
        pose = robot.pose if args.start_pose is None else args.start_pose
        # Made before the robot joins the swarm, so that a driver that cannot start is one line, not a dead robot.
        # During the run it is checked: what it raises, or a bad pose, is one line naming --body (exit 4).
        body = None if args.body is None else checked(
            make_body(load_body_factory(args.body), args.body, robot, pose), args.body)
    except (ScenarioError, FaultError, ValueError, OutDirError, BodyError) as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C while a driver starts (it may wait for its robot): no traceback
        print(f"swarm: robot {args.id}: interrupted before it joined the swarm", file=sys.stderr)
        return 130
    start = None if args.start_pose is None else list(args.start_pose)
    return main_node(sc, args.id, connect=args.connect or [DEFAULT_ENDPOINT], zenoh_config=args.zenoh_config,
                     out=args.out, clock_mode=args.clock, faults=faults, start_pose=start, zenoh_extra=extra,
                     window=LOCKSTEP_WINDOW if args.window is None else args.window, clock_wait=args.clock_wait,
                     crash_at=crash_at, body=body, start_tick=args.start_tick)


if __name__ == "__main__":
    sys.exit(main())
