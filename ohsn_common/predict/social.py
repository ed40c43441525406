"""`social`: the observed crowd rolled forward with ORCA, each person heading where they were going.

Each tracked person's preferred velocity is their current (tracked)
velocity: `ohsn eval predict` measured it better than the mean velocity over
the last second or the fastest speed of the last two (4 s final error 0.99 m
against 1.06 m, constant velocity 1.11 m, fresh simulator episodes). The
people then move by ORCA among themselves, and make room for the robot's
planned path in proportion to P(cooperative): a person's share of avoiding
the robot is p/2 (p = 1: the reciprocal half, as a cooperative person does;
p = 0: the robot does not exist for them). Only observations are used:
positions and velocities of the tracks, the robot's plan, Stage I's output.

Among walls the people's ORCA sees the walls near the robot (the observation's segments, as
RVO2's two-vertex obstacles, hard as in the simulator's crowd), so nobody is predicted through
a wall; with no walls the kernel is bit for bit the open plane's.

The crowd model is the simulator's (ORCA with its radii and settings). Real
people walk closer than ORCA lets them (groups): on the ETH/UCY scenes this
model predicts worse than constant velocity (docs/results.md), and no
setting we tried beat constant velocity there.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ohsn_common.predict.base import Prediction, growing_sigma
from ohsn_common.sim.config import OrcaConfig
from ohsn_common.sim.crowd import limit_velocities
from ohsn_common.sim.orca_obstacles import (
    NO_OBSTACLES,
    ObstacleVertices,
    agent_velocity_obst,
    keep_obstacle_lines,
    obstacle_args,
    obstacle_vertices,
)
from ohsn_common.state import Observation, RobotState

# Error growth of this predictor, measured by `ohsn eval predict` on fresh simulator episodes.
SIGMA0_M = 0.05
SIGMA_RATE_M_PER_S = 0.3
MAX_TURN_DEG = 45.0  # per 0.25 s step, the crowd's curvature limit (docs/design.md §2)


@njit(cache=True)
def orca_rollout(
    pos0: np.ndarray,  # (n, 2)
    vel0: np.ndarray,  # (n, 2)
    pref: np.ndarray,  # (n, 2) preferred velocities
    vmax: np.ndarray,  # (n,)
    radius: np.ndarray,  # (n + 1,) ORCA radii, robot last
    share: np.ndarray,  # (n + 1, n + 1) weights: share[i, j] = 1 reciprocal, 0 ignores
    robot: np.ndarray,  # (steps + 1, 2) robot positions
    steps: int,
    dt: float,
    neighbor_dist: float,
    max_neighbors: int,
    time_horizon: float,
    max_turn: float,
    time_horizon_obst: float,
    o_points: np.ndarray, o_dirs: np.ndarray, o_next: np.ndarray, o_prev: np.ndarray,
    o_convex: np.ndarray, o_tree_vertex: np.ndarray, o_tree_left: np.ndarray,
    o_tree_right: np.ndarray,
) -> np.ndarray:  # fmt: skip
    n = pos0.shape[0]
    agents = np.arange(n)
    orca_v = np.empty((n, 2))
    out = np.empty((n, steps + 1, 2))
    p = np.empty((n + 1, 2))
    v = np.empty((n + 1, 2))
    p[:n] = pos0
    v[:n] = vel0
    new = np.empty((n, 2))
    old = np.empty((n, 2))
    tmp = np.empty(2)
    out[:, 0] = pos0
    for k in range(steps):
        p[n] = robot[k]
        v[n, 0] = (robot[k + 1, 0] - robot[k, 0]) / dt
        v[n, 1] = (robot[k + 1, 1] - robot[k, 1]) / dt
        for i in range(n):
            agent_velocity_obst(
                i, p, v, radius, pref[i, 0], pref[i, 1], vmax[i], share[i],
                neighbor_dist, max_neighbors, time_horizon, time_horizon_obst, dt,
                o_points, o_dirs, o_next, o_prev, o_convex, o_tree_vertex, o_tree_left,
                o_tree_right, tmp,
            )  # fmt: skip
            new[i, 0] = tmp[0]
            new[i, 1] = tmp[1]
            orca_v[i, 0] = tmp[0]
            orca_v[i, 1] = tmp[1]
            old[i, 0] = v[i, 0]
            old[i, 1] = v[i, 1]
        limit_velocities(new, old, vmax, max_turn)
        if o_points.shape[0]:  # the heading limit must not turn anyone into a wall
            keep_obstacle_lines(
                new, orca_v, p, v, radius, vmax, agents, time_horizon_obst,
                o_points, o_dirs, o_next, o_prev, o_convex, o_tree_vertex, o_tree_left,
                o_tree_right,
            )  # fmt: skip
        for i in range(n):
            v[i, 0] = new[i, 0]
            v[i, 1] = new[i, 1]
            p[i, 0] += new[i, 0] * dt
            p[i, 1] += new[i, 1] * dt
            out[i, k + 1, 0] = p[i, 0]
            out[i, k + 1, 1] = p[i, 1]
    return out


class SocialPredictor:
    name = "social"
    uses_truth = False

    def __init__(
        self,
        dt: float = 0.25,
        human_radius: float = 0.3,
        robot_radius: float = 0.3,
        orca: OrcaConfig | None = None,
        among_people: bool = True,
    ) -> None:
        self.among_people = among_people  # False: people only make room for the robot
        self.dt = dt
        self.orca = orca or OrcaConfig()
        self.human_radius = human_radius
        self.robot_radius = robot_radius
        self._walls: tuple[bytes, ObstacleVertices] = (b"", NO_OBSTACLES)

    def reset(self, truth=None) -> None:
        pass

    def obstacles(self, walls: np.ndarray) -> ObstacleVertices:
        """The walls near the robot as RVO2 obstacles (each segment a two-vertex one), built
        again only when the segments change."""
        key = np.ascontiguousarray(walls, dtype=float).tobytes()
        if key != self._walls[0]:
            polys = [np.asarray(s, float).reshape(2, 2) for s in walls]
            self._walls = (key, obstacle_vertices(polys) if polys else NO_OBSTACLES)
        return self._walls[1]

    def predict(
        self,
        robot: RobotState,
        obs: Observation,
        p_coop: np.ndarray,
        robot_plan: np.ndarray | None,
        steps: int,
    ) -> Prediction:
        n = len(obs)
        sig = growing_sigma(n, steps, self.dt, SIGMA0_M, SIGMA_RATE_M_PER_S)
        if n == 0:
            return Prediction(np.zeros((0, steps + 1, 2)), sig, self.dt)
        vel = np.ascontiguousarray(obs.vel, dtype=float)
        plan = robot_plan if robot_plan is not None else robot.position[None]
        idx = np.minimum(np.arange(steps + 1), plan.shape[0] - 1)
        robot_traj = np.ascontiguousarray(plan[idx], dtype=float)
        oc = self.orca
        radius = np.full(n + 1, self.human_radius + oc.safety_space)
        radius[n] = self.robot_radius + oc.safety_space
        share = np.ones((n + 1, n + 1)) if self.among_people else np.zeros((n + 1, n + 1))
        share[:n, n] = np.clip(p_coop, 0.0, 1.0)
        vmax = np.hypot(*vel.T) + 1e-6
        pos = orca_rollout(
            np.ascontiguousarray(obs.pos, dtype=float), vel, vel, vmax, radius, share,
            robot_traj, steps, self.dt, oc.neighbor_dist, oc.max_neighbors, oc.time_horizon,
            math.radians(MAX_TURN_DEG), oc.time_horizon_obst,
            *obstacle_args(self.obstacles(obs.walls)),
        )  # fmt: skip
        return Prediction(pos, sig, self.dt)
