"""``python -m web [SCENARIO] --connect ENDPOINT --port PORT``: the dashboard process (``swarm launch`` starts it)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    from swarm.options import OneLineParser
    from web.dashboard import add_dashboard_options, run_args

    p = OneLineParser(prog="python -m web", description="The swarm's live web dashboard.")
    add_dashboard_options(p)
    return run_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
