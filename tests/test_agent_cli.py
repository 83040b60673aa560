"""``python -m agents`` options: a mistake is refused in one line, exit 2, before the robot joins the swarm.

Each test runs the robot as its own program, as a user on another host does. Its router endpoint is a free port,
so a robot that wrongly got past its checks fails in a second (exit 3, no router) instead of waiting for one.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.procs import ROOT, env, free_port


def robot(*options: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "agents", "paper", "--id", "s1", "--connect", f"tcp/127.0.0.1:{free_port()}",
            "--connect-timeout", "1", *options]
    return subprocess.run(argv, capture_output=True, text=True, timeout=60, env=env(), cwd=ROOT)


def refusal(res: subprocess.CompletedProcess[str]) -> str:
    """The one line a refused robot prints; it must exit 2 with no traceback."""
    assert res.returncode == 2, res
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    return lines[0]


def test_an_out_that_is_a_file_is_refused_as_swarm_sim_refuses_it(tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("keep me\n")
    assert refusal(robot("--out", str(afile))) == f"swarm: --out {afile}: is a file, not a folder"
    below = afile / "robots"
    assert refusal(robot("--out", str(below))) == f"swarm: --out {below}: {afile} is a file, not a folder"
    assert afile.read_text() == "keep me\n"


def test_a_usable_out_is_made_and_the_robot_goes_on(tmp_path: Path) -> None:
    out = tmp_path / "new" / "robots"
    res = robot("--out", str(out))
    assert res.returncode == 3 and "cannot reach a Zenoh router" in res.stderr, res  # past every check
    assert out.is_dir()


@pytest.mark.parametrize("pose", ["nan,0,0", "a,b,c", "1,2", "0,inf,0", "2e6,0,0"])
def test_a_start_pose_that_is_not_three_finite_numbers_is_refused(pose: str) -> None:
    assert refusal(robot(f"--start-pose={pose}")) == (
        f"python -m agents: argument --start-pose: expected three finite numbers x,y,theta within ±1e+06, got "
        f"{pose!r} (see python -m agents --help)")


def test_a_start_pose_of_three_numbers_is_taken() -> None:
    res = robot("--start-pose=-0.5,1e3,0.3")  # one word, as the launcher writes it: a pose may start with "-"
    assert res.returncode == 3 and "cannot reach a Zenoh router" in res.stderr, res


@pytest.mark.parametrize(("options", "message"), [
    (["--window", "5"], "swarm: --window is for --clock lockstep (this robot's clock is realtime)"),
    (["--start-tick", "5"], "swarm: --start-tick is for --clock lockstep (this robot's clock is realtime)"),
    (["--clock", "lockstep", "--start-tick", "8000"], "swarm: --start-tick 8000: the run's ticks are 0 to 7999"),
    (["--fault", "s1->s2:drop=0.5"], 'swarm: fault "s1->s2:drop=0.5": robot s1 faults its own parent link only, '
                                     "m->s1"),
])
def test_an_option_this_robot_would_ignore_is_refused(options: list[str], message: str) -> None:
    assert refusal(robot(*options)) == message


def test_the_root_refuses_a_fault_on_a_link_it_does_not_shape() -> None:
    argv = [sys.executable, "-m", "agents", "paper", "--id", "m", "--connect", f"tcp/127.0.0.1:{free_port()}",
            "--connect-timeout", "1", "--fault", "m->s1:drop=0.5"]
    res = subprocess.run(argv, capture_output=True, text=True, timeout=60, env=env(), cwd=ROOT)
    assert refusal(res) == 'swarm: fault "m->s1:drop=0.5": robot m is the root: it has no parent link to fault'
    res = subprocess.run([*argv[:-1], "*:drop=0.1"], capture_output=True, text=True, timeout=60, env=env(), cwd=ROOT)
    assert refusal(res) == 'swarm: fault "*:drop=0.1": robot m is the root: it has no parent link to fault'


@pytest.mark.parametrize("options", [["--fault", "m->s1:drop=0.5"], ["--fault", "*:delay=0.1"],
                                     ["--clock", "lockstep", "--window", "5"],
                                     ["--clock", "lockstep", "--start-tick", "7999", "--start-pose=0,0,0"]])
def test_an_option_this_robot_uses_is_taken(options: list[str]) -> None:
    res = robot(*options)
    assert res.returncode == 3 and "cannot reach a Zenoh router" in res.stderr, res
