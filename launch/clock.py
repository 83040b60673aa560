"""``python -m launch.clock``: the swarm's clock, in its own process.

realtime  publishes the shared epoch (again every half second for robots that join late); ``pause``
          fixes the swarm time at which every robot stops, ``resume`` moves the epoch on.
lockstep  publishes the highest tick robots may run, from the progress each robot reports (``robot/<id>/tick``,
          after each batch of its pose messages); each robot runs a tick only once it holds its
          parent's previous one, so every run is the simulator's, bit for bit.  With ``--window 1`` the
          clock announces tick k + 1 only after every robot has published tick k; a wider window lets
          robots pipeline (a follower a batch of ticks behind its parent) with the same result, faster; the
          bound moves in steps of half the window.
Both start once every expected robot's liveliness token is up, and skip robots whose token goes away; in
lockstep with ``--await-restart S``, a robot whose token goes before its last tick holds the others back for up
to S seconds, until it is up again: the launcher restarts it (``restart = true``) from the tick after its last,
and its parent's past (kept as far back as its children read, and a window) still holds what that tick reads.
The run's last tick then waits for every robot to have run the one before: near the end the window reaches it,
and a parent that had ended its run would be gone with its past.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from launch.parent_death import stop_on_signals
from launch.security import CLOCK, SecurityError, add_client_options, client_options_extra
from launch.zenoh_config import (
    DEFAULT_ENDPOINT,
    LoginRefusedError,
    ZenohConfigError,
    client_config,
    open_session,
    undeclare_all,
)
from swarm.messages import (
    LOCKSTEP_WINDOW,
    ClockMessage,
    Rejected,
    alive_key,
    clock_key,
    control_key,
    decode_control,
    decode_progress,
    lockstep_report_every,
    progress_key,
    robot_of_key,
)
from swarm.options import count, positive_float

REPUBLISH = 0.5  # s between repeats of the realtime clock message
END_NOTICE = 1.0  # wall s before the real-time run's end from which the clock announces its end tick
NOBODY_LEFT = 5.0  # s without a living robot after which a lockstep clock ends (they all died before the end)
START_LEAD = 0.3  # s between announcing the epoch and tick 0


def awaited(dead_since: dict[str, float], now: float, wait: float) -> set[str]:
    """The dead robots still awaited at monotonic time ``now``: those whose token went less than ``wait`` s ago."""
    return {r for r, since in dead_since.items() if now - since < wait}


def last_allowed(ticks: int, low: int, await_restart: float) -> int:
    """The highest tick the clock may allow whatever its window: awaiting restarts, the last one only once every
    robot has run the one before (``low``), so that none ends its run, and goes, while a dead one may come back:
    a restarted robot takes its parent's past from the parent's process."""
    return ticks if await_restart <= 0 or low >= ticks - 2 else ticks - 2


def lowest_tick(done: dict[str, int], live: set[str]) -> int:
    """The last tick every robot has run: over the living ones (a dead robot holds nobody back), or, once all are
    gone, over those that reported (their last progress and their tokens' going race each other, and no robot
    left alive is not a tick of -1); -1 before any report."""
    return min((done.get(r, -1) for r in (live or done)), default=-1)


class Clock:
    def __init__(self, session: object, swarm: str, mode: str, dt: float, speed: float, ticks: int,
                 expected: list[str], window: int, await_restart: float = 0.0, welcome: list[str] | None = None,
                 welcome_wait: float = 0.0, formation: str | None = None) -> None:
        self.s: zenoh.Session = session  # type: ignore[assignment]
        self.swarm, self.mode, self.dt, self.speed, self.ticks = swarm, mode, dt, speed, ticks
        # In every message: a robot whose run is another (dt, duration, formation) refuses it in one line.
        self.run_fields: dict[str, Any] = {"dt": dt, "ticks": ticks, "formation": formation}
        self.expected = set(expected)
        # Real time: robots started elsewhere, waited for up to welcome_wait s from now but not required.
        self.welcome, self.welcome_until = set(welcome or ()), time.monotonic() + welcome_wait
        self.window = max(1, window)
        self.step = lockstep_report_every(self.window)
        self.alive: set[str] = set()
        self.done: dict[str, int] = {}  # robot -> highest tick published
        self.await_restart = await_restart  # s a lockstep robot that died before its end holds the others back
        self.dead_since: dict[str, float] = {}  # such a robot -> monotonic s its token went
        self.lock = threading.Condition()
        self.paused = False
        self.epoch = 0.0
        self.paused_at: float | None = None
        self.pub = self.s.declare_publisher(clock_key(swarm))
        self.subs = [
            self.s.liveliness().declare_subscriber(alive_key(swarm, "*"), self._on_alive, history=True),
            self.s.declare_subscriber(control_key(swarm, "**"), self._on_control),
        ]
        if mode == "lockstep":
            self.subs.append(self.s.declare_subscriber(progress_key(swarm, "*"), self._on_progress))

    def _on_alive(self, sample: object) -> None:
        rid = robot_of_key(str(sample.key_expr))  # type: ignore[attr-defined]
        if rid is None:
            return
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:  # type: ignore[attr-defined]
                self.alive.discard(rid)
                if self.await_restart > 0 and -1 < self.done.get(rid, -1) < self.ticks - 1:
                    self.dead_since[rid] = time.monotonic()
            else:
                self.alive.add(rid)
                self.dead_since.pop(rid, None)
            self.lock.notify_all()

    def _on_progress(self, sample: object) -> None:
        key_robot = robot_of_key(str(sample.key_expr))  # type: ignore[attr-defined]
        msg = decode_progress(sample.payload.to_bytes(), key_robot)  # type: ignore[attr-defined]
        if isinstance(msg, Rejected):
            return
        with self.lock:
            if msg.k > self.done.get(msg.id, -1):
                self.done[msg.id] = msg.k
                self.lock.notify_all()

    def _on_control(self, sample: object) -> None:
        cmd = decode_control(sample.payload.to_bytes())  # type: ignore[attr-defined]
        if isinstance(cmd, Rejected):
            return
        with self.lock:
            if cmd.command == "pause" and not self.paused:
                self.paused = True
                if self.mode == "realtime":
                    now_t = (time.time() - self.epoch) * self.speed
                    self.paused_at = (math.floor(now_t / self.dt) + 2) * self.dt
                    self.publish()
            elif cmd.command == "resume" and self.paused:
                self.paused = False
                if self.mode == "realtime" and self.paused_at is not None:
                    self.epoch = time.time() + 0.05 - self.paused_at / self.speed
                    self.paused_at = None
                    self.publish()
            elif cmd.command == "stop":
                self.announce_stop()
            self.lock.notify_all()

    def announce_stop(self, end: int = -1) -> None:
        """The run is over for every robot: an operator's stop (``end`` -1: now), or the clock's own end (``end``
        its tick count: a robot behind runs its ticks up to it). A robot started by hand with a longer scenario
        than the launcher's would otherwise tick on alone after the run."""
        self.pub.put(ClockMessage(mode=self.mode, epoch=self.epoch, speed=self.speed, k=end, stop=True,
                                  **self.run_fields).encode())

    def publish(self, k: int = -1) -> None:
        self.pub.put(ClockMessage(mode=self.mode, epoch=self.epoch, speed=self.speed, k=k,
                                  paused_at=self.paused_at, **self.run_fields).encode())

    def wait_for_robots(self, stop: threading.Event, timeout: float) -> None:
        end = time.monotonic() + timeout
        with self.lock:
            while not self.expected <= self.alive:
                if stop.is_set():
                    return
                if time.monotonic() > end:
                    missing = ", ".join(sorted(self.expected - self.alive))
                    raise RuntimeError(f"clock: robots not up after {timeout:.0f} s: {missing}")
                self.lock.wait(0.1)
            # Those already waiting for the router (started before the launch) connect within their retry period
            # (launch.zenoh_config.CONNECT_RETRY): they too run from tick 0.
            while not self.welcome <= self.alive and time.monotonic() < self.welcome_until and not stop.is_set():
                self.lock.wait(0.05)

    def run(self, stop: threading.Event, start_timeout: float) -> None:
        self.wait_for_robots(stop, start_timeout)
        if self.mode == "realtime":
            self.epoch = time.time() + START_LEAD
            while not stop.is_set():
                with self.lock:
                    end_wall = self.epoch + self.ticks * self.dt / self.speed  # moved on by every resume
                    running = self.paused_at is None
                    self.publish()
                    if running and time.time() > end_wall - END_NOTICE:
                        # Told ahead, a robot with a longer --duration stops after the swarm's last tick, whatever
                        # this message's delay (repeated, for robots that join meanwhile).
                        self.announce_stop(self.ticks)
                if running and time.time() > end_wall + 2.0:
                    return
                stop.wait(REPUBLISH)
            return
        bound = self.window - 1
        last_pub = 0.0
        sent = -2  # the last tick bound announced (-1: paused)
        last_live = time.monotonic()
        while not stop.is_set():
            with self.lock:
                live = self.alive | awaited(self.dead_since, time.monotonic(), self.await_restart)
                low = lowest_tick(self.done, live)
                if low >= self.ticks - 1:
                    return
                if live:
                    last_live = time.monotonic()
                elif time.monotonic() - last_live > NOBODY_LEFT:
                    print(f"clock: no robot left at tick {low} of {self.ticks}", flush=True)
                    return
                if not self.paused:
                    bound = max(bound, low + self.window)
                allowed = -1 if self.paused else min(bound, last_allowed(self.ticks, low, self.await_restart))
                # Announce in steps of half the window, not every tick: robots keep at least half a window of
                # ticks in hand, and the clock's messages (one per robot per announcement) drop tenfold.
                step = allowed == -1 or allowed == self.ticks or allowed - sent >= self.step
                if time.monotonic() - last_pub > REPUBLISH or (allowed != sent and step):
                    self.publish(allowed)
                    sent = allowed
                    last_pub = time.monotonic()
                self.lock.wait(0.1)

    def close(self) -> None:
        undeclare_all(self.subs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m launch.clock", description="The swarm's clock.")
    p.add_argument("--swarm", required=True)
    p.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument("--dt", type=float, required=True)
    p.add_argument("--ticks", type=int, required=True)
    p.add_argument("--speed", type=positive_float, default=1.0)
    p.add_argument("--window", type=count, default=LOCKSTEP_WINDOW)
    p.add_argument("--expect", default="", help="comma-separated robot ids to wait for")
    p.add_argument("--await-restart", type=float, default=0.0, metavar="S",
                   help="lockstep: a robot that dies before its last tick holds the others back for up to S s, "
                   "until it is up again (a restart; default 0: a dead robot holds nobody back)")
    p.add_argument("--welcome", default="", metavar="IDS",
                   help="realtime: comma-separated robots started elsewhere, waited for up to --welcome-wait s "
                   "after the clock starts (those already waiting for the router run from tick 0), then not")
    p.add_argument("--welcome-wait", type=float, default=0.0, metavar="S")
    p.add_argument("--formation", metavar="HASH", help="swarm.scenario.formation_fingerprint of the run's scenario")
    p.add_argument("--start-timeout", type=float, default=60.0)
    p.add_argument("--connect", action="append", metavar="ENDPOINT")
    p.add_argument("--zenoh-config", type=Path)
    add_client_options(p)
    args = p.parse_args(argv)
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        extra = client_options_extra(args.credentials, args.tls_ca, principals=[CLOCK], zenoh_config=args.zenoh_config)
        session = open_session(client_config(args.connect or [DEFAULT_ENDPOINT], args.zenoh_config, extra), "clock")
    except (SecurityError, ZenohConfigError, LoginRefusedError) as exc:  # the user's own files: a usage error
        print(f"swarm: {exc}", file=sys.stderr)
        return 2
    except ConnectionError as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        return 3
    clock = None
    try:
        clock = Clock(session, args.swarm, args.mode, args.dt, args.speed, args.ticks,
                      [r for r in args.expect.split(",") if r], args.window, args.await_restart,
                      [r for r in args.welcome.split(",") if r], args.welcome_wait, args.formation)
        clock.run(stop, args.start_timeout)
        clock.announce_stop(-1 if stop.is_set() else args.ticks)  # stopped (SIGTERM, a stop command), or the end
    except RuntimeError as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        return 4
    finally:
        if clock is not None:
            clock.close()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
