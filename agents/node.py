"""A robot process: the controller of ``agents.controller`` wired to Zenoh, a clock and its record file."""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import signal
import sys
import time
from collections import deque
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import zenoh

from agents.controller import RobotController, TickOutput
from agents.counters import RobotCounters, earlier_runs, write_counters
from agents.guard import ClockGuard, RejectLog
from agents.link import Inbox
from agents.parent_link import ParentLink
from launch.alive import AlreadyRunning, still_alive
from launch.zenoh_config import LoginRefusedError, client_config, has_router, open_session
from swarm.body import Body, simulated
from swarm.delay_buffer import ReadKind
from swarm.faults import FaultError, FaultSpec, LinkShaper, format_fault, link_name, link_spec, parse_fault
from swarm.messages import (
    BATCH_MAX,
    HISTORY_LEN,
    HISTORY_MAX,
    LOCKSTEP_WINDOW,
    MAX_ABS,
    ClockMessage,
    ControlMessage,
    ProgressMessage,
    Rejected,
    StatusMessage,
    alive_key,
    clock_key,
    control_key,
    decode_clock,
    decode_control,
    faults_key,
    lockstep_report_every,
    past_batches,
    past_key,
    pose_key,
    progress_key,
    status_key,
    unsendable,
)
from swarm.record import row_text
from swarm.scenario import Scenario, formation_fingerprint
from swarm.tick import tick_time

STATUS_PERIOD = 0.25  # s of wall time between status messages
# s of wall time between writes of the counters file while running: a robot killed (SIGKILL, a crash) cannot
# write it at its end, and its restart's file would have lost all it counted.
COUNTERS_EVERY = 5.0
ROUTER_CHECK_EVERY = 1.0  # s of wall time between asks whether the router is there (~45 us each, just woken)
FIRST_CLOCK_TIMEOUT = 60.0  # s to wait for the swarm's clock
LOCKSTEP_PARENT_WAIT = 5.0  # s to wait for the parent's previous tick in lockstep before going on without it
CATCH_UP_LIMIT = 1.0  # s: later than this, skip ticks instead of running them back to back
FUTURE_TOLERANCE = 1.0  # s of swarm time a sample may be ahead of this robot
ROBOT_LEASE_MS = 1000  # a hung robot's liveliness token disappears after about this long
MAX_EVENTS = 10_000  # mode changes kept for the robot's .json
PARENT_GONE_GRACE = 0.05  # s of wall time to wait for a vanished parent's last samples
CRASH_GRACE = 0.2  # s a robot crashing at --crash-at waits, its last pose sent, before it kills itself
PAST_TIMEOUT = 2.0  # s a robot joining late or re-attached waits for its parent's past (answered within milliseconds)
FAULTS_TIMEOUT = 1.0  # s a starting robot waits for the fault commands a running one applied
PARENT_ABSENT_GRACE = 2.0  # s of wall time a restarted robot ticks before it takes an absent parent as lost


class Stop(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Raised inside the loop when the process is asked to stop."""


class RobotNode:
    def __init__(self, sc: Scenario, robot_id: str, *, connect: list[str], zenoh_config: Path | None,
                 out: Path | None, clock_mode: str, zenoh_extra: dict[str, Any] | None = None,
                 faults: list[FaultSpec] | None = None, start_pose: list[float] | None = None,
                 window: int = LOCKSTEP_WINDOW, clock_wait: float = FIRST_CLOCK_TIMEOUT,
                 crash_at: int | None = None, body: Body | None = None, start_tick: int | None = None) -> None:
        self.sc = sc
        self.start_tick = start_tick  # lockstep, a restart: the tick after the last one its record holds
        self.crash_at = crash_at  # the tick after which this process crashes (swarm launch --kill)
        self.clock_wait = clock_wait
        self.id = robot_id
        self.spec = sc.robot(robot_id)
        self.clock_mode = clock_mode
        pose = start_pose or self.spec.pose
        self.body = body if body is not None else simulated(self.spec, (pose[0], pose[1], pose[2]))
        self.ctrl = RobotController(sc, robot_id, self.body)
        self.counters = RobotCounters()
        self.reject = RejectLog(f"robot {robot_id}", self.counters.rejected)  # counts and logs refusals
        self.clock_guard = ClockGuard(clock_mode, sc.ticks, sc.dt, window, formation_fingerprint(sc))
        self.stopping = False
        self.failure: str | None = None  # the one line it ended with, kept in its counters file
        self.stopped_by_clock = False  # the clock said the run is over (its end, or an operator's stop)
        self.end_tick: int | None = None  # real time: the swarm's run ends at this tick (the clock's end)
        self.state = "starting"
        self.clock: ClockMessage | None = None
        self.parent_inbox, self.ctl_inbox = Inbox(), Inbox()
        self.faults: list[FaultSpec] = [*sc.faults, *(faults or [])]
        # The fault commands applied at run time (encoded), for a robot that starts later (a restart) to apply
        # too: replaced, not changed, so that the queryable's thread reads one whole tuple.
        self.fault_commands: tuple[bytes, ...] = ()
        # A lockstep parent may run up to the clock's window ahead of this robot.
        future = FUTURE_TOLERANCE + (window * sc.dt if clock_mode == "lockstep" else 0.0)
        self.link = ParentLink(self.ctrl, self.counters, self.reject, sc.dt, future)
        self.configure_shaper()
        self.lost_at_k = -1  # the link's raw_newest_k when the parent was lost
        self.loss_at_tick: int | None = None  # lockstep: the tick from which a parent's loss acts
        self.alive: set[str] = set()
        self.ever_alive: set[str] = set()
        self.out = out
        self.record = None
        self.earlier_runs: list[Any] = []  # the counters of this robot's earlier processes (it was restarted)
        self.counters_saved = -math.inf  # its first status writes the file: a robot killed early leaves one too
        self.write_error: str | None = None  # why close() could not write this robot's files, if it could not
        self.restarted = start_pose is not None or start_tick is not None
        self.mode = "ok"
        self.events: list[tuple[float, str]] = []  # (swarm time, new mode or "reattached to ID"), in the .json
        extra = {"transport/link/tx/lease": ROBOT_LEASE_MS, **(zenoh_extra or {})}
        self.session = open_session(client_config(connect, zenoh_config, extra), f"robot {robot_id}")
        self.connect = list(connect)
        self.router_lost: float | None = None  # monotonic s when its router went, while it is away
        self.router_checked = -math.inf  # monotonic s of the last ask
        self.router_outages: list[list[float | None]] = []  # [swarm time it went, swarm time it was back or None]
        name = sc.name
        # Two processes of one robot would both publish its poses: its child would follow a mix of the two.  A
        # restart waits for its dead predecessor's token to go.
        wait = 2.5 * ROBOT_LEASE_MS / 1000 if self.restarted else 0.0
        if still_alive(self.session, name, robot_id, wait):
            self.session.close()  # before its token or any pose: the running one's child never sees this one
            raise AlreadyRunning(f"robot {robot_id} of swarm {name} is already running at {', '.join(connect)} "
                                 "(its liveliness token is up): stop it first, or start another --id")
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            # Appended to: a restarted robot continues its own record.  Line-buffered: one write per tick, so
            # the record is complete up to the last tick even if the process is killed (SIGKILL, a crash).
            path = out / f"{robot_id}.csv"
            self.earlier_runs = earlier_runs(out / f"{robot_id}.json")
            self.record = path.open("a", buffering=1)
            if path.stat().st_size and not _ends_with_newline(path):
                self.record.write("\n")  # the last process's line cut short (a disk that filled up): not this one's
        self.pub_pose = self.session.declare_publisher(pose_key(name, robot_id))
        self.pub_status = self.session.declare_publisher(status_key(name, robot_id))
        # Lockstep: poses go out in batches of up to half a window of ticks (at most BATCH_MAX), and each batch is
        # followed by a small progress report for the clock, which so receives no pose message at all.
        self.batch = 1 if clock_mode != "lockstep" else min(BATCH_MAX, lockstep_report_every(window))
        self.unpublished = 0  # ticks run but not yet published (lockstep batches)
        self.pub_progress = self.session.declare_publisher(progress_key(name, robot_id))
        self.clock_key = clock_key(name)
        self.subs: list[Any] = [
            self.session.declare_subscriber(clock_key(name), self.ctl_inbox.callback()),
            self.session.declare_subscriber(control_key(name, "**"), self.ctl_inbox.callback()),
        ]
        self.parent_sub: Any = None
        self.subscribe_parent()
        self.alive_inbox = Inbox()
        self.subs.append(self.session.liveliness().declare_subscriber(
            alive_key(name, "*"), self.alive_inbox.callback_liveliness(), history=True))
        # Its past for a child that joins late (started by hand, or restarted) and a grandchild that re-attaches
        # to it (its parent died): as far back as they read, and a second (or, in lockstep, a window of ticks,
        # which this robot may be ahead) more.
        me = sc.tree.index(robot_id)
        reattach = sc.policy.on_parent_loss == "reattach"
        reach = max(sc.tree.child_delay(me), sc.tree.grandchild_delay(me) if reattach else 0.0)
        ahead = window if clock_mode == "lockstep" else math.ceil(1.0 / sc.dt)
        self.past: deque[tuple[float, ...]] = deque(
            maxlen=math.ceil(reach / sc.dt) + HISTORY_LEN + ahead + 1 if reach > 0 else 0)
        if reach > 0:
            self.subs.append(self.session.declare_queryable(past_key(name, robot_id), self.answer_past_query))
        self.take_faults_in_force()
        self.subs.append(self.session.declare_queryable(faults_key(name, robot_id), self.answer_faults_query))
        # Declared last: whoever sees the token may rely on the subscriptions above being in place.
        self.token = self.session.liveliness().declare_token(alive_key(name, robot_id))
        self.last_status = 0.0
        self.last_out: TickOutput | None = None
        self.first_tick_wall: float | None = None  # UNIX s at the end of the first and of the last tick run
        self.last_tick_wall: float | None = None
        self.next_k = 0
        # This robot's newest samples, newest first, each (k, t, x, y, theta, v, omega, b): the pose message's h.
        self.history: deque[tuple[float, ...]] = deque(maxlen=1 + HISTORY_MAX)

    # --- links --------------------------------------------------------------------------------------

    def subscribe_parent(self) -> None:
        if self.parent_sub is not None:
            self.parent_sub.undeclare()
            self.parent_sub = None
        self.parent_inbox.drain()
        if self.ctrl.parent_id is not None:
            self.parent_sub = self.session.declare_subscriber(
                pose_key(self.sc.name, self.ctrl.parent_id), self.parent_inbox.callback()
            )

    def configure_shaper(self) -> None:
        """(Re)build this robot's link shaper from the scenario's, the command line's and live faults."""
        parent = self.ctrl.parent_id
        if parent is None:
            self.link.shaper = None
            return
        spec = link_spec(self.faults, parent, self.id) or FaultSpec(link=link_name(parent, self.id))
        if self.link.shaper is None:
            self.link.shaper = LinkShaper(spec, link_name(parent, self.id))
        else:
            self.link.shaper.configure(spec)

    def watch_liveliness(self) -> None:
        """Parent loss: within one lease of the parent's token going, stop or re-attach (on_parent_loss)."""
        changed = False
        for kind, key, _arrived in self.alive_inbox.drain():
            rid = key.rsplit("/", 1)[-1]
            if kind == b"delete":
                self.alive.discard(rid)
            else:
                self.alive.add(rid)
                self.ever_alive.add(rid)
            changed = True
        parent = self.ctrl.parent_id
        if parent is None:
            return
        if (self.restarted and parent not in self.ever_alive and self.first_tick_wall is not None
                and time.time() - self.first_tick_wall > PARENT_ABSENT_GRACE):
            # Restarted into a swarm whose parent had died already: its token went before this robot subscribed,
            # so no loss will be announced; its absence this long into the run is the loss.
            self.ever_alive.add(parent)
            changed = True
        if changed and parent in self.ever_alive and parent not in self.alive:
            # The parent's last samples left before its token went but may arrive just after it: take them, then
            # judge (a parent that finished its run is gone, but not lost).
            grace = time.monotonic() + PARENT_GONE_GRACE
            self.take_parent_samples(float(tick_time(self.next_k, self.sc.dt)))
            while self.link.raw_newest_k < self.sc.ticks - 1 and time.monotonic() < grace:
                self.parent_inbox.wait(0.005)
                self.take_parent_samples(float(tick_time(self.next_k, self.sc.dt)))
            if self.link.raw_newest_k >= self.sc.ticks - 1:
                return
            self.lost_at_k = self.link.raw_newest_k
            self.link.new_span(forget=False)
            if self.clock_mode == "lockstep" and self.next_k <= self.lost_at_k + 1:
                # Tick k reads the parent's sample k - 1: its last samples still serve the ticks that need them,
                # and the loss acts from the first that needs one it never sent, whenever the wall clock told.
                self.loss_at_tick = self.lost_at_k + 2
                return
            self.on_parent_loss()
        elif self.ctrl.halted and parent in self.alive and self.link.raw_newest_k > self.lost_at_k:
            # The parent is back (restarted): go on once it has published again, so that its state (it may
            # stand still) is known before this robot moves.
            self.ctrl.halted = False

    def on_parent_loss(self) -> None:
        if self.sc.policy.on_parent_loss == "reattach":
            self.reattach()
        else:
            self.ctrl.halted = True

    def reattach(self) -> None:
        tree = self.sc.tree
        me = tree.index(self.id)
        delay = float(tree.delay[me])
        for anc in tree.ancestors(me):
            aid = tree.ids[anc]
            if aid != self.ctrl.parent_id and aid in self.alive:
                self.ctrl.reattach(aid, delay)
                self.counters.reattached += 1
                self.event(float(tick_time(self.next_k, self.sc.dt)), f"reattached to {aid}")
                self.subscribe_parent()
                self.link.new_span(forget=True)
                self.configure_shaper()
                self.take_parents_past(aid, delay)
                return
            delay += float(tree.delay[anc])
        self.ctrl.halted = True

    def join_at(self, k: int) -> None:
        """Start at tick k: past 0, this robot joins a running swarm (started by hand, or restarted), and its
        parent's last T seconds, which its first tick reads, were sent before it subscribed."""
        if self.crash_at is not None and k > self.crash_at:
            # Crashing at its first tick would look like a fault of the swarm, not of the option.
            raise RuntimeError(f"--crash-at {tick_time(self.crash_at, self.sc.dt):g}: robot {self.id} joins the "
                               f"swarm at t = {tick_time(k, self.sc.dt):.2f} s, after that time; it does not run")
        self.next_k = k
        if k > 0 and self.ctrl.parent_id is not None:
            self.link.lockstep = self.clock_mode == "lockstep"
            self.take_parents_past(self.ctrl.parent_id, self.ctrl.delay)

    def take_parents_past(self, parent: str, delay: float) -> None:
        """Joined late or re-attached to ``parent``, subscribed already: its samples from a little more than
        ``delay`` back, which it sent before this robot subscribed, from its past (a query; it keeps them for its
        children and grandchildren). The child then follows it at once instead of braking until that much of its
        path has arrived; and in lockstep what it takes is the same whenever the parent had sent it, so the run
        repeats to the bit."""
        k_from = max(0, self.next_k - math.ceil(delay / self.sc.dt - 1e-9) - HISTORY_LEN)
        self.link.taken_from_k = k_from
        # Every reply is a batch of the same key: Zenoh's default consolidation would keep only the last one.
        replies = self.session.get(f"{past_key(self.sc.name, parent)}?from={k_from}", timeout=PAST_TIMEOUT,
                                   consolidation=zenoh.ConsolidationMode.NONE)
        payloads = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
        self.link.take_past(payloads, float(tick_time(self.next_k, self.sc.dt)), self.swarm_now())

    def answer_past_query(self, query: Any) -> None:
        """A re-attached grandchild's query of this robot's past (``?from=K``): its kept samples from tick K on.
        Run on a Zenoh thread: nothing may raise out of it (a reply that fails leaves the grandchild with less
        of the past, which it bridges as it bridges a hole), and a bad ``from`` means all of it."""
        try:
            k_from = int(query.parameters.get("from") or 0)
        except (TypeError, ValueError):
            k_from = 0
        entries = [e for e in list(self.past) if e[0] >= k_from]  # list(): one step under the GIL
        with contextlib.suppress(Exception):
            for msg in past_batches(self.id, entries, time.time()):
                query.reply(query.key_expr, msg.encode())

    def take_faults_in_force(self) -> None:
        """The fault commands that a running robot (its parent, or for the root its first child) applied at run
        time, applied here in the same order: a robot restarted after a ``swarm fault`` or a dashboard's slider
        would otherwise run its link without the fault in force.  Subscribed to control/** already, so a command
        sent meanwhile comes after them (or twice, which changes nothing)."""
        tree = self.sc.tree
        i = tree.index(self.id)
        parent, children = int(tree.parent[i]), tree.children(i)
        if parent < 0 and not children:
            return
        ask = tree.ids[parent] if parent >= 0 else tree.ids[children[0]]
        replies = self.session.get(faults_key(self.sc.name, ask), timeout=FAULTS_TIMEOUT,
                                   consolidation=zenoh.ConsolidationMode.NONE)
        for r in replies:
            if r.ok is not None:
                cmd = decode_control(r.ok.payload.to_bytes())
                if isinstance(cmd, Rejected):
                    self.reject("control_" + cmd.reason, cmd.detail)
                elif cmd.command in ("fault", "clear_faults"):
                    self.apply_fault_command(cmd, 0.0, " (in force when it started)")

    def answer_faults_query(self, query: Any) -> None:
        """A starting robot's query of the fault commands applied here (on a Zenoh thread: nothing may raise)."""
        with contextlib.suppress(Exception):
            for payload in self.fault_commands:
                query.reply(query.key_expr, payload)

    def apply_fault_command(self, cmd: ControlMessage, t: float, note: str = "") -> None:
        """A fault (merged into those in force, field by field) or a clear of them all, and rebuild the shaper;
        an event at swarm time ``t`` says which (with ``note``)."""
        if cmd.command == "fault":
            try:
                spec = cmd.args.get("spec")
                if not isinstance(spec, str):
                    raise FaultError('args.spec: expected a fault like "m->s1:drop=0.3"')
                self.faults.append(parse_fault(spec))
            except FaultError as exc:
                self.reject("control_bad_fault", str(exc))
                return
            self.fault_commands = (*self.fault_commands, cmd.encode())
            self.event(t, f"fault {spec}{note}")
        else:
            self.faults = []
            self.fault_commands = (cmd.encode(),)  # what came before it is gone
            self.event(t, f"clear_faults{note}")
        self.configure_shaper()

    # --- inputs ---------------------------------------------------------------------------------------

    def handle_control(self) -> None:
        for payload, key, _ in self.ctl_inbox.drain():
            if key == self.clock_key:  # not control/clock: commanders may not drive the clock
                msg = decode_clock(payload)
                if not isinstance(msg, Rejected):
                    msg = self.clock_guard.check(msg, self.last_out.k if self.last_out else -1)
                if isinstance(msg, Rejected) and msg.reason in ("run", "mode") and self.clock is None:
                    raise RunMismatchError(f"robot {self.id}: {msg.detail}: give it the swarm's scenario and "
                                           "options, as its launcher prints them for a --skip robot")
                if isinstance(msg, Rejected):
                    self.reject("clock_" + msg.reason, msg.detail)
                    continue
                self.clock = msg
                if msg.stop:
                    if msg.k >= 0 and self.clock_mode == "realtime" and (
                            self.last_out is None or self.last_out.k < msg.k - 1):
                        # The swarm's end tick, told ahead of it: this robot runs its ticks up to it.
                        self.end_tick = msg.k
                        continue
                    self.stopped_by_clock = True
                    raise Stop
                continue
            cmd = decode_control(payload)
            if isinstance(cmd, Rejected):
                self.reject("control_" + cmd.reason, cmd.detail)
                continue
            if cmd.command == "reset":
                self.event(self.swarm_now(), "reset")
                reset = getattr(self.body, "reset", None)
                if callable(reset):
                    reset(np.asarray(self.spec.pose))
                else:  # a real robot's driver may have no way to put it back
                    print(f"robot {self.id}: Reset: its body has no reset(pose), so it starts over from where it "
                          "is", file=sys.stderr, flush=True)
                self.ctrl.reset_link()
                self.link.new_span(forget=True)
                self.configure_shaper()
            elif cmd.command == "stop":
                raise Stop
            elif cmd.command in ("fault", "clear_faults"):
                self.apply_fault_command(cmd, self.swarm_now())

    def swarm_now(self) -> float:
        """The swarm's current time: the tick's in lockstep, the wall clock's (scaled by speed) in real time."""
        c = self.clock
        if c is None or c.mode == "lockstep":
            return float(tick_time(self.next_k, self.sc.dt))
        return (time.time() - c.epoch) * c.speed

    def take_parent_samples(self, now_t: float) -> None:
        """Validate what arrived, pass it through the link's fault shaper, hand what is due to the controller."""
        self.link.lockstep = self.clock is not None and self.clock.mode == "lockstep"
        self.link.take(self.parent_inbox.drain(), now_t, self.swarm_now())
        inboxes = (self.parent_inbox, self.ctl_inbox, self.alive_inbox)
        self.counters.callback_errors = sum(i.errors for i in inboxes)
        self.counters.inbox_overflow = sum(i.overflowed for i in inboxes)

    # --- one tick -------------------------------------------------------------------------------------

    def event(self, t: float, what: str) -> None:
        if len(self.events) < MAX_EVENTS:
            self.events.append((t, what))

    def run_tick(self, k: int) -> None:
        self.next_k = k
        t = float(tick_time(k, self.sc.dt))
        if self.loss_at_tick is not None and k >= self.loss_at_tick:
            self.loss_at_tick = None
            self.on_parent_loss()
        self.watch_liveliness()
        self.take_parent_samples(t)
        out, dup, late = self.ctrl.step(k)
        self.counters.ticks += 1
        if out.read is ReadKind.PREDICTED:  # the delayed time is past the parent's newest sample
            self.counters.predicted_ticks += 1
        self.counters.duplicates += dup
        self.counters.late += late
        e12 = math.hypot(out.xi[0], out.xi[1])
        self.counters.last_e12, self.counters.last_e3 = e12, abs(out.xi[2])
        if self.record is not None:
            self.record.write(row_text(out.t, self.id, out.row()))
        bad = unsendable({"pose": out.q, "input": out.u, "error": out.xi, "target": out.target})
        if bad is not None:
            raise RuntimeError(f"robot {self.id} diverged at t = {out.t:.2f} s ({bad}, beyond the {MAX_ABS:g} that "
                               "its messages may carry): the gains are too high for dt, or the errors too large")
        entry = (k, out.t, *out.q, *out.u, 0.0 if out.mode == "ok" else 1.0)
        self.history.appendleft(entry)
        if self.past.maxlen:
            self.past.append(entry)
        self.last_out = out
        self.last_tick_wall = time.time()
        if self.first_tick_wall is None:
            self.first_tick_wall = self.last_tick_wall
        self.unpublished += 1
        if self.crash_at is not None and k >= self.crash_at:
            self.save_before_crash()  # before this tick's pose, which a batch may send now
        if self.unpublished >= self.batch or k == self.sc.ticks - 1:
            self.publish_pose()
        self.state = out.mode
        if out.mode != self.mode:
            self.event(out.t, out.mode)
            self.mode = out.mode
        if out.mode == "stale":
            self.counters.stale_ticks += 1

    def publish_pose(self) -> None:
        """Publish the ticks run since the last message (one in real time, a batch in lockstep); in lockstep then
        report the progress to the clock.  Lockstep calls it also before it waits for anything, so that no robot
        waits for ticks another holds back."""
        out, n = self.last_out, self.unpublished
        if out is None or n == 0:
            return
        hist = tuple(itertools.islice(self.history, 1, HISTORY_LEN + n))
        self.pub_pose.put(out.message(self.id, time.time(), hist, n).encode())
        self.unpublished = 0
        if self.clock_mode == "lockstep":
            self.pub_progress.put(ProgressMessage(id=self.id, k=out.k).encode())

    def publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last_status < STATUS_PERIOD:
            return
        self.last_status = now
        if now - self.router_checked >= ROUTER_CHECK_EVERY:
            self.router_checked = now
            self.check_router()
        k = self.last_out.k if self.last_out else -1
        t = self.last_out.t if self.last_out else 0.0
        numbers = self.counters.status_numbers()
        numbers.update({n: float(v) for n, v in self.link_figures().items()})
        numbers.update({f"rejected_{r}": float(n) for r, n in self.counters.rejected.items()})
        msg = StatusMessage(id=self.id, parent=self.ctrl.parent_id, state=self.state, k=k, t=t, counters=numbers)
        self.pub_status.put(msg.encode())
        # In lockstep at every status: seconds of wall time are minutes of swarm time there, and a robot killed
        # before its first save would leave its restart nothing of what it counted.
        every = STATUS_PERIOD if self.clock_mode == "lockstep" else COUNTERS_EVERY
        if self.out is not None and now - self.counters_saved >= every:
            self.counters_saved = now
            with contextlib.suppress(OSError):  # its end's write says what went wrong, if it still does
                self.save_counters(closed=False)

    def link_figures(self) -> dict[str, float]:
        """Its parent link's drop rate, the parent's ticks followed and delivered, and its shaper's counts, for the
        status messages and the counters file (none before a parent sample, nor for the root)."""
        out: dict[str, float] = {}
        drop_rate = self.link.drop_rate()
        if drop_rate is not None:
            out["drop_rate"] = drop_rate
            out["parent_ticks"], out["parent_ticks_delivered"] = self.link.ticks_followed()
        if self.link.shaper is not None:
            out.update({f"shaper_{n}": v for n, v in self.link.shaper.counters().items()})
        return out

    def save_counters(self, closed: bool) -> None:
        """This robot's counters file: its counters, events, parent, link figures and faults in force; ``closed``:
        written at its end (False: a snapshot of a running robot, the last one of a robot that was killed)."""
        assert self.out is not None
        doc: dict[str, Any] = {**self.counters.as_dict(), "events": self.events, "parent": self.ctrl.parent_id,
                               "router_outages": self.router_outages, "first_tick_wall": self.first_tick_wall,
                               "last_tick_wall": self.last_tick_wall, "closed": closed, **self.link_figures()}
        if self.link.shaper is not None:
            doc["link_fault"] = format_fault(self.link.shaper.spec) if self.link.shaper.spec.active else None
        if self.failure is not None:
            doc["failure"] = self.failure
        write_counters(self.out / f"{self.id}.json", doc, self.earlier_runs)

    def check_router(self) -> None:
        """Say when this robot loses its router, and when it has it again: meanwhile it hears no parent, clock or
        command and nobody hears it, which a robot started by hand on another host would otherwise keep to
        itself. Zenoh reconnects by itself."""
        up = has_router(self.session)
        if up == (self.router_lost is None):
            return
        t = self.swarm_now()
        when = f"at t = {t:.2f} s" if self.clock is not None else "before the swarm's clock started"
        where = ", ".join(self.connect)
        if not up:
            self.router_lost = time.monotonic()
            self.router_outages.append([t, None])
            print(f"robot {self.id}: lost its Zenoh router at {where} {when}: it hears no parent, clock or "
                  "command, and nobody hears it, until the router is back", file=sys.stderr, flush=True)
            return
        away = time.monotonic() - (self.router_lost or 0.0)
        self.router_lost = None
        self.router_outages[-1][1] = t
        print(f"robot {self.id}: the Zenoh router at {where} is back {when}, after {away:.1f} s without it",
              file=sys.stderr, flush=True)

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
        deadline = time.monotonic() + self.clock_wait
        while self.clock is None:
            if time.monotonic() > deadline:
                refused = sum(n for r, n in self.counters.rejected.items() if r.startswith("clock_"))
                why = (f"; {refused} clock messages refused, e.g. of another --clock mode" if refused
                       else " (is `swarm launch` running for this scenario?)")
                raise RuntimeError(
                    f"robot {self.id}: no clock on {clock_key(self.sc.name)} after {self.clock_wait:.0f} s{why}"
                )
            self.check_router()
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
        if self.restarted:
            # A restarted robot goes on from the tick after its last one (--start-tick), which the clock held the
            # swarm at for it (`launch.clock --await-restart`); without it, it joins at the tick the swarm has
            # reached, as a joiner in real time does.  Either way no tick is run twice in its record.
            while self.clock is None or self.clock.k < 0:
                self.sleep(0.02)
            k = self.clock.k if self.start_tick is None else self.start_tick
            self.join_at(k)
        while k < ticks:
            if self.stopping:
                raise Stop
            self.handle_control()
            assert self.clock is not None
            if self.clock.k < k:
                self.publish_pose()
                self.publish_status()
                self.ctl_inbox.wait(0.05)
                if self.stopping:
                    raise Stop
                continue
            if self.spec.parent is not None and k > 0:
                self.wait_parent_tick(k - 1)
            self.run_tick(k)
            self.crash_if_due(k)
            self.publish_status()
            k += 1

    def crash_if_due(self, k: int) -> None:
        """--crash-at: die by SIGKILL right after tick k, its pose sent (the launcher's kill, which lands as it
        sees that pose, usually comes first).  Killed from outside alone, a lockstep robot ran up to a window
        of ticks further before the kill landed, a different number each run."""
        if self.crash_at is None or k < self.crash_at:
            return
        self.publish_pose()  # its counters are saved already (run_tick, before a batch could send this tick)
        time.sleep(CRASH_GRACE)  # for Zenoh to send it
        os.kill(os.getpid(), signal.SIGKILL)

    def save_before_crash(self) -> None:
        """What it counted up to its crash tick, for its restart's earlier_runs (a test's crash, not a real one's),
        written before that tick's pose leaves: the launcher's kill lands as it sees that pose, and in
        lockstep a full batch sends it from run_tick already (the fresh-clone CI once got a save 19 s old)."""
        if self.out is None:
            return
        with contextlib.suppress(OSError):
            self.save_counters(closed=False)

    def wait_parent_tick(self, needed: int) -> None:
        """Lockstep: the tick-k semantics needs the parent's sample k-1 (the sim has it by construction)."""
        deadline = time.monotonic() + LOCKSTEP_PARENT_WAIT
        parent = self.ctrl.parent_id
        while True:
            self.take_parent_samples(float(tick_time(needed + 1, self.sc.dt)))
            if self.link.raw_newest_k >= needed:
                return
            self.publish_pose()  # this robot's children may wait for the ticks it holds
            self.watch_liveliness()
            if self.ctrl.halted or self.ctrl.parent_id != parent or self.loss_at_tick is not None:
                return  # the parent is gone (stop, or soon) or replaced (reattach): its tick will not come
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
        if self.clock.paused_at is not None:  # joined during a pause: the swarm's time is where it paused
            k = min(k, math.ceil(self.clock.paused_at / dt - 1e-9))
        if k >= ticks or (self.end_tick is not None and k >= self.end_tick):
            self.stopped_by_clock = True  # started after the run's end: said, not left silent with an empty record
            raise Stop
        self.join_at(k)
        while k < ticks:
            if self.stopping:  # checked here too: a robot behind schedule never sleeps, where it is checked
                raise Stop
            self.handle_control()
            if self.end_tick is not None and k >= self.end_tick:
                self.stopped_by_clock = True
                raise Stop
            clock = self.clock
            t = k * dt
            if clock.paused_at is not None and t >= clock.paused_at - 1e-9:
                self.state = "paused"
                if self.mode != "paused":  # its next tick's mode is a change again: the resume is an event too
                    self.event(t, "paused")
                    self.mode = "paused"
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
            self.crash_if_due(k)
            if time.time() > due + period:
                self.counters.deadline_misses += 1
            self.publish_status()
            k += 1

    # --- exit -----------------------------------------------------------------------------------------

    def close(self) -> None:
        self.stop_body()
        try:
            if self.state != "failed":
                self.state = "done" if self.last_out is not None and self.last_out.k >= self.sc.ticks - 1 else "stopped"
            self.publish_pose()
            self.publish_status(force=True)
        except Exception:
            pass
        try:
            self.reject.flush()
            if self.record is not None:
                self.record.close()
            if self.out is not None:
                self.save_counters(closed=True)
        except OSError as exc:
            # The session is closed whatever happened here: its callback threads would keep the process alive.
            self.write_error = f"robot {self.id}: could not write its files in {self.out}: {exc.strerror or exc}"
        finally:
            for s in [*self.subs, self.parent_sub]:
                if s is not None:
                    with contextlib.suppress(Exception):
                        s.undeclare()
            with contextlib.suppress(Exception):
                self.token.undeclare()
            self.session.close()

    def stop_body(self) -> None:
        """Tell the body to stand still: its last apply() asked for a speed, and a real robot's driver holds it
        after this process has gone (the run's end, a stop, Ctrl-C, a failure); the simulated one stands anyway."""
        if self.last_out is None:
            return  # never driven
        try:
            self.body.apply(0.0, 0.0, self.sc.dt)
        except Exception as exc:
            print(f"robot {self.id}: could not stop its body, which may still be moving: {exc or type(exc).__name__}",
                  file=sys.stderr, flush=True)


def _ends_with_newline(path: Path) -> bool:
    with path.open("rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1) == b"\n"


class RunMismatchError(Exception):
    """The swarm's clock announces another run than this robot's (dt, duration, formation, clock mode): a usage
    error, said in one line."""


class ForcedStop(BaseException):
    """A second stop signal: raised where the main thread is, a body's apply() that never returns included (the
    first one lets the tick end)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def install_stop_handlers(node_ref: list[RobotNode]) -> None:
    def on_signal(signum: int, frame: FrameType | None) -> None:
        if not node_ref:
            raise SystemExit(128 + signum)
        if any(n.stopping for n in node_ref):
            raise ForcedStop(signum)
        for n in node_ref:
            n.stopping = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)


def main_node(sc: Scenario, robot_id: str, **kw: Any) -> int:
    holder: list[RobotNode] = []
    install_stop_handlers(holder)
    try:
        node = RobotNode(sc, robot_id, **kw)
    except LoginRefusedError as exc:  # the user's credentials file at fault: a usage error
        print(f"swarm: {exc}", file=sys.stderr)
        return 2
    except ConnectionError as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        return 3
    except AlreadyRunning as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        return 2
    holder.append(node)
    try:
        node.run()
    except Stop:
        left = node.last_out is None or node.last_out.k < sc.ticks - 1
        if node.stopped_by_clock and left:
            if node.last_out is None:
                print(f"robot {robot_id}: the swarm's clock ended the run before this robot's first tick: it ran "
                      "none (started after the run's end, or the run was stopped before it joined)", file=sys.stderr)
            else:
                print(f"robot {robot_id}: the swarm's clock ended the run at t = {node.last_out.k * sc.dt:.2f} s, "
                      f"before this robot's end at {sc.duration:g} s", file=sys.stderr)
    except RunMismatchError as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        node.state, node.failure = "failed", str(exc)
        return 2
    except RuntimeError as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        node.state = "failed"  # its last status says so: a launcher that did not start it sees no exit code
        node.failure = str(exc)
        return 4
    except ForcedStop as exc:
        print(f"robot {robot_id}: stopped at once by a second {signal.Signals(exc.signum).name}, in the middle of "
              "its tick (the first waits for the tick to end, which a body's apply() or read_pose() that does not "
              "return holds up)", file=sys.stderr)
        node.state = "stopped"
        return 128 + exc.signum
    finally:
        node.close()
        if node.write_error is not None:
            print(f"swarm: {node.write_error}", file=sys.stderr)
    slow = slow_ticks_warning(node.counters, sc.dt) if node.clock_mode == "realtime" else None
    if slow is not None:
        print(f"robot {robot_id}: warning: {slow}", file=sys.stderr)
    return 5 if node.write_error is not None else 0


def slow_ticks_warning(counters: RobotCounters, dt: float) -> str | None:
    """Why a real-time robot kept up with its clock so badly, if it ran more than a tenth of its ticks late or
    skipped more than a tenth (a loaded machine misses a few; a body too slow for dt, most)."""
    ran, missed, skipped = counters.ticks, counters.deadline_misses, counters.skipped_ticks
    if ran == 0 or (missed <= 0.1 * ran and skipped <= 0.1 * (ran + skipped)):
        return None
    return (f"it ran {ran} ticks late for {missed} of them and skipped {skipped}: its tick (control, messages and "
            f"its body's apply()) took longer than dt = {dt:g} s; its record lacks the skipped ones")
