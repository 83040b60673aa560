"""The receive side's wake-up flag and inbox (agents.link): Event semantics from callback threads."""

from __future__ import annotations

import threading
import time

from agents.link import Inbox, Wake


def test_wake_starts_clear_and_stays_set_until_cleared() -> None:
    w = Wake()
    assert not w.is_set()
    assert w.wait(0.01) is False
    w.set()
    w.set()  # setting a set flag is no error and changes nothing
    assert w.is_set()
    assert w.wait(0.0) is True
    assert w.wait(0.0) is True  # waiting does not consume it
    w.clear()
    assert not w.is_set()
    w.clear()  # clearing a clear flag likewise
    assert w.wait(0.01) is False
    assert w.wait(-1.0) is False  # a deadline already past: no wait, no error (as threading.Event)
    w.set()
    assert w.wait(-0.5) is True


def test_wake_wakes_a_waiter_from_another_thread() -> None:
    w = Wake()
    woke: list[float] = []

    def waiter() -> None:
        t0 = time.monotonic()
        if w.wait(5.0):
            woke.append(time.monotonic() - t0)

    th = threading.Thread(target=waiter)
    th.start()
    time.sleep(0.05)
    w.set()
    th.join(5.0)
    assert not th.is_alive()
    assert len(woke) == 1 and woke[0] < 5.0
    assert w.is_set()


def test_wake_set_from_many_threads_at_once() -> None:
    w = Wake()
    errors: list[BaseException] = []

    def setter() -> None:
        try:
            for _ in range(2000):
                w.set()
        except BaseException as exc:  # any exception is the failure
            errors.append(exc)

    def waiter() -> None:
        try:
            for _ in range(2000):
                w.wait(0.001)
                w.clear()
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=setter) for _ in range(3)] + [threading.Thread(target=waiter)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(10.0)
    assert errors == []
    w.set()
    assert w.is_set()


class _Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    def __init__(self, data: bytes, key: str) -> None:
        self.payload, self.key_expr = _Payload(data), key


def test_inbox_callback_queues_and_wakes_and_drain_clears() -> None:
    inbox = Inbox()
    cb = inbox.callback()
    assert inbox.wait(0.0) is False
    cb(_Sample(b"one", "a/b"))
    cb(_Sample(b"two", "a/b"))
    assert inbox.wait(0.0) is True
    items = inbox.drain()
    assert [(p, k) for p, k, _ in items] == [(b"one", "a/b"), (b"two", "a/b")]
    assert inbox.wait(0.0) is False
    assert inbox.drain() == []
    cb(object())  # a sample the callback cannot read is counted, not raised into Zenoh
    assert inbox.errors == 1
