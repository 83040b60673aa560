"""The Zenoh configs every process of the project opens its session with."""

from __future__ import annotations

import json
from pathlib import Path

from launch.zenoh_config import CONNECT_RETRY, client_config, router_config


def test_no_process_scouts_by_multicast_and_each_names_its_endpoints() -> None:
    client = client_config(["tcp/127.0.0.1:24999"])
    router = router_config(["tcp/127.0.0.1:24998"])
    for cfg in (client, router):
        assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
        assert json.loads(cfg.get_json("scouting/gossip/enabled")) is False
    assert json.loads(client.get_json("connect/endpoints")) == ["tcp/127.0.0.1:24999"]
    assert json.loads(client.get_json("listen/endpoints")) == []
    assert json.loads(router.get_json("listen/endpoints")) == ["tcp/127.0.0.1:24998"]


def test_a_client_retries_its_router_often_unless_its_own_config_says_otherwise(tmp_path: Path) -> None:
    """A robot started before its router joins within half a second of the router coming up (Zenoh's own retry
    backs off to 4 s); a user's --zenoh-config that sets the retry keeps its own."""
    got = json.loads(client_config(["tcp/127.0.0.1:24999"]).get_json("connect/retry"))
    assert got == {**CONNECT_RETRY, "period_increase_factor": float(CONNECT_RETRY["period_increase_factor"])}
    assert got["period_max_ms"] <= 500
    own = tmp_path / "own.json5"
    own.write_text("{ connect: { retry: { period_init_ms: 3000, period_max_ms: 9000, period_increase_factor: 3 } } }")
    mine = json.loads(client_config(["tcp/127.0.0.1:24999"], config_file=own).get_json("connect/retry"))
    assert (mine["period_init_ms"], mine["period_max_ms"]) == (3000, 9000)
