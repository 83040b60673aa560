"""The run folders of `swarm launch` (launch/out_dir.py): --out checked before any work; without --out, a
temporary one, and those that killed launchers left behind are removed by the next launch."""

from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

import pytest

from launch import out_dir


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
