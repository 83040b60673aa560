"""The dashboard's GUI: swarm controls, per-link fault sliders, the robots' table and the error plots."""

from __future__ import annotations

import html
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from swarm.faults import FaultError, FaultSpec, parse_fault
from web.model import (
    DEAD_STATES,
    STATE_STYLE,
    SwarmModel,
    depth_colors,
    every_robot_left,
    faded,
    fault_spec,
    hex_color,
    initial_link_values,
    links_of,
)
from web.viser_fast import assign

SLIDERS = (  # name, label, max, step
    ("delay", "Delay (s)", 2.0, 0.05),
    ("jitter", "Jitter (s)", 0.5, 0.01),
    ("drop", "Drop rate", 1.0, 0.05),
)
MAX_LEGEND = 10  # robots: more than this and the plots' legends are hidden
ALL_ROBOTS = "all robots"  # the Highlight dropdown's "none" (a robot's id has no space in it)
# While a robot is highlighted: how far the other robots' curves fade toward white, and the widths of the curves.
# Coloured by depth, the curves of a large formation's robots look alike (a depth's robots share a colour).
DIM = 0.8
WIDTH, HIGHLIGHT_WIDTH = 1.5, 2.5
PLOT_ASPECT = 1.7  # width / height of each plot
# The plots span 60 s, so a refresh every 0.5 s moves their newest point by under 1 % of their width; each refresh
# sends every robot's series (100 arrays a plot with 100 robots), which at the GUI's 5 Hz was a seventh of the
# dashboard's main thread.  They gain a point per refresh: 120 per series, 0.3 MB a refresh of 100 robots'
# three plots (at a point per GUI update, 0.7 MB: most of what the dashboard sent).
PLOT_HZ = 2.0
PANEL_WIDTH = 430  # px: the controls and the table, docked right
PLOTS_WIDTH = 430  # px: the plots, docked left

Send = Callable[[str, dict[str, Any]], bool]  # a command and its args; False: not sent (no router yet)


def _num(v: object, spec: str, scale: float = 1.0, suffix: str = "") -> str:
    if not isinstance(v, int | float) or not math.isfinite(v):
        return "–"
    return format(v * scale, spec) + suffix


FIELDS = ("delay", "jitter", "drop")  # the sliders' fields, in their order
ALL_FIELDS = frozenset(range(len(FIELDS)))


class FaultControls:
    """The link dropdown and the delay/jitter/drop sliders: each change publishes the link's full spec.

    Values are remembered per link, field by field as the robots merge them: a field a link never had set on its
    own shows (and has) the "*" value.  Every link in ``initial`` counts as set on its own in all three, zeros
    too, as does a link the sliders set: such a fault of its own overrides "*" on the robots."""

    def __init__(self, links: list[str], initial: Mapping[str, tuple[float, ...]], send: Send) -> None:
        self.links = links
        self.send = send
        self.values: dict[str, tuple[float, float, float]] = {ln: (0.0, 0.0, 0.0) for ln in links}
        self.own: dict[str, frozenset[int]] = {}  # link -> the fields (0 delay, 1 jitter, 2 drop) set on its own
        for ln, v in initial.items():
            if ln in self.values:
                self.values[ln] = (float(v[0]), float(v[1]), float(v[2]))
                if ln != "*":
                    self.own[ln] = ALL_FIELDS
        self.lock = threading.Lock()
        self.sent: list[str] = []

    @property
    def explicit(self) -> set[str]:
        """The links with a field set on their own."""
        return set(self.own)

    def shown(self, link: str) -> tuple[float, float, float]:
        """What the sliders show for ``link``: its own value of each field it set, the "*" one of the others."""
        if link == "*":
            return self.values["*"]
        own, mine, star = self.own.get(link, frozenset()), self.values[link], self.values["*"]
        return (mine[0] if 0 in own else star[0], mine[1] if 1 in own else star[1], mine[2] if 2 in own else star[2])

    def set(self, link: str, delay: float, jitter: float, drop: float) -> str | None:
        """Publish the link's new values and record them as in force; returns the fault spec sent, None when it
        could not be sent (nothing is recorded then: the panel must not show a fault the robots never got).
        FaultError for values a fault cannot have (a drop above 1, a negative delay)."""
        spec = fault_spec(link, delay, jitter, drop)
        if not self.send("fault", {"spec": spec}):
            return None
        with self.lock:
            self.values[link] = (float(delay), float(jitter), float(drop))
            if link != "*":
                self.own[link] = ALL_FIELDS
            self.sent.append(spec)
        return spec

    def clear(self) -> bool:
        """Publish a clear of every fault and record it; False (nothing recorded) when it could not be sent."""
        if not self.send("clear_faults", {}):
            return False
        self.observe_clear()
        with self.lock:
            self.sent.append("clear")
        return True

    def observe(self, spec: FaultSpec) -> bool:
        """A fault another sender (``swarm fault``, another dashboard) put in force: the link's values as the
        robots now merge them, so that the sliders show them and a slider moved later keeps them. False for a
        link that is not shown."""
        if spec.link not in self.values:
            return False
        given = frozenset(j for j, name in enumerate(FIELDS) if name in spec.fields_given)
        with self.lock:
            cur = list(self.values[spec.link])
            for j in given:
                cur[j] = float(getattr(spec, FIELDS[j]))
            self.values[spec.link] = (cur[0], cur[1], cur[2])
            if spec.link != "*" and given:
                self.own[spec.link] = self.own.get(spec.link, frozenset()) | given
        return True

    def observe_clear(self) -> None:
        """Every fault cleared by another sender."""
        with self.lock:
            self.values = {ln: (0.0, 0.0, 0.0) for ln in self.links}
            self.own.clear()

    def active(self) -> list[tuple[str, tuple[float, float, float]]]:
        """The links (and "*") with a fault in force, with their values."""
        out = []
        for ln in self.links:
            v = self.shown(ln)
            if any(v) and (ln == "*" or ln in self.own):
                out.append((ln, v))
        return out


def slider_max(faults: FaultControls, j: int, hi: float, step: float) -> float:
    """The end of slider ``j``'s range: ``hi``, or beyond it to the largest value any link has (a scenario's
    4 s delay, say), on a step.  Clamped instead, the slider would show less than is in force, and moving another
    slider would send the clamped value."""
    top = max((v[j] for v in faults.values.values()), default=0.0)
    return hi if top <= hi else max(top, round(math.ceil(round(top / step, 6)) * step, 6))


# The table's styles, once per table rather than in each of its ~800 cells (100 robots): the HTML went from ~80 to
# ~25 kB per refresh, built and sent at 5 Hz.
TABLE_STYLE = ("<style>.swarm-robots{width:100%;border-collapse:collapse;font-size:12px;"
               "font-variant-numeric:tabular-nums}.swarm-robots td,.swarm-robots th{padding:1px 4px}"
               ".swarm-robots th{font-weight:600;color:#555;text-align:left}.swarm-robots .n{text-align:right}"
               ".swarm-robots tbody tr{border-top:1px solid #eee}.swarm-robots tr.dead{opacity:0.6}"
               ".swarm-robots .p{color:#666}.swarm-robots b{font-weight:700}.swarm-robots i{font-style:normal;"
               "font-weight:600}</style>")
TABLE_HEAD = "".join(f"<th{' class=n' if right else ''}>{h}</th>" for h, right in (
    ("robot", False), ("parent", False), ("Hz", True), ("lat ms", True), ("drop", True), ("|e₁₂|", True),
    ("|e₃|", True), ("state", False)))


def robots_table(rows: list[dict[str, Any]], colors: np.ndarray) -> str:
    """The robots' table as HTML: one row per robot, its id in its depth colour, its state coloured."""
    body = []
    for i, r in enumerate(rows):
        st = str(r["state"])
        dead = st in DEAD_STATES
        color = "#9aa0a6" if dead else hex_color(colors[i])
        body.append(
            f"<tr{' class=dead' if dead else ''}><td><b style=color:{color}>&#9650;</b> {html.escape(str(r['id']))}"
            f"</td><td class=p>{html.escape(str(r['parent'] or '–'))}</td>"
            f"<td class=n>{_num(r['rate_hz'], '.0f')}</td><td class=n>{_num(r['latency_ms'], '.1f')}</td>"
            f"<td class=n>{_num(r['drop_rate'], '.0f', 100, '%')}</td><td class=n>{_num(r['e12'], '.3g')}</td>"
            f"<td class=n>{_num(r['e3'], '.3g')}</td><td><i style=color:{STATE_STYLE.get(st, '#444')}>{st}</i></td>"
            "</tr>")
    return (f"<div style='max-height:340px;overflow-y:auto'>{TABLE_STYLE}<table class=swarm-robots>"
            f"<thead><tr>{TABLE_HEAD}</tr></thead><tbody>{''.join(body)}</tbody></table></div>")


def summary_html(swarm: str, t: float, states: list[str], close_now: int, close_max: int, n_trail: int = 0) -> str:
    counts = {s: states.count(s) for s in dict.fromkeys(states)}
    chips = " ".join(
        f"<span style='color:{STATE_STYLE.get(s, '#444')};font-weight:600'>{n} {s}</span>" for s, n in counts.items())
    close_color = "#e03131" if close_now else "#2f9e44"
    return (f"<div style='font-size:13px;line-height:1.5'>"
            f"<div><b>swarm {html.escape(swarm)}</b> &nbsp; t = {_num(t, '.1f')} s &nbsp; {chips}</div>"
            f"<div>pairs closer than 2&delta;: <b style='color:{close_color}' data-testid='close-pairs'>{close_now}</b>"
            f" <span style='color:#888'>(most at once: {close_max})</span></div></div>")


class Panel:
    """Builds the GUI and refreshes its numbers and plots (call ``update`` at ~5 Hz)."""

    def __init__(self, server: Any, model: SwarmModel, swarm: str, send: Send,
                 fault_specs: Sequence[FaultSpec] = ()) -> None:
        import viser

        self.server, self.model, self.swarm, self.send = server, model, swarm, send
        self.viser = viser
        gui = server.gui
        gui.configure_theme(control_width="large", show_logo=False, show_share_button=False,
                            brand_color=(45, 110, 220))
        gui.set_panel_label(f"swarm {swarm}")
        self.summary = gui.add_html(summary_html(swarm, math.nan, [], 0, 0))
        # What became of the last command the page gave, when it did not reach the swarm, and whether the
        # dashboard has a router at all: without it every button and slider would seem to work.
        self.notice_html = gui.add_html("")
        self.notice = ""
        self.connected = True
        with gui.add_folder("Swarm"):
            pause = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE, color="blue",
                                   hint="hold the swarm's clock (every robot stops at the same tick)")
            resume = gui.add_button("Resume", icon=viser.Icon.PLAYER_PLAY, color="green")
            reset = gui.add_button("Reset", icon=viser.Icon.REFRESH, color="gray",
                                   hint="every robot back to its initial pose")
        self.swarm_buttons = (pause, resume, reset)  # of no use once every robot has left: disabled then
        pause.on_click(lambda _: self._command("pause"))
        resume.on_click(lambda _: self._command("resume"))
        reset.on_click(lambda _: self._reset())
        self.version: tuple[int, int] = (-1, -1)
        self.next_plot = 0.0  # monotonic time of the next plot refresh
        self.links: list[str] = []
        self.faults: FaultControls | None = None
        self.fault_gui: dict[str, Any] = {}
        self._fault_specs = list(fault_specs)  # the scenario's and --fault's: each link's values once it is known
        self.fault_folder = gui.add_folder("Link faults")
        self.robots_folder = gui.add_folder("Robots")
        with self.robots_folder:
            self.table = gui.add_html("")
        gui.main_panel.dock_right()
        gui.main_panel.set_width(PANEL_WIDTH)
        self.plots_panel = gui.add_panel()
        self.plots_folder = self.plots_panel.add_tab("Errors, last 60 s", icon=viser.Icon.CHART_LINE)
        self.plots_panel.dock_left()
        self.plots_panel.set_width(PLOTS_WIDTH)
        with self.plots_folder:
            # Read by update (the main loop), which redraws the plots: its own callback would run in viser's threads.
            self.highlight = gui.add_dropdown("Highlight", (ALL_ROBOTS,), initial_value=ALL_ROBOTS,
                                              hint="draw one robot's curves in its colour, over the others faded")
        self.plots: dict[str, Any] = {}
        self.plot_rev: tuple[int, int] = (-1, -1)
        self.plot_highlight = ALL_ROBOTS  # the robot the plots were drawn for

    def _command(self, command: str) -> bool:
        sent = self.send(command, {})
        self._say("" if sent else f"not connected to the swarm's router: {command} not sent")
        return sent

    def _say(self, text: str) -> None:
        self.notice = text
        self._show_notice()

    def _show_notice(self) -> None:
        lines = [] if self.connected else ["no Zenoh router yet: the swarm is not seen, and commands are not sent"]
        if self.notice:
            lines.append(self.notice)
        content = "".join(f"<div style='color:#c92a2a;font-size:12px'>{html.escape(t)}</div>" for t in lines)
        assign(self.notice_html, "content", content)

    def _reset(self) -> None:
        if self._command("reset"):
            self.model.trails.clear()

    # --- faults ---

    def _build_faults(self) -> None:
        parents = self.model.parents()
        ids = self.model.ids
        links = links_of({ids[i]: parents[ids[i]] for i in self.model.display_order()})
        if links == self.links and self.faults is not None:
            return
        # Built aside and kept only once every widget is there: a failure half-way is retried at the next update
        # instead of leaving the panel without sliders for good.
        old = self.faults
        # A link seen for the first time (a dashboard without SCENARIO learns them from the wire, a re-attachment
        # makes one) starts from the faults given for it; the links already shown keep what the sliders set.
        initial = initial_link_values(self._fault_specs, parents)
        if old is None:
            faults = FaultControls(links, initial, self.send)
        else:
            new = {ln: v for ln, v in initial.items() if ln not in old.links}
            faults = FaultControls(links, {**old.values, **new}, self.send)
            faults.own = {**{ln: f for ln, f in old.own.items() if ln in links}, **dict.fromkeys(new, ALL_FIELDS)}
        for h in self.fault_gui.values():
            h.remove()
        self.fault_gui = {}
        gui = self.server.gui
        built: list[Any] = []
        try:
            with self.fault_folder:
                link = gui.add_dropdown("Link", links, initial_value="*",
                                        hint='"*": every link; PARENT->CHILD: that link only (overrides "*")')
                built.append(link)
                sliders = {}
                for j, (name, label, hi, step) in enumerate(SLIDERS):
                    sliders[name] = gui.add_slider(label, min=0.0, max=slider_max(faults, j, hi, step), step=step,
                                                   initial_value=faults.shown("*")[j])
                    built.append(sliders[name])
                clear = gui.add_button("Clear faults", icon=self.viser.Icon.ERASER, color="red")
                built.append(clear)
                active = gui.add_html("")
        except Exception:
            for h in built:  # or the retry adds a second dropdown under the first
                h.remove()
            raise
        self.fault_gui = {"link": link, **sliders, "clear": clear, "active": active}
        self.links, self.faults = links, faults

        def load(event: Any) -> None:  # another link chosen: show its values (no command is sent)
            self._show_sliders()  # and which link they now edit: the server's choice, not the page's

        def moved(event: Any) -> None:
            if event.client is None or self.faults is None:
                return  # set by the dashboard itself (load, clear), not by a user
            try:
                sent = self.faults.set(link.value, *(float(sliders[n].value) for n, *_ in SLIDERS))
                self._say("" if sent else "not connected to the swarm's router: the fault was not sent")
            except FaultError as exc:  # typed into a number box: a drop above 1, a negative delay
                self._say(f"{exc}: not sent")
            # What is in force, each slider widened to hold it: a number typed beyond a slider's end is kept as
            # sent (and not cut back to the end at the next edit of another field), a refused one undone.
            self._show_sliders()

        def cleared(event: Any) -> None:
            assert self.faults is not None
            self._say("" if self.faults.clear() else "not connected to the swarm's router: the clear was not sent")
            self._show_sliders()

        link.on_update(load)
        for s in sliders.values():
            s.on_update(moved)
        clear.on_click(cleared)
        self._show_active()

    def observe_command(self, command: str, args: dict[str, Any]) -> None:
        """A fault or clear_faults command of another sender, seen on the wire: the sliders follow it."""
        if command == "clear_faults":
            self._fault_specs.clear()
            if self.faults is not None:
                self.faults.observe_clear()
        elif command == "fault":
            try:
                spec = parse_fault(str(args.get("spec")))
            except FaultError:
                return  # the robots refuse it too
            self._fault_specs.append(spec)  # for links not shown yet
            if self.faults is None or not self.faults.observe(spec):
                return
        else:
            return
        self._show_sliders()

    def _show_sliders(self) -> None:
        """The chosen link's values on the sliders (each widened to hold its value; no command is sent)."""
        if self.faults is None or not self.fault_gui:
            return
        shown = self.faults.shown(self.fault_gui["link"].value)
        for j, ((name, _label, hi, step), v) in enumerate(zip(SLIDERS, shown, strict=True)):
            slider = self.fault_gui[name]
            slider.max = max(float(slider.max), slider_max(self.faults, j, hi, step))
            slider.value = v
        self._show_active()

    def _show_active(self) -> None:
        if self.faults is None:
            return
        items = self.faults.active()
        editing = (f"<div style='font-size:12px'>the sliders edit <code>"
                   f"{html.escape(str(self.fault_gui['link'].value))}</code></div>")
        if not items:
            text = "<span style='color:#888;font-size:12px'>no faults in force</span>"
        else:
            text = "<div style='font-size:12px'>" + "<br>".join(
                f"<code>{html.escape(ln)}</code> delay {v[0]:.2f} s, jitter {v[1]:.2f} s, drop {v[2] * 100:.0f}%"
                for ln, v in items) + "</div>"
        self.fault_gui["active"].content = editing + text

    # --- plots ---

    def _build_plots(self) -> None:
        for p in self.plots.values():
            p.remove()
        self.plots = {}
        m = self.model
        ids = m.ids
        tracks = list(m.tracks.values())
        everyone = m.display_order()
        followers = [i for i in everyone if tracks[i].current_parent is not None]
        choices = (ALL_ROBOTS, *(ids[i] for i in everyone))
        if tuple(self.highlight.options) != choices:
            self.highlight.options = choices  # (viser goes back to the first, all robots, for a robot gone)
        chosen = str(self.highlight.value)
        legend = {"show": len(ids) <= MAX_LEGEND, "live": False}
        scales = {"x": {"time": False, "auto": True}, "y": {"auto": True, "range": {"min": {"soft": 0, "mode": 1},
                                                                                  "max": {"soft": 0.05, "mode": 1}}}}
        grid = {"stroke": "#eceef2", "width": 1}
        axes = ({"size": 30, "ticks": {"show": False}, "grid": grid},
                {"size": 48, "ticks": {"show": False}, "grid": grid})
        with self.plots_folder:
            for key, title, which in (("e12", "tracking error |(e₁, e₂)| (m)", everyone),
                                      ("e3", "heading error |e₃| (rad)", everyone),
                                      ("obs", "observer error |x̃| of the parent", followers)):
                if not which:
                    continue  # no follower (yet): no observer
                order, series = self._series(which, chosen)
                data = (np.array([0.0, 1.0]), *(np.array([np.nan, np.nan]) for _ in order))
                self.plots[key] = self.server.gui.add_uplot(
                    data=data, series=series, title=title, scales=scales, axes=axes, legend=legend,
                    cursor={"show": True, "drag": {"x": False, "y": False}}, aspect=PLOT_ASPECT,
                    padding=(14, 12, 0, 2))
                self.plots[key].which, self.plots[key].robots = order, which  # drawn, and in display order
        self.plot_rev = (m.version, m.tree_version)
        self.plot_highlight = chosen
        self.next_plot = 0.0  # new plots get their data at once

    def _series(self, which: list[int], chosen: str) -> tuple[list[int], tuple[Any, ...]]:
        """The robots of a plot in drawing order (the chosen one last, over the others) and their series: each in
        its depth's colour, or faded and thinner beside a chosen robot."""
        ids, colors = self.model.ids, depth_colors(self.model.depths())
        if chosen != ALL_ROBOTS:
            which = [i for i in which if ids[i] != chosen] + [i for i in which if ids[i] == chosen]
        return which, (self.viser.uplot.Series(label="t (s)"), *(
            self.viser.uplot.Series(label=ids[i], stroke=hex_color(
                colors[i] if chosen in (ALL_ROBOTS, ids[i]) else faded(colors[i], DIM)),
                width=HIGHLIGHT_WIDTH if ids[i] == chosen else WIDTH, points={"show": False}) for i in which))

    def _restyle_plots(self) -> None:
        """Another robot highlighted, the tree unchanged: the plots stay and only their series and the order of
        their data change, instead of three charts removed from the page and built again."""
        chosen = str(self.highlight.value)
        for plot in self.plots.values():
            plot.which, plot.series = self._series(plot.robots, chosen)
        self.plot_highlight = chosen
        self.next_plot = 0.0

    def _update_plots(self) -> None:
        m = self.model
        for key, plot in self.plots.items():
            t, v = m.plot_arrays(key)
            if len(t) < 2:
                continue
            assign(plot, "data", (t, *v[plot.which]))  # ~0.1 ms, not viser's ~3 ms (viser_fast)

    # --- refresh ---

    def update(self, now: float, connected: bool = True) -> None:
        if connected != self.connected:
            self.connected = connected
            self._show_notice()
        m = self.model
        m.colors()  # brings the tree up to date
        rev = (m.version, m.tree_version)
        if rev != self.version:
            self._build_faults()
            self.version = rev
        fresh = self.plot_rev != rev or str(self.highlight.value) != self.plot_highlight
        if self.plot_rev != rev:
            self._build_plots()
        elif fresh:
            self._restyle_plots()
        rows = m.rows(now)
        states = [str(r["state"]) for r in rows]
        over = every_robot_left(states)
        for button in self.swarm_buttons:
            assign(button, "disabled", over)
        summary = summary_html(self.swarm, m.swarm_time(now), states, m.close_now, m.close_max)
        assign(self.summary, "content", summary)
        order = m.display_order()
        assign(self.table, "content", robots_table([rows[i] for i in order], m.colors()[order]))
        # New plots get the history at once, even with no new sample (while paused they stayed empty).
        if now >= self.next_plot and (m.sample_plots(now) or fresh):
            self._update_plots()
            self.next_plot = now + 1.0 / PLOT_HZ
