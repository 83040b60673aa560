"""What the launcher's table and the dashboard's panel show: each robot's latest status and liveliness,
gathered from ``swarm/<swarm>/**`` by any Zenoh client."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from launch.rates import RateWindow, drop_rate
from launch.zenoh_config import has_router, undeclare_all
from swarm.messages import (
    LEAVING_STATES,
    Rejected,
    StatusMessage,
    alive_key,
    decode_status,
    robot_of_key,
    status_key,
)

STALE_AFTER = 1.0  # s without a status message: the robot is "stale"
# With its router, a client loses every other's liveliness token at once: a robot whose token went this much
# before the loss was seen (it is polled 4 times a second) had gone by itself.
LOSS_SLACK = 1.0
# s after the router is back during which a robot whose token is not back yet is taken as still reconnecting:
# each client retries on its own, every 1 s at first and up to every 4 s.
RECONNECT_GRACE = 5.0
NO_ROUTER = "no router"


@dataclass
class RobotView:
    id: str
    parent: str | None
    alive: bool = False
    ever_alive: bool = False
    status: StatusMessage | None = None
    status_wall: float = 0.0
    rate_hz: float = float("nan")
    _rate_ref: tuple[float, int] | None = None
    # Its status' counts of its parent's ticks and of those that reached it, over the last RATE_WINDOW s: the
    # drop rate of now, as the dashboard shows it (the robot's own is over the whole run, in which a fault
    # cleared long ago still shows, and a delay's samples in flight count as lost).
    parent_ticks: RateWindow = field(default_factory=RateWindow)
    parent_delivered: RateWindow = field(default_factory=RateWindow)
    gone_at: float = -math.inf  # monotonic s its token last went

    def state(self, now: float) -> str:
        if self.status is not None and self.status.state in LEAVING_STATES:
            return self.status.state
        if self.ever_alive and not self.alive:
            return "dead"  # its token went without a word ("lost" is a live robot's whose parent went)
        if self.status is None:
            return "starting"
        if self.status.state in ("stopped", "paused", "stale", "lost"):
            return self.status.state
        if now - self.status_wall > STALE_AFTER:
            return "stale"
        return self.status.state

    def counter(self, name: str) -> float:
        return float("nan") if self.status is None else self.status.counters.get(name, float("nan"))


@dataclass
class SwarmWatch:
    """Subscribes to every robot's status and liveliness; thread-safe snapshot for rendering."""

    session: zenoh.Session
    swarm: str
    robots: dict[str, RobotView] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)
    subs: list[Any] = field(default_factory=list)
    router_up: bool = True  # opened, the session had one
    router_lost: float = -math.inf  # monotonic s when the loss of the router was seen
    router_back: float = -math.inf  # monotonic s when it was seen back

    @classmethod
    def start(cls, session: zenoh.Session, swarm: str, parents: dict[str, str | None]) -> SwarmWatch:
        w = cls(session=session, swarm=swarm, robots={r: RobotView(r, p) for r, p in parents.items()})
        w.subs = [
            session.declare_subscriber(status_key(swarm, "*"), w._on_status),
            session.liveliness().declare_subscriber(alive_key(swarm, "*"), w._on_alive, history=True),
        ]
        return w

    def _view(self, rid: str) -> RobotView:
        if rid not in self.robots:
            self.robots[rid] = RobotView(rid, None)
        return self.robots[rid]

    def _on_alive(self, sample: zenoh.Sample) -> None:
        rid = robot_of_key(str(sample.key_expr))
        if rid is None:
            return
        with self.lock:
            v = self._view(rid)
            v.alive = sample.kind != zenoh.SampleKind.DELETE
            v.ever_alive = v.ever_alive or v.alive
            if not v.alive:
                v.gone_at = time.monotonic()

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            rid = robot_of_key(str(sample.key_expr))
            msg = decode_status(sample.payload.to_bytes(), rid)
            if isinstance(msg, Rejected) or rid is None:
                return
            self.on_status_message(rid, msg, time.monotonic())
        except Exception:  # a bad status must never take the watcher down
            pass

    def on_status_message(self, rid: str, msg: StatusMessage, now: float) -> None:
        """A robot's validated status, arrived at monotonic time ``now``."""
        with self.lock:
            v = self._view(rid)
            v.parent = msg.parent
            if v._rate_ref is None or now - v._rate_ref[0] > 5.0:
                v._rate_ref = (now, msg.k)
            elif now - v._rate_ref[0] > 0.5:
                v.rate_hz = (msg.k - v._rate_ref[1]) / (now - v._rate_ref[0])
                if now - v._rate_ref[0] > 2.0:
                    v._rate_ref = (now, msg.k)
            v.status, v.status_wall = msg, now
            v.parent_ticks.add(msg.t, msg.counters.get("parent_ticks", float("nan")))
            v.parent_delivered.add(msg.t, msg.counters.get("parent_ticks_delivered", float("nan")))

    def check_router(self) -> bool | None:
        """Poll the session: False if it has just lost its router, True if it just has it again, else None."""
        up = has_router(self.session)
        with self.lock:
            if up == self.router_up:
                return None
            self.router_up = up
            if up:
                self.router_back = time.monotonic()
            else:
                self.router_lost = time.monotonic()
        return up

    def unreachable(self, v: RobotView, now: float) -> bool:
        """Whether a robot is out of this session's sight for want of a router (not known to be gone): its token
        went with the router, or has not come back with it yet."""
        if not v.ever_alive or v.alive:
            return not self.router_up
        went_with_it = v.gone_at >= self.router_lost - LOSS_SLACK
        return went_with_it and (not self.router_up or now - self.router_back < RECONNECT_GRACE)

    def snapshot(self) -> list[dict[str, Any]]:
        """One row per robot: parent, rate, misses, latency, drops, errors and state ("no router" for a robot
        this session cannot see since its router went away: the row is its last status)."""
        now = time.monotonic()
        with self.lock:
            views = list(self.robots.values())
            ticks = {v.id: v.counter("ticks") for v in views}
            windowed = {v.id: drop_rate(v.parent_delivered.rate(), v.parent_ticks.rate()) for v in views}
        rows = []
        for v in views:
            state = v.state(now)
            if state not in LEAVING_STATES and self.unreachable(v, now):
                state = NO_ROUTER
            received = v.counter("delivered")
            parent_ticks = ticks.get(v.parent, float("nan")) if v.parent else float("nan")
            drops = max(0.0, parent_ticks - received) if v.parent else float("nan")
            ran = v.status is not None and v.status.k >= 0  # before its first tick it has dropped nothing
            whole_run = (v.counter("drop_rate") if v.status and "drop_rate" in v.status.counters
                         else drops / parent_ticks if ran and v.parent and parent_ticks > 0 else float("nan"))
            rows.append({
                "id": v.id,
                "parent": v.parent,
                "tick": v.status.k if v.status else -1,
                "rate_hz": v.rate_hz,
                "deadline_misses": v.counter("deadline_misses"),
                "latency_p50_ms": v.counter("latency_p50_ms"),
                # Over the window once it spans half a second; before, the robot's own count over the run
                # (ticks of its parent it never got), or the difference of two robots' counters read at
                # different instants as the last resort.
                "drop_rate": windowed[v.id] if windowed[v.id] == windowed[v.id] else whole_run,
                "rejected": v.counter("rejected_total"),
                "e12": v.counter("last_e12"),
                "e3": v.counter("last_e3"),
                "state": state,
            })
        return rows

    def close(self) -> None:
        undeclare_all(self.subs)
