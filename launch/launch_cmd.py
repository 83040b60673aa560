"""``swarm launch``: a router, the clock, one process per robot (and the dashboard), watched live."""

from __future__ import annotations

import argparse
import contextlib
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any

from rich.console import Console
from rich.live import Live
from rich.markup import escape

from launch.alive import AlreadyRunning, alive_robots
from launch.out_dir import Stopped, staged_results, temporary_run_dir
from launch.out_dir import prepare as prepare_out_dir
from launch.processes import Children
from launch.results import LAUNCH_KEYS, robot_files, write_results
from launch.sim_cmd import available_memory, error_console, formation_warnings, wide_console, write_plots
from launch.table import render, swarm_tick
from launch.watch import NO_ROUTER, SwarmWatch
from launch.zenoh_config import DEFAULT_ENDPOINT, client_config, load_config_file, open_session
from swarm.faults import parse_fault
from swarm.messages import (
    LEAVING_STATES,
    LOCKSTEP_WINDOW,
    Rejected,
    decode_pose,
    decode_progress,
    pose_key,
    progress_key,
)
from swarm.options import (
    add_scenario_options,
    count,
    endpoint,
    out_folder,
    port,
    positive_float,
    scenario_from_args,
    scenario_options_argv,
)
from swarm.record import COLUMNS
from swarm.scenario import Scenario, formation_fingerprint, robot_fault_problem
from swarm.tick import tick_time
from web import DEFAULT_HOST, DEFAULT_PORT, listen_problem

ROUTER_START_TIMEOUT = 10.0
MAX_RESTARTS = 5  # per robot (restart = true): one that keeps dying is a failure, not restarted forever
# s a lockstep clock holds the swarm for a dead robot's restart (restart = true): a restart is up in 1-3 s here
AWAIT_RESTART = 20.0
# s a real-time clock waits for --skip robots (not required): those started before the launch, waiting for its
# router, retry every 0.5 s at most and then run from tick 0 too.
WELCOME_WAIT = 2.0
DASHBOARD_START_TIMEOUT = 20.0
CLOCK_START_TIMEOUT = 60.0  # s the clock waits for every robot, plus 0.5 s per robot (200 start in ~60 s here)
ROBOT_CONNECT_TIMEOUT = 60.0  # s a launched robot keeps trying the router: 200 starting at once queue for it
CLOCK_END_GRACE = 2.0  # s robots may run on after the clock's end before the launcher takes it as unheard
ROUTER_EXIT_WAIT = 0.3  # s for the process of a router whose connection just closed to be reaped


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "launch",
        help="run a scenario as a real swarm: one process per robot over Zenoh",
        description="Start a Zenoh router (unless --connect), the swarm's clock and one OS process per robot of "
        "SCENARIO, show a live table, and stop everything on Ctrl-C or at the end of the run. With --out DIR it "
        "writes DIR/trajectory.csv and DIR/summary.json as `swarm sim` does, from every robot's own record.",
    )
    add_scenario_options(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime: tick on the wall clock at 1/dt Hz (default); lockstep: as fast as possible, "
                   "deterministic, identical to `swarm sim`")
    p.add_argument("--speed", type=positive_float, help="realtime only: run X times faster than real time")
    p.add_argument("--window", type=count, metavar="K",
                   help=f"lockstep only: ticks robots may run ahead of the slowest (default {LOCKSTEP_WINDOW}; "
                   "1 = strict barrier; same result, slower)")
    p.add_argument("--out", type=out_folder, metavar="DIR",
                   help="write trajectory.csv, summary.json, logs and records here")
    p.add_argument("--plot", action="store_true",
                   help="with --out: also write fig3.png .. fig6.png of the run, as `swarm sim --plot` does")
    p.add_argument("--no-dashboard", action="store_true", help="do not start the web dashboard")
    p.add_argument("--dashboard-port", type=port, metavar="PORT",
                   help=f"the dashboard's web port (default {DEFAULT_PORT})")
    p.add_argument("--dashboard-host", metavar="HOST",
                   help="the address the dashboard listens on (default 127.0.0.1: this machine only)")
    p.add_argument("--listen", action="append", type=endpoint, metavar="ENDPOINT",
                   help=f"where the router listens (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--connect", action="append", type=endpoint, metavar="ENDPOINT",
                   help="join an existing Zenoh router instead of starting one (repeatable)")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="a standard Zenoh JSON5 config for every process (TLS, login, multi-router)")
    p.add_argument("--skip", action="append", default=[], metavar="ID",
                   help="do not start this robot (it is started elsewhere, e.g. by hand on another host)")
    p.add_argument("--fault", action="append", default=[], metavar="LINK:ITEMS",
                   help='inject a link fault, e.g. "m->s1:delay=0.5,drop=0.2" or "*:drop=0.1" (repeatable)')
    p.add_argument("--kill", action="append", default=[], metavar="ID@T",
                   help="kill robot ID with SIGKILL once it has published its pose of swarm time T s (a crash, "
                   "to test parent loss and restart; repeatable)")
    p.add_argument("--quiet", action="store_true",
                   help="no live table and no summary table at the end (warnings and errors are still shown)")
    p.add_argument("--secure", action="store_true",
                   help="one login per process and the router's access rules (docs/security.md); the credentials "
                   "go under DIR/secrets and DIR/hosts (--out DIR) or a temporary folder removed at the end")
    p.add_argument("--tls", action="store_true",
                   help="the router listens on tls/HOST:PORT (each --listen as tls/) with a certificate of a CA made "
                   "for this run (or --tls-cert/--tls-key/--tls-ca); every process trusts only that CA")
    p.add_argument("--tls-cert", type=Path, metavar="PEM", help="with --tls: your router certificate instead")
    p.add_argument("--tls-key", type=Path, metavar="PEM", help="with --tls: its private key")
    p.add_argument("--tls-ca", type=Path, metavar="PEM", help="with --tls: the CA certificate that signed it")
    p.set_defaults(run=run)


class Launch:
    def __init__(self, args: argparse.Namespace, sc: Scenario, console: Console, errors: Console) -> None:
        self.args, self.sc, self.console, self.errors = args, sc, console, errors
        self.tmp: Path | None = None
        if args.out is not None:
            self.run_dir: Path = prepare_out_dir(args.out)
        else:
            self.tmp = temporary_run_dir(sc.name)
            self.run_dir = self.tmp
        self.children = Children(self.run_dir / "logs")
        shutil.rmtree(self.run_dir / "robots", ignore_errors=True)  # records are appended to: start empty
        self.endpoints: list[str] = args.connect or args.listen or [DEFAULT_ENDPOINT]
        self.clock_start_timeout = CLOCK_START_TIMEOUT + 0.5 * len(sc.tree.ids)  # s the clock waits for the robots
        self.client_files: dict[str, Path] = {}  # principal -> its login file (--secure)
        self.tls: Any = None  # launch.security.TlsFiles (--tls)
        self.router_extra: Path | None = None
        self.stop_requested = False
        self.robots: dict[str, Any] = {}
        self.clock: Any = None
        self.failed: list[str] = []
        self.never_joined: set[str] = set()  # robots started elsewhere (--skip) of which nothing came
        self.restarts: dict[str, int] = {}
        self.kills: dict[str, float] = dict(parse_kill(k) for k in args.kill)  # robot -> swarm time to kill it
        self.killed: dict[str, float] = {}  # robot -> swarm time of its pose that triggered the kill
        self.gone: set[str] = set()  # killed by --kill and not restarted: down, but not a failure
        self.skipped_ran: dict[str, int] = {}  # lockstep: robot started elsewhere -> last tick it reported
        self.watch_session: Any = None  # the launcher's own Zenoh session (open_watch)
        self.router: Any = None  # the router this launcher started (none with --connect)
        self.outages: list[dict[str, float | None]] = []  # the router's absences: swarm times lost_at, back_at
        self.router_lost_wall = 0.0  # monotonic s when the last one began
        self.clock_ended: float | None = None  # monotonic s when the clock was seen ended while robots ran
        self.swarm_watch: SwarmWatch | None = None
        self.kill_subs: list[Any] = []
        self.watch_start = time.monotonic()

    def common(self, principal: str | None = None) -> list[str]:
        """Endpoints and config of a child; under --secure/--tls, the login of ``principal`` and the CA."""
        out = []
        for ep in self.endpoints:
            out += ["--connect", ep]
        if self.args.zenoh_config:
            out += ["--zenoh-config", str(self.args.zenoh_config)]
        if principal in self.client_files:
            out += ["--credentials", str(self.client_files[principal])]  # login, and the CA inline under --tls
        elif self.tls is not None:
            out += ["--tls-ca", str(self.tls.ca_certificate)]
        return out

    def client_extra(self, principal: str) -> dict[str, Any]:
        """The same as ``common(principal)``, for a session of the launcher itself."""
        from launch.security import client_options_extra

        cred = self.client_files.get(principal)
        ca = self.tls.ca_certificate if self.tls is not None and cred is None else None
        return client_options_extra(cred, ca)

    def setup_security(self) -> None:
        """--secure: logins for every principal and the router's access rules; --tls: certificates, tls/ endpoints.

        The launcher's own session (the live table) and the clock log in as ``clock``, the dashboard as
        ``dashboard``, each robot as its id, each with ``--credentials RUN/hosts/<principal>.json5`` (login, and
        the CA inline under --tls); ``RUN/hosts/operator.json5`` is for ``swarm fault --credentials``.
        """
        from launch import security as sec

        a = self.args
        if not a.connect and not a.tls and any(ep.startswith("tls/") for ep in self.endpoints):
            raise sec.SecurityError("--listen tls/...: give --tls too, which makes the router's certificate (or "
                                    "--tls-cert/--tls-key/--tls-ca for your own)")
        if not (a.secure or a.tls or a.tls_cert or a.tls_key or a.tls_ca):
            return
        if a.connect:
            raise sec.SecurityError("--secure/--tls secure the router this launcher starts; a secured router "
                                    "started elsewhere admits each process under its own login: start that "
                                    "swarm's robots by hand, each with its --credentials (docs/security.md)")
        if (a.tls_cert or a.tls_key or a.tls_ca) and not a.tls:
            raise sec.SecurityError("--tls-cert, --tls-key and --tls-ca go with --tls")
        router_extra: dict[str, Any] = {}
        if a.tls:
            self.endpoints = [sec.as_tls_endpoint(ep) for ep in self.endpoints]
            if a.tls_cert or a.tls_key or a.tls_ca:
                if not (a.tls_cert and a.tls_key and a.tls_ca):
                    raise sec.SecurityError("give all of --tls-cert, --tls-key and --tls-ca, or none")
                self.tls = sec.TlsFiles.from_paths(a.tls_ca, a.tls_cert, a.tls_key)
                sec.check_router_tls(self.tls, [sec.endpoint_host(ep) for ep in self.endpoints])
            else:
                hosts = dict.fromkeys([*(sec.endpoint_host(ep) for ep in self.endpoints), "127.0.0.1", "localhost"])
                self.tls = sec.make_tls(self.run_dir, list(hosts), name=self.sc.name)
            router_extra.update(sec.router_tls_extra(self.tls))
        if a.secure:
            creds = sec.make_credentials(self.run_dir, self.sc.name, list(self.sc.tree.ids))
            router_extra.update(sec.router_security_config(creds, self.sc.name))
            self.client_files = {
                who: sec.write_client_file(creds, who, self.run_dir / "hosts" / f"{who}.json5", self.endpoints,
                                           self.tls)
                for who in creds.principals
            }
        self.router_extra = sec.write_router_extra(self.run_dir, router_extra)

    def start_router(self) -> None:
        if self.args.connect:
            return
        argv = [a for ep in self.endpoints for a in ("--listen", ep)]
        if self.args.zenoh_config:
            argv += ["--zenoh-config", str(self.args.zenoh_config)]
        if self.router_extra is not None:
            argv += ["--extra", str(self.router_extra)]
        router = self.children.start("router", "launch.router", argv)
        if not self.children.wait_for_line(router, "router ready", ROUTER_START_TIMEOUT):
            raise RuntimeError(router.tail(3) or f"router did not start within {ROUTER_START_TIMEOUT:.0f} s")
        self.router = router

    def start_clock(self) -> None:
        # Lockstep must not start before robots started elsewhere have subscribed, or they miss ticks;
        # real time starts with the robots launched here and lets the others join late.
        expected = [r for r in self.sc.tree.ids if self.args.clock == "lockstep" or r not in self.args.skip]
        skipped = [r for r in self.sc.tree.ids if r in self.args.skip]
        if skipped:
            ep = self.endpoints[0]
            who = skipped[0] if len(skipped) == 1 else "ID"
            login = ""  # a secured run's login (and CA) file, without which the robot cannot connect
            if self.client_files:
                login = f" --credentials {self.client_files[who]}" if who in self.client_files else \
                    f" --credentials {self.run_dir / 'hosts'}/ID.json5"
            elif self.tls is not None:
                login = f" --tls-ca {self.tls.ca_certificate}"
            clock = " --clock lockstep" if self.args.clock == "lockstep" else ""
            command = (f"start {'it' if len(skipped) == 1 else 'each'} with `python -m agents "
                       f"{escape(shlex.join(scenario_options_argv(self.args)))} --id {who}{clock} --connect "
                       f"{ep}{escape(login)}`")
            if self.args.clock == "lockstep":
                wait = f"{self.clock_start_timeout:.0f} s"
                self.errors.print(f"lockstep waits for {', '.join(skipped)} (--skip) up to {wait}: {command}")
            else:  # a robot started by hand joins the running swarm when it starts
                joins = "joins" if len(skipped) == 1 else "join"
                self.errors.print(f"{', '.join(skipped)} (--skip) {joins} the swarm when started elsewhere: {command}")
        argv = ["--swarm", self.sc.name, "--mode", self.args.clock, "--dt", repr(self.sc.dt),
                "--ticks", str(self.sc.ticks), "--speed", repr(self.args.speed), "--window", str(self.args.window),
                "--expect", ",".join(expected), "--start-timeout", repr(self.clock_start_timeout),
                "--formation", formation_fingerprint(self.sc), *self.common("clock")]
        if self.args.clock == "lockstep" and self.sc.policy.restart:
            argv += ["--await-restart", repr(AWAIT_RESTART)]
        if self.args.clock == "realtime" and skipped:
            argv += ["--welcome", ",".join(skipped), "--welcome-wait", repr(WELCOME_WAIT)]
        self.clock = self.children.start("clock", "launch.clock", argv)

    def start_robots(self) -> None:
        for rid in self.sc.tree.ids:
            if self.stop_requested:  # Ctrl-C while a large formation starts: no more of it
                return
            if rid in self.args.skip:
                continue
            self.robots[rid] = self.start_robot(rid)

    def start_dashboard(self) -> None:
        """The live web dashboard (``python -m web``, a Zenoh client like the robots), unless --no-dashboard."""
        self.dashboard = None
        if self.args.no_dashboard:
            return
        argv = [*scenario_options_argv(self.args), *self.common("dashboard"),
                "--host", self.args.dashboard_host, "--port", str(self.args.dashboard_port)]
        for f in self.args.fault:  # or its sliders start without them, and the first move sends them away
            argv += ["--fault", f]
        self.dashboard = self.children.start("dashboard", "web", argv)

    def show_dashboard(self) -> None:
        """Print the dashboard's address once it serves (or why it does not)."""
        if self.dashboard is None:
            return
        host = self.args.dashboard_host
        url = f"http://{f'[{host}]' if ':' in host else host}:{self.args.dashboard_port}"
        if self.children.wait_for_line(self.dashboard, "dashboard ready", DASHBOARD_START_TIMEOUT,
                                       given_up=lambda: self.stop_requested):
            print(f"dashboard: {url}", flush=True)
        elif not self.stop_requested:
            why = self.dashboard.tail(2).removeprefix("swarm: ").removeprefix("dashboard: ")
            self.errors.print(f"[yellow]the dashboard did not start:[/] {escape(why)}")

    def start_robot(self, rid: str, start_pose: str | None = None, log_name: str | None = None,
                    start_tick: int | None = None) -> Any:
        argv = [*scenario_options_argv(self.args), "--id", rid, "--clock", self.args.clock,
                "--out", str(self.run_dir / "robots"),
                "--connect-timeout", repr(ROBOT_CONNECT_TIMEOUT), "--clock-wait", repr(self.clock_start_timeout + 30.0),
                *self.common(rid)]
        if self.args.clock == "lockstep":
            argv += ["--window", str(self.args.window)]
        for f in self.args.fault:  # each robot shapes its own parent link: it is given the faults of that link
            if robot_fault_problem(parse_fault(f), self.sc.tree, rid) is None:  # (the root, none)
                argv += ["--fault", f]
        if start_pose:
            argv += [f"--start-pose={start_pose}"]  # one word: a pose may start with "-"
        if start_tick is not None:
            argv += ["--start-tick", str(start_tick)]
        if log_name is None and rid in self.kills:  # its first start: a restart is not killed again
            argv += ["--crash-at", repr(self.kills[rid])]
        return self.children.start(log_name or rid, "agents", argv)

    def restart(self, rid: str, last: list[str] | None) -> None:
        """Start a dead robot again from its last recorded pose (``restart = true``; ``last``: its record's last row);
        in lockstep, whose clock holds the swarm for it, from the tick after its last recorded one too."""
        pose = start_tick = None
        if last is not None:
            pose = ",".join(last[2:5])
            if self.args.clock == "lockstep":
                start_tick = row_tick(last, self.sc.dt) + 1
        self.restarts[rid] = self.restarts.get(rid, 0) + 1
        # A restart keeps the old log beside its own.
        self.robots[rid] = self.start_robot(rid, pose, f"{rid}.restart{self.restarts[rid]}", start_tick)
        where = "its initial pose" if pose is None else ", ".join(f"{float(v):.3f}" for v in pose.split(","))
        when = "" if start_tick is None else f" at t = {float(tick_time(start_tick, self.sc.dt)):.2f} s"
        self.console.print(f"restarted robot {rid} from {where}{when}")

    def say(self, text: str, style: str) -> None:
        """A line that stays on screen: printed through the live table's console, which keeps it above the table
        (one written by another console is drawn over at the table's next refresh); under --quiet, where that
        console prints nothing, through the errors' one."""
        (self.errors if self.console.quiet else self.console).print(f"[{style}]{escape(text)}[/]")

    def death_line(self, rid: str, child: Any, rc: int) -> str:
        """One line on a robot process that ended badly: how, at which swarm time, and its last words if any."""
        t = last_record_time(self.run_dir / "robots" / f"{rid}.csv")
        if t is None and self.swarm_watch is not None:
            view = self.swarm_watch.robots.get(rid)
            t = view.status.t if view is not None and view.status is not None else None
        when = f" at t = {t:.2f} s" if t is not None else " before its first tick"
        return f"robot {rid} {exit_words(rc)}{when}{self.last_words(child)}"

    def last_words(self, child: Any) -> str:
        """"; its last output: ..." (and where the rest is, if it is kept), or nothing: a process killed by a
        signal mostly leaves none."""
        line = last_line(child)
        if line is None:
            return ""
        log = f" (its log: {child.log_path})" if self.args.out is not None else ""
        return f"; its last output: {line}{log}"

    def check_children(self) -> bool:
        """Report robots that died; True while any robot is still running."""
        running = False
        for rid, child in self.robots.items():
            rc = child.proc.poll()
            if rc is None:
                running = True
            elif rc != 0 and rid not in self.failed and rid not in self.gone:
                by_us = rid in self.killed and rid not in self.restarts
                if by_us:
                    self.console.print(f"killed robot {rid} at t = {self.killed[rid]:.2f} s (--kill)")
                else:
                    self.say(self.death_line(rid, child, rc), "red")
                last = last_record_row(self.run_dir / "robots" / f"{rid}.csv")
                ran_to_end = last is not None and row_tick(last, self.sc.dt) >= self.sc.ticks - 1  # nothing left
                if (self.sc.policy.restart and not self.stop_requested and self.restarts.get(rid, 0) < MAX_RESTARTS
                        and not ran_to_end):
                    self.restart(rid, last)
                    running = True
                elif by_us:
                    self.gone.add(rid)
                else:
                    self.failed.append(rid)
        if self.clock.proc.poll() not in (None, 0) and "clock" not in self.failed:
            self.failed.append("clock")
            self.say(f"the clock {exit_words(self.clock.proc.returncode)}{self.last_words(self.clock)}", "red")
            return False
        if running and self.outages and self.clock.proc.poll() == 0:
            # Its end announcement went out while no router carried it (a lockstep clock ends once it has seen no
            # robot for 5 s): robots that did not hear it would wait for their next tick for ever.
            if self.clock_ended is None:
                self.clock_ended = time.monotonic()
            elif time.monotonic() - self.clock_ended > CLOCK_END_GRACE:
                said = last_line(self.clock) or "exit code 0"
                self.say(f"the clock has ended ({said}) and no robot heard it without the router: stopping them",
                         "yellow")
                return False
        # Robots started elsewhere (--skip) need this router until the run's end, which the clock marks.
        return running or (bool(self.args.skip) and self.clock.proc.poll() is None)

    def check_skipped(self, final: bool = False) -> None:
        """Robots started elsewhere (--skip), whose exit codes this launcher never sees: one whose last status says
        it failed fails the run, with a line saying so; so does one whose token went without a word and, at the
        run's end (``final``), is not back (a robot cut off from the router for a while comes back by itself).
        One stopped before the end (Ctrl-C where it runs) gets a line at the end too, and fails nothing."""
        watch = self.swarm_watch
        if watch is None or not watch.router_up:  # without the router every token goes: check_router says it
            return
        now = time.monotonic()
        for rid in dict.fromkeys(self.args.skip):
            view = watch.robots.get(rid)
            state = None if view is None else view.state(now)
            unseen = view is None or (view.status is None and not view.ever_alive)
            if final and rid in self.failed and state in ("done", "stopped"):
                # Started again by hand after its failure: its last status is what counts (the README's rule).
                self.failed.remove(rid)
                self.say(f"robot {rid} (--skip, started elsewhere) failed earlier but ran again and ended {state}: "
                         "its last status counts, not a failure", "yellow")
                continue
            if final and unseen and rid not in self.skipped_ran:
                self.never_joined.add(rid)
                self.say(f"robot {rid} (--skip, started elsewhere) never joined the swarm: nothing of it reached "
                         "this router (not started, or under a login the router drops)", "yellow")
                continue
            if (final and state == "stopped" and view is not None and view.status is not None
                    and view.status.k < self.sc.ticks - 1):
                self.say(f"robot {rid} (--skip, started elsewhere) was stopped{self.skipped_when(rid, view)}, "
                         "before the run's end: by its operator, not counted as a failure", "yellow")
                continue
            if view is None or rid in self.failed or state not in ("failed", "dead" if final else "failed"):
                continue
            self.failed.append(rid)
            when = self.skipped_when(rid, view)
            if state == "failed":
                self.say(f"robot {rid} (--skip, started elsewhere) failed{when}: its own output says why", "red")
            else:
                self.say(f"robot {rid} (--skip, started elsewhere) went away{when} without a word and was not back "
                         "by the run's end: killed, or cut off from the router", "red")

    def skipped_when(self, rid: str, view: Any) -> str:
        """" at t = ... s": the last swarm time a robot started elsewhere was seen at (its status, or in lockstep
        its newer progress); " before its first tick" if it ran none; "" if none was seen."""
        seen = [] if view.status is None or view.status.k < 0 else [view.status.t]
        if rid in self.skipped_ran:
            seen.append(float(tick_time(self.skipped_ran[rid], self.sc.dt)))
        if not seen:
            return "" if view.status is None else " before its first tick"
        return f" at t = {max(seen):.2f} s"

    def rows(self) -> list[dict[str, Any]]:
        """The table's rows, with what this launcher knows of its own robots' processes: one that ended while no
        router carried its last status is done (exit code 0) or dead."""
        assert self.swarm_watch is not None, "open_watch first"
        rows = self.swarm_watch.snapshot()
        for r in rows:
            child = self.robots.get(r["id"])
            if r["state"] == NO_ROUTER and child is not None and (rc := child.proc.poll()) is not None:
                r["state"] = "done" if rc == 0 else "dead"
        return rows

    def check_router(self) -> None:
        """Say when the launcher's session loses its router, and when it has it again. Robots cannot hear each
        other meanwhile (followers take their parents as lost): the run counts as failed even if it comes back."""
        assert self.swarm_watch is not None, "open_watch first"
        up = self.swarm_watch.check_router()
        if up is None:
            return
        where, now = ", ".join(self.endpoints), time.monotonic()
        if not up:
            t = round(self.swarm_now(), 2)  # as summary.json keeps it, so that every line shows the same
            self.router_lost_wall = now
            self.outages.append({"lost_at": t, "back_at": None})
            if "router" not in self.failed:
                self.failed.append("router")
            went, rest = "went away", "until it is back"
            if self.router is not None:  # this launcher's own: it does not start it again
                with contextlib.suppress(subprocess.TimeoutExpired):
                    went = exit_words(self.router.proc.wait(timeout=ROUTER_EXIT_WAIT))
                rest = "for the rest of the run"
            self.say(f"the Zenoh router at {where} {went} at t = {t:.1f} s: robots cannot hear each other {rest}",
                     "red")
            return
        away = now - self.router_lost_wall
        lost_at = self.outages[-1]["lost_at"] or 0.0
        # No status has come through it yet: in real time the swarm's time went on meanwhile, in lockstep it stood.
        t = round(min(lost_at + (away * self.args.speed if self.args.clock == "realtime" else 0.0), self.sc.duration),
                  2)
        self.outages[-1]["back_at"] = t
        self.say(f"the Zenoh router at {where} is back at t = {t:.1f} s, after {away:.1f} s away: robots reconnect "
                 "by themselves", "green")

    def swarm_now(self) -> float:
        """The swarm's time now as the robots' statuses tell it: in real time the newest one's, moved on by the
        wall time since it came (they come 4 times a second); in lockstep, where it moves only as they tick, the
        table's."""
        assert self.swarm_watch is not None, "open_watch first"
        t = swarm_tick(self.rows()) * self.sc.dt
        if self.args.clock != "realtime":
            return t
        now = time.monotonic()
        with self.swarm_watch.lock:
            moved = [v.status.t + (now - v.status_wall) * self.args.speed for v in self.swarm_watch.robots.values()
                     if v.status is not None and v.status.state not in LEAVING_STATES]
        return min(max(moved, default=t), self.sc.duration)

    def table_note(self) -> str | None:
        watch = self.swarm_watch
        if watch is None or watch.router_up or not self.outages:
            return None
        return f"no Zenoh router since t = {self.outages[-1]['lost_at'] or 0.0:.1f} s: a row is its robot's last status"

    def kill_when_due(self, rid: str, at: float) -> Any:
        """A pose callback that SIGKILLs robot rid (once) as soon as it has published its tick of time >= at."""

        def on_pose(sample: Any) -> None:
            if rid in self.killed:
                return
            msg = decode_pose(sample.payload.to_bytes(), rid)
            child = self.robots.get(rid)
            if isinstance(msg, Rejected) or msg.t < at - 1e-9 or child is None or child.proc.poll() is not None:
                return
            self.killed[rid] = msg.t
            try:
                child.proc.kill()
            except ProcessLookupError:
                pass

        return on_pose

    def open_watch(self) -> None:
        """The launcher's own session: the live table's statuses and the --kill triggers. Opened before any
        robot starts, since a short lockstep run can be over before the dashboard says it is ready."""
        session = open_session(client_config(self.endpoints, self.args.zenoh_config, self.client_extra("clock")),
                               "launcher")
        self.watch_session = session
        running = sorted(alive_robots(session, self.sc.name) - set(self.args.skip)) if self.args.connect else []
        if running:  # a second launch of a swarm on its router: two clocks, two processes of each robot
            raise AlreadyRunning(f"swarm {self.sc.name} already runs at {', '.join(self.endpoints)}: "
                                 f"{', '.join(running)} {'is' if len(running) == 1 else 'are'} alive; stop that run "
                                 "first, or give this one another name (the scenario's name)")
        self.swarm_watch = SwarmWatch.start(session, self.sc.name, {r.id: r.parent for r in self.sc.robots})
        self.kill_subs = [session.declare_subscriber(pose_key(self.sc.name, rid), self.kill_when_due(rid, at))
                          for rid, at in self.kills.items()]
        if self.args.clock == "lockstep":
            # A robot started elsewhere says how far it ran after each batch; its statuses, 4 a second of wall
            # time, lag seconds of swarm time behind in lockstep.
            self.kill_subs += [session.declare_subscriber(progress_key(self.sc.name, rid), self.on_skipped_progress)
                               for rid in dict.fromkeys(self.args.skip)]
        self.watch_start = time.monotonic()

    def on_skipped_progress(self, sample: Any) -> None:
        msg = decode_progress(sample.payload.to_bytes())
        if not isinstance(msg, Rejected) and msg.id in self.args.skip:
            self.skipped_ran[msg.id] = max(self.skipped_ran.get(msg.id, -1), msg.k)

    def watch(self) -> None:
        """The live table until the run ends (every robot done or gone) or a stop is asked for."""
        watch, start = self.swarm_watch, self.watch_start
        assert watch is not None, "open_watch first"
        with Live(render(self.sc, self.rows(), start, self.args), console=self.console,
                  refresh_per_second=4, transient=False) as live:
            while not self.stop_requested and self.check_children():
                time.sleep(0.25)
                self.check_router()
                self.check_skipped()
                live.update(render(self.sc, self.rows(), start, self.args, self.table_note()))
            if not self.stop_requested:
                self.check_skipped(final=True)
                rows = self.rows()
                for r in rows:  # the table's last word on a robot started elsewhere that never came
                    if r["id"] in self.never_joined:
                        r["state"] = "never joined"
                live.update(render(self.sc, rows, start, self.args, self.table_note()))
        if not self.console.is_terminal:
            self.console.line()  # rich ends a terminal's table with a newline, not a pipe's or a file's

    def close_watch(self) -> None:
        if self.watch_session is None:
            return
        for s in self.kill_subs:
            s.undeclare()
        if self.swarm_watch is not None:
            self.swarm_watch.close()
        self.watch_session.close()
        self.watch_session = None

    def finish(self, wall: float) -> dict[str, Any] | None:
        """Join the robots' records into the run's results in its folder (without --out, the temporary one that
        goes at the end: the summary is printed all the same); None if no robot of its own ever started."""
        if not (self.run_dir / "robots").is_dir():
            return None
        with staged_results(self.run_dir) as stage:  # a second Ctrl-C while writing leaves no file cut short
            done = write_results(self.sc, robot_files(self.sc, [self.run_dir / "robots"]), stage, wall,
                                 extra=dict(zip(LAUNCH_KEYS, (self.args.clock, self.failed, self.killed,
                                                              self.restarts, self.outages), strict=True)))
            if done is not None and self.args.plot:
                figures = write_plots(self.sc, done[1], stage)
        if done is None:
            return None
        if self.args.plot:
            self.console.print("\n".join(f"wrote {self.run_dir / name}" for name in figures))
        return done[0]

    def cleanup(self) -> None:
        self.close_watch()
        if self.clock is not None:
            # First, while the router still runs: on SIGTERM the clock announces the run's end, which stops the
            # robots started by hand elsewhere too (killed with the router, its announcement went nowhere).
            self.children.stop([self.clock], budget=3.0)
        self.children.stop()
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)


def skipped_records_note(ids: list[str], scenario_argv: list[str], out: Path | None) -> str:
    """Why the summary has no figures for robots started elsewhere (--skip), and how to join their records in."""
    one = len(ids) == 1
    run = str(out) if out is not None else "RUN"
    report = shlex.join(["swarm", "report", *scenario_argv, run, "DIR"])
    launch = "" if out is not None else f"give the launch --out {run} too, and "
    return escape(f"{', '.join(ids)} (--skip) {'has' if one else 'have'} no record in this run's folder: started by "
                  f"hand with --out DIR, {'it records' if one else 'they record'} there; {launch}`{report}` joins "
                  f"that to this run's")


# A robot process's proportional set size, measured by `swarm bench` (11.2 MiB at 25 robots; forked from one
# zygote, the robots share the interpreter's and the libraries' pages).
ROBOT_PSS = 12 * 2**20


def robots_memory_problem(n: int) -> str | None:
    """Why this machine cannot hold ``n`` robot processes (or None): past its memory the kernel kills them."""
    need, free = n * ROBOT_PSS, available_memory()
    if free is None or need <= free:
        return None
    return (f"{n} robot processes need about {need / 2**30:.3g} GiB (~{ROBOT_PSS / 2**20:g} MiB each), more than the "
            f"{free / 2**30:.3g} GiB available: use fewer --robots, or --skip some and start them on other hosts")


def last_line(child: Any) -> str | None:
    """A child's last line of output, None if it wrote none."""
    lines = [ln.strip() for ln in child.tail().splitlines() if ln.strip()]
    return lines[-1] if lines else None


def exit_words(rc: int) -> str:
    """How a process ended, from its exit code: a negative one is the signal that killed it, named."""
    if rc >= 0:
        return f"exited with code {rc}"
    try:
        name = signal.Signals(-rc).name
    except ValueError:
        name = f"signal {-rc}"
    return f"was killed ({name})"


def last_record_row(path: Path) -> list[str] | None:
    """The last whole row of a robot's record, its fields (None: no record, or no whole row yet). Only its end is
    read: a long run's record has hundreds of thousands of rows."""
    try:
        with path.open("rb") as f:
            f.seek(max(0, f.seek(0, 2) - 4096))
            tail = f.read().decode("utf-8", errors="replace")
    except OSError:
        return None
    for line in reversed(tail.splitlines()):
        row = line.split(",")
        if len(row) == len(COLUMNS):  # a whole row: the last may be cut short by the kill
            try:
                float(row[0])
            except ValueError:
                continue
            return row
    return None


def row_tick(row: list[str], dt: float) -> int:
    """The tick of a record's row (its time is the tick's, k dt)."""
    return round(float(row[0]) / dt)


def last_record_time(path: Path) -> float | None:
    """The swarm time of the last tick in a robot's record (None: no record, or no whole row yet)."""
    row = last_record_row(path)
    return None if row is None else float(row[0])


def parse_kill(text: str) -> tuple[str, float]:
    """("ID", T) of a --kill ID@T; raises ValueError with a one-line message."""
    rid, sep, when = text.rpartition("@")
    try:
        at = float(when)
    except ValueError:
        at = float("nan")
    if not sep or not rid or not 0.0 <= at < float("inf"):
        raise ValueError(f'"{text}": expected ID@T, T a swarm time in seconds >= 0 (e.g. s1@20)')
    return rid, at


def run(args: argparse.Namespace) -> int:
    from launch.sim_cmd import print_summary

    sc = scenario_from_args(args)
    console, errors = wide_console(args.quiet), error_console()
    for w in formation_warnings(sc):
        errors.print(f"[yellow]warning:[/] {escape(w)}")
    from swarm.faults import FaultError
    from swarm.scenario import fault_option

    try:
        for f in args.fault:
            fault_option(f, sc.tree)
    except FaultError as exc:
        errors.print(f"swarm: --fault: {escape(str(exc))}")
        return 2
    for rid in args.skip:
        if rid not in sc.tree.ids:
            errors.print(f"swarm: --skip: \"{escape(rid)}\" is not a robot of {sc.name}")
            return 2
    killed_at: dict[str, str] = {}
    for k in args.kill:
        try:
            rid, at = parse_kill(k)
        except ValueError as exc:
            errors.print(f"swarm: --kill: {escape(str(exc))}")
            return 2
        if rid in killed_at:  # its restart is not killed again (restart = true): the second would not happen
            errors.print(f"swarm: --kill {escape(k)}: {escape(rid)} is killed already (--kill "
                         f"{escape(killed_at[rid])}); a robot is killed once")
            return 2
        killed_at[rid] = k
        if rid not in sc.tree.ids or rid in args.skip:
            errors.print(f"swarm: --kill: \"{escape(rid)}\" is not a robot this launcher starts")
            return 2
        last = float(tick_time(sc.ticks - 1, sc.dt))
        if at > last + 1e-9:  # a kill lands on a tick: none is left to land on
            errors.print(f"swarm: --kill {escape(k)}: the run's last tick is at t = {last:.12g} s")
            return 2
    # An option that would change nothing is refused: the user meant something by it.
    wrong_clock = "--speed" if args.clock == "lockstep" and args.speed is not None else \
        "--window" if args.clock == "realtime" and args.window is not None else None
    if wrong_clock:
        other = "realtime" if wrong_clock == "--speed" else "lockstep"
        errors.print(f"swarm: {wrong_clock} is for --clock {other} (this run's clock is {args.clock})")
        return 2
    given = [o for o, v in (("--dashboard-port", args.dashboard_port), ("--dashboard-host", args.dashboard_host))
             if v is not None]
    if args.no_dashboard and given:
        errors.print(f"swarm: {given[0]} is for the dashboard, which --no-dashboard leaves out")
        return 2
    args.dashboard_port = DEFAULT_PORT if args.dashboard_port is None else args.dashboard_port
    args.dashboard_host = DEFAULT_HOST if args.dashboard_host is None else args.dashboard_host
    taken = None if args.no_dashboard else listen_problem(args.dashboard_host, args.dashboard_port)
    if taken is not None:  # before anything starts: a run without the dashboard asked for is not this one
        fix = "another --dashboard-port" if taken[1] == "port" else "another --dashboard-host"
        errors.print(f"swarm: the dashboard cannot listen: {escape(taken[0])}; choose {fix}, or --no-dashboard")
        return 2
    args.speed = 1.0 if args.speed is None else args.speed
    args.window = LOCKSTEP_WINDOW if args.window is None else args.window
    if args.zenoh_config is not None:
        try:
            load_config_file(args.zenoh_config)  # every process gets this file: refuse it once, here
        except ValueError as exc:
            errors.print(f"swarm: {escape(str(exc))}")
            return 2
    if args.plot and args.out is None:
        errors.print("swarm: --plot writes the figures into --out DIR: give one")
        return 2
    if args.connect and args.listen:
        errors.print("swarm: --listen is where the router this launcher starts listens, --connect joins a router "
                     "instead: give one or the other")
        return 2
    problem = robots_memory_problem(sum(rid not in args.skip for rid in sc.tree.ids))
    if problem is not None:
        errors.print(f"swarm: {escape(problem)}")
        return 2
    launch = Launch(args, sc, console, errors)
    from launch.security import SecurityError

    try:
        launch.setup_security()
    except SecurityError as exc:
        errors.print(f"swarm: {escape(str(exc))}")
        launch.cleanup()
        return 2

    stopped_by: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        launch.stop_requested = True
        stopped_by.append(signum)

    # SIGHUP: the terminal closed (or ssh dropped); stop the run as on Ctrl-C, keeping what it recorded.
    stop_signals = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
    old = {sig: signal.signal(sig, on_signal) for sig in stop_signals}
    t0 = time.perf_counter()
    code = 0
    refused = False  # before any robot started: nothing to say of --out
    try:
        # A stop signal during the start-up ends it there: in lockstep the robots would otherwise run seconds of
        # swarm time while the dashboard comes up.
        for step in (launch.start_router, launch.open_watch, launch.start_dashboard, launch.start_clock,
                     launch.start_robots, launch.show_dashboard):
            if launch.stop_requested:
                break
            step()
        n = len(launch.robots)
        if not launch.stop_requested:
            console.print(f"swarm {sc.name}: {n} robot{'' if n == 1 else 's'}, clock {args.clock}, "
                          f"router {', '.join(launch.endpoints)}; Ctrl-C stops")
        if "operator" in launch.client_files:
            op = launch.client_files["operator"]
            gone = " (removed when this run ends: use --out DIR to keep it)" if launch.tmp is not None else ""
            print(f"operator's credentials: {op}{gone}\n  e.g. swarm fault --clear --swarm {sc.name} "
                  f"--connect {launch.endpoints[0]} --credentials {op}", file=sys.stderr, flush=True)
        if not launch.stop_requested:
            launch.watch()
        if launch.stop_requested:
            console.print("stopping")
            code = 128 + (stopped_by[0] if stopped_by else signal.SIGINT)  # the shell's convention: 130 for Ctrl-C
    except AlreadyRunning as exc:
        errors.print(f"swarm: {escape(str(exc))}")
        code = 2
        refused = True
    except (RuntimeError, ConnectionError) as exc:
        errors.print(f"swarm: {escape(str(exc))}")
        code = 3
    finally:
        launch.children.stop(list(launch.robots.values()))
        wall = time.perf_counter() - t0
        wrote_nothing_said = False
        # The run is over: a stop signal now stops the writing of its results (the earlier run's stay in --out).
        # Under the commands' default handlers staged_results does that without leaving a file half written.
        for sig, handler in old.items():
            signal.signal(sig, handler)
        try:
            summary = launch.finish(wall)
        except (KeyboardInterrupt, Stopped) as exc:
            signum = exc.signum if isinstance(exc, Stopped) else signal.SIGINT
            report = ["swarm", "report", *scenario_options_argv(args), str(args.out), "--out", str(args.out)]
            join = "" if args.out is None else f" (`{shlex.join(report)}` joins them)"
            errors.print(f"swarm: stopped by {signal.Signals(signum).name} while writing the run's results: none "
                         f"written; the robots' own records are in {escape(str(launch.run_dir / 'robots'))}"
                         f"{escape(join)}")
            summary, code = None, 128 + signum
            wrote_nothing_said = True
        except (OSError, ValueError) as exc:  # a full disk, a record cut short: the robots' files stay
            errors.print(f"swarm: --out {args.out}: cannot write the run's results ({escape(str(exc))}); the "
                         f"robots' own records are in {launch.run_dir / 'robots'}")
            summary, code = None, code or 1
            wrote_nothing_said = True
        finally:
            for sig in stop_signals:  # its clean-up is done in order, whatever comes
                signal.signal(sig, on_signal)
            launch.cleanup()
            for sig, handler in old.items():
                signal.signal(sig, handler)
    if summary is not None:
        print_summary(console, summary)
        if args.out is not None:
            console.print(f"wrote {args.out / 'trajectory.csv'} and {args.out / 'summary.json'}")
        elsewhere = [r for r in dict.fromkeys(args.skip) if not (launch.run_dir / "robots" / f"{r}.csv").exists()]
        if elsewhere:
            console.print(skipped_records_note(elsewhere, scenario_options_argv(args), args.out))
    elif args.out is not None and not wrote_nothing_said and not refused:
        # Said even under --quiet: the folder the user asked for holds no results.
        why = "it starts none: --skip" if len(set(args.skip)) == len(sc.tree.ids) else \
            "stopped before any did" if launch.stop_requested else "none ran one"
        errors.print(f"[yellow]warning:[/] no trajectory.csv or summary.json in --out {escape(str(args.out))}: no "
                     f"robot of this launcher recorded a tick ({why}); the logs are in "
                     f"{escape(str(args.out / 'logs'))}")
    for o in launch.outages:
        until = "the end" if o["back_at"] is None else f"t = {o['back_at']:.1f} s"
        errors.print(f"[yellow]warning:[/] no Zenoh router from t = {o['lost_at'] or 0.0:.1f} s to {until}: the robots "
                     "could not hear each other meanwhile, and the run counts as failed")
    if launch.failed and code == 0:
        code = 1
    return code
