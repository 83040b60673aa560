"""The live web dashboard (viser): a Zenoh client that draws the swarm, its errors and counters, and sends
pause/resume/reset and link-fault commands on the swarm's control keys.

``web.model`` holds the logic (no viser, no Zenoh: unit-tested), ``web.scene`` the 3-D scene in batched
nodes, ``web.panel`` the GUI, ``web.dashboard`` the process, ``web.cli`` the ``swarm dashboard`` command.
"""

# Shared by `swarm dashboard` and `swarm launch` (which must not import viser to know them).
DEFAULT_PORT = 8080
DEFAULT_HOST = "127.0.0.1"
