"""`swarm report`: a run's results from its robots' own records, collected from several folders (hosts)."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from launch.cli import main
from tests.procs import ROOT, env, swarm_cmd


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


def test_a_launchs_out_folder_stands_for_its_robots_folder(sim_run: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    robot_records(sim_run / "trajectory.csv", {"m": tmp_path / "run" / "robots", "s1": tmp_path / "run" / "robots"})
    assert main(["report", "paper", str(tmp_path / "run"), "--out", str(tmp_path / "report"), "--quiet"]) == 0
    assert "no record of s2: it has no rows in trajectory.csv" in capsys.readouterr().err
    rows = (tmp_path / "report" / "trajectory.csv").read_text().splitlines()[1:]
    assert rows and {r.split(",")[1] for r in rows} == {"m", "s1"}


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
