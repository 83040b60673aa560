"""The simulated robot body (swarm/body.py): exact stepping and the seeded measurement noise of the simulator."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm.body import SimulatedUnicycle, measured_pose, noise_scale
from swarm.scenario import NoiseSpec, load_scenario
from swarm.sim import simulate
from swarm.unicycle import unicycle_step

NOISY = """
name = "noisy"
duration = 0.5
dt = 0.01

[reference]
type = "lissajous"

[[robot]]
id = "m"
pose = [0.3, -0.4, 0.0]
noise = { position = 0.02, heading = 0.01, seed = 11 }

[[robot]]
id = "s1"
parent = "m"
pose = [-0.6, -0.8, 0.3]
noise = { position = 0.05, heading = 0.03 }
"""


def test_noise_scale() -> None:
    np.testing.assert_array_equal(noise_scale(None), [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(noise_scale(NoiseSpec(position=0.1, heading=0.2, seed=1)), [0.1, 0.1, 0.2])
    np.testing.assert_array_equal(measured_pose(np.ones(3), np.array([1.0, 2.0, 3.0]), np.ones(3)), [2, 3, 4])


def test_no_noise_reads_the_exact_pose() -> None:
    body = SimulatedUnicycle(np.array([0.3, -0.4, 0.1]))
    assert body.rng is None
    for _ in range(5):
        np.testing.assert_array_equal(body.read_pose(), body.q)
        body.apply(0.5, 0.2, 0.1)
    # Three floats, which moving the robot leaves as they were read.
    p = body.read_pose()
    assert type(p) is tuple and len(p) == 3 and all(type(x) is float for x in p)
    body.apply(0.5, 0.2, 0.1)
    assert p != body.read_pose() and p == tuple(np.array(p).tolist())


def test_apply_is_the_exact_arc() -> None:
    body = SimulatedUnicycle(np.array([0.0, 0.0, 0.5]))
    q = np.array([0.0, 0.0, 0.5])
    for k in range(20):
        v, w = 0.3 + 0.01 * k, 0.5 - 0.05 * k
        body.apply(v, w, 0.05)
        q = unicycle_step(q, np.array([v, w]), 0.05)
        np.testing.assert_array_equal(body.q, q)
    body.reset(np.array([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(body.read_pose(), [1.0, 2.0, 3.0])


def test_noise_draws_one_standard_normal_triple_per_read() -> None:
    noise = NoiseSpec(position=0.05, heading=0.02, seed=7)
    body = SimulatedUnicycle(np.array([1.0, 2.0, 0.5]), noise)
    g = np.random.default_rng(7)
    scale = np.array([0.05, 0.05, 0.02])
    for _ in range(50):
        z = g.standard_normal(3)
        np.testing.assert_array_equal(body.read_pose(), body.q + scale * z)
        body.apply(0.2, 0.1, 0.01)  # moving does not consume draws
    # Zero standard deviations still draw (the sequence does not depend on the amplitude), and read exactly.
    quiet = SimulatedUnicycle(np.zeros(3), NoiseSpec(position=0.0, heading=0.0, seed=7))
    np.testing.assert_array_equal(quiet.read_pose(), np.zeros(3))
    assert quiet.rng is not None
    np.testing.assert_array_equal(quiet.rng.standard_normal(3), np.random.default_rng(7).standard_normal(6)[3:])


def test_same_noise_sequence_as_the_simulator(tmp_path: Path) -> None:
    """Bodies driven by the simulator's recorded inputs read the simulator's measured poses, bit for bit."""
    p = tmp_path / "noisy.toml"
    p.write_text(NOISY)
    sc = load_scenario(p)
    assert sc.robots[1].noise == NoiseSpec(position=0.05, heading=0.03, seed=1)
    rec = simulate(sc)
    measured = np.stack((rec.column("x"), rec.column("y"), rec.column("theta")), axis=-1)  # (ticks, N, 3)
    inputs = np.stack((rec.column("v"), rec.column("omega")), axis=-1)
    for i, r in enumerate(sc.robots):
        body = SimulatedUnicycle(np.array(r.pose), r.noise)
        residual = np.empty((sc.ticks, 3))
        for k in range(sc.ticks):
            np.testing.assert_array_equal(body.read_pose(), measured[k, i])
            residual[k] = measured[k, i] - body.q
            body.apply(float(inputs[k, i, 0]), float(inputs[k, i, 1]), sc.dt)
        # The noise is really there, of the configured size.
        assert r.noise is not None
        std = residual.std(axis=0)
        np.testing.assert_allclose(std, noise_scale(r.noise), rtol=0.35)
