"""A robot that meanders: it drives data collection (Stage I windows, predictor training)
through crowds the robot does not try to cross well."""

from __future__ import annotations

import numpy as np

from ohsn_common.interfaces.policy import RobotPolicy
from ohsn_common.state import Command, Observation, RobotState


class WanderRobot(RobotPolicy):
    """A robot that meanders: smoothly varying speed and turn rate, some stops."""

    name = "wander"

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.v = 0.5
        self.w = 0.0

    def act(self, robot: RobotState, goal: np.ndarray, obs: Observation) -> Command:
        self.v = float(np.clip(self.v + self.rng.normal(0, 0.2), -0.3, 1.0))
        self.w = float(np.clip(0.8 * self.w + self.rng.normal(0, 0.6), -2.0, 2.0))
        return Command(self.v, self.w)
