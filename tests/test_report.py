"""`swarm report`: a run's results from its robots' own records, collected from several folders (hosts)."""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
from pathlib import Path

import pytest

from launch.cli import main
from tests.procs import ROOT, env, stopped_while_writing, swarm_cmd


def robot_records(trajectory: Path, folders: dict[str, Path]) -> None:
    """Each robot's rows of a trajectory.csv as that robot writes its own record (no header), in its folder."""
    lines = trajectory.read_text().splitlines(keepends=True)[1:]
    for rid, folder in folders.items():
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{rid}.csv").write_text("".join(ln for ln in lines if ln.split(",")[1] == rid))
        (folder / f"{rid}.json").write_text(json.dumps({"ticks": 2001, "first_tick_wall": 100.0,
                                                        "last_tick_wall": 104.5 if rid == "s2" else 104.0}))


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report") / "sim"
    assert main(["sim", "paper", "--duration", "20", "--out", str(out), "--quiet"]) == 0
    return out


def test_records_from_two_hosts_give_the_runs_trajectory_summary_and_figures(sim_run: Path, tmp_path: Path) -> None:
    robot_records(sim_run / "trajectory.csv", {"m": tmp_path / "host1", "s1": tmp_path / "host1",
                                                "s2": tmp_path / "host2"})
    out = tmp_path / "report"
    res = subprocess.run(swarm_cmd("report", "paper", "--duration", "20", str(tmp_path / "host1"),
                                   str(tmp_path / "host2"), "--out", str(out), "--plot"),
                         capture_output=True, text=True, timeout=120, env=env(), cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert (out / "trajectory.csv").read_text() == (sim_run / "trajectory.csv").read_text()
    got, want = (json.loads((d / "summary.json").read_text()) for d in (out, sim_run))
    assert got["robots"] == want["robots"]
    assert got["counters"]["s2"]["ticks"] == 2001 and got["ticking_wall_s"] == pytest.approx(4.5)
    assert all((out / f"fig{i}.png").stat().st_size > 10_000 for i in (3, 4, 5, 6))
    assert "wrote" in res.stderr and re.search(r"│\s+s2\s+│", res.stderr)  # the summary table, on stderr
    assert "wall time 4.50 s (the robots' first tick to their last)" in res.stderr


def test_a_launchs_out_folder_stands_for_its_robots_folder(sim_run: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    robot_records(sim_run / "trajectory.csv", {"m": tmp_path / "run" / "robots", "s1": tmp_path / "run" / "robots"})
    assert main(["report", "paper", str(tmp_path / "run"), "--out", str(tmp_path / "report"), "--quiet"]) == 0
    assert "no record of s2: it has no rows in trajectory.csv" in capsys.readouterr().err
    rows = (tmp_path / "report" / "trajectory.csv").read_text().splitlines()[1:]
    assert rows and {r.split(",")[1] for r in rows} == {"m", "s1"}
    s2 = json.loads((tmp_path / "report" / "summary.json").read_text())["robots"]["s2"]
    assert s2["final_t"] is None and s2["final_e12"] is None, s2  # no last tick of a robot that has no record


def test_records_beside_an_empty_robots_folder_are_read(sim_run: Path, tmp_path: Path) -> None:
    robot_records(sim_run / "trajectory.csv", {rid: tmp_path / "run" for rid in ("m", "s1", "s2")})
    (tmp_path / "run" / "robots").mkdir()  # e.g. a launch's that never started a robot
    assert main(["report", "paper", str(tmp_path / "run"), "--out", str(tmp_path / "report"), "--quiet"]) == 0
    assert (tmp_path / "report" / "trajectory.csv").read_bytes() == (sim_run / "trajectory.csv").read_bytes()


def test_a_robot_recorded_in_two_folders_is_refused(sim_run: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    robot_records(sim_run / "trajectory.csv", {"m": tmp_path / "a", "s1": tmp_path / "a"})
    robot_records(sim_run / "trajectory.csv", {"m": tmp_path / "b"})
    assert main(["report", "paper", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"swarm: robot m has a record in {tmp_path / 'a'} and in {tmp_path / 'b'}: give only one of them"
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(("make", "message"), [
    (lambda d: None, "{d}: not a folder"),
    (lambda d: d.mkdir(), "no record of any robot of paper in {d}"),
])
def test_a_folder_without_records_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str], make: object,
                                           message: str) -> None:
    d = tmp_path / "records"
    make(d)  # type: ignore[operator]
    assert main(["report", "paper", str(d), "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip() == "swarm: " + message.format(d=d)


def test_launch_plot_needs_an_out_folder(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["launch", "paper", "--plot", "--no-dashboard"]) == 2
    assert capsys.readouterr().err.strip() == "swarm: --plot writes the figures into --out DIR: give one"


CIRC = """name = "circ"
duration = 20.0
dt = 0.05

[reference]
type = "lissajous"
amplitude = [1.0, 1.0]
frequency = [0.2, 0.1]
phase = [0.0, 0.0]
center = [0.0, 0.0]

[[robot]]
id = "m"
pose = [0.3, -0.4, 0.0]

[[robot]]
id = "a"
parent = "m"
pose = [-0.6, -0.8, 0.3]
"""


@pytest.mark.parametrize(("options", "wrong"), [
    (["--duration", "20", "--dt", "0.02"], "times are not on the scenario's tick grid of dt = 0.02 s (t = 0.01)"),
    (["--duration", "2"], "times run past the scenario's duration of 2 s (t = 2.0)"),
])
def test_a_dt_or_duration_the_records_do_not_have_is_refused(sim_run: Path, tmp_path: Path, options: list[str],
                                                             wrong: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Placed on another grid, records lose or merge ticks (dt 0.02: t = 0.01 took t = 0's place); cut at another
    duration, they would be summarized as a run they are not."""
    robot_records(sim_run / "trajectory.csv", {rid: tmp_path / "run" for rid in ("m", "s1", "s2")})
    out = tmp_path / "report"
    assert main(["report", "paper", *options, str(tmp_path / "run"), "--out", str(out), "--quiet"]) == 2
    assert capsys.readouterr().err.strip() == f"swarm: {tmp_path / 'run' / 'm.csv'}: {wrong}"
    assert not (out / "trajectory.csv").exists() and not (out / "summary.json").exists()


def test_a_refused_report_leaves_the_earlier_results_in_its_folder(sim_run: Path, tmp_path: Path) -> None:
    """The records are checked against the scenario only as they are joined: the earlier report's files (or a
    launch's own, when --out is its folder) stay until the new ones are whole."""
    robot_records(sim_run / "trajectory.csv", {rid: tmp_path / "run" for rid in ("m", "s1", "s2")})
    out = tmp_path / "report"
    assert main(["report", "paper", "--duration", "20", str(tmp_path / "run"), "--out", str(out), "--quiet",
                 "--plot"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["report", "paper", "--duration", "2", str(tmp_path / "run"), "--out", str(out), "--quiet"]) == 2
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(before) == ["fig3.png", "fig4.png", "fig5.png", "fig6.png", "summary.json", "trajectory.csv"]


def test_a_report_stopped_by_sigterm_while_writing_leaves_the_earlier_results_whole(sim_run: Path,
                                                                                   tmp_path: Path) -> None:
    """SIGTERM (`timeout`, a job scheduler) ends it as Ctrl-C does, in one line with exit 143: it ended where it
    was, leaving a half-written trajectory.csv in a hidden folder of --out."""
    robot_records(sim_run / "trajectory.csv", {rid: tmp_path / "run" for rid in ("m", "s1", "s2")})
    out = tmp_path / "report"
    argv = ["report", "paper", "--duration", "20", str(tmp_path / "run"), "--out", str(out), "--quiet"]
    assert main(argv) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    res = stopped_while_writing("launch.report_cmd", "write_results", signal.SIGTERM, argv)
    assert res.returncode == 143, res
    assert res.stderr.strip().splitlines() == ["swarm: stopped by SIGTERM"], res.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(before) == ["summary.json", "trajectory.csv"]


def test_an_out_folder_that_is_a_file_is_called_one(sim_run: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    robot_records(sim_run / "trajectory.csv", {rid: tmp_path / "run" for rid in ("m", "s1", "s2")})
    (tmp_path / "a-file").write_text("mine")
    assert main(["report", "paper", str(tmp_path / "run"), "--out", str(tmp_path / "a-file"), "--quiet"]) == 2
    assert capsys.readouterr().err.strip() == f"swarm: --out {tmp_path / 'a-file'}: is a file, not a folder"
    assert (tmp_path / "a-file").read_text() == "mine"


def test_another_scenarios_records_are_refused(sim_run: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    robot_records(sim_run / "trajectory.csv", {rid: tmp_path / "run" for rid in ("m", "s1", "s2")})
    (tmp_path / "circ.toml").write_text(CIRC)
    assert main(["report", str(tmp_path / "circ.toml"), str(tmp_path / "run"), "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.splitlines() == [  # (circ's robots: m alone)
        f"warning: {tmp_path / 'run'}: s1.csv, s2.csv are records of robots that circ does not have: left out",
        f"swarm: {tmp_path / 'run' / 'm.csv'}: times are not on the scenario's tick grid of dt = 0.05 s (t = 0.01)"]


def test_bad_record_and_counters_files_are_warned_about_and_the_rest_used(sim_run: Path, tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    robot_records(sim_run / "trajectory.csv", {rid: run for rid in ("m", "s1", "s2")})
    m = (run / "m.csv").read_bytes()
    (run / "m.csv").write_bytes(m + b"\xff\xfe\n" + b"garbage,line\n")
    s1 = (run / "s1.csv").read_text().splitlines(keepends=True)
    s1[9] = s1[9].replace(",s1,", ",s1,abc", 1)
    (run / "s1.csv").write_text("".join(s1) + m.decode().splitlines(keepends=True)[0])  # and one of m's rows
    (run / "s2.json").write_text('{"ticks": 20')  # cut short
    out = tmp_path / "report"
    assert main(["report", "paper", "--duration", "20", str(run), "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().err.splitlines() == [
        f"warning: {run / 'm.csv'}: skipped 2 of 2002 lines (first: line 2001, not UTF-8); the rest is used",
        f"warning: {run / 's1.csv'}: skipped 2 of 2001 lines (first: line 10, not a number); the rest is used",
        f"warning: {run / 's2.json'}: not a JSON object (cut short?): kept in summary.json as \"unreadable\" text",
        "warning: s1's record lacks 1 of the 2000 recorded ticks (t = 0.09 s): ticks it did not run (it died and "
        "was restarted, or fell behind and skipped them), or lines missing from its file",
    ]
    rows = (out / "trajectory.csv").read_text().splitlines()[1:]
    assert len(rows) == 3 * 2000 - 1 and not any(r.startswith("0.09,s1,") for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counters"]["s2"] == {"unreadable": '{"ticks": 20'} and summary["counters"]["m"]["ticks"] == 2001


def test_records_that_end_before_the_duration_are_summarized_as_a_run_stopped_there(
        sim_run: Path, tmp_path: Path) -> None:
    """As after Ctrl-C at t = 3.2 of a 30 s run: "duration" stays the planned one, the extent says where the
    records end, and the RMS figures cover all of the 3.2 s (the last 20 s of fewer)."""
    run = tmp_path / "run"
    robot_records(sim_run / "trajectory.csv", {rid: run for rid in ("m", "s1", "s2")})
    for rid in ("m", "s1", "s2"):
        lines = (run / f"{rid}.csv").read_text().splitlines(keepends=True)
        (run / f"{rid}.csv").write_text("".join(lines[:320]))  # t = 0 .. 3.19
    assert main(["report", "paper", "--duration", "30", str(run), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    got = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert (got["duration"], got["recorded_until"], got["complete"], got["rms_window_s"]) == (30.0, 3.2, False, 3.2)
    s2_rows = [ln.split(",") for ln in (run / "s2.csv").read_text().splitlines()]
    e12 = [math.hypot(float(r[7]), float(r[8])) for r in s2_rows]
    assert got["robots"]["s2"]["rms_e12"] == pytest.approx(math.sqrt(sum(e * e for e in e12) / len(e12)))


def test_a_whole_runs_summary_says_it_is_complete_and_a_sims_is_unchanged(sim_run: Path, tmp_path: Path) -> None:
    robot_records(sim_run / "trajectory.csv", {rid: tmp_path / "run" for rid in ("m", "s1", "s2")})
    assert main(["report", "paper", "--duration", "20", str(tmp_path / "run"), "--out", str(tmp_path / "r"),
                 "--quiet"]) == 0
    got, sim = (json.loads((d / "summary.json").read_text()) for d in (tmp_path / "r", sim_run))
    assert (got["duration"], got["recorded_until"], got["complete"], got["rms_window_s"]) == (20.0, 20.0, True, 20.0)
    assert got["robots"] == sim["robots"]
    assert not {"recorded_until", "complete", "rms_window_s"} & set(sim)  # swarm sim always runs to the end


def test_counters_whose_wall_times_are_not_times_are_warned_about(sim_run: Path, tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    robot_records(sim_run / "trajectory.csv", {rid: run for rid in ("m", "s1", "s2")})
    (run / "m.json").write_text('{"first_tick_wall": "x", "last_tick_wall": 3}')
    (run / "s1.json").write_text('{"first_tick_wall": [1], "last_tick_wall": 12.5}')
    (run / "s2.json").write_text('{"first_tick_wall": 2, "last_tick_wall": 10}')
    out = tmp_path / "report"
    assert main(["report", "paper", "--duration", "20", str(run), "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().err.splitlines() == [
        "warning: robot m's counters: first_tick_wall is \"x\", not a time: left out of the run's wall time",
        "warning: robot s1's counters: first_tick_wall is [1], not a time: left out of the run's wall time",
    ]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticking_wall_s"] == 12.5 - 2


def test_a_robot_whose_file_holds_none_of_its_rows_is_named_as_without_record(
        sim_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    robot_records(sim_run / "trajectory.csv", {rid: run for rid in ("m", "s1", "s2")})
    (run / "s2.csv").write_text((run / "s1.csv").read_text())  # a copy gone wrong
    assert main(["report", "paper", str(run), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[-1] == "warning: no record of s2: it has no rows in trajectory.csv", err
    assert err[0] == (f"warning: {run / 's2.csv'}: skipped 2000 of 2000 lines (first: line 1, a row of robot 's1', "
                      "not of s2); none is left"), err


def test_a_record_cut_short_or_with_lines_lost_is_named(sim_run: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """The others' records run to the end: s1's file cut at t = 6.39 s, s2's missing t = 10.00 .. 11.99 s and
    15.00 s; the run is still joined, and its summary's figures for them are those of their ticks."""
    run = tmp_path / "run"
    robot_records(sim_run / "trajectory.csv", {rid: run for rid in ("m", "s1", "s2")})
    s1 = (run / "s1.csv").read_text().splitlines(keepends=True)
    (run / "s1.csv").write_text("".join(s1[:640]))
    s2 = (run / "s2.csv").read_text().splitlines(keepends=True)
    (run / "s2.csv").write_text("".join(s2[:1000] + s2[1200:1500] + s2[1501:]))
    assert main(["report", "paper", "--duration", "20", str(run), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert capsys.readouterr().err.splitlines() == [
        "warning: s1's record ends 1360 ticks before the others' (its last at t = 6.39 s): it stopped or died "
        "first, or its file was cut short; its final figures are those of its last tick",
        "warning: s2's record lacks 201 of the 2000 recorded ticks (t = 10 to 11.99 s, and 1 more gap): ticks it "
        "did not run (it died and was restarted, or fell behind and skipped them), or lines missing from its file",
        # s1's body is taken to stand where it was last recorded, which s2 passes (here s1 ran on, in the sim)
        "warning: s1 and s2 came within 0.0883 m of each other at t = 9.37 s, s1 where it was last recorded "
        "(t = 6.39 s), closer than 2 delta (0.2 m)",
    ]
    # A robot's final figures are those of its own last tick (a lockstep run stopped by Ctrl-C ends each robot at
    # a tick of its own: they read null when they were taken at the others' last tick).
    import numpy as np

    from swarm.record import read_trajectory

    full = read_trajectory(sim_run / "trajectory.csv")
    s1_e12 = np.hypot(full.column("e1")[:, 1], full.column("e2")[:, 1])
    r = json.loads((tmp_path / "r" / "summary.json").read_text())["robots"]
    assert r["s1"]["final_t"] == pytest.approx(6.39) and r["s1"]["final_e12"] == float(s1_e12[639]), r["s1"]
    assert r["m"]["final_t"] == r["s2"]["final_t"] == pytest.approx(19.99) and r["s2"]["final_e12"] is not None


def test_a_robot_that_re_attached_is_summarized_with_the_parent_it_followed_at_the_end(
        sim_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    robot_records(sim_run / "trajectory.csv", {rid: run for rid in ("m", "s1", "s2")})
    (run / "s2.json").write_text(json.dumps({"ticks": 2000, "parent": "m", "events": [[5.02, "reattached to m"]]}))
    (run / "s1.json").write_text(json.dumps({"ticks": 2000, "parent": "nosuch"}))  # not a robot: left as it was
    assert main(["report", "paper", "--duration", "20", str(run), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    robots = json.loads((tmp_path / "r" / "summary.json").read_text())["robots"]
    assert (robots["s2"]["parent"], robots["s2"]["scenario_parent"]) == ("m", "s1")
    assert robots["s1"]["parent"] == "m" and "scenario_parent" not in robots["s1"]
    assert robots["m"]["parent"] is None and "scenario_parent" not in robots["m"]


LAUNCH_FACTS = {"clock": "lockstep", "failed": ["s2"], "killed": {"s1": 5.0}, "restarts": {"s1": 1},
                "router_outages": [{"start": 3.0, "end": 4.5}]}


def test_a_report_into_a_launchs_folder_keeps_what_the_launch_said_and_takes_its_duration(
        sim_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    robot_records(sim_run / "trajectory.csv", {rid: run / "robots" for rid in ("m", "s1", "s2")})
    (run / "summary.json").write_text(json.dumps({"scenario": "paper", "duration": 20.0, "dt": 0.01, **LAUNCH_FACTS}))
    assert main(["report", "paper", str(run), "--out", str(run), "--quiet"]) == 0  # no --duration: the launch's
    assert capsys.readouterr().err == ""
    got = json.loads((run / "summary.json").read_text())
    assert {k: got[k] for k in LAUNCH_FACTS} == LAUNCH_FACTS
    assert (got["duration"], got["complete"]) == (20.0, True)
    sim = json.loads((sim_run / "summary.json").read_text())
    assert got["robots"] == sim["robots"]


def test_a_launch_summary_of_another_scenario_is_said_and_left_out(sim_run: Path, tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    robot_records(sim_run / "trajectory.csv", {rid: run / "robots" for rid in ("m", "s1", "s2")})
    (run / "summary.json").write_text(json.dumps({"scenario": "other", "duration": 20.0, **LAUNCH_FACTS}))
    assert main(["report", "paper", "--duration", "20", str(run), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert capsys.readouterr().err.splitlines() == [
        f"warning: {run / 'summary.json'} is of a run of 'other', not of paper: what that launch said of its run "
        "(kills, failures) is left out"]
    assert "killed" not in json.loads((tmp_path / "r" / "summary.json").read_text())


def test_records_the_scenario_has_no_robot_for_ticks_written_twice_and_missing_counters_are_said(
        sim_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    robot_records(sim_run / "trajectory.csv", {rid: run for rid in ("m", "s1", "s2", "s9")})
    lines = (run / "s1.csv").read_text().splitlines(keepends=True)
    again = lines[103].replace(",s1,", ",s1,9", 1)  # t = 1.03 once more, other figures: a second run's line
    (run / "s1.csv").write_text("".join(lines) + again)
    (run / "s2.json").unlink()
    assert main(["report", "paper", "--duration", "20", str(run), "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert capsys.readouterr().err.splitlines() == [
        f"warning: {run}: s9.csv is the record of a robot that paper does not have: left out",
        f"warning: {run / 's1.csv'}: 1 tick(s) written again with other figures (first: line 2001, t = 1.03): "
        "the last line of each is used",
        f"warning: no counters of s2 ({run / 's2.json'}): its ticks, drops and wall times are left out of "
        "summary.json",
    ]
    rows = (tmp_path / "r" / "trajectory.csv").read_text().splitlines(keepends=True)
    assert again in rows and lines[103] not in rows
