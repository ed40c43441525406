"""The predictor interface: observations in, each visible person's future positions out.

A `Prediction` holds positions over `steps` future control steps, (n, steps+1, 2)
with row 0 the observed position now, and a standard deviation of the
position error per person and step that grows with time (the MPC widens its
margins by it). Predictors read observations only (positions and velocities
of tracked people, their recent history, P(cooperative) from Stage I, the
robot's own plan): never the simulator's hidden state. The one exception is
the oracle `future`, which says so (`uses_truth`) and is a yardstick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numba import njit

from ohsn_common.maps.geometry import point_wall_distance, swept_disc_hits
from ohsn_common.state import Observation, RobotState


@dataclass(frozen=True)
class Prediction:
    pos: np.ndarray  # (n, steps + 1, 2) m, world frame; pos[:, 0] is now
    sigma: np.ndarray  # (n, steps + 1) m, std of the position error; sigma[:, 0] ~ sensor noise
    dt: float  # s between steps
    # (n, steps + 1) m: the part of the error that comes from the tracks themselves (the track
    # filter's covariance carried forward at constant velocity); zeros for exact tracks.
    track_sigma: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))
    # (n, steps + 1) m: the most centre distance the robot need keep from each predicted
    # position, where the walls beside it leave no room for the full margin (Planner.room_caps);
    # inf in the open.
    pass_cap: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))

    def __post_init__(self) -> None:
        if self.track_sigma.shape != self.sigma.shape:
            object.__setattr__(self, "track_sigma", np.zeros(self.sigma.shape))
        if self.pass_cap.shape != self.sigma.shape:
            object.__setattr__(self, "pass_cap", np.full(self.sigma.shape, np.inf))

    @property
    def steps(self) -> int:
        return int(self.pos.shape[1]) - 1

    def __len__(self) -> int:
        return int(self.pos.shape[0])

    def head(self, steps: int) -> Prediction:
        """The first `steps` steps (repeating the last one if this prediction is shorter)."""
        if steps <= self.steps:
            k = steps + 1
            return Prediction(self.pos[:, :k], self.sigma[:, :k], self.dt, self.track_sigma[:, :k],
                              self.pass_cap[:, :k])  # fmt: skip
        pad = steps - self.steps

        def padded(a: np.ndarray) -> np.ndarray:
            return np.concatenate([a, np.repeat(a[:, -1:], pad, axis=1)], axis=1)

        return Prediction(padded(self.pos), padded(self.sigma), self.dt, padded(self.track_sigma),
                          padded(self.pass_cap))  # fmt: skip

    def select(self, rows: np.ndarray, steps: int | None = None) -> Prediction:
        """These rows (people), and `head(steps)` of them when steps is given (in one go: the
        MPC does this every step)."""
        k = self.steps + 1 if steps is None else min(steps, self.steps) + 1
        sel = Prediction(self.pos[rows, :k], self.sigma[rows, :k], self.dt,
                         self.track_sigma[rows, :k], self.pass_cap[rows, :k])  # fmt: skip
        return sel if steps is None or steps <= self.steps else sel.head(steps)

    def with_track_uncertainty(self, cov: np.ndarray | None) -> Prediction:
        """This prediction with the tracks' own error (Observation.cov) carried forward."""
        if cov is None:
            return self
        t = self.dt * np.arange(self.steps + 1)
        var = cov[:, :1] + 2.0 * t[None] * cov[:, 1:2] + t[None] ** 2 * cov[:, 2:3]
        return Prediction(self.pos, self.sigma, self.dt, np.sqrt(np.maximum(var, 0.0)),
                          self.pass_cap)  # fmt: skip

    def with_pass_cap(self, cap: np.ndarray) -> Prediction:
        return Prediction(self.pos, self.sigma, self.dt, self.track_sigma, cap)


def constant_velocity(pos: np.ndarray, vel: np.ndarray, steps: int, dt: float) -> np.ndarray:
    """(n, steps + 1, 2): each person keeps today's velocity (the paper's projection)."""
    t = dt * np.arange(steps + 1)
    return pos[:, None, :] + t[None, :, None] * vel[:, None, :]


@njit(cache=True)
def constant_velocity_walls(
    pos: np.ndarray, vel: np.ndarray, steps: int, dt: float, segs: np.ndarray, r: float
) -> np.ndarray:
    """(n, steps + 1, 2): constant velocity that slides along walls instead of passing through
    them. A step whose disc (radius r) would come closer than r to a wall loses the part of its
    velocity that points into the nearest wall, for this step and the rest (a person walking
    into a corridor wall goes on along it); a step that still would touch stays put. A person
    already closer than r keeps their clearance as the bar, so a track hugging a wall (or a
    tracker's error) is not stopped dead."""
    n = pos.shape[0]
    out = np.empty((n, steps + 1, 2))
    for i in range(n):
        px, py, vx, vy = pos[i, 0], pos[i, 1], vel[i, 0], vel[i, 1]
        out[i, 0, 0], out[i, 0, 1] = px, py
        bar = min(r, point_wall_distance(px, py, segs) - 1e-6)
        p = np.empty(2)
        q = np.empty(2)
        for k in range(steps):
            p[0], p[1] = px, py
            q[0], q[1] = px + vx * dt, py + vy * dt
            if bar > 0.0 and swept_disc_hits(p, q, bar, segs):
                # The nearest wall's normal at q (towards the person), the inward part removed.
                best, nx, ny = np.inf, 0.0, 0.0
                for j in range(segs.shape[0]):
                    x0, y0, x1, y1 = segs[j, 0], segs[j, 1], segs[j, 2], segs[j, 3]
                    ex, ey = x1 - x0, y1 - y0
                    ll = ex * ex + ey * ey
                    t = (
                        0.0
                        if ll <= 0.0
                        else min(1.0, max(0.0, ((px - x0) * ex + (py - y0) * ey) / ll))
                    )
                    cx, cy = x0 + t * ex, y0 + t * ey
                    d = math.hypot(px - cx, py - cy)
                    if d < best and d > 1e-9:
                        best, nx, ny = d, (px - cx) / d, (py - cy) / d
                into = vx * nx + vy * ny
                if into < 0.0:
                    vx, vy = vx - into * nx, vy - into * ny
                q[0], q[1] = px + vx * dt, py + vy * dt
                if swept_disc_hits(p, q, bar, segs):
                    vx, vy = 0.0, 0.0
                    q[0], q[1] = px, py
            px, py = q[0], q[1]
            out[i, k + 1, 0], out[i, k + 1, 1] = px, py
    return out


def growing_sigma(n: int, steps: int, dt: float, sigma0: float, rate: float) -> np.ndarray:
    """(n, steps + 1): sigma0 + rate * t, the error growth a predictor measured on data."""
    t = dt * np.arange(steps + 1)
    return np.broadcast_to(sigma0 + rate * t, (n, steps + 1)).copy()


class Predictor(Protocol):
    name: str
    uses_truth: bool

    def reset(self, truth=None) -> None:
        """Start of an episode (forget histories); the oracle takes the episode's truth."""

    def predict(
        self,
        robot: RobotState,
        obs: Observation,
        p_coop: np.ndarray,
        robot_plan: np.ndarray | None,
        steps: int,
    ) -> Prediction:
        """`robot_plan`: (k, 2) positions the robot intends to visit, k >= 1 (row 0 is now),
        or None; cooperative people are predicted to make room for it."""
        ...
