"""How fast the reference simulator runs, beside a plain per-robot loop of the same laws.

    .venv/bin/python benchmarks/sim_speed.py [--quick] [--json FILE]

Prints robot-steps per second of ``swarm.sim.simulate`` (one kernel over robots and ticks, nothing recorded)
for generated chains of N robots, and of the *scalar path*: a loop that, for every tick and every robot,
calls the one-robot functions of ``swarm.tick`` the way a single distributed agent does (observer, delay
buffer, target, law, body step).  The loop implements no law of its own.  Then the
target checks and ``core_step_us``, one follower's control + observer + buffer + body step through the
scalar path.  Figures are medians of several repeats (the machine is shared).  ``--quick`` runs short
versions in a few seconds; its target figures are extrapolated from shortened runs and marked so.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):  # run as a script: make the project importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from launch.processes import child_env
from swarm import jit
from swarm.body import SimulatedUnicycle
from swarm.delay_buffer import DelayBuffer, Sample
from swarm.record import FIELDS
from swarm.scenario import RobotSpec, Scenario, load_scenario, with_generated_formation, with_overrides
from swarm.sim import simulate
from swarm.tick import (
    BatchParams,
    ingest_one_parent_sample,
    one_observer,
    one_robot_input,
    one_robot_target,
    tick_time,
)
from swarm.types import Array

SIZES = (3, 100, 1000, 10000)

# Per N: (simulated seconds for the vectorised run, for the scalar loop).  The paper's T is 3 s, so runs
# longer than 3 s include the followers' interpolated reads; the loop is shortened at large N to keep
# the benchmark short (its per-robot cost does not grow with N).
FULL_DURATIONS = {3: (80.0, 20.0), 100: (20.0, 3.5), 1000: (10.0, 0.2), 10000: (5.0, 0.02)}
QUICK_DURATIONS = {3: (4.0, 3.5), 100: (2.0, 0.2), 1000: (0.5, 0.02), 10000: (0.1, 0.01)}
BENCH_DT = 0.01

TARGET_PAPER_S = 2.0  # paper scenario, 80 s at dt = 1 ms
TARGET_CHAIN_S = 2.0  # 1000-robot chain, 60 s at dt = 10 ms
TARGET_RATE = 10e6  # robot-steps per second at N = 10000


@functools.cache
def _generated_chain(n: int) -> Scenario:
    # Generating (validating) a long chain is itself slow, so it is done once per N.
    return with_generated_formation(load_scenario("paper"), "chain", n)


def chain(n: int, duration: float, dt: float = BENCH_DT) -> Scenario:
    """The paper's scenario with its robots replaced by a generated chain of n."""
    return with_overrides(_generated_chain(n), duration=duration, dt=dt)


# --- the scalar path: one agent's tick, through the one-robot functions of swarm.tick ---------------


@dataclass
class Publication:
    """What a robot publishes at the end of its tick k: (t_k, q_k, u_k), each as a batch of one."""

    t: Array  # (1,)
    q: Array  # (1, 3)
    u: Array  # (1, 2)


class ScalarRobot:
    """One robot as a distributed agent runs it (``agents.controller``): its own observer, delay buffer and
    body, and the one-robot functions of ``swarm.tick`` on its numbers."""

    def __init__(self, spec: RobotSpec, parent_pose: tuple[float, float, float] | None, dt: float) -> None:
        self.params = BatchParams.of([spec])
        self.delay = spec.delay
        self.follower = spec.parent is not None
        self.observer = one_observer(spec, dt) if self.follower else None
        self.buffer = (
            DelayBuffer(initial_pose=np.array(parent_pose, dtype=np.float64), horizon=spec.delay + 2 * dt)
            if self.follower and parent_pose is not None
            else None
        )
        self.body = SimulatedUnicycle(np.array(spec.pose, dtype=np.float64), spec.noise)
        self.dt = dt

    @property
    def q(self) -> Array:
        """The body's true pose, (1, 3)."""
        return self.body.q.reshape(1, 3)

    def step(self, sc: Scenario, t: float, parent_pub: Publication | None) -> tuple[Publication, Array]:
        """Tick at t = t_k (steps 1-7 of swarm.tick); ``parent_pub`` is the parent's sample of tick k-1.

        Returns the publication and xi (1, 3).
        """
        qx, qy, qth = self.body.read_pose()
        delayed: Sample | None = None
        if self.follower:
            assert self.observer is not None and self.buffer is not None
            if parent_pub is not None:
                (t_p,), (q_p,), (u_p,) = parent_pub.t.tolist(), parent_pub.q.tolist(), parent_pub.u.tolist()
                sample = ingest_one_parent_sample(self.observer, t_p, tuple(q_p), tuple(u_p))
                self.buffer.insert(t_p, sample)
            delayed = self.buffer.read_sample(float(t) - self.delay)[0]
        target = one_robot_target(sc.reference, float(t), delayed)
        (nu, om), xi = one_robot_input(self.params, (qx, qy, qth), target)
        self.body.apply(nu, om, self.dt)
        return Publication(t=np.array([t]), q=np.array([[qx, qy, qth]]), u=np.array([[nu, om]])), np.array([xi])


def scalar_run(
    sc: Scenario, record: bool = False, step_times: list[float] | None = None, time_from: float = math.inf
) -> tuple[Array, Array | None]:
    """Run the scenario through the scalar path; returns the final true poses (N, 3) and, with ``record``,
    the (ticks, N, 11) record in ``swarm.record.FIELDS`` order, as ``simulate`` records it.

    With ``step_times``, the duration of every follower step at t >= ``time_from`` is appended to it.
    """
    robots = sc.robots
    parent = sc.tree.parent
    agents = [ScalarRobot(r, robots[parent[i]].pose if parent[i] >= 0 else None, sc.dt) for i, r in enumerate(robots)]
    n, ticks = len(robots), sc.ticks
    rec = np.full((ticks, n, len(FIELDS)), np.nan) if record else None
    pubs: list[Publication | None] = [None] * n
    clock = time.perf_counter
    for k in range(ticks):
        t = tick_time(k, sc.dt)
        timed = step_times is not None and t >= time_from
        new: list[Publication | None] = [None] * n
        for i, agent in enumerate(agents):
            p = int(parent[i])
            t0 = clock() if timed else 0.0
            pub, xi = agent.step(sc, t, pubs[p] if p >= 0 else None)
            if timed and agent.follower and step_times is not None:
                step_times.append(clock() - t0)
            new[i] = pub
            if rec is not None:
                rec[k, i, 0:3], rec[k, i, 3:5], rec[k, i, 5:8] = pub.q[0], pub.u[0], xi[0]
                if agent.observer is not None:
                    rec[k, i, 8:11] = agent.observer.q_tilde
        pubs = new
    return np.concatenate([a.q for a in agents]), rec


# --- timing --------------------------------------------------------------------------------------------


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median wall time and median CPU time of this process over ``repeats`` calls.

    The wall time is the figure; the CPU time shows how much of it other people's load on the machine took.
    """
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def robot_steps(sc: Scenario) -> int:
    return len(sc.robots) * sc.ticks


def measure_size(n: int, vec_s: float, loop_s: float, repeats: int) -> dict[str, Any]:
    vec_sc, loop_sc = chain(n, vec_s), chain(n, loop_s)
    simulate(chain(n, 0.05), record_every=0)  # warm caches and imports
    vec_t, vec_cpu = median_time(lambda: simulate(vec_sc, record_every=0), repeats)
    loop_t, loop_cpu = median_time(lambda: scalar_run(loop_sc), max(1, min(repeats, 3)))
    vec_rate, loop_rate = robot_steps(vec_sc) / vec_t, robot_steps(loop_sc) / loop_t
    return {
        "n": n,
        "vectorised_ticks": vec_sc.ticks,
        "loop_ticks": loop_sc.ticks,
        "vectorised_s": vec_t,
        "loop_s": loop_t,
        "vectorised_cpu_s": vec_cpu,
        "loop_cpu_s": loop_cpu,
        "vectorised_robot_steps_per_s": vec_rate,
        "loop_robot_steps_per_s": loop_rate,
        "vectorised_robot_steps_per_cpu_s": robot_steps(vec_sc) / vec_cpu,
        "speedup": vec_rate / loop_rate,
        "vectorised_us_per_tick": 1e6 * vec_t / vec_sc.ticks,
    }


def core_step_us(quick: bool) -> float:
    """Median wall time of one follower step (observer + buffer + target + law + body) via the scalar path,
    taken after the delay T so that its buffer reads interpolate.

    Measured as a robot process runs it, with the laws interpreted (``SWARM_JIT=0``, see ``agents/__main__.py``):
    in a child process of its own when this one compiles them.
    """
    if jit.enabled():
        code = f"from benchmarks.sim_speed import core_step_us; print(core_step_us({quick!r}))"
        env = {**child_env(), "SWARM_JIT": "0"}
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
        return float(res.stdout.split()[-1])
    times: list[float] = []
    scalar_run(chain(3, 3.5 if quick else 5.0), step_times=times, time_from=3.1)
    return 1e6 * statistics.median(times)


def target_checks(quick: bool, repeats: int) -> dict[str, Any]:
    """Wall time of the two fixed workloads (extrapolated from a tenth of the run in quick mode)."""
    scale = 10.0 if quick else 1.0
    paper = with_overrides(load_scenario("paper"), duration=80.0 / scale, dt=0.001)
    big = chain(1000, 60.0 / scale, dt=0.01)
    r = 1 if quick else repeats
    paper_s, paper_cpu = (scale * v for v in median_time(lambda: simulate(paper, record_every=0), r))
    big_s, big_cpu = (scale * v for v in median_time(lambda: simulate(big, record_every=0), r))
    return {
        "estimated": quick,
        "paper_1ms_s": paper_s,
        "chain1000_60s_s": big_s,
        "paper_1ms_cpu_s": paper_cpu,
        "chain1000_60s_cpu_s": big_cpu,
    }


def agreement(n: int = 3, duration: float = 4.0) -> float:
    """Largest difference between the scalar loop's record and the simulator's, for a small chain."""
    sc = chain(n, duration)
    _, loop_rec = scalar_run(sc, record=True)
    vec = simulate(sc, record_every=1).values
    assert loop_rec is not None
    if not np.array_equal(np.isnan(vec), np.isnan(loop_rec)):
        return math.inf
    finite = np.isfinite(vec)
    return float(np.max(np.abs(vec[finite] - loop_rec[finite])))


def run(quick: bool = False, sizes: tuple[int, ...] = SIZES, repeats: int | None = None) -> dict[str, Any]:
    durations = QUICK_DURATIONS if quick else FULL_DURATIONS
    reps = repeats if repeats is not None else (1 if quick else 5)
    # An N outside the table takes the durations of the nearest tabulated N.
    rows = [measure_size(n, *durations[min(durations, key=lambda m: abs(math.log(m / n)))], reps) for n in sizes]
    checks = target_checks(quick, 3)
    rate_10k = next((r["vectorised_robot_steps_per_s"] for r in rows if r["n"] == 10000), math.nan)
    return {
        "quick": quick,
        "load_average": os.getloadavg()[0],
        "rows": rows,
        "targets": {
            **checks,
            "paper_1ms_ok": checks["paper_1ms_s"] <= TARGET_PAPER_S,
            "chain1000_60s_ok": checks["chain1000_60s_s"] <= TARGET_CHAIN_S,
            "rate_10000": rate_10k,
            "rate_10000_ok": rate_10k >= TARGET_RATE,
        },
        "core_step_us": core_step_us(quick),
        "loop_vs_vectorised_max_diff": agreement(3, 3.5 if quick else 10.0),
    }


def print_report(res: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(Console().width, 110))
    title = "swarm.sim.simulate on generated chains" + (" (quick)" if res["quick"] else "")
    table = Table(title=f"{title}, load average {res['load_average']:.1f}")
    for col in ("N", "robot-steps/s vectorised", "robot-steps/s loop", "speedup", "us/tick vectorised",
                "robot-steps/CPU-s vectorised"):
        table.add_column(col, justify="right")
    for r in res["rows"]:
        table.add_row(
            str(r["n"]),
            f"{r['vectorised_robot_steps_per_s']:,.0f}",
            f"{r['loop_robot_steps_per_s']:,.0f}",
            f"{r['speedup']:,.1f}x",
            f"{r['vectorised_us_per_tick']:,.1f}",
            f"{r['vectorised_robot_steps_per_cpu_s']:,.0f}",
        )
    console.print(table)
    tg = res["targets"]
    est = " (estimated from a 1/10 run)" if tg["estimated"] else ""

    def mark(ok: bool) -> str:
        return "[green]met[/]" if ok else "[red]NOT met[/]"

    console.print(f"paper, 3 robots, 80 s at dt 1 ms: {tg['paper_1ms_s']:.2f} s{est} "
                  f"(CPU {tg['paper_1ms_cpu_s']:.2f} s; target <= {TARGET_PAPER_S:g} s) {mark(tg['paper_1ms_ok'])}")
    console.print(f"chain of 1000, 60 s at dt 10 ms: {tg['chain1000_60s_s']:.2f} s{est} "
                  f"(CPU {tg['chain1000_60s_cpu_s']:.2f} s; target <= {TARGET_CHAIN_S:g} s) "
                  f"{mark(tg['chain1000_60s_ok'])}")
    console.print(f"N = 10000: {tg['rate_10000']:,.0f} robot-steps/s "
                  f"(target >= {TARGET_RATE:,.0f}) {mark(tg['rate_10000_ok'])}")
    console.print(f"core_step_us: {res['core_step_us']:.1f}")
    diff = res["loop_vs_vectorised_max_diff"]
    console.print(f"scalar loop vs simulator, max |difference| over the record: {diff:.3g}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--quick", action="store_true", help="short runs (a few seconds); targets extrapolated")
    ap.add_argument("--json", type=Path, metavar="FILE", help="also write the figures to FILE as JSON")
    ap.add_argument("--repeats", type=int, help="repeats per figure (median; default 5, 1 with --quick)")
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)), help="comma-separated N (default %(default)s)")
    args = ap.parse_args(argv)
    sizes = tuple(int(v) for v in args.sizes.split(","))
    res = run(quick=args.quick, sizes=sizes, repeats=args.repeats)
    print_report(res)
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
