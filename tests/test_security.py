"""Login, access control and TLS of launch/security.py, against a real Zenoh router on loopback.

The router runs in a child process (``python -c``) so that a hung router cannot hang the test; it is stopped
by its PID in a fixture's finally.  Clients are opened in the test process and closed at teardown.

"Not delivered" is judged without long sleeps: after the forbidden puts the same session publishes a
sentinel on a key it may use; samples of one session travel in order, so once the sentinel has arrived the
forbidden ones would have too, had the router let them through.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import select
import shutil
import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from launch import security as sec
from launch.zenoh_config import client_config
from tests.procs import free_port

REPO = Path(__file__).resolve().parents[1]
SWARM = "t"
ROBOTS = ["m", "s1", "s2"]
DEADLINE = 3.0  # s: the longest any single wait in these tests may take

ROUTER_SCRIPT = """
import json, sys
from launch.zenoh_config import router_config
import zenoh
spec = json.loads(sys.argv[1])
session = zenoh.open(router_config(spec["listen"], extra=spec["extra"]))
try:
    print("READY", flush=True)
    sys.stdin.read()  # until the test closes our stdin (or dies)
finally:
    session.close()
"""


# --- helpers ------------------------------------------------------------------------------------------



class Router:
    """A router child process; ``endpoint`` is where it listens."""

    def __init__(self, scheme: str, extra: dict[str, Any]) -> None:
        self.proc: subprocess.Popen[str] | None = None
        self.stderr_tail = ""
        for _ in range(5):  # the port may be taken between free_port() and the router's bind
            port = free_port()
            self.endpoint = f"{scheme}/127.0.0.1:{port}"
            self.port = port
            spec = json.dumps({"listen": [self.endpoint], "extra": extra})
            self._err = tempfile.TemporaryFile()  # noqa: SIM115 (closed in stop) a file: a chatty child cannot block on a full pipe
            self.proc = subprocess.Popen(
                [sys.executable, "-c", ROUTER_SCRIPT, spec],
                cwd=REPO,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=self._err,
                text=True,
                env={**os.environ, "PYTHONPATH": str(REPO)},
            )
            if self._wait_ready():
                return
            self.stop()
        raise RuntimeError(f"the router did not start: {self.stderr_tail}")

    def _wait_ready(self) -> bool:
        assert self.proc is not None and self.proc.stdout is not None
        end = time.monotonic() + 10
        while time.monotonic() < end:
            ready, _, _ = select.select([self.proc.stdout], [], [], 0.1)
            if ready:
                line = self.proc.stdout.readline()
                if line.startswith("READY"):
                    return True
                if not line:  # EOF: the child exited
                    break
            if self.proc.poll() is not None:
                break
        return False

    def stop(self) -> None:
        proc, self.proc = self.proc, None
        if proc is None:
            return
        try:
            if proc.stdin:
                proc.stdin.close()
            proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            proc.kill()  # this child only, by its PID
            proc.wait(timeout=3)
        finally:
            if proc.stdout:
                proc.stdout.close()
            self._err.seek(0)
            self.stderr_tail = self._err.read()[-2000:].decode(errors="replace")
            self._err.close()


class Clients:
    """Opens client sessions and closes every one of them at teardown."""

    def __init__(self) -> None:
        self.sessions: list[zenoh.Session] = []

    def open(self, endpoint: str, extra: dict[str, Any]) -> zenoh.Session:
        session = zenoh.open(client_config([endpoint], extra=extra))
        self.sessions.append(session)
        return session

    def refused(self, endpoint: str, extra: dict[str, Any]) -> bool:
        t0 = time.monotonic()
        try:
            self.open(endpoint, extra)
        except zenoh.ZError:
            assert time.monotonic() - t0 < DEADLINE
            return True
        return False

    def close_all(self) -> None:
        for s in reversed(self.sessions):
            with contextlib.suppress(Exception):
                s.close()
        self.sessions.clear()


class Inbox:
    """Collects (key, payload) of the samples a subscriber receives; thread-safe enough for list.append."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self.subscriber: Any = None  # held: a dropped Zenoh object may be undeclared

    def __call__(self, sample: zenoh.Sample) -> None:
        self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def wait_for(self, pred: Callable[[list[tuple[str, bytes]]], bool], timeout: float = DEADLINE) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred(self.items):
                return True
            time.sleep(0.01)
        return pred(self.items)

    def has(self, key: str, payload: bytes) -> bool:
        return (key, payload) in self.items

    def keys(self) -> set[str]:
        return {k for k, _ in self.items}


def wait_sentinel(inbox: Inbox, key: str, payload: bytes) -> None:
    assert inbox.wait_for(lambda items: (key, payload) in items), f"sentinel {key} never arrived"
    time.sleep(0.05)  # margin: not needed for ordering, only against a router that reorders


def subscribe(session: zenoh.Session, key: str = f"swarm/{SWARM}/**") -> Inbox:
    inbox = Inbox()
    inbox.subscriber = session.declare_subscriber(key, inbox)
    return inbox


def settle() -> None:
    time.sleep(0.15)  # a liveliness subscriber's declaration reaches the router asynchronously


def ready(publisher: zenoh.Session, key: str, *inboxes: Inbox) -> None:
    """Instead of a fixed wait for the subscribers' declarations to reach the router: put numbered warm-up
    samples on ``key`` until every inbox has the newest (one publisher's samples arrive in order, so the earlier
    ones are in too), then empty the inboxes."""
    for n in range(200):
        payload = f"warm-up {n}".encode()
        publisher.put(key, payload)
        if all(inbox.wait_for(lambda items, p=payload: (key, p) in items, 0.1) for inbox in inboxes):
            break
    else:
        raise AssertionError(f"no warm-up sample on {key} reached every subscriber")
    for inbox in inboxes:
        inbox.items.clear()


# --- fixtures -----------------------------------------------------------------------------------------


@pytest.fixture
def run_dir(tmp_path: Path) -> Iterator[Path]:
    """A run's folder; removed with all its secrets after the test, pass or fail."""
    try:
        yield tmp_path
    finally:
        shutil.rmtree(tmp_path, ignore_errors=True)


@pytest.fixture
def creds(run_dir: Path) -> sec.Credentials:
    return sec.make_credentials(run_dir, SWARM, ROBOTS)


@pytest.fixture
def clients() -> Iterator[Clients]:
    c = Clients()
    try:
        yield c
    finally:
        c.close_all()


@pytest.fixture
def secure_router(creds: sec.Credentials) -> Iterator[Router]:
    r = Router("tcp", sec.router_security_config(creds, SWARM))
    try:
        yield r
    finally:
        r.stop()


@pytest.fixture
def tls(run_dir: Path) -> sec.TlsFiles:
    return sec.make_tls(run_dir)


@pytest.fixture
def tls_router(creds: sec.Credentials, tls: sec.TlsFiles) -> Iterator[Router]:
    r = Router("tls", {**sec.router_tls_extra(tls), **sec.router_security_config(creds, SWARM)})
    try:
        yield r
    finally:
        r.stop()


def login(creds: sec.Credentials, who: str) -> dict[str, Any]:
    return sec.client_security_extra(creds, who)


# --- credentials on disk ------------------------------------------------------------------------------


def test_credential_files_are_private_and_complete(creds: sec.Credentials) -> None:
    assert stat.S_IMODE(creds.secrets_dir.stat().st_mode) == 0o700
    files = [creds.dictionary_file, *creds.client_files.values()]
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    assert sorted(p.name for p in creds.secrets_dir.iterdir()) == sorted(f.name for f in files)  # no temp files
    assert set(creds.principals) == {*ROBOTS, "dashboard", "operator", "clock"}
    lines = creds.dictionary_file.read_text().splitlines()
    assert sorted(line.split(":", 1)[0] for line in lines) == sorted(creds.principals)
    assert len(set(creds.passwords.values())) == len(creds.principals)  # one random password each
    assert all(len(pw) >= 32 and ":" not in pw for pw in creds.passwords.values())
    for p in creds.principals:  # each client file is a Zenoh config holding that principal's login only
        assert sec.client_extra_from_file(creds.client_files[p]) == sec.client_security_extra(creds, p)
        text = creds.client_files[p].read_text()
        assert all(pw not in text for q, pw in creds.passwords.items() if q != p)
    assert "passwords" not in repr(creds) and creds.passwords["s1"] not in repr(creds)
    again = sec.load_credentials(creds.secrets_dir, SWARM)
    assert again.passwords == creds.passwords and again.robots == creds.robots


def test_new_run_new_passwords_and_bad_names(run_dir: Path, creds: sec.Credentials) -> None:
    fresh = sec.make_credentials(run_dir, SWARM, ROBOTS)
    assert all(fresh.passwords[p] != creds.passwords[p] for p in creds.principals)
    for bad in (["a:b"], ["a/b"], ["x*"], [""], ["clock"], ["s1", "s1"], ["a\nb"]):
        with pytest.raises(sec.SecurityError):
            sec.make_credentials(run_dir, SWARM, bad)
    with pytest.raises(sec.SecurityError):
        sec.client_security_extra(creds, "nobody")


def test_router_config_values(creds: sec.Credentials) -> None:
    extra = sec.router_security_config(creds, SWARM)
    assert extra["transport/auth/usrpwd/dictionary_file"] == str(creds.dictionary_file)


def test_a_routers_files_are_named_by_absolute_paths(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A router.json of a run made in a relative folder still works for a router started from elsewhere."""
    monkeypatch.chdir(tmp_path)
    creds = sec.make_credentials(Path("run"), SWARM, ["m"])
    extra = {**sec.router_security_config(creds, SWARM), **sec.router_tls_extra(sec.make_tls(Path("run")))}
    paths = [Path(v) for k, v in extra.items() if k.endswith(("dictionary_file", "_certificate", "_private_key"))]
    assert len(paths) == 4 and all(p.is_absolute() and p.exists() for p in paths), paths
    acl = extra["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rule_ids = {r["id"] for r in acl["rules"]}
    subject_ids = {s["id"] for s in acl["subjects"]}
    for pol in acl["policies"]:  # every policy names existing rules and subjects
        assert set(pol["rules"]) <= rule_ids and set(pol["subjects"]) <= subject_ids
    json.dumps(extra)  # goes into the config as JSON


# --- login and access control -------------------------------------------------------------------------


@pytest.mark.slow  # starts a router process
def test_no_credentials_refused(secure_router: Router, clients: Clients) -> None:
    assert clients.refused(secure_router.endpoint, {})


@pytest.mark.slow  # starts a router process
def test_wrong_password_or_unknown_user_refused(
    secure_router: Router, clients: Clients, creds: sec.Credentials
) -> None:
    ep = secure_router.endpoint
    assert clients.refused(ep, {"transport/auth/usrpwd/user": "s1", "transport/auth/usrpwd/password": "wrong"})
    other = creds.password("s2")  # another principal's password does not open s1's login
    assert clients.refused(ep, {"transport/auth/usrpwd/user": "s1", "transport/auth/usrpwd/password": other})
    assert clients.refused(ep, {"transport/auth/usrpwd/user": "intruder", "transport/auth/usrpwd/password": "x"})
    clients.open(ep, login(creds, "s1"))  # while the right one is let in


@pytest.mark.slow  # starts a router process
def test_robot_may_publish_only_its_own_keys(secure_router: Router, clients: Clients, creds: sec.Credentials) -> None:
    ep = secure_router.endpoint
    inbox = subscribe(clients.open(ep, login(creds, "s2")))
    s1 = clients.open(ep, login(creds, "s1"))
    ready(s1, f"swarm/{SWARM}/robot/s1/pose", inbox)
    s1.put(f"swarm/{SWARM}/robot/s1/pose", b"own pose")
    s1.put(f"swarm/{SWARM}/robot/s1/status", b"own status")
    s1.put(f"swarm/{SWARM}/robot/m/pose", b"spoofed pose")
    s1.put(f"swarm/{SWARM}/robot/m/status", b"spoofed status")
    s1.put(f"swarm/{SWARM}/control/stop", b"robot stop")
    s1.put(f"swarm/{SWARM}/clock", b"robot clock")
    s1.put(f"swarm/{SWARM}/alive/m", b"robot alive")
    s1.put(f"swarm/{SWARM}/robot/s1/pose", b"sentinel")
    wait_sentinel(inbox, f"swarm/{SWARM}/robot/s1/pose", b"sentinel")
    assert inbox.has(f"swarm/{SWARM}/robot/s1/pose", b"own pose")
    assert inbox.has(f"swarm/{SWARM}/robot/s1/status", b"own status")
    assert inbox.keys() == {f"swarm/{SWARM}/robot/s1/pose", f"swarm/{SWARM}/robot/s1/status"}, inbox.items


@pytest.mark.slow  # starts a router process
def test_robot_liveliness_token_only_its_own(secure_router: Router, clients: Clients, creds: sec.Credentials) -> None:
    ep = secure_router.endpoint
    watcher = clients.open(ep, login(creds, "dashboard"))
    changes = Inbox()
    changes.subscriber = watcher.liveliness().declare_subscriber(f"swarm/{SWARM}/alive/**", changes)
    settle()
    s1 = clients.open(ep, login(creds, "s1"))
    # Keep the tokens referenced: a LivelinessToken whose Python object is dropped is undeclared at once.
    forbidden = s1.liveliness().declare_token(f"swarm/{SWARM}/alive/m")  # m's token
    own = s1.liveliness().declare_token(f"swarm/{SWARM}/alive/s1")
    assert changes.wait_for(lambda items: any(k.endswith("/alive/s1") for k, _ in items))
    time.sleep(0.05)
    assert changes.keys() == {f"swarm/{SWARM}/alive/s1"}
    replies = watcher.liveliness().get(f"swarm/{SWARM}/alive/**", timeout=DEADLINE)
    alive = {str(r.ok.key_expr) for r in replies if r.ok is not None}
    assert alive == {f"swarm/{SWARM}/alive/s1"}
    late = Inbox()  # a late watcher asking for the history gets the existing tokens: s1's only
    late.subscriber = (
        clients.open(ep, login(creds, "operator"))
        .liveliness()
        .declare_subscriber(f"swarm/{SWARM}/alive/**", late, history=True)
    )
    assert late.wait_for(lambda items: bool(items))
    time.sleep(0.05)
    assert late.keys() == {f"swarm/{SWARM}/alive/s1"}
    own.undeclare()  # and its end is seen too
    assert changes.wait_for(lambda items: len(items) == 2)
    forbidden.undeclare()


@pytest.mark.slow  # starts a router process
def test_dashboard_and_operator_may_command_only_clock_may_tick(
    secure_router: Router, clients: Clients, creds: sec.Credentials
) -> None:
    ep = secure_router.endpoint
    inbox = subscribe(clients.open(ep, login(creds, "m")))
    ready(clients.open(ep, login(creds, "m")), f"swarm/{SWARM}/robot/m/pose", inbox)
    ctl, clock = f"swarm/{SWARM}/control/pause", f"swarm/{SWARM}/clock"
    for who in ("dashboard", "operator"):
        s = clients.open(ep, login(creds, who))
        s.put(ctl, who.encode())
        s.put(clock, f"{who} clock".encode())  # not theirs
        s.put(f"swarm/{SWARM}/robot/m/pose", f"{who} pose".encode())  # not theirs
        s.put(ctl, b"sentinel " + who.encode())
        wait_sentinel(inbox, ctl, b"sentinel " + who.encode())
    c = clients.open(ep, login(creds, "clock"))
    c.put(ctl, b"clock command")  # not the clock's
    c.put(clock, b"tick")
    assert inbox.wait_for(lambda items: (clock, b"tick") in items)
    time.sleep(0.05)
    assert sorted(inbox.items) == sorted(
        [
            (ctl, b"dashboard"),
            (ctl, b"sentinel dashboard"),
            (ctl, b"operator"),
            (ctl, b"sentinel operator"),
            (clock, b"tick"),
        ]
    )


@pytest.mark.slow  # starts a router process
def test_everyone_may_subscribe(secure_router: Router, clients: Clients, creds: sec.Credentials) -> None:
    ep = secure_router.endpoint
    inboxes = {who: subscribe(clients.open(ep, login(creds, who))) for who in creds.principals}
    poses = subscribe(clients.open(ep, login(creds, "s1")), f"swarm/{SWARM}/robot/*/pose")  # narrower: fine
    ready(clients.open(ep, login(creds, "m")), f"swarm/{SWARM}/robot/m/pose", poses, *inboxes.values())
    clients.open(ep, login(creds, "clock")).put(f"swarm/{SWARM}/clock", b"tick")
    clients.open(ep, login(creds, "s2")).put(f"swarm/{SWARM}/robot/s2/pose", b"pose")
    for who, inbox in inboxes.items():
        assert inbox.wait_for(lambda items: len(items) == 2), (who, inbox.items)
        assert set(inbox.items) == {(f"swarm/{SWARM}/clock", b"tick"), (f"swarm/{SWARM}/robot/s2/pose", b"pose")}
    assert poses.items == [(f"swarm/{SWARM}/robot/s2/pose", b"pose")]


@pytest.mark.slow  # starts a router process
def test_nothing_outside_the_swarm_is_routed(secure_router: Router, clients: Clients, creds: sec.Credentials) -> None:
    ep = secure_router.endpoint
    s2, dashboard = clients.open(ep, login(creds, "s2")), clients.open(ep, login(creds, "dashboard"))
    wide = subscribe(s2, "**")  # a subscription wider than the swarm is refused
    mine = subscribe(clients.open(ep, login(creds, "m")))
    other = subscribe(dashboard, "swarm/other/**")
    # A session's declarations reach the router in order: once a later, permitted one of each session gets the
    # warm-up, the router has ruled on the refused ones.  (Its warm-up samples reach "**" in the same session
    # too, by local matching, and are cleared with the rest.)
    warm = f"swarm/{SWARM}/robot/s1/pose"
    later = [subscribe(s2, warm), subscribe(dashboard, warm)]
    ready(clients.open(ep, login(creds, "s1")), warm, mine, *later, wide)
    pub = clients.open(ep, login(creds, "operator"))
    pub.put("swarm/other/control/stop", b"other swarm")
    pub.put("elsewhere", b"elsewhere")
    pub.put(f"swarm/{SWARM}/control/stop", b"sentinel")
    wait_sentinel(mine, f"swarm/{SWARM}/control/stop", b"sentinel")
    assert mine.items == [(f"swarm/{SWARM}/control/stop", b"sentinel")]
    assert wide.items == [] and other.items == []


# --- TLS ----------------------------------------------------------------------------------------------


def test_make_tls_files(tls: sec.TlsFiles) -> None:
    from cryptography import x509

    assert tls.certificate is not None and tls.private_key is not None
    assert stat.S_IMODE(tls.private_key.stat().st_mode) == 0o600
    assert stat.S_IMODE(tls.private_key.parent.stat().st_mode) == 0o700
    cert = x509.load_pem_x509_certificate(tls.certificate.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    assert san.get_values_for_type(x509.DNSName) == ["localhost"]
    ca = x509.load_pem_x509_certificate(tls.ca_certificate.read_bytes())
    cert.verify_directly_issued_by(ca)
    assert not list(tls.ca_certificate.parent.glob("*ca*.key"))  # the CA's key is not kept
    assert sec.tls_endpoint("127.0.0.1", 7447) == "tls/127.0.0.1:7447"
    assert sec.tls_endpoint("::1", 7447) == "tls/[::1]:7447"


def test_user_supplied_tls_paths(run_dir: Path, tls: sec.TlsFiles) -> None:
    tmp_path = run_dir / "user"
    tmp_path.mkdir()
    with pytest.raises(sec.SecurityError):
        sec.TlsFiles.from_paths(tmp_path / "missing.pem")
    with pytest.raises(sec.SecurityError):
        sec.TlsFiles.from_paths(tls.ca_certificate, tls.certificate)  # a certificate without its key
    (tmp_path / "junk.pem").write_text("not a certificate")
    with pytest.raises(sec.SecurityError):
        sec.TlsFiles.from_paths(tmp_path / "junk.pem")
    own = sec.TlsFiles.from_paths(str(tls.ca_certificate), str(tls.certificate), str(tls.private_key))
    assert own == tls
    assert sec.client_tls_extra(tls.ca_certificate) == sec.client_tls_extra(own)
    with pytest.raises(sec.SecurityError):
        sec.router_tls_extra(sec.TlsFiles.from_paths(tls.ca_certificate))


@pytest.mark.slow  # starts a router process
def test_tls_client_with_ca_connects_and_exchanges(
    tls_router: Router, clients: Clients, creds: sec.Credentials, tls: sec.TlsFiles, run_dir: Path
) -> None:
    ep = tls_router.endpoint
    assert ep.startswith("tls/127.0.0.1:")
    # the user-supplied path of a copied CA works like the generated one (a remote host has only ca.pem)
    copied_ca = run_dir / "copied-ca.pem"
    shutil.copy(tls.ca_certificate, copied_ca)
    sub = clients.open(ep, {**sec.client_tls_extra(copied_ca), **login(creds, "dashboard")})
    inbox = subscribe(sub)
    pub = clients.open(ep, {**sec.client_tls_extra(tls), **login(creds, "s1")})
    ready(pub, f"swarm/{SWARM}/robot/s1/pose", inbox)
    pub.put(f"swarm/{SWARM}/robot/s1/pose", b"over tls")
    pub.put(f"swarm/{SWARM}/robot/m/pose", b"still checked")
    pub.put(f"swarm/{SWARM}/robot/s1/pose", b"sentinel")
    wait_sentinel(inbox, f"swarm/{SWARM}/robot/s1/pose", b"sentinel")
    assert inbox.items == [(f"swarm/{SWARM}/robot/s1/pose", b"over tls"), (f"swarm/{SWARM}/robot/s1/pose", b"sentinel")]
    # a name in the certificate works as well as the address
    clients.open(f"tls/localhost:{tls_router.port}", {**sec.client_tls_extra(tls), **login(creds, "m")})


@pytest.mark.slow  # starts a router process
def test_one_file_per_host_is_enough(
    tls_router: Router, clients: Clients, creds: sec.Credentials, tls: sec.TlsFiles, run_dir: Path
) -> None:
    tmp_path = run_dir / "hosts"
    # What another host gets: one file with login, endpoint and CA inline; the run's folders stay behind.
    host_file = sec.write_client_file(creds, "s1", tmp_path / "hostB" / "s1.json5", [tls_router.endpoint], tls)
    assert stat.S_IMODE(host_file.stat().st_mode) == 0o600
    assert creds.password("s2") not in host_file.read_text()
    inbox = subscribe(clients.open(tls_router.endpoint, {**sec.client_tls_extra(tls), **login(creds, "operator")}))
    s1 = zenoh.open(client_config([tls_router.endpoint], config_file=host_file))
    clients.sessions.append(s1)
    ready(s1, f"swarm/{SWARM}/robot/s1/pose", inbox)
    s1.put(f"swarm/{SWARM}/robot/s1/pose", b"from host B")
    assert inbox.wait_for(lambda items: (f"swarm/{SWARM}/robot/s1/pose", b"from host B") in items)
    without_ca = sec.write_client_file(creds, "s1", tmp_path / "hostC" / "s1.json5", [tls_router.endpoint])
    with pytest.raises(zenoh.ZError):
        clients.sessions.append(zenoh.open(client_config([tls_router.endpoint], config_file=without_ca)))


@pytest.mark.slow  # starts a router process
def test_tls_client_without_the_ca_refused(
    tls_router: Router, clients: Clients, creds: sec.Credentials, run_dir: Path
) -> None:
    ep = tls_router.endpoint
    assert clients.refused(ep, login(creds, "s1"))  # the system's CAs do not vouch for the run's certificate
    stranger = sec.make_tls(run_dir / "other")  # another run's CA
    assert clients.refused(ep, {**sec.client_tls_extra(stranger), **login(creds, "s1")})
    assert clients.refused(f"tcp/127.0.0.1:{tls_router.port}", login(creds, "s1"))  # no clear-text fallback


@pytest.mark.slow  # starts a router process
def test_tls_certificate_must_name_the_host(run_dir: Path, clients: Clients, creds: sec.Credentials) -> None:
    wrong = sec.make_tls(run_dir / "wrong", hosts=["robots.example.invalid"])
    r = Router("tls", {**sec.router_tls_extra(wrong), **sec.router_security_config(creds, SWARM)})
    try:
        assert clients.refused(r.endpoint, {**sec.client_tls_extra(wrong), **login(creds, "s1")})
    finally:
        r.stop()


def test_tls_ca_replaces_the_ca_a_hosts_file_carries(tmp_path: Path) -> None:
    """Zenoh refuses a config with both the inline CA of a hosts/ file and --tls-ca's: the latter wins."""
    from launch.security import client_options_extra, make_credentials, make_tls, write_client_file

    tls = make_tls(tmp_path)
    creds = make_credentials(tmp_path, "paper", ["s1"])
    hosts = write_client_file(creds, "s1", tmp_path / "hosts" / "s1.json5", tls=tls)
    assert "transport/link/tls/root_ca_certificate_base64" in client_options_extra(hosts, None)
    both = client_options_extra(hosts, tls.ca_certificate)
    assert both["transport/link/tls/root_ca_certificate"] == str(tls.ca_certificate)
    assert "transport/link/tls/root_ca_certificate_base64" not in both
    assert both["transport/auth/usrpwd/user"] == "s1"


def test_a_clients_tls_ca_must_be_a_certificate(tmp_path: Path) -> None:
    """Any PEM file passed: the router's private key as --tls-ca failed the handshake, and swarm fault then blamed
    the login ("refused the login ... or a CA that did not sign the router's certificate")."""
    from launch.security import SecurityError, client_options_extra, make_tls

    tls = make_tls(tmp_path)
    assert client_options_extra(None, tls.ca_certificate)["transport/link/tls/root_ca_certificate"] == str(
        tls.ca_certificate)
    assert tls.private_key is not None
    with pytest.raises(SecurityError, match=rf"^--tls-ca {re.escape(str(tls.private_key))} is not a PEM "
                                            r"certificate$"):
        client_options_extra(None, tls.private_key)


def test_a_users_own_router_certificate_is_checked_before_the_router_starts(tmp_path: Path) -> None:
    """Each mistake named with its file; Zenoh would only have said that no client could connect."""
    import time

    from launch.security import SecurityError, TlsFiles, check_router_tls, make_tls

    good = make_tls(tmp_path / "a", hosts=["127.0.0.1", "localhost"])
    other = make_tls(tmp_path / "b", hosts=["127.0.0.1"])
    check_router_tls(good, ["127.0.0.1", "localhost"])
    cases = [
        (TlsFiles(other.ca_certificate, good.certificate, good.private_key), ["127.0.0.1"],
         f"{good.certificate} is not signed by the CA {other.ca_certificate}"),
        (good, ["10.0.0.7"], f"{good.certificate} does not name 10.0.0.7 (it names 127.0.0.1, localhost)"),
        (TlsFiles(good.ca_certificate, good.certificate, other.private_key), ["127.0.0.1"],
         f"{other.private_key} is not the key of {good.certificate}"),
        (TlsFiles(good.private_key, good.certificate, good.private_key), ["127.0.0.1"],
         f"{good.private_key} is not a PEM certificate"),
    ]
    for tls, hosts, message in cases:
        with pytest.raises(SecurityError) as exc:
            check_router_tls(tls, hosts)
        assert str(exc.value).startswith(message), exc.value
    expired = make_tls(tmp_path / "c", hosts=["127.0.0.1"], days=0)
    time.sleep(0.01)
    with pytest.raises(SecurityError, match=r"server.pem is valid from .* UTC, not now"):
        check_router_tls(expired, ["127.0.0.1"])
