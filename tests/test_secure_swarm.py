"""`swarm launch --secure [--tls]` as a user runs it: real processes on loopback, one login per process.

What is proved here, against the launcher's own router (not a test router):

* a client without a login, with a wrong password or an unknown user cannot connect; with --tls a client
  without the run's CA (or with another run's CA) cannot connect, even with a valid login;
* a robot's credential (s1's) cannot publish another robot's pose, a control command or the clock: forged
  pose messages on m's key, "stop"/"reset" commands and forged clocks sent all through a lockstep run never
  reach anyone, and the run still equals `swarm sim` to 1e-9 (so m's, s1's and s2's records are the
  unattacked ones) and converges;
* the operator's credential (what `swarm fault --credentials` uses) may command the swarm, over TLS.

"Never delivered" is judged with a sentinel: after its forged puts the attacker's session publishes on a key
it may use (``robot/s1/probe``, which no robot reads); samples of one session arrive in order, so once the
sentinel is in, the forged samples would be too had the router let them through.
"""

from __future__ import annotations

import contextlib
import json
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from launch import security as sec
from launch.zenoh_config import client_config
from swarm.messages import (
    ClockMessage,
    ControlMessage,
    PoseMessage,
    clock_key,
    control_key,
    decode_pose,
    pose_key,
    status_key,
)
from swarm.record import read_trajectory
from tests.procs import (
    ROOT,
    env,
    free_port,
    remove_run_folder,  # noqa: F401  (autouse: each test's run folder, logins and all, goes)
    running,
    swarm_cmd,
    wait_for,
)

pytestmark = pytest.mark.slow

SWARM = "paper"
NO_SHM = {"transport/shared_memory/enabled": False}  # no /dev/shm files left behind by the test's sessions


class Sessions:
    """Client sessions of the test process, every one closed at teardown (an open one hangs the exit)."""

    def __init__(self) -> None:
        self.items: list[zenoh.Session] = []

    def open(self, endpoint: str, config_file: Path | None = None, extra: dict[str, Any] | None = None
             ) -> zenoh.Session:
        s = zenoh.open(client_config([endpoint], config_file, {**NO_SHM, **(extra or {})}))
        self.items.append(s)
        return s

    def refused(self, endpoint: str, config_file: Path | None = None, extra: dict[str, Any] | None = None) -> bool:
        try:
            self.open(endpoint, config_file, extra)
        except zenoh.ZError:
            return True
        return False

    def close(self) -> None:
        for s in reversed(self.items):
            with contextlib.suppress(Exception):
                s.close()
        self.items.clear()


@pytest.fixture
def sessions() -> Iterator[Sessions]:
    s = Sessions()
    try:
        yield s
    finally:
        s.close()


class Seen:
    """(key, payload) of every sample a subscriber got."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.items: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on)  # held: a dropped subscriber is undeclared

    def _on(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def has(self, key: str, payload: bytes | None = None) -> bool:
        with self.lock:
            return any(k == key and (payload is None or p == payload) for k, p in self.items)

    def payloads(self) -> set[bytes]:
        with self.lock:
            return {p for _, p in self.items}


def no_shm_config(tmp: Path) -> Path:
    """A Zenoh config for every process the test starts: shared memory off, or each Zenoh session would leave a
    file in /dev/shm behind (the project's messages are far below the 3 KiB that would use it anyway)."""
    path = tmp / "no_shm.json5"
    path.write_text('{ transport: { shared_memory: { enabled: false } } }\n')
    return path


def start_launch(tmp: Path, *args: str) -> tuple[list[str], Path, str]:
    port = free_port()
    out = tmp / "run"
    cmd = swarm_cmd("launch", SWARM, "--no-dashboard", "--quiet", "--secure", "--out", str(out),
                    "--listen", f"tcp/127.0.0.1:{port}", "--zenoh-config", str(no_shm_config(tmp)), *args)
    scheme = "tls" if "--tls" in args else "tcp"
    return cmd, out, f"{scheme}/127.0.0.1:{port}"


def router_up(out: Path) -> bool:
    log = out / "logs" / "router.log"
    return log.exists() and "router ready" in log.read_text(errors="replace")


def with_password(src: Path, dst: Path, password: str) -> Path:
    """A copy of a client file whose password is replaced."""
    text = re.sub(r'"password": "[^"]*"', f'"password": "{password}"', src.read_text())
    dst.write_text(text)
    dst.chmod(0o600)
    return dst


def forged_pose(k: int, rid: str = "m") -> bytes:
    """A pose message of robot ``rid`` that the decoders accept (only the router can tell it is forged)."""
    t = k * 0.01
    msg = PoseMessage(id=rid, k=k, t=t, w=time.time(), q=(5.0, -5.0, 3.0), u=(2.0, -2.0), e=(1.0, 1.0, 1.0),
                      g=(5.0, -5.0, 3.0))
    payload = msg.encode()
    assert isinstance(decode_pose(payload, rid), PoseMessage)
    return payload


def run_sim(tmp: Path) -> Path:
    out = tmp / "sim"
    res = subprocess.run(swarm_cmd("sim", SWARM, "--out", str(out), "--quiet"), capture_output=True, text=True,
                         timeout=240, env=env(), cwd=ROOT)
    assert res.returncode == 0, res.stderr
    return out / "trajectory.csv"


def test_secured_lockstep_run_refuses_strangers_and_a_robot_spoofing_others(tmp_path: Path, sessions: Sessions
                                                                            ) -> None:
    cmd, out, ep = start_launch(tmp_path, "--clock", "lockstep")
    hosts = out / "hosts"
    forged: set[bytes] = set()
    rounds = 0
    with running(cmd, tmp_path / "launch.log") as proc:
        assert wait_for(lambda: router_up(out), 20), (tmp_path / "launch.log").read_text()
        for p in ("m", "s1", "s2", "clock", "operator", "dashboard"):  # private files, one per principal
            assert (hosts / f"{p}.json5").stat().st_mode & 0o077 == 0
        assert (out / "secrets" / "router_users.txt").stat().st_mode & 0o077 == 0

        # Strangers: no login, a wrong password, an unknown user.  (All give the same "unable to connect":
        # the same endpoint with a good login connecting just below shows that the login is the cause.)
        assert sessions.refused(ep)
        assert sessions.refused(ep, with_password(hosts / "s1.json5", tmp_path / "bad.json5", "not-the-password"))
        assert sessions.refused(ep, extra={"transport/auth/usrpwd/user": "mallory",
                                           "transport/auth/usrpwd/password": "x" * 32})

        observer = sessions.open(ep, hosts / "operator.json5")
        seen = Seen(observer, f"swarm/{SWARM}/**")
        attacker = sessions.open(ep, hosts / "s1.json5")  # a robot's own, valid credential
        assert wait_for(lambda: seen.has(status_key(SWARM, "m")), 20), "the secured swarm does not run"
        probe = f"swarm/{SWARM}/robot/s1/probe"

        # All through the run: forged poses of m (and of s2) near the current tick, stop and reset commands,
        # forged clocks (a huge tick, a stop), also on control/clock; then the sentinel.
        while proc.poll() is None:
            k = 100 * rounds
            puts = [(pose_key(SWARM, "m"), forged_pose(k + j)) for j in range(0, 100, 10)]
            puts += [(pose_key(SWARM, "s2"), forged_pose(k, "s2"))]
            puts += [(control_key(SWARM, c), ControlMessage(c, sender="s1").encode()) for c in ("stop", "reset")]
            clocks = [ClockMessage(mode="lockstep", k=1 << 40).encode(), ClockMessage(mode="lockstep", stop=True)
                      .encode()]
            puts += [(clock_key(SWARM), c) for c in clocks] + [(control_key(SWARM, "clock"), c) for c in clocks]
            for key, payload in puts:
                attacker.put(key, payload)
                forged.add(payload)
            sentinel = f"round {rounds}".encode()
            attacker.put(probe, sentinel)
            arrived = wait_for(lambda s=sentinel: seen.has(probe, s) or proc.poll() is not None, 10, 0.01)
            if not seen.has(probe, sentinel):
                assert arrived and proc.poll() is not None, "the attacker's sentinel never came"
                break  # the run ended (and its router with it) in this round
            rounds += 1
            time.sleep(0.05)
        assert proc.wait(timeout=240) == 0, (tmp_path / "launch.log").read_text()[-3000:]
    assert rounds >= 3, "the run ended before the attack"
    assert not (seen.payloads() & forged), "a forged message got through the router"

    # The records are the unattacked run's: equal to the simulator to 1e-9, robot by robot.
    a = read_trajectory(out / "trajectory.csv")
    b = read_trajectory(run_sim(tmp_path))
    assert a.ids == b.ids and np.array_equal(a.t, b.t)
    assert np.array_equal(np.isnan(a.values), np.isnan(b.values))
    assert np.nanmax(np.abs(a.values - b.values)) <= 1e-9
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == []
    for rid in ("m", "s1", "s2"):
        r = summary["robots"][rid]
        assert r["final_e12"] < 0.05 and r["final_e12"] * 10 < r["initial_e12"], (rid, r)
        c = summary["counters"][rid]
        assert c["ticks"] == 8000 and c["rejected_total"] == 0, (rid, c)  # nothing forged even reached them


def test_secured_tls_run_refuses_a_client_without_the_ca(tmp_path: Path, sessions: Sessions) -> None:
    cmd, out, ep = start_launch(tmp_path, "--tls", "--duration", "6")
    hosts = out / "hosts"
    with running(cmd, tmp_path / "launch.log") as proc:
        assert wait_for(lambda: router_up(out), 20), (tmp_path / "launch.log").read_text()
        assert ep.startswith("tls/") and ep in (out / "logs" / "router.log").read_text()
        login = sec.client_extra_from_file(out / "secrets" / "s1.json5")  # login only, no CA
        assert sessions.refused(ep, extra=login)  # the system's CAs do not vouch for the run's certificate
        stranger = sec.make_tls(tmp_path / "other")  # another run's CA
        assert sessions.refused(ep, extra={**login, **sec.client_tls_extra(stranger)})
        assert sessions.refused(ep, extra=sec.client_tls_extra(out / "tls" / "ca.pem"))  # the CA, no login
        assert not any(p.suffix == ".key" for p in hosts.iterdir())
        # The operator's one file (login + CA inline) is all a client needs: it sees the swarm run...
        observer = sessions.open(ep, hosts / "operator.json5")
        seen = Seen(observer, f"swarm/{SWARM}/robot/*/status")
        assert wait_for(lambda: all(seen.has(status_key(SWARM, r)) for r in ("m", "s1", "s2")), 20)
        # ... and `swarm fault --credentials` logs in with it and may command.
        res = subprocess.run(swarm_cmd("fault", "--clear", "--swarm", SWARM, "--connect", ep,
                                       "--credentials", str(hosts / "operator.json5"),
                                       "--zenoh-config", str(no_shm_config(tmp_path))),
                             capture_output=True, text=True, timeout=30, env=env(), cwd=ROOT)
        assert res.returncode == 0 and "cleared" in res.stdout, res.stdout + res.stderr
        # A robot's credential may not stop the swarm; the operator's may (the run is 6 s: it ends sooner).
        routed = Seen(observer, f"swarm/{SWARM}/**")
        attacker = sessions.open(ep, hosts / "s1.json5")
        probe = f"swarm/{SWARM}/robot/s1/probe"
        assert wait_for(lambda: routed.has(status_key(SWARM, "m")), 10)  # the observer's subscription is up
        attacker.put(control_key(SWARM, "stop"), ControlMessage("stop").encode())
        attacker.put(probe, b"after the stop")  # one session's puts arrive in order: the stop came first
        assert wait_for(lambda: routed.has(probe, b"after the stop"), 10), "the attacker's sentinel never came"
        assert not routed.has(control_key(SWARM, "stop")), "the router passed a robot's stop command"
        assert proc.poll() is None
        t0 = time.monotonic()
        observer.put(control_key(SWARM, "stop"), ControlMessage("stop").encode())
        assert proc.wait(timeout=20) == 0, (tmp_path / "launch.log").read_text()[-3000:]
        assert time.monotonic() - t0 < 4.0
    counters = json.loads((out / "summary.json").read_text())["counters"]
    assert all(counters[r]["ticks"] > 50 for r in ("m", "s1", "s2")), counters
    assert all(counters[r]["ticks"] < 590 for r in ("m", "s1", "s2")), counters  # stopped before its end


def test_secure_options_are_checked(tmp_path: Path) -> None:
    for args in (["--tls-cert", "x.pem"], ["--secure", "--connect", "tcp/127.0.0.1:1"],
                 ["--secure", "--listen", f"tls/127.0.0.1:{free_port()}"]):  # a TLS endpoint without --tls
        res = subprocess.run(swarm_cmd("launch", SWARM, "--no-dashboard", "--quiet", *args), capture_output=True,
                             text=True, timeout=60, env=env(), cwd=ROOT)
        assert res.returncode == 2, res.stderr
    # A run without --out keeps its credentials in a temporary folder, removed at the end.
    port = free_port()
    res = subprocess.run(swarm_cmd("launch", SWARM, "--no-dashboard", "--quiet", "--secure", "--clock", "lockstep",
                                   "--duration", "1", "--listen", f"tcp/127.0.0.1:{port}",
                                   "--zenoh-config", str(no_shm_config(tmp_path))),
                         capture_output=True, text=True, timeout=120, env=env(), cwd=ROOT)
    assert res.returncode == 0, res.stderr
    m = re.search(r"operator's credentials: (\S+)", res.stderr)
    assert m, res.stderr
    assert not Path(m.group(1)).exists() and not Path(m.group(1)).parent.parent.exists()


def test_a_secured_re_attach_takes_the_new_parents_past(tmp_path: Path) -> None:
    """s1 is killed; s2 re-attaches to m and takes m's past through the router's access control (m may answer
    queries under its own keys, s2 may query): as without --secure, it follows m at once, to the bit."""
    scenario = tmp_path / "reattach.toml"
    text = (ROOT / "swarm" / "scenarios" / "paper.toml").read_text()
    scenario.write_text(text.replace('name = "paper"', 'name = "paper"\non_parent_loss = "reattach"', 1))
    runs = []
    for secure in (["--secure"], []):
        out = tmp_path / f"run{len(runs)}"
        res = subprocess.run(swarm_cmd("launch", str(scenario), "--no-dashboard", "--quiet", *secure, "--clock",
                                       "lockstep", "--duration", "6", "--kill", "s1@2", "--out", str(out),
                                       "--listen", f"tcp/127.0.0.1:{free_port()}",
                                       "--zenoh-config", str(no_shm_config(tmp_path))),
                             capture_output=True, text=True, timeout=120, env=env(), cwd=ROOT)
        assert res.returncode == 0, res.stderr
        counters = json.loads((out / "robots" / "s2.json").read_text())
        assert counters["events"] == [[pytest.approx(2.02), "reattached to m"]], counters["events"]
        assert counters["past_samples"] >= 200 and not counters["rejected"], counters
        runs.append((out / "trajectory.csv").read_bytes())
    assert runs[0] == runs[1]


def test_a_secured_lockstep_runs_hint_for_a_skipped_robot_is_a_command_that_joins_it(tmp_path: Path) -> None:
    """The hint names the robot's own login file: without it the robot could not even connect."""
    import shlex

    cmd, out, ep = start_launch(tmp_path, "--tls", "--skip", "s2", "--duration", "3", "--clock", "lockstep")
    log = tmp_path / "launch.log"
    with running(cmd, log) as proc:
        note = re.compile(r"lockstep waits for s2 \(--skip\) up to \d+ s: start it with `python (-m agents [^`]*)`")
        assert wait_for(lambda: note.search(log.read_text()), 60), log.read_text()
        given = shlex.split(note.search(log.read_text()).group(1))  # type: ignore[union-attr]
        assert given[-4:] == ["--connect", ep, "--credentials", str(out / "hosts" / "s2.json5")], given
        with running([sys.executable, *given, "--zenoh-config", str(no_shm_config(tmp_path)), "--out",
                      str(tmp_path / "hand")], tmp_path / "s2.log") as robot:
            assert robot.wait(timeout=60) == 0, (tmp_path / "s2.log").read_text()
        assert proc.wait(timeout=30) == 0, log.read_text()
    assert len((tmp_path / "hand" / "s2.csv").read_text().splitlines()) == 300


def run_robot(*args: str) -> subprocess.CompletedProcess[str]:
    """`python -m agents paper ARGS` with a router endpoint where none listens: it ends before it would wait."""
    return subprocess.run([sys.executable, "-m", "agents", "paper", *args, "--connect", f"tcp/127.0.0.1:{free_port()}"],
                          capture_output=True, text=True, timeout=60, env=env(), cwd=ROOT)


def test_a_login_that_is_not_the_commands_own_is_refused(tmp_path: Path) -> None:
    """The router would drop, silently, all that such a process sends: a robot with another robot's login, swarm
    fault with a robot's."""
    from launch.security import SecurityError, client_options_extra, make_credentials, write_client_file

    creds = make_credentials(tmp_path, "paper", ["m", "s1"])
    s1 = write_client_file(creds, "s1", tmp_path / "hosts" / "s1.json5")
    assert client_options_extra(s1, None, principals=["s1"])["transport/auth/usrpwd/user"] == "s1"
    with pytest.raises(SecurityError, match=r'the login of "s1", not of "operator" or "dashboard"'):
        client_options_extra(s1, None, principals=["operator", "dashboard"])
    res = run_robot("--id", "m", "--credentials", str(s1))
    assert res.returncode == 2 and res.stderr.strip() == (
        f'swarm: --credentials {s1}: the login of "s1", not of "m": the router would drop everything this process '
        "sends"), res.stderr
    # The same mistake is a usage error (exit 2) in every command, as a bad file is; 3 is kept for a missing router.
    port = free_port()
    for cmd, who in ((swarm_cmd("fault", "--clear", "--credentials", str(s1), "--connect", f"tcp/127.0.0.1:{port}"),
                      "swarm fault"),
                     ([sys.executable, "-m", "launch.clock", "--swarm", "paper", "--mode", "realtime", "--dt", "0.01",
                       "--ticks", "10", "--credentials", str(s1), "--connect", f"tcp/127.0.0.1:{port}"], "swarm")):
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env(), cwd=ROOT)
        assert res.returncode == 2 and res.stderr.strip().startswith(f"{who}: --credentials {s1}: the login of "
                                                                     '"s1"'), (cmd, res.stderr)


def test_another_processs_login_in_a_zenoh_config_file_is_refused_too(tmp_path: Path) -> None:
    """A hosts/ file is a complete client config, so a user may give it as --zenoh-config: s2 started with s1's
    ran 8 s without a word while the router dropped all it sent, and exited 0.  A login the swarm does not know
    (the user's own router's) is left to that router."""
    from launch.security import SecurityError, client_options_extra, make_credentials, write_client_file

    creds = make_credentials(tmp_path, "paper", ["m", "s1", "s2"])
    s1 = write_client_file(creds, "s1", tmp_path / "hosts" / "s1.json5")
    with pytest.raises(SecurityError, match=r'^--zenoh-config .*s1.json5: the login of "s1", not of "s2"'):
        client_options_extra(None, None, principals=["s2"], zenoh_config=s1, robots=["m", "s1", "s2"])
    with pytest.raises(SecurityError, match=r'the login of "s1", not of "operator" or "dashboard"'):
        client_options_extra(None, None, principals=["operator", "dashboard"], zenoh_config=s1, robots=["s1"])
    own = tmp_path / "own.json5"
    own.write_text('{ transport: { auth: { usrpwd: { user: "fleet", password: "x" } } } }')
    assert client_options_extra(None, None, principals=["s2"], zenoh_config=own, robots=["m", "s1", "s2"]) == {}
    assert client_options_extra(s1, None, principals=["s1"], zenoh_config=s1, robots=["s1"])  # its own: fine
    res = run_robot("--id", "s2", "--zenoh-config", str(s1))
    assert res.returncode == 2 and res.stderr.strip() == (
        f'swarm: --zenoh-config {s1}: the login of "s1", not of "s2": the router would drop everything this '
        "process sends"), res.stderr


def test_a_refused_login_ends_each_command_in_one_line(tmp_path: Path) -> None:
    """Zenoh says "unable to connect" for a wrong password as for a missing router; the dashboard used to retry
    forever, saying no router listened.  A router that answers but refuses the login is a usage error (exit 2)."""
    cmd, out, ep = start_launch(tmp_path, "--duration", "120")
    hosts = out / "hosts"
    no_shm = ("--zenoh-config", str(no_shm_config(tmp_path)))
    with running(cmd, tmp_path / "launch.log"):
        assert wait_for(lambda: router_up(out), 20), (tmp_path / "launch.log").read_text()
        bad_operator = with_password(hosts / "operator.json5", tmp_path / "bad_operator.json5", "not-it")
        bad_dashboard = with_password(hosts / "dashboard.json5", tmp_path / "bad_dashboard.json5", "not-it")
        bad_s1 = with_password(hosts / "s1.json5", tmp_path / "bad_s1.json5", "not-it")
        cases = [
            (swarm_cmd("fault", "--clear", "--connect", ep, "--credentials", str(bad_operator), *no_shm),
             f'swarm fault: the router at ["{ep}"] refused the login "operator"'),
            (swarm_cmd("dashboard", "--connect", ep, "--credentials", str(bad_dashboard), "--port",
                       str(free_port()), *no_shm), f'swarm: dashboard: the router at ["{ep}"] refused the login '
                                                 '"dashboard"'),
            ([sys.executable, "-m", "agents", SWARM, "--id", "s1", "--connect", ep, "--credentials", str(bad_s1),
              *no_shm], f'swarm: robot s1: the router at ["{ep}"] refused the login "s1"'),
            # No login at all: a router listens, so not "cannot reach a Zenoh router ... is a router listening?".
            (swarm_cmd("fault", "--clear", "--connect", ep, *no_shm),
             f'swarm fault: something answers at ["{ep}"] but opened no Zenoh session for this client: a secured '
             "router (`swarm launch --secure`) wants a login (--credentials)"),
            ([sys.executable, "-m", "agents", SWARM, "--id", "s1", "--connect", ep, *no_shm],
             f'swarm: robot s1: something answers at ["{ep}"] but opened no Zenoh session'),
        ]
        for c, line in cases:
            res = subprocess.run(c, capture_output=True, text=True, timeout=60, env=env(), cwd=ROOT)
            lines = res.stderr.strip().splitlines()
            assert res.returncode == 2 and len(lines) == 1 and lines[0].startswith(line), (c, res.stderr)
            assert "ready" not in res.stdout, res.stdout  # the dashboard's page never came up
    # The same file with no router there is still a router to wait for (exit 3), not a refused login.
    res = subprocess.run(cases[0][0], capture_output=True, text=True, timeout=60, env=env(), cwd=ROOT)
    assert res.returncode == 3 and "cannot reach a Zenoh router" in res.stderr, res.stderr
