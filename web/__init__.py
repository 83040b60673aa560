"""The live web dashboard (viser): a Zenoh client that draws the swarm, its errors and counters, and sends
pause/resume/reset and link-fault commands on the swarm's control keys.

``web.model`` holds the logic (no viser, no Zenoh: unit-tested), ``web.scene`` the 3-D scene in batched
nodes, ``web.panel`` the GUI, ``web.dashboard`` the process, ``web.cli`` the ``swarm dashboard`` command.
"""

import errno
import socket

# Shared by `swarm dashboard` and `swarm launch` (which must not import viser to know them).
DEFAULT_PORT = 8080
DEFAULT_HOST = "127.0.0.1"


def listen_problem(host: str, port: int) -> tuple[str, str] | None:
    """Why the dashboard cannot listen on ``host:port`` now, and which of the two is at fault ("port" or "host");
    None if it can (viser would silently move to the next port otherwise)."""
    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
    except (socket.gaierror, UnicodeError) as exc:
        return f"{host} is not an address ({exc})", "host"
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return f"port {port} of {host} is in use", "port"
            if exc.errno == errno.EADDRNOTAVAIL:
                return f"{host} is not an address of this machine", "host"
            return f"{host}:{port}: {exc.strerror or exc}", "port" if exc.errno == errno.EACCES else "host"
    return None
