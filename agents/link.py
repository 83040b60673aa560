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


class Inbox:
    """Raw (payload, key, arrival wall time) triples from one or more subscriptions, drained per tick."""

    def __init__(self, maxlen: int = 20_000) -> None:
        self.items: deque[tuple[bytes, str, float]] = deque(maxlen=maxlen)
        self.wake = threading.Event()
        self.errors = 0

    def callback(self) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            try:
                self.items.append((sample.payload.to_bytes(), str(sample.key_expr), time.time()))
                self.wake.set()
            except Exception:  # an exception here would only be printed by Zenoh: count it instead
                self.errors += 1

        return on_sample

    def callback_liveliness(self) -> Callable[[Any], None]:
        """Liveliness samples as (b"", key, "put" | "delete")."""
        import zenoh

        def on_sample(sample: Any) -> None:
            try:
                kind = "delete" if sample.kind == zenoh.SampleKind.DELETE else "put"
                self.items.append((b"", str(sample.key_expr), kind))  # type: ignore[arg-type]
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
