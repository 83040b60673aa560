"""How the benchmarks turn what they read into figures and verdicts, without timing anything: skipped ticks are
misses, a part that fails is a failed row and the rest still runs, the JSON has no bare NaN, a sampler's raised
priority and its run folder do not outlive it, and a fault run whose own checks fail exits non-zero."""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # benchmarks/ is not an installed package

from benchmarks import swarm_scale
from launch import bench_cmd, bench_faults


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
    assert {k: res[k] for k in ("deadline_miss_rate", "delivered_fraction", "skipped_ticks")} == {
        "deadline_miss_rate": 2 / 100, "delivered_fraction": 1.0, "skipped_ticks": 0}


def test_latency_is_taken_over_the_followers_that_received_samples() -> None:
    # summary.json (strict JSON) has null where a follower measured nothing; a robot's own counters had NaN.
    counters = {"m": _counters(100), "s1": {**_counters(100), "latency_p50_ms": 2.0, "latency_p99_ms": 9.0},
                "s2": {**_counters(100), "latency_p50_ms": None, "latency_p99_ms": None},
                "s3": {**_counters(100), "latency_p50_ms": float("nan"), "latency_p99_ms": float("nan")},
                "s4": {**_counters(100), "latency_p50_ms": 4.0, "latency_p99_ms": 5.0}}
    res = swarm_scale.run_figures(counters, {"m": None, "s1": "m", "s2": "s1", "s3": "s2", "s4": "s3"})
    assert res["latency_p50_ms"] == 4.0 and res["latency_p99_ms_worst"] == 9.0


def test_a_failed_child_is_named_with_its_last_stderr_line() -> None:
    exc = subprocess.CalledProcessError(1, ["python", "-m", "x"], stderr="Traceback\n  File x\nValueError: boom\n\n")
    assert bench_cmd.failure_reason(exc) == "a child exited 1 (ValueError: boom)"
    timeout = subprocess.TimeoutExpired(["x"], 600, stderr=b"still waiting for s7\n")
    assert bench_cmd.failure_reason(timeout) == "a child timed out after 600 s (still waiting for s7)"
    assert bench_cmd.failure_reason(RuntimeError("lockstep run exited 1: robot s1 failed\nmore")) == (
        "RuntimeError: lockstep run exited 1: robot s1 failed")


@pytest.fixture
def no_yardstick(monkeypatch: pytest.MonkeyPatch) -> None:
    from benchmarks import machine_speed

    monkeypatch.setattr(machine_speed, "measure", lambda: {"python_loop_ms": 9.0, "numpy_sin_ns": 10.0})
    monkeypatch.setattr(bench_cmd, "_python_loop_ms", lambda: 9.0)


@pytest.mark.usefixtures("no_yardstick")
def test_a_failing_part_is_a_failed_row_and_the_run_still_writes_its_table_and_json(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    def lockstep(robots: int | None, duration: float, port: int) -> tuple[float, float]:
        if robots is None:
            raise RuntimeError("lockstep run exited 1: robot [s1] failed")
        return float("nan"), 2.0  # the chain ran, with a figure that could not be measured

    monkeypatch.setattr(bench_cmd, "_lockstep", lockstep)
    monkeypatch.setenv("COLUMNS", "250")
    out = tmp_path / "bench.json"
    args = argparse.Namespace(quick=True, json=out, skip=["sim", "latency", "scale", "dashboard"])
    assert bench_cmd.run(args) == 1
    printed = capsys.readouterr().out
    assert "lockstep run exited 1: robot [s1] failed" in printed  # markup in a reason is shown as it is
    assert "lockstep_speedup (chain of 50)" in printed and "machine_speed" in printed
    fig = json.loads(out.read_text())
    assert fig["failed"] == {"lockstep_speedup (paper)": "RuntimeError: lockstep run exited 1: robot [s1] failed"}
    assert fig["lockstep_speedup_chain50"] is None and fig["lockstep_speedup_chain50_end_to_end"] == 2.0
    assert "lockstep_speedup_paper" not in fig


def quick_scale_search(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
                       measure: Callable[[int, float, float], dict[str, Any]]) -> dict[str, Any]:
    """The figures of `swarm bench --quick` with only its real-time search, on ``measure`` for each size (a failed
    run: exit 1)."""
    from benchmarks import zenoh_floor

    monkeypatch.setattr(swarm_scale, "measure", measure)
    monkeypatch.setattr(zenoh_floor, "measure", lambda n, duration: {"floor_cores_total": 0.2})
    out = tmp_path / "bench.json"
    args = argparse.Namespace(quick=True, json=out, skip=["sim", "latency", "lockstep", "dashboard"])
    assert bench_cmd.run(args) == 1
    capsys.readouterr()
    fig: dict[str, Any] = json.loads(out.read_text())
    return fig


@pytest.mark.usefixtures("no_yardstick")
def test_a_size_that_cannot_be_measured_ends_the_real_time_search(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    def measure(n: int, duration: float, dt: float) -> dict[str, Any]:
        if n == 25:
            raise subprocess.CalledProcessError(1, ["x"], stderr="OSError: no router\n")
        return {"robots": n, "cpu_cores_total": 0.3, "machine_busy_cores": 0.4, "cpu_cores_router": 0.1,
                "pss_mib_per_robot": 10.0, "deadline_miss_rate": 0.0, "delivered_fraction": 1.0, "skipped_ticks": 0,
                "startup_s": 1.0, "failed": []}

    fig = quick_scale_search(tmp_path, monkeypatch, capsys, measure)
    assert fig["failed"] == {"realtime_50hz (N=25)": "a child exited 1 (OSError: no router)"}
    assert fig["max_robots_realtime_50hz"] == 10 and [r["robots"] for r in fig["scale"]] == [10]
    assert fig["startup_s_10"] == 1.0


@pytest.mark.usefixtures("no_yardstick")
def test_a_swarm_that_failed_is_a_failed_row_not_a_measurement(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    def measure(n: int, duration: float, dt: float) -> dict[str, Any]:
        return {"robots": n, "cpu_cores_total": math.nan, "machine_busy_cores": math.nan, "cpu_cores_router": math.nan,
                "pss_mib_per_robot": math.nan, "deadline_miss_rate": 1.0, "delivered_fraction": 0.0,
                "skipped_ticks": 0, "startup_s": math.nan, "failed": ["swarm launch exited 130: interrupted"]}

    fig = quick_scale_search(tmp_path, monkeypatch, capsys, measure)
    assert fig["failed"] == {"realtime_50hz (N=10)": "swarm launch exited 130: interrupted"}
    assert [r["robots"] for r in fig["scale"]] == [10]  # the search ends there: 25 is not tried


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


def test_a_fault_run_whose_own_checks_fail_exits_non_zero(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    problems: list[str] = []

    def run_mode(clock: str, *args: Any) -> list[bench_faults.CaseResult]:
        return [bench_faults.CaseResult("fault-free", clock, 0, problems=list(problems))]

    monkeypatch.setattr(bench_faults, "run_mode", run_mode)
    args = argparse.Namespace(duration=1.0, quick=True, clock="lockstep", only=[], jobs=1, json=None, keep=tmp_path)
    assert bench_faults.run(args) == 0
    problems.append("s1: ticks missing")
    assert bench_faults.run(args) == 1
    assert "ticks missing" in capsys.readouterr().out


def test_a_killed_robots_counters_may_lag_its_rows_by_one_save_and_no_more() -> None:
    """SIGKILL leaves a robot's counters file as its last periodic save (every 5 s): a killed robot at 20 s of a
    dt = 0.02 s run has 1001 rows and may count 755 ticks; a robot that ran to the end must count every row."""
    import numpy as np

    def run(rows: int, ticks: int) -> bench_faults.RobotRun:
        t = np.arange(rows) * 0.02
        return bench_faults.RobotRun(k=np.arange(rows), t=t, xy=np.zeros((rows, 2)), e12=np.zeros(rows),
                                     counters={"ticks": ticks})

    check = bench_faults.record_problems
    assert check({"s1": run(1001, 755)}, 3000, "realtime", set(), {"s1"}, 0.02) == []
    assert check({"s1": run(1001, 1001)}, 3000, "realtime", set(), {"s1"}, 0.02) == []
    assert check({"s1": run(1001, 755)}, 3000, "realtime", set(), set(), 0.02) == ["s1: 1001 rows for 755 ticks run"]
    assert check({"s1": run(1001, 500)}, 3000, "realtime", set(), {"s1"}, 0.02) == ["s1: 1001 rows for 500 ticks run"]
    assert check({"s1": run(1001, 1002)}, 3000, "realtime", set(), {"s1"}, 0.02) == [
        "s1: 1001 rows for 1002 ticks run"]
    # Lockstep saves at every status, a quarter of a second of wall time: any number of ticks. A killed robot
    # ends early; one that was not killed must run to the end.
    assert check({"s1": run(2001, 400)}, 6000, "lockstep", set(), {"s1"}, 0.01) == []
    assert check({"s1": run(2001, 2002)}, 6000, "lockstep", set(), {"s1"}, 0.01) == ["s1: 2001 rows for 2002 ticks run"]
    assert check({"s1": run(2001, 2001)}, 6000, "lockstep", set(), set(), 0.01) == ["s1: ended at tick 2000 of 6000"]
