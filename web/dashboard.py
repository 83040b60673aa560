"""The dashboard process: a viser server fed by a Zenoh client of the swarm.

Inputs (all under ``swarm/<swarm>/``): each robot's ``robot/<id>/pose`` through a one-slot ring channel
(the newest sample waits in Zenoh; the 100 Hz stream never reaches Python, only one sample per frame),
``robot/*/status`` and ``alive/*`` through ``launch.watch.SwarmWatch``.  Outputs: only
``control/<command>`` (pause, resume, reset, fault, clear_faults).  The scene is redrawn at 20 Hz (the trails in
full at 2 Hz), the panel's numbers at 5 Hz and its plots at 2 Hz.  A robot seen for the first time (on the wire,
not in the scenario) is added on the fly; a router that goes away and comes back is rejoined by Zenoh itself.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from launch.zenoh_config import DEFAULT_ENDPOINT, LoginRefusedError, client_config, load_config_file, open_session
from swarm.faults import FaultSpec
from swarm.messages import (
    CONTROL_COMMANDS,
    ControlMessage,
    Rejected,
    control_key,
    decode_control,
    decode_pose,
    pose_key,
)
from swarm.scenario import Scenario
from web import DEFAULT_HOST, DEFAULT_PORT, listen_problem
from web.model import SwarmModel, every_robot_left, initial_link_values

FRAME_HZ = 20.0
GUI_HZ = 5.0
TRAIL_HZ = 2.0  # the full trails (20 s of every robot) are most of the scene's bytes; their newest part is every frame
RETRY = 1.0  # s between attempts to reach the router
FIRST_OPEN_WAIT = 1.0  # s the first attempt may take before the page comes up


class Dashboard:
    def __init__(self, swarm: str, sc: Scenario | None, *, connect: list[str], zenoh_config: Path | None,
                 host: str, port: int, reference_sc: Scenario | None = None, labels: bool = True,
                 zenoh_extra: dict[str, Any] | None = None, stats_every: float = 0.0,
                 faults: Sequence[FaultSpec] = ()) -> None:
        self.swarm, self.sc = swarm, sc
        self.connect, self.zenoh_config, self.zenoh_extra = connect, zenoh_config, zenoh_extra
        self.host, self.port = host, port
        look = sc or reference_sc
        parents = {r.id: r.parent for r in sc.robots} if sc else {}
        starts = {r.id: r.pose for r in sc.robots} if sc else {}
        self.model = SwarmModel(parents, look.delta if look else 0.1, starts)
        # In the order the robots apply them (agents.node): the scenario's, then the command line's.
        self.fault_specs = [*(sc.faults if sc else ()), *faults]
        self.reference = look.reference if look else None
        self.duration = look.duration if look else 60.0
        self.labels = labels
        self.session: Any = None
        self.watch: Any = None
        self.pose_subs: dict[str, Any] = {}
        self.control_subs: list[Any] = []
        self.pubs: dict[str, Any] = {}
        self.sender = f"dashboard {os.getpid()}"  # its own commands, told from another dashboard's
        self.panel: Any = None
        self.rejected = 0
        self.frames = 0
        self.open_error = ""
        self.refused = False  # the router refused this login: retrying cannot help
        self.errors: dict[str, int] = {}
        self.stats_every = stats_every
        self.server: Any = None
        self.frame_seconds = 0.0
        self.foreign: set[str] = set()  # robots on the wire that the scenario given does not have

    # --- Zenoh ---

    @property
    def initial_faults(self) -> dict[str, tuple[float, ...]]:
        """The fault sliders' starting values for the links known now (``initial_link_values``)."""
        values: dict[str, tuple[float, ...]] = initial_link_values(self.fault_specs, self.model.parents())
        return values

    def open(self) -> bool:
        """One attempt to reach the router; once there, subscribe and declare the control publishers."""
        import zenoh

        from launch.watch import SwarmWatch

        try:
            session = open_session(client_config(self.connect, self.zenoh_config, self.zenoh_extra), "dashboard")
        except LoginRefusedError as exc:
            print(f"swarm: {exc}", file=sys.stderr, flush=True)
            self.refused = True
            return False
        except ConnectionError as exc:
            if str(exc) != self.open_error:
                print(f"swarm: {exc}; retrying every {RETRY:.0f} s", flush=True)
                self.open_error = str(exc)
            return False
        watch = SwarmWatch.start(session, self.swarm, dict(self.model.parents()))
        # The dashboard never stops the swarm.
        pubs = {cmd: session.declare_publisher(control_key(self.swarm, cmd)) for cmd in CONTROL_COMMANDS
                if cmd != "stop"}
        # Faults set or cleared by others (swarm fault, another dashboard): the sliders show what is in force.
        subs = [session.declare_subscriber(control_key(self.swarm, cmd), zenoh.handlers.FifoChannel(256))
                for cmd in ("fault", "clear_faults")]
        # Handed over whole (this runs in a thread of its own); the loop subscribes to the robots' poses as the
        # watch lists them.
        self.pubs, self.control_subs, self.watch = pubs, subs, watch
        self.session = session
        print(f"dashboard connected to {', '.join(self.connect)}, swarm {self.swarm}", flush=True)
        return True

    def open_in_background(self) -> threading.Thread:
        """``open`` in a thread of its own: Zenoh's open holds its caller until it gives up (~10 s for an address
        that drops the connection, e.g. a host that is down), which froze the page and deferred Ctrl-C."""
        thread = threading.Thread(target=self.open, name="dashboard open", daemon=True)
        thread.start()
        return thread

    def subscribe(self, rid: str) -> None:
        import zenoh

        if rid not in self.pose_subs and self.session is not None:
            self.pose_subs[rid] = self.session.declare_subscriber(pose_key(self.swarm, rid),
                                                                  zenoh.handlers.RingChannel(1))

    def send(self, command: str, args: dict[str, Any]) -> bool:
        """Publish an operator's command; False if it could not be (no router yet): the page then says so."""
        pub = self.pubs.get(command)
        if pub is None:
            print(f"dashboard: not connected: {command} not sent", flush=True)
            return False
        pub.put(ControlMessage(command, sender=self.sender, args=args).encode())
        print(f"dashboard: sent {command} {args or ''}".rstrip(), flush=True)
        return True

    # --- inputs ---

    def poll_poses(self, now: float) -> None:
        for rid, sub in list(self.pose_subs.items()):
            try:
                sample = sub.try_recv()
            except Exception:
                continue
            if sample is None:
                continue
            msg = decode_pose(sample.payload.to_bytes(), rid, newest_only=True)
            if isinstance(msg, Rejected):
                self.rejected += 1
                continue
            self.model.on_pose(msg, now)

    def poll_controls(self) -> None:
        """Fault commands of other senders, for the sliders (this dashboard's own come back too: left out)."""
        for sub in self.control_subs:
            while (sample := sub.try_recv()) is not None:
                cmd = decode_control(sample.payload.to_bytes())
                if not isinstance(cmd, Rejected) and cmd.sender != self.sender and self.panel is not None:
                    self.panel.observe_command(cmd.command, cmd.args)

    def poll_status(self) -> None:
        if self.watch is None:
            return
        up = self.watch.check_router()
        now = time.monotonic()
        with self.watch.lock:
            views = [(v.id, v.status, v.alive, v.ever_alive, self.watch.unreachable(v, now))
                     for v in self.watch.robots.values()]
        if up is not None:
            where = ", ".join(self.connect)
            ended = every_robot_left([None if st is None else st.state for _, st, *_ in views])
            print(f"dashboard: the Zenoh router at {where} is back" if up else
                  f"dashboard: the run has ended and its Zenoh router at {where} went with it (Ctrl-C closes the "
                  "dashboard)" if ended else
                  f"dashboard: lost its Zenoh router at {where}: robots show 'no router' until it is back", flush=True)
        for rid, status, alive, ever, unreachable in views:
            self.model.on_status(rid, status, alive, ever, unreachable)
            self.subscribe(rid)
        sc = self.sc
        foreign = [] if sc is None else [rid for rid, *_ in views if rid not in sc.tree.ids]
        if sc is not None and foreign and not self.foreign:  # said once: the scenario's path is the wrong one too
            print(f"swarm: warning: swarm {self.swarm} has robot {foreign[0]}, which scenario {sc.name} does not: "
                  "give the dashboard the swarm's own SCENARIO (and its --robots, --duration), or none, to draw the "
                  "robots as found on the wire", file=sys.stderr, flush=True)
        self.foreign.update(foreign)

    # --- the loop ---

    def run(self, stop: threading.Event) -> int:
        import viser

        from web.panel import Panel
        from web.scene import Scene

        problem = listen_problem(self.host, self.port)
        if problem is not None:
            what = "--port/--dashboard-port" if problem[1] == "port" else "--host/--dashboard-host"
            print(f"swarm: dashboard: cannot listen: {problem[0]}; choose another with {what}", file=sys.stderr,
                  flush=True)
            return 3
        # The first try before the page exists: a refused login ends here in one line, not after "ready"; a
        # router that takes longer to answer is waited for with the page up.
        opening = self.open_in_background()
        opening.join(FIRST_OPEN_WAIT)
        if self.refused:
            return 2
        if stop.is_set():
            return 0
        try:
            server = viser.ViserServer(host=self.host, port=self.port, verbose=False)
        except BaseException:
            self.close()
            raise
        self.server = server
        try:
            self.scene = Scene(server, self.model, self.reference, self.duration, show_labels=self.labels)
            self.panel = Panel(server, self.model, self.swarm, self.send, self.fault_specs)
            server.on_client_connect(self.scene.fit_view)
            print(f"dashboard ready on http://{self.host}:{server.get_port()}", flush=True)
            period, gui_period = 1.0 / FRAME_HZ, 1.0 / GUI_HZ
            next_frame = next_gui = next_trails = time.monotonic()
            next_open = next_frame + RETRY
            stats = (next_frame, time.process_time(), 0)
            while not stop.is_set():
                now = time.monotonic()
                if self.refused:
                    return 2
                if self.session is None and now >= next_open and not opening.is_alive():
                    opening = self.open_in_background()
                    next_open = now + RETRY
                self.poll_poses(now)
                gui = now >= next_gui
                if gui:
                    self.poll_status()
                    self.poll_controls()
                    next_gui = max(next_gui + gui_period, now)
                trails = now >= next_trails
                if trails:
                    next_trails = max(next_trails + 1.0 / TRAIL_HZ, now)
                try:
                    with server.atomic():
                        self.scene.update(now, trails=trails)
                        if gui:
                            self.panel.update(now, connected=self.session is not None)
                except Exception as exc:  # a bad frame must not end the dashboard: say so (once) and go on
                    self.frame_error(exc)
                self.frames += 1
                self.frame_seconds += time.monotonic() - now
                if self.stats_every > 0 and now - stats[0] >= self.stats_every:
                    stats = self.print_stats(now, stats)
                next_frame = max(next_frame + period, time.monotonic() - period)
                stop.wait(max(0.0, next_frame - time.monotonic()))
        finally:
            self.close()
            with contextlib.suppress(Exception):
                server.stop()
        return 0

    def frame_error(self, exc: Exception) -> None:
        import traceback

        key = f"{type(exc).__name__}: {exc}"
        self.errors[key] = self.errors.get(key, 0) + 1
        if self.errors[key] == 1:
            print(f"dashboard: a frame failed ({key}); going on\n{traceback.format_exc()}", flush=True)

    def print_stats(self, now: float, since: tuple[float, float, int]) -> tuple[float, float, int]:
        """One line of the dashboard's own figures since the last one (``--stats``)."""
        wall, cpu, frames = since
        n = self.frames - frames
        states = self.model.states(now)
        print(f"stats: {n / (now - wall):.1f} frames/s, frame {1e3 * self.frame_seconds / max(n, 1):.1f} ms, "
              f"cpu {100 * (time.process_time() - cpu) / (now - wall):.1f} %, robots {len(states)}, "
              f"ok {states.count('ok')}, clients {len(self.server.get_clients()) if self.server else 0}",
              flush=True)
        self.frame_seconds = 0.0
        return now, time.process_time(), self.frames

    def close(self) -> None:
        if self.watch is not None:
            self.watch.close()
        for s in [*self.pose_subs.values(), *self.control_subs, *self.pubs.values()]:
            with contextlib.suppress(Exception):
                s.undeclare()
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
        self.session = None


# --- command line ---------------------------------------------------------------------------------------


def add_dashboard_options(p: argparse.ArgumentParser) -> None:
    from swarm.formation import TOPOLOGIES
    from swarm.options import count, endpoint, port, positive_float, swarm_name

    p.add_argument("scenario", nargs="?", metavar="SCENARIO",
                   help="the running swarm's scenario (file or built-in name); without it the robots and their "
                   "parents are discovered from the wire")
    p.add_argument("--robots", type=count, metavar="N", help="as given to `swarm launch` (a generated formation)")
    p.add_argument("--topology", choices=TOPOLOGIES, help="as given to `swarm launch`")
    p.add_argument("--branching", type=count, help="as given to `swarm launch`")
    p.add_argument("--duration", type=float, metavar="S", help="as given to `swarm launch`")
    p.add_argument("--dt", type=float, metavar="S", help="as given to `swarm launch`")
    p.add_argument("--swarm", metavar="NAME", type=swarm_name,
                   help="the swarm's name (default: the scenario's, else paper)")
    p.add_argument("--connect", action="append", type=endpoint, metavar="ENDPOINT",
                   help=f"the swarm's Zenoh router (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE", help="a standard Zenoh JSON5 config to start from")
    p.add_argument("--host", default=DEFAULT_HOST,
                   help=f"address the web server listens on (default {DEFAULT_HOST}: this machine only)")
    p.add_argument("--port", type=port, default=DEFAULT_PORT, help=f"web server port (default {DEFAULT_PORT})")
    p.add_argument("--fault", action="append", default=[], metavar="LINK:ITEMS",
                   help='as given to `swarm launch` (repeatable), e.g. "*:drop=0.2": the fault sliders start '
                   "from these, applied after the scenario's faults as the robots apply them (a slider moved "
                   "without them would send their delay, jitter or drop away); without a SCENARIO a link's own fault "
                   "shows once the link is seen")
    p.add_argument("--no-labels", action="store_true", help="do not label the robots in the scene")
    p.add_argument("--stats", type=positive_float, default=0.0, metavar="S",
                   help="print the dashboard's frame rate, frame time and CPU every S seconds")
    security = _security()
    if security is not None:
        security.add_client_options(p)  # --credentials: the dashboard's login of a `swarm launch --secure` run


def _security() -> Any:
    """launch.security, if this checkout has its client options (--credentials, --tls-ca)."""
    try:
        from launch import security
    except ImportError:
        return None
    return security if hasattr(security, "add_client_options") else None


def dashboard_from_args(args: argparse.Namespace) -> Dashboard:
    from swarm.faults import FaultError, parse_fault
    from swarm.options import scenario_from_args
    from swarm.scenario import builtin_names, fault_option, load_scenario

    if not args.scenario:  # an option that would change nothing is refused: the user meant something by it
        given = next((o for o in ("robots", "topology", "branching", "duration", "dt") if getattr(args, o) is not None),
                     None)
        if given is not None:
            raise ValueError(f"--{given} describes the swarm's scenario: give its SCENARIO too (without one, the "
                             "robots are taken from the wire as they are)")
    sc = scenario_from_args(args) if args.scenario else None
    try:
        faults = [fault_option(f, sc.tree) if sc else parse_fault(f) for f in args.fault]
    except FaultError as exc:
        raise ValueError(f"--fault: {exc}") from None
    swarm = args.swarm or (sc.name if sc else "paper")
    reference_sc = None
    if sc is None and swarm in builtin_names():
        reference_sc = load_scenario(swarm)  # its path and delta; the robots come from the wire
    if args.zenoh_config is not None:
        load_config_file(args.zenoh_config)  # a bad file is a usage error, not a router to wait for
    security = _security()
    extra = None
    if security is not None and (getattr(args, "credentials", None) or getattr(args, "tls_ca", None)
                                 or args.zenoh_config is not None):
        extra = security.client_options_extra(args.credentials, args.tls_ca,
                                              principals=[security.DASHBOARD, security.OPERATOR],
                                              zenoh_config=args.zenoh_config,
                                              robots=() if sc is None else sc.tree.ids)
    return Dashboard(swarm, sc, connect=args.connect or [DEFAULT_ENDPOINT], zenoh_config=args.zenoh_config,
                     host=args.host, port=args.port, reference_sc=reference_sc, labels=not args.no_labels,
                     zenoh_extra=extra, stats_every=args.stats, faults=faults)


def run_args(args: argparse.Namespace) -> int:
    try:
        dash = dashboard_from_args(args)
    except ValueError as exc:  # ScenarioError, SecurityError, ZenohConfigError: one line naming what is wrong
        print(f"swarm: {exc}", file=sys.stderr)
        return 2
    from launch.parent_death import stop_on_signals

    stop = threading.Event()
    caught: list[int] = []
    restore = stop_on_signals(stop, caught)
    try:
        code = dash.run(stop)
    finally:
        restore()
    return 128 + caught[0] if caught and code == 0 else code  # the shell's convention: 130 for Ctrl-C
