"""The wire schema: msgpack messages on Zenoh keys, versioned, validated before they reach the core.

Keys (``<swarm>`` is the scenario's name):

* ``swarm/<swarm>/robot/<id>/pose``   one ``PoseMessage`` per tick of robot <id> (lockstep: per batch of ticks)
* ``swarm/<swarm>/robot/<id>/status`` a ``StatusMessage`` a few times a second (counters, state)
* ``swarm/<swarm>/robot/<id>/tick``   lockstep only: a ``ProgressMessage`` every half clock window of ticks
* ``swarm/<swarm>/robot/<id>/past``   a queryable: the robot's recent samples (``?from=K``: from tick K on), as
  lockstep batches of ``PoseMessage`` (``past_batches``), for a grandchild that re-attaches to it
* ``swarm/<swarm>/robot/<id>/faults`` a queryable: the fault commands (``ControlMessage``) the robot applied since
  it started (or took over when it started), one reply each in order, for a robot that starts after them
* ``swarm/<swarm>/alive/<id>``        the robot's liveliness token
* ``swarm/<swarm>/clock``             ``ClockMessage``: the shared epoch (real time) or the tick to run (lockstep)
* ``swarm/<swarm>/control/<command>`` ``ControlMessage`` from an operator or the dashboard

Every decoder returns either the message or a ``Rejected`` reason; no input raises.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from itertools import accumulate, chain
from typing import Any

import msgpack

SCHEMA_VERSION = 1
MAX_PAYLOAD = 4096  # bytes: a pose message is ~200
MAX_ABS = 1e6  # no coordinate, speed or time in this project is larger than this (time: a run's seconds)
# A status counter (ticks, samples delivered, ...) grows with the run: 10^6 ticks is 2.8 h at 100 Hz.  Bounded where
# a float still counts exactly.
MAX_COUNT = float(1 << 53)
MAX_ID = 64
HISTORY_LEN = 8  # previous samples repeated in each pose message: a loss costs nothing unless 9 in a row go
# Lockstep: one pose message carries up to this many ticks (its own and the newest previous ones), so that a
# run sends a ninth of the messages; the child takes it apart into the messages of each tick (``batch_ticks``).
BATCH_MAX = HISTORY_LEN + 1
HISTORY_MAX = HISTORY_LEN + BATCH_MAX - 1  # previous samples in a batch: each tick's message keeps its own 8


def key_chunk_problem(text: str) -> str | None:
    """Why ``text`` cannot be one chunk of the swarm's Zenoh keys (a swarm's name, a robot's id), or None: an
    empty chunk is refused by Zenoh, a wildcard or "/" would reach other swarms' or robots' keys, and a chunk
    starting with "@" is taken verbatim, so no wildcard would ever match it."""
    if not text:
        return "may not be empty (it is part of a Zenoh key)"
    if any(c in text for c in "/*$#? "):
        return f'{json.dumps(text)} may not contain "/", "*", "$", "#", "?" or spaces (it is part of a Zenoh key)'
    if text.startswith("@"):
        return f'{json.dumps(text)} may not start with "@" (a verbatim Zenoh key chunk)'
    return None


def pose_key(swarm: str, robot: str) -> str:
    return f"swarm/{swarm}/robot/{robot}/pose"


def status_key(swarm: str, robot: str) -> str:
    return f"swarm/{swarm}/robot/{robot}/status"


def alive_key(swarm: str, robot: str) -> str:
    return f"swarm/{swarm}/alive/{robot}"


def progress_key(swarm: str, robot: str) -> str:
    return f"swarm/{swarm}/robot/{robot}/tick"


def past_key(swarm: str, robot: str) -> str:
    return f"swarm/{swarm}/robot/{robot}/past"


def faults_key(swarm: str, robot: str) -> str:
    return f"swarm/{swarm}/robot/{robot}/faults"


LOCKSTEP_WINDOW = 200  # default lockstep window, ticks: wide enough that each robot sends full batches (BATCH_MAX)


def lockstep_report_every(window: int) -> int:
    """Lockstep: ticks between a robot's progress reports, and the step in which the clock moves its bound:
    half the window, so that a robot always holds at least half a window of ticks it may run."""
    return max(1, window // 2)


def clock_key(swarm: str) -> str:
    return f"swarm/{swarm}/clock"


def control_key(swarm: str, command: str) -> str:
    return f"swarm/{swarm}/control/{command}"


def robot_of_key(key: str) -> str | None:
    """The <id> of ``swarm/<swarm>/robot/<id>/...`` or ``swarm/<swarm>/alive/<id>``."""
    parts = key.split("/")
    if len(parts) >= 4 and parts[0] == "swarm" and parts[2] in ("robot", "alive"):
        return parts[3]
    return None


@dataclass(frozen=True)
class Rejected:
    """Why a message was refused; ``reason`` is one of a small fixed set, used as a counter name."""

    reason: str
    detail: str = ""


@dataclass(frozen=True)
class PoseMessage:
    """What a robot publishes each tick (schema v1).

    id: robot id; k: tick; t: swarm time t_k (s); w: wall-clock time of publishing (UNIX s);
    q: measured pose [x, y, theta]; u: input [v, omega] applied from t_k; e: tracking error xi [e1, e2, e3];
    g: target pose [x, y, theta] (reference or parent at t - T); o: observer error of the parent or None;
    h: the robot's previous samples, newest first, each (k, t, x, y, theta, v, omega, b) with b = 1.0 if that
    tick's message said braking, else 0.0 (the b may be left out: 7 numbers), up to HISTORY_LEN, so a
    follower recovers a lost message from the next one that arrives;
    b (``braking``): the robot brakes or stands by its fail-safe (any mode but "ok"), so that its child brakes
    with it instead of closing in on it.  Additive within v1: a message without it means False;
    n: the ticks this message publishes, its own and the newest n - 1 of ``h`` (lockstep batches; 1 in real
    time).  Then ``h`` holds up to HISTORY_LEN + n - 1 samples, its first n - 1 being the ticks k-1 ... k-n+1,
    each with its b.  Additive within v1: a message without it means 1.
    """

    id: str
    k: int
    t: float
    w: float
    q: tuple[float, float, float]
    u: tuple[float, float]
    e: tuple[float, float, float]
    g: tuple[float, float, float]
    o: tuple[float, float, float] | None = None
    h: tuple[tuple[float, ...], ...] = ()
    braking: bool = False
    n: int = 1

    def encode(self) -> bytes:
        out: bytes = msgpack.packb(
            {
                "h": [list(x) for x in self.h],
                "b": self.braking,
                "n": self.n,
                "v": SCHEMA_VERSION,
                "id": self.id,
                "k": self.k,
                "t": self.t,
                "w": self.w,
                "q": list(self.q),
                "u": list(self.u),
                "e": list(self.e),
                "g": list(self.g),
                "o": None if self.o is None else list(self.o),
            },
            use_bin_type=True,
        )
        return out


@dataclass(frozen=True)
class ProgressMessage:
    """Lockstep: robot ``id`` has run and published every tick up to ``k`` (schema v1)."""

    id: str
    k: int

    def encode(self) -> bytes:
        out: bytes = msgpack.packb({"v": SCHEMA_VERSION, "id": self.id, "k": self.k}, use_bin_type=True)
        return out


LEAVING_STATES = ("done", "stopped", "failed")  # a robot's last status: its run ended, it was stopped, it failed


@dataclass(frozen=True)
class StatusMessage:
    """A robot's counters and state, a few times a second (schema v1); ``counters`` maps name -> number."""

    id: str
    parent: str | None
    state: str  # ok | stale | lost | hold | paused, and as it leaves one of LEAVING_STATES
    k: int
    t: float
    counters: dict[str, float] = field(default_factory=dict)

    def encode(self) -> bytes:
        out: bytes = msgpack.packb(
            {
                "v": SCHEMA_VERSION,
                "id": self.id,
                "parent": self.parent,
                "state": self.state,
                "k": self.k,
                "t": self.t,
                "c": self.counters,
            },
            use_bin_type=True,
        )
        return out


@dataclass(frozen=True)
class ClockMessage:
    """The swarm's time (schema v1).

    mode "realtime": tick k is due at wall time epoch + k dt / speed; paused_at is the swarm time at which the
    swarm was paused (None when running).  mode "lockstep": run tick ``k`` now (k = -1: wait).
    """

    mode: str
    epoch: float = 0.0
    speed: float = 1.0
    k: int = -1
    paused_at: float | None = None
    stop: bool = False
    # The run every robot must share (None: not said): its tick, its number of ticks, and formation_fingerprint.
    dt: float | None = None
    ticks: int | None = None
    formation: str | None = None

    def encode(self) -> bytes:
        run = {key: v for key, v in (("dt", self.dt), ("ticks", self.ticks), ("formation", self.formation))
               if v is not None}
        out: bytes = msgpack.packb(
            {
                "v": SCHEMA_VERSION,
                "mode": self.mode,
                "epoch": self.epoch,
                "speed": self.speed,
                "k": self.k,
                "paused_at": self.paused_at,
                "stop": self.stop,
                **run,
            },
            use_bin_type=True,
        )
        return out


CONTROL_COMMANDS = ("pause", "resume", "reset", "stop", "fault", "clear_faults")
"""pause/resume: the clock holds or moves on (both clocks); reset: robots back to their initial poses;
stop: every process exits cleanly; fault {"spec": "m->s1:drop=0.3"}: add a link fault (swarm.faults syntax);
clear_faults: remove every fault, the scenario's included."""


@dataclass(frozen=True)
class ControlMessage:
    """An operator's command (schema v1): ``command`` is one of CONTROL_COMMANDS; ``args`` its arguments."""

    command: str
    sender: str = "operator"
    args: dict[str, Any] = field(default_factory=dict)

    def encode(self) -> bytes:
        out: bytes = msgpack.packb(
            {"v": SCHEMA_VERSION, "cmd": self.command, "from": self.sender, "args": self.args}, use_bin_type=True
        )
        return out


# --- decoding -----------------------------------------------------------------------------------------


def _unpack(payload: bytes) -> dict[str, Any] | Rejected:
    if len(payload) > MAX_PAYLOAD:
        return Rejected("oversized", f"{len(payload)} bytes")
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_bin_len=0, max_ext_len=0)
    except Exception as exc:  # msgpack raises many types for malformed input
        return Rejected("malformed", type(exc).__name__)
    if not isinstance(obj, dict):
        return Rejected("malformed", "not a map")
    v = obj.get("v")
    if v != SCHEMA_VERSION or isinstance(v, bool):
        # repr() only of a scalar: a list nested ~1000 deep (msgpack allows 1023) would raise RecursionError
        return Rejected("version", repr(v)[:20] if isinstance(v, int | float | str | None) else type(v).__name__)
    return obj


def _finite(x: Any, bound: float = MAX_ABS) -> bool:
    return (
        (isinstance(x, float) or (isinstance(x, int) and not isinstance(x, bool)))
        and math.isfinite(x)
        and abs(x) <= bound
    )


_NUMBER_TYPES = frozenset((float, int))


def _finite_floats(values: list[Any]) -> list[float] | None:
    """The items as floats if every one is an int or a float (not a bool), finite and within MAX_ABS, else None;
    checked in C-level passes because a pose message holds ~70 numbers and this runs for every sample."""
    if not _NUMBER_TYPES.issuperset(map(type, values)):
        return None
    floats = list(map(float, values))
    # max and min bound each item; the sum is NaN if any item is (max and min can skip a NaN), and items bounded
    # so cannot overflow it.
    if floats and not (max(floats) <= MAX_ABS and min(floats) >= -MAX_ABS and math.isfinite(sum(floats))):
        return None
    return floats


def unsendable(fields: dict[str, tuple[float, ...]]) -> str | None:
    """The first of a robot's own fields (name -> numbers) holding a number that every decoder refuses (NaN,
    infinite, or beyond MAX_ABS), as "name = value"; None if all can be sent.  A robot whose state got there has
    diverged: its children would refuse every pose it sends."""
    for name, values in fields.items():
        for v in values:
            if not (abs(v) <= MAX_ABS):  # also NaN
                return f"{name} = {v:.3g}"
    return None


def _shape(v: Any) -> str:
    """What a value that should have been a list of numbers is, for a refusal's detail."""
    if v is None:
        return "nothing"
    return f"{len(v)} items" if isinstance(v, list) else type(v).__name__


def _vec(obj: dict[str, Any], key: str, n: int) -> tuple[float, ...] | Rejected:
    """Field ``key`` as n finite numbers, or the refusal naming it."""
    v = obj.get(key)
    if not isinstance(v, list) or len(v) != n:
        return Rejected("type", f"{key}: expected {n} numbers, got {_shape(v)}")
    floats = _finite_floats(v)
    return Rejected("not_finite", key) if floats is None else tuple(floats)


def _sender_and_tick(obj: dict[str, Any], key_robot: str | None) -> tuple[str, int] | Rejected:
    """The sender id (matching the key's robot when given) and the tick of a robot's message."""
    rid, k = obj.get("id"), obj.get("k")
    if not isinstance(rid, str) or not 0 < len(rid) <= MAX_ID:
        return Rejected("type", "id")
    if key_robot is not None and rid != key_robot:
        return Rejected("spoofed_id", f"{rid!r} on the key of {key_robot!r}")
    if not isinstance(k, int) or isinstance(k, bool) or not 0 <= k <= 1 << 40:
        return Rejected("type", "k")
    return rid, k


def decode_pose(payload: bytes, key_robot: str | None = None, *, newest_only: bool = False) -> PoseMessage | Rejected:
    """Decode and check a pose message: types, finite bounded numbers, and (if given) the key's robot id.

    A robot and the dashboard decode every sample they take, so a message is first checked in one pass over all
    its numbers (``_pose_in_one_pass``); only one that fails it goes through the field by field checks
    (``_checked_pose``), which name the field at fault.  Both accept exactly the same messages
    (``tests/test_fuzz_messages.py``).

    ``newest_only``: only the newest sample, for a reader that shows it and nothing older (the dashboard): the
    repeated samples ``h`` and the batch size ``n`` are neither read nor checked, and the result is that sample
    alone (``h = ()``, ``n = 1``).  Every other field is checked as above.  The history is most of a message's
    numbers."""
    obj = _unpack(payload)
    if isinstance(obj, Rejected):
        return obj
    if newest_only:
        obj["h"], obj["n"] = [], 1
    return _pose_in_one_pass(obj, key_robot) or _checked_pose(obj, key_robot)


def _pose_in_one_pass(obj: dict[str, Any], key_robot: str | None) -> PoseMessage | None:
    """The message if it passes every check of ``_checked_pose``, its numbers checked together; else None."""
    rid, k, n, b = obj.get("id"), obj.get("k"), obj.get("n", 1), obj.get("b", False)
    w: Any = obj.get("w")
    if (type(rid) is not str or not 0 < len(rid) <= MAX_ID or (key_robot is not None and rid != key_robot)
            or type(k) is not int or not 0 <= k <= 1 << 40 or type(n) is not int or not 1 <= n <= BATCH_MAX
            or (b is not True and b is not False) or type(w) not in _NUMBER_TYPES or not math.isfinite(w)):
        return None
    q, u, e, g, o, raw = obj.get("q"), obj.get("u"), obj.get("e"), obj.get("g"), obj.get("o"), obj.get("h", [])
    if (type(q) is not list or len(q) != 3 or type(u) is not list or len(u) != 2 or type(e) is not list
            or len(e) != 3 or type(g) is not list or len(g) != 3
            or (o is not None and (type(o) is not list or len(o) != 3))
            or type(raw) is not list or not n - 1 <= len(raw) <= HISTORY_LEN + n - 1
            or not _LIST_TYPE.issuperset(map(type, raw))):
        return None
    lengths = set(map(len, raw))
    if not _ENTRY_LENGTHS.issuperset(lengths):
        return None
    head = [obj.get("t"), *q, *u, *e, *g, *(o or ())]
    floats = _history_floats(raw, lengths, head) if raw else _finite_floats(head)
    if floats is None:
        return None
    hist = _history_entries(raw, k, n, lengths, floats[len(head):])
    if isinstance(hist, Rejected):
        return None
    f = floats
    return _checked_pose_message(rid, k, f[0], float(w), (f[1], f[2], f[3]), (f[4], f[5]), (f[6], f[7], f[8]),
                                 (f[9], f[10], f[11]), None if o is None else (f[12], f[13], f[14]), hist, b, n)


_POSE_FIELDS = tuple(f.name for f in fields(PoseMessage))


def _checked_pose_message(*values: Any) -> PoseMessage:
    """``PoseMessage(*values)`` for values the decoder has checked, without the frozen dataclass's __init__, which
    sets each of the 12 fields through ``object.__setattr__``: half the time, on every sample a robot takes."""
    msg: PoseMessage = object.__new__(PoseMessage)
    msg.__dict__.update(zip(_POSE_FIELDS, values, strict=True))
    return msg


def _checked_pose(obj: dict[str, Any], key_robot: str | None) -> PoseMessage | Rejected:
    """``decode_pose`` field by field: the message, or the first check it fails, named."""
    sender = _sender_and_tick(obj, key_robot)
    if isinstance(sender, Rejected):
        return sender
    rid, k = sender
    if not _finite(obj.get("t")):
        return Rejected("not_finite", "t")
    w = obj.get("w")
    if not ((isinstance(w, (float, int))) and not isinstance(w, bool) and math.isfinite(w)):
        return Rejected("not_finite", "w")
    vecs: dict[str, tuple[float, ...]] = {}
    for key, size in (("q", 3), ("u", 2), ("e", 3), ("g", 3), ("o", 3)):
        if key == "o" and obj.get("o") is None:
            continue
        v = _vec(obj, key, size)
        if isinstance(v, Rejected):
            return v
        vecs[key] = v
    q, u, e, g, o = vecs["q"], vecs["u"], vecs["e"], vecs["g"], vecs.get("o")
    b = obj.get("b", False)
    if b is not True and b is not False:  # msgpack decodes only its bool type to these two singletons
        return Rejected("type", "b")
    n = obj.get("n", 1)
    if type(n) is not int or not 1 <= n <= BATCH_MAX:
        return Rejected("type", "n")
    hist = _history(obj.get("h", []), k, n)
    if isinstance(hist, Rejected):
        return hist
    return PoseMessage(
        id=rid,
        k=k,
        t=float(obj["t"]),
        w=float(w),
        q=(q[0], q[1], q[2]),
        u=(u[0], u[1]),
        e=(e[0], e[1], e[2]),
        g=(g[0], g[1], g[2]),
        o=None if o is None else (o[0], o[1], o[2]),
        h=hist,
        braking=b,
        n=n,
    )


def _history(raw: Any, k: int, n: int) -> tuple[tuple[float, ...], ...] | Rejected:
    """The repeated previous samples: at most HISTORY_LEN + n - 1, each (k', t, x, y, theta, v, omega[, b]) with
    k' < k and b 0 or 1; the first n - 1 are the ticks k-1 ... k-n+1 and carry their b.

    Checked over all entries at once (their numbers in one ``_finite_floats`` pass), as this runs for every
    sample; an entry at fault is reported as one checked on its own would be."""
    if not isinstance(raw, list) or len(raw) > HISTORY_LEN + n - 1 or len(raw) < n - 1:
        return Rejected("type", "h")
    if not raw:
        return ()
    if not _LIST_TYPE.issuperset(map(type, raw)):
        i = next(i for i, entry in enumerate(raw) if type(entry) is not list)
        return Rejected("type", f"h[{i}]: expected a list, got {_shape(raw[i])}")
    lengths = set(map(len, raw))
    if not _ENTRY_LENGTHS.issuperset(lengths):
        i = next(i for i, entry in enumerate(raw) if len(entry) not in _ENTRY_LENGTHS)
        return Rejected("type", f"h[{i}]: expected {' or '.join(map(str, sorted(_ENTRY_LENGTHS)))} numbers, "
                                f"got {len(raw[i])}")
    floats = _history_floats(raw, lengths, [])
    if floats is None:
        i = next(i for i, entry in enumerate(raw) if _history_floats([entry], {len(entry)}, []) is None)
        return Rejected("not_finite", f"h[{i}]")
    return _history_entries(raw, k, n, lengths, floats)


def _history_floats(raw: list[list[Any]], lengths: set[int], head: list[Any]) -> list[float] | None:
    """``_finite_floats`` of ``head`` followed by the numbers of the history entries, except that an entry's tick,
    an int, is bounded by the message's own tick (``_history_entries``) instead of MAX_ABS: a robot passes tick
    10^6 after 2.8 h at 100 Hz."""
    flat = list(chain.from_iterable(raw))
    width = len(raw[0]) if len(lengths) == 1 else 0
    if width:
        ks = flat[::width]
        flat[::width] = [0 if type(x) is int else x for x in ks]
    else:
        at = list(accumulate(map(len, raw[:-1]), initial=0))
        ks = [flat[i] for i in at]
        for i in at:
            flat[i] = 0 if type(flat[i]) is int else flat[i]
    floats = _finite_floats(head + flat)
    if floats is None:
        return None
    j = len(head)
    if width:
        floats[j::width] = list(map(float, ks))
    else:
        for i, x in zip(at, ks, strict=True):
            floats[j + i] = float(x)
    return floats


def _history_entries(
    raw: list[list[Any]], k: int, n: int, lengths: set[int], floats: list[float]
) -> tuple[tuple[float, ...], ...] | Rejected:
    """The entries of a history whose numbers ``floats`` passed ``_finite_floats``: their ticks and flags
    checked, cut into tuples."""
    if not raw:
        return ()
    ks = [entry[0] for entry in raw]
    if (not _INT_TYPE.issuperset(map(type, ks)) or min(ks) < 0 or max(ks) >= k
            or (n > 1 and ks[: n - 1] != list(range(k - 1, k - n, -1)))):
        return Rejected("type", "h.k")
    if (8 in lengths and any(len(e) == 8 and e[7] not in (0, 1) for e in raw)) or (
            7 in lengths and any(len(e) == 7 for e in raw[: n - 1])):
        return Rejected("type", "h.b")
    if len(lengths) == 1:  # entries of one length (a robot sends them so): cut the floats into tuples in C
        width = len(raw[0])
        return tuple(zip(*[iter(floats)] * width, strict=True))
    out, i = [], 0
    for entry in raw:
        out.append(tuple(floats[i:i + len(entry)]))
        i += len(entry)
    return tuple(out)


_LIST_TYPE = frozenset((list,))
_INT_TYPE = frozenset((int,))
_ENTRY_LENGTHS = frozenset((7, 8))


def batch_ticks(msg: PoseMessage) -> list[PoseMessage]:
    """The messages of each tick that ``msg`` publishes, oldest first: itself if n = 1; for a lockstep batch, the
    message the robot would have sent at each of its n ticks, with that tick's braking flag and previous
    HISTORY_LEN samples (its e, g and o are not carried: zeros and None), then ``msg`` with its own."""
    if msg.n == 1:
        return [msg]
    zero = (0.0, 0.0, 0.0)
    out = [
        PoseMessage(id=msg.id, k=int(h[0]), t=h[1], w=msg.w, q=(h[2], h[3], h[4]), u=(h[5], h[6]), e=zero, g=zero,
                    h=msg.h[i:i + HISTORY_LEN], braking=h[7] == 1.0)
        for i in range(msg.n - 1, 0, -1)
        for h in (msg.h[i - 1],)
    ]
    out.append(replace(msg, h=msg.h[:HISTORY_LEN], n=1))
    return out


def past_batches(robot: str, entries: list[tuple[float, ...]], wall: float) -> list[PoseMessage]:
    """A robot's recorded samples, oldest first, each (k, t, x, y, theta, v, omega, b) as in ``h``, as the lockstep
    batches (up to BATCH_MAX ticks each) that ``batch_ticks`` takes apart into the same samples; e, g and o are
    not kept, so they are zeros and None."""
    zero = (0.0, 0.0, 0.0)
    out = []
    for i in range(0, len(entries), BATCH_MAX):
        chunk = entries[i:i + BATCH_MAX]
        last = chunk[-1]
        out.append(PoseMessage(id=robot, k=int(last[0]), t=last[1], w=wall, q=(last[2], last[3], last[4]),
                               u=(last[5], last[6]), e=zero, g=zero, h=tuple(reversed(chunk[:-1])),
                               braking=last[7] == 1.0, n=len(chunk)))
    return out


def history_samples(msg: PoseMessage, wanted: Callable[[int], bool] | None = None) -> list[PoseMessage]:
    """The previous samples repeated in ``msg`` (those whose tick ``wanted`` accepts, if given), as pose messages
    carrying only (k, t, q, u) and the braking flag of ``msg`` itself (the entries have none): one of them may be
    ingested a tick before ``msg`` and is then the child's newest sample, which must not say "not braking" for a
    sender that brakes."""
    zero = (0.0, 0.0, 0.0)
    b = msg.braking
    return [
        PoseMessage(id=msg.id, k=int(h[0]), t=h[1], w=msg.w, q=(h[2], h[3], h[4]), u=(h[5], h[6]), e=zero, g=zero,
                    braking=b)
        for h in msg.h
        if wanted is None or wanted(int(h[0]))
    ]


def check_freshness(msg: PoseMessage, now: float, last_k: int | None, max_age: float, future: float) -> Rejected | None:
    """A sample's timestamp must be neither older than ``max_age`` nor more than ``future`` ahead of ``now``
    (both in swarm seconds), and its tick must not run backwards."""
    if msg.t > now + future:
        return Rejected("future", f"t={msg.t:.3f} now={now:.3f}")
    if msg.t < now - max_age:
        return Rejected("too_old", f"t={msg.t:.3f} now={now:.3f}")
    if last_k is not None and msg.k < last_k:
        return Rejected("tick_backwards", f"k={msg.k} after {last_k}")
    return None


def decode_status(payload: bytes, key_robot: str | None = None) -> StatusMessage | Rejected:
    obj = _unpack(payload)
    if isinstance(obj, Rejected):
        return obj
    rid, parent, state, k, c = obj.get("id"), obj.get("parent"), obj.get("state"), obj.get("k"), obj.get("c")
    if not isinstance(rid, str) or (key_robot is not None and rid != key_robot):
        return Rejected("spoofed_id" if isinstance(rid, str) else "type", "id")
    if parent is not None and not isinstance(parent, str):
        return Rejected("type", "parent")
    if not isinstance(state, str):
        return Rejected("type", "state")
    if not isinstance(k, int) or isinstance(k, bool):
        return Rejected("type", "k")
    if not _finite(obj.get("t")):
        return Rejected("type", "t")
    if not isinstance(c, dict) or not all(isinstance(n, str) and _finite(v, MAX_COUNT) for n, v in c.items()):
        return Rejected("type", "c")
    return StatusMessage(
        id=rid, parent=parent, state=state[:16], k=k, t=float(obj["t"]), counters={n: float(v) for n, v in c.items()}
    )


def decode_progress(payload: bytes, key_robot: str | None = None) -> ProgressMessage | Rejected:
    """Decode a lockstep progress report; the sender id must match the key's robot when given."""
    obj = _unpack(payload)
    if isinstance(obj, Rejected):
        return obj
    sender = _sender_and_tick(obj, key_robot)
    if isinstance(sender, Rejected):
        return sender
    rid, k = sender
    return ProgressMessage(id=rid, k=k)


def decode_clock(payload: bytes) -> ClockMessage | Rejected:
    obj = _unpack(payload)
    if isinstance(obj, Rejected):
        return obj
    mode, k, paused = obj.get("mode"), obj.get("k"), obj.get("paused_at")
    if mode not in ("realtime", "lockstep"):
        return Rejected("type", "mode")
    if not isinstance(k, int) or isinstance(k, bool) or not -1 <= k <= 1 << 40:
        return Rejected("type", "k")
    if not _finite(obj.get("speed")) or obj["speed"] <= 0:
        return Rejected("type", "speed")
    epoch = obj.get("epoch")
    if not (isinstance(epoch, float | int) and not isinstance(epoch, bool) and math.isfinite(epoch)):
        return Rejected("not_finite", "epoch")
    if paused is not None and not _finite(paused):
        return Rejected("not_finite", "paused_at")
    dt, ticks, formation = obj.get("dt"), obj.get("ticks"), obj.get("formation")
    if dt is not None and not (_finite(dt) and dt > 0):
        return Rejected("type", "dt")
    if ticks is not None and (type(ticks) is not int or not 1 <= ticks <= 1 << 40):
        return Rejected("type", "ticks")
    if formation is not None and (type(formation) is not str or not 0 < len(formation) <= 64):
        return Rejected("type", "formation")
    return ClockMessage(
        mode=mode,
        epoch=float(epoch),
        speed=float(obj["speed"]),
        k=k,
        paused_at=None if paused is None else float(paused),
        stop=bool(obj.get("stop", False)),
        dt=None if dt is None else float(dt),
        ticks=ticks,
        formation=formation,
    )


def decode_control(payload: bytes) -> ControlMessage | Rejected:
    """Decode an operator command; an unknown command is refused with its name.

    ``args`` maps names to plain values (None, bool, int, str, finite float) or flat lists of them."""
    obj = _unpack(payload)
    if isinstance(obj, Rejected):
        return obj
    cmd, sender, args = obj.get("cmd"), obj.get("from", "operator"), obj.get("args", {})
    if not isinstance(cmd, str):
        return Rejected("type", "cmd")
    if cmd not in CONTROL_COMMANDS:
        return Rejected("unknown_command", cmd[:32])
    if not isinstance(sender, str) or not isinstance(args, dict):
        return Rejected("type", "from/args")
    for name, value in args.items():
        if not isinstance(name, str):  # msgpack lets an empty bin through as a map key
            return Rejected("type", "args")
        for x in value if isinstance(value, list) else (value,):
            if not (x is None or isinstance(x, bool | int | str) or (isinstance(x, float) and math.isfinite(x))):
                return Rejected("not_finite" if isinstance(x, float) else "type", f"args.{name[:32]}")
    return ControlMessage(command=cmd, sender=sender[:64], args=args)
