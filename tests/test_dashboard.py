"""The dashboard's logic without a browser: colours by depth, close pairs, fault specs from the sliders, rates,
states, trails and plots (web.model), the GUI's fault controls and table (web.panel), and the scene and panel
built on a real viser server with 100 robots, to check that its node count does not grow with the robots."""

from __future__ import annotations

import math
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from launch.rates import RATE_WINDOW
from swarm.faults import FaultError, FaultSpec, link_spec, parse_fault
from swarm.messages import PoseMessage, StatusMessage
from swarm.scenario import load_scenario, with_generated_formation
from web import model as wm
from web.model import (
    RateWindow,
    SwarmModel,
    TrailBank,
    close_pairs,
    depth_color,
    depth_colors,
    depths_of,
    drop_rate,
    fault_spec,
    heading_wxyz,
    initial_link_values,
    links_of,
    robot_state,
)
from web.panel import FaultControls, robots_table, summary_html


def pose(rid: str, k: int, x: float, y: float, *, dt: float = 0.01, th: float = 0.0,
         e: tuple[float, float, float] = (0.0, 0.0, 0.0), g: tuple[float, float, float] | None = None,
         o: tuple[float, float, float] | None = None) -> PoseMessage:
    return PoseMessage(id=rid, k=k, t=k * dt, w=time.time(), q=(x, y, th), u=(0.1, 0.0), e=e,
                       g=g if g is not None else (x, y, th), o=o)


def status(rid: str, parent: str | None, k: int, *, dt: float = 0.01, state: str = "ok",
           **counters: float) -> StatusMessage:
    return StatusMessage(id=rid, parent=parent, state=state, k=k, t=k * dt, counters=dict(counters))


# --- colours by depth -----------------------------------------------------------------------------------


def test_paper_depths_are_the_trees_and_each_depth_has_its_own_colour() -> None:
    sc = load_scenario("paper")
    m = SwarmModel({r.id: r.parent for r in sc.robots}, sc.delta)
    assert m.depths().tolist() == sc.tree.depth().tolist() == [0, 1, 2]
    colors = m.colors()
    assert colors.shape == (3, 3) and colors.dtype == np.uint8
    assert len({tuple(c) for c in colors}) == 3


@pytest.mark.parametrize("topology", ["chain", "tree", "star"])
def test_generated_formations_colour_robots_of_one_depth_alike(topology: str) -> None:
    sc = with_generated_formation(load_scenario("paper"), topology, 30)
    m = SwarmModel({r.id: r.parent for r in sc.robots}, sc.delta)
    depths = m.depths()
    assert depths.tolist() == sc.tree.depth().tolist()
    colors = m.colors()
    for d in set(depths.tolist()):
        same = colors[depths == d]
        assert (same == same[0]).all()
    root = int(np.flatnonzero(depths == 0)[0])
    assert all(tuple(colors[root]) != tuple(c) for c in colors[depths > 0])


def test_the_colour_ramp_spans_deep_chains_without_leaving_it() -> None:
    top = 99
    ramp = [depth_color(d, top) for d in range(1, top + 1)]
    assert ramp[0] == tuple(int(v) for v in wm.DEPTH_ANCHORS[1])
    assert ramp[-1] == tuple(int(v) for v in wm.DEPTH_ANCHORS[-1])
    assert len(set(ramp)) > 50
    assert depth_colors([]).shape == (0, 3)


def test_depths_follow_current_parents_and_survive_unknown_parents_and_cycles() -> None:
    assert depths_of({"m": None, "a": "m", "b": "a", "c": "m"}) == {"m": 0, "a": 1, "b": 2, "c": 1}
    assert depths_of({"x": "ghost", "y": "x"}) == {"x": 0, "y": 1}  # the parent is not (yet) known
    d = depths_of({"p": "q", "q": "p"})  # a transient cycle during a re-attachment: finite, no hang
    assert set(d) == {"p", "q"} and all(v >= 0 for v in d.values())


# --- close pairs ----------------------------------------------------------------------------------------


def test_a_pair_is_close_only_when_nearer_than_two_delta() -> None:
    delta = 0.1
    xy = np.array([[0.0, 0.0], [0.19, 0.0], [1.0, 1.0], [1.2001, 1.0], [5.0, 5.0]])
    assert close_pairs(xy, delta).tolist() == [[0, 1]]
    xy[4] = (0.0, 0.05)  # now 0-4 and 1-4 too
    assert sorted(map(tuple, close_pairs(xy, delta).tolist())) == [(0, 1), (0, 4), (1, 4)]


def test_close_pairs_ignore_robots_without_a_position() -> None:
    xy = np.array([[0.0, 0.0], [np.nan, np.nan], [0.05, 0.0]])
    assert close_pairs(xy, 0.1).tolist() == [[0, 2]]
    assert close_pairs(np.zeros((1, 2)), 0.1).shape == (0, 2)


def test_many_robots_use_a_kd_tree_with_the_same_answer() -> None:
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 20, size=(700, 2))
    big = {tuple(p) for p in close_pairs(xy, 0.1).tolist()}
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    a, b = np.nonzero(np.triu(d < 0.2, k=1))
    assert big == set(zip(a.tolist(), b.tolist(), strict=True)) and big


def test_the_model_counts_close_pairs_with_dead_robots_bodies_and_leaves_finished_ones_out() -> None:
    m = SwarmModel({"m": None, "s1": "m", "s2": "s1"}, 0.1)
    now = 100.0
    for rid, x in (("m", 0.0), ("s1", 0.15), ("s2", 0.3)):
        m.on_pose(pose(rid, 10, x, 0.0), now)
        m.on_status(rid, None, alive=True, ever_alive=True)
    pairs, flag = m.update_close_pairs(now)
    assert m.close_now == 2 and flag.tolist() == [True, True, True]
    m.on_status("s2", None, alive=False, ever_alive=True)  # s2 died where it stood: its body is still there
    assert m.states(now)[2] == "dead"
    pairs, flag = m.update_close_pairs(now)
    assert pairs.tolist() == [[0, 1], [1, 2]] and flag.tolist() == [True, True, True]
    m.on_status("s2", status("s2", "s1", 10, state="done"), alive=False, ever_alive=True)  # its run is over
    pairs, flag = m.update_close_pairs(now)
    assert pairs.tolist() == [[0, 1]] and flag.tolist() == [True, True, False]
    assert m.close_max == 2


# --- faults from the sliders ----------------------------------------------------------------------------


def test_the_slider_spec_parses_back_to_the_same_values() -> None:
    text = fault_spec("m->s1", 0.5, 0.05, 0.3)
    spec = parse_fault(text)
    assert (spec.link, spec.delay, spec.jitter, spec.drop) == ("m->s1", 0.5, 0.05, 0.3)
    assert spec.fields_given == {"delay", "jitter", "drop"}
    star = parse_fault(fault_spec("*", 0.0, 0.0, 0.2))
    assert star.link == "*" and star.drop == 0.2
    # A link's own values override "*" field by field, zeros included.
    merged = link_spec([star, parse_fault(fault_spec("m->s1", 0.0, 0.0, 0.0))], "m", "s1")
    assert merged is not None and merged.drop == 0.0
    assert link_spec([star], "s1", "s2").drop == 0.2  # type: ignore[union-attr]


def test_slider_values_are_rounded_and_bad_ones_refused() -> None:
    assert parse_fault(fault_spec("*", 0.30000000000000004, 0, 0)).delay == 0.3
    with pytest.raises(FaultError):
        fault_spec("m-s1", 0, 0, 0.1)
    with pytest.raises(FaultError):
        fault_spec("*", 0, 0, 1.5)


def test_the_dropdown_lists_star_then_every_link() -> None:
    sc = load_scenario("paper")
    assert links_of({r.id: r.parent for r in sc.robots}) == ["*", "m->s1", "s1->s2"]


def test_initial_slider_values_come_from_the_scenarios_faults() -> None:
    parents = {"m": None, "s1": "m", "s2": "s1"}
    faults = [FaultSpec(link="*", drop=0.1), FaultSpec(link="s1->s2", delay=0.4, given=frozenset({"delay"}))]
    v = initial_link_values(faults, parents)
    assert v == {"*": (0.0, 0.0, 0.1), "s1->s2": (0.4, 0.0, 0.1)}  # m->s1 has no fault of its own: it follows *
    fc = FaultControls(links_of(parents), v, lambda c, a: True)
    assert fc.shown("m->s1") == (0.0, 0.0, 0.1) and [ln for ln, _ in fc.active()] == ["*", "s1->s2"]
    zero = initial_link_values([*faults, FaultSpec(link="m->s1", given=frozenset({"drop"}))], parents)
    assert zero["m->s1"] == (0.0, 0.0, 0.0)  # its own drop=0 overrides the * drop on the robots
    assert "m->s1" in FaultControls(links_of(parents), zero, lambda c, a: True).explicit


def test_a_link_without_a_fault_of_its_own_follows_the_star_sliders_as_on_the_robots() -> None:
    parents = {"m": None, "s1": "m", "s2": "s1"}
    given = [parse_fault("*:drop=0.2")]
    fc = FaultControls(links_of(parents), initial_link_values(given, parents), lambda c, a: True)
    star = parse_fault(fc.set("*", 0.1, 0.0, 0.2))
    assert fc.shown("s1->s2") == (0.1, 0.0, 0.2) and [ln for ln, _ in fc.active()] == ["*"]
    own = parse_fault(fc.set("s1->s2", *fc.shown("s1->s2")[:2], 0.3))  # its drop slider moved
    robot = link_spec([*given, star, own], "s1", "s2")
    assert robot is not None and (robot.delay, robot.drop) == (0.1, 0.3)  # the * delay kept


def test_the_launch_s_faults_reach_the_dashboard_s_sliders_and_survive_a_slider_move(tmp_path: Path) -> None:
    import argparse

    from launch.cli import build_parser
    from launch.launch_cmd import Launch
    from web.dashboard import add_dashboard_options, dashboard_from_args

    args = build_parser().parse_args(["launch", "paper", "--fault", "*:drop=0.2", "--fault", "m->s1:delay=0.3",
                                      "--out", str(tmp_path / "run"), "--dashboard-port", "18080"])
    sc = load_scenario("paper")
    launch = Launch(args, sc, None, None)  # type: ignore[arg-type]
    started: list[tuple[str, str, list[str]]] = []
    launch.children.start = lambda name, module, argv: started.append((name, module, list(argv)))  # type: ignore
    launch.start_dashboard()
    [(name, module, argv)] = started
    assert (name, module) == ("dashboard", "web")
    p = argparse.ArgumentParser()
    add_dashboard_options(p)
    dash = dashboard_from_args(p.parse_args(argv))
    assert dash.initial_faults == {"*": (0.0, 0.0, 0.2), "m->s1": (0.3, 0.0, 0.2)}
    fc = FaultControls(["*", "m->s1", "s1->s2"], dash.initial_faults, lambda c, a: True)
    spec = fc.set("*", 0.1, *fc.shown("*")[1:])  # the * delay slider moved
    robots = [*sc.faults, *(parse_fault(f) for f in args.fault), parse_fault(spec)]  # as agents.node applies them
    s2 = link_spec(robots, "s1", "s2")
    assert s2 is not None and (s2.delay, s2.drop) == (0.1, 0.2)


def test_a_dashboard_fault_option_is_checked_against_the_formation() -> None:
    import argparse

    from web.dashboard import add_dashboard_options, dashboard_from_args

    p = argparse.ArgumentParser()
    add_dashboard_options(p)
    with pytest.raises(ValueError, match=r"--fault: .*s9"):
        dashboard_from_args(p.parse_args(["paper", "--fault", "m->s9:drop=0.1"]))
    found = dashboard_from_args(p.parse_args(["--fault", "*:delay=0.5"]))  # no scenario: "*" alone
    assert found.initial_faults == {"*": (0.5, 0.0, 0.0)}


@pytest.mark.parametrize("option", [["--robots", "4"], ["--topology", "tree"], ["--duration", "5"], ["--dt", "0.02"]])
def test_a_dashboard_without_scenario_refuses_the_scenarios_options(option: list[str]) -> None:
    import argparse

    from web.dashboard import add_dashboard_options, dashboard_from_args

    p = argparse.ArgumentParser()
    add_dashboard_options(p)
    with pytest.raises(ValueError, match=rf"^{option[0]} describes the swarm's scenario: give its SCENARIO too"):
        dashboard_from_args(p.parse_args(option))


@pytest.mark.parametrize("seconds", ["0", "-1", "nan"])
def test_a_dashboard_stats_period_must_be_positive(seconds: str, capsys: pytest.CaptureFixture[str]) -> None:
    from launch.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["dashboard", "--stats", seconds])
    assert "argument --stats: must be > 0" in capsys.readouterr().err


def test_a_dashboard_port_or_host_it_cannot_listen_on_is_named() -> None:
    import socket

    from web import listen_problem

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert listen_problem("127.0.0.1", port) == (f"port {port} of 127.0.0.1 is in use", "port")
    assert listen_problem("127.0.0.1", port) is None
    assert listen_problem("192.0.2.1", port) == ("192.0.2.1 is not an address of this machine", "host")  # (TEST-NET-1)


def test_fault_controls_publish_one_full_spec_per_change_and_clear() -> None:
    sent: list[tuple[str, dict[str, object]]] = []
    fc = FaultControls(["*", "m->s1", "s1->s2"], {}, lambda c, a: sent.append((c, a)) is None)
    fc.set("*", 0.2, 0.0, 0.0)
    assert fc.shown("s1->s2") == (0.2, 0.0, 0.0)  # not set on its own: shows "*"
    spec = fc.set("m->s1", 0.0, 0.0, 0.5)
    assert sent[-1] == ("fault", {"spec": spec})
    assert parse_fault(spec).drop == 0.5
    assert fc.shown("m->s1") == (0.0, 0.0, 0.5) and fc.shown("s1->s2") == (0.2, 0.0, 0.0)
    assert [ln for ln, _ in fc.active()] == ["*", "m->s1"]
    fc.clear()
    assert sent[-1] == ("clear_faults", {})
    assert fc.active() == [] and fc.shown("m->s1") == (0.0, 0.0, 0.0)


# --- rates, states, trails ------------------------------------------------------------------------------


def test_rate_window_measures_over_the_window_and_restarts() -> None:
    w = RateWindow(window=2.0)
    for i in range(60):
        w.add(i * 0.1, i * 10.0)  # 100 per second
    assert w.rate() == pytest.approx(100.0)
    assert w.samples[0][0] >= 5.9 - 2.0 - 0.1 - 1e-9
    w.add(5.9, 590.0)  # no time passed (paused): ignored
    assert w.rate() == pytest.approx(100.0)
    w.add(0.1, 3.0)  # time and count went back: a restart
    assert math.isnan(w.rate())


def test_drop_rate_is_the_share_of_parent_samples_not_delivered() -> None:
    assert drop_rate(50.0, 100.0) == pytest.approx(0.5)
    assert drop_rate(101.0, 100.0) == 0.0
    assert math.isnan(drop_rate(50.0, float("nan"))) and math.isnan(drop_rate(5.0, 0.0))


def test_the_model_measures_one_links_drop_rate_from_the_childs_counters() -> None:
    m = SwarmModel({"m": None, "s1": "m", "s2": "s1"}, 0.1)
    for j in range(40):  # 4 s of statuses every 0.1 s: m ticks at 100/s, s1 gets half, s2 all of s1's
        k = 10 * j
        m.on_status("m", status("m", None, k, ticks=k + 1), True, True)
        m.on_status("s1", status("s1", "m", k, ticks=k + 1, parent_ticks=k, parent_ticks_delivered=k // 2), True, True)
        m.on_status("s2", status("s2", "s1", k, ticks=k + 1, parent_ticks=k, parent_ticks_delivered=k), True, True)
    assert m.drop_rate("s1") == pytest.approx(0.5, abs=0.01)
    assert m.drop_rate("s2") == pytest.approx(0.0, abs=0.01)
    assert math.isnan(m.drop_rate("m"))


def test_a_parent_running_behind_schedule_is_not_read_as_drops() -> None:
    # s1 falls 0.5 s behind over the window, then sends its ticks late: s2, on time, gets 3.5 s of s1's ticks
    # in 4 s of its own, and loses none of them.
    m = SwarmModel({"m": None, "s1": "m", "s2": "s1"}, 0.1)
    for j in range(41):
        k = 10 * j
        k1 = int(k * 3.5 / 4)  # the newest tick s1 has run by s2's tick k
        m.on_status("s1", status("s1", "m", k1, ticks=k1 + 1, parent_ticks=k1, parent_ticks_delivered=k1), True, True)
        m.on_status("s2", status("s2", "s1", k, ticks=k + 1, delivered=k1, parent_ticks=k1,
                                 parent_ticks_delivered=k1), True, True)
    assert m.drop_rate("s2") == pytest.approx(0.0, abs=1e-9)


def test_rates_keep_one_pose_sample_per_rate_step_and_restart_with_the_robot() -> None:
    m = SwarmModel({"m": None}, 0.1)
    for k in range(500):  # 5 s at 100 Hz
        m.on_pose(pose("m", k, 0.0, 0.0), 1000.0 + k * 0.01)
    assert m.tick_rate("m", 1000.0 + 4.99) == pytest.approx(100.0)
    kept = m.tracks["m"].wall_ticks.samples
    assert len(kept) <= RATE_WINDOW / wm.RATE_STEP + 2
    assert all(b[0] - a[0] >= wm.RATE_STEP - 1e-9 for a, b in zip(kept, list(kept)[1:], strict=False))
    m.on_pose(pose("m", 3, 0.0, 0.0), 1005.0)  # restarted: its time went back
    assert list(m.tracks["m"].wall_ticks.samples) == [(1005.0, 3.0)]


def test_after_a_pause_the_tick_rate_counts_only_the_ticks_since_the_resume() -> None:
    """Pause, then Resume 10 s later: the rate's window reached back to before the pause, and the Hz column read
    ~10 Hz for a robot ticking at 100 Hz, climbing back over the next 4 s."""
    m = SwarmModel({"m": None}, 0.1)
    wall, k = 1000.0, 0
    for _ in range(100):  # 5 s at 100 Hz, one sample a dashboard frame (20 Hz)
        m.on_pose(pose("m", k, 0.0, 0.0), wall)
        wall, k = wall + 0.05, k + 5
    assert m.tick_rate("m", wall) == pytest.approx(100.0)
    wall += 10.0  # paused: no pose sample, the swarm's time held (k too)
    assert m.tick_rate("m", wall) == 0.0
    seen = []
    for _ in range(20):  # 1 s after the resume
        m.on_pose(pose("m", k, 0.0, 0.0), wall)
        seen.append(m.tick_rate("m", wall))
        wall, k = wall + 0.05, k + 5
    shown = [r for r in seen if not math.isnan(r)]
    assert shown and all(r == pytest.approx(100.0, rel=0.05) for r in shown), seen  # right, or nothing
    assert all(not math.isnan(r) for r in seen[12:]), seen  # from 0.6 s on: once its samples span 0.5 s


def test_a_stall_of_the_dashboard_keeps_the_robots_rates() -> None:
    """The dashboard itself stalls for 1.5 s (its process busy) while the robot ticks on: the next sample's k has
    moved on with the wall clock, so the rate is still right at once (it used to read '-' for half a second)."""
    m = SwarmModel({"m": None}, 0.1)
    wall, k = 1000.0, 0
    for _ in range(100):  # 5 s at 100 Hz, one sample a dashboard frame (20 Hz)
        m.on_pose(pose("m", k, 0.0, 0.0), wall)
        wall, k = wall + 0.05, k + 5
    wall, k = wall + 1.5, k + 150  # no sample seen for 1.5 s, 150 ticks run meanwhile
    m.on_pose(pose("m", k, 0.0, 0.0), wall)
    assert m.tick_rate("m", wall) == pytest.approx(100.0, rel=0.05)


def test_a_robot_ticking_at_2_hz_has_its_rate_shown() -> None:
    """A robot at dt = 0.5 s sends a pose sample every 0.5 s, give or take: each wait beyond RATE_GAP must not
    restart its rate's window (it would read '-' for ever)."""
    m = SwarmModel({"m": None}, 0.1)
    wall = 1000.0
    seen = []
    for k in range(20):
        m.on_pose(pose("m", k, 0.0, 0.0, dt=0.5), wall)
        seen.append(m.tick_rate("m", wall))
        wall += 0.5 + (0.04 if k % 2 else -0.03)
    assert all(r == pytest.approx(2.0, rel=0.1) for r in seen[4:]), seen
    wall += 10.0  # a pause: the window starts afresh at the next sample
    m.on_pose(pose("m", 20, 0.0, 0.0, dt=0.5), wall)
    assert math.isnan(m.tick_rate("m", wall))


@pytest.mark.parametrize(("alive", "ever", "st", "age", "expected"), [
    (True, True, "ok", 0.1, "ok"),
    (True, True, "ok", 3.0, "stale"),
    (True, True, "stale", 0.1, "stale"),  # braking: its parent's samples stopped
    (True, True, "lost", 0.1, "lost"),  # its parent is gone; it is alive (as in the launcher's table)
    (True, True, "lost", 3.0, "stale"),  # and silent since
    (True, True, "hold", 0.1, "hold"),  # braking behind a parent that brakes or stands
    (True, True, "hold", 3.0, "stale"),  # and silent since
    (True, True, "paused", 3.0, "paused"),
    (False, True, "ok", 0.1, "dead"),  # its token went away
    (False, False, None, 5.0, "dead"),  # never seen alive and silent
    (False, True, "done", 2.0, "done"),
    (False, True, "done", 0.1, "done"),  # its token went just after its last word
    (True, True, "done", 0.1, "ok"),  # restarted: the old word is stale
    (True, True, "done", 2.0, "done"),  # said so, token not yet gone
    (False, True, "stopped", 2.0, "stopped"),
    (False, False, None, None, "waiting"),
])
def test_robot_states(alive: bool, ever: bool, st: str | None, age: float | None, expected: str) -> None:
    assert robot_state(alive=alive, ever_alive=ever, status_state=st, sample_age=age) == expected


def test_trails_keep_twenty_seconds_at_their_spacing_and_restart() -> None:
    bank = TrailBank(2, spacing=0.5, horizon=20.0)
    for k in range(3001):
        t = k * 0.01
        bank.add(np.array([t, t]), np.array([[float(k), 0.0], [0.0, float(k)]]), np.array([True, k < 1000]))
    a, b = bank.points(0), bank.points(1)
    assert a[-1, 0] == pytest.approx(30.0) and a[0, 0] >= 10.0 - 1e-9
    assert np.all(np.diff(a[:, 0]) >= 0.5 - 1e-9) and len(a) == 41
    assert b[-1, 0] == pytest.approx(9.5) and len(b) == 20  # its samples stopped at 10 s
    newest, has = bank.newest()
    assert has.all() and newest[0].tolist() == [3000.0, 0.0]
    bank.add(np.array([1.0, np.nan]), np.array([[7.0, 7.0], [0.0, 0.0]]), np.array([True, False]))  # a restart
    assert bank.points(0).tolist() == [[1.0, 7.0, 7.0]] and len(bank.points(1)) == 20


def test_trail_segments_join_consecutive_points_of_one_robot_only() -> None:
    bank = TrailBank(2, spacing=1.0, horizon=10.0)
    for t in range(4):
        bank.add(np.full(2, float(t)), np.array([[t, 0.0], [t, 5.0]]), np.array([True, t < 2]))
    segs, cols = bank.segments(np.array([[200, 0, 0], [0, 0, 200]], dtype=np.uint8))
    assert segs.shape == (4, 2, 2) and cols.shape == (4, 2, 3)
    assert segs[:, 0, 1].tolist() == [0.0, 0.0, 0.0, 5.0]  # three of robot 0, one of robot 1
    assert (segs[:, 1, 0] - segs[:, 0, 0] == 1.0).all()
    assert cols[2, 1].tolist() == pytest.approx(wm.faded((200, 0, 0), 0.1).tolist())  # the newest, least faded
    assert cols[0, 0, 1] > cols[2, 1, 1]  # the oldest is the most faded toward white


def test_the_trail_heads_join_the_trails_last_sent_to_the_bodies() -> None:
    bank = TrailBank(2, spacing=1.0, horizon=10.0)
    colors = np.array([[200, 0, 0], [0, 0, 200]], dtype=np.uint8)
    for t in range(3):
        bank.add(np.full(2, float(t)), np.array([[t, 0.0], [t, 5.0]]), np.array([True, True]))
    sent, _ = bank.segments(colors)
    since = bank.added.copy()
    for t in range(3, 6):  # robot 0 moves on; robot 1's samples stop
        bank.add(np.full(2, float(t)), np.array([[t, 0.0], [t, 5.0]]), np.array([True, False]))
    tips = np.array([[5.4, 0.0], [2.2, 5.0]])
    heads, robot = bank.tail_segments(since, tips, np.array([True, True]))
    assert robot.tolist() == [0, 0, 0, 0, 1]
    assert heads[:3, :, 0].tolist() == [[2.0, 3.0], [3.0, 4.0], [4.0, 5.0]]  # from the newest point sent
    assert heads[3].tolist() == [[5.0, 0.0], [5.4, 0.0]] and heads[4].tolist() == [[2.0, 5.0], [2.2, 5.0]]
    now, _ = bank.segments(colors)
    assert len(now) == len(sent) + 3  # what was sent and the heads' trail part are the whole trail
    _, robot = bank.tail_segments(since, tips, np.array([False, True]))
    assert robot.tolist() == [0, 0, 0, 1]  # no body, no segment to it
    for t in (1.0, 2.0):  # robot 0 restarts (its time went back): its new trail alone
        bank.add(np.array([t, np.nan]), np.array([[9.0, t], [0.0, 0.0]]), np.array([True, False]))
    heads, robot = bank.tail_segments(since, tips, np.array([False, False]))
    assert robot.tolist() == [0] and heads[0].tolist() == [[9.0, 1.0], [9.0, 2.0]]


def test_trail_spacing_keeps_every_trail_within_the_budget() -> None:
    sc = with_generated_formation(load_scenario("paper"), "chain", 100)
    m = SwarmModel({r.id: r.parent for r in sc.robots}, sc.delta)
    for k in range(0, 2501, 5):  # 25 s at 100 Hz, seen every 5 ticks
        for i, rid in enumerate(m.ids):
            m.on_pose(pose(rid, k, 0.001 * k, float(i)), 1000 + k * 0.01)
        m.sample_trails()
    segs, cols = m.trail_segments()
    assert len(segs) > 100 * 50
    assert len(segs) <= wm.TRAIL_BUDGET + len(m.ids) and segs.shape[1:] == (2, 2) and cols.shape[1:] == (2, 3)
    assert (cols >= 0).all() and (cols <= 255).all()


# --- what the scene and the panel get -------------------------------------------------------------------


def test_links_ghosts_and_headings() -> None:
    m = SwarmModel({"m": None, "s1": "m"}, 0.1, starts={"m": (0.0, 0.0, 0.0), "s1": (-1.0, 0.0, 0.0)})
    q, has = m.poses()
    assert has.tolist() == [True, True] and q[1, 0] == -1.0  # start poses before any sample
    m.on_pose(pose("m", 5, 1.0, 2.0, g=(9.0, 9.0, 0.0)), 1.0)
    m.on_pose(pose("s1", 5, 0.0, 2.0, g=(0.5, 2.0, 0.3)), 1.0)
    assert m.link_segments().tolist() == [[[0.0, 2.0], [1.0, 2.0]]]
    g, has_g = m.targets()
    assert has_g.tolist() == [False, True] and g[1].tolist() == [0.5, 2.0, 0.3]  # no ghost for the root
    w = heading_wxyz(np.array([0.0, math.pi / 2]))
    assert w[0].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert w[1] == pytest.approx([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])


def test_rows_and_plots() -> None:
    m = SwarmModel({"m": None, "s1": "m"}, 0.1)
    m.on_pose(pose("m", 100, 0, 0, e=(0.3, 0.4, -0.2)), 10.0)
    m.on_pose(pose("s1", 100, 1, 0, e=(0.0, 0.1, 0.05), o=(0.1, 0.2, 0.2)), 10.0)
    m.on_status("m", None, True, True)
    m.on_status("s1", status("s1", "m", 100, latency_p50_ms=1.5), True, True)
    rows = {r["id"]: r for r in m.rows(10.1)}
    assert rows["m"]["e12"] == pytest.approx(0.5) and rows["m"]["e3"] == pytest.approx(0.2)
    assert rows["s1"]["parent"] == "m" and rows["s1"]["latency_ms"] == 1.5 and rows["s1"]["state"] == "ok"
    assert m.sample_plots() and not m.sample_plots()  # nothing new at the same swarm time
    m.on_pose(pose("m", 120, 0, 0), 10.2)
    assert m.sample_plots()
    t, obs = m.plot_arrays("obs")
    assert t.tolist() == [1.0, 1.2] and obs.shape == (2, 2)
    assert math.isnan(obs[0, 0]) and obs[1, 0] == pytest.approx(0.3)  # m has no observer; s1's |o| = 0.3
    m.on_pose(pose("m", 3, 0, 0), 11.5)  # the swarm restarted (s1 not yet): the history goes
    assert m.swarm_time(11.5) == pytest.approx(0.03) and m.swarm_time() == pytest.approx(1.0)
    m.sample_plots(11.5)
    assert m.plot_arrays("e12")[0].tolist() == [pytest.approx(0.03)]


def test_an_unknown_robot_on_the_wire_is_added() -> None:
    m = SwarmModel({}, 0.1)
    v = m.version
    m.on_status("r7", status("r7", "r3", 1), True, True)
    m.on_pose(pose("r3", 1, 0, 0), 1.0)
    assert m.ids == ["r7", "r3"] and m.version == v + 2
    assert m.parents() == {"r7": "r3", "r3": None} and m.depths().tolist() == [1, 0]


def test_robots_found_on_the_wire_are_shown_in_tree_order() -> None:
    m = SwarmModel({}, 0.1)
    for rid, parent in (("s10", "s1"), ("m", None), ("s2", "m"), ("s1", "m")):
        m.on_status(rid, status(rid, parent, 1), True, True)
    assert [m.ids[i] for i in m.display_order()] == ["m", "s1", "s2", "s10"]
    v = m.tree_version
    m.colors()
    assert m.tree_version == v  # nothing changed
    m.on_status("s10", status("s10", "s2", 2), True, True)  # re-attached
    m.colors()
    assert m.tree_version == v + 1
    sc = SwarmModel({"b": None, "a": "b"}, 0.1)
    assert sc.display_order() == [0, 1]  # a scenario's order is kept


def test_table_and_summary_html() -> None:
    rows = [{"id": "m", "parent": None, "rate_hz": 100.0, "latency_ms": float("nan"), "drop_rate": float("nan"),
             "e12": 2.64e-6, "e3": 0.002, "t": 1.0, "state": "ok"},
            {"id": "s<1>", "parent": "m", "rate_hz": 99.6, "latency_ms": 1.23, "drop_rate": 0.5, "e12": 0.2,
             "e3": 0.1, "t": 1.0, "state": "lost"}]
    html = robots_table(rows, depth_colors([0, 1]))
    assert "s&lt;1&gt;" in html and "50%" in html and "1.2" in html and ">lost<" in html and ">ok<" in html
    assert ">2.64e-06<" in html and ">0.002<" in html  # 3 significant digits, as the live table: not 0.000
    s = summary_html("paper", 12.34, ["ok", "ok", "lost"], 1, 3)
    assert "t = 12.3 s" in s and "2 ok" in s and "1 lost" in s and ">1</b>" in s


def test_a_holding_robot_is_hold_in_its_own_colour_and_counted_apart_from_ok() -> None:
    m = SwarmModel({"m": None, "s1": "m", "s2": "s1"}, 0.1)
    for rid, parent, st in (("m", None, "stale"), ("s1", "m", "hold"), ("s2", "s1", "ok")):
        m.on_pose(pose(rid, 100, 0.0, 0.0), 10.0)
        m.on_status(rid, status(rid, parent, 100, state=st), True, True)
    rows = m.rows(10.1)
    assert [r["state"] for r in rows] == ["stale", "hold", "ok"] == m.states(10.1)
    hold = wm.STATE_STYLE["hold"]
    assert hold not in (wm.STATE_STYLE["ok"], wm.STATE_STYLE["stale"])
    assert f"<i style=color:{hold}>hold</i>" in robots_table(rows, m.colors())
    s = summary_html("paper", 1.0, [str(r["state"]) for r in rows], 0, 0)
    assert f"color:{hold};font-weight:600'>1 hold<" in s and ">1 ok<" in s and ">1 stale<" in s
    from launch.table import STATE_STYLE as TERMINAL
    assert "hold" in TERMINAL  # the terminal's table says hold too


# --- on a real viser server (no browser) ----------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_scene_and_panel_keep_a_fixed_number_of_nodes_for_100_robots() -> None:
    import viser

    from web.panel import Panel
    from web.scene import Scene

    sc = with_generated_formation(load_scenario("paper"), "tree", 100)
    m = SwarmModel({r.id: r.parent for r in sc.robots}, sc.delta, {r.id: r.pose for r in sc.robots})
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    sent: list[str] = []
    try:
        scene = Scene(server, m, sc.reference, sc.duration)
        panel = Panel(server, m, sc.name, lambda c, a: sent.append(c) is None)
        for f in range(30):
            now = 1000.0 + f * 0.05
            for i, r in enumerate(sc.robots):
                m.on_pose(pose(r.id, 5 * f, r.pose[0] + 0.01 * f, r.pose[1], e=(0.1, 0, 0)), now)
                if f % 4 == 0:
                    m.on_status(r.id, status(r.id, r.parent, 5 * f, ticks=5 * f + 1, delivered=5 * f), True, True)
                del i
            with server.atomic():
                scene.update(now, trails=f % 4 == 0)
                if f % 4 == 0:
                    panel.update(now)
        assert set(scene.handles) == {"bodies", "ghosts", "circles", "links", "trails", "heads"}
        assert len(scene.labels) == 100
        assert scene.handles["bodies"].batched_positions.shape == (100, 3)
        assert len(panel.plots) == 3 and panel.faults is not None and len(panel.faults.links) == 100
    finally:
        server.stop()


def test_the_scene_fades_a_holding_robot_less_than_a_stale_one() -> None:
    import viser

    from web.scene import Scene

    m = SwarmModel({"a": None, "b": None, "c": None}, 0.1)  # three roots: one colour before any state
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        scene = Scene(server, m, None, 60.0, show_labels=False)
        for i, (rid, st) in enumerate((("a", "ok"), ("b", "hold"), ("c", "stale"))):
            m.on_pose(pose(rid, 100, float(i), 0.0), 10.0)
            m.on_status(rid, status(rid, None, 100, state=st), True, True)
        scene.update(10.1, trails=True)
        ok, hold, stale = (np.asarray(c, dtype=np.float64) for c in scene.handles["bodies"].batched_colors)
        grey = np.asarray(wm.GREY, dtype=np.float64)
        assert np.abs(stale - grey).sum() < np.abs(hold - grey).sum() < np.abs(ok - grey).sum()  # nearer grey
    finally:
        server.stop()


def test_the_panel_copes_with_robots_appearing_one_by_one() -> None:
    import viser

    from web.panel import Panel
    from web.scene import Scene

    m = SwarmModel({}, 0.1)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        scene, panel = Scene(server, m, None, 60.0), Panel(server, m, "found", lambda c, a: True)
        for f, (rid, parent) in enumerate((("m", None), ("s1", None), ("s1", "m"), ("s2", "s1"))):
            m.on_status(rid, status(rid, parent, f), True, True)
            m.on_pose(pose(rid, 10 * f, float(f), 0.0), 100.0 + f)
            scene.update(100.0 + f, trails=True)
            panel.update(100.0 + f)
        assert set(panel.plots) == {"e12", "e3", "obs"}  # the observer plot once there is a follower
        assert panel.plots["obs"].which == [1, 2]
        assert panel.faults is not None and panel.faults.links == ["*", "m->s1", "s1->s2"]
        assert len(scene.labels) == 3
    finally:
        server.stop()


def test_without_a_scenario_a_links_fault_shows_once_the_link_is_seen() -> None:
    import viser

    from web.panel import Panel

    m = SwarmModel({}, 0.1)  # `swarm dashboard --fault "s1->s2:drop=0.3"`, no SCENARIO: the links come from the wire
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        panel = Panel(server, m, "found", lambda c, a: True, [FaultSpec(link="s1->s2", drop=0.3)])
        for f, (rid, parent) in enumerate((("m", None), ("s1", "m"), ("s2", "s1"))):
            m.on_status(rid, status(rid, parent, f), True, True)
            panel.update(100.0 + f)
            if f == 1:  # the "*" drop slider moved before s2 was seen
                panel.faults.set("*", 0.0, 0.0, 0.1)  # type: ignore[union-attr]
        assert panel.faults is not None and panel.faults.links == ["*", "m->s1", "s1->s2"]
        assert panel.faults.shown("s1->s2")[2] == 0.3  # its own fault, learnt when the link appeared
        assert panel.faults.shown("*")[2] == 0.1 and panel.faults.shown("m->s1")[2] == 0.1  # kept; follows "*"
    finally:
        server.stop()


def test_faults_set_and_cleared_by_another_sender_show_on_the_sliders_and_survive_a_slider_move() -> None:
    """`swarm fault "m->s1:drop=0.4"` while the dashboard runs: its sliders read it, and moving the delay slider
    afterwards sends that drop along instead of 0; `swarm fault --clear` zeroes them."""
    import viser

    from web.panel import Panel

    sent: list[tuple[str, dict[str, object]]] = []
    m = SwarmModel({"m": None, "s1": "m", "s2": "s1"}, 0.1)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        panel = Panel(server, m, "paper", lambda c, a: sent.append((c, a)) is None)
        panel.update(10.0)
        gui = panel.fault_gui
        gui["link"].value = "m->s1"
        panel.observe_command("fault", {"spec": "m->s1:drop=0.4"})
        panel.observe_command("fault", {"spec": "*:delay=4.5"})  # beyond the delay slider's range
        # As the robots merge them: m->s1's own drop, and the "*" delay, which its spec did not give
        assert (gui["delay"].value, gui["drop"].value) == (4.5, 0.4)
        assert gui["delay"].max >= 4.5 and not sent  # nothing sent for what others did
        assert "drop 40%" in gui["active"].content and "delay 4.50 s" in gui["active"].content
        # a link without a fault of its own follows "*"
        assert panel.faults.shown("s1->s2") == (4.5, 0.0, 0.0)  # type: ignore[union-attr]
        spec = panel.faults.set("m->s1", 0.05, 0.0, float(gui["drop"].value))  # type: ignore[union-attr]
        assert parse_fault(spec).drop == 0.4 and sent[-1] == ("fault", {"spec": spec})
        panel.observe_command("clear_faults", {})
        assert (gui["delay"].value, gui["drop"].value) == (0.0, 0.0) and panel.faults.active() == []  # type: ignore[union-attr]
        panel.observe_command("fault", {"spec": "m->s1:drop=2"})  # refused by the robots too: ignored
        assert gui["drop"].value == 0.0
    finally:
        server.stop()


def test_the_swarm_buttons_are_disabled_once_every_robot_has_left() -> None:
    import viser

    from web.panel import Panel

    m = SwarmModel({"m": None, "s1": "m"}, 0.1)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        panel = Panel(server, m, "paper", lambda c, a: True)
        for rid, parent in (("m", None), ("s1", "m")):
            m.on_pose(pose(rid, 10, 0.0, 0.0), 10.0)
            m.on_status(rid, status(rid, parent, 10), alive=True, ever_alive=True)
        panel.update(10.0)
        assert [b.disabled for b in panel.swarm_buttons] == [False] * 3
        m.on_status("m", status("m", None, 10, state="done"), alive=False, ever_alive=True)
        panel.update(10.1)
        assert [b.disabled for b in panel.swarm_buttons] == [False] * 3  # s1 still runs
        m.on_status("s1", status("s1", "m", 10, state="done"), alive=False, ever_alive=True)
        panel.update(10.2)
        assert [b.disabled for b in panel.swarm_buttons] == [True] * 3
    finally:
        server.stop()


def test_faults_beyond_the_sliders_ranges_widen_them() -> None:
    import viser

    from web.panel import Panel

    parents = {"m": None, "s1": "m", "s2": "s1"}
    faults = [FaultSpec(link="*", delay=4.0), FaultSpec(link="s1->s2", jitter=0.8)]  # (a scenario's 4 s delay)
    m = SwarmModel(parents, 0.1)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        panel = Panel(server, m, "far", lambda c, a: True, faults)
        panel.update(10.0)
        gui = panel.fault_gui
        assert set(gui) == {"link", "delay", "jitter", "drop", "clear", "active"}
        assert gui["delay"].value == 4.0 and gui["delay"].max >= 4.0 and gui["jitter"].max >= 0.8
        assert gui["drop"].max == 1.0  # within its range: as it was
        gui["link"].value = "s1->s2"
        assert (gui["delay"].value, gui["jitter"].value) == (4.0, 0.8)
    finally:
        server.stop()


def test_a_failure_while_building_the_sliders_is_retried_without_leftovers(monkeypatch: pytest.MonkeyPatch) -> None:
    import viser

    from web.panel import Panel

    m = SwarmModel({"m": None, "s1": "m"}, 0.1)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        panel = Panel(server, m, "retry", lambda c, a: True)
        real = server.gui.add_slider
        calls = []

        def flaky(*args: Any, **kwargs: Any) -> Any:
            calls.append(args)
            if len(calls) == 2:
                raise ValueError("the second slider fails once")
            return real(*args, **kwargs)

        monkeypatch.setattr(server.gui, "add_slider", flaky)
        with pytest.raises(ValueError):
            panel.update(10.0)
        assert panel.faults is None and panel.fault_gui == {} and not panel.fault_folder._children
        panel.update(10.2)
        assert panel.faults is not None and panel.faults.links == ["*", "m->s1"]
        assert len(panel.fault_gui) == len(panel.fault_folder._children) == 6  # nothing of the failed build left
    finally:
        server.stop()


def test_plots_are_sampled_and_sent_at_plot_hz() -> None:
    import viser

    from web.panel import PLOT_HZ, Panel

    m = SwarmModel({"m": None, "s1": "m"}, 0.1)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        panel = Panel(server, m, "plots", lambda c, a: True)
        sent_t: list[int] = []
        for f in range(12):  # GUI updates at 5 Hz for 2.2 s of wall time, the swarm 1 s on per update
            now = 50.0 + 0.2 * f
            for rid in ("m", "s1"):
                m.on_pose(pose(rid, 10 * f, 0.1 * f, 0.0, e=(0.1, 0.0, 0.0)), now)
            panel.update(now)
            sent_t.append(len(panel.plots["e12"].data[0]))
        refreshes = [f for f in range(1, 12) if sent_t[f] != sent_t[f - 1]]
        assert 2 <= len(refreshes) <= 2.2 * PLOT_HZ  # not at every one of the 11 updates
        assert [sent_t[f] for f in refreshes] == list(range(3, 3 + len(refreshes)))  # a point more each time
        assert len(m.plot_arrays("e12")[0]) == sent_t[-1] < 12  # the model keeps what was sent, not every update
        assert len(panel.plots["e12"].data) == 3  # time and one series per robot
    finally:
        server.stop()


def test_a_highlighted_robot_s_curves_stand_out_from_the_others() -> None:
    """50 robots' curves, coloured by their depth and without a legend, could not be told apart: the Highlight
    dropdown draws the chosen robot's in its colour, thicker and over the others, and fades the others."""
    import viser

    from web.panel import ALL_ROBOTS, Panel

    sc = with_generated_formation(load_scenario("paper"), "tree", 50)
    m = SwarmModel({r.id: r.parent for r in sc.robots}, sc.delta, {r.id: r.pose for r in sc.robots})
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        panel = Panel(server, m, sc.name, lambda c, a: True)
        for f in range(3):
            for i, r in enumerate(sc.robots):
                m.on_pose(pose(r.id, 10 * f, r.pose[0], r.pose[1], e=(0.01 * i, 0.0, 0.0)), 50.0 + 0.5 * f)
            panel.update(50.0 + 0.5 * f)
        colors = [wm.hex_color(c) for c in m.colors()]
        assert panel.highlight.options == (ALL_ROBOTS, *m.ids)
        assert [s["stroke"] for s in panel.plots["e12"].series[1:]] == colors  # as before: by depth
        handles = dict(panel.plots)
        panel.highlight.value = "s7"  # chosen on the page
        panel.update(52.0)
        assert panel.plots == handles  # restyled, not removed and added again
        for key, plot in panel.plots.items():
            series = plot.series[1:]
            assert [s["label"] for s in series][-1] == "s7", key  # drawn last: on top
            mine, others = series[-1], series[:-1]
            assert mine["stroke"] == colors[m.ids.index("s7")] and mine["width"] > max(s["width"] for s in others)
            assert all(s["stroke"] != colors[m.ids.index(s["label"])] for s in others), key  # faded
            assert [m.ids[i] for i in plot.which] == [s["label"] for s in series]  # the data follow the series
            assert np.array_equal(plot.data[-1], m.plot_arrays(key)[1][m.ids.index("s7")], equal_nan=True)
        panel.highlight.value = ALL_ROBOTS
        panel.update(52.5)
        assert [s["stroke"] for s in panel.plots["e12"].series[1:]] == colors
    finally:
        server.stop()


def test_plots_drawn_again_while_the_swarm_is_paused_show_its_history() -> None:
    """A re-attachment draws the plots again (their series follow the tree): they stayed empty, their placeholder
    data, until the swarm's time moved on, for as long as the swarm was paused."""
    import viser

    from web.panel import Panel

    m = SwarmModel({"m": None, "s1": "m", "s2": "s1"}, 0.1)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        panel = Panel(server, m, "paper", lambda c, a: True)
        for f in range(4):
            for rid, parent in (("m", None), ("s1", "m"), ("s2", "s1")):
                m.on_status(rid, status(rid, parent, 10 * f), True, True)
                m.on_pose(pose(rid, 10 * f, 0.1 * f, 0.0, e=(0.1, 0.0, 0.0)), 50.0 + f)
            panel.update(50.0 + f)
        m.on_status("s2", status("s2", "m", 30, state="paused"), True, True)  # re-attached; paused: no new sample
        panel.update(54.0)
        assert panel.plot_rev == (m.version, m.tree_version)  # drawn again
        assert panel.plots["e12"].data[0].tolist() == m.plot_arrays("e12")[0].tolist() == [0.0, 0.1, 0.2, 0.3]
    finally:
        server.stop()


@pytest.mark.slow
def test_the_cpu_benchmark_runs_and_prints_a_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # benchmarks/ is not an installed package
    from benchmarks import dashboard_cpu

    out = tmp_path / "cpu.json"
    assert dashboard_cpu.main(["--robots", "5", "--seconds", "3", "--synthetic", "--json", str(out)]) == 0
    assert "% of one core" in capsys.readouterr().out
    res = json.loads(out.read_text())
    assert res["robots"] == 5 and 0 < res["dashboard_cpu_percent_of_one_core"] < 100
    assert res["last_stats"]["robots"] == 5


def test_labels_move_through_viser_s_message_queue_with_the_setter_s_message() -> None:
    import viser

    from web.viser_fast import label_mover, set_position

    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        a = server.scene.add_label("/labels/a", "a", position=(0.0, 0.0, 0.0))
        b = server.scene.add_label("/labels/b", "b", position=(0.0, 0.0, 0.0))
        move = label_mover(server, a)
        assert move is not set_position, "this viser has no direct path: labels would cost 5x more CPU"
        ws = server.scene._websock_interface
        queued: list[Any] = []
        real = ws.queue_message
        ws.queue_message = lambda m: (queued.append(m), real(m))
        try:
            move(a, (1.5, -2.0, 0.01))
            b.position = (1.5, -2.0, 0.01)
        finally:
            ws.queue_message = real
        assert [type(m).__name__ for m in queued] == ["SetPositionMessage"] * 2
        direct, public = queued
        assert (direct.name, public.name) == ("/labels/a", "/labels/b")
        assert tuple(direct.position) == tuple(public.position) == (1.5, -2.0, 0.01)
        assert direct.owner == public.owner
        assert tuple(a.position) == (1.5, -2.0, 0.01)  # the handle still reads back where its label is
    finally:
        server.stop()


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, tuple | list):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return bool(a == b)



def test_fast_assignments_queue_what_viser_s_setter_queues() -> None:
    """web.viser_fast skips viser's type-hint casting: on the installed viser it must take its fast path and queue
    the very messages (and keep the very values) that viser's own setter does."""
    import viser

    from web.scene import dart_mesh
    from web.viser_fast import FastProps, _fast_value

    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    rng = np.random.default_rng(3)
    try:
        sc, gui = server.scene, server.gui
        v, f = dart_mesh(0.2, 0.1, 0.02)
        q0, p0 = np.tile((1.0, 0.0, 0.0, 0.0), (5, 1)), np.zeros((5, 3))
        pairs = {
            "mesh": [sc.add_batched_meshes_simple(f"/m{j}", v, f, q0, p0, batched_scales=np.zeros(5),
                                                  batched_colors=np.zeros((5, 3), dtype=np.uint8)) for j in (0, 1)],
            "lines": [sc.add_line_segments(f"/l{j}", np.zeros((1, 2, 3), dtype=np.float32), colors=(1, 2, 3))
                      for j in (0, 1)],
            "plot": [gui.add_uplot(data=(np.array([0.0, 1.0]), np.array([np.nan, np.nan])),
                                   series=(viser.uplot.Series(label="t"), viser.uplot.Series(label="a")))
                     for _ in (0, 1)],
            "html": [gui.add_html("") for _ in (0, 1)],
        }
        values = [
            ("mesh", "batched_positions", rng.random((5, 3))),  # float64 onto float32, as the scene gives it
            ("mesh", "batched_wxyzs", rng.random((5, 4)).astype(np.float32)),
            ("mesh", "batched_scales", np.ones(5, dtype=np.float32)),
            ("mesh", "batched_colors", rng.integers(0, 255, (5, 3)).astype(np.uint8)),
            ("lines", "points", rng.random((7, 2, 3)).astype(np.float32)),  # a new shape
            ("lines", "colors", rng.integers(0, 255, (7, 2, 3)).astype(np.uint8)),
            ("plot", "data", (np.linspace(0.0, 1.0, 9), rng.random(9))),
            ("html", "content", "<b>5 robots</b>"),
        ]
        for kind, name, value in values:
            fast, slow = pairs[kind]
            assert _fast_value(getattr(fast._impl.props, name), value)[0], f"{kind}.{name} would take viser's path"
            queued: list[Any] = []
            for ws in {id(x): x for x in (sc._websock_interface, gui._websock_interface)}.values():
                real = ws.queue_message
                ws.queue_message = lambda m, real=real, out=queued: (out.append(m), real(m))
            try:
                setattr(FastProps(fast), name, value)
                setattr(slow, name, value)
                setattr(FastProps(fast), name, value)  # unchanged: nothing queued (an array or a string)
            finally:
                for ws in (sc._websock_interface, gui._websock_interface):
                    ws.__dict__.pop("queue_message", None)
            expected = 3 if kind == "plot" else 2  # viser sends a plot's data even when unchanged
            assert len(queued) == expected, (kind, name, queued)
            a, b = queued[0], queued[1]
            assert type(a) is type(b) and type(a).__name__ in ("SceneNodeUpdateMessage", "GuiUpdateMessage")
            assert _same(a.updates, b.updates) and list(a.updates) == [name]
            assert _same(getattr(fast._impl.props, name), getattr(slow._impl.props, name))
            for arr in value if isinstance(value, tuple) else (value,):
                if isinstance(arr, np.ndarray):
                    arr[...] = 0  # the caller reuses its arrays: neither the stored value nor the message may change
            assert _same(getattr(fast._impl.props, name), getattr(slow._impl.props, name))
            assert _same(a.updates, b.updates)
    finally:
        server.stop()


def test_the_dashboard_hears_other_senders_fault_commands_and_not_its_own(tmp_path: Path) -> None:
    """What reaches the panel's sliders from the wire: `swarm fault`'s commands, not the dashboard's own echo."""
    import sys

    import zenoh

    from launch.zenoh_config import client_config
    from swarm.messages import ControlMessage, control_key
    from tests.procs import free_port, running, wait_for
    from web.dashboard import Dashboard

    ep = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "router.log"
    with running([sys.executable, "-m", "launch.router", "--listen", ep], log):
        assert wait_for(lambda: "router ready" in log.read_text(), 20), log.read_text()
        dash = Dashboard("paper", load_scenario("paper"), connect=[ep], zenoh_config=None, host="127.0.0.1",
                         port=_free_port())
        heard: list[tuple[str, dict[str, object]]] = []

        class Panel:
            def observe_command(self, command: str, args: dict[str, object]) -> None:
                heard.append((command, args))

        operator = zenoh.open(client_config([ep]))
        try:
            assert dash.open()
            dash.panel = Panel()
            time.sleep(0.3)  # the router learns of the dashboard's subscriptions
            dash.send("fault", {"spec": "*:drop=0.1"})  # its own
            for cmd, args in (("fault", {"spec": "m->s1:drop=0.4"}), ("clear_faults", {})):
                operator.put(control_key("paper", cmd), ControlMessage(cmd, sender="operator", args=args).encode())
            assert wait_for(lambda: (dash.poll_controls(), len(heard) >= 2)[1], 10)
            time.sleep(0.2)
            dash.poll_controls()
            assert heard == [("fault", {"spec": "m->s1:drop=0.4"}), ("clear_faults", {})]
        finally:
            operator.close()
            dash.close()


def test_a_robot_that_no_longer_ticks_shows_no_rate_latency_or_drops_but_its_last_errors() -> None:
    m = SwarmModel({"m": None, "s1": "m"}, 0.1)
    for k in range(0, 50):
        for rid in ("m", "s1"):
            m.on_pose(pose(rid, k, 0.01 * k, 0.0, e=(3e-4, 4e-4, 1e-3)), 10.0 + 0.01 * k)
    m.on_status("m", status("m", None, 49), True, True)
    m.on_status("s1", status("s1", "m", 49, latency_p50_ms=1.5), False, True)  # its token went: dead
    live, dead = m.rows(10.5)
    assert live["state"] == "ok"
    assert dead["state"] == "dead" and all(math.isnan(dead[k]) for k in ("rate_hz", "latency_ms", "drop_rate"))
    assert dead["e12"] == pytest.approx(5e-4) and dead["e3"] == pytest.approx(1e-3)


class _Camera:
    """What Scene.fit_view reads and sets of a browser's camera."""

    def __init__(self, width: int, height: int, position: tuple[float, float, float],
                 look_at: tuple[float, float, float]) -> None:
        self.image_width, self.image_height, self.fov = width, height, math.radians(75.0)
        self.position, self.look_at = np.array(position), np.array(look_at)
        self.callbacks: list[Any] = []

    @property
    def aspect(self) -> float:
        return self.image_width / self.image_height

    def on_update(self, cb: Any) -> None:
        self.callbacks.append(cb)

    def report(self) -> None:
        for cb in self.callbacks:
            cb(self)

    def pixels(self, xy: np.ndarray) -> np.ndarray:
        """(P, 2) where ground points (P, 2) are drawn on its canvas, in pixels from the top left (as three.js
        draws them: a pinhole at ``position`` looking at ``look_at``, +z up)."""
        ahead = (self.look_at - self.position) / np.linalg.norm(self.look_at - self.position)
        right = np.cross(ahead, (0.0, 0.0, 1.0))
        right /= np.linalg.norm(right)
        up = np.cross(right, ahead)
        rel = np.column_stack((xy, np.zeros(len(xy)))) - self.position
        depth = rel @ ahead
        assert (depth > 0).all()
        t = math.tan(self.fov / 2)
        return np.column_stack(((1 + rel @ right / (depth * t * self.aspect)) * self.image_width / 2,
                                (1 - rel @ up / (depth * t)) * self.image_height / 2))


def _fitted(scene: Any, width: int, height: int) -> _Camera:
    """A browser's camera with a ``width`` x ``height`` canvas, after ``Scene.fit_view``: its default camera is
    reported first, then the initial one."""
    import contextlib
    import types

    initial = scene.server.initial_camera
    cam = _Camera(width, height, (3.0, 3.0, 3.0), tuple(initial.look_at))
    scene.fit_view(types.SimpleNamespace(camera=cam, atomic=contextlib.nullcontext))
    cam.report()
    assert np.allclose(cam.position, (3.0, 3.0, 3.0))  # not the initial camera: left alone
    cam.position = np.array(initial.position)
    cam.report()
    return cam


@pytest.mark.parametrize("robots", [3, 50])
def test_each_browser_s_camera_frames_the_path_and_the_robots_for_its_canvas(robots: int) -> None:
    """Between the two side panels of a 1280 px window the canvas is ~410 px wide, in a 1920 px one ~1060 px: for
    each, everything is in view, tightly; a view the user moved is theirs."""
    import viser

    from web.scene import Scene

    sc = load_scenario("paper")
    if robots != 3:
        sc = with_generated_formation(sc, "tree", robots)
    m = SwarmModel({r.id: r.parent for r in sc.robots}, sc.delta, {r.id: r.pose for r in sc.robots})
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        scene = Scene(server, m, sc.reference, sc.duration)
        starts = np.array([r.pose[:2] for r in sc.robots])
        for width, height in ((412, 800), (1060, 800), (1060, 1000)):
            cam = _fitted(scene, width, height)
            px = cam.pixels(np.vstack((wm.reference_polyline(sc.reference, sc.duration), starts)))
            size = np.array([width, height])
            assert (px >= 0).all() and (px <= size).all(), (width, height)  # everything in view
            used = np.max((px.max(axis=0) - px.min(axis=0)) / size)
            assert used > 0.75, (width, height, used)  # and as large as it fits (robots with room around them)
            if robots == 3:  # the paper's figure eight stays upright: +y up the screen
                y_axis = cam.pixels(cam.look_at[:2] + np.array([[0.0, 0.0], [0.0, 1.0]]))
                assert y_axis[1, 1] < y_axis[0, 1] and abs(y_axis[1, 0] - y_axis[0, 0]) < 1e-6
            moved = np.asarray(cam.position) + 1.0  # the user moves the camera: it is theirs
            cam.position = moved.copy()
            cam.report()
            assert np.allclose(cam.position, moved)
    finally:
        server.stop()


def test_a_large_formation_is_framed_at_a_size_its_labels_can_be_read() -> None:
    """A 50-robot tree's start line is 15 m long beside the paper's 2 m path: framed across the ~410 px canvas of
    a 1280 px window, the path took a seventh of its width and every label overlapped its neighbours'."""
    import viser

    from web.scene import Scene

    sc = with_generated_formation(load_scenario("paper"), "tree", 50)
    m = SwarmModel({r.id: r.parent for r in sc.robots}, sc.delta, {r.id: r.pose for r in sc.robots})
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        scene = Scene(server, m, sc.reference, sc.duration)
        cam = _fitted(scene, 412, 800)
        path = cam.pixels(wm.reference_polyline(sc.reference, sc.duration))
        assert np.ptp(path[:, 0]) > 0.4 * 412, np.ptp(path, axis=0)
        at = cam.pixels(np.array([r.pose[:2] for r in sc.robots]))
        apart = np.hypot(*(at[:, None, :] - at[None, :, :]).transpose(2, 0, 1))
        np.fill_diagonal(apart, np.inf)
        # Most robots at least a line of label text (~15 px) from their nearest neighbour on the screen (was 10 px).
        assert np.median(apart.min(axis=1)) > 15.0, np.median(apart.min(axis=1))
    finally:
        server.stop()


def test_robots_out_of_sight_for_want_of_a_router_are_not_shown_dead() -> None:
    """The dashboard's router went away: every robot's token went with it, and the panel read them all 'dead'
    while they ran on.  Out of sight so, they read 'no router' (as in the launcher's table); a robot that had
    ended before says so still."""
    m = SwarmModel({"m": None, "s1": "m"}, 0.1)
    now = time.monotonic()
    for rid, parent in (("m", None), ("s1", "m")):
        m.on_pose(pose(rid, 100, 0.0, 0.0), now)
        m.on_status(rid, status(rid, parent, 100), True, True)
    m.on_status("s1", status("s1", "m", 101, state="done"), False, True, unreachable=True)
    m.on_status("m", None, False, True, unreachable=True)
    assert m.tracks["m"].state(now + 3.0) == "no router" and m.tracks["s1"].state(now + 3.0) == "done"
    m.on_status("m", None, False, True, unreachable=False)  # the router is back and m's token is not: dead
    assert m.tracks["m"].state(now + 3.0) == "dead"
    assert "no router" in summary_html("paper", 1.0, ["no router", "ok"], 0, 0)


def test_a_slider_the_user_moves_sends_only_what_can_be_sent_and_shows_what_is_in_force() -> None:
    """Typed into a slider's number box: a drop of 1.5 had raised in viser's thread (a traceback in the log) and
    stayed on the page; a delay of 3 beyond the slider's end of 2 was sent, then cut back to 2 at the next edit of
    another field; without a router the page had shown a fault as in force that was never sent."""
    import types

    import viser

    from web.panel import Panel

    sent: list[tuple[str, dict[str, object]]] = []
    connected = [True]

    def send(c: str, a: dict[str, object]) -> bool:
        if connected[0]:
            sent.append((c, a))
        return connected[0]

    def user_sets(handle: Any, value: float) -> None:  # as viser runs a page's edit: value first, then callbacks
        handle.value = value
        for cb in handle._impl.update_cb:
            cb(types.SimpleNamespace(client=object(), client_id=1, target=handle))

    m = SwarmModel({"m": None, "s1": "m"}, 0.1)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        panel = Panel(server, m, "paper", send)
        panel.update(10.0)
        gui = panel.fault_gui
        user_sets(gui["drop"], 0.2)
        assert sent[-1] == ("fault", {"spec": "*:delay=0.0,jitter=0.0,drop=0.2"}) and panel.notice == ""
        user_sets(gui["drop"], 1.5)
        assert len(sent) == 1 and gui["drop"].value == 0.2  # refused, and the page shows what is in force
        assert panel.notice == "drop: must be between 0 and 1, got 1.5: not sent", panel.notice
        user_sets(gui["delay"], 3.0)  # beyond the slider's end (2 s): sent, and the slider widened to hold it
        assert sent[-1][1]["spec"] == "*:delay=3.0,jitter=0.0,drop=0.2" and gui["delay"].max >= 3.0
        user_sets(gui["drop"], 0.3)
        assert sent[-1][1]["spec"] == "*:delay=3.0,jitter=0.0,drop=0.3"  # the delay kept as sent
        connected[0] = False
        panel.update(11.0, connected=False)
        assert "no Zenoh router yet" in panel.notice_html.content
        user_sets(gui["drop"], 0.9)
        assert len(sent) == 3 and gui["drop"].value == 0.3 and "not sent" in panel.notice
        assert "drop 30%" in gui["active"].content and "drop 90%" not in gui["active"].content
    finally:
        server.stop()


def test_the_most_close_pairs_at_once_are_the_current_runs() -> None:
    """A dashboard attached by hand stays up from one run to the next: the new run read "most at once: 44", its
    predecessor's figure."""
    m = SwarmModel({"a": None, "b": "a"}, 0.1)
    now = 1000.0
    for k in range(0, 2000, 100):  # the first run: a and b side by side
        for rid, x in (("a", 0.0), ("b", 0.05)):
            m.on_pose(pose(rid, k, x, 0.0), now)
        m.update_close_pairs(now)
        now += 1.0
    assert m.close_max == 1
    for k in range(0, 500, 100):  # the next run, from t = 0 again: apart
        for rid, x in (("a", 0.0), ("b", 5.0)):
            m.on_pose(pose(rid, k, x, 0.0), now)
        m.update_close_pairs(now)
        now += 1.0
    assert (m.close_now, m.close_max) == (0, 0)


def test_a_scene_without_robots_draws_no_ring() -> None:
    import viser

    from web.scene import Scene

    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        scene = Scene(server, SwarmModel({}, 0.1), None, 60.0)
        scene.update(10.0, trails=True)
        assert np.all(scene.handles["circles"].batched_scales == 0.0)
        cam = _fitted(scene, 412, 800)  # nothing to frame: a view of the origin, from a distance
        assert np.isfinite(cam.position).all() and np.linalg.norm(cam.position - cam.look_at) > 0.5
    finally:
        server.stop()
