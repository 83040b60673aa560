"""Fault injection on the parent -> child links: delay, jitter, loss (independent or bursty), duplicates,
reordering and blackouts, applied by the receiving agent to the parent's pose samples.

Pure and deterministic: no clocks, no sockets.  The caller passes the time in (simulated seconds in a
lockstep run, swarm seconds derived from the wall clock in real time); ``sent_at`` (the parent's
timestamp t_j of the sample) and ``now`` must be on the same clock.

A fault is written ``LINK:item=value,...`` on the command line (``parse_fault``) or as a ``[[fault]]``
table in a scenario (``fault_from_table``)::

    m->s1:delay=0.5,jitter=0.05,drop=0.2,burst=0.3,blackout=20-25,seed=7
    *:drop=0.3

``LINK`` is ``PARENT->CHILD`` or ``*`` (every link).

What a ``LinkShaper`` does with one sample offered at ``now`` (sent at ``sent_at``):

1. blackout (a, b): a sample with a <= sent_at < b is lost;
2. loss: ``burst == 0``: lost with probability ``drop``, independently of every other sample.
   ``burst > 0``: Gilbert-Elliott (the "simple Gilbert" form: every sample sent in the bad state is lost,
   none in the good state), see below;
3. duplication: with probability ``duplicate`` the sample is delivered twice, each copy with its own
   jitter and reorder draw;
4. each copy is delivered at ``max(now, now + delay + jitter * z)``, z ~ N(0, 1), plus, with probability
   ``reorder``, a hold of ``(1 + 2 U) * gap`` (U ~ U(0, 1), ``gap`` the last positive interval between
   consecutive ``sent_at``: the parent's dt) so that it arrives after the one or two samples sent after
   it.  The first sample (no gap known yet) cannot be held back.

Gilbert-Elliott parameterisation.  The link's state is a two-state continuous-time Markov chain, good
(G) -> bad (B) at rate lambda, B -> G at rate mu, with

    mu = 1 / burst,     lambda = mu * drop / (1 - drop),     s = lambda + mu = 1 / (burst * (1 - drop)),

so the stationary probability of B, the long-run loss rate, is exactly ``drop`` and a bad period lasts
``burst`` seconds on average.  The chain is sampled at the sample times ``sent_at``; over the interval
h = sent_at - previous sent_at (0 if the sample is not newer) the exact transition probabilities are

    P(B | B) = drop + (1 - drop) * exp(-s h),     P(B | G) = drop * (1 - exp(-s h)),

and the first sample is B with probability ``drop`` (the stationary law).  Because the transitions are
exact for any h, the loss rate is ``drop`` whatever the sampling (regular ticks or jittered arrivals).
A run of lost samples at a regular interval h lasts h / ((1 - drop) (1 - exp(-s h))) = burst + O(h)
seconds on average (0.306 s for burst = 0.3, drop = 0.2, h = 0.01).

Randomness: one numpy Generator per shaper, seeded from (seed, link name), so that different links differ
and runs repeat exactly.  Every offer consumes the same fixed number of random draws whatever the spec
(common random numbers): changing the delay does not change which samples are lost.

Combining several specs on one link (``link_spec``): a specific ``PARENT->CHILD`` spec overrides the
``*`` specs field by field: only the fields it gives (``FaultSpec.given``) replace the ``*`` values;
``m->s1:drop=0`` exempts m->s1 from a ``*:drop=0.3``.  Among specs of the same kind the later wins.
"""

from __future__ import annotations

import hashlib
import heapq
import math
import re
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace
from functools import cached_property
from typing import Any, Generic, TypeVar

import numpy as np

T = TypeVar("T")

FAULT_FIELDS = ("delay", "jitter", "drop", "burst", "duplicate", "reorder", "blackout", "seed")
"""The fault items, in the order ``format_fault`` writes them."""

_PROBABILITIES = ("drop", "duplicate", "reorder")
_SECONDS = ("delay", "jitter", "burst")
_BLOCK = 64  # random rows drawn at once
_NUMBER = r"(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_BLACKOUT_TEXT = re.compile(rf"^\s*({_NUMBER})\s*-\s*({_NUMBER})\s*$")


class FaultError(ValueError):
    """A fault that cannot be applied; the message is one line naming the item or key at fault."""


def link_name(parent: str, child: str) -> str:
    return f"{parent}->{child}"


def split_link(link: str) -> tuple[str, str] | None:
    """("PARENT", "CHILD") of "PARENT->CHILD", None for "*"; raises FaultError for anything else."""
    if link == "*":
        return None
    parent, sep, child = link.partition("->")
    if not sep or not parent or not child or "->" in child or "*" in link or any(c.isspace() for c in link):
        raise FaultError(f'"{link}" is not a link: expected "PARENT->CHILD" or "*"')
    return parent, child


def _check_seconds(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise FaultError(f"{name}: expected a number of seconds, got {v!r}")
    if not math.isfinite(v) or v < 0:
        raise FaultError(f"{name}: must be a finite number >= 0, got {v!r}")
    return float(v)


def _check_probability(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise FaultError(f"{name}: expected a probability, got {v!r}")
    if not 0.0 <= v <= 1.0:  # also refuses nan
        raise FaultError(f"{name}: must be between 0 and 1, got {v!r}")
    return float(v)


def _check_seed(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise FaultError(f"{name}: expected an integer, got {v!r}")
    if v < 0:
        raise FaultError(f"{name}: must be >= 0, got {v!r}")
    return v


def _check_blackout(name: str, v: Any) -> tuple[float, float] | None:
    if v is None:
        return None
    if not isinstance(v, tuple | list) or len(v) != 2:
        raise FaultError(f"{name}: expected [start, end] in seconds, got {v!r}")
    a = _check_seconds(f"{name}[0]", v[0])
    b = _check_seconds(f"{name}[1]", v[1])
    if not a < b:
        raise FaultError(f"{name}: the start must be before the end, got [{a:g}, {b:g}]")
    return (a, b)


@dataclass(frozen=True)
class FaultSpec:
    """The faults of one link (``PARENT->CHILD``) or of every link (``*``).

    delay, jitter: s (>= 0); drop: long-run loss probability; burst: mean bad-state duration in s
    (0: independent losses); duplicate, reorder: probabilities per sample; blackout: (a, b) s, the samples
    sent in [a, b) are lost; seed: of the link's random stream.

    ``given`` names the fields this spec sets when it is combined with others (``link_spec``).  Left at
    None it becomes the fields that differ from their defaults; ``parse_fault`` and ``fault_from_table``
    record the items written, so an explicit ``drop=0`` overrides a ``*`` drop.  Any field that differs
    from its default always counts as given.  Invalid values raise FaultError naming the field.
    """

    link: str = "*"
    delay: float = 0.0
    jitter: float = 0.0
    drop: float = 0.0
    burst: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    blackout: tuple[float, float] | None = None
    seed: int = 0
    given: frozenset[str] | None = field(default=None)

    def __post_init__(self) -> None:
        split_link(self.link)
        for name in _SECONDS:
            object.__setattr__(self, name, _check_seconds(name, getattr(self, name)))
        for name in _PROBABILITIES:
            object.__setattr__(self, name, _check_probability(name, getattr(self, name)))
        object.__setattr__(self, "blackout", _check_blackout("blackout", self.blackout))
        _check_seed("seed", self.seed)
        given = set(self.given or ())
        unknown = given - set(FAULT_FIELDS)
        if unknown:
            raise FaultError(f"given: not fault fields: {', '.join(sorted(unknown))}")
        given |= {n for n in FAULT_FIELDS if getattr(self, n) != _DEFAULTS[n]}
        object.__setattr__(self, "given", frozenset(given))

    @cached_property
    def active(self) -> bool:
        """Whether this spec changes anything on its link (asked for every sample a robot takes; the spec is
        frozen, so computed once)."""
        return any(getattr(self, n) != _DEFAULTS[n] for n in FAULT_FIELDS if n != "seed")

    @property
    def fields_given(self) -> frozenset[str]:
        return self.given or frozenset()


_DEFAULTS: dict[str, Any] = {f.name: f.default for f in fields(FaultSpec) if f.name in FAULT_FIELDS}


def _parse_value(name: str, raw: str) -> Any:
    if name == "seed":
        try:
            return int(raw)
        except ValueError:
            raise FaultError(f"expected an integer, got {raw!r}") from None
    if name == "blackout":
        if raw.lower() == "none":
            return None
        m = _BLACKOUT_TEXT.match(raw)
        if not m:
            raise FaultError(f"expected START-END in seconds (e.g. 20-25), got {raw!r}")
        return (float(m.group(1)), float(m.group(2)))
    try:
        return float(raw)
    except ValueError:
        raise FaultError(f"expected a number, got {raw!r}") from None


def parse_fault(text: str) -> FaultSpec:
    """A fault from its command-line form ``LINK:item=value,...``; raises FaultError (a ValueError) whose
    one-line message names the bad item, e.g. ``fault "m->s1:drop=2": drop=2: must be between 0 and 1``."""
    where = f'fault "{text}"'
    link, sep, items = text.strip().rpartition(":")
    if not sep:
        raise FaultError(f'{where}: expected LINK:item=value,... (LINK is "PARENT->CHILD" or "*")')
    link = link.strip()
    try:
        split_link(link)
    except FaultError as exc:
        raise FaultError(f"{where}: {exc}") from None
    values: dict[str, Any] = {}
    parts = [p.strip() for p in items.split(",")]
    if parts == [""]:
        raise FaultError(f"{where}: no items (known: {', '.join(FAULT_FIELDS)})")
    for item in parts:
        name, eq, raw = (s.strip() for s in item.partition("="))
        if not eq or not name:
            raise FaultError(f'{where}: "{item}": expected item=value')
        if name not in FAULT_FIELDS:
            raise FaultError(f'{where}: "{item}": unknown item (known: {", ".join(FAULT_FIELDS)})')
        if name in values:
            raise FaultError(f'{where}: "{item}": {name} given twice')
        try:
            values[name] = _parse_value(name, raw)
            _check_one(name, values[name])
        except FaultError as exc:
            raise FaultError(f'{where}: "{item}": {str(exc).removeprefix(f"{name}: ")}') from None
    return FaultSpec(link=link, given=frozenset(values), **values)


def _check_one(name: str, v: Any) -> Any:
    if name in _SECONDS:
        return _check_seconds(name, v)
    if name in _PROBABILITIES:
        return _check_probability(name, v)
    if name == "blackout":
        return _check_blackout(name, v)
    return _check_seed(name, v)


def fault_from_table(table: Mapping[str, Any], key_prefix: str) -> FaultSpec:
    """A fault from a decoded ``[[fault]]`` TOML table; raises FaultError naming ``{key_prefix}.{key}``.

    Keys: link (required), delay, jitter, drop, burst, duplicate, reorder, blackout = [a, b], seed.
    Only the link's syntax is checked here; whether it is a link of the formation is the scenario's check.
    """
    if not isinstance(table, Mapping):
        raise FaultError(f"{key_prefix}: expected a table, got {table!r}")
    for k in table:
        if k != "link" and k not in FAULT_FIELDS:
            raise FaultError(f"{key_prefix}.{k}: unknown key (known: {', '.join(sorted(('link', *FAULT_FIELDS)))})")
    if "link" not in table:
        raise FaultError(f'{key_prefix}.link: missing: give "PARENT->CHILD" or "*"')
    link = table["link"]
    if not isinstance(link, str):
        raise FaultError(f'{key_prefix}.link: expected "PARENT->CHILD" or "*", got {link!r}')
    try:
        split_link(link)
    except FaultError as exc:
        raise FaultError(f"{key_prefix}.link: {exc}") from None
    values: dict[str, Any] = {}
    for name in FAULT_FIELDS:
        if name in table:
            try:
                values[name] = _check_one(name, table[name])
            except FaultError as exc:
                raise FaultError(f"{key_prefix}.{exc}") from None
    return FaultSpec(link=link, given=frozenset(values), **values)


def format_fault(spec: FaultSpec) -> str:
    """The command-line form of a spec (its given items), the inverse of ``parse_fault``."""
    items = []
    for name in FAULT_FIELDS:
        if name not in spec.fields_given:
            continue
        v = getattr(spec, name)
        if name == "blackout":
            items.append("blackout=none" if v is None else f"blackout={v[0]!r}-{v[1]!r}")
        else:
            items.append(f"{name}={v!r}")
    return f"{spec.link}:{','.join(items)}"


def _merge(base: FaultSpec, over: FaultSpec) -> FaultSpec:
    given = over.fields_given
    return replace(base, given=base.fields_given | given, **{n: getattr(over, n) for n in given})


def link_spec(faults: Iterable[FaultSpec], parent: str, child: str) -> FaultSpec | None:
    """The one spec in force on PARENT->CHILD: the ``*`` specs, then the specific ones, each overriding the
    fields it gives; None when no spec names the link (or ``*``)."""
    name = link_name(parent, child)
    faults = list(faults)
    chosen = [f for f in faults if f.link == "*"] + [f for f in faults if f.link == name]
    if not chosen:
        return None
    out = FaultSpec(link=name)
    for f in chosen:
        out = _merge(out, f)
    return out


def shaper_for_link(faults: Iterable[FaultSpec], parent: str, child: str) -> LinkShaper[Any] | None:
    """A shaper for PARENT->CHILD from every spec that applies (``link_spec``); None if none does."""
    spec = link_spec(faults, parent, child)
    return None if spec is None else LinkShaper(spec, link_name(parent, child))


def _generator(seed: int, link: str) -> np.random.Generator:
    words = struct.unpack("<4I", hashlib.sha256(link.encode()).digest()[:16])
    return np.random.default_rng(np.random.SeedSequence([seed, *words]))


class LinkShaper(Generic[T]):
    """The faults of one link applied to the samples arriving on it: ``offer`` each sample as it arrives,
    take the ones due with ``due(now)``.  Held samples are kept in a heap by (delivery time, arrival
    order), so ``due`` returns them in delivery-time order, ties in the order offered."""

    def __init__(self, spec: FaultSpec, link: str | None = None) -> None:
        self.link = link if link is not None else spec.link
        self._heap: list[tuple[float, int, T]] = []
        self._seq = 0
        self._counts = dict.fromkeys(("offered", "dropped", "duplicated", "delayed", "reordered", "blackout"), 0)
        self._last_sent: float | None = None
        self._gap = 0.0
        self._bad: bool | None = None  # Gilbert-Elliott state; None: not started
        self._rows: list[tuple[list[float], list[float]]] = []
        self._row = 0
        self.spec = spec
        self._rng = _generator(spec.seed, self.link)

    # --- configuration ---------------------------------------------------------------------------------

    def configure(self, spec: FaultSpec) -> None:
        """Apply a new spec from now on; samples already held keep their delivery times.  The random stream
        goes on, unless the seed changes (then it restarts from the new seed).  The bursty-loss state goes
        on while burst > 0."""
        if spec.seed != self.spec.seed:
            self._rng = _generator(spec.seed, self.link)
            self._rows, self._row = [], 0
        if spec.burst == 0.0:
            self._bad = None
        self.spec = spec

    def clear(self) -> None:
        """No faults from now on (the seed is kept); samples already held are still delivered when due."""
        self.configure(FaultSpec(link=self.spec.link, seed=self.spec.seed))

    # --- samples --------------------------------------------------------------------------------------

    def _draws(self) -> tuple[list[float], list[float]]:
        if self._row >= len(self._rows):
            u = self._rng.random((_BLOCK, 6)).tolist()
            z = self._rng.standard_normal((_BLOCK, 2)).tolist()
            self._rows, self._row = list(zip(u, z, strict=True)), 0
        row = self._rows[self._row]
        self._row += 1
        return row

    def _lost(self, u: float, h: float) -> bool:
        s = self.spec
        if s.burst == 0.0:
            return u < s.drop
        if s.drop >= 1.0 or s.drop <= 0.0:
            self._bad = s.drop >= 1.0
            return self._bad
        if self._bad is None:
            p_bad = s.drop
        else:
            decay = math.exp(-h / (s.burst * (1.0 - s.drop)))
            p_bad = s.drop + (1.0 - s.drop) * decay if self._bad else s.drop * (1.0 - decay)
        self._bad = u < p_bad
        return self._bad

    def _schedule(self, payload: T, now: float, z: float, u_reorder: float, u_hold: float) -> None:
        s = self.spec
        at = max(now, now + s.delay + s.jitter * z)
        if u_reorder < s.reorder and self._gap > 0.0:
            at += (1.0 + 2.0 * u_hold) * self._gap
            self._counts["reordered"] += 1
        if at > now:
            self._counts["delayed"] += 1
        heapq.heappush(self._heap, (at, self._seq, payload))
        self._seq += 1

    def offer(self, payload: T, sent_at: float, now: float) -> None:
        """A sample sent at ``sent_at`` (the parent's timestamp) arriving at ``now``: lose it, or schedule
        its delivery (twice if duplicated)."""
        u, z = self._draws()
        self._counts["offered"] += 1
        if self._last_sent is None:
            h = 0.0
            self._last_sent = sent_at
        else:
            h = max(sent_at - self._last_sent, 0.0)
            if h > 0.0:
                self._gap = h
                self._last_sent = sent_at
        s = self.spec
        lost = self._lost(u[0], h)
        if s.blackout is not None and s.blackout[0] <= sent_at < s.blackout[1]:
            self._counts["blackout"] += 1
            lost = True
        if lost:
            self._counts["dropped"] += 1
            return
        self._schedule(payload, now, z[0], u[2], u[3])
        if u[1] < s.duplicate:
            self._counts["duplicated"] += 1
            self._schedule(payload, now, z[1], u[4], u[5])

    def due(self, now: float) -> list[T]:
        """The payloads whose delivery time is <= now, in delivery-time order (ties: the order offered)."""
        out: list[T] = []
        heap = self._heap
        while heap and heap[0][0] <= now:
            out.append(heapq.heappop(heap)[2])
        return out

    def pending(self) -> int:
        """Number of deliveries still held."""
        return len(self._heap)

    def next_due(self) -> float | None:
        """The earliest held delivery time, or None if nothing is held."""
        return self._heap[0][0] if self._heap else None

    def counters(self) -> dict[str, int]:
        """offered, dropped (blackout included), duplicated, delayed (deliveries scheduled after their
        arrival), reordered (held back), blackout (lost to the blackout)."""
        return dict(self._counts)
