"""The swarm's router process (launch/router.py) runs its Zenoh work on one runtime, unless told otherwise."""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path

import pytest

from launch.zenoh_config import ONE_RUNTIME, client_config, open_session, use_one_runtime
from tests.procs import free_port, running, thread_names, wait_for

ZENOH_POOLS = ("rx-", "tx-", "net-", "acc-")


@pytest.mark.parametrize("given", [None, ""])
def test_one_runtime_is_set_when_zenoh_runtime_is_unset_or_empty(monkeypatch: pytest.MonkeyPatch,
                                                                given: str | None) -> None:
    monkeypatch.setenv("ZENOH_RUNTIME", "")  # restored (or removed) after the test, whatever use_one_runtime sets
    if given is None:
        monkeypatch.delenv("ZENOH_RUNTIME")
    use_one_runtime()
    assert os.environ["ZENOH_RUNTIME"] == ONE_RUNTIME


def test_a_users_zenoh_runtime_is_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ZENOH_RUNTIME", "(rx: (worker_threads: 1))")
    use_one_runtime()
    assert os.environ["ZENOH_RUNTIME"] == "(rx: (worker_threads: 1))"


def _router_threads(tmp_path: Path, zenoh_runtime: str | None, monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The router's threads once it has routed a sample (Zenoh starts its rx and tx pools with the first link)."""
    monkeypatch.setenv("ZENOH_RUNTIME", zenoh_runtime or "")
    if zenoh_runtime is None:
        monkeypatch.delenv("ZENOH_RUNTIME")
    ep = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "router.log"
    with running([sys.executable, "-m", "launch.router", "--listen", ep], log) as proc:
        assert wait_for(lambda: "router ready" in log.read_text() or proc.poll() is not None, 20), log.read_text()
        assert proc.poll() is None, log.read_text()
        got = threading.Event()
        sessions = [open_session(client_config([ep]), f"test client {i}") for i in range(2)]
        try:  # from one client to the other: through the router
            sub = sessions[0].declare_subscriber("test/router/echo", lambda _s: got.set())
            pub = sessions[1].declare_publisher("test/router/echo")
            assert wait_for(lambda: pub.put(b"x") or got.wait(0.05), 10), "no sample came through"
            sub.undeclare()
            names = thread_names(proc.pid)
        finally:
            for session in sessions:
                session.close()
        return names


def test_the_router_runs_zenoh_on_one_runtime(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    names = _router_threads(tmp_path, None, monkeypatch)
    assert any(n.startswith("app-") for n in names), names
    assert not [n for n in names if n.startswith(ZENOH_POOLS)], names


def test_the_router_keeps_the_users_zenoh_runtime(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    names = _router_threads(tmp_path, "(rx: (worker_threads: 1))", monkeypatch)
    assert "rx-0" in names and "tx-0" in names, names
