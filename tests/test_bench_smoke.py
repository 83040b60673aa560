"""The speed benchmark's quick mode runs, prints positive figures, and its scalar loop is the simulator."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # benchmarks/ is not an installed package

from benchmarks import sim_speed
from swarm.sim import simulate


def _positive(x: object) -> bool:
    return isinstance(x, float | int) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def test_quick_mode_prints_positive_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench.json"
    assert sim_speed.main(["--quick", "--sizes", "3,100", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "robot-steps/s" in printed and "core_step_us" in printed
    res = json.loads(out.read_text())
    assert [r["n"] for r in res["rows"]] == [3, 100]
    for r in res["rows"]:
        for key in ("vectorised_robot_steps_per_s", "loop_robot_steps_per_s", "speedup", "vectorised_us_per_tick"):
            assert _positive(r[key]), (key, r[key])
    assert _positive(res["core_step_us"])
    assert _positive(res["targets"]["paper_1ms_s"]) and _positive(res["targets"]["chain1000_60s_s"])
    assert res["loop_vs_vectorised_max_diff"] == 0.0


@pytest.mark.parametrize("n", [1, 2, 5])
def test_scalar_loop_follows_the_same_trajectory(n: int) -> None:
    sc = sim_speed.chain(n, 3.6)  # past T = 3 s: followers interpolate their buffers
    final, loop_rec = sim_speed.scalar_run(sc, record=True)
    rec = simulate(sc, record_every=1)
    assert loop_rec is not None
    np.testing.assert_array_equal(np.isnan(loop_rec), np.isnan(rec.values))
    np.testing.assert_allclose(loop_rec, rec.values, rtol=0, atol=1e-12, equal_nan=True)
    assert final.shape == (n, 3) and np.all(np.isfinite(final))


def test_scalar_loop_with_noise_limits_and_both_observers() -> None:
    from swarm.scenario import parse_scenario

    sc = parse_scenario(
        {
            "duration": 1.5,
            "dt": 0.02,
            "delay": 0.5,
            "reference": {"type": "circle", "radius": 1.0, "omega": 0.3},
            "robot": [
                {"id": "m", "pose": [1.0, -0.2, 1.4], "noise": {"position": 0.01, "heading": 0.02, "seed": 3},
                 "limits": {"v": 0.4, "omega": 0.9}},
                {"id": "a", "parent": "m", "pose": [0.5, -0.5, 1.0], "observer": {"type": "position"}},
                {"id": "b", "parent": "a", "pose": [0.2, -0.9, 0.8], "delay": 0.02, "limits": {"omega": 0.5},
                 "noise": {"position": 0.02}, "observer": {"type": "paper", "initial_error": [0.1, 0.0, -0.1]}},
            ],
        }
    )
    _, loop_rec = sim_speed.scalar_run(sc, record=True)
    assert loop_rec is not None
    np.testing.assert_allclose(loop_rec, simulate(sc).values, rtol=0, atol=1e-12, equal_nan=True)


def test_bench_command_reports_the_machines_speed_at_start_and_end(tmp_path: Path) -> None:
    import os
    import subprocess

    out = tmp_path / "bench.json"
    skips = [a for part in ("sim", "latency", "lockstep", "scale", "dashboard") for a in ("--skip", part)]
    res = subprocess.run([sys.executable, "-m", "swarm.cli", "bench", *skips, "--json", str(out)],
                         capture_output=True, text=True, timeout=120, env={**os.environ, "COLUMNS": "200"})
    assert res.returncode == 0, res.stderr
    assert "machine_speed" in res.stdout
    fig = json.loads(out.read_text())
    for key in ("machine_python_loop_ms_start", "machine_python_loop_ms_end", "machine_numpy_sin_ns_start",
                "machine_numpy_sin_ns_end"):
        assert _positive(fig[key]), (key, fig.get(key))
    assert fig["machine_python_loop_ms_by_stage"] == {}  # every part skipped


def test_each_bench_stage_is_printed_with_its_duration_and_the_yardstick_around_it() -> None:
    import io

    from rich.console import Console

    from launch.bench_cmd import _Stages

    buf = io.StringIO()
    stages = _Stages(Console(file=buf, width=200))
    stages.begin("first part")
    stages.begin("second part")  # ends the first
    stages.end()
    stages.end()  # nothing left to end: prints nothing
    lines = buf.getvalue().splitlines()
    assert lines[0] == "first part ..." and lines[2] == "second part ..." and len(lines) == 4
    assert lines[1].startswith("  first part: 0 s; yardstick ") and lines[1].endswith(" ms")
    assert list(stages.speeds) == ["first part", "second part"]
    for before, after in stages.speeds.values():
        assert _positive(before) and _positive(after)


def test_receive_path_benchmark_delivers_every_message() -> None:
    from benchmarks import receive_path

    res = receive_path.measure(samples=80, sleep=0.0, skip=10)
    assert res["delivered"] == 80 and res["ingested_k"] == 79
    for key in ("inbox_us", "take_us", "ingest_us", "step_us", "total_us"):
        assert _positive(res[key]), (key, res[key])
    assert res["total_us"] >= res["take_us"]
