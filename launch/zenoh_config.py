"""Zenoh configurations for every process of the project.

Every config turns multicast (and gossip) scouting off and names explicit endpoints, so nothing is
sent anywhere the user did not ask for; routers listen on loopback unless told otherwise.  A user's own
standard Zenoh JSON5 file (``--zenoh-config``) is the starting point when given, so TLS, login or a
multi-router setup need no code here.
"""

from __future__ import annotations

import json
import re
import socket
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


# A client waiting for its router (--connect-timeout) tries again every 0.1 s, then up to every 0.5 s: Zenoh's
# own 1, 2, 4 s made a robot started before the launch join 1-3 s after the router came up, not at tick 0.
CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}


class ZenohConfigError(ValueError):
    """A ``--zenoh-config`` file that is missing or that Zenoh refuses; the message names the file."""


def load_config_file(config_file: Path) -> zenoh.Config:
    """The user's own Zenoh JSON5 file, or ZenohConfigError naming it and Zenoh's reason."""
    if not config_file.is_file():
        raise ZenohConfigError(f"--zenoh-config {config_file}: no such file")
    try:
        return zenoh.Config.from_file(str(config_file))
    except Exception as exc:  # zenoh.ZError: JSON5 syntax, an unknown key, a bad value
        raise ZenohConfigError(f"--zenoh-config {config_file}: {zenoh_reason(exc) or 'refused by Zenoh'}") from None


def _base(config_file: Path | None) -> zenoh.Config:
    cfg = load_config_file(config_file) if config_file else zenoh.Config()
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    # Pose messages are far below shared memory's 3 KiB threshold, and every session would leave a file in
    # /dev/shm behind.
    cfg.insert_json5("transport/shared_memory/enabled", "false")
    return cfg


def apply(cfg: zenoh.Config, values: dict[str, Any]) -> zenoh.Config:
    """Set each "a/b/c" path of ``values`` (JSON-serialisable) in the config."""
    for path, value in values.items():
        try:
            cfg.insert_json5(path, json.dumps(value))
        except Exception as exc:  # zenoh.ZError: e.g. an endpoint that is not PROTOCOL/ADDRESS
            shown = value if not path.endswith("endpoints") else ", ".join(map(str, value))
            raise ZenohConfigError(f"{path} {shown}: {zenoh_reason(exc) or 'refused by Zenoh'}") from None
    return cfg


def client_config(
    connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    config_file: Path | None = None,
    extra: dict[str, Any] | None = None,
) -> zenoh.Config:
    """A client session that connects only to the given router endpoints."""
    cfg = _base(config_file)
    apply(cfg, {"mode": "client", "connect/endpoints": list(connect), "listen/endpoints": []})
    if cfg.get_json("connect/retry") == "null":  # not the user's own (--zenoh-config)
        apply(cfg, {"connect/retry": CONNECT_RETRY})
    return apply(cfg, extra or {})


def router_config(
    listen: Sequence[str] = (DEFAULT_ENDPOINT,),
    connect: Sequence[str] = (),
    config_file: Path | None = None,
    extra: dict[str, Any] | None = None,
) -> zenoh.Config:
    """A router that listens on the given endpoints (loopback by default) and connects to other routers."""
    cfg = _base(config_file)
    apply(
        cfg,
        {
            "mode": "router",
            "listen/endpoints": list(listen),
            "connect/endpoints": list(connect),
            # Opening a router waits scouting/delay (500 ms) by default; nothing is scouted here.
            "scouting/delay": 0,
            # Samples get an HLC timestamp at the router by default: not needed, samples carry their own.
            "timestamping/enabled": {"router": False, "peer": False, "client": False},
        },
    )
    return apply(cfg, extra or {})


def zenoh_reason(exc: BaseException) -> str:
    """Zenoh's own reason for a failure, without the Rust source location it appends (`... at /path/...`)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    text = lines[0] if lines else ""
    if text.startswith("-->"):  # a JSON5 syntax error: " --> line:column", the line, then "= what was expected"
        what = next((ln[1:].strip() for ln in lines if ln.startswith("=")), "syntax error")
        text = f"at line:column {text[3:].strip()}, {what}"
    inner = re.search(r'msg: "([^"]*)', text)  # a Json5Err's own message, without its Rust debug dress
    if inner:
        text = inner.group(1)
    return text.split(" at /", 1)[0].strip()[:160]


class LoginRefusedError(ConnectionError):
    """A router answers at the endpoint but opens no session for this login: waiting will not help."""


def _answers(endpoint: str, timeout: float = 1.0) -> bool:
    """Whether something accepts a TCP connection at a tcp/ or tls/ endpoint (``PROTO/HOST:PORT[?..][#..]``)."""
    from launch.security import endpoint_address

    host, port = endpoint_address(endpoint)
    if endpoint.partition("/")[0] not in ("tcp", "tls") or not port.isdigit():
        return False
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            return True
    except OSError:
        return False


def open_session(cfg: zenoh.Config, what: str) -> zenoh.Session:
    """Open a session; a missing router or a refused login becomes one clear line naming the endpoints.

    Zenoh says the same ("Unable to connect") for both; a router that accepts the connection but no session is
    taken for a refused login, or for one this client did not bring (``LoginRefusedError``)."""
    try:
        return zenoh.open(cfg)
    except Exception as exc:  # zenoh raises ZError for every connect failure
        try:
            eps = cfg.get_json("connect/endpoints")
        except Exception:
            eps = "?"
        try:
            user, endpoints = json.loads(cfg.get_json("transport/auth/usrpwd/user")), json.loads(eps)
        except Exception:
            user, endpoints = None, []
        answers = isinstance(endpoints, list) and any(_answers(str(ep)) for ep in endpoints)
        tls = isinstance(endpoints, list) and any(str(ep).startswith("tls/") for ep in endpoints)
        if user and answers:
            raise LoginRefusedError(
                f"{what}: the router at {eps} refused the login {json.dumps(user)}: a wrong password, or the "
                "credentials file of another run (--credentials names this run's)"
                + (", or a CA that did not sign the router's certificate" if tls else
                   ", or a TLS router (reached at a tls/ endpoint)")
            ) from None
        if answers:  # not "no router": one listens there, but wants what this client did not bring
            raise LoginRefusedError(
                f"{what}: something answers at {eps} but opened no Zenoh session for this client: a secured router "
                "(`swarm launch --secure`) wants a login (--credentials), a TLS router a tls/ endpoint and its CA "
                "(--tls-ca)"
            ) from None
        raise ConnectionError(
            f"{what}: cannot reach a Zenoh router at {eps} ({zenoh_reason(exc)}); "
            "is a router (`swarm launch`, `python -m launch.router`) listening there? --connect names another"
        ) from None


def has_router(session: zenoh.Session) -> bool:
    """Whether a client session is connected now: to a router, or to a peer that routes for it. Zenoh tells of no
    router's loss by itself; this asks it (tens of microseconds), and a client reconnects by itself."""
    info = session.info
    return bool(info.routers_zid()) or bool(info.peers_zid())


def undeclare_all(handles: Sequence[Any]) -> None:
    """Undeclare subscribers/tokens on the way out; one that is already gone must not stop the others."""
    for h in handles:
        try:
            h.undeclare()
        except Exception:
            pass
