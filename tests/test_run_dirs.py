"""The run folders of `swarm launch` (launch/out_dir.py): --out checked before any work; without --out, a
temporary one, and those that killed launchers left behind are removed by the next launch."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from launch import out_dir
from tests.procs import ROOT, env


@pytest.fixture
def tmpdir_here(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    return tmp_path


def test_a_temporary_run_folder_is_marked_with_its_launcher(tmpdir_here: Path) -> None:
    d = out_dir.temporary_run_dir("paper")
    assert d.parent == tmpdir_here and d.name.startswith("swarm-paper-")
    pid, start = (d / out_dir.OWNER_FILE).read_text().split()
    assert int(pid) == os.getpid() and start == out_dir._start_time(os.getpid())


def test_the_folders_of_killed_launchers_go_and_nothing_else(tmpdir_here: Path) -> None:
    dead = subprocess.Popen(["true"])
    dead.wait()
    killed = tmpdir_here / "swarm-paper-killed"
    (killed / "secrets").mkdir(parents=True)
    (killed / out_dir.OWNER_FILE).write_text(f"{dead.pid} 12345\n")
    reused = tmpdir_here / "swarm-paper-reused"  # its PID is alive, but another process's (a later start)
    reused.mkdir()
    (reused / out_dir.OWNER_FILE).write_text(f"{os.getpid()} 1\n")
    live = out_dir.temporary_run_dir("paper")  # this process's: its launcher still runs
    foreign = tmpdir_here / "swarm-notes"  # no mark: not a run folder
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    newest = out_dir.temporary_run_dir("chain")
    assert not killed.exists() and not reused.exists()
    assert live.exists() and newest.exists() and (foreign / "keep.txt").read_text() == "mine"


def test_staged_results_replace_the_earlier_ones_only_when_whole(tmp_path: Path) -> None:
    for name in ("trajectory.csv", "summary.json", "fig3.png", "notes.txt"):
        (tmp_path / name).write_text("earlier")
    with pytest.raises(RuntimeError), out_dir.staged_results(tmp_path) as stage:
        (stage / "trajectory.csv").write_text("half")
        raise RuntimeError("failed half-way")
    with out_dir.staged_results(tmp_path):
        pass  # a run that wrote nothing
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {
        "trajectory.csv": "earlier", "summary.json": "earlier", "fig3.png": "earlier", "notes.txt": "earlier"}
    with out_dir.staged_results(tmp_path) as stage:
        for name in ("trajectory.csv", "summary.json"):
            (stage / name).write_text("new")
    # the earlier run's figure goes with its other files; what is not a result stays
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {
        "trajectory.csv": "new", "summary.json": "new", "notes.txt": "earlier"}


def test_a_staging_folder_left_by_a_killed_run_goes_with_the_next_run(tmp_path: Path) -> None:
    dead = subprocess.Popen(["true"])
    dead.wait()
    left = tmp_path / f"{out_dir.STAGING_PREFIX}killed"
    left.mkdir()
    (left / "trajectory.csv").write_text("half")
    (left / out_dir.OWNER_FILE).write_text(f"{dead.pid} 12345\n")
    with out_dir.staged_results(tmp_path) as stage, out_dir.staged_results(tmp_path) as beside:
        assert stage.exists()  # another run's, still going: kept
    assert not left.exists() and not stage.exists() and not beside.exists()


def test_an_out_folder_in_the_place_of_something_else_says_what_is_there(tmp_path: Path) -> None:
    (tmp_path / "link").symlink_to(tmp_path / "nowhere")
    os.mkfifo(tmp_path / "fifo")
    for name, what in (("link", "is a link to nothing, not a folder"), ("fifo", "is not a folder")):
        with pytest.raises(out_dir.OutDirError) as exc:
            out_dir.prepare(tmp_path / name / "run")
        assert str(exc.value) == f"--out {tmp_path / name / 'run'}: {tmp_path / name} {what}"


_STOPPED_WHILE_MOVING = """
import os, signal, sys
from pathlib import Path
from launch import out_dir

real_replace = os.replace
def replace(src, dst):
    if src.name == "trajectory.csv":  # the first moved into place
        os.kill(os.getpid(), signal.SIGTERM)
    real_replace(src, dst)
os.replace = replace
try:
    with out_dir.staged_results(Path(sys.argv[1])) as stage:
        for name in ("trajectory.csv", "summary.json"):
            (stage / name).write_text("new")
except out_dir.Stopped as exc:
    sys.exit(100 + exc.signum)
"""


def test_a_stop_while_the_results_move_into_place_waits_for_them_all(tmp_path: Path) -> None:
    """Raised between two files, it would leave the folder with one run's trajectory and another's summary."""
    for name in ("trajectory.csv", "summary.json"):
        (tmp_path / name).write_text("earlier")
    res = subprocess.run([sys.executable, "-c", _STOPPED_WHILE_MOVING, str(tmp_path)], capture_output=True,
                         text=True, timeout=60, env=env(), cwd=ROOT,
                         preexec_fn=lambda: signal.signal(signal.SIGTERM, signal.SIG_DFL))
    assert res.returncode == 100 + signal.SIGTERM, res
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {"trajectory.csv": "new", "summary.json": "new"}
