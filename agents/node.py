"""A robot process: the controller of ``agents.controller`` wired to Zenoh, a clock and its record file."""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from agents.controller import RobotController, TickOutput
from agents.counters import RobotCounters
from agents.link import Inbox
from launch.zenoh_config import client_config, open_session
from swarm.body import SimulatedUnicycle
from swarm.messages import (
    ClockMessage,
    Rejected,
    StatusMessage,
    alive_key,
    check_freshness,
    clock_key,
    control_key,
    decode_clock,
    decode_control,
    decode_pose,
    pose_key,
    status_key,
)
from swarm.record import row_text
from swarm.scenario import Scenario

STATUS_PERIOD = 0.25  # s of wall time between status messages
FIRST_CLOCK_TIMEOUT = 60.0  # s to wait for the swarm's clock
LOCKSTEP_PARENT_WAIT = 5.0  # s to wait for the parent's previous tick in lockstep before going on without it
CATCH_UP_LIMIT = 1.0  # s: later than this, skip ticks instead of running them back to back
FUTURE_TOLERANCE = 1.0  # s of swarm time a sample may be ahead of this robot
ROBOT_LEASE_MS = 1000  # a hung robot's liveliness token disappears after about this long


class Stop(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Raised inside the loop when the process is asked to stop."""


class RobotNode:
    def __init__(self, sc: Scenario, robot_id: str, *, connect: list[str], zenoh_config: Path | None,
                 out: Path | None, clock_mode: str, zenoh_extra: dict[str, Any] | None = None) -> None:
        self.sc = sc
        self.id = robot_id
        self.spec = sc.robot(robot_id)
        self.clock_mode = clock_mode
        self.body = SimulatedUnicycle(np.asarray(self.spec.pose), self.spec.noise)
        self.ctrl = RobotController(sc, robot_id, self.body)
        self.counters = RobotCounters()
        self.stopping = False
        self.state = "starting"
        self.clock: ClockMessage | None = None
        self.parent_inbox, self.ctl_inbox = Inbox(), Inbox()
        self.out = out
        self.record = None
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            self.record = (out / f"{robot_id}.csv").open("w", buffering=1 << 16)
        extra = {"transport/link/tx/lease": ROBOT_LEASE_MS, **(zenoh_extra or {})}
        self.session = open_session(client_config(connect, zenoh_config, extra), f"robot {robot_id}")
        name = sc.name
        self.pub_pose = self.session.declare_publisher(pose_key(name, robot_id))
        self.pub_status = self.session.declare_publisher(status_key(name, robot_id))
        self.subs = [
            self.session.declare_subscriber(clock_key(name), self.ctl_inbox.callback()),
            self.session.declare_subscriber(control_key(name, "**"), self.ctl_inbox.callback()),
        ]
        self.parent_sub: Any = None
        if self.spec.parent is not None:
            self.parent_sub = self.session.declare_subscriber(
                pose_key(name, self.spec.parent), self.parent_inbox.callback()
            )
        # Declared last: whoever sees the token may rely on the subscriptions above being in place.
        self.token = self.session.liveliness().declare_token(alive_key(name, robot_id))
        self.last_status = 0.0
        self.last_out: TickOutput | None = None

    # --- inputs ---------------------------------------------------------------------------------------

    def handle_control(self) -> None:
        for payload, key, _ in self.ctl_inbox.drain():
            if key.endswith("/clock"):
                msg = decode_clock(payload)
                if isinstance(msg, Rejected):
                    self.counters.rejected["clock_" + msg.reason] += 1
                    continue
                self.clock = msg
                if msg.stop:
                    raise Stop
                continue
            cmd = decode_control(payload)
            if isinstance(cmd, Rejected):
                self.counters.rejected["control_" + cmd.reason] += 1
                continue
            if cmd.command == "reset":
                self.body.reset(np.asarray(self.spec.pose))
                self.ctrl.reset_link()
            elif cmd.command == "stop":
                raise Stop

    def take_parent_samples(self, now_t: float) -> None:
        for payload, _key, arrived in self.parent_inbox.drain():
            self.counters.received += 1
            msg = decode_pose(payload, key_robot=self.ctrl.parent_id)
            if isinstance(msg, Rejected):
                self.counters.rejected[msg.reason] += 1
                continue
            bad = check_freshness(msg, now_t, None, max_age=float(self.spec.delay) + 1.0, future=FUTURE_TOLERANCE)
            if bad is not None:
                self.counters.rejected[bad.reason] += 1
                continue
            self.counters.accepted += 1
            self.counters.latencies.append(arrived - msg.w)
            self.ctrl.offer(msg)
        self.counters.callback_errors = self.parent_inbox.errors + self.ctl_inbox.errors

    # --- one tick -------------------------------------------------------------------------------------

    def run_tick(self, k: int) -> None:
        t = k * self.sc.dt
        self.take_parent_samples(t)
        out, dup, late = self.ctrl.step(k)
        self.counters.ticks += 1
        self.counters.duplicates += dup
        self.counters.late += late
        e12 = math.hypot(out.xi[0], out.xi[1])
        self.counters.last_e12, self.counters.last_e3 = e12, abs(float(out.xi[2]))
        if self.record is not None:
            self.record.write(row_text(out.t, self.id, out.row()))
        self.pub_pose.put(out.message(self.id, time.time()).encode())
        self.last_out = out
        self.state = "ok"

    def publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last_status < STATUS_PERIOD:
            return
        self.last_status = now
        k = self.last_out.k if self.last_out else -1
        t = self.last_out.t if self.last_out else 0.0
        msg = StatusMessage(id=self.id, parent=self.ctrl.parent_id, state=self.state, k=k, t=t,
                            counters=self.counters.status_numbers())
        self.pub_status.put(msg.encode())

    # --- clocks ---------------------------------------------------------------------------------------

    def sleep(self, seconds: float) -> None:
        """Sleep in short steps so that a signal, a clock change or a command is seen promptly."""
        end = time.monotonic() + seconds
        while not self.stopping:
            left = end - time.monotonic()
            if left <= 0:
                return
            self.ctl_inbox.wait(min(left, 0.05))
            self.handle_control()
        raise Stop

    def wait_for_clock(self) -> ClockMessage:
        deadline = time.monotonic() + FIRST_CLOCK_TIMEOUT
        while self.clock is None:
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"robot {self.id}: no clock on {clock_key(self.sc.name)} after {FIRST_CLOCK_TIMEOUT:.0f} s "
                    "(is `swarm launch` running for this scenario?)"
                )
            self.sleep(0.02)
        return self.clock

    def run(self) -> None:
        ticks = self.sc.ticks
        clock = self.wait_for_clock()
        if clock.mode != self.clock_mode:
            raise RuntimeError(f"robot {self.id}: started with --clock {self.clock_mode} but the swarm runs "
                               f"{clock.mode}")
        if clock.mode == "lockstep":
            self.run_lockstep(ticks)
        else:
            self.run_realtime(ticks)

    def run_lockstep(self, ticks: int) -> None:
        """Run every tick from 0, each as soon as the clock allows it (clock.k is the highest allowed)."""
        k = 0
        while k < ticks:
            self.handle_control()
            assert self.clock is not None
            if self.clock.k < k:
                self.publish_status()
                self.ctl_inbox.wait(0.05)
                if self.stopping:
                    raise Stop
                continue
            if self.spec.parent is not None and k > 0:
                self.wait_parent_tick(k - 1)
            self.run_tick(k)
            self.publish_status()
            k += 1

    def wait_parent_tick(self, needed: int) -> None:
        """Lockstep: the tick-k semantics needs the parent's sample k-1 (the sim has it by construction)."""
        deadline = time.monotonic() + LOCKSTEP_PARENT_WAIT
        while True:
            self.take_parent_samples(float((needed + 1) * self.sc.dt))
            if self.ctrl.newest_parent_tick() >= needed:
                return
            if time.monotonic() > deadline:
                self.counters.lockstep_timeouts += 1
                return
            self.parent_inbox.wait(0.01)
            if self.stopping:
                raise Stop

    def run_realtime(self, ticks: int) -> None:
        dt = self.sc.dt
        assert self.clock is not None
        k = max(0, math.ceil((time.time() - self.clock.epoch) * self.clock.speed / dt))
        while k < ticks:
            self.handle_control()
            clock = self.clock
            t = k * dt
            if clock.paused_at is not None and t >= clock.paused_at - 1e-9:
                self.state = "paused"
                self.publish_status()
                self.sleep(0.02)
                continue
            period = dt / clock.speed
            due = clock.epoch + k * period
            now = time.time()
            if now < due:
                self.sleep(due - now)
                continue
            if now - due > CATCH_UP_LIMIT:
                # Far behind (a stall, or a joiner): jump to the current tick, the body coasting meanwhile.
                k_now = min(ticks - 1, math.floor((now - clock.epoch) / period))
                if self.last_out is not None and k_now > k:
                    self.body.apply(float(self.last_out.u[0]), float(self.last_out.u[1]), (k_now - k) * dt)
                self.counters.skipped_ticks += max(0, k_now - k)
                k = max(k, k_now)
            self.run_tick(k)
            if time.time() > due + period:
                self.counters.deadline_misses += 1
            self.publish_status()
            k += 1

    # --- exit -----------------------------------------------------------------------------------------

    def close(self) -> None:
        try:
            self.state = "stopped"
            self.publish_status(force=True)
        except Exception:
            pass
        if self.record is not None:
            self.record.close()
        if self.out is not None:
            (self.out / f"{self.id}.json").write_text(json.dumps(self.counters.as_dict(), indent=1) + "\n")
        for s in [*self.subs, self.parent_sub]:
            if s is not None:
                with contextlib.suppress(Exception):
                    s.undeclare()
        with contextlib.suppress(Exception):
            self.token.undeclare()
        self.session.close()


def install_stop_handlers(node_ref: list[RobotNode]) -> None:
    def on_signal(signum: int, frame: FrameType | None) -> None:
        for n in node_ref:
            n.stopping = True
        if not node_ref:
            raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)


def main_node(sc: Scenario, robot_id: str, **kw: Any) -> int:
    holder: list[RobotNode] = []
    install_stop_handlers(holder)
    try:
        node = RobotNode(sc, robot_id, **kw)
    except ConnectionError as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        return 3
    holder.append(node)
    try:
        node.run()
    except Stop:
        pass
    except RuntimeError as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        return 4
    finally:
        node.close()
    return 0
