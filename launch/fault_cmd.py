"""``swarm fault``: add or clear link faults of a running swarm, through its Zenoh control key."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from launch.security import SecurityError, add_client_options, client_options_extra
from launch.zenoh_config import DEFAULT_ENDPOINT, ZenohConfigError, client_config, open_session
from swarm.faults import FaultError, parse_fault
from swarm.messages import ControlMessage, control_key
from swarm.options import endpoint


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
    p.add_argument("--swarm", default="paper", help="the swarm's name (its scenario's name; default paper)")
    p.add_argument("--connect", action="append", type=endpoint, metavar="ENDPOINT",
                   help=f"router (default {DEFAULT_ENDPOINT})")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE")
    add_client_options(p)  # --credentials: the operator's file of a `swarm launch --secure` run
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if args.clear == bool(args.spec):
        print("swarm fault: give either a fault (LINK:ITEMS) or --clear", file=sys.stderr)
        return 2
    if args.spec:
        try:
            parse_fault(args.spec)
        except FaultError as exc:
            print(f"swarm fault: {exc}", file=sys.stderr)
            return 2
    try:
        extra = client_options_extra(args.credentials, args.tls_ca)
        session = open_session(client_config(args.connect or [DEFAULT_ENDPOINT], args.zenoh_config, extra),
                               "swarm fault")
    except ZenohConfigError as exc:
        print(f"swarm fault: {exc}", file=sys.stderr)
        return 2
    except (ConnectionError, SecurityError) as exc:
        print(exc if isinstance(exc, ConnectionError) else f"swarm fault: {exc}", file=sys.stderr)
        return 3
    try:
        cmd = ControlMessage("clear_faults") if args.clear else ControlMessage("fault", args={"spec": args.spec})
        pub = session.declare_publisher(control_key(args.swarm, cmd.command))
        time.sleep(0.3)  # let the router learn of the robots' subscriptions before the one put
        pub.put(cmd.encode())
        time.sleep(0.1)
        print("cleared every fault" if args.clear else f"applied {args.spec}")
    finally:
        session.close()
    return 0
