"""Pure, typed core of the leader-follower formation controller.

Nothing in this package opens a socket, starts a process or reads a clock: the agents, the
launcher and the dashboard are thin shells around it.  The single discrete-time semantics that
both the simulator and the distributed agents follow is written down in :mod:`swarm.tick`.
"""

__version__ = "0.1.0"
