"""``swarm fault``: add or clear link faults of a running swarm, through its Zenoh control key."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

from launch.alive import alive_robots, alive_swarms
from launch.security import DASHBOARD, OPERATOR, SecurityError, add_client_options, client_options_extra
from launch.zenoh_config import (
    DEFAULT_ENDPOINT,
    LoginRefusedError,
    ZenohConfigError,
    client_config,
    open_session,
    undeclare_all,
)
from swarm.faults import FaultError, parse_fault, split_link
from swarm.messages import ControlMessage, Rejected, control_key, decode_status, robot_of_key, status_key
from swarm.options import endpoint, swarm_name
from swarm.scenario import parents_link_problem

STATUS_WAIT = 1.5  # s to wait for every live robot's status (each robot sends one every 0.25 s)
MATCH_WAIT = 0.3  # s between declaring the publisher and the put: the router learns of the robots' subscriptions


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "fault",
        help="inject or clear link faults in a running swarm",
        description='Add a fault to the links of a running swarm, e.g. `swarm fault "m->s1:drop=0.3"` or '
        '`swarm fault "*:delay=0.5,jitter=0.05"`, or remove every fault with `swarm fault --clear`. Items: '
        "delay, jitter (s), drop, duplicate, reorder (probabilities), burst (s, mean burst of losses), "
        "blackout=A-B (s), seed.",
    )
    p.add_argument("spec", nargs="?", metavar="LINK:ITEMS", help='PARENT->CHILD or "*", then items')
    p.add_argument("--clear", action="store_true", help="remove every fault, the scenario's included")
    p.add_argument("--swarm", default="paper", type=swarm_name,
                   help="the swarm's name (its scenario's name; default paper)")
    p.add_argument("--connect", action="append", type=endpoint, metavar="ENDPOINT",
                   help=f"router (default {DEFAULT_ENDPOINT})")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="a standard Zenoh JSON5 config for the session (TLS, login, ...); --connect still decides "
                   "the router")
    add_client_options(p)  # --credentials: the operator's file of a `swarm launch --secure` run
    p.set_defaults(run=run)


def live_parents(session: zenoh.Session, swarm: str, with_status: bool) -> tuple[set[str], dict[str, str | None]]:
    """The swarm's live robots (those holding a liveliness token) and, if ``with_status``, each one's current
    parent as its status messages say (None for the root), waiting up to STATUS_WAIT s for all of them."""
    sub = session.declare_subscriber(status_key(swarm, "*"), zenoh.handlers.RingChannel(4096)) if with_status else None
    parents: dict[str, str | None] = {}
    try:
        alive = alive_robots(session, swarm)
        deadline = time.monotonic() + STATUS_WAIT
        while sub is not None and alive and not alive <= parents.keys() and time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.02)
                continue
            rid = robot_of_key(str(sample.key_expr))
            msg = decode_status(sample.payload.to_bytes(), rid)
            if rid in alive and not isinstance(msg, Rejected):
                parents[rid] = msg.parent
    finally:
        undeclare_all([sub] if sub is not None else [])
    return alive, {r: p for r, p in parents.items() if r in alive}


def swarm_problem(session: zenoh.Session, swarm: str, link: str | None, routers: list[str]) -> tuple[str, int] | None:
    """Why the command cannot go to the running swarm, and its exit code: no robot alive (3), a robot that
    sends no status (3), or a PARENT->CHILD link that is not one of the swarm's current links (2)."""
    pair = None if link is None else split_link(link)
    alive, parents = live_parents(session, swarm, with_status=pair is not None)
    if not alive:
        others = sorted(alive_swarms(session) - {swarm})
        there = f' (swarm{"s" if len(others) > 1 else ""} {", ".join(others)} there: --swarm NAME)' if others else ""
        return f'no robot of swarm "{swarm}" is alive at {", ".join(routers)}{there}', 3
    if pair is None:
        return None
    silent = sorted(rid for rid in pair if rid in alive and rid not in parents)
    if silent:
        return f'robot {silent[0]} of swarm "{swarm}" is alive but sent no status in {STATUS_WAIT:g} s', 3
    problem = parents_link_problem(link or "", parents, where=f'the running swarm "{swarm}"',
                                   robot=f'a live robot of swarm "{swarm}"')
    return None if problem is None else (problem, 2)


def run(args: argparse.Namespace) -> int:
    if args.clear == bool(args.spec):
        print("swarm fault: give either a fault (LINK:ITEMS) or --clear", file=sys.stderr)
        return 2
    link = None
    if args.spec:
        try:
            link = parse_fault(args.spec).link
        except FaultError as exc:
            print(f"swarm fault: {exc}", file=sys.stderr)
            return 2
    routers = args.connect or [DEFAULT_ENDPOINT]
    try:
        extra = client_options_extra(args.credentials, args.tls_ca, principals=[OPERATOR, DASHBOARD],
                                     zenoh_config=args.zenoh_config)
        session = open_session(client_config(routers, args.zenoh_config, extra), "swarm fault")
    except (ZenohConfigError, SecurityError) as exc:  # the user's own files: a usage error, as everywhere
        print(f"swarm fault: {exc}", file=sys.stderr)
        return 2
    except LoginRefusedError as exc:
        print(exc, file=sys.stderr)
        return 2
    except ConnectionError as exc:
        print(exc, file=sys.stderr)
        return 3
    try:
        cmd = ControlMessage("clear_faults") if args.clear else ControlMessage("fault", args={"spec": args.spec})
        pub = session.declare_publisher(control_key(args.swarm, cmd.command))
        declared = time.monotonic()
        # Check against the running swarm first: a typo in a link, a robot or the swarm's name is refused
        # instead of being published to no one.
        problem = swarm_problem(session, args.swarm, link, routers)
        if problem is not None:
            print(f"swarm fault: {problem[0]}", file=sys.stderr)
            return problem[1]
        time.sleep(max(0.0, MATCH_WAIT - (time.monotonic() - declared)))
        pub.put(cmd.encode())
        time.sleep(0.1)
        print("cleared every fault" if args.clear else f"applied {args.spec}")
    finally:
        session.close()
    return 0
