"""The paper's simulation (Section 3) through ``swarm sim paper``: its results and the files it writes.

The 80 s run (8000 ticks of 0.01 s) is made once per module, by the command line, with every tick
recorded and again with ``--record-every 10``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from launch.cli import main
from swarm.record import COLUMNS, RMS_WINDOW, Records, read_trajectory
from swarm.scenario import Scenario, load_scenario
from swarm.tick import tick_time

TICKS = 8000
IDS = ("m", "s1", "s2")

SUMMARY_FIELDS = {"scenario", "duration", "dt", "robots", "min_distance", "two_delta", "wall_time_s"}
ROBOT_FIELDS = {
    "parent",
    "initial_e12",
    "final_e12",
    "final_e3",
    "rms_e12",
    "rms_e3",
    "observer_rms",
    "observer_final",
    "min_distance",
    "collision_margin",
}


@dataclass(frozen=True)
class Run:
    out: Path
    lines: list[str]  # trajectory.csv
    rec: Records
    summary: dict[str, Any]


def _run(out: Path, *extra: str) -> Run:
    assert main(["sim", "paper", "--out", str(out), "--quiet", *extra]) == 0
    csv = out / "trajectory.csv"
    return Run(
        out=out,
        lines=csv.read_text().splitlines(),
        rec=read_trajectory(csv),
        summary=json.loads((out / "summary.json").read_text()),
    )


@pytest.fixture(scope="module")
def sc() -> Scenario:
    return load_scenario("paper")


@pytest.fixture(scope="module")
def full(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return _run(tmp_path_factory.mktemp("paper-sim"))


@pytest.fixture(scope="module")
def thinned(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return _run(tmp_path_factory.mktemp("paper-sim-every-10"), "--record-every", "10")


def _e12(rec: Records) -> np.ndarray:
    return np.hypot(rec.column("e1"), rec.column("e2"))


def _obs(rec: Records) -> np.ndarray:
    return np.sqrt(rec.column("obs_x") ** 2 + rec.column("obs_y") ** 2 + rec.column("obs_theta") ** 2)


# --- the paper's results ---------------------------------------------------------------------------


def test_the_scenario_is_the_papers(sc: Scenario) -> None:
    assert (sc.duration, sc.dt, sc.ticks) == (80.0, 0.01, TICKS)
    assert sc.tree.ids == IDS and [r.parent for r in sc.robots] == [None, "m", "s1"]
    assert [r.delay for r in sc.robots] == [0.0, 3.0, 3.0]


def test_every_robots_position_error_falls_by_100x(full: Run) -> None:
    e12 = _e12(full.rec)
    assert np.isfinite(e12).all()
    for i, rid in enumerate(IDS):
        assert e12[0, i] > 0.1, rid  # each robot starts off its target
        assert e12[-1, i] <= e12[0, i] / 100, (rid, e12[0, i], e12[-1, i])
        # ... and stays down: over the last 20 s the error is 100x below the start too.
        assert e12[full.rec.t >= full.rec.t[-1] - RMS_WINDOW, i].max() <= e12[0, i] / 100, rid


def test_heading_errors_converge(full: Run) -> None:
    e3 = np.abs(full.rec.column("e3"))
    assert (e3[-1] < 1e-3).all(), e3[-1]


def test_observer_errors_go_to_zero(full: Run) -> None:
    obs = _obs(full.rec)
    last = full.rec.t >= full.rec.t[-1] - RMS_WINDOW
    for i, rid in enumerate(IDS[1:], start=1):
        assert obs[1, i] > 0.1, rid  # starts at the scenario's initial_error (0.2 on each axis)
        assert obs[-1, i] < 1e-6, (rid, obs[-1, i])
        rms = math.sqrt(float(np.mean(obs[last, i] ** 2)))
        assert rms < 1e-6, (rid, rms)


def test_collision_margins_are_positive(full: Run, sc: Scenario) -> None:
    robots = full.summary["robots"]
    assert robots["m"]["collision_margin"] is None  # the root follows no one
    for rid in IDS[1:]:
        margin = robots[rid]["collision_margin"]
        assert isinstance(margin, float) and margin > 0, (rid, margin)
        # min_t |p(t) - p(t - T)| - 2 delta, with T = 3 s on the paper's path: about 0.208 - 0.2.
        assert margin < 0.05


def test_the_readmes_figures_of_the_paper_run(full: Run, sc: Scenario) -> None:
    """What the README states about this run: every follower's |(e1, e2)| falls by more than 1e6, the master's
    by more than 4000, and no two robots ever come closer than 0.206 m (2 delta = 0.2 m)."""
    e12 = np.hypot(full.rec.column("e1"), full.rec.column("e2"))
    falls = e12[0] / e12[-1]
    assert falls[0] > 4000 and (falls[1:] > 1e6).all(), falls
    assert 0.2055 <= full.summary["min_distance"] < 0.2065, full.summary["min_distance"]


def test_robots_keep_2_delta_apart_once_in_formation(full: Run, sc: Scenario) -> None:
    """The collision condition is about the formation on the path, i.e. after the start's transient."""
    xy = full.rec.values[:, :, 0:2]
    later = full.rec.t >= 20.0
    for a in range(3):
        for b in range(a + 1, 3):
            d = np.hypot(*(xy[later, a] - xy[later, b]).T)
            assert d.min() > 2 * sc.delta, (IDS[a], IDS[b], d.min())


# --- summary.json ----------------------------------------------------------------------------------


def test_summary_has_the_documented_fields(full: Run, sc: Scenario) -> None:
    s = full.summary
    assert s.keys() >= SUMMARY_FIELDS
    assert s["scenario"] == "paper" and s["duration"] == 80.0 and s["dt"] == 0.01
    assert s["two_delta"] == pytest.approx(2 * sc.delta)
    assert s["wall_time_s"] > 0
    assert list(s["robots"]) == list(IDS)
    for rid, r in s["robots"].items():
        assert r.keys() >= ROBOT_FIELDS, rid
        assert r["parent"] == sc.robot(rid).parent
        for k in ("initial_e12", "final_e12", "final_e3", "rms_e12", "rms_e3", "min_distance"):
            assert isinstance(r[k], float) and math.isfinite(r[k]) and r[k] >= 0, (rid, k)
        follower = r["parent"] is not None
        for k in ("observer_rms", "observer_final", "collision_margin"):
            assert (r[k] is not None) == follower, (rid, k)
    assert s["min_distance"] == pytest.approx(min(r["min_distance"] for r in s["robots"].values()))


def test_summary_agrees_with_the_trajectory(full: Run) -> None:
    e12, obs = _e12(full.rec), _obs(full.rec)
    last = full.rec.t >= full.rec.t[-1] - RMS_WINDOW
    for i, rid in enumerate(IDS):
        r = full.summary["robots"][rid]
        assert r["initial_e12"] == pytest.approx(e12[0, i], rel=1e-12)
        assert r["final_e12"] == pytest.approx(e12[-1, i], rel=1e-12)
        assert r["rms_e12"] == pytest.approx(math.sqrt(float(np.mean(e12[last, i] ** 2))), rel=1e-9)
        if i:
            assert r["observer_final"] == pytest.approx(obs[-1, i], rel=1e-9, abs=1e-18)


# --- trajectory.csv --------------------------------------------------------------------------------


def test_trajectory_columns(full: Run) -> None:
    assert full.lines[0] == "t,robot,x,y,theta,v,omega,e1,e2,e3,obs_x,obs_y,obs_theta"
    assert tuple(full.lines[0].split(",")) == COLUMNS


def test_one_row_per_robot_per_tick(full: Run) -> None:
    rows = [line.split(",") for line in full.lines[1:]]
    assert len(rows) == TICKS * len(IDS)
    assert all(len(r) == len(COLUMNS) for r in rows)
    assert [r[1] for r in rows] == list(IDS) * TICKS  # robots in scenario order within each tick
    t = np.array([float(r[0]) for r in rows]).reshape(TICKS, len(IDS))
    assert (t == t[:, :1]).all()  # one time per tick
    assert np.array_equal(t[:, 0], tick_time(np.arange(TICKS), 0.01))  # t_k = k dt, to the bit
    assert np.array_equal(full.rec.t, t[:, 0])


def test_obs_cells_are_empty_for_the_root_only(full: Run) -> None:
    rows = [line.split(",") for line in full.lines[1:]]
    for k, r in enumerate(rows):
        tick, robot = divmod(k, len(IDS))
        obs = r[10:13]
        assert all(r[2:10]), (tick, r)  # pose, input and tracking error always present
        if robot == 0:
            assert obs == ["", "", ""], (tick, r)
        elif tick > 0:  # at tick 0 no parent sample has arrived yet, so there is no estimate
            assert all(obs), (tick, r)


def test_record_every_10_thins_the_rows_by_10(full: Run, thinned: Run) -> None:
    assert thinned.lines[0] == full.lines[0]
    assert len(thinned.lines) - 1 == (TICKS // 10 + 1) * len(IDS)
    # The same run, recorded at ticks 0, 10, 20, ... and its last: the very same rows.
    n = len(IDS)
    body = full.lines[1:]
    kept = [*range(0, TICKS, 10), TICKS - 1]
    expect = [line for k in kept for line in body[k * n : (k + 1) * n]]
    assert thinned.lines[1:] == expect
    assert np.array_equal(thinned.rec.t, tick_time(np.array(kept), 0.01))
    # so the summary's final figures are the run's, and it says what it was made of
    for rid in IDS:
        assert thinned.summary["robots"][rid]["final_e12"] == full.summary["robots"][rid]["final_e12"]
    assert thinned.summary["record_every"] == 10 and "record_every" not in full.summary
