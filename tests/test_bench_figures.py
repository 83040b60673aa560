"""How the benchmarks turn what they read into figures and verdicts, without timing anything."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # benchmarks/ is not an installed package

from benchmarks import swarm_scale


def _counters(ticks: int, misses: int = 0, skipped: int = 0, delivered: int = 0) -> dict[str, Any]:
    return {"ticks": ticks, "deadline_misses": misses, "skipped_ticks": skipped, "delivered": delivered}


def test_skipped_ticks_count_as_deadline_misses_and_as_undelivered_samples() -> None:
    parent_of = {"m": None, "s1": "m"}
    steady = swarm_scale.run_figures({"m": _counters(100), "s1": _counters(100, misses=1, delivered=99)}, parent_of)
    assert steady["deadline_miss_rate"] == pytest.approx(1 / 200)
    assert steady["delivered_fraction"] == pytest.approx(99 / 100)
    # The leader stalls and jumps 10 ticks ahead: 90 ticks run, none of them late.  Before, that read as
    # 0.5 % misses and 99 % delivered, a pass.
    stalled = swarm_scale.run_figures({"m": _counters(90, skipped=10), "s1": _counters(100, misses=1, delivered=89)},
                                      parent_of)
    assert stalled["deadline_miss_rate"] == pytest.approx((1 + 10) / (190 + 10))
    assert stalled["delivered_fraction"] == pytest.approx(89 / 100)
    assert stalled["skipped_ticks"] == 10


def test_counters_without_skipped_ticks_read_as_none_skipped() -> None:
    old = {"m": {"ticks": 50, "deadline_misses": 0, "delivered": 0}, "s1": {"ticks": 50, "deadline_misses": 2,
                                                                            "delivered": 50}}
    res = swarm_scale.run_figures(old, {"m": None, "s1": "m"})
    assert res == {"deadline_miss_rate": 2 / 100, "delivered_fraction": 1.0, "skipped_ticks": 0}


class _FakeLaunch:
    """A launcher that has exited before the first sample, or whose poll raises once (a sampler bug, Ctrl-C)."""

    def __init__(self, polls: list[int | BaseException | None]) -> None:
        self.polls, self.pid, self.returncode = polls, os.getpid(), 0

    def poll(self) -> int | None:
        p = self.polls.pop(0) if len(self.polls) > 1 else self.polls[0]
        if isinstance(p, BaseException):
            raise p
        return p


@pytest.mark.parametrize("raises", [False, True])
def test_the_scale_sampler_restores_its_priority_and_removes_its_folder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, raises: bool) -> None:
    made: list[Path] = []

    def mkdtemp(prefix: str) -> str:
        made.append(tmp_path / f"{prefix}run")
        made[-1].mkdir()
        return str(made[-1])

    polls: list[int | BaseException | None] = [None, RuntimeError("boom"), 0] if raises else [0]
    monkeypatch.setattr(swarm_scale.tempfile, "mkdtemp", mkdtemp)
    monkeypatch.setattr(swarm_scale.subprocess, "Popen", lambda *a, **k: _FakeLaunch(list(polls)))
    before = os.getpriority(os.PRIO_PROCESS, 0)
    if raises:
        with pytest.raises(RuntimeError, match="boom"):
            swarm_scale.measure(3, 1.0)
    else:
        res = swarm_scale.measure(3, 1.0)
        assert res["failed"] and res["deadline_miss_rate"] == 1.0
    assert os.getpriority(os.PRIO_PROCESS, 0) == before
    assert made and not made[0].exists()


def test_the_dashboard_benchmarks_processes_are_stopped(tmp_path: Path) -> None:
    from benchmarks.dashboard_cpu import Proc

    p = Proc([sys.executable, "-c", "import time; time.sleep(120)"], tmp_path / "sleeper.log")
    p.stop()
    assert p.p.poll() is not None and p.log.closed
