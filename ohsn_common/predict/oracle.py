"""`future`: the simulator's true future of the people the robot sees. A yardstick, never a method.

It rolls a copy of the world's crowd forward with the robot moving along its
plan, so cooperative people yield to the planned path as they will. It reads
the simulator's hidden state (goals, flags, random streams), which is why it
says `uses_truth` and only runs where the harness offers the episode's truth.
"""

from __future__ import annotations

import numpy as np

from ohsn_common.predict.base import Prediction, constant_velocity
from ohsn_common.state import Observation, RobotState

GONE_M = 1e4  # people who leave a recorded scene are put this far away (no threat, no row)


class FuturePredictor:
    name = "future"
    uses_truth = True

    def __init__(self, dt: float = 0.25) -> None:
        self.dt = dt
        self._truth = None

    def reset(self, truth=None) -> None:
        if truth is None or truth.future is None:
            raise RuntimeError("the `future` predictor needs the simulator (an -oracle yardstick)")
        self._truth = truth

    def predict(
        self,
        robot: RobotState,
        obs: Observation,
        p_coop: np.ndarray,
        robot_plan: np.ndarray | None,
        steps: int,
    ) -> Prediction:
        assert self._truth is not None, "reset() first"
        plan = robot_plan if robot_plan is not None else robot.position[None]
        ids, pos, present = self._truth.future(plan, steps)  # (steps+1, N, 2), (steps+1, N)
        col = {int(i): j for j, i in enumerate(ids)}
        # A track the tracker made up (a false track, a new id after a lost track) has no true
        # future: it goes on at its reported velocity.
        out = constant_velocity(obs.pos, obs.vel, steps, self.dt)
        known = np.array([int(i) in col for i in obs.ids], dtype=bool)
        if known.any():
            rows = np.array([col[int(i)] for i in obs.ids[known]], dtype=np.int64)
            true = np.transpose(pos[:, rows], (1, 0, 2)).copy()
            true[~present[:, rows].T] = GONE_M
            out[known] = true
        out[:, 0] = obs.pos  # now is what the sensor says (noise included)
        return Prediction(out, np.zeros(out.shape[:2]), self.dt)
