"""Which robots of a swarm hold their liveliness token now: one query, answered by the router at once."""

from __future__ import annotations

import time
from typing import Any

from swarm.messages import alive_key, robot_of_key


class AlreadyRunning(Exception):  # noqa: N818 - named for what the user did
    """A robot this process would start already runs in the swarm (its token is up); one line naming it."""


ALIVE_TIMEOUT = 1.0  # s the liveliness query may take; it returns as soon as the router has answered


def alive_robots(session: Any, swarm: str, robot: str = "*") -> set[str]:
    """The ids of the swarm's robots whose token is up (``robot``: one id, or every one)."""
    alive = set()
    for reply in session.liveliness().get(alive_key(swarm, robot), timeout=ALIVE_TIMEOUT):
        rid = robot_of_key(str(reply.ok.key_expr)) if reply.ok is not None else None
        if rid is not None:
            alive.add(rid)
    return alive


def alive_swarms(session: Any) -> set[str]:
    """The names of the swarms with a robot's token up at the router (those this login may see)."""
    names = set()
    for reply in session.liveliness().get(alive_key("*", "*"), timeout=ALIVE_TIMEOUT):
        parts = str(reply.ok.key_expr).split("/") if reply.ok is not None else []
        if len(parts) == 4 and parts[0] == "swarm" and parts[2] == "alive":
            names.add(parts[1])
    return names


def still_alive(session: Any, swarm: str, robot: str, wait: float) -> bool:
    """Whether ``robot``'s token is up and stays up for ``wait`` s (the token of a process that just died goes
    when the router notices: at once when its connection closes, within a lease when it hung)."""
    deadline = time.monotonic() + wait
    while robot in alive_robots(session, swarm, robot):
        if time.monotonic() >= deadline:
            return True
        time.sleep(0.1)
    return False
