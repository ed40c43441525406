"""`cv`: constant velocity, the paper's projection (kept as the ablation)."""

from __future__ import annotations

import numpy as np

from ohsn_common.predict.base import (
    Prediction,
    constant_velocity,
    constant_velocity_walls,
    growing_sigma,
)
from ohsn_common.state import Observation, RobotState

# Position error growth of constant velocity, measured by `ohsn eval predict` (RMS error
# per second of look-ahead on fresh simulator episodes, rounded up; see docs/results.md).
SIGMA0_M = 0.05
SIGMA_RATE_M_PER_S = 0.35


class ConstantVelocity:
    name = "cv"
    uses_truth = False

    def __init__(self, dt: float = 0.25, radius: float = 0.3) -> None:
        self.dt = dt
        self.radius = radius  # a person's, for sliding along walls

    def reset(self, truth=None) -> None:
        pass

    def predict(
        self,
        robot: RobotState,
        obs: Observation,
        p_coop: np.ndarray,
        robot_plan: np.ndarray | None,
        steps: int,
    ) -> Prediction:
        n = len(obs)
        if obs.walls.shape[0] and n:  # among walls: slide along them, never through
            segs = np.ascontiguousarray(obs.walls, dtype=float)
            pos = constant_velocity_walls(
                np.ascontiguousarray(obs.pos, dtype=float),
                np.ascontiguousarray(obs.vel, dtype=float),
                steps, self.dt, segs, self.radius,
            )  # fmt: skip
        else:
            pos = constant_velocity(obs.pos, obs.vel, steps, self.dt)
        return Prediction(
            pos, growing_sigma(n, steps, self.dt, SIGMA0_M, SIGMA_RATE_M_PER_S), self.dt
        )
