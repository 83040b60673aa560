"""The bounds the fault design promises, on the real swarm: one OS process per robot over Zenoh on loopback.

Latency below T is invisible, 30 % loss nearly so (each pose message repeats the last 8 samples), a 5 s
blackout is bridged by braking and the follower tracks again soon after, a killed middle robot is detected
by liveliness and its child re-attaches behind the grandparent, and a killed robot restarts.  Every robot's
own record stays complete (one row per tick it ran) and nothing crashes.  Runs are the paper scenario
shortened to 40 s, in lockstep (deterministic) except where the wall clock is the point.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from launch.bench_faults import (
    Case,
    CaseResult,
    analyse_run,
    free_from_run,
    free_reference,
    launch_case,
    read_robot,
    scenario_file,
)
from swarm.scenario import Scenario, load_scenario, with_overrides

DURATION = 40.0
T = 3.0


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return with_overrides(load_scenario("paper"), duration=DURATION)


@pytest.fixture(scope="module")
def free(paper: Scenario) -> dict[str, np.ndarray]:
    """The fault-free |(e1,e2)| by tick (the simulator; a lockstep launch is the same to the bit)."""
    return free_reference(paper)


@pytest.fixture
def work() -> Iterator[Path]:
    """A folder removed after the test, whatever happened (the runs' processes are stopped by launch_case)."""
    d = Path(tempfile.mkdtemp(prefix="swarm-faults-test-"))
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


def launch(work: Path, case: Case, clock: str = "lockstep", duration: float = DURATION,
           dt: float | None = None) -> Path:
    out = work / "run"
    proc = launch_case(case, clock, duration, out, scenario_file(work, case.policy, case.restart), dt=dt,
                       timeout=240.0)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


def check_records(res: CaseResult) -> None:
    assert res.problems == [], res.problems


def modes_between(out: Path, rid: str, dt: float, a: float, b: float) -> set[str]:
    r = read_robot(out / "robots", rid, dt)
    sel = (r.t >= a - 1e-9) & (r.t < b - 1e-9)
    return set(r.modes(r.t)[sel])


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.5, 2.98])
def test_delay_up_to_t_minus_2dt_changes_no_follower_by_1_percent(work: Path, paper: Scenario,
                                                                   free: dict[str, np.ndarray], delay: float) -> None:
    out = launch(work, Case("delay", (f"*:delay={delay}",)))
    res = analyse_run(paper, out, "lockstep", free)
    check_records(res)
    for rid, f in res.followers.items():
        assert abs(f.ratio - 1.0) < 0.01, (rid, f)
        assert f.braking == 0.0, (rid, f)  # every sample arrived before it was needed, T after it was sent


@pytest.mark.slow
def test_30_percent_bernoulli_drop_changes_no_follower_by_5_percent(work: Path, paper: Scenario,
                                                                    free: dict[str, np.ndarray]) -> None:
    out = launch(work, Case("drop", ("*:drop=0.3,seed=3",)))
    res = analyse_run(paper, out, "lockstep", free)
    check_records(res)
    for rid, f in res.followers.items():
        assert abs(f.ratio - 1.0) < 0.05, (rid, f)
        counters = json.loads((out / "robots" / f"{rid}.json").read_text())
        assert 0.25 * paper.ticks < counters["ticks"] - counters["delivered"] < 0.35 * paper.ticks, counters
        assert counters["recovered"] > 0.2 * paper.ticks, counters  # the repeated samples filled the holes


@pytest.mark.slow
def test_5_s_blackout_brakes_without_collision_and_tracks_again_within_10_s(
        work: Path, paper: Scenario, free: dict[str, np.ndarray]) -> None:
    a, b = 10.0, 15.0
    case = Case("blackout", (f"m->s1:blackout={a:g}-{b:g}",), window=(a, b))
    out = launch(work, case)
    res = analyse_run(paper, out, "lockstep", free, case.window)
    check_records(res)
    s1, s2 = res.followers["s1"], res.followers["s2"]
    # T s of the parent's past are buffered: s1 needs no sample of the blackout before a + T, brakes once its
    # prediction past the last sample exceeds stale_timeout, and stands still until t - T leaves the hole.
    assert s1.detect is not None and abs(s1.detect - (T + paper.policy.stale_timeout)) < 0.05, s1
    assert modes_between(out, "s1", paper.dt, a + T + 0.6, b + T - 0.1) == {"stale"}
    r1 = read_robot(out / "robots", "s1", paper.dt)
    v = np.array([float(line.split(",")[5]) for line in (out / "robots" / "s1.csv").read_text().splitlines()])
    stopped = (r1.t > a + T + paper.policy.stale_timeout + paper.policy.brake_time) & (r1.t < b + T - 0.1)
    assert stopped.sum() > 200 and np.all(v[stopped] == 0.0)  # braked to a stop, and stands
    # s2 follows s1's path T behind and would run into it; it holds where it is, 2 delta and more away.
    assert "hold" in modes_between(out, "s2", paper.dt, a, b + T)
    assert res.min_distance > 2 * paper.delta, res.min_distance
    # Tracking again: mode ok and |(e1,e2)| within max(2 x fault-free, delta / 2) from then on.
    assert s1.recover is not None and s1.recover < 10.0, s1
    assert s2.recover is not None and s2.recover < 10.0, s2
    assert r1.e12[-1] < 0.01


@pytest.mark.slow
def test_killed_middle_robot_is_detected_and_its_child_reattaches_behind_the_grandparent(
        work: Path, paper: Scenario, free: dict[str, np.ndarray]) -> None:
    case = Case("kill", kill="s1@8", policy="reattach")
    out = launch(work, case)
    res = analyse_run(paper, out, "lockstep", free, kill=case.kill)
    check_records(res)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == [] and 8.0 <= summary["killed"]["s1"] < 8.1
    s1 = read_robot(out / "robots", "s1", paper.dt)
    assert np.array_equal(s1.k, np.arange(len(s1.k))) and s1.t[-1] >= 8.0  # complete up to its death
    # SIGKILL leaves no chance to write its counters at its end: --kill's crash writes them just before.
    assert s1.counters is not None and s1.counters["ticks"] == len(s1.k) and not s1.counters["closed"], s1.counters
    s2 = res.followers["s2"]
    assert s2.detect is not None and s2.detect < 1.0, s2
    assert s2.reattached == 1
    counters = json.loads((out / "robots" / "s2.json").read_text())
    assert counters["events"][0][1] == "reattached to m"
    assert counters["ticks"] == paper.ticks
    r2 = read_robot(out / "robots", "s2", paper.dt)
    # m's path from T_s1 + T_s2 back comes from m's past (a query): s2 follows m at once, never braking.
    assert counters["past_samples"] >= 2 * T / paper.dt, counters
    assert modes_between(out, "s2", paper.dt, s1.t[-1] + 0.1, DURATION) == {"ok"}
    assert r2.e12[-1] < 1e-3, r2.e12[-1]
    assert np.sqrt(np.mean(r2.e12[-100:] ** 2)) < 1e-3


@pytest.mark.slow
def test_killed_robot_restarts_and_its_loss_is_seen_within_1_s_in_real_time(work: Path) -> None:
    dt, duration = 0.02, 25.0
    sc = with_overrides(load_scenario("paper"), duration=duration, dt=dt)
    case = Case("restart", kill="s1@8", policy="stop", restart=True)
    out = launch(work, case, clock="realtime", duration=duration, dt=dt)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == [] and summary["restarts"] == {"s1": 1}
    res = analyse_run(sc, out, "realtime", free_from_run(sc, out), kill=case.kill)
    check_records(res)
    s1 = read_robot(out / "robots", "s1", dt)
    gap = int(np.argmax(np.diff(s1.k)))
    died, back = float(s1.t[gap]), float(s1.t[gap + 1])
    assert 8.0 <= died < 8.5 and died < back < died + 10.0, (died, back)
    # The restarted robot starts where it died and takes its parent's last T seconds from the parent's past (a
    # query): it tracks from its first tick (it used to brake, stale, for T).
    assert np.hypot(*(s1.xy[gap + 1] - s1.xy[gap])) < 1e-9
    assert s1.counters is not None and s1.counters["ticks"] == len(s1.k) - gap - 1
    assert s1.counters["past_samples"] >= 3.0 / dt, s1.counters
    assert set(s1.modes(s1.t)[gap + 1:]) == {"ok"}
    events = json.loads((out / "robots" / "s2.json").read_text())["events"]
    lost = [when for when, what in events if what == "lost" and when >= died]
    assert lost and lost[0] - died < 1.0, events  # liveliness: well within one lease
    r2 = read_robot(out / "robots", "s2", dt)
    # Braking from the loss until the restarted parent has published again, then holding or braking while s1's
    # history has the hole of its death.
    assert set(r2.modes(r2.t)[(r2.t >= lost[0]) & (r2.t < back)]) == {"lost"}
    assert r2.modes(r2.t)[-1] == "ok"
    assert res.min_distance > 2 * sc.delta, res.min_distance


@pytest.mark.slow
@pytest.mark.parametrize("at", [8.0, 39.0])
def test_a_robot_restarted_in_lockstep_goes_on_from_its_next_tick_and_keeps_2_delta(
        work: Path, paper: Scenario, free: dict[str, np.ndarray], at: float) -> None:
    """In lockstep the clock holds the swarm while a dead robot restarts, and the restart runs from the tick after
    its last one, its parent's last T seconds taken from the parent's past: its record has every tick once, it
    tracks from its first tick, and nobody comes within 2 delta (a restart at the tick the swarm had reached,
    2-13 s of swarm time later, cut across the path and came within 0.148-0.206 m).  Killed within the clock's
    window of the end (39 s of 40), it did so too: its parent had run to the end and gone with its past, and
    the restart stood, stale, where s2 braked into it (0.169 m in a 60 s run killed at 59 s)."""
    dt = 0.01
    case = Case("restart", kill=f"s1@{at:g}", policy="stop", restart=True)
    out = launch(work, case, clock="lockstep")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["restarts"] == {"s1": 1}, summary
    s1 = read_robot(out / "robots", "s1", dt)
    assert list(s1.k) == list(range(paper.ticks)), s1.k[np.flatnonzero(np.diff(s1.k) != 1)]
    assert s1.counters is not None and s1.counters["past_samples"] >= 3.0 / dt, s1.counters
    assert set(s1.modes(s1.t)[round(at / dt) + 1:]) == {"ok"}, s1.counters["events"]
    # What its first process counted is kept (written as --kill's crash came, within a second of wall time).
    assert [run["ticks"] for run in s1.counters["earlier_runs"]] == [round(at / dt) + 1], s1.counters["earlier_runs"]
    assert s1.counters["ticks"] == paper.ticks - round(at / dt) - 1
    assert s1.counters["all_runs"]["ticks"] == paper.ticks and s1.counters["all_runs"]["processes"] == 2
    assert summary["counters"]["s1"]["all_runs"] == s1.counters["all_runs"]  # the summary's counters are the file's
    assert summary["min_distance"] >= summary["two_delta"], summary["closest_approach"]
    if at > 10.0:
        return
    # swarm bench faults' figures of it: the death is found without a gap in the record (the kill's time), s2
    # holds within a tick of it, and both are back on track for good, s1 within seconds; s2, which stood up to
    # the clock's window (2 s) and catches up while the swarm still converges, within 9.6 s here.
    res = analyse_run(paper, out, "lockstep", free, kill=case.kill)
    check_records(res)
    s2 = res.followers["s2"]
    assert s2.detect is not None and s2.detect <= 0.05, s2
    assert res.followers["s1"].recover is not None and res.followers["s1"].recover < 6.0, res.followers["s1"]
    assert s2.recover is not None and s2.recover < 15.0, s2


def test_bad_kill_options_are_refused_before_anything_starts(capsys: pytest.CaptureFixture[str]) -> None:
    from swarm.cli import main

    for bad in ("s1", "s1@", "s1@-1", "s1@x", "nobody@3", "@3"):
        assert main(["launch", "paper", "--kill", bad, "--quiet", "--no-dashboard"]) == 2, bad
    # A second kill of one robot would never happen (its restart is not killed again): refused, not dropped.
    capsys.readouterr()
    assert main(["launch", "paper", "--kill", "s1@8", "--kill", "s1@20", "--quiet", "--no-dashboard"]) == 2
    said = " ".join(capsys.readouterr().err.split())
    assert "swarm: --kill s1@20: s1 is killed already (--kill s1@8); a robot is killed once" in said, said


@pytest.mark.slow
def test_a_robot_killed_at_its_last_tick_is_not_restarted(work: Path, paper: Scenario) -> None:
    """Its record holds the whole run: a restart would wait for a clock that has ended (five of them, ~8 min)."""
    out = launch(work, Case("restart", kill=f"s1@{(paper.ticks - 1) * paper.dt:.2f}", policy="stop", restart=True))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["restarts"] == {} and summary["failed"] == [], summary
    assert list(read_robot(out / "robots", "s1", paper.dt).k) == list(range(paper.ticks))


def _controller(robot: str = "s1"):  # type: ignore[no-untyped-def]
    from agents.controller import RobotController
    from swarm.body import SimulatedUnicycle

    sc = load_scenario("paper")
    spec = sc.robot(robot)
    return sc, RobotController(sc, robot, SimulatedUnicycle(np.asarray(spec.pose), spec.noise))


def _sample(k: int, dt: float, q: tuple[float, float, float], v: float = 0.2,  # type: ignore[no-untyped-def]
            braking: bool = False):
    from swarm.messages import PoseMessage

    return PoseMessage(id="m", k=k, t=k * dt, w=0.0, q=q, u=(v, 0.0), e=(0.0, 0.0, 0.0), g=q, braking=braking)


def test_a_follower_that_joins_late_brakes_until_it_holds_t_of_its_parents_past() -> None:
    sc, ctrl = _controller()
    k0 = 1000  # joined at t = 10 s: nothing of the parent's first 10 s
    for k in range(k0, k0 + 400):
        ctrl.offer(_sample(k - 1, sc.dt, (0.1 * k * sc.dt, 0.0, 0.0)))
        out, _, _ = ctrl.step(k)
        late = k * sc.dt - T < (k0 - 1) * sc.dt - 1e-9
        assert out.mode == ("stale" if late else "ok"), (k, out.mode)


def test_a_follower_holds_behind_a_parent_that_stands_still_and_goes_on_when_it_moves() -> None:
    sc, ctrl = _controller()
    here = sc.robot("s1").pose
    for k in range(1, 5):
        ctrl.offer(_sample(k - 1, sc.dt, (here[0] + 3.0, here[1], 0.0), v=0.0))  # still, but far
        assert ctrl.step(k)[0].mode == "ok"
    ctrl.offer(_sample(4, sc.dt, (here[0] + 0.25, here[1], 0.0), v=0.0))  # still, within 2 delta + margin
    first = ctrl.step(5)[0]
    assert first.mode == "hold"
    ctrl.offer(_sample(5, sc.dt, (here[0] + 0.25, here[1], 0.0), v=0.0))
    out = ctrl.step(6)[0]
    assert out.mode == "hold" and abs(out.u[0]) < abs(first.u[0])  # braking
    ctrl.offer(_sample(6, sc.dt, (here[0] + 0.3, here[1], 0.0), v=0.1))  # it moves again, but is not yet
    assert ctrl.step(7)[0].mode == "hold"  # 2 delta + margin away from where it stood (this robot's way)
    ctrl.offer(_sample(7, sc.dt, (here[0] + 0.5, here[1], 0.0), v=0.1))
    assert ctrl.step(8)[0].mode == "ok"


def test_a_follower_brakes_with_a_braking_parent_within_reach_and_goes_on_when_it_tracks_and_has_left() -> None:
    sc, ctrl = _controller()
    here = sc.robot("s1").pose
    for k in range(1, 5):
        ctrl.offer(_sample(k - 1, sc.dt, (here[0] + 3.0, here[1], 0.0), braking=True))  # braking, but far away
        out = ctrl.step(k)[0]
        assert out.mode == "ok" and out.message("s1", 0.0).braking is False, k
    # Braking and still moving (an input of 0.2 m/s: the guard on a standing parent alone would not see it).
    ctrl.offer(_sample(4, sc.dt, (here[0] + 0.25, here[1], 0.0), braking=True))
    first = ctrl.step(5)[0]
    assert first.mode == "hold"
    assert first.message("s1", 0.0).braking is True  # and says so to its own children, who hold in turn
    ctrl.offer(_sample(5, sc.dt, (here[0] + 0.3, here[1], 0.0), v=0.1, braking=True))  # stops 5 cm further on
    out = ctrl.step(6)[0]
    assert out.mode == "hold" and abs(out.u[0]) < abs(first.u[0])  # braking
    ctrl.offer(_sample(6, sc.dt, (here[0] + 0.3, here[1], 0.0), v=0.0, braking=False))  # tracks again, stands
    assert ctrl.step(7)[0].mode == "hold"
    ctrl.offer(_sample(7, sc.dt, (here[0] + 0.45, here[1], 0.0), v=0.1))  # moves, not yet 2 delta + margin away
    assert ctrl.step(8)[0].mode == "hold"  # from where it came to stand (this robot's way)
    ctrl.offer(_sample(8, sc.dt, (here[0] + 0.55, here[1], 0.0), v=0.1))
    out = ctrl.step(9)[0]
    assert out.mode == "ok" and out.message("s1", 0.0).braking is False


def test_a_follower_that_was_stale_while_its_parent_began_to_brake_holds_when_the_hole_has_passed() -> None:
    sc, ctrl = _controller()
    here = sc.robot("s1").pose
    ctrl.halted = True  # braking for its own reason ("lost" here: it outranks hold)
    ctrl.offer(_sample(0, sc.dt, (here[0] + 0.25, here[1], 0.0), braking=True))
    assert ctrl.step(1)[0].mode == "lost"
    ctrl.halted = False
    ctrl.offer(_sample(1, sc.dt, (here[0] + 0.3, here[1], 0.0), v=0.1))  # tracks again, 5 cm from where it stood
    assert ctrl.step(2)[0].mode == "hold"


def _behind(k: int, dt: float) -> tuple[float, float, float]:
    """A parent driving along +x at 0.2 m/s on s1's line, starting 1.4 m behind s1 (whose heading is 0.3 rad)."""
    return (-2.0 + 0.2 * k * dt, -0.8, 0.0)


def test_a_follower_resuming_after_a_fail_safe_stop_never_reverses_until_it_is_back_on_track() -> None:
    """Its target is behind it (it moved on while the robot stood, or the robot stood ahead of it): the plain law
    backs towards it, into the child that holds behind this robot.  It turns and waits for the target instead,
    then drives forward, and once within delta of it, facing its way, follows the plain law again."""
    from swarm.control import on_track

    sc, ctrl = _controller()
    stand = 350  # lost for 3.5 s: at its end t - T is inside the parent's history
    ctrl.halted = True
    for k in range(1, stand):
        ctrl.offer(_sample(k - 1, sc.dt, _behind(k - 1, sc.dt)))
        assert ctrl.step(k)[0].mode == "lost"
    ctrl.halted = False
    clamped = 0
    for k in range(stand, stand + 3000):
        ctrl.offer(_sample(k - 1, sc.dt, _behind(k - 1, sc.dt)))
        out = ctrl.step(k)[0]
        assert out.mode == "ok"
        if not ctrl.resuming:
            assert on_track(np.array(out.xi), sc.delta), k
            break
        assert out.u[0] >= 0.0, (k, out.u)
        clamped += out.u[0] == 0.0
    else:
        raise AssertionError("never back on track")
    assert clamped > 100  # the law did ask to reverse, for seconds: the rule was exercised
    back = k
    for j in range(back + 1, back + 200):  # then the plain law: tracking, and nothing held back any more
        ctrl.offer(_sample(j - 1, sc.dt, _behind(j - 1, sc.dt)))
        assert ctrl.step(j)[0].mode == "ok" and not ctrl.resuming


def test_a_follower_that_never_braked_follows_the_plain_law_backwards_too() -> None:
    """The rule is for resuming only: fault-free runs never stop, so their inputs are the law's to the bit."""
    sc, ctrl = _controller()
    for k in range(1, 400):
        ctrl.offer(_sample(k - 1, sc.dt, _behind(k - 1, sc.dt)))
        out = ctrl.step(k)[0]
    assert out.mode == "ok" and not ctrl.resuming
    assert out.u[0] < 0.0  # what the law says for a target behind it


@pytest.mark.slow
def test_bursty_loss_brakes_the_child_with_its_parent_and_nobody_comes_within_2_delta(work: Path) -> None:
    # The benchmark's lockstep case "burst 0.5 s, 20 %" (seed 1), cut after its worst moment: s1 brakes for
    # holes of 2.2-2.5 s at 12.7 s and 41.8 s; before the braking flag s2 held only once s1 stood still and
    # came within 0.165 m of it at 43.8 s.
    duration = 46.0
    sc = with_overrides(load_scenario("paper"), duration=duration)
    case = Case("burst", ("*:drop=0.2,burst=0.5,seed=1",), window=(0.0, None))
    out = launch(work, case, duration=duration)
    res = analyse_run(sc, out, "lockstep", free_reference(sc), case.window)
    check_records(res)
    # s1's longest hole, found from its own mode changes rather than from this seed's times: long enough that s1
    # brakes to a stand; s2 must hold before s1 stands still, and nobody comes within 2 delta.
    s1 = read_robot(out / "robots", "s1", sc.dt)
    stale = np.r_[0, (s1.modes(s1.t) == "stale").astype(int), 0]
    edges = np.flatnonzero(np.diff(stale))
    spans = [(s1.t[a], s1.t[b - 1]) for a, b in zip(edges[0::2], edges[1::2], strict=True)]
    start, end = max(spans, key=lambda s: s[1] - s[0])
    assert end - start > 1.5, spans
    moved = np.hypot(*np.diff(s1.xy, axis=0).T)
    still = s1.t[1:][(s1.t[1:] > start) & (s1.t[1:] <= end) & (moved == 0.0)]
    assert len(still), f"s1 never stood still in its hole {start:.2f}-{end:.2f} s"
    assert "hold" in modes_between(out, "s2", sc.dt, start, still[0]), (start, still[0])
    assert res.min_distance >= 2 * sc.delta, res.min_distance
