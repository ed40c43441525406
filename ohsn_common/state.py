"""The plain values that flow between the world, the perception and the robot policies.

These are what a policy may see: its own odometry, its goal and the tracked
people. Hidden truth (cooperation flags, human goals) never appears here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class RobotState:
    """Odometry of the unicycle robot (world frame)."""

    x: float  # m
    y: float  # m
    theta: float  # rad, heading
    v: float  # m/s, forward speed actually applied last step
    omega: float  # rad/s, turn rate actually applied last step

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y])

    @property
    def velocity(self) -> np.ndarray:
        return np.array([self.v * math.cos(self.theta), self.v * math.sin(self.theta)])


@dataclass(frozen=True)
class Observation:
    """The people the robot sees at time t: stable track ids, positions and velocities."""

    t: float  # s
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (n,)
    pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (n, 2) m, world frame
    vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (n, 2) m/s
    # The walls near the robot, (j, 4) segments [x0, y0, x1, y1] m, world frame: a robot with a
    # localised map knows them (docs/buildings.md). Empty in the open plane.
    walls: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    # (n, 3) per axis (x and y alike): var of position (m^2), cov of position and velocity
    # (m^2/s), var of velocity (m^2/s^2), from the track filter; None: taken as exact.
    cov: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.ids.shape[0])


@dataclass(frozen=True)
class Command:
    """A unicycle velocity command."""

    v: float  # m/s
    omega: float  # rad/s
