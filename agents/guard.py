"""What a robot does with input it refuses: count it by reason, log it at a bounded rate, and the rules that a
clock message must follow before it may move the robot's time.

Clock rules (``ClockGuard``).  The swarm's clock is one message that every robot obeys, so a forged one could
make a robot jump ahead, freeze or stop.  Under ``--secure`` the router lets only the ``clock`` principal
publish it; without ``--secure`` anyone on the router can, and these rules bound what a forged (or buggy)
clock message can do:

* mode and speed never change: a message whose mode is not this robot's ``--clock``, or whose speed differs
  from the first accepted one, is refused (``clock_mode``, ``clock_changed``);
* the run is this robot's: a message that says a dt, a number of ticks or a formation fingerprint
  (``swarm.scenario.formation_fingerprint``) other than this robot's is refused (``clock_run``); before any
  message was accepted, this and ``clock_mode`` end the robot in one line (it was started with other options
  than the swarm's), after that only the message is refused;
* lockstep: the tick announced is -1 (wait) or in [0, ticks] (else ``clock_out_of_range``), never lower
  than one accepted before (``clock_backwards``), and it lets this robot run at most ``window`` ticks past
  the last one it ran (except the first tick it is told, where a restarted robot joins the swarm): a forged
  tick moves a robot by ``window`` ticks at most, and only as fast as the tree allows (a follower still
  waits for its parent's samples);
* realtime: the epoch lies between ``run duration / speed + LATE_MARGIN`` in the past and ``AHEAD_LIMIT``
  ahead of this host's clock (``clock_out_of_range``), and it changes only when the swarm resumes after a
  pause, and only forward (``clock_changed`` / ``clock_backwards``): a forged epoch cannot make robots skip
  ticks, and a later one is refused unless the swarm was paused.

Pose rule (``tick_mismatch``): a sample's time is its tick's, t = k dt (every process computes it by the same
product), in the message and in each repeated previous sample.  Without it one forged sample of tick 2**40
stamped "now" would pass the freshness check and leave the observer of the parent behind for good (every
real sample after it would be older).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import TextIO

from swarm.messages import LOCKSTEP_WINDOW, ClockMessage, PoseMessage, Rejected

LOG_PERIOD = 5.0  # s: at most one log line per rejection reason in this period
AHEAD_LIMIT = 10.0  # s: a realtime epoch further ahead of this host's clock is refused
LATE_MARGIN = 5.0  # s: a realtime epoch may be this much older than the run's length (a joiner at the end)


def printable(text: str, limit: int = 80) -> str:
    """Untrusted text for a log line: no control characters (no terminal escapes), bounded length."""
    return "".join(c if c.isprintable() else "?" for c in text[:limit])


class RejectLog:
    """Counts refused messages by reason (into ``counts``) and logs them: the first of a reason at once, then
    at most one line per reason every ``period`` seconds, with how many were refused since the last line."""

    def __init__(self, who: str, counts: Counter[str], period: float = LOG_PERIOD, stream: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.who, self.counts, self.period, self.clock = who, counts, period, clock
        self.stream = stream
        self.pending: Counter[str] = Counter()
        self.last_line: dict[str, float] = {}
        self.lines = 0

    def __call__(self, reason: str, detail: str = "") -> None:
        self.counts[reason] += 1
        self.pending[reason] += 1
        now = self.clock()
        last = self.last_line.get(reason)
        if last is not None and now - last < self.period:
            return
        n = self.pending.pop(reason)
        since = "" if last is None else f" in the last {now - last:.0f} s"
        latest = f" (latest: {printable(detail)})" if detail else ""
        self._print(f"{self.who}: rejected {n} {reason} message{'s' if n != 1 else ''}{since}{latest}; "
                    f"{self.counts[reason]} in all")
        self.last_line[reason] = now

    def flush(self) -> None:
        """One last line with the refusals not logged yet (at exit)."""
        left = {r: n for r, n in self.pending.items() if n}
        self.pending.clear()
        if left:
            self._print(f"{self.who}: rejected since the last report: "
                        + ", ".join(f"{r}={n}" for r, n in sorted(left.items())))

    def _print(self, line: str) -> None:
        self.lines += 1
        try:
            print(line, file=self.stream or sys.stderr, flush=True)
        except (OSError, ValueError):  # a closed or broken stderr must not stop the robot
            pass


class ClockGuard:
    """Checks each clock message against the one accepted before (see the module's rules)."""

    def __init__(self, mode: str, ticks: int, dt: float, window: int = LOCKSTEP_WINDOW,
                 formation: str | None = None) -> None:
        self.mode, self.ticks, self.dt, self.window = mode, ticks, dt, max(1, window)
        self.formation = formation
        self.current: ClockMessage | None = None
        self.max_k = -1

    def run_mismatch(self, msg: ClockMessage) -> str | None:
        """How the run the clock announces (its dt, ticks and formation, when it says them) is not this robot's."""
        if msg.dt is not None and abs(msg.dt - self.dt) > 1e-9 * self.dt:
            return f"the swarm's dt is {msg.dt:g} s, this robot's {self.dt:g} s"
        if msg.ticks is not None and msg.ticks != self.ticks:
            return (f"the swarm's run is {msg.ticks} ticks ({msg.ticks * self.dt:g} s), this robot's "
                    f"{self.ticks} ({self.ticks * self.dt:g} s)")
        if msg.formation is not None and self.formation is not None and msg.formation != self.formation:
            return "the swarm's formation or path is not this robot's scenario's (another file, or other --robots)"
        return None

    def check(self, msg: ClockMessage, done: int, now: float | None = None) -> ClockMessage | Rejected:
        """The message to use (lockstep: its tick bounded by ``done + window``, ``done`` being the last tick
        this robot ran), or why it is refused.  ``now``: this host's wall clock (UNIX s)."""
        cur = self.current
        if msg.mode != self.mode:
            return Rejected("mode", f"a {msg.mode} clock, but this robot runs --clock {self.mode}")
        mismatch = self.run_mismatch(msg)
        if mismatch is not None:
            return Rejected("run", mismatch)
        if cur is not None and msg.speed != cur.speed:
            return Rejected("changed", f"speed {msg.speed:g} after {cur.speed:g}")
        if msg.stop:
            self.current = msg
            return msg  # the clock relays an operator's stop: as strong as a stop command, no more
        if self.mode == "lockstep":
            if msg.k > self.ticks:
                return Rejected("out_of_range", f"tick {msg.k} beyond the run's {self.ticks}")
            if 0 <= msg.k < self.max_k:
                return Rejected("backwards", f"tick {msg.k} after {self.max_k}")
            if msg.k >= 0:
                # The first tick a robot that ran nothing is told is where the swarm is (a restarted robot joins
                # there); after that, never less than already allowed.
                first = self.max_k < 0 and done < 0
                k = msg.k if first else min(msg.k, max(done + self.window, self.max_k))
                self.max_k = max(self.max_k, k)
                if k != msg.k:
                    msg = dataclasses.replace(msg, k=k)
            self.current = msg
            return msg
        now = time.time() if now is None else now
        if msg.epoch > now + AHEAD_LIMIT:
            return Rejected("out_of_range", f"epoch {msg.epoch - now:.1f} s ahead of this host's clock")
        if msg.paused_at is not None:
            # Paused, the epoch stays where it was for as long as the pause lasts: the pause's time is what is
            # bounded by the run instead.
            if not 0.0 <= msg.paused_at <= self.ticks * self.dt + LATE_MARGIN:
                return Rejected("out_of_range", f"paused at {msg.paused_at:.1f} s, outside the run")
        elif msg.epoch < now - self.ticks * self.dt / msg.speed - LATE_MARGIN:
            return Rejected("out_of_range", f"epoch {now - msg.epoch:.1f} s ago, longer than the run")
        if cur is not None and msg.epoch != cur.epoch:
            if msg.epoch < cur.epoch:
                return Rejected("backwards", f"epoch moved back {cur.epoch - msg.epoch:.3f} s")
            if cur.paused_at is None:
                return Rejected("changed", f"epoch moved {msg.epoch - cur.epoch:.3f} s without a pause")
        self.current = msg
        return msg


def tick_mismatch(msg: PoseMessage, dt: float) -> Rejected | None:
    """Refuse a pose whose time is not its tick's (nor those of its repeated samples): see the module."""
    # k * dt in Python is the same IEEE product as tick_time (int to double, then one multiply) for every
    # k < 2**53, at a fraction of the cost of a numpy call: this runs for every sample.
    tol = 1e-6 * dt
    if abs(msg.t - msg.k * dt) > tol:
        return Rejected("tick_mismatch", f"k={msg.k} t={msg.t:.6g} (dt {dt:g})")
    for h in msg.h:
        if abs(h[1] - h[0] * dt) > tol:
            return Rejected("tick_mismatch", f"repeated k={int(h[0])} t={h[1]:.6g}")
    return None
