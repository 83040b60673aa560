"""``swarm dashboard``: attach the live web dashboard to a running swarm."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(sub: Any) -> None:
    from web.dashboard import add_dashboard_options

    p = sub.add_parser(
        "dashboard",
        help="open the live web dashboard of a running swarm",
        description="Serve the live dashboard (viser) of a running swarm on http://HOST:PORT: the robots, their "
        "trails, targets and delta discs, a table of rates, latencies, drops and errors, live error plots, "
        "Pause/Resume/Reset and per-link fault sliders. It joins the swarm's Zenoh router as a client "
        "(`swarm launch` starts one itself unless --no-dashboard). Give the SCENARIO and the --robots/--duration "
        "options the swarm was launched with (and its --fault ones, for the sliders to start from them); without a "
        "SCENARIO the robots are discovered from the wire.",
    )
    add_dashboard_options(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from web.dashboard import run_args

    return run_args(args)
