"""Several hosts on one machine: network namespaces on a bridge, for tests that need a real network.

``hosts(3)`` builds, for the length of a ``with`` block::

    h1 (10.213.0.1/24, eth0) --+
    h2 (10.213.0.2/24, eth0) --+-- br0 in a 4th namespace, the switch
    h3 (10.213.0.3/24, eth0) --+

Each host has its own loopback and one veth to the switch; nothing has a route out, there is no NAT, and
the addresses live only inside these namespaces.  Faults are put on the switch, one direction of one pair
at a time, by iptables rules in the switch's FORWARD chain matched with ``-m physdev`` (bridged traffic
passes iptables there because ``net.bridge.bridge-nf-call-iptables`` is 1 in the switch's namespace):

- ``loss(src, dst, p)``: drop a random share p of the packets from src to dst (``-m statistic``);
- ``delay(src, dst, s, jitter)``: hand them to ``python -m launch.netdelay`` through NFQUEUE, which holds
  each one for s ± jitter (``--queue-bypass``: if the delayer is not running, packets pass unharmed);
- ``partition(a, b)``: drop everything between a and b, both ways.

Each is a context manager that removes its rules on the way out; closing the ``Net`` stops every process
still inside its namespaces (by PID, found with ``ip netns pids``) and deletes the namespaces, which takes
the veths, the bridge and the switch's rules with them.  The namespaces' names carry this process's PID, so
two runs never meet, and a run killed before its teardown is cleaned up by the next one (``sweep``).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

from launch.parent_death import die_with_parent

PREFIX = "swt"  # namespace names: swt<pid>-sw, swt<pid>-h1, ...
SUBNET = "10.213.0"
PROJECT = Path(__file__).resolve().parents[1]


def unavailable() -> str | None:
    """Why these tests cannot run here, or None if they can."""
    if os.geteuid() != 0:
        return "needs root (network namespaces, veth, bridge, iptables)"
    for tool in ("ip", "iptables"):
        if shutil.which(tool) is None:
            return f"`{tool}` is not installed (apt-get install -y iproute2 iptables)"
    probe = f"{PREFIX}probe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` failed: {r.stderr.strip() or r.returncode}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def netfilterqueue_missing() -> str | None:
    try:
        import netfilterqueue  # noqa: F401
    except ImportError:
        return ("PyPI netfilterqueue is not installed (apt-get install -y libnetfilter-queue-dev; "
                "pip install netfilterqueue)")
    return None


def _sh(argv: Sequence[str], check: bool = True, timeout: float = 10.0) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: exit {r.returncode}: {r.stderr.strip()}")
    return r


def _namespaces() -> list[str]:
    out = _sh(["ip", "netns", "list"], check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _pids_in(ns: str) -> list[int]:
    out = _sh(["ip", "netns", "pids", ns], check=False).stdout
    return [int(p) for p in out.split() if p.isdigit()]


def _stop_pids(pids: Sequence[int], budget: float = 3.0) -> None:
    """SIGTERM, then SIGKILL what is left after the budget: only the PIDs given."""
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGTERM)
    end = time.monotonic() + budget
    left = list(pids)
    while left and time.monotonic() < end:
        time.sleep(0.05)
        left = [p for p in left if _alive(p)]
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _delete_ns(ns: str) -> None:
    for _ in range(3):
        pids = _pids_in(ns)
        if not pids:
            break
        _stop_pids(pids)
    _sh(["ip", "netns", "del", ns], check=False)


def sweep() -> None:
    """Delete namespaces left by an earlier run of these tests that was killed before its teardown."""
    for ns in _namespaces():
        if not ns.startswith(PREFIX):
            continue
        pid = ns[len(PREFIX):].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            _delete_ns(ns)


class Proc:
    """A process started in a host, its output in a log file."""

    def __init__(self, name: str, proc: subprocess.Popen[bytes], log_path: Path, log: IO[bytes]) -> None:
        self.name, self.proc, self.log_path, self._log = name, proc, log_path, log

    @property
    def pid(self) -> int:
        return self.proc.pid

    def text(self) -> str:
        if not self._log.closed:
            self._log.flush()
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, lines: int = 15) -> str:
        return "\n".join(self.text().strip().splitlines()[-lines:])

    def wait_for(self, text: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in self.text():
                return True
            if self.proc.poll() is not None:
                return text in self.text()
            time.sleep(0.05)
        return False

    def wait(self, timeout: float) -> int:
        """The exit code; on timeout, stop it and raise with its last output."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise AssertionError(f"{self.name} did not finish within {timeout:.0f} s; its last output:\n"
                                 f"{self.tail()}") from None

    def stop(self, budget: float = 5.0) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=budget)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


class Net:
    """N hosts on a bridge; see the module's docstring.  Build with ``hosts(n)``."""

    def __init__(self, n: int, log_dir: Path) -> None:
        tag = f"{PREFIX}{os.getpid()}-{time.monotonic_ns() % 100000}"
        self.sw = f"{tag}-sw"
        self.names = [f"{tag}-h{i}" for i in range(1, n + 1)]
        self.log_dir = log_dir
        self.procs: list[Proc] = []
        self._queues = 0
        self.created: list[str] = []

    # --- building -----------------------------------------------------------------------------------

    def build(self) -> None:
        for ns in (self.sw, *self.names):
            _sh(["ip", "netns", "add", ns])
            self.created.append(ns)
            _sh(["ip", "-n", ns, "link", "set", "lo", "up"])
        _sh(["ip", "-n", self.sw, "link", "add", "br0", "type", "bridge"])
        _sh(["ip", "-n", self.sw, "link", "set", "br0", "up"])
        for i, ns in enumerate(self.names, start=1):
            _sh(["ip", "link", "add", "eth0", "netns", ns, "type", "veth", "peer", "name", self.port(i),
                 "netns", self.sw])
            _sh(["ip", "-n", self.sw, "link", "set", self.port(i), "master", "br0"])
            _sh(["ip", "-n", self.sw, "link", "set", self.port(i), "up"])
            _sh(["ip", "-n", ns, "addr", "add", f"{self.addr(i)}/24", "dev", "eth0"])
            _sh(["ip", "-n", ns, "link", "set", "eth0", "up"])
        # Bridged frames go through the switch's iptables FORWARD chain (per namespace on this kernel).
        self.exec_sw(["sysctl", "-q", "-w", "net.bridge.bridge-nf-call-iptables=1"])
        self.exec_sw(["iptables", "-P", "FORWARD", "ACCEPT"])

    def close(self) -> None:
        for p in reversed(self.procs):
            with contextlib.suppress(Exception):
                p.stop(budget=3.0)
        for ns in reversed(self.created):
            _delete_ns(ns)
        self.created = []

    # --- names ----------------------------------------------------------------------------------------

    @staticmethod
    def addr(i: int) -> str:
        """The address of host i (1-based)."""
        return f"{SUBNET}.{i}"

    @staticmethod
    def port(i: int) -> str:
        """The switch's port (veth end in the switch) of host i."""
        return f"p{i}"

    def ns(self, i: int) -> str:
        return self.names[i - 1]

    # --- running --------------------------------------------------------------------------------------

    def exec(self, i: int, argv: Sequence[str], check: bool = True, timeout: float = 20.0) -> str:
        """Run a command in host i to its end; its stdout."""
        return _sh(["ip", "netns", "exec", self.ns(i), *argv], check=check, timeout=timeout).stdout

    def exec_sw(self, argv: Sequence[str], check: bool = True) -> str:
        return _sh(["ip", "netns", "exec", self.sw, *argv], check=check).stdout

    def start(self, i: int | None, name: str, argv: Sequence[str], env: dict[str, str] | None = None) -> Proc:
        """Start a command in host i (None: the switch), output to log_dir/<name>.log."""
        ns = self.sw if i is None else self.ns(i)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        path = self.log_dir / f"{name}.log"
        log = path.open("wb")
        # Killed by the kernel if the test run dies (SIGKILL leaves no teardown); the next run's sweep deletes
        # its namespaces.
        me = os.getpid()
        proc = subprocess.Popen(["ip", "netns", "exec", ns, *argv], stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env or python_env(), start_new_session=True,
                                preexec_fn=lambda: die_with_parent(me, signal.SIGKILL))
        p = Proc(name, proc, path, log)
        self.procs.append(p)
        return p

    def python(self, i: int | None, name: str, module: str, *args: str) -> Proc:
        """``python -m module args`` in host i, this interpreter, this project first on the path."""
        return self.start(i, name, [sys.executable, "-m", module, *args])

    def swarm(self, i: int, name: str, *args: str) -> Proc:
        """The ``swarm`` command line (``swarm.cli.main``) in host i."""
        return self.start(i, name, [sys.executable, "-c", "import sys; from swarm.cli import main; sys.exit(main())",
                                    *args])

    def ping(self, src: int, dst: int, count: int = 1, timeout: float = 1.0) -> bool:
        r = _sh(["ip", "netns", "exec", self.ns(src), "ping", "-n", "-q", "-c", str(count), "-W", str(timeout),
                 "-i", "0.01", self.addr(dst)], check=False, timeout=count * timeout + 5)
        return r.returncode == 0

    def ping_stats(self, src: int, dst: int, count: int = 50, interval: float = 0.01) -> tuple[float, float]:
        """(share of pings lost, mean round trip in ms) from host src to host dst."""
        import re

        r = _sh(["ip", "netns", "exec", self.ns(src), "ping", "-n", "-q", "-c", str(count), "-i", repr(interval),
                 "-W", "2", self.addr(dst)], check=False, timeout=count * interval + 10)
        sent = re.search(r"(\d+) packets transmitted, (\d+) received", r.stdout)
        rtt = re.search(r"= [\d.]+/([\d.]+)/", r.stdout)
        if sent is None:
            raise RuntimeError(f"ping: {r.stdout.strip()} {r.stderr.strip()}")
        lost = 1 - int(sent.group(2)) / int(sent.group(1))
        return lost, float(rtt.group(1)) if rtt else float("nan")

    # --- faults (rules in the switch's FORWARD chain) ------------------------------------------------

    def _match(self, src: int, dst: int) -> list[str]:
        return ["-m", "physdev", "--physdev-in", self.port(src), "--physdev-out", self.port(dst)]

    @contextlib.contextmanager
    def rules(self, specs: Sequence[list[str]]) -> Iterator[None]:
        """Insert these FORWARD rules (first one on top), and delete them on the way out."""
        added: list[list[str]] = []
        try:
            for spec in reversed(specs):
                self.exec_sw(["iptables", "-I", "FORWARD", *spec])
                added.append(spec)
            yield
        finally:
            for spec in added:
                self.exec_sw(["iptables", "-D", "FORWARD", *spec], check=False)

    def loss(self, src: int, dst: int, p: float) -> contextlib.AbstractContextManager[None]:
        """Drop a random share p of the frames from host src to host dst."""
        return self.rules([[*self._match(src, dst), "-m", "statistic", "--mode", "random",
                            "--probability", repr(p), "-j", "DROP"]])

    def partition(self, a: int, b: int) -> contextlib.AbstractContextManager[None]:
        """Drop everything between hosts a and b, both ways."""
        return self.rules([[*self._match(a, b), "-j", "DROP"], [*self._match(b, a), "-j", "DROP"]])

    @contextlib.contextmanager
    def delay(self, src: int, dst: int, seconds: float, jitter: float = 0.0, seed: int = 1) -> Iterator[Proc]:
        """Hold each frame from src to dst for seconds ± jitter in ``launch.netdelay`` (in the switch).

        Placed after any ``loss`` rule that was entered first: frames that loss drops never reach the queue.
        """
        queue = self._queues
        self._queues += 1
        d = self.python(None, f"netdelay-{queue}", "launch.netdelay", "--queue", str(queue), "--delay",
                        repr(seconds), "--jitter", repr(jitter), "--seed", str(seed))
        try:
            if not d.wait_for("netdelay ready", 10.0):
                raise RuntimeError(f"launch.netdelay did not start:\n{d.tail()}")
            rule = [*self._match(src, dst), "-j", "NFQUEUE", "--queue-num", str(queue), "--queue-bypass"]
            self.exec_sw(["iptables", "-A", "FORWARD", *rule])
            try:
                yield d
            finally:
                self.exec_sw(["iptables", "-D", "FORWARD", *rule], check=False)
        finally:
            d.stop()


def python_env() -> dict[str, str]:
    """The environment of a child: this project first on PYTHONPATH, unbuffered output (as the launcher's)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(PROJECT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Terminated(Exception):  # noqa: N818 - like KeyboardInterrupt
    """SIGTERM arrived while hosts were up: raised so that the teardown runs."""


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum: int, frame: Any) -> None:
        raise Terminated("SIGTERM")

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def hosts(n: int, log_dir: Path) -> Iterator[Net]:
    """N hosts on a bridge for the length of the block, torn down on the way out whatever happened
    (a SIGTERM meanwhile raises ``Terminated`` so that the teardown runs too)."""
    sweep()
    net = Net(n, log_dir)
    with _sigterm_raises():
        try:
            net.build()
            yield net
        finally:
            net.close()


def describe(net: Net) -> dict[str, Any]:
    """What was built, for a failure message."""
    return {"switch": net.sw, "hosts": net.names, "rules": net.exec_sw(["iptables", "-S", "FORWARD"], check=False)}
