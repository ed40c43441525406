"""`stay`: a robot that never moves, the yardstick of fair starts.

With fair starts (docs/design.md §2) nobody reaches an unmoving robot within the
first 2 s, so this method's early collisions measure the harness, not a
method: any that remain are starts no method could survive.
"""

from __future__ import annotations

import numpy as np

from ohsn_common.interfaces.policy import RobotPolicy
from ohsn_common.state import Command, Observation, RobotState


class StayRobot(RobotPolicy):
    name = "stay"

    def act(self, robot: RobotState, goal: np.ndarray, obs: Observation) -> Command:
        return Command(0.0, 0.0)
