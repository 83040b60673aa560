"""What the dashboard shows, computed without viser or Zenoh (unit-tested in tests/test_dashboard.py).

``SwarmModel`` keeps, per robot, the newest pose sample (q, g, e, o), a trail of the last 20 s, windowed
counter rates from the status messages, and a 60 s history of the errors for the plots; it answers the
scene's questions (colours by depth, links, close pairs) and the panel's (one row per robot).
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from launch.rates import RateWindow, drop_rate
from launch.watch import NO_ROUTER
from swarm.faults import FaultSpec, format_fault, link_name, link_spec, split_link
from swarm.messages import LEAVING_STATES, PoseMessage, StatusMessage

STALE_AFTER = 1.0  # s of wall time without a new pose sample: the robot is "stale"
TRAIL_SECONDS = 20.0  # s of swarm time behind each robot
PLOT_SECONDS = 60.0  # s of swarm time in the plots
TRAIL_BUDGET = 6000  # trail points of all robots together (what one line-segments update carries)
RATE_STEP = 0.2  # s of swarm time between the pose samples a rate is measured from (the table shows it at 5 Hz)
RESTART_JUMP = 0.5  # s: a sample this much older than the last one means the robot (or the swarm) restarted
# s of wall time without a pose sample (the dashboard sees one a frame, at 20 Hz), and RATE_GAP_FACTOR times the
# gap between the two before (a robot ticking at 2 Hz sends one every 0.5 s), over which the robot did not tick
# on (``ticked_through``: paused, stalled): its tick rate is measured afresh from the next sample on.  A window
# across the gap read the rate low for RATE_WINDOW s after a Resume (the paused seconds counted as seconds
# without ticks); restarted after a stall of the dashboard itself, it showed every robot's rate as '-' for 0.5 s.
RATE_GAP = 0.5
RATE_GAP_FACTOR = 3.0


def ticked_through(rate: float, gap: float, ticks: int) -> bool:
    """Whether a robot ran on through a wait of ``gap`` s for its next pose sample, ``ticks`` ticks on from the
    last one: at least half of what its ``rate`` (ticks per s, nan if unknown) makes in that time.  Then the wait
    was the dashboard's (a stall of its own, or of the network), and the robot's rate is right across it; a
    paused or stalled robot has not ticked."""
    return math.isfinite(rate) and rate > 0 and ticks >= 0.5 * rate * gap


GREY = (165, 165, 170)
RED = (225, 45, 45)
# Colours by depth in the tree: the root, then a ramp from blue through teal and green to purple.
DEPTH_ANCHORS = np.array(
    [(222, 80, 10), (30, 95, 210), (0, 145, 150), (60, 155, 35), (135, 60, 195)], dtype=np.float64
)
STATE_STYLE = {"ok": "#2f9e44", "hold": "#b08800", "stale": "#e8890c", "lost": "#e8890c", "paused": "#1c7ed6",
               "dead": "#c92a2a", "failed": "#c92a2a", "stopped": "#868e96", "done": "#868e96", "waiting": "#adb5bd",
               NO_ROUTER: "#862e9c"}
DEAD_STATES = ("dead", *LEAVING_STATES, "waiting")  # drawn grey
# Of those, the robots whose bodies stand among the running ones (an obstacle, where they died or were stopped):
# not the ones whose run is over, nor those that never started.
OFF_FIELD_STATES = ("done", "waiting")


def every_robot_left(states: Sequence[str | None]) -> bool:
    """Whether every robot's last state says it left (its run ended, it was stopped, it failed): the run is over."""
    return bool(states) and all(st in LEAVING_STATES for st in states)


# --- colours -------------------------------------------------------------------------------------------


def depth_color(depth: int, max_depth: int) -> tuple[int, int, int]:
    """The colour of a robot ``depth`` links below the root: the root's own colour, then the followers along
    the ramp (depth 1 its start, ``max_depth`` its end; deep trees interpolate)."""
    if depth <= 0:
        return tuple(int(v) for v in DEPTH_ANCHORS[0])  # type: ignore[return-value]
    ramp = DEPTH_ANCHORS[1:]
    x = 0.0 if max_depth <= 1 else (depth - 1) / (max_depth - 1) * (len(ramp) - 1)
    x = min(max(x, 0.0), len(ramp) - 1)
    i = min(int(x), len(ramp) - 2)
    c = ramp[i] + (ramp[i + 1] - ramp[i]) * (x - i)
    r, g, b = (int(v) for v in np.rint(c))
    return (r, g, b)


def depth_colors(depths: Sequence[int] | np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours of robots at these depths."""
    d = [int(x) for x in depths]
    top = max(d, default=0)
    return np.array([depth_color(x, top) for x in d], dtype=np.uint8).reshape(-1, 3)


def hex_color(rgb: Sequence[int] | np.ndarray) -> str:
    return "#{:02x}{:02x}{:02x}".format(*(int(v) for v in rgb[:3]))


def faded(rgb: Sequence[int] | np.ndarray, amount: float, toward: Sequence[int] = (255, 255, 255)) -> np.ndarray:
    """Colour(s) mixed ``amount`` (0..1) of the way toward ``toward``."""
    c = np.asarray(rgb, dtype=np.float64)
    return c + (np.asarray(toward, dtype=np.float64) - c) * amount


# --- the tree -------------------------------------------------------------------------------------------


def depths_of(parents: Mapping[str, str | None]) -> dict[str, int]:
    """Links from the root to each robot, following ``parents``; a robot whose parent is unknown counts as a
    root (depth 0), a cycle (a transient of re-attachment) stops at its first repeat."""
    out: dict[str, int] = {}
    for rid in parents:
        chain: list[str] = []
        cur: str | None = rid
        while cur is not None and cur in parents and cur not in out and cur not in chain:
            chain.append(cur)
            cur = parents[cur]
        base = out.get(cur, -1) if cur is not None and cur in out else -1
        for i, r in enumerate(reversed(chain)):
            out[r] = base + 1 + i
    return out


def natural_key(text: str) -> tuple[tuple[int, int | str], ...]:
    """Sort key that puts "s2" before "s10"."""
    return tuple((0, int(part)) if part.isdigit() else (1, part) for part in re.findall(r"\d+|\D+", text))


def links_of(parents: Mapping[str, str | None]) -> list[str]:
    """The dropdown's choices: "*" (every link), then each PARENT->CHILD link in the robots' order."""
    return ["*", *(link_name(p, c) for c, p in parents.items() if p is not None)]


# --- faults ---------------------------------------------------------------------------------------------


def fault_spec(link: str, delay: float, jitter: float, drop: float) -> str:
    """The ``swarm.faults`` text of the sliders' values on one link (or "*"): all three items are written, so
    a link's own values replace the "*" ones field by field (``link_spec``)."""
    split_link(link)  # raises FaultError for anything but "*" or PARENT->CHILD
    spec = FaultSpec(link=link, delay=round(float(delay), 4), jitter=round(float(jitter), 4),
                     drop=round(float(drop), 4), given=frozenset({"delay", "jitter", "drop"}))
    return format_fault(spec)


def initial_link_values(faults: Iterable[FaultSpec], parents: Mapping[str, str | None]) -> dict[str, tuple[float, ...]]:
    """(delay, jitter, drop) in force on "*" and on each link that a fault of its own sets one of them on, from
    ``faults`` in the order the robots apply them (a scenario's, then ``--fault``'s).

    The other links are left out: on the robots they follow "*", so the sliders must too (``FaultControls``);
    given their values here, a "*" slider moved later would leave them showing, and sending, the old ones."""
    faults = list(faults)
    star = {"delay": 0.0, "jitter": 0.0, "drop": 0.0}
    for f in faults:
        if f.link == "*":
            star.update({n: getattr(f, n) for n in star if n in f.fields_given})
    out: dict[str, tuple[float, ...]] = {"*": (star["delay"], star["jitter"], star["drop"])}
    for c, p in parents.items():
        if p is None:
            continue
        name = link_name(p, c)
        if any(f.link == name and f.fields_given & set(star) for f in faults):
            spec = link_spec(faults, p, c) or FaultSpec(link=name)
            out[name] = (spec.delay, spec.jitter, spec.drop)
    return out


# --- geometry -------------------------------------------------------------------------------------------


def close_pairs(xy: np.ndarray, delta: float) -> np.ndarray:
    """(P, 2) index pairs i < j of robots whose centres are closer than 2 delta (their delta discs overlap)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    ok = np.isfinite(xy).all(axis=1)
    idx = np.flatnonzero(ok)
    if len(idx) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    pts = xy[idx]
    if len(idx) <= 16:  # beyond a few robots a k-d tree is faster (at 100: 100 µs against 260 for all pairs)
        d = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1])
        a, b = np.nonzero(np.triu(d < 2.0 * delta, k=1))
        pairs = np.stack((idx[a], idx[b]), axis=1)
    else:
        from scipy.spatial import cKDTree

        found = cKDTree(pts).query_pairs(2.0 * delta, output_type="ndarray")
        if len(found):
            dist = np.hypot(*(pts[found[:, 0]] - pts[found[:, 1]]).T)
            found = found[dist < 2.0 * delta]
        pairs = np.sort(idx[found], axis=1) if len(found) else np.zeros((0, 2), dtype=np.int64)
    return pairs.astype(np.int64).reshape(-1, 2)


def heading_wxyz(theta: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions of rotations by theta about +z."""
    h = 0.5 * np.asarray(theta, dtype=np.float64)
    z = np.zeros_like(h)
    return np.stack((np.cos(h), z, z, np.sin(h)), axis=-1)


def reference_polyline(ref: object, duration: float, n: int = 800) -> np.ndarray:
    """(n, 2) points of the reference path over one period (closed paths) or the run's duration."""
    period = getattr(ref, "period", None)
    span = period if period is not None and period > 0 else duration
    t = np.linspace(0.0, span, n)
    f = ref.flat_outputs(t)  # type: ignore[attr-defined]
    return np.stack((np.asarray(f.x), np.asarray(f.y)), axis=1)


# --- time series ----------------------------------------------------------------------------------------


class TrailBank:
    """Every robot's trail in one ring array: (t, x, y) points at least ``spacing`` s of swarm time apart over
    the last ``horizon`` s, sampled for all robots at once (``add``) and turned into segments at once."""

    def __init__(self, n: int, spacing: float, horizon: float = TRAIL_SECONDS) -> None:
        self.spacing, self.horizon = spacing, horizon
        self.cap = math.ceil(horizon / spacing) + 2
        self.buf = np.full((n, self.cap, 3), np.nan)
        self.count = np.zeros(n, dtype=np.int64)
        self.head = np.zeros(n, dtype=np.int64)  # where each robot's next point goes
        self.last_t = np.full(n, -np.inf)
        self.added = np.zeros(n, dtype=np.int64)  # points each trail was ever given (for tail_segments)

    def add(self, t: np.ndarray, xy: np.ndarray, ok: np.ndarray) -> None:
        """Offer each robot's newest (t, x, y) (rows where ``ok``); a time that went back restarts its trail."""
        t = np.asarray(t, dtype=np.float64)
        back = ok & (t < self.last_t - RESTART_JUMP)
        self.count[back], self.last_t[back] = 0, -np.inf
        idx = np.flatnonzero(ok & (t >= self.last_t + self.spacing))
        if len(idx):
            self.buf[idx, self.head[idx], 0] = t[idx]
            self.buf[idx, self.head[idx], 1:] = xy[idx]
            self.head[idx] = (self.head[idx] + 1) % self.cap
            self.count[idx] = np.minimum(self.count[idx] + 1, self.cap)
            self.last_t[idx] = t[idx]
            self.added[idx] += 1

    def clear(self, i: int | None = None) -> None:
        if i is None:
            self.count[:], self.last_t[:] = 0, -np.inf
        else:
            self.count[i], self.last_t[i] = 0, -np.inf

    def ordered(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, cap, 3) points oldest first and (N, cap) which are there and within the horizon."""
        j = np.arange(self.cap)
        order = (self.head[:, None] - self.count[:, None] + j[None, :]) % self.cap
        pts = np.take_along_axis(self.buf, order[:, :, None], axis=1)
        valid = (j[None, :] < self.count[:, None]) & (pts[..., 0] >= self.last_t[:, None] - self.horizon)
        return pts, valid

    def newest(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) each robot's newest trail point and (N,) whether it has one."""
        pts = self.buf[np.arange(len(self.count)), (self.head - 1) % self.cap, 1:]
        return pts, self.count > 0

    def tail_segments(self, drawn: np.ndarray, tip: np.ndarray, has_tip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(S, 2, 2) segments through the points each robot's trail gained since its ``added`` was ``drawn``
        (from the newest point then), then from its newest point to its ``tip`` (N, 2) where ``has_tip``; and
        (S,) the robot of each.  With ``drawn`` taken when the trails were last drawn in full, these are what
        joins that drawing to the robots.  Only the few newest points are read: this runs every frame."""
        n = len(self.count)
        new = np.minimum(self.added - drawn, self.count - 1)  # segments to add behind the newest point
        rows = np.arange(n)
        w = int(new.max(initial=0))
        if w > 0:
            back = np.arange(w, -1, -1)  # oldest first; 0 is the newest point
            pts = self.buf[rows[:, None], (self.head[:, None] - 1 - back[None, :]) % self.cap, 1:]
            robot, j = np.nonzero(back[None, 1:] < new[:, None])  # segment j joins points j and j + 1
            a, b = pts[robot, j], pts[robot, j + 1]
        else:
            robot, a, b = np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros((0, 2))
        last, has_last = self.newest()
        i = np.flatnonzero(has_tip & has_last)
        return (np.concatenate((np.stack((a, b), axis=1), np.stack((last[i], tip[i]), axis=1))),
                np.concatenate((robot, i)))

    def points(self, i: int) -> np.ndarray:
        """(M, 3) robot i's trail, oldest first."""
        pts, valid = self.ordered()
        out: np.ndarray = pts[i][valid[i]]
        return out

    def segments(self, colors: np.ndarray, fade: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
        """(S, 2, 2) segments of every trail and their (S, 2, 3) colours, fading with age toward white."""
        pts, valid = self.ordered()
        seg = valid[:, :-1] & valid[:, 1:]
        robot = np.nonzero(seg)[0]
        a, b = pts[:, :-1][seg], pts[:, 1:][seg]
        newest = self.last_t[robot]
        base = np.asarray(colors, dtype=np.float64)[robot]
        ca = faded(base, 0.1 + fade * np.clip((newest - a[:, 0]) / self.horizon, 0, 1)[:, None])
        cb = faded(base, 0.1 + fade * np.clip((newest - b[:, 0]) / self.horizon, 0, 1)[:, None])
        return np.stack((a[:, 1:], b[:, 1:]), axis=1), np.stack((ca, cb), axis=1)


def robot_state(*, alive: bool, ever_alive: bool, status_state: str | None, sample_age: float | None) -> str:
    """ok / hold / stale / lost / paused / dead / done / stopped / waiting, from liveliness and the newest pose
    sample's age.

    dead: its liveliness token went away (or it was never seen alive and its samples stopped) without a word;
    done / stopped / failed: it said so before leaving (its run ended / it was stopped / it failed); paused: the
    swarm's clock holds it; stale: alive, but no pose for STALE_AFTER s, or it brakes because its parent's samples
    stopped; lost: its parent is gone and it brakes (policy stop);
    hold: it brakes (or stands) because its parent brakes or stands, its own link whole (as the terminal's
    table says, launch/table.py); waiting: nothing seen yet."""
    fresh = sample_age is not None and sample_age <= STALE_AFTER
    if status_state in LEAVING_STATES and (not alive or not fresh):
        return status_state  # (alive with fresh samples after it said so: restarted, its new status is due)
    if not alive and (ever_alive or (sample_age is not None and not fresh)):
        return "dead"
    if not alive and sample_age is None:
        return "waiting"
    if status_state == "paused":
        return "paused"
    if not fresh or status_state == "stale":
        return "stale"
    if status_state == "lost":  # its parent is gone (policy stop): as the launcher's table says
        return "lost"
    if status_state == "hold":
        return "hold"
    return "ok"


# --- the model ------------------------------------------------------------------------------------------


@dataclass
class Track:
    """One robot as the dashboard knows it."""

    id: str
    parent: str | None  # the scenario's (or first reported) parent
    start: tuple[float, float, float] | None = None  # the scenario's initial pose
    msg: PoseMessage | None = None
    sample_wall: float | None = None  # monotonic time of the newest pose sample
    sample_gap: float = 0.0  # s of monotonic time between the two newest pose samples
    samples: int = 0
    alive: bool = False
    ever_alive: bool = False
    status: StatusMessage | None = None
    # Its status' counts of its parent's ticks and of those delivered to it, per swarm second.
    parent_ticks: RateWindow = field(default_factory=RateWindow)
    parent_delivered: RateWindow = field(default_factory=RateWindow)
    wall_ticks: RateWindow = field(default_factory=RateWindow)  # its pose samples' k per wall second
    restarts: int = 0
    rate_t: float = -math.inf  # swarm time of the pose sample last offered to wall_ticks
    unreachable: bool = False  # out of the dashboard's sight for want of a router

    @property
    def current_parent(self) -> str | None:
        """The parent the robot follows now (its status says so after a re-attachment)."""
        return self.status.parent if self.status is not None else self.parent

    def state(self, now: float) -> str:
        age = None if self.sample_wall is None else now - self.sample_wall
        state = robot_state(alive=self.alive, ever_alive=self.ever_alive,
                            status_state=self.status.state if self.status else None, sample_age=age)
        # Out of sight since the dashboard's router went away: not known to be dead (the launcher's table says so
        # too, launch/watch.py)
        return NO_ROUTER if self.unreachable and state in ("dead", "stale") else state


class SwarmModel:
    """Every robot's newest data, trails, rates and error history; all methods run on one thread."""

    def __init__(self, parents: Mapping[str, str | None], delta: float,
                 starts: Mapping[str, tuple[float, float, float]] | None = None,
                 trail_seconds: float = TRAIL_SECONDS, plot_seconds: float = PLOT_SECONDS) -> None:
        self.delta = delta
        self.trail_seconds, self.plot_seconds = trail_seconds, plot_seconds
        self.tracks: dict[str, Track] = {}
        self.version = 0  # bumped when the set of robots changes (the scene rebuilds its batched nodes)
        self.tree_version = 0  # bumped when some robot's parent changes (colours, links, plots' series)
        self.discovered = not parents  # robots come from the wire only: order them by the tree for display
        self.inputs = 0  # counts the samples, statuses and robots taken in (caches of derived arrays key on it)
        self._newest_at = -1
        self._newest_cache = np.zeros((0, 7))
        self.plot_t: deque[float] = deque()
        self.plot_e12: deque[np.ndarray] = deque()
        self.plot_e3: deque[np.ndarray] = deque()
        self.plot_obs: deque[np.ndarray] = deque()
        self.close_now = 0
        self.close_max = 0
        self.close_since = -math.inf  # the swarm time close_max was last taken at
        self.trails = TrailBank(0, 0.05, trail_seconds)
        self._tree_sig: tuple[str | None, ...] | None = None
        self._depths = np.zeros(0, dtype=np.int64)
        self._colors = np.zeros((0, 3), dtype=np.uint8)
        self._parent_index = np.zeros(0, dtype=np.int64)
        for rid, p in parents.items():
            self.add_robot(rid, p, (starts or {}).get(rid))

    # --- robots ---

    @property
    def ids(self) -> list[str]:
        return list(self.tracks)

    def add_robot(self, rid: str, parent: str | None, start: tuple[float, float, float] | None = None) -> Track:
        if rid in self.tracks:
            return self.tracks[rid]
        tr = Track(rid, parent, start)
        self.tracks[rid] = tr
        self.inputs += 1
        self.version += 1
        self._reset_plots()  # the plots' series are one per robot
        self._respace_trails()
        return tr

    def _respace_trails(self) -> None:
        """A new set of robots: trails spaced so that all of them together stay within TRAIL_BUDGET points."""
        spacing = max(0.05, self.trail_seconds * len(self.tracks) / TRAIL_BUDGET)
        self.trails = TrailBank(len(self.tracks), spacing, self.trail_seconds)

    def parents(self) -> dict[str, str | None]:
        return {rid: tr.current_parent for rid, tr in self.tracks.items()}

    def _tree(self) -> None:
        """Depths, colours and parent indices, recomputed only when some robot's parent changed."""
        sig = tuple(tr.current_parent for tr in self.tracks.values())
        if sig == self._tree_sig:
            return
        parents = self.parents()
        d = depths_of(parents)
        self._depths = np.array([d.get(rid, 0) for rid in self.tracks], dtype=np.int64)
        self._colors = depth_colors(self._depths)
        index = {rid: i for i, rid in enumerate(self.tracks)}
        self._parent_index = np.array([index.get(p, -1) if p is not None else -1 for p in sig], dtype=np.int64)
        self._tree_sig = sig
        self.tree_version += 1

    def depths(self) -> np.ndarray:
        self._tree()
        return self._depths

    def display_order(self) -> list[int]:
        """Robot indices in the order of the panel: the scenario's, or (robots found on the wire) by depth, then
        by id with numbers in numeric order (s2 before s10)."""
        if not self.discovered:
            return list(range(len(self.tracks)))
        depths = self.depths()
        ids = self.ids
        return sorted(range(len(ids)), key=lambda i: (int(depths[i]), natural_key(ids[i])))

    def colors(self) -> np.ndarray:
        """(N, 3) uint8 depth colours."""
        self._tree()
        return self._colors

    def parent_index(self) -> np.ndarray:
        """(N,) index of each robot's current parent, -1 for none (or one not known)."""
        self._tree()
        return self._parent_index

    # --- inputs ---

    def on_pose(self, msg: PoseMessage, now: float) -> None:
        tr = self.tracks.get(msg.id) or self.add_robot(msg.id, None)
        if tr.msg is not None and msg.t < tr.msg.t - RESTART_JUMP:
            tr.restarts += 1  # restarted (its trail restarts at the next sample_trails)
        gap = 0.0 if tr.sample_wall is None else now - tr.sample_wall
        if (tr.sample_wall is not None and gap > max(RATE_GAP, RATE_GAP_FACTOR * tr.sample_gap)
                and not ticked_through(tr.wall_ticks.rate(), gap, msg.k - (tr.msg.k if tr.msg else msg.k))):
            tr.wall_ticks.clear()
            tr.rate_t = -math.inf  # or a sample just after a pause, within RATE_STEP of the last one, is not offered
        tr.msg, tr.sample_wall, tr.sample_gap = msg, now, gap
        tr.samples += 1
        self.inputs += 1
        if not tr.rate_t < msg.t < tr.rate_t + RATE_STEP:  # (a time that went back is a restart: offered too)
            tr.wall_ticks.add(now, msg.k)
            tr.rate_t = msg.t

    def on_status(self, rid: str, status: StatusMessage | None, alive: bool, ever_alive: bool,
                  unreachable: bool = False) -> None:
        tr = self.tracks.get(rid) or self.add_robot(rid, status.parent if status else None)
        tr.alive, tr.ever_alive, tr.unreachable = alive, ever_alive or tr.ever_alive, unreachable
        if status is None or status is tr.status:
            return
        tr.status = status
        self.inputs += 1  # its parent may have changed (a re-attachment)
        tr.parent_ticks.add(status.t, status.counters.get("parent_ticks", float("nan")))
        tr.parent_delivered.add(status.t, status.counters.get("parent_ticks_delivered", float("nan")))

    # --- what the scene draws ---

    def _newest(self) -> np.ndarray:
        """(N, 7) per robot: the pose q of ``poses``, the newest sample's t (nan before any) and the g of
        ``targets``; one pass over the robots for all three, again only after new inputs."""
        if self._newest_at != self.inputs:
            nan3 = (np.nan, np.nan, np.nan)
            rows = [(*m.q, m.t, *(m.g if tr.current_parent is not None else nan3)) if (m := tr.msg) is not None
                    else (*(tr.start or nan3), np.nan, *nan3) for tr in self.tracks.values()]
            self._newest_cache = np.array(rows, dtype=np.float64).reshape(-1, 7)
            self._newest_at = self.inputs
        return self._newest_cache

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) newest poses (the scenario's start pose before any sample; nan if neither) and (N,) has-pose."""
        q = self._newest()[:, :3].copy()
        return q, np.isfinite(q).all(axis=1)

    def targets(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) each follower's target pose g (the ghost) and (N,) whether it has one (roots do not)."""
        g = self._newest()[:, 4:].copy()
        return g, np.isfinite(g).all(axis=1)

    def states(self, now: float) -> list[str]:
        return [tr.state(now) for tr in self.tracks.values()]

    def link_segments(self, q: np.ndarray | None = None, has: np.ndarray | None = None) -> np.ndarray:
        """(L, 2, 2) from each follower to its current parent, both with a pose."""
        if q is None or has is None:
            q, has = self.poses()
        par = self.parent_index()
        i = np.flatnonzero((par >= 0) & has)
        i = i[has[par[i]]]
        return np.stack((q[i, :2], q[par[i], :2]), axis=1) if len(i) else np.zeros((0, 2, 2))

    def sample_trails(self, q: np.ndarray | None = None) -> None:
        """Offer every robot's newest sample to its trail (call once a frame; ``q`` from ``poses``)."""
        t = self._newest()[:, 3]
        if q is None:
            q = self.poses()[0]
        self.trails.add(t, q[:, :2], np.isfinite(t))

    def trail_segments(self, colors: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(S, 2, 2) segments of every trail and their (S, 2, 3) colours, fading with age toward white."""
        return self.trails.segments(self.colors() if colors is None else colors)

    def update_close_pairs(self, now: float, q: np.ndarray | None = None, ok: np.ndarray | None = None,
                           states: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The pairs closer than 2 delta among the robots on the field (a dead robot's body included: it stays
        where it died), and (N,) whether each is in one."""
        if q is None or ok is None:
            q, ok = self.poses()
        xy = q[:, :2].copy()
        off = np.array([s in OFF_FIELD_STATES for s in (states or self.states(now))], dtype=bool)
        xy[off | ~ok] = np.nan
        pairs = close_pairs(xy, self.delta)
        flag = np.zeros(len(self.tracks), dtype=bool)
        flag[pairs.ravel()] = True
        self.close_now = len(pairs)
        t = self.swarm_time(now)
        if t < self.close_since - RESTART_JUMP:  # a new run (the swarm's time went back): its own most
            self.close_max = 0
        self.close_since = t if t == t else self.close_since
        self.close_max = max(self.close_max, self.close_now)
        return pairs, flag

    # --- what the panel shows ---

    def swarm_time(self, now: float | None = None) -> float:
        """The newest swarm time of the robots whose samples are fresh at ``now`` (of all if none is, e.g. while
        paused; nan before any sample): a robot gone silent does not hold the clock of a restarted swarm."""
        seen = [tr for tr in self.tracks.values() if tr.msg is not None]
        if now is not None:
            fresh = [tr for tr in seen if tr.sample_wall is not None and now - tr.sample_wall <= STALE_AFTER]
            seen = fresh or seen
        return max((tr.msg.t for tr in seen), default=float("nan"))  # type: ignore[union-attr]

    def drop_rate(self, rid: str) -> float:
        """The share of the parent's samples that did not reach ``rid``, over the last RATE_WINDOW s.

        Both counts are the child's, in the parent's ticks: the parent's own tick rate, or the samples that
        arrived in a wall-clock window, would read a parent running behind schedule as drops."""
        tr = self.tracks[rid]
        return drop_rate(tr.parent_delivered.rate(), tr.parent_ticks.rate())

    def tick_rate(self, rid: str, now: float) -> float:
        """Ticks per wall-clock second, from the pose samples since the last gap in them (``on_pose``: RATE_GAP);
        0 once they stopped, nan until they span half a second."""
        tr = self.tracks[rid]
        if tr.sample_wall is None:
            return float("nan")
        return 0.0 if now - tr.sample_wall > STALE_AFTER else tr.wall_ticks.rate()

    def rows(self, now: float) -> list[dict[str, object]]:
        """One row per robot: parent, tick rate, sample latency, drop rate, |(e1,e2)|, |e3|, state."""
        out: list[dict[str, object]] = []
        for rid, tr in self.tracks.items():
            e = tr.msg.e if tr.msg is not None else (math.nan,) * 3
            lat = tr.status.counters.get("latency_p50_ms", math.nan) if tr.status else math.nan
            state = tr.state(now)
            # A robot that no longer ticks has no rate, latency or drops now (its last ones would read as live);
            # its last errors stay: a done robot's are the run's final ones.
            gone = state == "dead" or state in LEAVING_STATES
            out.append({
                "id": rid,
                "parent": tr.current_parent,
                "rate_hz": math.nan if gone else self.tick_rate(rid, now),
                "latency_ms": lat if tr.current_parent and not gone else math.nan,
                "drop_rate": math.nan if gone else self.drop_rate(rid),
                "e12": math.hypot(e[0], e[1]),
                "e3": abs(e[2]),
                "t": tr.msg.t if tr.msg is not None else math.nan,
                "state": state,
            })
        return out

    # --- plots ---

    def _reset_plots(self) -> None:
        for d in (self.plot_t, self.plot_e12, self.plot_e3, self.plot_obs):
            d.clear()

    def sample_plots(self, now: float | None = None) -> bool:
        """Append the newest errors at the current swarm time, if it moved on; False if nothing was added."""
        t = self.swarm_time(now)
        if not math.isfinite(t):
            return False
        if self.plot_t and t < self.plot_t[-1] - RESTART_JUMP:
            self._reset_plots()  # the swarm restarted
        if self.plot_t and t <= self.plot_t[-1]:
            return False
        n = len(self.tracks)
        e12, e3, obs = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
        for i, tr in enumerate(self.tracks.values()):
            m = tr.msg
            if m is None or m.t < t - 2.0:  # a robot whose samples stopped leaves a gap
                continue
            e12[i], e3[i] = math.hypot(m.e[0], m.e[1]), abs(m.e[2])
            if m.o is not None:
                obs[i] = math.sqrt(m.o[0] ** 2 + m.o[1] ** 2 + m.o[2] ** 2)
        self.plot_t.append(t)
        self.plot_e12.append(e12)
        self.plot_e3.append(e3)
        self.plot_obs.append(obs)
        while self.plot_t and self.plot_t[0] < t - self.plot_seconds:
            for d in (self.plot_t, self.plot_e12, self.plot_e3, self.plot_obs):
                d.popleft()
        return True

    def plot_arrays(self, which: str = "e12") -> tuple[np.ndarray, np.ndarray]:
        """(M,) swarm times and (N, M) values of one error ("e12", "e3" or "obs") per robot."""
        src = {"e12": self.plot_e12, "e3": self.plot_e3, "obs": self.plot_obs}[which]
        t = np.array(self.plot_t, dtype=np.float64)
        v = np.array(src, dtype=np.float64).reshape(len(t), len(self.tracks)).T
        return t, v
