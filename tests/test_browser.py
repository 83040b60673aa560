"""The live dashboard in a real browser: headless Chromium (Playwright) on the dashboard of a real swarm.

The paper swarm runs in real time (`swarm launch paper --speed 1`, which starts the dashboard itself) on free
loopback ports; the test also subscribes to the swarm's pose and status keys to check what the buttons and
sliders did to the robots.  The last test runs its own dashboard against a swarm that is stopped and started
again.  Needs /usr/bin/chromium and the playwright package (never `playwright install`); without them the
tests skip saying why, except under CI (the CI variable set), where they fail.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import os
import re
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.procs import alive, free_port, running, swarm_cmd, wait_for

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
ROBOTS = ("m", "s1", "s2")
TIMEOUT_MS = 60_000  # SwiftShader renders on the CPU, beside the swarm: generous


def require_browser() -> None:
    problems = []
    if not CHROMIUM.exists():
        problems.append(f"{CHROMIUM} is missing (apt-get install chromium)")
    if importlib.util.find_spec("playwright") is None:
        problems.append("the playwright package is missing (pip install playwright; never `playwright install`)")
    if problems:
        why = "; ".join(problems)
        if os.environ.get("CI"):
            pytest.fail(f"the browser tests must run in CI, but {why}")
        pytest.skip(why)


# --- the test's own view of the swarm -------------------------------------------------------------------


@dataclass
class Tap:
    """Subscribes to the swarm's pose and status keys: each robot's newest tick and status message."""

    port: int
    ticks: dict[str, int] = field(default_factory=dict)
    poses: dict[str, deque[tuple[float, float, float]]] = field(default_factory=dict)  # the last 5 s of each
    status: dict[str, Any] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        import zenoh

        from launch.zenoh_config import client_config

        self.session = zenoh.open(client_config([f"tcp/127.0.0.1:{self.port}"]))
        self.subs = [
            self.session.declare_subscriber("swarm/paper/robot/*/pose", self._on_pose),
            self.session.declare_subscriber("swarm/paper/robot/*/status", self._on_status),
        ]

    def _on_pose(self, sample: Any) -> None:
        from swarm.messages import PoseMessage, decode_pose

        msg = decode_pose(sample.payload.to_bytes())
        if isinstance(msg, PoseMessage):
            with self.lock:
                self.ticks[msg.id] = msg.k
                self.poses.setdefault(msg.id, deque(maxlen=500)).append(msg.q)

    def _on_status(self, sample: Any) -> None:
        from swarm.messages import StatusMessage, decode_status

        msg = decode_status(sample.payload.to_bytes())
        if isinstance(msg, StatusMessage):
            with self.lock:
                self.status[msg.id] = msg

    def snapshot(self) -> dict[str, int]:
        with self.lock:
            return dict(self.ticks)

    def all_ticking(self) -> bool:
        a = self.snapshot()
        time.sleep(0.3)
        b = self.snapshot()
        return all(b.get(r, -1) > a.get(r, -1) >= 0 for r in ROBOTS)

    def drop_rates(self, seconds: float) -> dict[str, float]:
        """Each link's drop rate over ``seconds`` of wall time, from its child's status counters: of the
        parent's ticks in that time, the share that did not reach the controller.  (The parent's tick rate
        would not do: a parent running behind schedule sends fewer samples a second, and loses none.)"""
        with self.lock:
            a = dict(self.status)
        time.sleep(seconds)
        with self.lock:
            b = dict(self.status)
        out = {}
        for parent, child in (("m", "s1"), ("s1", "s2")):
            assert b[child].t - a[child].t > 0.5 * seconds, f"{child} did not tick"
            ticks, got = (b[child].counters[c] - a[child].counters[c]
                          for c in ("parent_ticks", "parent_ticks_delivered"))
            assert ticks > 0.5 * seconds / 0.01, (child, ticks)  # the paper's dt: its parent's ticks came
            out[f"{parent}->{child}"] = 1 - got / ticks
        return out

    def close(self) -> None:
        for s in self.subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        self.session.close()


# --- fixtures -------------------------------------------------------------------------------------------


@dataclass
class Swarm:
    url: str
    tap: Tap
    launcher: Any
    log: Path


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="module")
def swarm(browser: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Swarm]:
    """`swarm launch paper` in real time with its dashboard, on free ports; everything stopped at the end."""
    tmp = tmp_path_factory.mktemp("browser")
    port, web_port = free_port(), free_port()
    log = tmp / "launch.log"
    cmd = swarm_cmd("launch", "paper", "--speed", "1", "--duration", "400", "--quiet", "--out", str(tmp / "run"),
                    "--listen", f"tcp/127.0.0.1:{port}", "--dashboard-port", str(web_port))
    with running(cmd, log) as launcher:
        url = f"http://127.0.0.1:{web_port}"
        assert wait_for(lambda: f"dashboard: {url}" in log.read_text(), 90), log.read_text()
        tap = Tap(port)
        try:
            assert wait_for(tap.all_ticking, 60), log.read_text()
            yield Swarm(url, tap, launcher, tmp)
        finally:
            tap.close()


def open_page(browser: Any, url: str) -> Any:
    ctx = browser.new_context(viewport={"width": 1280, "height": 800})  # smaller: SwiftShader draws on the CPU
    page = ctx.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(url)
    page.wait_for_selector("canvas")
    page.get_by_role("button", name="Pause").wait_for()
    page.add_style_tag(content=".mantine-Notification-root{display:none !important}")
    return page


@pytest.fixture(scope="module")
def page(browser: Any, swarm: Swarm) -> Iterator[Any]:
    p = open_page(browser, swarm.url)
    try:
        yield p
    finally:
        p.context.close()


def summary(page: Any) -> tuple[float, str]:
    """The swarm time and the state counts of the panel's summary line."""
    text = page.get_by_text(re.compile(r"t = [-\d.–]+ s")).first.inner_text()
    m = re.search(r"t = ([\d.]+) s", text)
    return (float(m.group(1)) if m else float("nan")), text


def table_rows(page: Any) -> dict[str, list[str]]:
    """The robots' table: id -> its cells (robot, parent, Hz, latency, drop, |e12|, |e3|, state)."""
    rows = page.evaluate("() => Array.from(document.querySelectorAll('tbody tr'))"
                         ".map(tr => Array.from(tr.cells).map(td => td.innerText.trim()))")
    return {cells[0].lstrip("▲ ").strip(): cells for cells in rows if cells}


def canvas_pixels(page: Any) -> np.ndarray:
    from PIL import Image

    png = page.locator("canvas").first.screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


# --- tests ----------------------------------------------------------------------------------------------


def test_page_loads_connects_and_names_every_robot(page: Any) -> None:
    for rid in ROBOTS:
        page.get_by_text(rid, exact=True).first.wait_for()  # its label in the scene
    assert wait_for(lambda: set(ROBOTS) <= set(table_rows(page)), 30)
    rows = table_rows(page)
    assert rows["s1"][1] == "m" and rows["s2"][1] == "s1"
    assert wait_for(lambda: summary(page)[1].count(" ok") == 1 and "3 ok" in summary(page)[1], 30), summary(page)
    for name in ("Pause", "Resume", "Reset", "Clear faults"):
        assert page.get_by_role("button", name=name).is_visible()
    assert page.get_by_role("slider").count() == 3
    assert page.get_by_text("tracking error", exact=False).first.is_visible()
    assert page.get_by_text("observer error", exact=False).first.is_visible()


def plot_series(page: Any) -> list[list[list[Any]]]:
    """Each plot's series as the page's uPlot charts draw them: [label, width, colour], the time axis left out."""
    return page.evaluate("() => Object.values((window.__viserTestpoints || {}).uplots || {}).map(tp => "
                         "tp.chart.series.slice(1).map((s, i) => [s.label, s.width, "
                         "typeof s.stroke === 'function' ? s.stroke(tp.chart, i + 1) : s.stroke]))")


def test_highlighting_a_robot_draws_its_curves_over_the_others(page: Any) -> None:
    page.get_by_role("combobox", name="Highlight").click()
    page.get_by_role("option", name="s1", exact=True).click()

    def highlighted() -> bool:
        charts = plot_series(page)
        return len(charts) == 3 and all(c[-1][:2] == ["s1", 2.5] and all(w == 1.5 for _, w, _ in c[:-1])
                                        for c in charts)

    assert wait_for(highlighted, 20), plot_series(page)
    colours = {label: colour for chart in plot_series(page) for label, _, colour in chart}
    page.get_by_role("combobox", name="Highlight").click()
    page.get_by_role("option", name="all robots", exact=True).click()
    assert wait_for(lambda: all(w == 1.5 for c in plot_series(page) for _, w, _ in c), 20), plot_series(page)
    # The others had faded: drawn again in their own colours now.
    after = {label: colour for chart in plot_series(page) for label, _, colour in chart}
    assert after["s1"] == colours["s1"], (colours, after)
    assert after["m"] != colours["m"] and after["s2"] != colours["s2"], (colours, after)


def test_the_scene_moves_with_the_robots(page: Any) -> None:
    time.sleep(1.0)
    a = canvas_pixels(page)
    t_a = summary(page)[0]
    assert wait_for(lambda: summary(page)[0] > t_a + 1.5, 20)
    time.sleep(0.5)
    b = canvas_pixels(page)
    changed = np.mean(np.any(np.abs(a - b) > 24, axis=-1))
    assert changed > 1e-4, f"only {changed:.2e} of the pixels changed"


def test_pause_stops_the_ticks_and_resume_restarts_them(page: Any, swarm: Swarm) -> None:
    tap = swarm.tap
    page.get_by_role("button", name="Pause").click()
    assert wait_for(lambda: "3 paused" in summary(page)[1], 20), summary(page)  # every robot says it holds
    held = tap.snapshot()
    time.sleep(2.0)
    assert tap.snapshot() == held, (held, tap.snapshot())
    page.get_by_role("button", name="Resume").click()
    assert wait_for(lambda: all(tap.snapshot()[r] > held[r] + 50 for r in ROBOTS), 20), (held, tap.snapshot())
    assert wait_for(lambda: "3 ok" in summary(page)[1], 20), summary(page)


def test_reset_view_goes_back_to_this_browsers_own_framing(browser: Any, swarm: Swarm) -> None:
    """viser's "Reset View" (its configuration panel) goes back to the view framed for this browser's canvas, not
    to the one framing shared by all browsers, made for a square canvas."""
    page = open_page(browser, swarm.url)  # a browser of its own: framed for its canvas as it connects
    try:
        page.get_by_role("button", name="Pause").click()  # a still scene: the pixels change with the camera alone
        assert wait_for(lambda: "3 paused" in summary(page)[1], 20), summary(page)
        time.sleep(1.5)
        fitted = canvas_pixels(page)
        box = page.locator("canvas").first.bounding_box()
        x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + 300, y + 150, steps=20)  # the user turns the camera
        page.mouse.up()

        def changed(a: np.ndarray, b: np.ndarray) -> float:
            """The share of pixels of a that no pixel of b within one pixel matches: a turn of the camera moves
            the lines by many pixels, a camera put back to within a pixel only their edges.  Compared pixel by
            pixel, those edges alone were 0.7-1.2 % of the canvas beside two busy loops, against 6 % for a
            smaller turn, and the fresh-clone CI once failed at 0.21 of it."""
            h, w = a.shape[:2]
            pad = np.pad(b, ((1, 1), (1, 1), (0, 0)), mode="edge")
            near = np.min([np.max(np.abs(a - pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]), axis=-1)
                           for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
            return float(np.mean(near > 24))

        def settled() -> np.ndarray:
            """The canvas once two screenshots 0.5 s apart agree: the camera's moves are animated, and SwiftShader
            renders on the CPU beside the swarm, so a fixed wait may catch one unfinished."""
            last = canvas_pixels(page)
            for _ in range(20):
                time.sleep(0.5)
                now = canvas_pixels(page)
                if changed(last, now) < 0.001:
                    return now
                last = now
            return last

        moved = settled()
        assert changed(fitted, moved) > 0.01, changed(fitted, moved)
        page.locator(".tabler-icon-adjustments").first.click()  # "Configuration & diagnostics"
        page.get_by_role("button", name="Reset View").click()
        page.locator(".tabler-icon-adjustments, .tabler-icon-arrow-back").first.click()  # back to the panel
        back = settled()
        # Beside two busy loops: back 0.06-0.11 of what the turn changed; to the square framing (the old Reset
        # View) 0.9.
        assert changed(fitted, back) < 0.3 * changed(fitted, moved), (changed(fitted, back), changed(fitted, moved))
    finally:
        page.get_by_role("button", name="Resume").click()
        wait_for(lambda: "3 ok" in summary(page)[1], 20)
        page.context.close()


def test_a_drop_slider_raises_that_links_drop_rate_only(page: Any, swarm: Swarm) -> None:
    before = swarm.tap.drop_rates(3.0)
    assert before["m->s1"] < 0.05 and before["s1->s2"] < 0.05, before
    page.get_by_role("combobox", name="Link").click()  # (the plots' Highlight dropdown is one too)
    page.get_by_role("option", name="m->s1", exact=True).click()
    # The page sends its choice to the dashboard, which says when it has it: a slider moved before would edit "*".
    page.get_by_text(re.compile(r"the sliders edit\s+m->s1")).wait_for()
    slider = page.locator('[role="slider"][aria-valuemax="1"]')  # the drop rate (delay: 2 s, jitter: 0.5 s)
    slider.focus()
    for _ in range(10):
        slider.press("ArrowRight")
    assert slider.get_attribute("aria-valuenow") == "0.5"
    page.get_by_text(re.compile(r"m->s1\s+delay 0\.00 s, jitter 0\.00 s, drop 50%")).wait_for()  # listed as active
    time.sleep(1.0)
    during = swarm.tap.drop_rates(5.0)
    assert 0.38 < during["m->s1"] < 0.62, during
    assert during["s1->s2"] < 0.05, during
    # The panel measures it too (over its last 4 s).
    assert wait_for(lambda: 35 <= float(table_rows(page)["s1"][4].rstrip("%") or 0) <= 65, 15), table_rows(page)
    page.get_by_role("button", name="Clear faults").click()
    assert slider.get_attribute("aria-valuenow") == "0"
    time.sleep(1.0)
    after = swarm.tap.drop_rates(3.0)
    assert after["m->s1"] < 0.05 and after["s1->s2"] < 0.05, after


def test_reset_puts_every_robot_back_at_its_initial_pose(page: Any, swarm: Swarm) -> None:
    from swarm.scenario import load_scenario

    start = {r.id: r.pose for r in load_scenario("paper").robots}

    def closest() -> dict[str, float]:
        """Each robot's closest approach to its initial pose over its last 5 s of poses."""
        with swarm.tap.lock:
            q = {r: np.array(swarm.tap.poses[r]) for r in ROBOTS}
        return {r: float(np.hypot(q[r][:, 0] - start[r][0], q[r][:, 1] - start[r][1]).min()) for r in ROBOTS}

    assert wait_for(lambda: min(closest().values()) > 0.1, 30), closest()  # far from where they began
    page.get_by_role("button", name="Reset").click()
    assert wait_for(lambda: max(closest().values()) < 0.03, 10), closest()  # each was back (and drives on)
    assert swarm.tap.all_ticking()


def test_closing_the_browser_leaves_the_swarm_running(browser: Any, swarm: Swarm) -> None:
    other = open_page(browser, swarm.url)
    other.context.close()
    time.sleep(1.0)
    assert swarm.tap.all_ticking()
    assert swarm.launcher.poll() is None
    log = (swarm.log / "run" / "logs" / "dashboard.log").read_text()
    assert "dashboard ready" in log and "Traceback" not in log, log


def test_the_dashboard_rejoins_a_restarted_swarm(browser: Any, tmp_path: Path) -> None:
    port, web_port = free_port(), free_port()

    def launch(name: str) -> Any:
        return running(swarm_cmd("launch", "paper", "--no-dashboard", "--quiet", "--duration", "300",
                                 "--listen", f"tcp/127.0.0.1:{port}"), tmp_path / f"{name}.log")

    dash_cmd = [sys.executable, "-m", "web", "paper", "--duration", "300", "--connect", f"tcp/127.0.0.1:{port}",
                "--port", str(web_port)]
    with contextlib.ExitStack() as stack:
        first = stack.enter_context(contextlib.ExitStack())
        first.enter_context(launch("first"))
        dash = stack.enter_context(running(dash_cmd, tmp_path / "dashboard.log"))
        assert wait_for(lambda: "dashboard ready" in (tmp_path / "dashboard.log").read_text(), 60)
        page = open_page(browser, f"http://127.0.0.1:{web_port}")
        stack.callback(page.context.close)
        assert wait_for(lambda: "3 ok" in summary(page)[1] and summary(page)[0] > 1.0, 60), summary(page)
        first.close()  # the router and every robot stop
        assert wait_for(lambda: " ok" not in summary(page)[1], 30), summary(page)
        assert dash.poll() is None
        restarted = time.monotonic()
        stack.enter_context(launch("second"))
        assert wait_for(lambda: "3 ok" in summary(page)[1], 60), summary(page)
        t1 = summary(page)[0]
        assert t1 < time.monotonic() - restarted + 2.0, "the panel still shows the first run's time"
        assert wait_for(lambda: summary(page)[0] > t1 + 1.0, 20), summary(page)
        assert alive(dash.pid)
