"""The interface every robot policy implements: ORCA, SF, the MPC methods, the learned ones.

A policy sees what a robot sees (odometry, goal, tracked people) and returns a
unicycle command. Hidden truth is only ever offered to `-oracle` methods
through `Truth`, so a method that uses it says so in its name.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ohsn_common.sim.config import RobotConfig
from ohsn_common.sim.geometry import wrap_angle
from ohsn_common.state import Command, Observation, RobotState
from ohsn_common.tracking.config import TrackFilterConfig


@dataclass(frozen=True)
class Truth:
    """Hidden simulator truth: the cooperation flag of each human id, and (for the oracle
    `future` predictor) the crowd's true future given a robot plan."""

    cooperative_by_id: dict[int, bool]
    # future(plan (k, 2), steps) -> (ids (N,), positions (steps+1, N, 2), present (steps+1, N))
    future: Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None

    def cooperative(self, ids: np.ndarray) -> np.ndarray:
        return np.array([self.cooperative_by_id.get(int(i), False) for i in ids], dtype=bool)


class RobotPolicy(ABC):
    name: str = "policy"
    uses_truth: bool = False  # only oracle methods set this
    # The robot's track filter between the tracker and the policy (its noise levels are the
    # tracker's: `tracking.config.for_sensor` in the benchmark, a profile's [tracking] on a robot).
    tracking: TrackFilterConfig = TrackFilterConfig()

    def reset(self, truth: Truth | None = None) -> None:
        """Start of an episode; clears any history the policy keeps."""

    @abstractmethod
    def act(self, robot: RobotState, goal: np.ndarray, obs: Observation) -> Command: ...

    def step_stats(self) -> dict[str, Any]:
        """Per-step diagnostics of the last act() (horizon, solve time, fallback)."""
        return {}


def velocity_to_unicycle(
    robot: RobotState, desired: np.ndarray, rc: RobotConfig, dt: float
) -> Command:
    """Track a desired world-frame velocity with a unicycle: turn towards it, drive its projection."""
    speed = float(np.hypot(desired[0], desired[1]))
    if speed < 1e-6:
        return Command(0.0, 0.0)
    err = wrap_angle(math.atan2(desired[1], desired[0]) - robot.theta)
    omega = float(np.clip(err / dt, -rc.omega_max, rc.omega_max))
    v = float(np.clip(speed * max(0.0, math.cos(err)), 0.0, rc.v_max))
    return Command(v, omega)
