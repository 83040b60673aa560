"""Property-based fuzzing of the wire decoders in swarm/messages.py.

Whatever the bytes, a decoder must return, never raise: either a message whose fields have their declared
types and only finite numbers (bounded by MAX_ABS where the schema says so), or a ``Rejected`` whose reason
is one of a small fixed set (the reasons are counter names).  Valid messages must round-trip exactly.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import msgpack
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from swarm import messages as msg
from swarm.messages import (
    CONTROL_COMMANDS,
    MAX_ABS,
    MAX_ID,
    MAX_PAYLOAD,
    ClockMessage,
    ControlMessage,
    PoseMessage,
    ProgressMessage,
    Rejected,
    StatusMessage,
)

REASONS = {"oversized", "malformed", "version", "type", "spoofed_id", "not_finite", "unknown_command"}

# FUZZ_EXAMPLES=5000 for a longer hunt; no example database, so the test leaves no .hypothesis/ folder behind.
FUZZ = settings(
    max_examples=int(os.environ.get("FUZZ_EXAMPLES", "300")),
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)

Decoder = Callable[[bytes], Any]
DECODERS: dict[str, tuple[Decoder, type]] = {
    "pose": (msg.decode_pose, PoseMessage),
    "pose@key": (lambda p: msg.decode_pose(p, key_robot="s1"), PoseMessage),
    "status": (msg.decode_status, StatusMessage),
    "status@key": (lambda p: msg.decode_status(p, key_robot="s1"), StatusMessage),
    "clock": (msg.decode_clock, ClockMessage),
    "progress": (msg.decode_progress, ProgressMessage),
    "progress@key": (lambda p: msg.decode_progress(p, key_robot="s1"), ProgressMessage),
    "control": (msg.decode_control, ControlMessage),
}


# --- what a sane result is ----------------------------------------------------------------------------


def _numbers(x: Any) -> Iterator[float | int]:
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return
    if isinstance(x, float | int):
        yield x
    elif isinstance(x, list | tuple):
        for v in x:
            yield from _numbers(v)
    elif isinstance(x, dict):
        for v in x.values():
            yield from _numbers(v)
    else:
        raise AssertionError(f"unexpected value of type {type(x).__name__} in a decoded message")


def _bounded_float(x: Any) -> bool:
    return type(x) is float and math.isfinite(x) and abs(x) <= MAX_ABS


def _vec(v: Any, n: int) -> bool:
    return isinstance(v, tuple) and len(v) == n and all(_bounded_float(x) for x in v)


def _plain_int(x: Any) -> bool:
    return type(x) is int


def check_message(m: Any) -> None:
    for v in _numbers(list(vars(m).values())):
        assert math.isfinite(v), m
    if isinstance(m, PoseMessage):
        assert isinstance(m.id, str) and 0 < len(m.id) <= MAX_ID
        assert _plain_int(m.k) and 0 <= m.k <= 1 << 40
        assert _bounded_float(m.t) and type(m.w) is float
        assert _vec(m.q, 3) and _vec(m.u, 2) and _vec(m.e, 3) and _vec(m.g, 3)
        assert m.o is None or _vec(m.o, 3)
        assert type(m.braking) is bool
        assert _plain_int(m.n) and 1 <= m.n <= msg.BATCH_MAX and len(m.h) <= msg.HISTORY_LEN + m.n - 1
        assert all(7 <= len(h) <= 8 and all(type(v) is float for v in h) for h in m.h)
        assert [int(h[0]) for h in m.h[: m.n - 1]] == list(range(m.k - 1, m.k - m.n, -1))
    elif isinstance(m, StatusMessage):
        assert isinstance(m.id, str) and (m.parent is None or isinstance(m.parent, str))
        assert isinstance(m.state, str) and len(m.state) <= 16
        assert _plain_int(m.k) and _bounded_float(m.t)
        assert all(isinstance(n, str) and type(v) is float and math.isfinite(v) and abs(v) <= msg.MAX_COUNT
                   for n, v in m.counters.items())
    elif isinstance(m, ClockMessage):
        assert m.mode in ("realtime", "lockstep")
        assert type(m.epoch) is float and _bounded_float(m.speed) and m.speed > 0
        assert _plain_int(m.k) and -1 <= m.k <= 1 << 40
        assert m.paused_at is None or _bounded_float(m.paused_at)
        assert type(m.stop) is bool
    elif isinstance(m, ProgressMessage):
        assert isinstance(m.id, str) and 0 < len(m.id) <= MAX_ID
        assert _plain_int(m.k) and 0 <= m.k <= 1 << 40
    elif isinstance(m, ControlMessage):
        assert m.command in CONTROL_COMMANDS and isinstance(m.sender, str) and len(m.sender) <= 64
        assert isinstance(m.args, dict) and all(isinstance(k, str) for k in m.args)
    else:
        raise AssertionError(f"not a message: {m!r}")


def check(decoder: str, payload: bytes) -> Any:
    """Decode with no exception escaping; the result is a sane message of the right class or a Rejected."""
    fn, cls = DECODERS[decoder]
    result = fn(payload)
    if isinstance(result, Rejected):
        assert result.reason in REASONS, result
        assert isinstance(result.detail, str) and len(result.detail) <= 200, result
    else:
        assert type(result) is cls, result
        check_message(result)
    return result


def check_all(payload: bytes) -> None:
    for name in DECODERS:
        check(name, payload)


# --- strategies ---------------------------------------------------------------------------------------

ok_float = st.floats(min_value=-MAX_ABS, max_value=MAX_ABS, allow_nan=False, allow_infinity=False)
any_finite = st.floats(allow_nan=False, allow_infinity=False)
short_text = st.text(max_size=16)
robot_id = st.text(min_size=1, max_size=MAX_ID)
vec3 = st.tuples(ok_float, ok_float, ok_float)

poses = st.builds(
    PoseMessage,
    id=robot_id,
    k=st.integers(0, 1 << 40),
    t=ok_float,
    w=any_finite,
    q=vec3,
    u=st.tuples(ok_float, ok_float),
    e=vec3,
    g=vec3,
    o=st.none() | vec3,
    braking=st.booleans(),
)
statuses = st.builds(
    StatusMessage,
    id=robot_id,
    parent=st.none() | robot_id,
    state=short_text,
    k=st.integers(-(1 << 63), (1 << 63) - 1),
    t=ok_float,
    counters=st.dictionaries(short_text, ok_float, max_size=16),
)
clocks = st.builds(
    ClockMessage,
    mode=st.sampled_from(["realtime", "lockstep"]),
    epoch=any_finite,
    speed=st.floats(min_value=1e-6, max_value=MAX_ABS),
    k=st.integers(-1, 1 << 40),
    paused_at=st.none() | ok_float,
    stop=st.booleans(),
)
arg_scalar = st.none() | st.booleans() | st.integers(-(1 << 63), (1 << 63) - 1) | any_finite | short_text
controls = st.builds(
    ControlMessage,
    command=st.sampled_from(CONTROL_COMMANDS),
    sender=st.text(max_size=64),
    args=st.dictionaries(short_text, arg_scalar | st.lists(arg_scalar, max_size=4), max_size=8),
)
progresses = st.builds(ProgressMessage, id=robot_id, k=st.integers(0, 1 << 40))
VALID = {"pose": poses, "status": statuses, "clock": clocks, "control": controls, "progress": progresses}
ANY_VALID = st.one_of(*VALID.values())

# Numbers chosen to break checks: non-finite, huge, just past the bounds, and the ends of msgpack's integers.
BAD_NUMBERS = [
    math.nan,
    -math.nan,
    math.inf,
    -math.inf,
    1e308,
    -1e308,
    MAX_ABS * (1 + 1e-12),
    -MAX_ABS - 1,
    (1 << 64) - 1,
    -(1 << 63),
    (1 << 40) + 1,
    -2,
    5e-324,
    0.0,
    -0.0,
    True,
]
bad_number = st.sampled_from(BAD_NUMBERS) | st.floats() | st.integers(-(1 << 63), (1 << 64) - 1)

# Any msgpack value, keys included: non-string keys, nesting, bins, floats of every kind.
msgpack_keys = st.none() | st.booleans() | st.integers(-(1 << 63), (1 << 64) - 1) | st.floats() | st.text(max_size=8)
msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(1 << 63), (1 << 64) - 1)
    | st.floats()
    | st.text(max_size=20)
    | st.binary(max_size=8),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(msgpack_keys, inner, max_size=5),
    max_leaves=25,
)


def pack(obj: Any) -> bytes:
    out: bytes = msgpack.packb(obj, use_bin_type=True, strict_types=False)
    return out


def decoder_of(m: Any) -> str:
    return {PoseMessage: "pose", StatusMessage: "status", ClockMessage: "clock", ControlMessage: "control",
            ProgressMessage: "progress"}[type(m)]


def fields_of(m: Any) -> dict[str, Any]:
    out: dict[str, Any] = msgpack.unpackb(m.encode(), raw=False)
    return out


def numeric_paths(obj: dict[str, Any]) -> list[tuple[Any, ...]]:
    """Paths (key, [index]) of every number in a decoded-to-dict message, except the schema version."""
    paths: list[tuple[Any, ...]] = []
    for key, v in obj.items():
        if key == "v":
            continue
        if isinstance(v, bool):
            continue
        if isinstance(v, int | float):
            paths.append((key,))
        elif isinstance(v, list):
            paths += [(key, i) for i, x in enumerate(v) if isinstance(x, int | float) and not isinstance(x, bool)]
        elif isinstance(v, dict):
            paths += [(key, n) for n, x in v.items() if isinstance(x, int | float) and not isinstance(x, bool)]
    return paths


def set_path(obj: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    if len(path) == 1:
        obj[path[0]] = value
    else:
        obj[path[0]][path[1]] = value


def nest(value: Any, depth: int) -> Any:
    for _ in range(depth):
        value = [value]
    return value


# --- properties ---------------------------------------------------------------------------------------


@FUZZ
@given(st.binary(max_size=MAX_PAYLOAD + 64))
def test_random_bytes(payload: bytes) -> None:
    check_all(payload)


@FUZZ
@given(ANY_VALID)
def test_valid_messages_round_trip(m: Any) -> None:
    name = decoder_of(m)
    payload = m.encode()
    assert len(payload) <= MAX_PAYLOAD
    assert check(name, payload) == m
    if name in ("pose", "status", "progress"):  # on its own key: accepted; on another robot's key: spoofed
        fn = {"pose": msg.decode_pose, "status": msg.decode_status, "progress": msg.decode_progress}[name]
        assert fn(payload, key_robot=m.id) == m
        spoofed = fn(payload, key_robot=m.id + "x")
        assert isinstance(spoofed, Rejected) and spoofed.reason == "spoofed_id"


@FUZZ
@given(ANY_VALID, st.data())
def test_mutated_valid_encodings(m: Any, data: st.DataObject) -> None:
    payload = bytearray(m.encode())
    n = len(payload)
    kind = data.draw(st.sampled_from(["flip", "truncate", "append", "splice"]))
    if kind == "flip":
        for pos in data.draw(st.lists(st.integers(0, n * 8 - 1), min_size=1, max_size=8)):
            payload[pos // 8] ^= 1 << (pos % 8)
    elif kind == "truncate":
        payload = payload[: data.draw(st.integers(0, n - 1))]
    elif kind == "append":
        payload += data.draw(st.binary(min_size=1, max_size=64))
    else:
        i = data.draw(st.integers(0, n))
        j = data.draw(st.integers(i, n))
        payload[i:j] = data.draw(st.binary(max_size=16))
    check_all(bytes(payload))


@FUZZ
@given(ANY_VALID, st.data())
def test_wrong_types_in_every_field(m: Any, data: st.DataObject) -> None:
    obj = fields_of(m)
    key = data.draw(st.sampled_from(sorted(obj)))
    obj[key] = data.draw(msgpack_values)
    check_all(pack(obj))


@FUZZ
@given(ANY_VALID, st.data())
def test_bad_numbers_in_every_numeric_field(m: Any, data: st.DataObject) -> None:
    obj = fields_of(m)
    paths = numeric_paths(obj)
    assume(paths)
    path = data.draw(st.sampled_from(paths))
    value = data.draw(bad_number)
    set_path(obj, path, value)
    result = check(decoder_of(m), pack(obj))
    if isinstance(value, float) and not math.isfinite(value):
        assert isinstance(result, Rejected), (path, value, result)


@pytest.mark.parametrize("field", ["t", "w", "q", "u", "e", "g", "o"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_pose_non_finite_rejected(field: str, bad: float) -> None:
    obj = fields_of(PoseMessage("s1", 3, 0.3, 1.7e9, (1, 2, 3), (1, 0), (0, 0, 0), (1, 2, 3), (0, 0, 0)))
    obj[field] = bad if field in ("t", "w") else [bad, *obj[field][1:]]
    result = check("pose", pack(obj))
    assert isinstance(result, Rejected) and result.reason == "not_finite"


@FUZZ
@given(ANY_VALID, st.dictionaries(msgpack_keys, msgpack_values, min_size=1, max_size=5))
def test_extra_fields_and_non_string_keys(m: Any, extra: dict[Any, Any]) -> None:
    obj: dict[Any, Any] = fields_of(m)
    for k, v in extra.items():
        if k not in obj:
            obj[k] = v
    result = check(decoder_of(m), pack(obj))
    if any(not isinstance(k, str | bytes) for k in obj):
        assert isinstance(result, Rejected) and result.reason == "malformed"  # msgpack refuses such map keys


@FUZZ
@given(msgpack_values)
def test_any_msgpack_value(value: Any) -> None:
    check_all(pack(value))
    check_all(pack({"v": 1, "x": value}))


@FUZZ
@given(
    st.sampled_from(sorted(VALID)),
    st.dictionaries(
        st.sampled_from(["v", "id", "k", "t", "w", "q", "u", "e", "g", "o", "b", "parent", "state", "c"])
        | st.sampled_from(["mode", "epoch", "speed", "paused_at", "stop", "cmd", "from", "args"]),
        msgpack_values,
        max_size=12,
    ),
)
def test_maps_of_the_right_keys_with_random_values(name: str, obj: dict[str, Any]) -> None:
    obj["v"] = 1
    check(name, pack(obj))


def deep_payload(field: str, depth: int) -> bytes:
    """A message map whose ``field`` holds ``depth`` nested lists (built by hand: packb stops at 512 levels)."""
    base: dict[str, Any] = {"v": 1, "id": "s1", "k": 1, "t": 0.0, "mode": "lockstep", "cmd": "pause", "c": {}}
    base.pop(field, None)
    out = bytes([0x80 | (len(base) + 1)]) + b"".join(pack(k) + pack(v) for k, v in base.items())
    nested = b"\x91" * depth + b"\x90"
    return out + pack(field) + (b"\x81" + pack("a") + nested if field == "args" else nested)


@pytest.mark.parametrize("depth", [1, 10, 100, 500, 900, 990, 999, 1000, 1010, 1020, 1022, 1023, 1024, 2000])
@pytest.mark.parametrize("field", ["v", "id", "k", "t", "q", "c", "mode", "cmd", "args", "stop", "x"])
def test_deeply_nested_values(depth: int, field: str) -> None:
    # ~1000-1022 levels: msgpack still decodes it (its own limit is 1024), but repr() or a recursive walk of
    # the value would raise RecursionError.
    check_all(deep_payload(field, depth))


@FUZZ
@given(ANY_VALID, st.integers(MAX_PAYLOAD + 1, 4 * MAX_PAYLOAD))
def test_oversized_payloads(m: Any, size: int) -> None:
    obj = fields_of(m)
    base = len(pack(obj))
    obj["pad"] = "x" * max(0, size - base)
    payload = pack(obj)
    assume(len(payload) > MAX_PAYLOAD)
    result = check(decoder_of(m), payload)
    assert isinstance(result, Rejected) and result.reason == "oversized"


@pytest.mark.parametrize("payload", [b"", b"\xc0", b"\x90", b"\x80", b"\xc1", b"\xff" * 10, b"\x81\xa1v\x01"])
def test_small_edge_payloads(payload: bytes) -> None:
    check_all(payload)


def test_version_and_bool_tricks() -> None:
    good = fields_of(ClockMessage("realtime", epoch=1.7e9))
    for v in (True, 2, 0, -1, 1.5, "1", None, [1], math.nan):
        result = check("clock", pack({**good, "v": v}))
        assert isinstance(result, Rejected) and result.reason == "version", (v, result)
    for k in (True, False):  # a bool is not a tick number
        assert isinstance(check("clock", pack({**good, "k": k})), Rejected)


def test_control_args_must_be_plain() -> None:
    base = {"v": 1, "cmd": "reset", "from": "dashboard"}
    ok = check("control", pack({**base, "args": {"seed": 3, "speed": 0.5, "name": "x", "ids": ["m", "s1"], "n": None}}))
    assert isinstance(ok, ControlMessage) and ok.args["ids"] == ["m", "s1"]
    for args in ({"x": math.nan}, {"x": [1.0, math.inf]}, {"x": {"y": 1}}, {"x": [[1]]}, {1: 2}, [1], "a"):
        result = check("control", pack({**base, "args": args}))
        assert isinstance(result, Rejected), (args, result)


def _pose(braking: bool = False) -> PoseMessage:
    return PoseMessage("s1", 3, 0.03, 1.7e9, (1, 2, 3), (1, 0), (0, 0, 0), (1, 2, 3), None,
                       ((2, 0.02, 1.0, 2.0, 3.0, 1.0, 0.0),), braking=braking)


@pytest.mark.parametrize("braking", [True, False])
def test_pose_braking_flag_round_trips(braking: bool) -> None:
    m = _pose(braking)
    assert fields_of(m)["b"] is braking
    decoded = check("pose", m.encode())
    assert decoded == m and decoded.braking is braking


def test_pose_without_braking_flag_is_not_braking() -> None:
    # Schema v1 before the flag: senders that never write it are decoded as not braking, nothing refused.
    obj = fields_of(_pose(True))
    del obj["b"]
    decoded = check("pose", pack(obj))
    assert isinstance(decoded, PoseMessage) and decoded.braking is False
    assert decoded == _pose(False)


@pytest.mark.parametrize("bad", [1, 0, 1.0, 0.0, "true", None, [True], {"b": True}])
def test_pose_braking_flag_must_be_a_bool(bad: Any) -> None:
    obj = fields_of(_pose())
    obj["b"] = bad
    result = check("pose", pack(obj))
    assert result == Rejected("type", "b"), (bad, result)


@pytest.mark.parametrize("braking", [True, False])
def test_repeated_samples_carry_the_flag_of_their_message(braking: bool) -> None:
    (old,) = msg.history_samples(_pose(braking))
    assert old.k == 2 and old.braking is braking


# --- lockstep batches: one message for up to BATCH_MAX ticks, taken apart by batch_ticks -----------------


def _sample(k: int) -> tuple[float, ...]:
    """The sample of tick k a robot keeps for its history: (k, t, x, y, theta, v, omega, b); braking every 3rd."""
    return (k, k * 0.01, 0.1 * k, -0.2 * k, 0.01 * k, 0.5, 0.1 * (k % 5), 1.0 if k % 3 == 0 else 0.0)


def _tick_message(k: int, first: int = 0) -> PoseMessage:
    """What a robot that ran ticks first..k sends at tick k in real time: its previous 8 samples as history."""
    s = _sample(k)
    return PoseMessage("s1", k, s[1], 1.7e9, (s[2], s[3], s[4]), (s[5], s[6]), (0.0,) * 3, (0.0,) * 3,
                       h=tuple(_sample(j) for j in range(k - 1, max(first, k - msg.HISTORY_LEN) - 1, -1)),
                       braking=s[7] == 1.0)


def _batch(k: int, n: int, first: int = 0) -> PoseMessage:
    """The lockstep message for ticks k-n+1..k, as ``agents.node`` publishes it."""
    m = _tick_message(k, first)
    hist = tuple(_sample(j) for j in range(k - 1, max(first, k - msg.HISTORY_LEN - n + 1) - 1, -1))
    return PoseMessage(m.id, m.k, m.t, m.w, m.q, m.u, m.e, m.g, m.o, hist, m.braking, n)


@pytest.mark.parametrize(("k", "n", "first"), [(40, 9, 0), (40, 1, 0), (40, 5, 0), (4, 5, 0), (30, 5, 26)])
def test_a_batch_is_the_messages_of_its_ticks(k: int, n: int, first: int) -> None:
    decoded = check("pose@key", _batch(k, n, first).encode())
    assert isinstance(decoded, PoseMessage) and decoded.n == n
    ticks = msg.batch_ticks(decoded)
    assert [t.k for t in ticks] == list(range(k - n + 1, k + 1))
    for got in ticks:
        want = _tick_message(got.k, first)
        # e, g and o of the older ticks are not carried; everything a follower reads is each tick's own.
        assert (got.t, got.q, got.u, got.braking, got.h, got.w) == (want.t, want.q, want.u, want.braking, want.h,
                                                                   want.w), got.k
        assert [h.k for h in msg.history_samples(got)] == [h.k for h in msg.history_samples(want)]
    assert ticks[-1].n == 1 and ticks[-1].g == decoded.g


@pytest.mark.parametrize("count", [1, 8, 9, 10, 40])
def test_a_robots_past_travels_as_batches_of_its_samples(count: int) -> None:
    """What a re-attached grandchild takes from its new parent's past: the samples as the parent recorded them."""
    entries = [_sample(k) for k in range(100, 100 + count)]
    got = []
    for batch in msg.past_batches("s1", entries, 1.0):
        decoded = check("pose@key", batch.encode())
        assert isinstance(decoded, PoseMessage) and decoded.n <= msg.BATCH_MAX
        got += [(t.k, t.t, *t.q, *t.u, 1.0 if t.braking else 0.0) for t in msg.batch_ticks(decoded)]
    assert got == [tuple(float(v) if i else int(v) for i, v in enumerate(e)) for e in entries]


def test_a_message_without_n_publishes_one_tick() -> None:
    obj = fields_of(_tick_message(20))
    del obj["n"]
    decoded = check("pose", pack(obj))
    assert isinstance(decoded, PoseMessage) and decoded.n == 1 and msg.batch_ticks(decoded) == [decoded]


@pytest.mark.parametrize("bad", [0, msg.BATCH_MAX + 1, -1, True, 2.0, "3", None])
def test_batch_size_must_be_a_small_int(bad: Any) -> None:
    obj = fields_of(_batch(40, 3))
    obj["n"] = bad
    assert check("pose", pack(obj)) == Rejected("type", "n"), bad


def test_a_batch_must_hold_its_ticks_in_order_with_their_flags() -> None:
    def with_h(h: list[list[Any]], n: int = 3) -> Any:
        obj = fields_of(_batch(40, n))
        obj["h"] = h
        return check("pose", pack(obj))

    good = [list(x) for x in _batch(40, 3).h]
    assert with_h(good[:1]) == Rejected("type", "h")  # n = 3 needs at least ticks 39 and 38
    assert with_h(good[:1] + good[2:]) == Rejected("type", "h.k")  # tick 38 missing
    assert with_h([good[0][:7], *good[1:]]) == Rejected("type", "h.b")  # tick 39 without its flag
    assert with_h([[*good[0][:7], 2], *good[1:]]) == Rejected("type", "h.b")
    assert with_h(good + [good[-1]] * 20) == Rejected("type", "h")  # longer than HISTORY_LEN + n - 1
    assert isinstance(with_h(good[:2] + [x[:7] for x in good[2:]]), PoseMessage)  # older ones may lack b


# --- the one-pass pose check accepts exactly what the field-by-field checks accept ----------------------


@st.composite
def pose_fields_with_history(draw: st.DrawFn) -> dict[str, Any]:
    m = draw(poses)
    k = max(m.k, msg.HISTORY_LEN + msg.BATCH_MAX)
    n = draw(st.integers(1, msg.BATCH_MAX))
    entries = [(k - i, draw(ok_float), *draw(vec3), draw(ok_float), draw(ok_float), *((1.0,) if i < n else ()))
               for i in range(1, draw(st.integers(n - 1, msg.HISTORY_LEN + n - 1)) + 1)]
    obj = fields_of(PoseMessage(id=m.id, k=k, t=m.t, w=m.w, q=m.q, u=m.u, e=m.e, g=m.g, o=m.o, braking=m.braking,
                                h=tuple(entries), n=n))
    return obj


@FUZZ
@given(pose_fields_with_history(), st.data())
def test_the_one_pass_pose_check_agrees_with_the_field_by_field_checks(
    obj: dict[str, Any], data: st.DataObject
) -> None:
    kind = data.draw(st.sampled_from(["none", "field", "number", "entry", "drop"]))
    if kind == "field":
        obj[data.draw(st.sampled_from(sorted(obj)))] = data.draw(msgpack_values)
    elif kind == "number":
        paths = numeric_paths(obj) + [("h", i, j) for i, e in enumerate(obj.get("h", [])) for j in range(len(e))]
        path = data.draw(st.sampled_from(paths))
        value = data.draw(bad_number | msgpack_values)
        if len(path) == 3:
            obj["h"][path[1]][path[2]] = value
        else:
            set_path(obj, path, value)
    elif kind == "entry" and obj.get("h"):
        obj["h"][data.draw(st.integers(0, len(obj["h"]) - 1))] = data.draw(msgpack_values)
    elif kind == "drop":
        del obj[data.draw(st.sampled_from(sorted(obj)))]
    unpacked = msgpack.unpackb(pack(obj), raw=False, strict_map_key=False)
    key = data.draw(st.none() | st.just(obj.get("id")) | robot_id)
    key = key if isinstance(key, str) else None
    checked = msg._checked_pose(unpacked, key)
    one_pass = msg._pose_in_one_pass(unpacked, key)
    if isinstance(checked, PoseMessage):
        assert one_pass == checked
    else:
        assert one_pass is None, (checked, one_pass)
    if kind == "none" and key in (None, obj["id"]):
        assert isinstance(checked, PoseMessage)  # the unmutated message is valid: the one pass takes it


@FUZZ
@given(pose_fields_with_history(), st.data())
def test_the_newest_sample_alone_is_the_message_checked_without_its_history(
    obj: dict[str, Any], data: st.DataObject
) -> None:
    """``newest_only`` (the dashboard's decode) checks every field but ``h`` and ``n`` as the full decode does."""
    kind = data.draw(st.sampled_from(["none", "field", "number", "drop"]))
    if kind == "field":
        obj[data.draw(st.sampled_from(sorted(obj)))] = data.draw(msgpack_values)
    elif kind == "number":
        set_path(obj, data.draw(st.sampled_from(numeric_paths(obj))), data.draw(bad_number | msgpack_values))
    elif kind == "drop":
        del obj[data.draw(st.sampled_from(sorted(obj)))]
    key = obj.get("id") if data.draw(st.booleans()) and isinstance(obj.get("id"), str) else None
    newest, full = msg.decode_pose(pack(obj), key, newest_only=True), msg.decode_pose(pack(obj), key)
    if isinstance(msg._unpack(pack(obj)), Rejected):  # not msgpack we take (bytes, say): refused whole, h included
        assert newest == full
    else:
        assert newest == msg.decode_pose(pack({**obj, "h": [], "n": 1}), key)
    if isinstance(full, PoseMessage):
        assert newest == replace(full, h=(), n=1)
    if kind == "none":
        assert isinstance(full, PoseMessage) and isinstance(newest, PoseMessage)


def test_a_robot_past_tick_a_million_keeps_its_history() -> None:
    """Ticks in the history are bounded by the message's own tick, not by MAX_ABS: 10^6 ticks is 2.8 h at 100 Hz,
    and a robot's every message was rejected from then on."""
    k = 2_000_000
    m = PoseMessage(id="m", k=k, t=k * 0.01, w=1.0, q=(0.0, 0.0, 0.0), u=(0.0, 0.0), e=(0.0, 0.0, 0.0),
                    g=(0.0, 0.0, 0.0), h=tuple((k - i, (k - i) * 0.01, 0.0, 0.0, 0.0, 0.0, 0.0) for i in range(1, 9)))
    assert msg.decode_pose(m.encode()) == m
    mixed = replace(m, h=((k - 1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0), *m.h[1:]), n=2)  # entries of 8 and 7
    assert msg.decode_pose(mixed.encode()) == mixed
    ahead = replace(m, h=((k, *m.h[0][1:]),))
    assert msg.decode_pose(ahead.encode()) == Rejected("type", "h.k")  # a tick not before the message's own


def test_status_counters_past_a_million_decode() -> None:
    """A status counter grows with the run (ticks: 10^6 after 2.8 h at 100 Hz); bounded by MAX_COUNT, not MAX_ABS."""
    m = StatusMessage(id="m", parent=None, state="ok", k=1_200_000, t=12000.0,
                      counters={"ticks": 1_200_001.0, "delivered": 1_199_000.0})
    assert msg.decode_status(m.encode()) == m
    too_big = replace(m, counters={"ticks": msg.MAX_COUNT * 2})
    assert msg.decode_status(too_big.encode()) == Rejected("type", "c")


@pytest.mark.parametrize(
    ("change", "reason", "detail"),
    [
        (lambda o: o.pop("g"), "type", "g: expected 3 numbers, got nothing"),
        (lambda o: o.__setitem__("u", [1.0, 2.0, 3.0]), "type", "u: expected 2 numbers, got 3 items"),
        (lambda o: o.__setitem__("q", "here"), "type", "q: expected 3 numbers, got str"),
        (lambda o: o["h"].__setitem__(1, o["h"][1][:6]), "type", "h[1]: expected 7 or 8 numbers, got 6"),
        (lambda o: o["h"][1].__setitem__(3, math.nan), "not_finite", "h[1]"),
        (lambda o: o["h"].__setitem__(0, 5), "type", "h[0]: expected a list, got int"),
    ],
)
def test_a_refused_pose_names_the_field_at_fault(change: Any, reason: str, detail: str) -> None:
    obj = fields_of(PoseMessage("s1", 3, 0.03, 1.7e9, (1, 2, 3), (1, 0), (0, 0, 0), (1, 2, 3),
                                h=((2, 0.02, 0, 0, 0, 0, 0), (1, 0.01, 0, 0, 0, 0, 0))))
    change(obj)
    assert check("pose", pack(obj)) == Rejected(reason, detail)


@pytest.mark.parametrize(("field", "value"), [("state", 3), ("k", "7"), ("t", math.nan)])
def test_a_refused_status_names_the_field_at_fault(field: str, value: Any) -> None:
    obj = {"v": 1, "id": "s1", "parent": "m", "state": "ok", "k": 7, "t": 0.07, "c": {}}
    obj[field] = value
    assert check("status", pack(obj)) == Rejected("type", field)


def test_a_clock_message_carries_its_run_and_refuses_a_malformed_one() -> None:
    """dt, ticks and the formation's fingerprint: optional (absent, nothing is checked), and checked when given."""
    full = ClockMessage(mode="realtime", epoch=1.0, dt=0.01, ticks=3000, formation="0123456789abcdef")
    assert msg.decode_clock(full.encode()) == full
    bare = ClockMessage(mode="lockstep", k=4)
    assert msg.decode_clock(bare.encode()) == bare and "dt" not in msgpack.unpackb(bare.encode())
    for key, bad in (("dt", 0.0), ("dt", "0.01"), ("dt", float("nan")), ("ticks", 0), ("ticks", 1.5),
                     ("ticks", True), ("formation", ""), ("formation", 7), ("formation", "x" * 65)):
        obj = msgpack.unpackb(full.encode())
        obj[key] = bad
        assert msg.decode_clock(msgpack.packb(obj)) == Rejected("type", key), (key, bad)


def test_a_clock_of_another_run_is_refused_by_the_guard() -> None:
    from agents.guard import ClockGuard

    g = ClockGuard("realtime", ticks=3000, dt=0.01, formation="aaaa")
    ok = ClockMessage(mode="realtime", epoch=1e9, dt=0.01, ticks=3000, formation="aaaa")
    assert g.run_mismatch(ok) is None and g.run_mismatch(replace(ok, dt=None, ticks=None, formation=None)) is None
    assert g.run_mismatch(replace(ok, dt=0.02)) == "the swarm's dt is 0.02 s, this robot's 0.01 s"
    assert g.run_mismatch(replace(ok, ticks=1200)) == "the swarm's run is 1200 ticks (12 s), this robot's 3000 (30 s)"
    assert g.run_mismatch(replace(ok, formation="bbbb")) is not None
    assert ClockGuard("realtime", ticks=3000, dt=0.01).run_mismatch(replace(ok, formation="bbbb")) is None
    assert g.check(replace(ok, ticks=1200), -1, now=1e9) == Rejected(
        "run", "the swarm's run is 1200 ticks (12 s), this robot's 3000 (30 s)")
