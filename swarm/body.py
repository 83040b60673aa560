"""The robot's body behind a small interface, so that a real robot driver can take the simulator's place."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, TypeAlias

import numpy as np

from swarm.batch import as_rows, deliver
from swarm.jit import kernel, law, sin_cos
from swarm.scenario import NoiseSpec, RobotSpec
from swarm.types import Array, Vec3
from swarm.unicycle import arc

Pose = Vec3  # x, y, theta


class Body(Protocol):
    """What an agent needs from a robot: its measured pose once per tick, and a way to drive it."""

    def read_pose(self) -> Pose:
        """The measured pose (x, y, theta) now, as three floats."""
        ...

    def apply(self, v: float, omega: float, dt: float) -> None:
        """Drive with (v, omega) for the next dt seconds."""
        ...


BodyFactory: TypeAlias = Callable[[RobotSpec, Pose], Body]
"""Makes a robot's body from its scenario entry and its start pose (``python -m agents --body``).  A body may also
have ``reset(pose)``, which a swarm's Reset calls to put it back at its start pose."""


def simulated(robot: RobotSpec, pose: Pose) -> SimulatedUnicycle:
    """The default body: a ``SimulatedUnicycle`` at ``pose``, with the robot's measurement noise."""
    return SimulatedUnicycle(np.asarray(pose, dtype=np.float64), robot.noise)


def noise_scale(noise: NoiseSpec | None) -> Array:
    """Standard deviations (x, y, theta) of the measurement noise; zero when the robot has none."""
    if noise is None:
        return np.zeros(3)
    return np.array([noise.position, noise.position, noise.heading])


@law
def measured(q: float, scale: float, z: float) -> float:
    """One coordinate of the measured pose: q + scale * z, with z a standard normal draw."""
    return q + scale * z


@kernel
def _measured_rows(q: Array, scale: Array, z: Array, out: Array) -> None:
    for i in range(q.shape[0]):
        for a in range(3):
            out[i, a] = measured(q[i, a], scale[i, a], z[i, a])


def measured_pose(q_true: Array, scale: Array, z: Array) -> Array:
    """``measured`` per coordinate of (..., 3) poses (broadcast)."""
    batch, (q, s, zz) = as_rows((3, 3, 3), q_true, scale, z)
    res = np.empty(q.shape)
    _measured_rows(q, s, zz, res)
    return deliver(res, batch, None)


class SimulatedUnicycle:
    """A unicycle (1) stepped exactly under zero-order hold, measured with optional seeded Gaussian noise.

    Draw order: one standard-normal triple per ``read_pose`` from the robot's own generator, so a robot
    reads the same noise sequence in the simulator and as an agent (read exactly once per tick).
    """

    def __init__(self, pose: Array, noise: NoiseSpec | None = None) -> None:
        # The true pose as Python floats: an agent reads and moves it once a tick, on a processor just woken,
        # where each numpy call costs ~40 us (docs/performance.md).
        self.pose = _floats3(pose)
        self.scale = noise_scale(noise)
        self.rng = np.random.default_rng(noise.seed) if noise is not None else None

    @property
    def q(self) -> Array:
        """The true pose (3,)."""
        return np.array(self.pose)

    def read_pose(self) -> Pose:
        if self.rng is None:
            return self.pose
        return _floats3(measured_pose(self.q, self.scale, self.rng.standard_normal(3)))

    def apply(self, v: float, omega: float, dt: float) -> None:
        x, y, th = self.pose
        # unicycle_step of one robot, without the arrays
        s, c = sin_cos(th)
        dx, dy, dth = arc(c, s, float(v), float(omega), float(dt))
        self.pose = (x + dx, y + dy, th + dth)

    def reset(self, pose: Array) -> None:
        self.pose = _floats3(pose)


def _floats3(pose: Array) -> Pose:
    x, y, th = np.asarray(pose, dtype=np.float64).reshape(3).tolist()
    return x, y, th
