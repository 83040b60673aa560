"""``python -m launch.router``: a Zenoh router in its own process (there is no zenohd on PyPI).

It routes in Zenoh's own threads; keeping it out of the launcher's process keeps the launcher's Python
work (table, clock) from ever delaying a sample.
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

from launch.parent_death import stop_on_signals
from launch.zenoh_config import DEFAULT_ENDPOINT, ZenohConfigError, router_config, zenoh_reason


def main(argv: list[str] | None = None) -> int:
    import json

    import zenoh

    p = argparse.ArgumentParser(prog="python -m launch.router", description="Run a Zenoh router for a swarm.")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"listen endpoint (default {DEFAULT_ENDPOINT})")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="another router to join")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE", help="a standard Zenoh JSON5 config to start from")
    p.add_argument("--extra", type=Path, metavar="FILE", help="JSON file of config values to set (path -> value)")
    args = p.parse_args(argv)
    extra = None
    if args.extra is not None:
        try:
            extra = json.loads(args.extra.read_text())
        except OSError as exc:
            print(f"router: --extra {args.extra}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        except ValueError as exc:  # not JSON (or not UTF-8)
            print(f"router: --extra {args.extra}: not a JSON file ({str(exc).splitlines()[0][:120]})",
                  file=sys.stderr)
            return 2
        if not isinstance(extra, dict):
            print(f"router: --extra {args.extra}: expected a JSON object of config path -> value", file=sys.stderr)
            return 2
    listen = args.listen or [DEFAULT_ENDPOINT]
    done = threading.Event()
    stop_on_signals(done)
    try:
        cfg = router_config(listen, args.connect, args.zenoh_config, extra)
    except ZenohConfigError as exc:
        print(f"router: {exc}", file=sys.stderr)
        return 2
    try:
        session = zenoh.open(cfg)
    except Exception as exc:  # zenoh.ZError: the port is taken, the address is not this host's
        print(f"router: cannot listen on {', '.join(listen)} ({zenoh_reason(exc)})", file=sys.stderr)
        return 3
    try:
        print(f"router ready on {', '.join(listen)}", flush=True)
        while not done.wait(0.2):
            pass
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
