"""Zenoh receive side of a robot: callbacks only queue raw bytes; all decoding happens at tick time.

Keeping the callbacks to an append means the Zenoh threads hold the GIL for microseconds, and a
malformed message can only ever be rejected by the validating decoder in the main thread.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any


class Wake:
    """A flag that Zenoh's callback threads set and one thread waits for and clears, as ``threading.Event``.

    Event.set runs Python code under a Condition (its lock, owner checks, a notify loop): on a processor just
    woken from sleep that cost a callback ~30 us, ahead of every sample.  Here the flag is an unlocked lock and
    setting it is one C-level release; any thread may release a plain lock.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._lock.acquire()  # locked: not set

    def set(self) -> None:
        if self._lock.locked():
            try:
                self._lock.release()
            except RuntimeError:  # another thread set it in between
                pass

    def clear(self) -> None:
        self._lock.acquire(blocking=False)

    def is_set(self) -> bool:
        return not self._lock.locked()

    def wait(self, timeout: float) -> bool:
        """Whether the flag is set, waiting up to ``timeout`` s for it (none if <= 0, as Event); it stays set."""
        if not self._lock.acquire(timeout=max(0.0, timeout)):
            return False
        try:
            self._lock.release()
        except RuntimeError:  # a setter released it while this thread held it: set either way
            pass
        return True


class Inbox:
    """Raw (payload, key, arrival wall time) triples from one or more subscriptions, drained per tick."""

    def __init__(self, maxlen: int = 20_000) -> None:
        self.items: deque[tuple[bytes, str, float]] = deque(maxlen=maxlen)
        self.maxlen = maxlen
        self.wake = Wake()
        self.errors = 0
        self.overflowed = 0  # items pushed out unread, the oldest first (a main thread stalled for minutes)

    def callback(self) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            try:
                if len(self.items) >= self.maxlen:
                    self.overflowed += 1
                self.items.append((sample.payload.to_bytes(), str(sample.key_expr), time.time()))
                self.wake.set()
            except Exception:  # an exception here would only be printed by Zenoh: count it instead
                self.errors += 1

        return on_sample

    def callback_liveliness(self) -> Callable[[Any], None]:
        """Liveliness samples as (b"put" | b"delete", key, arrival wall time): a token has no payload of its own."""
        import zenoh

        def on_sample(sample: Any) -> None:
            try:
                kind = b"delete" if sample.kind == zenoh.SampleKind.DELETE else b"put"
                if len(self.items) >= self.maxlen:
                    self.overflowed += 1
                self.items.append((kind, str(sample.key_expr), time.time()))
                self.wake.set()
            except Exception:
                self.errors += 1

        return on_sample

    def drain(self) -> list[tuple[bytes, str, float]]:
        self.wake.clear()  # before popping: an item that lands meanwhile sets it again
        out = []
        while self.items:
            out.append(self.items.popleft())
        return out

    def wait(self, timeout: float) -> bool:
        return self.wake.wait(timeout)
